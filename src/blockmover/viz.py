"""Figure 3 style pictures and learning curves.

Tan & Bansal (AAAI 2018), Figure 3, shows each example as a pair of top-down images of the
board: the world before the move and the world after it, with the predicted target position
drawn as a red cross and, where the model chose the wrong block, the predicted source circled in
red.  This module draws the same kind of picture, with a few additions that make a single
prediction easier to read:

* the *before* panel shades every block by the reference distribution P(R) (white = 0, full
  orange = the most probable reference block; the shade is scaled to the maximum probability),
  circles the predicted source in solid red and, when it differs, the true source in dashed green;
* the *after* panel shows ``world_after`` (typically the ground-truth next state) or, if it is not
  given, the start world with the predicted source moved to the predicted target; the block's
  old place is outlined in dashed grey, the predicted target is a red ``x`` and the true target
  a green ``+``;
* every block shows its stack level: a darker fill (without probabilities) and a darker, thicker
  edge for higher levels, and the level number written in the block when it is above 1.

Axes follow the data (see docs/design.md, "The data"): x grows to the right, z grows towards the top
of the image, y is height (`constants.TABLE_Y` on the table, +`BLOCK_LENGTH` per stacked level).  The board is
drawn as the square of half side `constants.BOARD_HALF_EXTENT`.  Every mark (circles, crosses,
outlines) is drawn from one table, `MARKS`, which also makes the legend.

The pixel mapping is deterministic: figures have a fixed size, dpi and axes position, the axes
limits are fixed and PNGs are saved without a tight bounding box, so :func:`data_to_pixel`
tells exactly where a board point lands in the saved PNG.

Only the object-oriented matplotlib API is used (``Figure`` + ``FigureCanvasAgg``); nothing
touches pyplot or the global rcParams.
"""

from __future__ import annotations

import io
import math
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LinearSegmentedColormap
from matplotlib.figure import Figure
from matplotlib.legend_handler import HandlerPatch
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle

from blockmover.constants import BLOCK_LENGTH, BOARD_HALF_EXTENT, TABLE_Y
from blockmover.errors import InputError
from blockmover.files import make_folder, write_file

__all__ = [
    "EXAMPLE_DPI",
    "EXAMPLE_FIGSIZE",
    "MARKS",
    "SOURCE_CIRCLE_RADIUS",
    "TRUE_SOURCE_CIRCLE_RADIUS",
    "data_to_pixel",
    "draw_board",
    "example_figure",
    "render_curves",
    "render_example",
    "render_split_examples",
    "stack_levels",
]

SOURCE_CIRCLE_RADIUS = 0.13
"""Radius (m) of the red circle around the predicted source (just outside the block corners)."""
TRUE_SOURCE_CIRCLE_RADIUS = 0.165
"""Radius (m) of the dashed green circle around the true source."""

EXAMPLE_FIGSIZE = (10.0, 5.5)
"""Size in inches of the :func:`render_example` figure."""
EXAMPLE_DPI = 100
"""Dots per inch of :func:`render_example` PNGs (so a PNG is 1000 x 550 pixels)."""

PRED_COLOR = "#e41a1c"
TRUE_COLOR = "#1a9a3a"
BOARD_COLOR = "#f3efe6"
BOARD_EDGE = "#8c8577"
REF_CMAP = LinearSegmentedColormap.from_list("blockmover_ref", ["#ffffff", "#ff8c00"])
LEVEL_FILLS = ("#e6e6e6", "#bdbdbd", "#969696", "#737373", "#525252")  # no probabilities given
LEVEL_EDGES = ("#606060", "#303030", "#000000")

# Panel geometry of the example figure, in figure fractions.  Each board panel is a 3.8 x 3.8
# inch square, so one metre is exactly 190 px at 100 dpi.
_PANEL_IN = 3.8
_PANEL_BOTTOM = 0.085
_PANEL_LEFTS = (0.08, 0.54)
_WRAP = 80
_MAX_TITLE_LINES = 3


@dataclass(frozen=True)
class Mark:
    """How one kind of mark looks: a circle or square (`size` its radius or side, metres) or a
    marker (`size` in points); `style` goes to matplotlib as it is."""

    label: str
    shape: str  # "circle", "square" or "marker"
    size: float
    style: dict[str, Any]

    def artist(self, x: float = 0.0, z: float = 0.0, size: float | None = None) -> Artist:
        """The mark at board point (x, z); `size` overrides the table's (legend handles)."""
        size = self.size if size is None else size
        if self.shape == "circle":
            return Circle((x, z), size, **self.style, label=self.label)
        if self.shape == "square":
            return Rectangle(
                (x - size / 2, z - size / 2), size, size, **self.style, label=self.label
            )
        return Line2D([x], [z], linestyle="none", markersize=size, **self.style, label=self.label)


# In legend order.
MARKS: dict[str, Mark] = {
    "reference": Mark("reference prob. (shade ∝ P)", "square", 1.0, {"facecolor": REF_CMAP(1.0), "edgecolor": LEVEL_EDGES[0]}),
    "source": Mark("predicted source", "circle", SOURCE_CIRCLE_RADIUS, {"fill": False, "edgecolor": PRED_COLOR, "linewidth": 2.5, "zorder": 7}),
    "true_source": Mark("true source", "circle", TRUE_SOURCE_CIRCLE_RADIUS, {"fill": False, "edgecolor": TRUE_COLOR, "linewidth": 2.0, "linestyle": (0, (3.5, 2.0)), "zorder": 6}),
    "target": Mark("predicted target", "marker", 13, {"marker": "x", "markeredgewidth": 3.0, "color": PRED_COLOR, "zorder": 9}),
    "true_target": Mark("true target", "marker", 16, {"marker": "+", "markeredgewidth": 3.0, "color": TRUE_COLOR, "zorder": 8}),
    "old_place": Mark("moved block's old place", "square", BLOCK_LENGTH, {"fill": False, "edgecolor": "#7f7f7f", "linewidth": 1.0, "linestyle": "--", "zorder": 1.5}),
    "level": Mark("n = stack level", "square", 1.0, {"facecolor": LEVEL_FILLS[1], "edgecolor": LEVEL_EDGES[1], "linewidth": 1.5}),
}  # fmt: skip


# --------------------------------------------------------------------------------------------
# helpers


def stack_levels(world: np.ndarray) -> np.ndarray:
    """Return each block's stack level (1 = on the table, 2 = on one block, ...) from its y."""
    w = _as_world(world)
    return np.maximum(1, np.rint((w[:, 1] - TABLE_Y) / BLOCK_LENGTH).astype(int) + 1)


def _as_world(world: Any, name: str = "world") -> np.ndarray:
    w = np.asarray(world, dtype=float)
    if w.ndim != 2 or w.shape[1] != 3:
        raise InputError(f"{name} must have shape (N, 3) of block centres [x, y, z], got {w.shape}")
    return w


def _as_point(p: Any, name: str) -> np.ndarray:
    a = np.asarray(p, dtype=float).reshape(-1)
    if a.shape != (3,):
        raise InputError(f"{name} must be a position [x, y, z], got shape {a.shape}")
    return a


def _check_index(i: Any, n: int, name: str) -> int:
    if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
        raise TypeError(f"{name} must be a block index (int), got {type(i).__name__}")
    if not 0 <= int(i) < n:
        raise InputError(f"{name}={i} is out of range for a world of {n} blocks")
    return int(i)


def _format_for(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in (".png", ".svg"):
        raise InputError(
            f"cannot choose an image format for {str(path)!r}: the file name must end in "
            f"'.png' or '.svg' (got {path.suffix or 'no suffix'!r})"
        )
    return suffix[1:]


def _new_figure(figsize: tuple[float, float], dpi: int) -> Figure:
    fig = Figure(figsize=figsize, dpi=dpi, facecolor="white")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    fmt = _format_for(path)
    image = io.BytesIO()  # drawn in memory, then written whole or not at all
    # Local rc context only: deterministic SVG ids, no date stamps.
    with matplotlib.rc_context({"svg.hashsalt": "blockmover", "svg.fonttype": "path"}):
        if fmt == "png":
            fig.savefig(image, format="png", dpi=fig.dpi, metadata={"Software": None})
        else:
            fig.savefig(image, format="svg", metadata={"Date": None})
    return write_file(path, image.getvalue())


def _circle_legend_patch(
    legend, orig_handle, xdescent, ydescent, width, height, fontsize
) -> Circle:
    r = 0.45 * min(width, height) + 1.0
    return Circle((width / 2 - xdescent, height / 2 - ydescent), r)


# --------------------------------------------------------------------------------------------
# drawing


def draw_board(
    ax: Axes,
    world: np.ndarray | Sequence[Sequence[float]],
    *,
    block_probs: np.ndarray | Sequence[float] | None = None,
    source: int | None = None,
    target: np.ndarray | Sequence[float] | None = None,
    true_source: int | None = None,
    true_target: np.ndarray | Sequence[float] | None = None,
    title: str | None = None,
    labels: Sequence[str] | None = None,
) -> list[str]:
    """Draw one world top-down on ``ax`` (x to the right, z up) and return the `MARKS` drawn.

    Blocks are squares of side `BLOCK_LENGTH`, drawn from the lowest to the highest so upper
    blocks cover lower ones; each shows its stack level (darker edge, and darker fill when
    ``block_probs`` is not given; the level number is written in blocks above level 1).

    Args:
        ax: the axes to draw on; its limits are set to the board and its ticks removed.
        world: (N, 3) block centres [x, y, z] in metres.
        block_probs: (N,) probabilities (the reference distribution) shading the blocks from
            white (0) to orange (the largest probability).
        source: index of the predicted source block, circled in solid red.
        target: predicted target position [x, y, z]; a red ``x`` at (x, z).
        true_source: index of the true source block, circled in dashed green when it differs
            from ``source``.
        true_target: true target position [x, y, z]; a green ``+`` at (x, z).
        title: optional axes title.
        labels: (N,) block labels (digits, logos) written in the blocks, in place of levels.
    """
    w = _as_world(world)
    n = len(w)
    levels = stack_levels(w)
    probs = None
    if block_probs is not None:
        probs = np.asarray(block_probs, dtype=float).reshape(-1)
        if probs.shape != (n,):
            raise InputError(f"block_probs must have one value per block ({n}), got {probs.shape}")
        top = float(np.nanmax(probs)) if n else 0.0
        probs = np.nan_to_num(probs / top if top > 0 else np.zeros(n), nan=0.0)
    src = None if source is None else _check_index(source, n, "source")
    tsrc = None if true_source is None else _check_index(true_source, n, "true_source")

    half = BOARD_HALF_EXTENT
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([])
    ax.set_yticks([])
    for spine in ax.spines.values():
        spine.set_visible(False)
    ax.add_patch(Rectangle((-half, -half), 2 * half, 2 * half, facecolor=BOARD_COLOR, edgecolor=BOARD_EDGE, linewidth=1.2, zorder=0))  # fmt: skip

    for rank, i in enumerate(np.argsort(w[:, 1], kind="stable")):
        x, _, z = w[i]
        lvl = int(levels[i])
        face = REF_CMAP(float(probs[i])) if probs is not None else LEVEL_FILLS[min(lvl, 5) - 1]
        zo = 2 + 0.01 * rank
        edge, width = LEVEL_EDGES[min(lvl, 3) - 1], 0.8 + 0.7 * (lvl - 1)
        corner = (x - BLOCK_LENGTH / 2, z - BLOCK_LENGTH / 2)
        ax.add_patch(Rectangle(corner, BLOCK_LENGTH, BLOCK_LENGTH, facecolor=face, edgecolor=edge, linewidth=width, zorder=zo))  # fmt: skip
        if labels is not None and i < len(labels):
            text = labels[i] if len(labels[i]) <= 6 else labels[i][:5] + "."
            ax.text(x, z, text, ha="center", va="center", fontsize=6, color="#202020", zorder=zo + 0.005)  # fmt: skip
        elif lvl > 1:
            dark = probs is None and lvl >= 3
            color = "white" if dark else "#202020"
            ax.text(x, z, str(lvl), ha="center", va="center", fontsize=8, fontweight="bold", color=color, zorder=zo + 0.005)  # fmt: skip

    drawn = ["reference"] if probs is not None else []
    points = {
        "true_source": None if tsrc is None or tsrc == src else w[tsrc],
        "source": None if src is None else w[src],
        "true_target": None if true_target is None else _as_point(true_target, "true_target"),
        "target": None if target is None else _as_point(target, "target"),
    }
    for key, point in points.items():
        if point is not None:
            _add(ax, MARKS[key].artist(point[0], point[2]))
            drawn.append(key)
    if (levels > 1).any():
        drawn.append("level")
    if title:
        ax.set_title(title, fontsize=10.5, pad=4)
    return drawn


def _add(ax: Axes, artist: Artist) -> None:
    if isinstance(artist, Line2D):
        ax.add_line(artist)
    else:
        assert isinstance(artist, Patch)  # MARKS draws lines and patches only
        ax.add_patch(artist)


def _after_world(
    world_before: np.ndarray, world_after: Any, source: int | None, target: Any
) -> tuple[np.ndarray, int | None]:
    """The after panel's world, and the block that moved (None if none did)."""
    if world_after is None:
        if source is None or target is None:
            return world_before, None
        moved = world_before.copy()
        moved[source] = _as_point(target, "target")
        return moved, source
    wa = _as_world(world_after, "world_after")
    if len(wa) != len(world_before):
        raise InputError(
            f"world_after has {len(wa)} blocks but world_before has {len(world_before)}"
        )
    shift = np.linalg.norm(wa - world_before, axis=1)
    return wa, int(np.argmax(shift)) if len(shift) and float(shift.max()) > 1e-6 else None


def _title(fig: Figure, instruction: str, subtitle: str | None) -> None:
    """The instruction, wrapped, over both panels, and the subtitle under it."""
    lines = textwrap.wrap(" ".join(str(instruction).split()), width=_WRAP, max_lines=_MAX_TITLE_LINES, placeholder=" …") or [""]  # fmt: skip
    top = 1.0 - 0.12 / EXAMPLE_FIGSIZE[1]
    size = 12 if len(lines) < 3 else 11
    fig.text(0.5, top, "\n".join(lines), ha="center", va="top", fontsize=size, linespacing=1.25)
    if subtitle:
        sub_y = top - (len(lines) * 1.25 * size + 4) / 72 / EXAMPLE_FIGSIZE[1]
        fig.text(0.5, sub_y, subtitle, ha="center", va="top", fontsize=10, style="italic", color="#444444")  # fmt: skip


def _legend(fig: Figure, drawn: set[str]) -> None:
    """A legend of the marks drawn, from the same table that drew them (markers at 0.7 size)."""
    handles = [mark.artist(size=1.0 if mark.shape != "marker" else None) for key, mark in MARKS.items() if key in drawn]  # fmt: skip
    if handles:
        fig.legend(
            handles=handles,
            loc="lower center",
            bbox_to_anchor=(0.5, 0.0),
            ncol=min(len(handles), 4),
            fontsize=9,
            frameon=False,
            markerscale=0.7,
            handler_map={Circle: HandlerPatch(patch_func=_circle_legend_patch)},
            handlelength=1.6,
            columnspacing=1.6,
        )


def example_figure(
    world_before: np.ndarray | Sequence[Sequence[float]],
    instruction: str,
    *,
    world_after: np.ndarray | Sequence[Sequence[float]] | None = None,
    source: int | None = None,
    source_probs: np.ndarray | Sequence[float] | None = None,
    reference_probs: np.ndarray | Sequence[float] | None = None,
    target: np.ndarray | Sequence[float] | None = None,
    true_source: int | None = None,
    true_target: np.ndarray | Sequence[float] | None = None,
    subtitle: str | None = None,
    labels: Sequence[str] | None = None,
) -> Figure:
    """Build (without saving) the figure of :func:`render_example`.

    The figure has ``EXAMPLE_FIGSIZE`` inches at ``EXAMPLE_DPI``; ``fig.axes[0]`` is the
    *before* panel and ``fig.axes[1]`` the *after* panel, both with the fixed board limits, so
    :func:`data_to_pixel` maps board points to pixels of the saved PNG.  Arguments are those
    of :func:`render_example`.
    """
    wb = _as_world(world_before, "world_before")
    n = len(wb)
    src = None if source is None else _check_index(source, n, "source")
    p_source = None
    if source_probs is not None:
        sp = np.asarray(source_probs, dtype=float).reshape(-1)
        if sp.shape != (n,):
            raise InputError(f"source_probs must have one value per block ({n}), got {sp.shape}")
        src = int(np.argmax(sp)) if src is None and n else src
        p_source = None if src is None else float(sp[src])
    wa, moved = _after_world(wb, world_after, src, target)

    fig = _new_figure(EXAMPLE_FIGSIZE, EXAMPLE_DPI)
    fw, fh = EXAMPLE_FIGSIZE
    ax_b, ax_a = (fig.add_axes((x, _PANEL_BOTTOM, _PANEL_IN / fw, _PANEL_IN / fh)) for x in _PANEL_LEFTS)  # fmt: skip
    before = "before" + ("" if p_source is None else f"  (P(source) = {p_source:.2f})")
    drawn = set(draw_board(ax_b, wb, block_probs=reference_probs, source=src, true_source=true_source, title=before, labels=labels))  # fmt: skip
    drawn |= set(draw_board(ax_a, wa, target=target, true_target=true_target, title="after", labels=labels))  # fmt: skip
    if moved is not None:
        _add(ax_a, MARKS["old_place"].artist(wb[moved, 0], wb[moved, 2]))
        drawn.add("old_place")
    _title(fig, instruction, subtitle)
    _legend(fig, drawn)
    return fig


def render_example(path: str | Path, world_before: Any, instruction: str, **marks: Any) -> Path:
    """Render one example in the style of the paper's Figure 3 and save it to ``path``.

    Two panels side by side: *before* (``world_before`` shaded by ``reference_probs``, the
    predicted source circled in red, the true source in dashed green when different) and
    *after* (``world_after`` if given, else ``world_before`` with the predicted source moved
    to the predicted target; predicted target as a red ``x``, true target as a green ``+``).
    The instruction, wrapped to about 80 characters, is the figure title; ``subtitle`` (e.g.
    ``"source correct, target error 1.23 blocks"``) goes below it; a small legend explains
    the marks.  If ``source`` is None but ``source_probs`` is given, its argmax is used.

    Args:
        path: output file; ``.png`` (1000 x 550 px, 10 x 5.5 in at 100 dpi) or ``.svg``.
        world_before: (N, 3) block centres at the start.
        instruction: the instruction text.
        marks: the keyword arguments of :func:`example_figure`: ``world_after`` (N, 3),
            ``source``, ``source_probs`` (N,), ``reference_probs`` (N,), ``target`` [x, y, z],
            ``true_source``, ``true_target``, ``subtitle``, ``labels`` (N,).

    Returns:
        The path written.

    Raises:
        ValueError: if the suffix is neither ``.png`` nor ``.svg`` or an input has a bad shape.
    """
    path = Path(path)
    _format_for(path)  # fail before drawing
    return _save(example_figure(world_before, instruction, **marks), path)


def render_split_examples(
    result: Any,
    split: str,
    output: Path,
    *,
    index: int | None = None,
    worst: int | None = None,
    best: int | None = None,
    image_format: str = "png",
) -> list[Path]:
    """Pictures of a scored `split` (`evaluate.SplitResult`): example ``index`` into the file
    ``output``, or the ``worst`` / ``best`` K by target error into the folder ``output``."""
    if not (worst or best):
        return [_render_scored(result, index or 0, output)]
    error = result.errors["target_error"]
    order = np.argsort(-error if worst else error, kind="stable")[: worst or best]
    make_folder(output)
    label = "worst" if worst else "best"
    return [
        _render_scored(result, int(i), output / f"{label}-{rank:02d}-{split}-{i}.{image_format}")
        for rank, i in enumerate(order)
    ]


def _render_scored(result: Any, i: int, path: Path) -> Path:
    if not 0 <= i < len(result.examples):
        raise InputError(f"--index {i} is outside 0..{len(result.examples) - 1}")
    ex, pred, errors = result.examples[i], result.prediction, result.errors
    verdict = "source correct" if errors["source_correct"][i] else "source wrong"
    subtitle = f"{ex.scene} move {ex.start} note {ex.note}: {verdict}, target error {errors['target_error'][i]:.2f} blocks"  # fmt: skip
    return render_example(
        path,
        ex.world,
        ex.instruction,
        source=int(pred.source[i]),
        source_probs=pred.source_probs[i, : len(ex.world)],
        reference_probs=pred.reference_probs[i, : len(ex.world)],
        target=pred.target[i],
        true_source=ex.source,
        true_target=ex.target,
        subtitle=subtitle,
        labels=ex.labels,
    )


def data_to_pixel(fig: Figure, ax: Axes, x: float, z: float) -> tuple[float, float]:
    """Map board point (x, z) in metres on ``ax`` to (col, row) in the figure's saved PNG.

    Coordinates are continuous with the origin at the image's top-left corner (rows grow
    downward), so ``img[int(row), int(col)]`` is the pixel containing the point.  Valid for
    PNGs saved at ``fig.dpi`` without a tight bounding box, as this module does.
    """
    ax.apply_aspect()
    dx, dy = ax.transData.transform((float(x), float(z)))
    height = fig.bbox.height
    return float(dx), float(height - dy)


# --------------------------------------------------------------------------------------------
# learning curves


def _series(metrics: Sequence[dict[str, Any]], key: str) -> tuple[list[float], list[float]]:
    xs: list[float] = []
    ys: list[float] = []
    for i, m in enumerate(metrics):
        v = m.get(key)
        if v is None or isinstance(v, bool):
            continue
        try:
            fv = float(v)
        except (TypeError, ValueError):
            continue
        if not math.isfinite(fv):
            continue
        ep = m.get("epoch", i + 1)
        xs.append(float(ep) if ep is not None else float(i + 1))
        ys.append(fv)
    return xs, ys


_PRETTY = {
    "train_loss": "train loss",
    "dev_loss": "dev loss",
    "train_source_acc": "train",
    "dev_source_acc": "dev",
    "dev_target_mean": "dev mean",
    "dev_target_median": "dev median",
    "train_target_mean": "train mean",
    "train_target_median": "train median",
}


def render_curves(path: str | Path, metrics: list[dict[str, Any]]) -> Path:
    """Plot learning curves from a run's metrics log and save them to ``path`` (.png/.svg).

    Each dict is one epoch, with any of ``epoch`` (else its 1-based position), ``train_loss``
    (and any other ``*_loss``), ``dev_source_acc`` / ``train_source_acc`` (fractions, plotted
    in %), ``dev_target_mean`` / ``dev_target_median`` (and train ones; block lengths).  Up to
    three panels (loss; source accuracy; target distance), only those with data.  A dict with
    ``"best": true`` gets a vertical dotted line at its epoch on every panel (the last such
    dict if several).  Missing, None or non-finite values are skipped.

    Returns:
        The path written.

    Raises:
        ValueError: if the suffix is neither ``.png`` nor ``.svg``.
    """
    path = Path(path)
    _format_for(path)
    keys: list[str] = []
    for m in metrics:
        for k in m:
            if k not in keys:
                keys.append(k)
    loss_keys = [k for k in keys if k.endswith("_loss") or k == "loss"]
    loss_keys.sort(key=lambda k: (not k.startswith("train"), k))
    acc_keys: list[str] = [k for k in ("train_source_acc", "dev_source_acc") if k in keys]
    tgt_keys: list[str] = [
        k
        for k in (
            "train_target_mean",
            "train_target_median",
            "dev_target_mean",
            "dev_target_median",
        )
        if k in keys
    ]
    panels: list[tuple[str, str, list[str], float]] = [
        ("loss", "loss", loss_keys, 1.0),
        ("source accuracy", "accuracy (%)", acc_keys, 100.0),
        ("target distance", "distance (blocks)", tgt_keys, 1.0),
    ]
    panels = [p for p in panels if any(_series(metrics, k)[0] for k in p[2])]

    best = None
    for i, m in enumerate(metrics):
        if m.get("best") is True:
            ep = m.get("epoch", i + 1)
            best = float(ep) if ep is not None else float(i + 1)

    npan = max(1, len(panels))
    fig = _new_figure((4.0 * npan, 3.3), 100)
    if not panels:
        ax = fig.add_subplot(1, 1, 1)
        ax.set_axis_off()
        ax.text(0.5, 0.5, "no metrics to plot", ha="center", va="center", transform=ax.transAxes)
        return _save(fig, path)

    styles = {"train": ("#1f77b4", "-"), "dev": ("#d62728", "-")}
    for j, (title, ylabel, ks, scale) in enumerate(panels):
        ax = fig.add_subplot(1, npan, j + 1)
        for k in ks:
            xs, ys = _series(metrics, k)
            if not xs:
                continue
            color, ls = styles.get(k.split("_", 1)[0], ("#555555", "-"))
            if k.endswith("median"):
                ls = "--"
            ax.plot(
                xs,
                [y * scale for y in ys],
                linestyle=ls,
                color=color,
                marker="o",
                markersize=3,
                linewidth=1.5,
                label=_PRETTY.get(k, k.replace("_", " ")),
            )
        if best is not None:
            ax.axvline(
                best, color="#333333", linestyle=":", linewidth=1.5, label=f"best (epoch {best:g})"
            )
        ax.set_title(title, fontsize=11)
        ax.set_xlabel("epoch")
        ax.set_ylabel(ylabel)
        ax.grid(True, color="#e5e5e5", linewidth=0.8)
        ax.set_axisbelow(True)
        ax.legend(fontsize=8, frameon=False)
    fig.tight_layout()
    return _save(fig, path)
