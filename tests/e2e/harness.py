"""Real processes on a real vcan interface: softgaitd, sma-sim and the synthetic camera.

Everything the scenarios assert is seen from outside the daemon: CAN frames recorded by a
listener socket, the synthetic camera's ground-truth CSV, `softgait status --json` and the
state directory. Timing is scaled: the thermal model runs fast and timeouts grow with
SOFTGAIT_VCAN_HOST (a TCG guest is 15-50x slower than the host).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import can

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / "examples" / "paper-rewards.csv"
VCAN = os.environ.get("SOFTGAIT_VCAN", "")
HOST = os.environ.get("SOFTGAIT_VCAN_HOST", "native")
# How much slower than the host everything is (timeouts only; never a pass/fail criterion).
SLOW = {"native": 1.0, "vm-kvm": 2.0}.get(HOST, 6.0)


def bin_dir() -> Path:
    explicit = os.environ.get("SOFTGAIT_BIN_DIR")
    if explicit:
        return Path(explicit)
    return Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target")) / "release"


def exe(name: str) -> str:
    path = bin_dir() / name
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: run tests/e2e/run (it builds the binaries)")
    return str(path)


VISION = str(Path(sys.executable).parent / "softgait-vision")

NODE = 1  # the paper's robot: one board, limbs 1..3 on channels 0..2
DAEMON_NODE = 127


# --- the bus, as a bystander sees it -----------------------------------------------------------


@dataclass
class Frame:
    t: float  # kernel receive time, seconds (CLOCK_REALTIME, as python-can reports it)
    id: int
    data: bytes


class BusRecorder:
    """Records every frame on the interface from a socket of its own (a candump in Python)."""

    def __init__(self, channel: str = VCAN):
        self.bus = can.Bus(interface="socketcan", channel=channel, receive_own_messages=False)
        self.frames: list[Frame] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.1)
            if msg is not None and not msg.is_error_frame:
                with self._lock:
                    self.frames.append(Frame(msg.timestamp, msg.arbitration_id, bytes(msg.data)))

    def since(self, t: float) -> list[Frame]:
        with self._lock:
            return [f for f in self.frames if f.t >= t]

    def commands(self, since: float = 0.0) -> list[Frame]:
        return [f for f in self.since(since) if f.id == 0x200 + NODE]

    def statuses(self, since: float = 0.0) -> list[Frame]:
        return [f for f in self.since(since) if f.id == 0x180 + NODE]

    def send(self, can_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.bus.shutdown()


def command_duties(frame: Frame) -> list[int]:
    """Duty per channel of a command frame 0x200+node: seq, duty[0..3] (PROTOCOL.md)."""
    return list(frame.data[1:5])


# --- ground truth --------------------------------------------------------------------------------


def read_truth(path: Path) -> tuple[list[dict], list[dict]]:
    """The camera's truth CSV: (transition rows, frame rows)."""
    if not path.exists():
        return [], []
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return [r for r in rows if r["kind"] == "transition"], [r for r in rows if r["kind"] == "frame"]


def read_rewards(text: str) -> dict[tuple[str, str], tuple[float, float, float]]:
    table = {}
    for row in csv.reader(line for line in text.splitlines() if line and line[0] != "#"):
        if not row or row[0].strip().lstrip("\ufeff") == "from":
            continue
        table[(row[0].strip(), row[1].strip())] = (float(row[2]), float(row[3]), float(row[4]))
    return table


def walk_reward(table, walk: list[str]) -> tuple[float, float, float]:
    """J(L) of a closed walk on a table: the plain sum of the arcs' rewards, as the paper's ILP."""
    j = [0.0, 0.0, 0.0]
    for a, b in itertools.pairwise(walk):
        r = table[(a, b)]
        for i in range(3):
            j[i] += r[i]
    return (j[0], j[1], j[2])


def plan_on(table_csv: Path, *extra: str) -> dict:
    """What the planner chooses on a table, by `softgait plan --json` (the paper's task)."""
    out = subprocess.run(
        [exe("softgait"), "plan", "--rewards", str(table_csv), "--task", "+x",
         "--l-max", "15", "--eps-y", "1", "--eps-theta", "5", "--json", *extra],
        capture_output=True, text=True, timeout=120 * SLOW, check=False,
    )  # fmt: skip
    assert out.returncode == 0, f"softgait plan failed: {out.stderr}"
    return json.loads(out.stdout)


# --- the robot: processes and their config -----------------------------------------------------


@dataclass
class Timing:
    """Fast thermal timing so a transition takes a fraction of a second."""

    activate_ms: int = 200
    relax_ms: int = 300
    # The camera counts limb changes this close together as one transition. Limbs that switch in
    # one commanded transition do so within |relax - activate| + a status period; the next
    # commanded transition starts after settle_s + activate_ms at the earliest.
    coincidence_ms: int = 200
    rate_hz: int = 200
    camera_hz: int = 30
    board_heartbeat_timeout_ms: int = int(300 * SLOW)
    board_timeout_ms: int = int(600 * SLOW)
    transition_s: float = 0.6
    timeout_s: float = 4.0 * SLOW
    settle_s: float = 0.3
    stale_ms: int = int(600 * SLOW)


CONFIG = """\
# e2e test robot: the paper's three limbs on board {node}, fast thermal timing.
[bus]
interface = "{iface}"
daemon_node = {daemon_node}
heartbeat_ms = 20
board_timeout_ms = {t.board_timeout_ms}

[[limb]]
name = "front"
node = {node}
channel = 0

[[limb]]
name = "left"
node = {node}
channel = 1

[[limb]]
name = "right"
node = {node}
channel = 2

[loop]
rate_hz = {t.rate_hz}
lock_memory = false
no_deep_idle = false

[transition]
timing = "fixed"
default_s = {t.transition_s}
timeout_s = {t.timeout_s}
settle_s = {t.settle_s}

[sma]
activate_duty = 100
hold_duty = 30
max_heat_s = {max_heat_s}

[task]
objective = "+x"
eps_y = 1
eps_theta = 5
l_max = 15

[learning]
forgetting = 0.9
outlier_sigma = 4.0
min_samples = 5
min_sigma = [0.1, 0.1, 1.0]
explore_repetitions = {reps}
{prior}
[drift]
slack_sigma = 0.5
threshold_sigma = {drift_threshold}
min_periods = 3

[pose]
service = "{service}"
stale_ms = {t.stale_ms}

[state]
dir = "{state}"

[control]
socket = "{socket}"
"""


@dataclass
class Robot:
    """One simulated robot: its folder, config, processes and a bus recorder."""

    dir: Path
    timing: Timing = field(default_factory=Timing)
    reps: int = 1
    drift_threshold: float = 5.0
    prior: Path | None = None
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    bus: BusRecorder | None = None
    # A prefix for the daemon's and the camera's command lines (e.g. setpriv as another user).
    wrap: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        self.state = self.dir / "state"
        self.state.mkdir(exist_ok=True)
        self.socket = self.dir / "control.sock"
        self.truth = self.dir / "truth.csv"
        self.control = self.dir / "sma-sim.control"
        self.control.touch()
        self.service = f"softgait-e2e/{self.dir.name}/{os.getpid()}"
        self.config = self.dir / "robot.toml"
        t = self.timing
        self.config.write_text(
            CONFIG.format(
                iface=VCAN, node=NODE, daemon_node=DAEMON_NODE, t=t,
                max_heat_s=1.0, reps=self.reps,
                prior=f'prior = "{self.prior}"\n' if self.prior else "",
                service=self.service, state=self.state, socket=self.socket,
                drift_threshold=self.drift_threshold,
            )
        )  # fmt: skip

    # processes ----------------------------------------------------------------------------------

    def _start(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = (self.dir / f"{name}.log").open("ab")
        env = {**os.environ, "NO_COLOR": "1"}
        p = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, cwd=self.dir, env=env)
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        path = self.dir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def start_boards(self) -> None:
        t = self.timing
        self._start("sma-sim", [
            exe("sma-sim"), "--iface", VCAN, "--board", f"{NODE}:3",
            "--daemon-node", str(DAEMON_NODE), "--activate-ms", str(t.activate_ms),
            "--relax-ms", str(t.relax_ms),
            "--heartbeat-timeout-ms", str(t.board_heartbeat_timeout_ms),
            "--on-time-limit-ms", "2000",
            "--control", str(self.control),
        ])  # fmt: skip
        self.wait_log("sma-sim", "ready", 30 * SLOW)

    def start_camera(self, *extra: str, rewards: Path = PAPER, truth: Path | None = None,
                     start: tuple[float, float, float] | None = None) -> None:  # fmt: skip
        t = self.timing
        argv = [
            VISION, "sim", "--rewards", str(rewards), "--can-channel", VCAN,
            "--robot-config", str(self.config), "--rate", str(t.camera_hz),
            "--coincidence-ms", str(t.coincidence_ms), "--truth-csv", str(truth or self.truth),
            *extra,
        ]  # fmt: skip
        if start is not None:
            argv += ["--start", *(str(v) for v in start)]
        self._start("camera", [*self.wrap, *argv])

    def start_daemon(self) -> subprocess.Popen:
        argv = [exe("softgaitd"), "--config", str(self.config)]
        return self._start("softgaitd", [*self.wrap, *argv])

    def start(self, *camera_args: str, rewards: Path = PAPER) -> None:
        self.bus = BusRecorder()
        self.start_boards()
        self.start_camera(*camera_args, rewards=rewards)
        self.start_daemon()
        self.wait_for(lambda: self.status() is not None, 60 * SLOW, "the control socket answers")

    def signal(self, name: str, sig: int) -> None:
        p = self.procs[name]
        if p.poll() is None:
            p.send_signal(sig)

    def wait_exit(self, name: str, timeout: float) -> int:
        try:
            return self.procs[name].wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"{name} did not exit within {timeout:.0f}s; its log:\n{self.log(name)[-3000:]}"
            ) from None

    def stop(self) -> None:
        for name in ("softgaitd", "camera", "sma-sim"):
            p = self.procs.get(name)
            if p and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(30 * SLOW)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        if self.bus:
            self.bus.close()
            self.bus = None

    def alive(self, name: str) -> None:
        p = self.procs[name]
        assert p.poll() is None, (
            f"{name} exited with {p.returncode}; its log:\n{self.log(name)[-3000:]}"
        )

    def inject(self, line: str) -> None:
        """A fault for sma-sim now: NODE[.CHANNEL]:KIND."""
        with self.control.open("a") as f:
            f.write(line + "\n")

    # the daemon's interfaces ---------------------------------------------------------------------

    def cli(self, *args: str, check: bool = True) -> subprocess.CompletedProcess:
        """The `softgait` command line against this robot's control socket."""
        out = subprocess.run(
            [exe("softgait"), *args, "--socket", str(self.socket)],
            capture_output=True, text=True, timeout=60 * SLOW, check=False,
        )  # fmt: skip
        if check:
            assert out.returncode == 0, f"softgait {' '.join(args)}: {out.stderr}{out.stdout}"
        return out

    def request(self, req: dict) -> dict:
        """One JSON request on the control socket (the protocol the CLI speaks)."""
        reply = self.raw_request(json.dumps(req).encode() + b"\n")
        return json.loads(reply)

    def status(self) -> dict | None:
        """The supervisor's status with the loop's figures under "loop" (None if not up)."""
        if not self.socket.exists():
            return None
        try:
            reply = self.request({"cmd": "status"})
        except (OSError, json.JSONDecodeError):
            return None
        if not reply.get("ok"):
            return None
        status = reply["status"]
        status["loop"] = reply.get("loop") or {}
        return status

    def rewards(self) -> str:
        reply = self.request({"cmd": "rewards"})
        assert reply.get("ok"), reply
        return reply["csv"]

    def task(self, objective: str) -> None:
        """A task change from the command line: `softgait task --objective ...`."""
        self.cli("task", "--objective", objective, "--eps-y", "1", "--eps-theta", "5",
                 "--l-max", "15")  # fmt: skip

    def raw_request(self, payload: bytes) -> bytes:
        """Sends bytes to the control socket as they are and returns the reply line."""
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(30 * SLOW)
            s.connect(str(self.socket))
            s.sendall(payload)
            reply = b""
            while not reply.endswith(b"\n"):
                chunk = s.recv(65536)
                if not chunk:
                    break
                reply += chunk
            return reply

    # waiting ------------------------------------------------------------------------------------

    def wait_log(self, name: str, text: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while text not in self.log(name):
            self.alive(name)
            assert time.monotonic() < deadline, (
                f"{name} never printed {text!r} within {timeout:.0f}s; its log:\n"
                f"{self.log(name)[-3000:]}"
            )
            time.sleep(0.1)

    def wait_for(self, pred, timeout: float, what: str, poll: float = 0.5):
        """Polls pred until it returns something truthy; fails naming what was awaited."""
        deadline = time.monotonic() + timeout
        last = None
        while True:
            for name in ("softgaitd", "sma-sim"):
                if name in self.procs:
                    self.alive(name)
            last = pred()
            if last:
                return last
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"timed out after {timeout:.0f}s waiting until {what}; last status:\n"
                    f"{json.dumps(self.status(), indent=1)[:4000]}\n"
                    f"daemon log tail:\n{self.log('softgaitd')[-3000:]}"
                )
            time.sleep(poll)

    def wait_status(self, pred, timeout: float, what: str) -> dict:
        def check():
            s = self.status()
            return s if s is not None and pred(s) else None

        return self.wait_for(check, timeout, what)

    def transitions(self) -> list[dict]:
        return read_truth(self.truth)[0]


def pose_of(row: dict) -> tuple[float, float, float]:
    return float(row["x"]), float(row["y"]), float(row["theta_deg"])


def body_dx(a: dict, b: dict) -> float:
    """Displacement from row a to row b along a's heading (the robot frame's x)."""
    xa, ya, tha = pose_of(a)
    xb, yb, _ = pose_of(b)
    th = math.radians(tha)
    return (xb - xa) * math.cos(th) + (yb - ya) * math.sin(th)


def copy_artifacts(robot: Robot, dest: Path) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    for p in robot.dir.iterdir():
        if p.is_file() and p.suffix in (".log", ".csv", ".toml"):
            shutil.copy(p, dest / p.name)
