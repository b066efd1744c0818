"""softgaitd and its boards coming and going, on a real vcan interface, as real processes.

- At start the daemon's heartbeat runs before any board is NMT-started, so no board reports a
  heartbeat-consumer timeout (EMCY 0x8130) at start.
- `kill -9 sma-sim` while a limb heats: the fault names the board (silent), not an on-time limit,
  and once sma-sim is back (its boards rebooted, pre-operational) the daemon walks again by itself.
- vcan0 deleted and re-created while walking: the fault says the interface is down, and the
  daemon walks again without a restart.

Runs where tests/vm/vcan-run provides vcan (SOFTGAIT_VCAN), with SOFTGAIT_BIN_DIR naming the built
softgaitd, softgait and sma-sim, as tests/run does:
    tests/vm/vcan-run .venv/bin/python -m pytest -q -s -p no:cacheprovider daemon/tests/vcan
The daemon walks the paper's table as a prior, without a camera (open loop). Deadlines are loose
for the emulated guest (15-50x slower); what is asserted is order and cause, never speed.
"""

import itertools
import os
import signal
import socket
import struct
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from harness import HOST, PAPER, SLOW, VCAN, Json, Robot, Timing, vcan_config

pytestmark = pytest.mark.skipif(not VCAN, reason="needs a vcan interface (tests/vm/vcan-run)")

DAEMON_HB = 0x77F
BOARD_HB = 0x701
EMCY = 0x081
COMMAND = 0x201
STATUS = 0x181
NMT = 0x000

CanFrame = tuple[float, int, bytes]
OnFrame = Callable[[CanFrame], None]


class Recorder:
    """Every frame on the bus from a raw CAN socket: (monotonic time, id, data). It survives the
    interface being deleted (it reopens it by name)."""

    def __init__(self, on_frame: OnFrame | None = None) -> None:
        self.frames: list[CanFrame] = []
        self.lock = threading.Lock()
        self.done = threading.Event()
        self.on_frame = on_frame
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        sock = None
        while not self.done.is_set():
            if sock is None:
                try:
                    sock = socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
                    sock.bind((VCAN,))
                    sock.settimeout(0.2)
                except OSError:
                    if sock is not None:
                        sock.close()
                    sock = None
                    time.sleep(0.05)
                    continue
            try:
                raw = sock.recv(16)
            except TimeoutError:
                continue
            except OSError:
                sock.close()
                sock = None
                continue
            ident, dlc, data = struct.unpack("<IB3x8s", raw)
            frame = (time.monotonic(), ident & 0x7FF, data[:dlc])
            with self.lock:
                self.frames.append(frame)
            if self.on_frame is not None:
                self.on_frame(frame)
        if sock is not None:
            sock.close()

    def get(self) -> list[CanFrame]:
        with self.lock:
            return list(self.frames)

    def close(self) -> None:
        self.done.set()
        self.thread.join(timeout=5)


def bench(
    tmp: Path, name: str, consumer_timeout_ms: int, on_frame: OnFrame | None = None
) -> tuple[Robot, Recorder]:
    """sma-sim (board 1, 3 channels) and softgaitd walking the paper's prior, no camera; the
    recorder on the bus."""
    service = f"softgait/test-{os.getpid()}-{name}"
    # 600 ms to activate: a limb heats long enough for the test to catch it heating.
    timing = Timing(activate_ms=600, relax_ms=300, board_heartbeat_timeout_ms=consumer_timeout_ms)
    doc = vcan_config(tmp, service, learning={"prior": str(PAPER)})
    robot = Robot(tmp, timing=timing, service=service, doc=doc)
    rec = Recorder(on_frame)
    robot.start_boards()
    robot.start_daemon()
    return robot, rec


def wait_for(
    robot: Robot, what: str, cond: Callable[[Json], object], timeout_s: float, whole: bool = False
) -> Json:
    """Polls the status until cond(status) (cond(the whole reply) with `whole`)."""
    return robot.wait_cli(
        what,
        lambda s, lp: cond({"status": s, "loop": lp} if whole else s),
        timeout_s,
        poll=0.5,
    )


def walking(s: Json) -> bool:
    return bool(
        s["mode"] == "walking"
        and s["plan"] is not None
        and s["plan"]["kind"] == "task"
        and s["running_generation"] == s["plan"]["generation"]
        and s["faulty_limbs"] == []
    )


def close(robot: Robot, rec: Recorder) -> None:
    robot.stop()
    rec.close()


def consumer_timeouts(frames: list[CanFrame]) -> list[float]:
    """Times of the board's EMCY command_timeout (0x8130) frames."""
    return [t for t, i, d in frames if i == EMCY and d[:2] == b"\x30\x81"]


def test_the_heartbeat_runs_before_the_boards_start_so_no_board_times_out_at_start(
    tmp_path: Path,
) -> None:
    # The boards' default consumer timeout natively; the guest's scheduling needs more.
    timeout_ms = 100 if HOST == "native" else 600
    robot, rec = bench(tmp_path, "start", timeout_ms)
    try:
        wait_for(robot, "walking the prior's +x gait", walking, 300 * SLOW)
        # Watch the operational board for a while (many consumer timeouts long).
        deadline = time.monotonic() + 60 * SLOW
        while time.monotonic() < deadline:
            f = rec.get()
            status = [t for t, i, _d in f if i == STATUS]
            if status and status[-1] - status[0] > max(3.0, 10 * timeout_ms / 1000) + 1:
                break
            time.sleep(0.2)
        frames = rec.get()
    finally:
        close(robot, rec)
    starts = [t for t, i, d in frames if i == NMT and d[:1] == b"\x01"]
    assert starts, "no NMT start"
    beats = [t for t, i, _d in frames if i == DAEMON_HB]
    before = [t for t in beats if t < starts[0]]
    # The order is the property: the heartbeat runs (two in a row) before the first start.
    assert len(before) >= 2, f"{len(before)} daemon heartbeat(s) before the first NMT start"
    after = [t for t in beats if t >= before[-1]]
    gaps = [b - a for a, b in itertools.pairwise(after)]
    status = [t for t, i, _d in frames if i == STATUS]
    # The start-up: from the first NMT start, many consumer timeouts long (the old gap between
    # the lone heartbeat at open and the loop's was 1.5-2.7 s in the guest).
    window = max(3.0, 10 * timeout_ms / 1000)
    print(f"heartbeats before the first NMT start: {len(before)}; after it, max gap "
          f"{max(gaps) * 1e3:.0f} ms over {len(gaps)} as the test's socket saw them (its own "
          f"latency included; {HOST}, consumer timeout {timeout_ms} ms)")  # fmt: skip
    assert status and status[-1] - status[0] > window / 2, "the board never ran operational"
    bad = [t - starts[0] for t in consumer_timeouts(frames) if t - starts[0] < window]
    assert not bad, (
        f"EMCY command_timeout {[round(t, 3) for t in bad]} s after the first NMT start; max "
        f"daemon heartbeat gap {max(gaps) * 1e3:.0f} ms"
    )


def test_kill_9_sma_sim_while_a_limb_heats_names_the_board_and_walks_again(tmp_path: Path) -> None:
    heating = threading.Event()

    def on_frame(frame: CanFrame) -> None:
        # A command with the activate duty (100 %) on any limb: a limb heats.
        _t, ident, data = frame
        if ident == COMMAND and len(data) == 5 and 100 in data[1:4]:
            heating.set()

    robot, rec = bench(tmp_path, "kill", 100 if HOST == "native" else 600, on_frame)
    try:
        wait_for(robot, "walking the prior's +x gait", walking, 300 * SLOW)
        heating.clear()
        assert heating.wait(120 * SLOW), "no limb heated while walking"
        robot.procs["sma-sim"].send_signal(signal.SIGKILL)  # at once: mid-heat
        robot.procs["sma-sim"].wait()
        st = wait_for(
            robot, "a limb fault", lambda s: s["faulty_limbs"] and s["last_fault"], 120 * SLOW
        )
        fault = st["status"]["last_fault"]
        print(f"after kill -9: {fault!r}, faulty limbs {st['status']['faulty_limbs']}")
        assert "board silent" in fault, fault
        # Then the board timeout: every limb of the board is seen faulted.
        wait_for(
            robot,
            "the whole board silent",
            lambda j: j["loop"]["io"]["can"]["faulted_mask"] == 0b111,
            120 * SLOW,
            whole=True,
        )
        log = robot.log("softgaitd")
        assert "on-time limit" not in log, log[-3000:]

        # sma-sim again: its boards boot, pre-operational; the daemon starts them and walks.
        seen = st["status"]["observations"]
        robot.start_boards()
        st = wait_for(robot, "walking again, no faulty limb", walking, 300 * SLOW)
        seen = max(seen, st["status"]["observations"])
        # (A later fault is not this one's business: a starved guest can miss a heat limit.)
        wait_for(robot, "transitions again", lambda s: s["observations"] > seen + 3, 300 * SLOW)
    finally:
        close(robot, rec)


def ip(*args: str) -> None:
    subprocess.run(["ip", "link", *args], check=True)


def test_vcan_deleted_and_re_added_while_walking_the_daemon_recovers_without_a_restart(
    tmp_path: Path,
) -> None:
    robot, rec = bench(tmp_path, "relink", 100 if HOST == "native" else 600)
    try:
        wait_for(robot, "walking the prior's +x gait", walking, 300 * SLOW)
        seen = robot.cli_status()["status"]["observations"]
        wait_for(robot, "walking", lambda s: s["observations"] > seen, 120 * SLOW)
        ip("del", VCAN)
        try:
            st = wait_for(
                robot,
                "every limb faulted: the interface is down",
                lambda s: s["faulty_limbs"] == [1, 2, 3],
                120 * SLOW,
            )
            # Some time down (the boards' outputs go off by their heartbeat watch).
            time.sleep(1.0)
        finally:
            ip("add", "dev", VCAN, "type", "vcan")
            ip("set", "up", VCAN)
        fault = st["status"]["last_fault"]
        print(f"vcan deleted: {fault!r}")
        assert "CAN interface down" in fault, fault
        assert "on-time limit" not in robot.log("softgaitd")
        st = wait_for(robot, "walking again, no faulty limb", walking, 300 * SLOW)
        seen = st["status"]["observations"]
        wait_for(robot, "transitions again", lambda s: s["observations"] > seen + 3, 300 * SLOW)
        assert robot.daemon.poll() is None
    finally:
        close(robot, rec)
