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
