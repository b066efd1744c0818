"""The demo's trajectory figure (harness.plots) on a synthetic run: the camera's truth CSV as its
own writer writes it, and the daemon's observations.csv."""

import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.text import Annotation, Text

from harness.plots import trajectory_figure, trajectory_plot
from softgait_vision.rewards import Pose2
from softgait_vision.sim import Transition, TruthWriter

T0_NS = 5_000_000_000  # CLOCK_MONOTONIC: nowhere near zero
FRAME_NS = 33_000_000  # a 30 Hz camera
EVENTS = [(T0_NS + 2_000_000_000, "limb 2 fails"), (T0_NS + 7_000_000_000, "limb 2 back")]
OBSERVATIONS_HEADER = (
    "ended_ns,generation,from,to,walk_pos,seconds,start_capture_ns,start_x,start_y,"
    "start_theta_deg,end_capture_ns,end_x,end_y,end_theta_deg,dx,dy,dtheta_deg,outcome,sigmas,"
    "switch_spread_ms,via,via_ms"
)


def write_walk(truth: Path, observations: Path | None, frames: int = 300) -> None:
    """A robot walking in +x, 0.1 per frame with a little sideways wander; the camera publishes
    noisy poses of most frames; a transition every 30 frames, its end in `observations`."""
    rng = np.random.default_rng(1)
    ends: list[tuple[int, float, float, str]] = []
    with truth.open("w", newline="") as f:
        writer = TruthWriter(f)
        for i in range(frames):
            t_ns = T0_NS + i * FRAME_NS
            pose = Pose2(0.1 * i, 0.5 * math.sin(i / 40), 0.0)
            seen = None
            if i % 5:  # some frames the camera does not publish
                noisy = Pose2(pose.x + rng.normal(0, 0.05), pose.y + rng.normal(0, 0.05), 0.0)
                seen = (noisy, False)
            writer.frame(t_ns, "100", pose, i, seen)
            if i and i % 30 == 0:
                writer.transition(Transition(t_ns, "000", "100", None, pose))
                ends.append((t_ns, pose.x + 0.03, pose.y - 0.02, "learned"))
    ends[3] = (ends[3][0], ends[3][1] + 1.5, ends[3][2], "rejected")
    ends.append((ends[-1][0], 0.0, 0.0, "no_pose"))  # no end pose: not drawn
    if observations is not None:
        lines = [OBSERVATIONS_HEADER]
        for t_ns, x, y, outcome in ends:
            end = f"{x:.6f},{y:.6f},0.0" if outcome != "no_pose" else ",,"
            lines.append(f"{t_ns},1,000,100,0,1.0,{t_ns - FRAME_NS},0,0,0,{t_ns},{end},"
                         f"0.1,0,0,{outcome},,0.5,,")  # fmt: skip
        observations.write_text("\n".join(lines) + "\n")


def test_writes_svg_and_pdf_with_axes_time_and_events(tmp_path: Path) -> None:
    truth, observations = tmp_path / "truth.csv", tmp_path / "observations.csv"
    write_walk(truth, observations)
    written = trajectory_plot(truth, observations, tmp_path / "trajectory.svg", EVENTS)
    assert written == [tmp_path / "trajectory.svg", tmp_path / "trajectory.pdf"]
    for path in written:
        assert path.stat().st_size > 0
    svg = written[0].read_text()
    ET.fromstring(svg)  # well-formed XML
    labels = ["x (table units)", "y (table units)", "time (s)", "position (table units)"]
    for text in [*labels, "softgait demo: the robot on the table", *(e for _, e in EVENTS)]:
        assert text in svg, text
    assert written[1].read_bytes().startswith(b"%PDF")


def test_without_observations_still_plots(tmp_path: Path) -> None:
    truth = tmp_path / "truth.csv"
    write_walk(truth, None)
    written = trajectory_plot(truth, tmp_path / "absent.csv", tmp_path / "t.svg", EVENTS)
    assert all(p.stat().st_size > 0 for p in written)
    assert "time (s)" in written[0].read_text()


def test_truth_without_frames_names_the_file(tmp_path: Path) -> None:
    truth = tmp_path / "truth.csv"
    with truth.open("w", newline="") as f:
        TruthWriter(f).transition(Transition(T0_NS, "000", "100", None, Pose2()))
    with pytest.raises(ValueError, match=re.escape(f"no frames in {truth}")):
        trajectory_plot(truth, tmp_path / "observations.csv", tmp_path / "t.svg", EVENTS)
    assert not (tmp_path / "t.svg").exists()


def test_events_at_one_place_keep_their_labels_apart(tmp_path: Path) -> None:
    # A fault, a repair and a goal given while the robot stood: three marks on one spot.
    truth = tmp_path / "truth.csv"
    write_walk(truth, None)
    at = T0_NS + 4_000_000_000
    events = [(at, "limb 2 fails"), (at + 1, "limb 2 back"), (at + 2, "goto"), (at + 3, "stop")]
    fig = trajectory_figure(truth, tmp_path / "absent.csv", events)
    renderer = FigureCanvasAgg(fig).get_renderer()  # type: ignore[no-untyped-call]
    fig.draw_without_rendering()
    plan = fig.axes[0]
    # The labels' own boxes (an Annotation's extent includes its leader).
    boxes = [Text.get_window_extent(a, renderer) for a in plan.texts if isinstance(a, Annotation)]
    assert len(boxes) == len(events)
    legend = plan.get_legend()
    assert legend is not None
    boxes.append(legend.get_window_extent(renderer))  # and none covers the legend
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert not a.overlaps(b), (a, b)
