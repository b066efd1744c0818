"""The demo's trajectory figure (tests/e2e/demo.py): the robot on the table from the camera's
ground truth, against the poses the daemon was sent and the transition ends it took, as SVG and
PDF a paper can print. matplotlib's Figure directly, without pyplot: no global figure registry,
no display backend, and nothing to close (the figure is freed when it goes out of scope)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import matplotlib as mpl
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.text import Annotation, Text

from .robot import read_truth

# The transition ends the daemon learned from (restarted: so many in a row were off that the arc
# began again from this one) and the ones it rejected as outliers; its other outcomes it did not
# learn from.
LEARNED, REJECTED = ("learned", "restarted"), ("rejected",)
# Enough published poses to show the camera's noise without a dot per frame (a run is ~10^4).
MAX_SEEN = 1500
# Event labels on the table stay legible over the path they sit on.
LABEL_BOX = {"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8}
# Where an event's label may go from its mark (points), nearest first: events close on the
# table (a fault and a goal given where the robot stood) take different ones.
OFFSETS = [(6, 7), (6, -14), (-8, 7), (-8, -14), (6, 20), (6, -27), (-8, 20), (-8, -27),
           (6, 33), (6, -40), (-8, 33), (-8, -40)]  # fmt: skip
# A thin line from a label to its mark, shown only when the label moved away.
LEADER = {"arrowstyle": "-", "color": "tab:red", "lw": 0.5, "alpha": 0.6}


def _ends(observations: Path) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """The daemon's transition-end poses from its observations.csv: (learned, rejected)."""
    learned: list[tuple[float, float]] = []
    rejected: list[tuple[float, float]] = []
    if not observations.exists():
        return learned, rejected
    with observations.open(newline="") as f:
        for r in csv.DictReader(f):
            if not r.get("end_x") or not r.get("end_y"):
                continue
            end = (float(r["end_x"]), float(r["end_y"]))
            if r["outcome"] in LEARNED:
                learned.append(end)
            elif r["outcome"] in REJECTED:
                rejected.append(end)
    return learned, rejected


def _plan_view(
    ax: Axes,
    fig: Figure,
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    frames: list[dict[str, str]],
    observations: Path,
    events: list[tuple[float, float, float, str]],
) -> None:
    segments = np.stack([np.column_stack([x[:-1], y[:-1]]), np.column_stack([x[1:], y[1:]])], 1)
    path = LineCollection(
        list(segments),
        cmap="viridis",
        norm=Normalize(0.0, max(float(t[-1]), 1e-9)),
        linewidths=1.8,
        zorder=2,
        label="ground truth (synthetic camera), coloured by time",
    )
    path.set_array((t[:-1] + t[1:]) / 2)  # each segment coloured by its midpoint's time
    ax.add_collection(path)
    bar = fig.colorbar(path, ax=ax, label="time (s)", pad=0.02)
    # Vector, not the raster matplotlib makes of a fine colour scale: sharp in print, and no
    # image in the PDF (whose palette step failed on the demo's figure in the guest: an
    # IndexError in backend_pdf's _writeImg).
    if bar.solids is not None:
        bar.solids.set_rasterized(False)
        bar.solids.set_edgecolor("face")  # no seams between the quads

    seen = [
        (float(f["seen_x"]), float(f["seen_y"]))
        for f in frames
        if f.get("published") == "1" and f.get("seen_x") and f.get("seen_y")
    ]
    if seen:
        sx, sy = np.array(seen[:: math.ceil(len(seen) / MAX_SEEN)]).T
        ax.scatter(sx, sy, s=4, c="tab:orange", alpha=0.5, linewidths=0, zorder=1,
                   label="poses the daemon was sent (noisy)")  # fmt: skip
    learned, rejected = _ends(observations)
    if learned:
        lx, ly = np.array(learned).T
        ax.scatter(lx, ly, s=22, facecolors="none", edgecolors="tab:green", linewidths=0.8,
                   zorder=3, label="transition ends it learned from")  # fmt: skip
    if rejected:
        rx, ry = np.array(rejected).T
        ax.scatter(rx, ry, s=28, marker="x", c="tab:red", linewidths=1.2, zorder=4,
                   label="transition ends it rejected")  # fmt: skip
    ax.plot(x[:1], y[:1], ls="none", marker="s", ms=6, c="black", zorder=5, label="start")
    for _, ex, ey, label in events:
        ax.plot([ex], [ey], ls="none", marker="o", ms=7, mfc="none", mec="tab:red", mew=1.5,
                zorder=6)  # fmt: skip
        # Placed once the figure is laid out (`_spread_labels`).
        ax.annotate(label, (ex, ey), xytext=OFFSETS[0], textcoords="offset points", fontsize=8,
                    color="tab:red", zorder=7, bbox=LABEL_BOX, arrowprops=LEADER)  # fmt: skip

    ax.autoscale_view()  # add_collection does not rescale the axes by itself
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (table units)")
    ax.set_ylabel("y (table units)")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.set_title("plan view", fontsize=10)
    ax.legend(loc="best", fontsize=7.5, framealpha=0.9, markerscale=1.5)


def _against_time(
    ax: Axes,
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    events: list[tuple[float, float, float, str]],
) -> None:
    ax.plot(t, x, lw=1.3, c="tab:blue", label="x")
    ax.plot(t, y, lw=1.3, c="tab:purple", label="y")
    span = max(float(t[-1]), 1e-9)
    last: float | None = None
    row = 0
    for et, _, _, label in events:
        ax.axvline(et, ls="--", lw=0.9, c="tab:red", alpha=0.8)
        # A label closer than a tenth of the run to the one before goes a line higher.
        row = row + 1 if last is not None and et - last < 0.1 * span else 0
        last = et
        ax.annotate(label, (et, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(0, 2 + 10 * row), textcoords="offset points", ha="center",
                    va="bottom", fontsize=8, color="tab:red")  # fmt: skip
    ax.set_xlim(0.0, span)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position (table units)")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.legend(loc="best", fontsize=8, framealpha=0.9)


def trajectory_figure(truth: Path, observations: Path, events: list[tuple[int, str]]) -> Figure:
    """The figure `trajectory_plot` saves: the plan view above, x and y against time below.
    Time zero is the first frame; events are (CLOCK_MONOTONIC ns, label), the frames' clock,
    each marked where the robot truly stood then; events outside the frames' span (e.g. a fault
    whose time is unknown, 0) cannot be placed and are left out."""
    _, frames = read_truth(truth)
    if not frames:
        raise ValueError(f"no frames in {truth}")
    t_ns = np.array([int(f["t_ns"]) for f in frames], dtype=np.int64)
    t = (t_ns - t_ns[0]) / 1e9
    x = np.array([float(f["x"]) for f in frames])
    y = np.array([float(f["y"]) for f in frames])
    placed = [
        (et, float(np.interp(et, t, x)), float(np.interp(et, t, y)), label)
        for et, label in sorted(((n - int(t_ns[0])) / 1e9, label) for n, label in events)
        if 0.0 <= et <= t[-1]
    ]

    fig = Figure(figsize=(7, 8), layout="constrained")
    fig.suptitle("softgait demo: the robot on the table")
    top, bottom = fig.subplots(2, 1, height_ratios=(3, 2))
    _plan_view(top, fig, t, x, y, frames, observations, placed)
    _against_time(bottom, t, x, y, placed)
    _spread_labels(fig, top)
    return fig


def _spread_labels(fig: Figure, ax: Axes) -> None:
    """Moves each event label on `ax` to the first of OFFSETS where it covers no label placed
    before it and not the legend; the layout (equal aspect, constrained) is known only once the
    figure is drawn, so it is drawn first (without rendering)."""
    renderer = FigureCanvasAgg(fig).get_renderer()  # type: ignore[no-untyped-call]
    fig.draw_without_rendering()
    legend = ax.get_legend()
    taken = []
    if legend:
        box = legend.get_window_extent(renderer)
        # Held where "best" put it now: left to itself it would be chosen again at each save,
        # after the labels were placed clear of it, and could land on one of them.
        legend.set_loc(tuple(ax.transAxes.inverted().transform((box.x0, box.y0))))
        taken.append(box)
    for ann in (c for c in ax.texts if isinstance(c, Annotation)):
        for i, offset in enumerate(OFFSETS):
            ann.xyann = offset
            box = Text.get_window_extent(ann, renderer)  # the label, not its leader
            if not any(box.overlaps(b) for b in taken) or i == len(OFFSETS) - 1:
                break
        if ann.xyann != OFFSETS[0] and ann.arrow_patch is not None:
            ann.arrow_patch.set_visible(True)
        elif ann.arrow_patch is not None:
            ann.arrow_patch.set_visible(False)
        taken.append(Text.get_window_extent(ann, renderer))


def trajectory_plot(
    truth: Path, observations: Path, out: Path, events: list[tuple[int, str]]
) -> list[Path]:
    """Writes the camera's ground truth (`truth`, its truth CSV) against the daemon's
    observations.csv (`observations`; its markers are left out when it does not exist), with
    `events` marked, to `out` (SVG) and the same figure as PDF beside it; returns both paths."""
    fig = trajectory_figure(truth, observations, events)
    written = [out, out.with_suffix(".pdf")]
    # Text stays text: searchable, and editable in the SVG; TrueType in the PDF, which
    # publishers ask for (Type 3, matplotlib's default, many refuse).
    with mpl.rc_context({"svg.fonttype": "none", "pdf.fonttype": 42}):
        for path in written:
            fig.savefig(path)
    return written
