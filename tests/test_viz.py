"""Tests for blockmover.viz: marks land where they should in the saved pictures."""

from __future__ import annotations

import math
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest
from matplotlib.image import imread

from blockmover import viz
from blockmover.constants import BLOCK_LENGTH, TABLE_Y

S = BLOCK_LENGTH
T = TABLE_Y
# Three blocks on the table, far apart.
WORLD = np.array(
    [
        [-0.5, T, 0.4],  # 0: the predicted source
        [0.45, T, -0.35],  # 1: an unshaded block away from every mark
        [0.5, T, 0.3],  # 2: the true source
    ]
)
# A stack: block 1 sits on block 0.
STACK = np.array([[0.2, T, 0.2], [0.2, T + S, 0.2], [-0.4, T, -0.4]])
SOURCE = 0
TRUE_SOURCE = 2
TARGET = np.array([0.1, T, 0.55])
TRUE_TARGET = np.array([-0.3, T, -0.6])
# A block that is not the target, not covered in the after panel.
LONE = np.array([[-0.6, T, -0.55], [0.6, T, 0.6], [0.0, T, 0.0]])


def _redish(px: np.ndarray) -> bool:
    r, g, b = (float(c) for c in px[:3])
    return r > 0.7 and g < 0.4 and b < 0.4


def _pixel(img: np.ndarray, col: float, row: float) -> np.ndarray:
    return img[int(row), int(col)]


def _kwargs() -> dict:
    return dict(
        source=SOURCE,
        reference_probs=None,
        target=TARGET,
        true_source=TRUE_SOURCE,
        true_target=TRUE_TARGET,
        subtitle="source wrong, target error 2.03 blocks",
    )


@pytest.fixture(scope="module")
def png(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    path = tmp_path_factory.mktemp("viz") / "example.png"
    out = viz.render_example(path, WORLD, "move the lone block to the top", **_kwargs())
    assert out == path and path.exists()
    return path, imread(path)


def test_png_size_is_fixed(png: tuple[Path, np.ndarray]) -> None:
    _, img = png
    w, h = viz.EXAMPLE_FIGSIZE
    assert img.shape[:2] == (int(h * viz.EXAMPLE_DPI), int(w * viz.EXAMPLE_DPI))


def test_target_cross_is_red_and_block_centre_is_not(png: tuple[Path, np.ndarray]) -> None:
    _, img = png
    fig = viz.example_figure(WORLD, "move the lone block to the top", **_kwargs())
    ax_before, ax_after = fig.axes[0], fig.axes[1]
    col, row = viz.data_to_pixel(fig, ax_after, TARGET[0], TARGET[2])
    assert _redish(_pixel(img, col, row)), _pixel(img, col, row)
    # The green plus of the true target is there too, and not red.
    col, row = viz.data_to_pixel(fig, ax_after, TRUE_TARGET[0], TRUE_TARGET[2])
    px = _pixel(img, col, row)
    assert px[1] > 0.5 and px[0] < 0.4, px
    # Centres of unshaded blocks away from marks: block 1 in both panels, and the source block in
    # the before panel (its circle lies outside the block).
    for ax, (x, z) in (
        (ax_before, WORLD[1, [0, 2]]),
        (ax_after, WORLD[1, [0, 2]]),
        (ax_before, WORLD[SOURCE, [0, 2]]),
    ):
        col, row = viz.data_to_pixel(fig, ax, x, z)
        px = _pixel(img, col, row)
        assert not _redish(px), px
        assert px[0] > 0.6 and px[1] > 0.6 and px[2] > 0.6, px  # light grey fill, not a mark


def test_source_circle_passes_through_red(png: tuple[Path, np.ndarray]) -> None:
    _, img = png
    fig = viz.example_figure(WORLD, "move the lone block to the top", **_kwargs())
    ax = fig.axes[0]
    cx, cz = WORLD[SOURCE, 0], WORLD[SOURCE, 2]
    c0, r0 = viz.data_to_pixel(fig, ax, cx, cz)
    c1, _ = viz.data_to_pixel(fig, ax, cx + viz.SOURCE_CIRCLE_RADIUS, cz)
    radius = c1 - c0
    assert radius > 10  # pixels
    hits = 0
    n = 72
    for k in range(n):
        a = 2 * math.pi * k / n
        hits += _redish(_pixel(img, c0 + radius * math.cos(a), r0 - radius * math.sin(a)))
    assert hits >= 0.9 * n
    # Half-way between block edge and circle the board shows through: no red ring there.
    inner = 0.5 * radius
    assert not _redish(_pixel(img, c0 + inner, r0))


def test_true_source_circle_is_green_and_shading(tmp_path: Path) -> None:
    probs = np.array([0.05, 0.15, 0.8])
    path = viz.render_example(
        tmp_path / "p.png",
        WORLD,
        "x",
        reference_probs=probs,
        source=SOURCE,
        true_source=TRUE_SOURCE,
    )
    img = imread(path)
    fig = viz.example_figure(
        WORLD, "x", reference_probs=probs, source=SOURCE, true_source=TRUE_SOURCE
    )
    ax = fig.axes[0]
    x, z = WORLD[TRUE_SOURCE, 0], WORLD[TRUE_SOURCE, 2]
    c0, r0 = viz.data_to_pixel(fig, ax, x, z)
    c1, _ = viz.data_to_pixel(fig, ax, x, z + viz.TRUE_SOURCE_CIRCLE_RADIUS)
    r = c1 - c0  # zero: moving in z only changes the row
    assert r == pytest.approx(0.0)
    _, r1 = viz.data_to_pixel(fig, ax, x, z + viz.TRUE_SOURCE_CIRCLE_RADIUS)
    assert r1 < r0  # rows grow downward
    greens = 0
    rad = r0 - r1
    for k in range(72):
        a = 2 * math.pi * k / 72
        px = _pixel(img, c0 + rad * math.cos(a), r0 - rad * math.sin(a))
        greens += px[1] > 0.45 and px[0] < 0.35
    assert 15 <= greens < 72  # dashed: some but not all
    # The most probable reference block (2) is orange; block 0 is nearly white.
    top = _pixel(img, c0 + 6, r0 + 6)
    assert top[0] > 0.9 and 0.45 < top[1] < 0.7 and top[2] < 0.25, top
    c, r_ = viz.data_to_pixel(fig, ax, WORLD[0, 0] + 0.03, WORLD[0, 2] + 0.03)
    low = _pixel(img, c, r_)
    assert low[2] > 0.85, low


def test_after_panel_defaults_to_moved_source(tmp_path: Path) -> None:
    fig = viz.example_figure(LONE, "put it in the middle", source=0, target=[0.3, T, 0.3])
    ax_after = fig.axes[1]
    path = tmp_path / "moved.png"
    fig.savefig(path, dpi=fig.dpi)
    img = imread(path)
    # Block 0 left its old place (board colour there now) ...
    col, row = viz.data_to_pixel(fig, ax_after, -0.6 + 0.04, -0.55 + 0.04)
    old = _pixel(img, col, row)
    assert np.allclose(old[:3], [0xF3 / 255, 0xEF / 255, 0xE6 / 255], atol=0.02), old
    # ... and sits at the target (grey block fill beside the red cross).
    col, row = viz.data_to_pixel(fig, ax_after, 0.3 + 0.05, 0.3)
    assert np.allclose(_pixel(img, col, row)[:3], 0xE6 / 255, atol=0.02)


def test_svg_written(tmp_path: Path) -> None:
    out = viz.render_example(
        tmp_path / "ex.svg", WORLD, "a very long instruction " * 20, world_after=WORLD, **_kwargs()
    )
    root = ElementTree.fromstring(out.read_text())  # well-formed, and whole
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    png = viz.render_example(
        tmp_path / "ex.png", WORLD, "a very long instruction " * 20, world_after=WORLD, **_kwargs()
    )
    height, width = imread(png).shape[:2]
    # The same figure: the SVG's size in points is the PNG's in pixels at its dpi.
    ratio = float(root.get("width", "").removesuffix("pt")) / float(
        root.get("height", "").removesuffix("pt")
    )
    assert ratio == pytest.approx(width / height, rel=1e-3)
    assert len(root.findall(".//{http://www.w3.org/2000/svg}path")) > len(WORLD)  # drawn blocks
    assert (root.get("width"), root.get("height")) == ("720pt", "396pt")


def test_legend_names_exactly_the_marks_drawn() -> None:
    fig = viz.example_figure(STACK, "x", **{**_kwargs(), "reference_probs": [0.2, 0.5, 0.3]})
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    drawn = ["reference", "source", "true_source", "target", "true_target", "old_place", "level"]
    assert labels == [viz.MARKS[k].label for k in drawn]
    bare = viz.example_figure(WORLD, "x", source=1, true_source=1)  # true source == source
    assert [t.get_text() for t in bare.legends[0].get_texts()] == ["predicted source"]


@pytest.mark.parametrize("name", ["ex.pdf", "ex.jpg", "ex"])
def test_bad_suffix_raises(tmp_path: Path, name: str) -> None:
    with pytest.raises(ValueError, match=r"\.png.*\.svg"):
        viz.render_example(tmp_path / name, WORLD, "x")
    with pytest.raises(ValueError, match=r"\.png.*\.svg"):
        viz.render_curves(tmp_path / name, [{"epoch": 1, "train_loss": 1.0}])
    assert not (tmp_path / name).exists()


def test_bad_inputs_raise(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="shape"):
        viz.render_example(tmp_path / "a.png", np.zeros((3, 2)), "x")
    with pytest.raises(ValueError, match="out of range"):
        viz.render_example(tmp_path / "a.png", WORLD, "x", source=3)
    with pytest.raises(ValueError, match="one value per block"):
        viz.render_example(tmp_path / "a.png", WORLD, "x", reference_probs=[0.5, 0.5])


def test_stack_levels_drawn_upper_on_top(tmp_path: Path) -> None:
    assert viz.stack_levels(STACK).tolist() == [1, 2, 1]
    assert viz.stack_levels(WORLD).tolist() == [1, 1, 1]
    fig = viz.example_figure(STACK, "stack")
    path = tmp_path / "stack.png"
    fig.savefig(path, dpi=fig.dpi)
    img = imread(path)
    # Off-centre (away from the level number) the stack shows the level-2 fill, darker than a
    # level-1 block.
    col, row = viz.data_to_pixel(fig, fig.axes[0], 0.2 + 0.05, 0.2 + 0.05)
    upper = _pixel(img, col, row)[:3]
    col, row = viz.data_to_pixel(fig, fig.axes[0], -0.4 + 0.05, -0.4 + 0.05)
    lower = _pixel(img, col, row)[:3]
    assert upper.mean() < lower.mean() - 0.05
    # The level number "2" is written in the upper block: dark pixels near its centre.
    c0, r0 = viz.data_to_pixel(fig, fig.axes[0], 0.2, 0.2)
    patch = img[int(r0) - 6 : int(r0) + 6, int(c0) - 6 : int(c0) + 6, :3]
    assert patch.mean(axis=-1).min() < 0.3


def test_render_curves(tmp_path: Path) -> None:
    log = [
        {
            "epoch": 1,
            "train_loss": 2.0,
            "dev_source_acc": 0.3,
            "dev_target_mean": 3.5,
            "dev_target_median": 3.2,
        },
        {
            "epoch": 2,
            "train_loss": 1.2,
            "dev_source_acc": 0.45,
            "dev_target_mean": 3.0,
            "dev_target_median": 2.8,
            "best": True,
        },
        {"epoch": 3, "train_loss": 0.9, "dev_source_acc": 0.44},
    ]
    out = viz.render_curves(tmp_path / "curves.png", log)
    img = imread(out)
    assert img.shape[0] > 100 and img.shape[1] > 3 * img.shape[0]  # three panels
    # Sparse logs and an empty one still render.
    viz.render_curves(tmp_path / "loss.png", [{"train_loss": 1.0}, {"train_loss": None}])
    viz.render_curves(tmp_path / "empty.svg", [])
    assert (tmp_path / "empty.svg").read_text().count("<svg") == 1
