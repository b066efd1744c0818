"""The ArUco tracker on synthetic images rendered with OpenCV at known poses, clean and degraded
the way a webcam degrades them (a hidden reference, a nudged camera, lens distortion, blur, noise).

Tolerance: 1.0 table unit (mm here) in position and 1.0 degree in heading, for a 40 mm marker on a
600 x 400 mm table seen at an angle by a 1280 x 800 camera (measured: about 0.3 mm / 0.8 deg worst;
bench/tracker.py measures every condition, vision-bridge/README.md has the figures).
"""

import math
import subprocess
import sys
from collections.abc import Callable, Collection, Iterable, Sequence
from functools import cache
from pathlib import Path

import cv2
import numpy as np
import pytest

from softgait_vision import PoseSubscriber, Received, synth
from softgait_vision.aruco import (
    ArucoConfigError,
    ArucoTracker,
    NoPose,
    NoPoseReason,
    Reference,
    TableMeasurement,
    driver_capture_ns,
    render_scene,
)
from softgait_vision.calibration import CameraCalibration

# An image or a matrix, as OpenCV takes and returns them.
Image = np.ndarray
POS_TOL = 1.0
DEG_TOL = 1.0
SIZE = (1280, 800)
SIDE = 40.0
REFS = [Reference(1, 30, 30), Reference(2, 570, 30), Reference(3, 570, 370), Reference(4, 30, 370)]
REF_ARGS = [a for r in REFS for a in ("--reference", f"{r.marker_id}:{r.x:g}:{r.y:g}")]
# A camera looking down at the table from one side: a real perspective, not just a scale.
TABLE_TO_IMAGE = cv2.getPerspectiveTransform(
    np.array([[0, 0], [600, 0], [600, 400], [0, 400]], dtype=np.float32),
    np.array([[150, 80], [1130, 60], [1240, 760], [40, 740]], dtype=np.float32),
)
K = synth.camera_matrix(SIZE, focal=0.9)


def scene(
    x: float,
    y: float,
    theta: float,
    with_robot: bool = True,
    refs: Sequence[Reference] = REFS,
    view: Image = TABLE_TO_IMAGE,
    hide: Collection[int] = (),
) -> Image:
    markers = [(r.marker_id, r.x, r.y, math.radians(r.angle_deg), SIDE) for r in refs]
    if with_robot:
        markers.append((0, x, y, theta, SIDE))
    image = render_scene(SIZE, view, markers)
    for r in refs:
        if r.marker_id in hide:  # 30 % covered: a cable, glare, the robot parked on it
            image = synth.cover_marker(image, view, r.x, r.y, SIDE)
    return image


def angle_error_deg(a: float, b: float) -> float:
    return abs(math.degrees(math.remainder(a - b, math.tau)))


def random_poses(n: int, seed: int = 3) -> list[tuple[float, float, float]]:
    rng = np.random.default_rng(seed)
    return [
        (rng.uniform(100, 500), rng.uniform(90, 310), rng.uniform(-math.pi, math.pi))
        for _ in range(n)
    ]


def assert_close(
    m: TableMeasurement | NoPose,
    x: float,
    y: float,
    theta: float,
    pos_tol: float = POS_TOL,
    deg_tol: float = DEG_TOL,
) -> TableMeasurement:
    assert isinstance(m, TableMeasurement), f"no pose at {x:.1f}, {y:.1f}: {m}"
    assert math.hypot(m.x - x, m.y - y) < pos_tol, (m, x, y)
    assert angle_error_deg(m.theta, theta) < deg_tol, (m, theta)
    return m


def test_known_poses_are_recovered_within_tolerance() -> None:
    for size in (None, SIDE):  # references by centre, and by their corners
        tracker = ArucoTracker("DICT_4X4_50", 0, REFS, reference_size=size)
        for x, y, theta in random_poses(12):
            m = tracker.measure(scene(x, y, theta))
            m = assert_close(m, x, y, theta)
            assert m.fresh_homography and m.quality == 1.0 and m.references_seen == 4


def test_heading_offset_and_missing_robot() -> None:
    tracker = ArucoTracker("DICT_4X4_50", 0, REFS, heading_offset_deg=90)
    m = tracker.measure(scene(300, 200, 0.0))
    assert isinstance(m, TableMeasurement), m
    assert angle_error_deg(m.theta, math.pi / 2) < DEG_TOL
    m = tracker.measure(scene(0, 0, 0, with_robot=False))
    assert isinstance(m, NoPose) and m.reason is NoPoseReason.NO_ROBOT
    assert "marker 0 not found" in str(m)


def test_a_reference_hidden_from_the_first_frame_costs_nothing_with_corners() -> None:
    """The old tracker never gave a pose here (it needed all four centres)."""
    tracker = ArucoTracker("DICT_4X4_50", 0, REFS, reference_size=SIDE)
    for hidden in (1, 3):
        for x, y, theta in random_poses(4, seed=hidden):
            m = tracker.measure(scene(x, y, theta, hide=(hidden,)))
            m = assert_close(m, x, y, theta)
            assert m.fresh_homography and m.references_seen == 3
    # By centre it cannot work, and it says why instead of looking like "robot not found".
    by_centre = ArucoTracker("DICT_4X4_50", 0, REFS)
    m = by_centre.measure(scene(300, 200, 0.2, hide=(2,)))
    assert isinstance(m, NoPose) and m.reason is NoPoseReason.TOO_FEW_REFERENCES
    assert "3 of 4 seen (ids 1, 3, 4), 4 needed" in m.detail


def test_more_than_four_references_and_a_misplaced_one_left_out() -> None:
    six = [*REFS, Reference(5, 300, 30), Reference(6, 300, 370, angle_deg=90)]
    tracker = ArucoTracker("DICT_4X4_50", 0, six, reference_size=SIDE)
    for x, y, theta in random_poses(4):
        assert_close(tracker.measure(scene(x, y, theta, refs=six, hide=(1, 3, 5))), x, y, theta)
    # Marker 5 was knocked 12 mm from where the config says: named once, left out, no bias.
    moved = [*six[:4], Reference(5, 312, 30), six[5]]
    for x, y, theta in random_poses(3):
        assert_close(tracker.measure(scene(x, y, theta, refs=moved)), x, y, theta, pos_tol=0.6)
    assert len(tracker.warnings) == 1 and tracker.warnings[0].startswith("reference 5 is ")


def test_the_kept_homography_has_an_age_limit() -> None:
    tracker = ArucoTracker("DICT_4X4_50", 0, REFS, reference_size=SIDE, max_homography_age_s=2.0)
    t0 = 10**12
    m = tracker.measure(scene(300, 200, 0.3), t0)
    assert isinstance(m, TableMeasurement) and m.fresh_homography, m
    # Two references covered: too few for a new fit; the last one serves, marked as kept.
    m = tracker.measure(scene(250, 150, -0.4, hide=(1, 3)), t0 + 1_900_000_000)
    m = assert_close(m, 250, 150, -0.4)
    assert not m.fresh_homography and m.quality < 1.0 and m.homography_age_s == pytest.approx(1.9)
    m = tracker.measure(scene(250, 150, -0.4, hide=(1, 3)), t0 + 2_100_000_000)
    assert isinstance(m, NoPose) and m.reason is NoPoseReason.HOMOGRAPHY_TOO_OLD
    assert "2.1 s old (limit 2 s)" in m.detail


def test_a_nudged_camera_with_references_hidden_gives_no_pose_rather_than_a_wrong_one() -> None:
    """The old tracker published poses 3 mm off here, as valid, for ever."""
    tracker = ArucoTracker("DICT_4X4_50", 0, REFS, reference_size=SIDE)
    m = tracker.measure(scene(300, 200, 0.3))
    assert isinstance(m, TableMeasurement) and m.fresh_homography, m
    nudged = synth.nudge(TABLE_TO_IMAGE, 5, 0)
    m = tracker.measure(scene(300, 200, 0.3, view=nudged, hide=(1, 3)))
    assert isinstance(m, NoPose) and m.reason is NoPoseReason.CAMERA_MOVED, m
    # Dropped, not just skipped once: the next such frame has no homography at all.
    m = tracker.measure(scene(300, 200, 0.3, view=nudged, hide=(1, 3)))
    assert isinstance(m, NoPose) and m.reason is NoPoseReason.TOO_FEW_REFERENCES
    # Once enough references are back the new view is fitted and exact again.
    assert_close(tracker.measure(scene(260, 180, 0.1, view=nudged, hide=(1,))), 260, 180, 0.1)


@cache
def distorted_scenes(k1: float) -> list[tuple[tuple[float, float, float], Image]]:
    dist = np.array([[k1, 0.0, 0.0, 0.0, 0.0]])
    return [(p, synth.distort(scene(*p), K, dist)) for p in random_poses(6, seed=11)]


@pytest.mark.parametrize("k1", [-0.05, -0.15])
def test_lens_distortion_is_undistorted_with_a_calibration(k1: float) -> None:
    plain = ArucoTracker("DICT_4X4_50", 0, REFS, reference_size=SIDE)
    calibrated = ArucoTracker(
        "DICT_4X4_50", 0, REFS, reference_size=SIDE,
        calibration=CameraCalibration(K, np.array([[k1, 0, 0, 0, 0]]), SIZE),
    )  # fmt: skip
    plain_err, cal_err = [], []
    for (x, y, theta), image in distorted_scenes(k1):
        m = calibrated.measure(image)
        m = assert_close(m, x, y, theta, pos_tol=0.6)
        cal_err.append(math.hypot(m.x - x, m.y - y))
        m = plain.measure(image)
        if isinstance(m, TableMeasurement):
            plain_err.append(math.hypot(m.x - x, m.y - y))
    # Without it, a bias several times larger (or no pose: the corners fit no homography).
    assert len(plain_err) < 6 or np.median(plain_err) > 2 * np.median(cal_err)


def test_a_calibration_of_another_resolution_is_refused() -> None:
    tracker = ArucoTracker(
        "DICT_4X4_50", 0, REFS, reference_size=SIDE,
        calibration=CameraCalibration(K, np.zeros((1, 5)), (1920, 1080)),
    )  # fmt: skip
    with pytest.raises(ValueError, match="1280x800 frames but the camera calibration was made "):
        tracker.measure(scene(300, 200, 0.0))


@pytest.mark.parametrize(
    "degrade", [lambda im: synth.defocus(im, 4), lambda im: synth.motion_blur(im, 9)],
    ids=["defocus-r4", "motion-9px"],
)  # fmt: skip
def test_blur_keeps_the_heading_within_a_degree(degrade: Callable[[Image], Image]) -> None:
    """The corner refinement is chosen by measurement: SUBPIX, the old one, was 3-4.5 degrees
    off under this much blur."""
    tracker = ArucoTracker("DICT_4X4_50", 0, REFS, reference_size=SIDE)
    found = 0
    for x, y, theta in random_poses(8, seed=5):
        m = tracker.measure(degrade(scene(x, y, theta)))
        if isinstance(m, TableMeasurement):
            found += 1
            assert_close(m, x, y, theta)
    assert found >= 6, f"robot found in {found} of 8 blurred frames"


def test_the_search_starts_near_the_last_pose_and_falls_back_to_the_whole_frame() -> None:
    rng = np.random.default_rng(7)
    tracker = ArucoTracker("DICT_4X4_50", 0, REFS, reference_size=SIDE)
    x, y, theta = 150.0, 120.0, 0.0
    for _ in range(12):  # walking: a few mm a frame
        x, y, theta = x + 6, y + 3, theta + 0.05
        image = synth.sensor_noise(scene(x, y, theta), 10, rng)
        assert_close(tracker.measure(image), x, y, theta)
    assert tracker.stats.roi_frames >= 9, tracker.stats
    # A jump far outside the region (picked up by hand): found in the same frame all the same.
    before = tracker.stats.full_frames
    assert_close(tracker.measure(scene(450, 300, 2.0)), 450, 300, 2.0)
    assert tracker.stats.full_frames == before + 1


def test_bad_tracker_setups() -> None:
    with pytest.raises(ArucoConfigError, match="collinear"):
        ArucoTracker("DICT_4X4_50", 0, [Reference(i, i * 10.0, 0) for i in range(1, 5)])
    with pytest.raises(ArucoConfigError, match="also a reference"):
        ArucoTracker("DICT_4X4_50", 1, REFS)
    with pytest.raises(ArucoConfigError, match="at least 4 reference markers by centre"):
        ArucoTracker("DICT_4X4_50", 0, REFS[:3])
    ArucoTracker("DICT_4X4_50", 0, REFS[:3], reference_size=SIDE)  # three do with corners
    with pytest.raises(ArucoConfigError, match=r"marker ids must be in 0\.\.49"):
        ArucoTracker("DICT_4X4_50", 0, [*REFS[:3], Reference(50, 0, 400)])


def write_video(path: Path, frames: Iterable[Image], fps: float = 60.0) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), fps, SIZE)
    assert writer.isOpened()
    for image in frames:
        writer.write(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
    writer.release()


def run_aruco(service: str, video: Path, *extra: str) -> tuple[list[Received], str]:
    with PoseSubscriber(service) as sub:
        proc = subprocess.Popen(
            [Path(sys.executable).parent / "softgait-vision", "aruco", "--source", video,
             "--service", service, *REF_ARGS, *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        # Receive while it runs: a publisher's samples go with it when it exits.
        got: list[Received] = []
        while proc.poll() is None:
            got += sub.receive(0.05)
        got += sub.drain()
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    return got, err


def test_video_file_through_the_command_publishes_poses_stamped_with_the_files_times(
    tmp_path: Path, service: str
) -> None:
    video = tmp_path / "walk.avi"
    truth = [(150 + 10 * i, 200 + 3 * i, 0.05 * i) for i in range(20)]
    write_video(video, [scene(*p) for p in truth], fps=25.0)
    got, err = run_aruco(service, video, "--reference-size", "40")
    assert "robot found in 20" in err
    # Most arrive (the subscriber keeps the newest 16 if this test process stalls).
    assert len(got) >= 10, f"{len(got)} of 20 poses arrived"
    for r in got:
        x, y, theta = truth[r.pose.sequence]
        assert r.pose.valid
        assert math.hypot(r.pose.x - x, r.pose.y - y) < POS_TOL
        assert angle_error_deg(r.pose.theta, theta) < DEG_TOL
    # Capture times are the frames' own (40 ms apart exactly), not when each was read, and
    # never after the pose was sent.
    first = got[0].pose
    for r in got:
        frames_apart = r.pose.sequence - first.sequence
        assert r.pose.capture_ns - first.capture_ns == pytest.approx(frames_apart * 40e6, abs=1e3)
        assert r.pose.capture_ns <= r.pose.publish_ns


def test_the_command_says_why_frames_have_no_pose(tmp_path: Path, service: str) -> None:
    video = tmp_path / "trouble.avi"
    frames = (
        [scene(300, 200, 0.0)] * 3
        + [scene(0, 0, 0, with_robot=False)] * 3  # the robot picked up
        + [scene(300, 200, 0.0, hide=(1, 2, 3))] * 3  # three references covered: kept H serves
        + [scene(300, 200, 0.0)] * 2
    )
    write_video(video, frames)
    got, err = run_aruco(service, video, "--reference-size", "40")
    assert "frame 4: no pose: robot marker not seen: marker 0 not found" in err, err
    assert "frame 7: pose again after 3 frames without" in err, err
    assert "11 frames, robot found in 8; without a pose: 3 no_robot" in err, err
    assert sum(1 for r in got if not r.pose.valid) <= 3

    # Without --reference-size, one covered reference from the start: said, not silent.
    video = tmp_path / "covered.avi"
    write_video(video, [scene(300, 200, 0.0, hide=(4,))] * 4)
    got, err = run_aruco(service, video)
    assert "no --reference-size" in err
    assert "frame 1: no pose: too few reference markers seen" in err, err
    assert "3 of 4 seen (ids 1, 2, 3), 4 needed" in err
    assert "robot found in 0; without a pose: 4 too_few_references" in err


def test_calibrate_a_charuco_board_video_then_track_with_it(tmp_path: Path) -> None:
    """The calibrate command on views of a printed board through a k1 = -0.05 lens; the file it
    writes is OpenCV's, reads back, and takes the tracker back to its undistorted accuracy."""
    from softgait_vision.calibration import BoardSpec

    dist = np.array([[-0.05, 0.0, 0.0, 0.0, 0.0]])
    board = BoardSpec(7, 5, 30.0, 22.0).board().generateImage((700, 500), marginSize=0)
    rng = np.random.default_rng(1)
    views = []
    for _ in range(12):
        r = synth.rotation(rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(-20, 20))
        centre = np.array([rng.uniform(-120, 120), rng.uniform(-80, 80), rng.uniform(380, 480)])
        views.append(synth.distort(synth.planar_view(board, 0.3, SIZE, K, r, centre), K, dist))
    video = tmp_path / "board.avi"
    write_video(video, [*views, scene(300, 200, 0)], fps=10)  # the last frame: no board
    out = tmp_path / "camera.yaml"
    cli = [str(Path(sys.executable).parent / "softgait-vision"), "calibrate"]
    done = subprocess.run(
        [*cli, "--source", str(video), "--board", "7x5", "--square", "30", "--marker", "22",
         "--output", str(out)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "12 views of 13 frames" in done.stderr and f"wrote {out}" in done.stderr
    cal = CameraCalibration.load(out)
    assert cal.image_size == SIZE and cal.rms_px is not None and cal.rms_px < 0.5
    assert cal.camera_matrix[0, 0] == pytest.approx(K[0, 0], rel=0.01)
    assert cal.camera_matrix[:2, 2] == pytest.approx(K[:2, 2], abs=3)
    tracker = ArucoTracker("DICT_4X4_50", 0, REFS, reference_size=SIDE, calibration=cal)
    for (x, y, theta), image in distorted_scenes(-0.05):
        assert_close(tracker.measure(image), x, y, theta, pos_tol=0.6)

    # No board in view: a clear error, and no file the tracker would then refuse.
    empty = tmp_path / "empty.avi"
    write_video(empty, [scene(300, 200, 0)] * 3, fps=10)
    done = subprocess.run(
        [*cli, "--source", str(empty), "--output", str(tmp_path / "none.yaml")],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert "found (>= 8 corners) in 0 of 3 frames" in done.stderr, done.stderr
    assert not (tmp_path / "none.yaml").exists() and list(tmp_path.glob(".*tmp*")) == []


def test_bad_calibration_files_are_refused_with_the_reason(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("%YAML:1.0\n---\nimage_width: 1280\n")
    with pytest.raises(ValueError, match=r"bad\.yaml: no camera_matrix"):
        CameraCalibration.load(bad)
    bad.write_text("not: [yaml")
    with pytest.raises(ValueError, match=r"bad\.yaml\(1\): Missing"):
        CameraCalibration.load(bad)
    with pytest.raises(ValueError, match="no such file"):
        CameraCalibration.load(tmp_path / "missing.yaml")
    with pytest.raises(ValueError, match="distortion_coefficients must be"):
        CameraCalibration(K, np.array([[0.1, float("nan"), 0, 0, 0]]))


def test_v4l2_driver_timestamps_are_used_when_on_the_monotonic_clock() -> None:
    """A V4L2 frame's buffer timestamp (OpenCV's POS_MSEC) is its capture time when it is
    plausibly CLOCK_MONOTONIC; measured on vivid in the guest (README): queued frames are
    0.4-0.8 s older than read() says."""
    read_ns = 3_600_000_000_000  # an hour of uptime
    assert driver_capture_ns(3_599_600.0, read_ns) == read_ns - 400_000_000  # 400 ms queued
    assert driver_capture_ns(3_600_030.0, read_ns) == read_ns  # stamped just ahead: clamped
    assert driver_capture_ns(1_700_000_000_000.0, read_ns) is None  # wall clock, not monotonic
    assert driver_capture_ns(3_590_000.0, read_ns) is None  # 10 s old: not this clock either
    assert driver_capture_ns(0.0, read_ns) is None  # no stamp (OpenCV's first frame)
    assert driver_capture_ns(float("nan"), read_ns) is None
