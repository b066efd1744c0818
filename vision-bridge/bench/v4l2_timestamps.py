"""Driver buffer timestamps against read() on a real V4L2 device: how much older a frame is than
stamping it at read() says. A script run by hand (not a test). Without a camera, the kernel's
vivid test driver is a real V4L2 device; in the vcan guest (tests/vm), whose kernel is Debian's:

    .venv/bin/python vision-bridge/bench/v4l2_timestamps.py [--device /dev/video0]
        [--frames 60] [--work-ms 0,100]

For each --work-ms, a consumer that spends that long per frame (a tracker that cannot keep up
lets frames queue in the driver) reads --frames frames through softgait_vision.aruco.FrameSource,
which stamps each with the driver's timestamp when it is on CLOCK_MONOTONIC.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from softgait_vision.aruco import FrameSource


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="/dev/video0")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--work-ms", default="0,100")
    args = ap.parse_args()
    print("| consumer work per frame | fps | stamps | read - capture ms: median | p90 | worst |")
    print("|---|---|---|---|---|---|")
    for work_ms in (float(w) for w in args.work_ms.split(",")):
        cam = FrameSource(args.device, print)
        fps = cam.cap.get(cv2.CAP_PROP_FPS)
        for _ in range(args.frames):
            if cam.read() is None:
                break
            if work_ms:
                time.sleep(work_ms / 1000)
        cam.release()
        lag = np.array(cam.read_minus_capture_ns[1:]) / 1e6  # the first has no driver stamp
        print(
            f"| {work_ms:g} ms | {fps:g} | {cam.stamp_kind} | {np.median(lag):.1f} | "
            f"{np.percentile(lag, 90):.1f} | {lag.max():.1f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
