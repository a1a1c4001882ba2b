"""The demo page in headless Chromium (Playwright): load an example, predict, read the drawn
source and target, drag a block, and show errors. Skipped where Chromium or Playwright is absent.

Chromium is found as $BLOCKMOVER_CHROMIUM, else `chromium` / `chromium-browser` /
`google-chrome` on PATH (Debian: `apt-get install -y chromium`; `pip install playwright`, no
`playwright install` needed).
"""

from __future__ import annotations

import os
import shutil
import threading
import time
from collections.abc import Iterator

import pytest

from blockmover.constants import BLOCK_LENGTH as SIDE
from blockmover.constants import TABLE_Y
from blockmover.serve import create_app

pytestmark = pytest.mark.browser

CHROMIUM_ARGS = [
    "--no-sandbox",
    "--headless",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def expected(world: list[list[float]]) -> tuple[int, float, float]:
    source = max(range(len(world)), key=lambda i: world[i][0])
    return source, world[source][0] + SIDE, world[source][2]


WORLD_A = [
    [-0.6, TABLE_Y, 0.55],
    [-0.2, TABLE_Y, 0.6],
    [0.35, TABLE_Y, 0.5],
    [0.0, TABLE_Y, 0.0],
    [0.0, TABLE_Y + SIDE, 0.0],
    [0.6, TABLE_Y, 0.05],
    [-0.35, TABLE_Y, -0.55],
    [0.2, TABLE_Y, -0.5],
    [0.5, TABLE_Y, -0.6],
    [-0.5, TABLE_Y, -0.1],
]
WORLD_B = [[-0.5, TABLE_Y, -0.5], [0.4, TABLE_Y, 0.3], [0.1, TABLE_Y, 0.7], [-0.8, TABLE_Y, 0.2]]
SCENES = {
    "dev": [
        {
            "id": "final_2/0/3",
            "world": WORLD_A,
            "instruction": "move the right block",
            "true_source": 5,
            "true_target": [0.35, TABLE_Y, -0.6],
        },
        {
            "id": "final_2/1/0",
            "world": WORLD_B,
            "instruction": "slide the block up",
            "true_source": 1,
            "true_target": [0.4, TABLE_Y, 0.6],
        },
    ],
    "test": [
        {
            "id": "final_9/0/0",
            "world": WORLD_B,
            "instruction": "anything",
            "true_source": 0,
            "true_target": [0.0, TABLE_Y, 0.0],
        },
    ],
    "labeled-dev": [
        {
            "id": "38_num3/9/0",
            "world": WORLD_B,
            "instruction": "move 7 below hp",
            "labels": ["7", "hp", "heineken", "3"],
            "true_source": 0,
            "true_target": [-0.5, TABLE_Y, -0.65],
        },
    ],
}


def find_chromium() -> str | None:
    env = os.environ.get("BLOCKMOVER_CHROMIUM")
    if env:
        return env if os.path.exists(env) else None
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.fixture(scope="module")
def base_url(fake_predictor) -> Iterator[str]:
    import uvicorn

    config = uvicorn.Config(
        create_app(fake_predictor(), SCENES), host="127.0.0.1", port=0, log_level="warning"
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            pytest.fail("uvicorn did not start")
        time.sleep(0.01)
    port = server.servers[0].sockets[0].getsockname()[1]  # port=0: the OS picked a free one
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(timeout=10)


@pytest.fixture(scope="module")
def browser():
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="playwright is not installed (pip install playwright)"
    )
    chromium = find_chromium()
    if chromium is None:
        pytest.skip("no Chromium found (apt-get install -y chromium, or set BLOCKMOVER_CHROMIUM)")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


@pytest.fixture()
def page(browser, base_url: str):
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    page = context.new_page()
    page.set_default_timeout(10_000)
    problems: list[str] = []
    foreign: list[str] = []
    page.on("pageerror", lambda exc: problems.append(str(exc)))
    page.on(
        "request",
        lambda req: None if req.url.startswith((base_url, "data:")) else foreign.append(req.url),
    )
    page.goto(base_url + "/")
    page.wait_for_selector("body[data-ready=true]")
    yield page
    context.close()
    assert problems == [], f"JavaScript errors: {problems}"
    assert foreign == [], f"the page fetched from elsewhere: {foreign}"


def expect(target):
    """Playwright's auto-waiting assertions (imported late: playwright may be absent). Used
    instead of wait_for_function, which the page's Content-Security-Policy forbids (no eval)."""
    from playwright.sync_api import expect as playwright_expect

    return playwright_expect(target)


def read_target(page) -> tuple[float, float]:
    target = page.locator("#pred-target")
    return float(target.get_attribute("data-x")), float(target.get_attribute("data-z"))


def test_predict_on_loaded_example(page) -> None:
    # The first dev example is loaded at start; switch to the second.
    assert page.locator("#split").input_value() == "dev"
    page.select_option("#example", "1")
    expect(page.locator("#instruction")).to_have_value("slide the block up")
    assert page.locator("#board .block").count() == len(WORLD_B)
    page.fill("#instruction", "move the zzthing block to the right")
    page.click("#predict")
    page.wait_for_selector("#pred-target")

    source, tx, tz = expected(WORLD_B)
    x, z = read_target(page)
    assert x == pytest.approx(tx, abs=1e-9)
    assert z == pytest.approx(tz, abs=1e-9)
    assert page.locator("#pred-source").get_attribute("data-index") == str(source)
    result = page.inner_text("#result")
    assert f"block {source}" in result
    assert "zzthing" in result  # unknown words
    assert page.locator("#result-source").get_attribute("data-index") == str(source)
    # A sentence of one's own: the example's truth is not the answer to it, so it is not shown.
    assert page.locator("#true-source").count() == 0
    assert "not the example's own" in result
    assert "correct" not in result and "wrong" not in result
    # The example's own sentence in its own world: the truth is drawn and scored.
    page.fill("#instruction", "slide the block up")
    page.click("#predict")
    expect(page.locator("#true-source")).to_have_count(1)
    assert page.locator("#true-source").get_attribute("data-index") == "1"
    assert page.locator("#true-target").count() == 1
    assert "correct" in page.inner_text("#result")
    assert page.locator("#error").is_hidden()


def test_enter_submits_on_other_split(page) -> None:
    page.select_option("#split", "test")
    expect(page.locator("#instruction")).to_have_value("anything")
    page.locator("#instruction").press("Enter")
    page.wait_for_selector("#pred-target")
    _, tx, tz = expected(WORLD_B)
    assert read_target(page) == pytest.approx((tx, tz))
    assert "wrong" in page.inner_text("#result")  # true source 0, predicted 1


def test_drag_block_changes_prediction(page) -> None:
    # Default first dev example (WORLD_A): drag block 0 (far left) to x = 0.9, z = 0.8.
    block = page.locator('#board .block[data-index="0"]')
    box = block.bounding_box()
    start = (box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    end = page.evaluate(
        """([x, z]) => {
            const svg = document.querySelector('#board');
            const pt = svg.createSVGPoint(); pt.x = x; pt.y = -z;
            const p = pt.matrixTransform(svg.getScreenCTM());
            return [p.x, p.y];
        }""",
        [0.9, 0.8],
    )
    page.mouse.move(*start)
    page.mouse.down()
    page.mouse.move((start[0] + end[0]) / 2, (start[1] + end[1]) / 2, steps=3)
    page.mouse.move(end[0], end[1], steps=3)
    page.mouse.up()
    # Moved by hand: the scene's truth is no longer shown.
    assert page.locator("#true-source").count() == 0
    assert "moved by you" in page.inner_text("#world-status")

    page.fill("#instruction", "put the far right block next to it")
    page.click("#predict")
    page.wait_for_selector("#pred-target")
    assert page.locator("#pred-source").get_attribute("data-index") == "0"
    x, z = read_target(page)
    assert x == pytest.approx(0.9 + SIDE, abs=0.01)
    assert z == pytest.approx(0.8, abs=0.01)
    assert WORLD_A[0][0] == -0.6  # the page changed its copy only

    page.click("#reset")
    assert page.locator("#pred-target").count() == 0
    assert page.locator("#true-source").count() == 0  # the world is back, the sentence is not
    page.fill("#instruction", "move the right block")
    page.click("#predict")
    expect(page.locator("#true-source")).to_have_count(1)


def test_bad_input_shows_error(page) -> None:
    page.fill("#instruction", "   ")
    page.click("#predict")
    error = page.locator("#error")
    error.wait_for(state="visible")
    assert "instruction is empty" in error.inner_text()
    assert page.locator("#pred-target").count() == 0

    page.fill("#instruction", "fail:value please")
    page.click("#predict")
    expect(error).to_contain_text("only takes blocks on the table")
    assert page.locator("#pred-target").count() == 0

    # A good request clears the error.
    page.fill("#instruction", "move it")
    page.click("#predict")
    page.wait_for_selector("#pred-target")
    assert error.is_hidden()


def test_placed_block_is_drawn_and_the_readout_switch_is_sent(page) -> None:
    page.click("#predict")
    page.wait_for_selector("#pred-placed")
    source, tx, tz = expected(WORLD_A)
    placed = page.locator("#pred-placed")
    assert float(placed.get_attribute("data-x")) == pytest.approx(tx, abs=1e-9)
    assert float(placed.get_attribute("data-z")) == pytest.approx(tz, abs=1e-9)
    assert "Placed target" in page.inner_text("#result")
    # The switch offers the server's own read-out first, then each one; changing it predicts
    # again with the read-out named in the request.
    options = page.locator("#readout option").all_inner_texts()
    assert options == ["default (expectation)", "expectation", "most-probable", "grid"]
    page.select_option("#readout", "most-probable")
    expect(page.locator("#result")).to_contain_text("most-probable")


def test_a_labeled_scene_draws_its_labels_and_sends_them(page) -> None:
    page.select_option("#split", "labeled-dev")
    expect(page.locator("#instruction")).to_have_value("move 7 below hp")
    faces = page.locator("#board .block .label")
    expect(faces).to_have_count(4)
    assert sorted(faces.all_text_contents()) == sorted(["7", "hp", "heine.", "3"])
    requests: list[dict] = []
    page.on(
        "request",
        lambda req: (
            requests.append(req.post_data_json) if req.url.endswith("/api/predict") else None
        ),
    )
    page.click("#predict")
    page.wait_for_selector("#pred-target")
    assert requests and requests[-1]["labels"] == ["7", "hp", "heineken", "3"]
    assert page.locator("#error").is_hidden()
