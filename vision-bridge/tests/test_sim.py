"""The synthetic camera end to end on python-can's virtual bus, with real iceoryx2 publishing."""

import csv
import io
import itertools
import math
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import can
import pytest
from test_ground_truth import PAPER, expected_pose

from softgait_vision import FLAG_SIMULATED, PosePublisher, PoseSubscriber, Received
from softgait_vision.protocol import Status, encode_status
from softgait_vision.rewards import RewardTable
from softgait_vision.sim import (
    DEFAULT_LIMBS,
    CameraModel,
    GroundTruth,
    SimConfigError,
    SurfaceChange,
    SyntheticCamera,
    TruthWriter,
    limbs_from_robot_config,
    publisher_sink,
)

REPO = Path(__file__).resolve().parents[2]


def send_state(bus: can.BusABC, state: str, node: int = 1) -> None:
    """What a board reports every status period: one frame per channel."""
    for ch, bit in enumerate(state):
        can_id, data = encode_status(Status(node, ch, 0, 0, 0, 25.0, bit == "1", ()))
        bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))


def start_camera(cam: SyntheticCamera) -> threading.Thread:
    thread = threading.Thread(target=cam.run, daemon=True)
    thread.start()
    return thread


def test_status_frames_on_the_virtual_bus_move_the_published_pose(
    service: str, tmp_path: Path
) -> None:
    channel = f"vcan-{uuid.uuid4().hex[:8]}"
    table = RewardTable.from_csv(PAPER)
    board = can.Bus(interface="virtual", channel=channel)
    camera_bus = can.Bus(interface="virtual", channel=channel)
    # A wide window: a loaded machine may delay the camera thread between two frames of a burst.
    truth = GroundTruth(table, DEFAULT_LIMBS, coincidence_ms=60)
    truth_csv = tmp_path / "truth.csv"
    with (
        PoseSubscriber(service) as sub,
        PosePublisher(service) as pub,
        open(truth_csv, "w", newline="") as f,
    ):
        cam = SyntheticCamera(
            camera_bus,
            truth,
            CameraModel(rate_hz=100.0),
            publisher_sink(pub),
            truth_writer=TruthWriter(f),
        )
        thread = start_camera(cam)
        # A gait with a staggered change: 011 -> 000 reported limb 2 first, then limb 3 0.2 s later.
        script = ["000", "100", "110", "111", "011", "001", "000"]
        for state in script:
            for _ in range(10):  # a status period of 20 ms, 200 ms per state
                send_state(board, state)
                time.sleep(0.02)
        time.sleep(0.1)
        cam.stop()
        thread.join(5)
        poses = sub.drain()
    board.shutdown()
    camera_bus.shutdown()
    assert [(t.from_state, t.to_state) for t in truth.transitions] == list(
        itertools.pairwise(script)
    )
    x, y, th = expected_pose(table, script)
    assert (truth.pose.x, truth.pose.y) == pytest.approx((x, y))
    assert math.degrees(truth.pose.theta) == pytest.approx(th)
    # The camera (no noise) shows the truth; the newest published pose is the final one.
    last = poses[-1].pose
    assert (last.x, last.y, math.degrees(last.theta)) == pytest.approx((x, y, th))
    assert last.flags & FLAG_SIMULATED and last.valid
    rows = list(csv.DictReader(truth_csv.open()))
    assert [r["to"] for r in rows if r["kind"] == "transition"] == script[1:]
    frames = [r for r in rows if r["kind"] == "frame"]
    assert len(frames) > 50 and all(r["published"] == "1" for r in frames)
    # Frames advance at ~100 Hz with consecutive sequence numbers.
    seqs = [int(r["seq"]) for r in frames]
    assert seqs == list(range(len(seqs)))


def test_noise_dropouts_outliers_latency_and_surface_change(service: str) -> None:
    channel = f"vcan-{uuid.uuid4().hex[:8]}"
    table = RewardTable.from_csv(PAPER)
    ice = RewardTable(
        3, {k: type(v)(v.dx * 0.5, v.dy, v.dtheta_deg) for k, v in table.arcs.items()}, "half-dx"
    )
    board = can.Bus(interface="virtual", channel=channel)
    camera_bus = can.Bus(interface="virtual", channel=channel)
    truth = GroundTruth(table, DEFAULT_LIMBS, coincidence_ms=25, initial="000")
    model = CameraModel(
        rate_hz=120.0,
        noise_xy=0.01,
        noise_theta_deg=0.1,
        latency_ms=30.0,
        dropout=0.2,
        outlier_rate=0.05,
        outlier_distance=50.0,
        seed=7,
    )
    log = io.StringIO()
    with PoseSubscriber(service) as sub, PosePublisher(service) as pub:
        cam = SyntheticCamera(
            camera_bus,
            truth,
            model,
            publisher_sink(pub),
            surface_changes=[SurfaceChange(0.2, ice)],
            truth_writer=TruthWriter(log),
        )
        thread = start_camera(cam)
        received = []
        send_state(board, "001")
        t_end = time.monotonic() + 0.8
        while time.monotonic() < t_end:
            received += sub.receive(0.05)
            if time.monotonic() > t_end - 0.4:
                send_state(board, "111")  # well after the surface change
        cam.stop()
        thread.join(5)
        received += sub.drain()
    board.shutdown()
    camera_bus.shutdown()
    assert truth.transitions[0].reward == table.arcs["000", "001"]
    assert truth.transitions[1].reward == ice.reward("001", "111")
    ages = sorted(r.age_ns for r in received)
    assert ages[0] >= 30_000_000, "the latency was not applied"
    # What the camera did per frame (truth CSV) against what arrived.
    rows = csv.DictReader(io.StringIO(log.getvalue()))
    frames = {int(r["seq"]): r for r in rows if r["kind"] == "frame"}
    dropped = [f for f in frames.values() if f["published"] == "0"]
    assert 0.08 < len(dropped) / len(frames) < 0.35, "about 20 % of the frames should be dropped"
    outliers = 0
    for r in received:
        f = frames[r.pose.sequence]
        assert f["published"] == "1", "a dropped frame arrived"
        off = math.hypot(r.pose.x - float(f["x"]), r.pose.y - float(f["y"]))
        if f["outlier"] == "1":
            outliers += 1
            assert off > 20
        else:
            assert off < 0.1, f"noise of sigma 0.01 gave an error of {off}"
    assert outliers >= 1, "no outlier among the received frames (5 % of about 90)"


def test_a_requested_surface_change_switches_to_the_next_table(service: str) -> None:
    # Issue 13: a surface change on request (the CLI's SIGUSR1), not only at a time after the
    # camera's start that a user has to guess. Requests take the tables in order.
    channel = f"vcan-{uuid.uuid4().hex[:8]}"
    table = RewardTable.from_csv(PAPER)

    def scaled(f: float, name: str) -> RewardTable:
        arcs = {k: type(v)(v.dx * f, v.dy, v.dtheta_deg) for k, v in table.arcs.items()}
        return RewardTable(3, arcs, name)

    half, double = scaled(0.5, "half-dx"), scaled(2.0, "double-dx")
    board = can.Bus(interface="virtual", channel=channel)
    camera_bus = can.Bus(interface="virtual", channel=channel)
    truth = GroundTruth(table, DEFAULT_LIMBS, coincidence_ms=25, initial="000")
    logged: list[str] = []
    with PosePublisher(service) as pub:
        cam = SyntheticCamera(
            camera_bus,
            truth,
            CameraModel(rate_hz=100.0),
            publisher_sink(pub),
            surface_changes=[SurfaceChange(None, half), SurfaceChange(None, double)],
            log=logged.append,
        )
        thread = start_camera(cam)

        def step(state: str) -> None:
            n = len(truth.transitions)
            deadline = time.monotonic() + 5
            while len(truth.transitions) == n and time.monotonic() < deadline:
                send_state(board, state)
                time.sleep(0.02)

        def request(why: str) -> None:
            n = len(logged)
            cam.request_surface_change(why)
            deadline = time.monotonic() + 5
            while len(logged) == n and time.monotonic() < deadline:
                time.sleep(0.01)

        step("001")  # the original table
        time.sleep(0.5)  # no surface change comes by itself
        step("011")
        request("on SIGUSR1")
        step("111")
        request("on SIGUSR1")
        step("110")
        request("on SIGUSR1")  # none left
        step("100")
        cam.stop()
        thread.join(5)
    board.shutdown()
    camera_bus.shutdown()
    assert [t.reward for t in truth.transitions] == [
        table.arcs["000", "001"],
        table.arcs["001", "011"],
        half.arcs["011", "111"],
        double.arcs["111", "110"],
        double.arcs["110", "100"],
    ]
    assert logged == [
        "surface change (on SIGUSR1): rewards from half-dx",
        "surface change (on SIGUSR1): rewards from double-dx",
        "surface change on SIGUSR1, but no table is left: the surface stays",
    ]


@pytest.mark.parametrize(
    "kwargs,message",
    [
        ({"rate_hz": 10.0}, "30..120 Hz"),
        ({"rate_hz": 200.0}, "30..120 Hz"),
        ({"dropout": 1.5}, "dropout must be in 0..1"),
        ({"noise_xy": -1.0}, "noise-xy must be >= 0"),
    ],
)
def test_bad_camera_options(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(SimConfigError, match=message):
        CameraModel(**kwargs)


def test_limbs_from_the_daemon_config(tmp_path: Path) -> None:
    config = tmp_path / "robot.toml"
    config.write_text(
        "[bus]\ninterface = 'vcan0'\n"
        "[[limb]]\nname = 'a'\nnode = 2\nchannel = 3\n"
        "[[limb]]\nname = 'b'\nnode = 1\nchannel = 0\n"
    )
    assert limbs_from_robot_config(config) == [(2, 3), (1, 0)]
    config.write_text("[[limb]]\nnode = 200\nchannel = 0\n")
    with pytest.raises(SimConfigError, match=r"node 200 is outside 1\.\.127"):
        limbs_from_robot_config(config)
    config.write_text("[bus]\n")
    with pytest.raises(SimConfigError, match="no \\[\\[limb\\]\\] entries"):
        limbs_from_robot_config(config)
    paper = REPO / "examples" / "paper-robot.toml"
    if paper.is_file():
        assert limbs_from_robot_config(paper) == DEFAULT_LIMBS


def test_no_pose_is_published_before_every_limb_has_reported(service: str) -> None:
    """A camera started mid-walk publishes only once it knows the state, then the true motion."""
    channel = f"vcan-{uuid.uuid4().hex[:8]}"
    table = RewardTable.from_csv(PAPER)
    board = can.Bus(interface="virtual", channel=channel)
    camera_bus = can.Bus(interface="virtual", channel=channel)
    truth = GroundTruth(table, DEFAULT_LIMBS, coincidence_ms=25)
    with PoseSubscriber(service) as sub, PosePublisher(service) as pub:
        cam = SyntheticCamera(camera_bus, truth, CameraModel(rate_hz=100.0), publisher_sink(pub))
        thread = start_camera(cam)
        time.sleep(0.2)
        before = sub.drain()
        for _ in range(5):
            send_state(board, "011")
            time.sleep(0.02)
        for _ in range(5):
            send_state(board, "111")
            time.sleep(0.02)
        time.sleep(0.1)
        cam.stop()
        thread.join(5)
        after = sub.drain()
    board.shutdown()
    camera_bus.shutdown()
    assert before == [], "published a pose before the robot's state was known"
    assert [(t.from_state, t.to_state) for t in truth.transitions] == [("011", "111")]
    r = table.arcs["011", "111"]
    last = after[-1].pose
    assert (last.x, last.y) == pytest.approx((r.dx, r.dy))


def test_garbage_on_the_bus_is_counted_and_ignored(service: str) -> None:
    channel = f"vcan-{uuid.uuid4().hex[:8]}"
    table = RewardTable.from_csv(PAPER)
    board = can.Bus(interface="virtual", channel=channel)
    camera_bus = can.Bus(interface="virtual", channel=channel)
    truth = GroundTruth(table, DEFAULT_LIMBS, coincidence_ms=25, initial="000")
    logs: list[str] = []
    with PosePublisher(service) as pub:
        cam = SyntheticCamera(
            camera_bus, truth, CameraModel(), publisher_sink(pub), log=logs.append
        )
        thread = start_camera(cam)
        bad = [
            bytes.fromhex("000764e803cb02"),  # one byte short
            bytes.fromhex("000764e803cb0281"),  # reserved flag bit
            bytes.fromhex("040764e803cb0201"),  # channel 4
        ]
        for _ in range(10):
            for data in bad:
                board.send(can.Message(arbitration_id=0x181, data=data, is_extended_id=False))
        board.send(can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False))
        send_state(board, "100")
        time.sleep(0.2)
        cam.stop()
        thread.join(5)
    board.shutdown()
    camera_bus.shutdown()
    assert cam.bad_frames == 30
    assert len(logs) == 5, "the log must not repeat every bad frame"
    assert [(t.from_state, t.to_state) for t in truth.transitions] == [("000", "100")]


def test_a_camera_behind_its_can_socket_shows_the_robot_as_it_was_at_capture(service: str) -> None:
    """Status frames queued while the camera was busy (a slow start, a loaded machine) keep the
    time they were received, and all of them are applied before the next frame is captured: the
    camera never publishes a stale pose with a fresh capture time (which the daemon would learn
    as part of the wrong transition)."""
    channel = f"vcan-{uuid.uuid4().hex[:8]}"
    table = RewardTable.from_csv(PAPER)
    board = can.Bus(interface="virtual", channel=channel)
    camera_bus = can.Bus(interface="virtual", channel=channel)
    truth = GroundTruth(table, DEFAULT_LIMBS, coincidence_ms=25)
    script = ["000", "100", "110", "111"]
    sent_ns = []
    # The robot walks 0.6 s before the camera reads its first frame.
    for state in script:
        sent_ns.append(time.monotonic_ns())
        for _ in range(10):
            send_state(board, state)
            time.sleep(0.02)
    with PoseSubscriber(service) as sub, PosePublisher(service) as pub:
        cam = SyntheticCamera(camera_bus, truth, CameraModel(rate_hz=100.0), publisher_sink(pub))
        thread = start_camera(cam)
        poses: list[Received] = []
        deadline = time.monotonic() + 5
        while not poses and time.monotonic() < deadline:
            poses = sub.receive(0.05)
        cam.stop()
        thread.join(5)
    board.shutdown()
    camera_bus.shutdown()
    assert [(t.from_state, t.to_state) for t in truth.transitions] == list(
        itertools.pairwise(script)
    )
    # Each transition is dated when its first frame reached the camera's socket, not when the
    # camera got round to it: a few ms off its start on a quiet machine. Dated by the reading,
    # the last one would be at least 200 ms late (read >= 0.6 s after the first send, sent at
    # 0.4 s); 100 ms tells the two apart and leaves room for a preempted test on a loaded host.
    for t, sent in zip(truth.transitions, sent_ns[1:], strict=True):
        off_ms = (t.t_ns - sent) / 1e6
        assert abs(off_ms) < 100, f"{t.from_state}->{t.to_state} dated {off_ms:.1f} ms off"
    # The first pose published already has every queued change applied.
    x, y, _ = expected_pose(table, script)
    first = poses[0].pose
    assert (first.x, first.y) == pytest.approx((x, y))
