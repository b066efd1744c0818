"""The synthetic camera as a real process on a real SocketCAN interface (vcan).

Runs only where tests/vm/vcan-run provides one (SOFTGAIT_VCAN), natively or in the VM harness:
    tests/vm/vcan-run .venv/bin/python -m pytest -q vision-bridge/tests/test_vcan.py
Timing is loose on purpose: under software emulation everything is 15-50 times slower.
"""

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from test_ground_truth import PAPER, expected_pose

from softgait_vision import PoseSubscriber
from softgait_vision.protocol import Status, encode_status
from softgait_vision.rewards import RewardTable

VCAN = os.environ.get("SOFTGAIT_VCAN", "")
pytestmark = pytest.mark.skipif(not VCAN, reason="needs a vcan interface (tests/vm/vcan-run)")


def send_state(bus: can.BusABC, state: str) -> None:
    for ch, bit in enumerate(state):
        can_id, data = encode_status(Status(1, ch, 0, 0, 0, 25.0, bit == "1", ()))
        bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))


def test_sim_process_on_vcan_publishes_the_composed_rewards(service: str, tmp_path: Path) -> None:
    truth_csv = tmp_path / "truth.csv"
    board = can.Bus(interface="socketcan", channel=VCAN)
    sim = subprocess.Popen(
        [Path(sys.executable).parent / "softgait-vision", "sim", "--rewards", PAPER,
         "--can-interface", "socketcan", "--can-channel", VCAN, "--service", service,
         "--rate", "30", "--coincidence-ms", "100", "--truth-csv", truth_csv],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    script = ["000", "011", "111", "100", "000"]
    try:
        with PoseSubscriber(service) as sub:
            deadline = time.monotonic() + 120
            # The camera is up once it knows the state: every limb has reported, as boards do.
            while not sub.receive(0.5):
                assert sim.poll() is None, sim.communicate()[1]
                send_state(board, "000")
                assert time.monotonic() < deadline, "the simulator never published"
            for state in script[1:]:
                for _ in range(3):
                    send_state(board, state)
                    time.sleep(0.02)
                time.sleep(1.0)
            x, y, th = expected_pose(RewardTable.from_csv(PAPER), script)
            last = None
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                got = sub.receive(0.5)
                if got:
                    last = got[-1].pose
                    if math.hypot(last.x - x, last.y - y) < 1e-6:
                        break
        sim.terminate()
        _, err = sim.communicate(timeout=60)
    finally:
        board.shutdown()
        if sim.poll() is None:
            sim.kill()
    assert sim.returncode == 0, err
    assert "4 transitions" in err, err
    assert last is not None
    assert (last.x, last.y, math.degrees(last.theta)) == pytest.approx((x, y, th))
    rows = [line.split(",") for line in truth_csv.read_text().splitlines()[1:]]
    assert [r[4] for r in rows if r[0] == "transition"] == script[1:]


def test_socketcan_reader_gets_the_standard_status_ids_with_kernel_times() -> None:
    from softgait_vision.socketcan import SocketcanReader

    reader = SocketcanReader(VCAN, 0x180, 0x780)
    board = can.Bus(interface="socketcan", channel=VCAN)
    try:
        assert reader.recv(0) is None, "nothing sent yet"
        t0 = time.monotonic()
        assert reader.recv(0.2) is None
        assert time.monotonic() - t0 >= 0.19, "recv(0.2) waits for a frame"
        can_id, data = encode_status(Status(1, 2, 7, 30, 250, 41.5, True, ()))
        before = time.time()
        board.send(can.Message(arbitration_id=0x201, data=b"\x01\x02", is_extended_id=False))
        board.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=True))
        board.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        board.send(can.Message(arbitration_id=can_id, is_remote_frame=True, is_extended_id=False))
        got = [reader.recv(5.0) for _ in range(2)]
        assert reader.recv(0.2) is None, "the command and the 29-bit frame are filtered out"
        status, remote = got
        assert status is not None and remote is not None
        assert (status.arbitration_id, status.data, status.is_extended_id) == (can_id, data, False)
        assert not status.is_remote_frame and not status.is_error_frame
        assert before - 1 <= status.timestamp <= time.time(), "the kernel's receive time"
        assert remote.is_remote_frame and remote.arbitration_id == can_id
    finally:
        board.shutdown()
        reader.shutdown()


def test_socketcan_reader_refuses_a_missing_interface() -> None:
    from softgait_vision.socketcan import SocketcanReader

    with pytest.raises(OSError):
        SocketcanReader("nosuchcan0", 0x180, 0x780)
