"""The documentation site: `mkdocs build --strict` fails on a broken link, and the built site
opens in headless Chromium with working navigation and search (a screenshot is taken). Skipped
where MkDocs (the `docs` extra), Playwright or Chromium is absent."""

from __future__ import annotations

import contextlib
import functools
import http.server
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import REPO
from test_serve_browser import CHROMIUM_ARGS, find_chromium

MKDOCS = shutil.which("mkdocs", path=str(Path(sys.executable).parent)) or shutil.which("mkdocs")


def build(config: Path, site: Path) -> subprocess.CompletedProcess[str]:
    if MKDOCS is None:
        pytest.skip("mkdocs is not installed (pip install -e '.[docs]')")
    return subprocess.run(
        [MKDOCS, "build", "--strict", "-f", str(config), "--site-dir", str(site)],
        capture_output=True,
        text=True,
        env={"NO_MKDOCS_2_WARNING": "1", "PATH": str(Path(sys.executable).parent)},
        timeout=300,
    )


def test_a_broken_link_fails_the_strict_build(tmp_path: Path) -> None:
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "index.md").write_text("# Home\n\nSee [the results](results.md).\n")
    config = tmp_path / "mkdocs.yml"
    config.write_text("site_name: t\ndocs_dir: docs\nnav:\n  - Home: index.md\n")
    built = build(config, tmp_path / "site")
    assert built.returncode != 0 and "results.md" in built.stderr


@pytest.fixture(scope="module")
def site_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    site = tmp_path_factory.mktemp("site")
    built = build(REPO / "mkdocs.yml", site)
    assert built.returncode == 0, built.stderr

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, format: str, *args: object) -> None:
            """No access log in the test output."""

    handler = functools.partial(Quiet, directory=str(site))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    thread.join(timeout=10)


@pytest.mark.browser
def test_the_site_navigates_and_searches(site_url: str, tmp_path: Path) -> None:
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    chromium = find_chromium()
    if chromium is None:
        pytest.skip("no Chromium found (apt-get install -y chromium, or set BLOCKMOVER_CHROMIUM)")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        page.set_default_timeout(20_000)
        page.goto(f"{site_url}/")
        assert page.locator("article h1").first.inner_text().startswith("blockmover")
        page.locator("nav.md-nav--primary a", has_text="Results").first.click()
        page.wait_for_url("**/results/")
        assert "Results" in page.locator("article h1").first.inner_text()
        assert page.locator("article table").count() >= 2  # Tables 1 and 2
        page.locator("label.md-search__icon, .md-search__input").first.click()
        query = page.locator("input.md-search__input")
        hits = page.locator(".md-search-result__item")
        # The search index is built in a web worker after the page loads; a query typed before
        # it is ready can go unanswered, so the query is typed again until the worker answers.
        deadline = time.monotonic() + 60
        while hits.count() == 0 and time.monotonic() < deadline:
            query.fill("")
            query.press_sequentially("bootstrap", delay=20)
            with contextlib.suppress(sync_api.TimeoutError):
                hits.first.wait_for(timeout=3_000)
        assert hits.count() > 0
        shot = tmp_path / "site.png"  # what a reader sees: the search results over the page
        page.screenshot(path=str(shot), full_page=False)
        assert shot.stat().st_size > 10_000
        browser.close()
