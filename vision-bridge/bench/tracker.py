"""The ArUco tracker under webcam conditions: detection rate, position and heading error (median,
worst), ms per frame, at 720p and 1080p. A script run by hand, not a test (the machine is shared
and its timings noisy); vision-bridge/README.md reports its figures.

    .venv/bin/python vision-bridge/bench/tracker.py [--frames 40] [--sizes 720,1080]
        [--only refinement,conditions,roi,marker-size,timestamps]

Scenes are rendered as the tests render them: a 600 x 400 mm table seen at an angle, four 40 mm
reference markers near its corners, the robot's 40 mm marker walking a smooth path over the table
(so the region-of-interest search is exercised as on a real walk). Each condition then degrades
the frames the way a webcam would.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections import Counter
from collections.abc import Callable

import numpy as np

from softgait_vision import synth
from softgait_vision.aruco import (
    CORNER_REFINEMENTS,
    ArucoTracker,
    NoPose,
    Reference,
)
from softgait_vision.calibration import CameraCalibration

SIDE = 40.0
REFS = [Reference(1, 30, 30), Reference(2, 570, 30), Reference(3, 570, 370), Reference(4, 30, 370)]
SIZES = {720: (1280, 720), 1080: (1920, 1080)}

Degrade = Callable[[np.ndarray, int], np.ndarray]  # (image, frame index) -> image


def path(n: int, seed: int = 1) -> list[tuple[float, float, float]]:
    """A smooth walk over the table: a few mm and a few degrees a frame."""
    rng = np.random.default_rng(seed)
    x, y, theta = 150.0, 130.0, rng.uniform(-math.pi, math.pi)
    out = []
    for _ in range(n):
        heading = theta + rng.normal(0, 0.3)
        x = float(np.clip(x + 5 * math.cos(heading), 90, 510))
        y = float(np.clip(y + 5 * math.sin(heading), 90, 310))
        theta = float(math.remainder(theta + rng.normal(0, 0.08), math.tau))
        out.append((x, y, theta))
    return out


class Scenes:
    def __init__(self, size: tuple[int, int], n: int, side: float = SIDE) -> None:
        self.size = size
        self.view = synth.table_view(size)
        self.k = synth.camera_matrix(size, focal=0.9)
        self.truth = path(n)
        self.side = side
        self._base: dict[bytes, np.ndarray] = {}

    def frame(
        self, i: int, view: np.ndarray | None = None, hide: tuple[int, ...] = ()
    ) -> np.ndarray:
        view = self.view if view is None else view
        key = view.tobytes() + bytes(hide)
        base = self._base.get(key)
        if base is None:
            base = synth.render_scene(
                self.size, view, [(r.marker_id, r.x, r.y, 0.0, SIDE) for r in REFS]
            )
            for r in REFS:
                if r.marker_id in hide:
                    base = synth.cover_marker(base, view, r.x, r.y, SIDE)
            self._base[key] = base
        x, y, theta = self.truth[i]
        return synth.render_scene(self.size, view, [(0, x, y, theta, self.side)], base=base)


def run(
    scenes: Scenes,
    frames: list[np.ndarray],
    tracker: ArucoTracker,
    *,
    bad_mm: float = 1.0,
) -> dict[str, object]:
    pos, head, ms = [], [], []
    reasons: Counter[str] = Counter()
    wrong = 0
    t_ns = 10**12
    for i, image in enumerate(frames):
        t_ns += 33_000_000
        t0 = time.perf_counter()
        m = tracker.measure(image, t_ns)
        ms.append((time.perf_counter() - t0) * 1e3)
        if isinstance(m, NoPose):
            reasons[m.reason.name.lower()] += 1
            continue
        x, y, theta = scenes.truth[i]
        e = math.hypot(m.x - x, m.y - y)
        pos.append(e)
        head.append(abs(math.degrees(math.remainder(m.theta - theta, math.tau))))
        wrong += e > bad_mm
    return {
        "rate": len(pos) / len(frames),
        "pos": (float(np.median(pos)), max(pos)) if pos else None,
        "head": (float(np.median(head)), max(head)) if head else None,
        "ms": float(np.median(ms)),
        "wrong": wrong,
        "reasons": ", ".join(f"{n} {r}" for r, n in reasons.most_common()),
        "roi": tracker.stats.roi_frames,
    }


def row(name: str, r: dict[str, object]) -> str:
    def pair(v: object) -> str:
        return "-" if v is None else f"{v[0]:.2f} / {v[1]:.2f}"  # type: ignore[index]

    return (
        f"| {name} | {100 * r['rate']:.0f} % | {pair(r['pos'])} | {pair(r['head'])} | "  # type: ignore[operator]
        f"{r['ms']:.1f} | {r['wrong']} | {r['reasons'] or '-'} |"
    )


HEADER = (
    "| condition | pose | position mm (median / worst) | heading deg (median / worst) | "
    "ms/frame | valid but > 1 mm off | frames without a pose |\n|---|---|---|---|---|---|---|"
)


def conditions(s: Scenes) -> dict[str, tuple[Degrade, dict[str, object]]]:
    rng = np.random.default_rng(5)
    k = s.k
    d05 = np.array([[-0.05, 0, 0, 0, 0]])
    d15 = np.array([[-0.15, 0, 0, 0, 0]])
    nudged = synth.nudge(s.view, 5, 0)
    cal05: dict[str, object] = {"calibration": CameraCalibration(k, d05, s.size)}
    cal15: dict[str, object] = {"calibration": CameraCalibration(k, d15, s.size)}

    def nudge_frame(im: np.ndarray, i: int) -> np.ndarray:
        # Good frames first, then the camera knocked 5 px with two references covered.
        return im if i < 5 else s.frame(i, view=nudged, hide=(1, 3))

    return {
        "clean": (lambda im, i: im, {}),
        "reference 1 30 % covered from the start": (lambda im, i: s.frame(i, hide=(1,)), {}),
        "camera nudged 5 px, refs 1 and 3 covered (after 5 good frames)": (nudge_frame, {}),
        "lens k1 = -0.05, no calibration": (lambda im, i: synth.distort(im, k, d05), {}),
        "lens k1 = -0.05, calibrated": (lambda im, i: synth.distort(im, k, d05), cal05),
        "wide lens k1 = -0.15, no calibration": (lambda im, i: synth.distort(im, k, d15), {}),
        "wide lens k1 = -0.15, calibrated": (lambda im, i: synth.distort(im, k, d15), cal15),
        "defocus radius 4 px": (lambda im, i: synth.defocus(im, 4), {}),
        "defocus radius 6 px": (lambda im, i: synth.defocus(im, 6), {}),
        "motion blur 9 px": (lambda im, i: synth.motion_blur(im, 9), {}),
        "motion blur 15 px": (lambda im, i: synth.motion_blur(im, 15), {}),
        "sensor noise sigma 10": (lambda im, i: synth.sensor_noise(im, 10, rng), {}),
        "JPEG quality 30": (lambda im, i: synth.jpeg(im, 30), {}),
    }


def tracker(**kw: object) -> ArucoTracker:
    return ArucoTracker("DICT_4X4_50", 0, REFS, reference_size=SIDE, **kw)  # type: ignore[arg-type]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--sizes", default="720,1080")
    ap.add_argument("--only", default="refinement,conditions,roi,marker-size,timestamps")
    args = ap.parse_args()
    parts = set(args.only.split(","))
    print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    for height in (int(h) for h in args.sizes.split(",")):
        s = Scenes(SIZES[height], args.frames)
        clean = [s.frame(i) for i in range(args.frames)]
        conds = conditions(s)
        if "refinement" in parts:
            print(f"\n### {height}p: corner refinement\n\n{HEADER}")
            for name in ("clean", "defocus radius 4 px", "motion blur 9 px"):
                degrade, _ = conds[name]
                frames = [degrade(im, i) for i, im in enumerate(clean)]
                for method in CORNER_REFINEMENTS:
                    r = run(s, frames, tracker(corner_refinement=method))
                    print(row(f"{name}, {method}", r), flush=True)
        if "conditions" in parts:
            print(f"\n### {height}p: conditions (contour refinement, ROI search)\n\n{HEADER}")
            for name, (degrade, kw) in conds.items():
                frames = [degrade(im, i) for i, im in enumerate(clean)]
                print(row(name, run(s, frames, tracker(**kw))), flush=True)
        if "roi" in parts:
            print(f"\n### {height}p: region-of-interest search against the whole frame\n\n{HEADER}")
            for name in ("clean", "sensor noise sigma 10"):
                degrade, _ = conds[name]
                frames = [degrade(im, i) for i, im in enumerate(clean)]
                for roi in (False, True):
                    t = tracker(roi=roi)
                    r = run(s, frames, t)
                    label = f"{name}, {'ROI first' if roi else 'whole frame'}"
                    print(row(f"{label} ({t.stats.roi_frames} ROI frames)", r), flush=True)
        if "marker-size" in parts:
            print(f"\n### {height}p: robot marker size (references 40 mm)\n\n{HEADER}")
            for side in (15.0, 20.0, 30.0, 40.0, 50.0):
                ms = Scenes(SIZES[height], args.frames, side=side)
                px = side * np.linalg.norm(ms.view[:2, 0]) / ms.view[2, 2]  # rough px per side
                for name in ("clean", "defocus radius 4 px", "motion blur 9 px"):
                    degrade, _ = conditions(ms)[name]
                    frames = [degrade(ms.frame(i), i) for i in range(args.frames)]
                    print(row(f"{side:g} mm (~{px:.0f} px), {name}", run(ms, frames, tracker())))
    if "timestamps" in parts:
        timestamps(args.frames)
    print(f"\nload average at end: {os.getloadavg()[0]:.1f}")


def timestamps(n: int) -> None:
    """What stamping at read() would hide: a video file played like a camera (at its own 30 fps)
    through the tracker, with each frame's capture time from the file against when read()
    returned it. Clean 720p frames keep up; noisy 1080p ones fall behind."""
    import tempfile
    from pathlib import Path

    import cv2

    from softgait_vision.aruco import FrameSource

    print("\n### capture time (the file's) to read() return, video file at 30 fps\n")
    print("| frames | tracker ms/frame (median) | read - capture ms: median | p90 | worst |")
    print("|---|---|---|---|---|")
    for height, sigma in ((720, 0), (1080, 10)):
        s = Scenes(SIZES[height], n)
        rng = np.random.default_rng(2)
        with tempfile.TemporaryDirectory() as tmp:
            video = Path(tmp) / "walk.avi"
            w = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, s.size)
            for i in range(n):
                im = s.frame(i)
                im = synth.sensor_noise(im, sigma, rng) if sigma else im
                w.write(cv2.cvtColor(im, cv2.COLOR_GRAY2BGR))
            w.release()
            cam = FrameSource(str(video), print)
            t = tracker()
            ms = []
            while (got := cam.read()) is not None:
                t0 = time.perf_counter()
                t.measure(got[0], got[1])
                ms.append((time.perf_counter() - t0) * 1e3)
            cam.release()
        lag = np.array(cam.read_minus_capture_ns) / 1e6
        label = f"{height}p" + (f", noise sigma {sigma}" if sigma else ", clean")
        print(
            f"| {label} | {np.median(ms):.1f} | {np.median(lag):.1f} | "
            f"{np.percentile(lag, 90):.1f} | {lag.max():.1f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
