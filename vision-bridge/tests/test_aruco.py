"""The ArUco tracker on synthetic images rendered with OpenCV at known poses.

Tolerance: 1.0 table unit (mm here) in position and 1.0 degree in heading, for a 40 mm marker on a
600 x 400 mm table seen at an angle by a 1280 x 800 camera (measured: about 0.4 mm / 0.5 deg worst).
"""

import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from softgait_vision import PoseSubscriber
from softgait_vision.aruco import ArucoConfigError, ArucoTracker, Reference, render_scene

POS_TOL = 1.0
DEG_TOL = 1.0
SIZE = (1280, 800)
REFS = [Reference(1, 30, 30), Reference(2, 570, 30), Reference(3, 570, 370), Reference(4, 30, 370)]
# A camera looking down at the table from one side: a real perspective, not just a scale.
TABLE_TO_IMAGE = cv2.getPerspectiveTransform(
    np.float32([[0, 0], [600, 0], [600, 400], [0, 400]]),
    np.float32([[150, 80], [1130, 60], [1240, 760], [40, 740]]),
)


def scene(x, y, theta, with_robot=True, refs=REFS):
    markers = [(r.marker_id, r.x, r.y, 0.0, 40.0) for r in refs]
    if with_robot:
        markers.append((0, x, y, theta, 40.0))
    return render_scene(SIZE, TABLE_TO_IMAGE, markers)


def angle_error_deg(a, b):
    return abs(math.degrees(math.remainder(a - b, math.tau)))


def test_known_poses_are_recovered_within_tolerance():
    tracker = ArucoTracker("DICT_4X4_50", 0, REFS)
    rng = np.random.default_rng(3)
    for _ in range(25):
        x, y, theta = rng.uniform(100, 500), rng.uniform(90, 310), rng.uniform(-math.pi, math.pi)
        m = tracker.measure(scene(x, y, theta))
        assert m is not None, f"robot not found at {x:.1f}, {y:.1f}"
        assert math.hypot(m.x - x, m.y - y) < POS_TOL
        assert angle_error_deg(m.theta, theta) < DEG_TOL
        assert m.fresh_homography and m.quality == 1.0


def test_heading_offset_and_missing_robot():
    tracker = ArucoTracker("DICT_4X4_50", 0, REFS, heading_offset_deg=90)
    m = tracker.measure(scene(300, 200, 0.0))
    assert angle_error_deg(m.theta, math.pi / 2) < DEG_TOL
    assert tracker.measure(scene(0, 0, 0, with_robot=False)) is None


def test_a_hidden_reference_keeps_the_last_homography():
    tracker = ArucoTracker("DICT_4X4_50", 0, REFS)
    assert tracker.measure(scene(300, 200, 0.3)) is not None
    m = tracker.measure(scene(250, 150, -0.4, refs=REFS[:3]))
    assert m is not None and not m.fresh_homography and m.quality < 1.0
    assert math.hypot(m.x - 250, m.y - 150) < POS_TOL


def test_bad_tracker_setups():
    with pytest.raises(ArucoConfigError, match="collinear"):
        ArucoTracker("DICT_4X4_50", 0, [Reference(i, i * 10.0, 0) for i in range(1, 5)])
    with pytest.raises(ArucoConfigError, match="also a reference"):
        ArucoTracker("DICT_4X4_50", 1, REFS)


def test_video_file_through_the_command_publishes_poses(tmp_path, service):
    video = tmp_path / "walk.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 60.0, SIZE)
    assert writer.isOpened()
    truth = [(150 + 10 * i, 200 + 3 * i, 0.05 * i) for i in range(20)]
    for x, y, theta in truth:
        writer.write(cv2.cvtColor(scene(x, y, theta), cv2.COLOR_GRAY2BGR))
    writer.release()
    with PoseSubscriber(service) as sub:
        proc = subprocess.Popen(
            [
                Path(sys.executable).parent / "softgait-vision",
                "aruco",
                "--source",
                video,
                "--service",
                service,
                "--reference",
                "1:30:30",
                "--reference",
                "2:570:30",
                "--reference",
                "3:570:370",
                "--reference",
                "4:30:370",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        # Receive while it runs: a publisher's samples go with it when it exits.
        got = []
        while proc.poll() is None:
            got += sub.receive(0.05)
        got += sub.drain()
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "robot found in 20" in err
    # Most arrive (the subscriber keeps the newest 16 if this test process stalls).
    assert len(got) >= 10, f"{len(got)} of 20 poses arrived"
    for r in got:
        x, y, theta = truth[r.pose.sequence]
        assert r.pose.valid
        assert math.hypot(r.pose.x - x, r.pose.y - y) < POS_TOL
        assert angle_error_deg(r.pose.theta, theta) < DEG_TOL
