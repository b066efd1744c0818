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
import json
import os
import signal
import socket
import struct
import subprocess
import threading
import time
from pathlib import Path

import pytest
from test_softgaitd_vcan import BIN, PAPER, VCAN, config

pytestmark = pytest.mark.skipif(not VCAN, reason="needs a vcan interface (tests/vm/vcan-run)")

HOST = os.environ.get("SOFTGAIT_VCAN_HOST", "native")
# Timeouts only (never a pass/fail criterion on their own).
SLOW = {"native": 1.0, "vm-kvm": 2.0}.get(HOST, 6.0)
DAEMON_HB = 0x77F
BOARD_HB = 0x701
EMCY = 0x081
COMMAND = 0x201
STATUS = 0x181
NMT = 0x000


class Recorder:
    """Every frame on the bus from a raw CAN socket: (monotonic time, id, data). It survives the
    interface being deleted (it reopens it by name)."""

    def __init__(self, on_frame=None) -> None:
        self.frames: list[tuple[float, int, bytes]] = []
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

    def get(self) -> list[tuple[float, int, bytes]]:
        with self.lock:
            return list(self.frames)

    def close(self) -> None:
        self.done.set()
        self.thread.join(timeout=5)


class Bench:
    """sma-sim (board 1, 3 channels) and softgaitd walking the paper's prior, no camera."""

    def __init__(self, tmp: Path, name: str, consumer_timeout_ms: int, on_frame=None) -> None:
        self.tmp = tmp
        self.consumer_timeout_ms = consumer_timeout_ms
        self.cfg = config(tmp, f"softgait/test-{os.getpid()}-{name}", learning=f'prior = "{PAPER}"')
        self.logs = {k: open(tmp / f"{k}.log", "w") for k in ("sma", "daemon")}
        self.rec = Recorder(on_frame)
        self.sma: subprocess.Popen | None = None
        self.start_sma()
        self.daemon = subprocess.Popen(
            [BIN / "softgaitd", "--config", self.cfg],
            stdout=self.logs["daemon"], stderr=subprocess.STDOUT,
        )  # fmt: skip

    def start_sma(self) -> None:
        # 600 ms to activate: a limb heats long enough for the test to catch it heating.
        self.sma = subprocess.Popen(
            [BIN / "sma-sim", "--iface", VCAN, "--board", "1:3", "--activate-ms", "600",
             "--relax-ms", "300", "--heartbeat-timeout-ms", str(self.consumer_timeout_ms)],
            stdout=subprocess.PIPE, stderr=self.logs["sma"], text=True,
        )  # fmt: skip
        assert self.sma.stdout is not None
        line = self.sma.stdout.readline()
        assert line.startswith("sma-sim: ready"), line

    def status(self) -> dict:
        r = subprocess.run(
            [BIN / "softgait", "status", "--json", "--config", self.cfg],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        return json_or_error(r)

    def wait_for(self, what: str, cond, timeout_s: float, whole: bool = False) -> dict:
        """Polls the status until cond(status) (cond(the whole reply) with `whole`)."""
        deadline = time.monotonic() + timeout_s
        st: dict = {}
        while time.monotonic() < deadline:
            assert self.daemon.poll() is None, f"softgaitd exited: {self.log('daemon')[-3000:]}"
            st = self.status()
            if "status" in st and cond(st if whole else st["status"]):
                return st
            time.sleep(0.5)
        raise AssertionError(f"{what}: not within {timeout_s} s; last status {st}\n"
                             f"{self.log('daemon')[-3000:]}")  # fmt: skip

    def walking(self, s: dict) -> bool:
        return (
            s["mode"] == "walking"
            and s["plan"] is not None
            and s["plan"]["kind"] == "task"
            and s["running_generation"] == s["plan"]["generation"]
            and s["faulty_limbs"] == []
        )

    def log(self, k: str) -> str:
        self.logs[k].flush()
        return (self.tmp / f"{k}.log").read_text()

    def close(self) -> None:
        for p in (self.daemon, self.sma):
            if p is not None and p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        self.rec.close()
        for f in self.logs.values():
            f.close()


def json_or_error(r: subprocess.CompletedProcess) -> dict:
    if r.returncode != 0:
        return {"error": r.stderr}
    return json.loads(r.stdout)


def consumer_timeouts(frames: list[tuple[float, int, bytes]]) -> list[float]:
    """Times of the board's EMCY command_timeout (0x8130) frames."""
    return [t for t, i, d in frames if i == EMCY and d[:2] == b"\x30\x81"]


def test_the_heartbeat_runs_before_the_boards_start_so_no_board_times_out_at_start(tmp_path):
    # The boards' default consumer timeout natively; the guest's scheduling needs more.
    timeout_ms = 100 if HOST == "native" else 600
    bench = Bench(tmp_path, "start", timeout_ms)
    try:
        bench.wait_for("walking the prior's +x gait", bench.walking, 300 * SLOW)
        # Watch the operational board for a while (many consumer timeouts long).
        deadline = time.monotonic() + 60 * SLOW
        while time.monotonic() < deadline:
            f = bench.rec.get()
            status = [t for t, i, _d in f if i == STATUS]
            if status and status[-1] - status[0] > max(3.0, 10 * timeout_ms / 1000) + 1:
                break
            time.sleep(0.2)
        frames = bench.rec.get()
    finally:
        bench.close()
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


def test_kill_9_sma_sim_while_a_limb_heats_names_the_board_and_walks_again(tmp_path):
    heating = threading.Event()

    def on_frame(frame: tuple[float, int, bytes]) -> None:
        # A command with the activate duty (100 %) on any limb: a limb heats.
        _t, ident, data = frame
        if ident == COMMAND and len(data) == 5 and 100 in data[1:4]:
            heating.set()

    bench = Bench(tmp_path, "kill", 100 if HOST == "native" else 600, on_frame)
    try:
        bench.wait_for("walking the prior's +x gait", bench.walking, 300 * SLOW)
        heating.clear()
        assert heating.wait(120 * SLOW), "no limb heated while walking"
        assert bench.sma is not None
        bench.sma.send_signal(signal.SIGKILL)  # at once: mid-heat
        bench.sma.wait()
        st = bench.wait_for(
            "a limb fault", lambda s: s["faulty_limbs"] and s["last_fault"], 120 * SLOW
        )
        fault = st["status"]["last_fault"]
        print(f"after kill -9: {fault!r}, faulty limbs {st['status']['faulty_limbs']}")
        assert "board silent" in fault, fault
        # Then the board timeout: every limb of the board is seen faulted.
        bench.wait_for(
            "the whole board silent",
            lambda j: j["loop"]["io"]["can"]["faulted_mask"] == 0b111,
            120 * SLOW,
            whole=True,
        )
        log = bench.log("daemon")
        assert "on-time limit" not in log, log[-3000:]

        # sma-sim again: its boards boot, pre-operational; the daemon starts them and walks.
        seen = st["status"]["observations"]
        bench.start_sma()
        st = bench.wait_for("walking again, no faulty limb", bench.walking, 300 * SLOW)
        seen = max(seen, st["status"]["observations"])
        # (A later fault is not this one's business: a starved guest can miss a heat limit.)
        bench.wait_for("transitions again", lambda s: s["observations"] > seen + 3, 300 * SLOW)
    finally:
        bench.close()


def ip(*args: str) -> None:
    subprocess.run(["ip", "link", *args], check=True)


def test_vcan_deleted_and_re_added_while_walking_the_daemon_recovers_without_a_restart(tmp_path):
    bench = Bench(tmp_path, "relink", 100 if HOST == "native" else 600)
    try:
        bench.wait_for("walking the prior's +x gait", bench.walking, 300 * SLOW)
        seen = bench.status()["status"]["observations"]
        bench.wait_for("walking", lambda s: s["observations"] > seen, 120 * SLOW)
        ip("del", VCAN)
        try:
            st = bench.wait_for(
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
        assert "on-time limit" not in bench.log("daemon")
        st = bench.wait_for("walking again, no faulty limb", bench.walking, 300 * SLOW)
        seen = st["status"]["observations"]
        bench.wait_for("transitions again", lambda s: s["observations"] > seen + 3, 300 * SLOW)
        assert bench.daemon.poll() is None
    finally:
        bench.close()
