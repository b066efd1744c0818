"""The simulated robot as real processes on a real vcan interface: softgaitd, sma-sim, the
synthetic camera (`softgait-vision sim`), candump and the service manager's end of sd_notify.

Everything a test asserts is seen from outside the daemon: CAN frames (candump), the camera's
ground-truth CSV, the control socket and `softgait status --json`, the sd_notify messages and
the state directory. Timing is scaled: the thermal model runs fast and timeouts grow with
SOFTGAIT_VCAN_HOST (a TCG guest is 15-50x slower than the host).
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from softgait_vision.rewards import RewardTable

from .fixture import PAPER_TASK, REPO, Doc, merged, paper_robot, write_config

PAPER = REPO / "examples" / "paper-rewards.csv"
VCAN = os.environ.get("SOFTGAIT_VCAN", "")
HOST = os.environ.get("SOFTGAIT_VCAN_HOST", "native")
# How much slower than the host everything is (timeouts only; never a pass/fail criterion).
SLOW = {"native": 1.0, "vm-kvm": 2.0}.get(HOST, 6.0)
VISION = str(Path(sys.executable).parent / "softgait-vision")

NODE = 1  # the paper's robot (the fixture): one board, limbs 1..3 on channels 0..2
DAEMON_NODE = 127
# sma-sim's arguments in Robot.start beyond the timing: it heeds the daemon's heartbeat only, and
# cuts a channel heated 2 s on end (the board's own limit).
BOARD_ARGS = ("--daemon-node", str(DAEMON_NODE), "--on-time-limit-ms", "2000")

# A JSON object as the daemon sends it.
Json = dict[str, Any]
T = TypeVar("T")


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


# --- the bus, as a bystander sees it -----------------------------------------------------------


@dataclass
class Frame:
    t: float  # kernel receive time, seconds (CLOCK_REALTIME, as candump -ta reports it)
    id: int
    data: bytes


class BusRecorder:
    """The board's status and command frames as a bystander on the bus sees them: candump's log
    (`Robot.start` runs it, filtered to those two ids), read as it grows.

    candump, not a Python listener: in the emulated guest a Python thread receiving every frame
    took a fifth of the one vCPU from the processes under test (measured: camera 20 %, recorder
    21 %), and the camera then fell behind its CAN socket."""

    def __init__(self, log: Path) -> None:
        self.log = log
        self.frames: list[Frame] = []
        self._offset = 0
        self._partial = b""
        self._sender: socket.socket | None = None

    def _read(self) -> None:
        if not self.log.exists():
            return
        with self.log.open("rb") as f:
            f.seek(self._offset)
            chunk = f.read()
        self._offset += len(chunk)
        lines = (self._partial + chunk).split(b"\n")
        self._partial = lines.pop()  # a line candump has not finished writing
        for t, ident, data in parse_candump(line.decode(errors="replace") for line in lines):
            self.frames.append(Frame(t, ident, data))

    def since(self, t: float) -> list[Frame]:
        self._read()
        return [f for f in self.frames if f.t >= t]

    def commands(self, since: float = 0.0) -> list[Frame]:
        return [f for f in self.since(since) if f.id == 0x200 + NODE]

    def statuses(self, since: float = 0.0) -> list[Frame]:
        return [f for f in self.since(since) if f.id == 0x180 + NODE]

    def send(self, can_id: int, data: bytes) -> None:
        """One classic frame from a socket of our own that receives nothing."""
        if self._sender is None:
            s = socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
            s.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, b"")
            s.bind((VCAN,))
            self._sender = s
        self._sender.send(struct.pack("=IB3x8s", can_id, len(data), data))

    def close(self) -> None:
        if self._sender is not None:
            self._sender.close()
            self._sender = None


def command_duties(frame: Frame) -> list[int]:
    """Duty per channel of a command frame 0x200+node: seq, duty[0..3] (PROTOCOL.md)."""
    return list(frame.data[1:5])


def parse_candump(lines: Iterable[str]) -> Iterator[tuple[float, int, bytes]]:
    """The frames of `candump -ta -L` lines: (time, id, data); other lines are skipped."""
    for line in lines:
        parts = line.split()
        if len(parts) != 3 or "#" not in parts[2]:
            continue
        ident, data = parts[2].split("#", 1)
        yield float(parts[0].strip("()")), int(ident, 16), bytes.fromhex(data)


def candump_frames(path: Path) -> list[tuple[float, int, bytes]]:
    """The frames of a `candump -ta -L` log: (time, id, data)."""
    return list(parse_candump(path.read_text().splitlines()))


# SO_TIMESTAMPNS (Linux; Python 3.11 has no name for it): the kernel stamps each datagram as it
# is sent, in CLOCK_REALTIME.
SO_TIMESTAMPNS = 35


def _sent_at(ancillary: list[tuple[int, int, bytes]]) -> float | None:
    """When the kernel stamped a datagram (SO_TIMESTAMPNS), on the monotonic clock, or None."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= 16:
            sec, nsec = (int(v) for v in struct.unpack("qq", data[:16]))
            for _ in range(5):  # both clocks read without a preemption between them
                mono, wall, again = time.monotonic(), time.time(), time.monotonic()
                if again - mono < 0.001:
                    break
            return min(mono, mono - (wall - (sec + nsec / 1e9)))
    return None


class NotifyListener:
    """The service manager's end of sd_notify: a datagram socket, every message timestamped
    with when the daemon sent it (the kernel's stamp), not when this thread got to it: under
    emulation with a loaded host this thread ran up to 2 s late, which the watchdog's gaps
    would otherwise count as the daemon's."""

    def __init__(self, path: Path, control: Path) -> None:
        self.path = path
        self.control = control
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.sock.settimeout(0.2)
        # (monotonic time, message, whether the control socket existed on arrival)
        self.messages: list[tuple[float, str, bool]] = []
        self.lock = threading.Lock()
        self.done = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        while not self.done.is_set():
            try:
                data, ancillary, _flags, _addr = self.sock.recvmsg(4096, socket.CMSG_SPACE(16))
            except TimeoutError:
                continue
            except OSError:
                return
            arrived = time.monotonic()
            sent = _sent_at(ancillary)
            with self.lock:
                self.messages.append(
                    (arrived if sent is None else sent, data.decode(), self.control.exists())
                )

    def got(self, msg: str) -> list[tuple[float, bool]]:
        with self.lock:
            return [(t, c) for t, m, c in self.messages if msg in m.split("\n")]

    def close(self) -> None:
        self.done.set()
        self.thread.join(timeout=5)
        self.sock.close()


# --- reward tables and ground truth ------------------------------------------------------------

Table = dict[tuple[str, str], tuple[float, float, float]]


def read_rewards(text: str, source: str = "reward table") -> Table:
    """A reward table's text (the paper's, or the daemon's learned one with its statistics) as
    {(from, to): (dx, dy, dtheta)}, read by the vision bridge's reader."""
    table = RewardTable.from_text(text, source)
    return {arc: (r.dx, r.dy, r.dtheta_deg) for arc, r in table.arcs.items()}


def sample_counts(text: str) -> dict[tuple[str, str], int]:
    """How many samples each arc of the daemon's learned table holds (its `count` column)."""
    return {(r["from"], r["to"]): int(r["count"]) for r in csv.DictReader(io.StringIO(text))}


def walk_reward(table: Table, walk: Sequence[str]) -> tuple[float, float, float]:
    """J(L) of a closed walk on a table: the plain sum of the arcs' rewards, as the paper's ILP."""
    j = [0.0, 0.0, 0.0]
    for a, b in itertools.pairwise(walk):
        r = table[(a, b)]
        for i in range(3):
            j[i] += r[i]
    return (j[0], j[1], j[2])


def _truth_rows(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with path.open(newline="") as f:
        # A camera still writing may have left a last row unfinished: only whole lines count.
        text = f.read()
    return list(csv.DictReader(text[: text.rfind("\n") + 1].splitlines()))


def read_truth(path: Path) -> tuple[list[dict[str, str]], list[dict[str, str]]]:
    """The camera's truth CSV: (transition rows, frame rows); collision rows: `collisions`."""
    rows = _truth_rows(path)
    return [r for r in rows if r["kind"] == "transition"], [r for r in rows if r["kind"] == "frame"]


def collisions(path: Path) -> list[dict[str, str]]:
    """The camera's collisions (`softgait-vision sim --map`) from its truth CSV, in order: rows
    with `contact` the obstacle hit ("circle 0", "polygon 1", "edge"), `t_ns`, `from` and `to`
    (the step's arc; both empty for a start pose in contact, or for an obstacle a reloaded map
    put where the robot stands), `state` and `x`, `y`, `theta_deg` (the pose after the step)."""
    return [r for r in _truth_rows(path) if r["kind"] == "collision"]


def pose_of(row: Mapping[str, str]) -> tuple[float, float, float]:
    return float(row["x"]), float(row["y"]), float(row["theta_deg"])


def body_dx(a: Mapping[str, str], b: Mapping[str, str]) -> float:
    """Displacement from row a to row b along a's heading (the robot frame's x)."""
    xa, ya, tha = pose_of(a)
    xb, yb, _ = pose_of(b)
    th = math.radians(tha)
    return (xb - xa) * math.cos(th) + (yb - ya) * math.sin(th)


def json_object(text: str) -> Json:
    """text parsed as a JSON object; an AssertionError showing it otherwise."""
    v = json.loads(text)
    assert isinstance(v, dict), f"not a JSON object: {text[:500]!r}"
    return v


def plan_on(table_csv: Path, *extra: str) -> Json:
    """What the planner chooses on a table, by `softgait plan --json` (the paper's task)."""
    out = subprocess.run(
        [exe("softgait"), "plan", "--rewards", str(table_csv), "--objective", "+x",
         "--l-max", "15", "--eps-y", "1", "--eps-theta", "5", "--json", *extra],
        capture_output=True, text=True, timeout=120 * SLOW, check=False,
    )  # fmt: skip
    assert out.returncode == 0, f"softgait plan failed: {out.stderr}"
    return json_object(out.stdout)


# --- the robot's configs: the fixture and each test's variant ----------------------------------


@dataclass
class Timing:
    """Fast thermal timing so a transition takes a fraction of a second (the e2e robot's)."""

    activate_ms: int = 200
    relax_ms: int = 300
    # The camera counts limb changes this close together as one transition. Limbs that switch in
    # one commanded transition do so within |relax - activate| + a status period; the next
    # commanded transition starts after settle_s + activate_ms at the earliest.
    coincidence_ms: int = 200
    rate_hz: int = 200
    camera_hz: int = 30
    # The board's status period (sma-sim's default 20 ms natively), for every start_boards (the
    # e2e scenarios' and the daemon vcan tests'). The camera decodes every status frame in Python;
    # in the emulated guest (one vCPU shared by every process) 150 frames a second took more CPU
    # than it got there, so it fell behind its socket and published no pose, or poses too late.
    status_ms: int = 20 if HOST == "native" else 50
    board_heartbeat_timeout_ms: int = int(300 * SLOW)
    board_timeout_ms: int = int(600 * SLOW)
    transition_s: float = 0.6
    timeout_s: float = 4.0 * SLOW
    settle_s: float = 0.3
    stale_ms: int = int(600 * SLOW)


def e2e_config(robot: Robot) -> Doc:
    """The end-to-end scenarios' robot: the fixture on VCAN with robot.timing, a fixed transition
    time, its learning (robot.reps, robot.prior) and drift threshold, in robot.dir."""
    t = robot.timing
    learning: Doc = {
        "forgetting": 0.9,
        "outlier_sigma": 4.0,
        "min_samples": 5,
        "min_sigma": [0.1, 0.1, 1.0],
        "explore_repetitions": robot.reps,
        "max_switch_spread_ms": max_switch_spread_ms(t),
    }
    if robot.prior is not None:
        learning["prior"] = str(robot.prior)
    return merged(
        paper_robot(),
        {
            "bus": {
                "interface": VCAN,
                "daemon_node": DAEMON_NODE,
                "heartbeat_ms": 20,
                "board_timeout_ms": t.board_timeout_ms,
            },
            "loop": {"rate_hz": t.rate_hz, "lock_memory": False, "no_deep_idle": False},
            "transition": {
                "timing": "fixed",
                "default_s": t.transition_s,
                "timeout_s": t.timeout_s,
                "settle_s": t.settle_s,
            },
            "sma": {"activate_duty": 100, "hold_duty": 30, "max_heat_s": 1.0},
            "task": PAPER_TASK,
            "learning": learning,
            "drift": {
                "slack_sigma": 0.5,
                "threshold_sigma": robot.drift_threshold,
                "min_periods": 3,
            },
            "pose": {"service": robot.service, "stale_ms": t.stale_ms},
            "state": {"dir": str(robot.dir / "state")},
            "control": {"socket": str(robot.dir / "control.sock")},
        },
    )


# The daemon vcan tests' loop: 200 Hz (the emulated guest is 15-50x slower than a real machine).
VCAN_RATE_HZ = 200


# The daemon vcan tests' [bus], [loop] and [learning] keys besides the interface and rate.
VCAN_BUS: Doc = {"heartbeat_ms": 20, "command_ms": 20}
VCAN_LOOP: Doc = {"lock_memory": False, "no_deep_idle": False}
# The daemon vcan tests' sma-sim and camera timing.
VCAN_TIMING = Timing(
    activate_ms=300, relax_ms=300, board_heartbeat_timeout_ms=600, coincidence_ms=600, camera_hz=30
)


def max_switch_spread_ms(t: Timing) -> int:
    """The daemon's learning.max_switch_spread_ms for a camera with t's coincidence window: a
    little below it, so that every transition the camera splits into two arcs (its limbs further
    apart than the window) is one the daemon does not learn as the commanded arc, though the two
    see the same status frames at slightly different times."""
    return int(0.9 * t.coincidence_ms)


VCAN_LEARNING: Doc = {
    "explore_repetitions": 1,
    "max_switch_spread_ms": max_switch_spread_ms(VCAN_TIMING),
}


def vcan_config(
    dir: Path,
    service: str,
    *,
    rate_hz: int = VCAN_RATE_HZ,
    bus: Doc = VCAN_BUS,
    loop: Doc = VCAN_LOOP,
    learning: Doc = VCAN_LEARNING,
    socket_path: Path | None = None,
) -> Doc:
    """The paper's robot on VCAN as the daemon vcan tests and daemon/benches/vcan_figures.py run
    it, in dir: fast thermal timing (0.3 s to activate or relax), loose timeouts for the guest.
    `bus`, `loop` and `learning` replace those tables' defaults (VCAN_BUS, ...)."""
    return merged(
        paper_robot(),
        {
            "bus": {"interface": VCAN, "board_timeout_ms": 1500, **bus},
            "loop": {"rate_hz": rate_hz, **loop},
            "transition": {"timeout_s": 4.0, "settle_s": 0.8},
            "sma": {"activate_duty": 100, "hold_duty": 30, "max_heat_s": 1.5},
            "task": PAPER_TASK,
            "learning": dict(learning),
            "pose": {"service": service, "stale_ms": 1500},
            "state": {"dir": str(dir / "state")},
            "control": {"socket": str(socket_path or dir / "control.sock")},
        },
    )


# systemd's watchdog interval given to the daemon in the vcan tests; it pings every third of it.
WATCHDOG_S = 3.0


# --- the robot: processes and their config -----------------------------------------------------


@dataclass
class Robot:
    """One simulated robot: its folder, config, processes and bus listeners.

    The config is `doc` (a variant built from the fixture: vcan_config) or, without one, the e2e
    robot's (e2e_config from timing, reps, prior and drift_threshold). Each process logs to
    dir/NAME.log: sma-sim, camera, softgaitd, candump."""

    dir: Path
    timing: Timing = field(default_factory=Timing)
    reps: int = 1
    drift_threshold: float = 5.0
    prior: Path | None = None
    doc: Doc | None = None
    service: str = ""
    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)
    bus: BusRecorder | None = None
    notify: NotifyListener | None = None
    # A prefix for the daemon's and the camera's command lines (e.g. setpriv as another user).
    wrap: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        self.truth = self.dir / "truth.csv"
        self.control = self.dir / "sma-sim.control"
        self.control.touch()
        if not self.service:
            self.service = f"softgait-e2e/{self.dir.name}/{os.getpid()}"
        self.config = self.dir / "robot.toml"
        self.write_config(self.doc if self.doc is not None else e2e_config(self))

    def write_config(self, doc: Doc) -> None:
        """Writes robot.toml (a variant of the fixture); its state and socket paths are the
        robot's."""
        self.doc = doc
        self.state = Path(doc["state"]["dir"])
        self.state.mkdir(parents=True, exist_ok=True)
        self.socket = Path(doc["control"]["socket"])
        write_config(self.config, doc, "test robot: the paper's (tests/fixtures/paper-robot.toml)")

    def override_config(self, overrides: Doc) -> None:
        """The config with keys overridden (see fixture.merged), written again."""
        assert self.doc is not None
        self.write_config(merged(self.doc, overrides))

    # processes ----------------------------------------------------------------------------------

    def _start(
        self, name: str, argv: Sequence[str], env: Mapping[str, str] | None = None
    ) -> subprocess.Popen[bytes]:
        log = (self.dir / f"{name}.log").open("ab")
        env = {**(os.environ if env is None else env), "NO_COLOR": "1"}
        p = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, cwd=self.dir, env=env)
        log.close()  # the child has its own descriptor
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        path = self.dir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def proc(self, name: str) -> subprocess.Popen[bytes]:
        return self.procs[name]

    @property
    def sd_notify(self) -> NotifyListener:
        """The listener softgaitd was started under (start_daemon with watchdog_s)."""
        assert self.notify is not None, "softgaitd was not started under a NotifyListener"
        return self.notify

    @property
    def daemon(self) -> subprocess.Popen[bytes]:
        return self.procs["softgaitd"]

    def start_boards(
        self,
        *extra: str,
        activate_ms: int | None = None,
        relax_ms: int | None = None,
        heartbeat_timeout_ms: int | None = None,
    ) -> None:
        """sma-sim playing board NODE (3 channels) with the thermal timing given (else
        self.timing's) and its status period; returns once it says it is ready (again, if it ran
        before)."""
        seen = len(self.log("sma-sim"))
        self._start("sma-sim", self.boards_argv(
            *extra, activate_ms=activate_ms, relax_ms=relax_ms,
            heartbeat_timeout_ms=heartbeat_timeout_ms,
        ))  # fmt: skip
        self.wait_log("sma-sim", "sma-sim: ready", 30 * SLOW, after=seen)

    def boards_argv(
        self,
        *extra: str,
        activate_ms: int | None = None,
        relax_ms: int | None = None,
        heartbeat_timeout_ms: int | None = None,
    ) -> list[str]:
        """start_boards' command line (also what tests/harness/by_hand.py prints)."""
        t = self.timing
        return [
            exe("sma-sim"), "--iface", VCAN, "--board", f"{NODE}:3",
            "--activate-ms", str(activate_ms if activate_ms is not None else t.activate_ms),
            "--relax-ms", str(relax_ms if relax_ms is not None else t.relax_ms),
            "--heartbeat-timeout-ms",
            str(heartbeat_timeout_ms if heartbeat_timeout_ms is not None
                else t.board_heartbeat_timeout_ms),
            "--status-ms", str(t.status_ms),
            "--control", str(self.control), *extra,
        ]  # fmt: skip

    def start_camera(
        self,
        *extra: str,
        rewards: Path = PAPER,
        truth: Path | None = None,
        truth_csv: bool = True,
        start: tuple[float, float, float] | None = None,
        map: Path | None = None,
    ) -> None:
        """The synthetic camera on the paper's table (or `rewards`), writing its ground truth to
        self.truth (or `truth`) unless truth_csv is False; with `map` (a map TOML, `--map`) it
        reports the robot's collisions (`collisions(self.truth)`, `self.collisions()`)."""
        argv = self.camera_argv(
            *extra, rewards=rewards, truth=truth, truth_csv=truth_csv, start=start, map=map
        )
        self._start("camera", [*self.wrap, *argv])

    def camera_argv(
        self,
        *extra: str,
        rewards: Path = PAPER,
        truth: Path | None = None,
        truth_csv: bool = True,
        start: tuple[float, float, float] | None = None,
        map: Path | None = None,
    ) -> list[str]:
        """start_camera's command line (also what tests/harness/by_hand.py prints)."""
        t = self.timing
        argv = [
            VISION, "sim", "--rewards", str(rewards), "--can-channel", VCAN,
            "--robot-config", str(self.config), "--rate", str(t.camera_hz),
            "--coincidence-ms", str(t.coincidence_ms), *extra,
        ]  # fmt: skip
        if truth_csv:
            argv += ["--truth-csv", str(truth or self.truth)]
        if start is not None:
            argv += ["--start", *(str(v) for v in start)]
        if map is not None:
            argv += ["--map", str(map)]
        return argv

    def start_candump(self, *ids: int, name: str = "candump") -> None:
        """candump (can-utils) on the bus, absolute times, log format: see frames(); only the
        standard ids given, if any. Line-buffered, so a reader sees each frame as it comes."""
        bus = ",".join([VCAN, *(f"{i:03x}:7ff" for i in ids)])
        self._start(name, ["stdbuf", "-oL", "candump", "-ta", "-L", bus])

    def start_daemon(self, watchdog_s: float | None = None) -> subprocess.Popen[bytes]:
        """softgaitd on the config; with watchdog_s, under a NotifyListener (self.notify) as
        systemd would run it: $NOTIFY_SOCKET and that watchdog interval."""
        argv = [exe("softgaitd"), "--config", str(self.config)]
        env = None
        if watchdog_s is not None:
            self.notify = NotifyListener(self.dir / "notify.sock", self.socket)
            env = {k: v for k, v in os.environ.items() if k != "WATCHDOG_PID"}
            env["NOTIFY_SOCKET"] = str(self.notify.path)
            env["WATCHDOG_USEC"] = str(int(watchdog_s * 1e6))
        return self._start("softgaitd", [*self.wrap, *argv], env)

    def start(
        self,
        *camera_args: str,
        rewards: Path = PAPER,
        map: Path | None = None,
        boards: Sequence[str] = BOARD_ARGS,
    ) -> None:
        self.start_candump(0x180 + NODE, 0x200 + NODE, name="recorder")
        self.bus = BusRecorder(self.dir / "recorder.log")
        self.start_boards(*boards)
        self.start_camera(*camera_args, rewards=rewards, map=map)
        self.start_daemon()
        self.wait_for(lambda: self.status() is not None, 60 * SLOW, "the control socket answers")

    def start_recording(self, out: Path) -> None:
        """`softgait record OUT` on this robot's config (poses, the bus, the daemon's status),
        waited for until its sources are open: it creates OUT.part only then."""
        self._start("record", [exe("softgait"), "record", str(out), "--config", str(self.config)])
        part = out.with_name(out.name + ".part")
        self.wait_for(
            lambda: part.exists() or self.procs["record"].poll() is not None,
            60 * SLOW, "softgait record opens its sources",
        )  # fmt: skip
        self.alive("record")

    def stop_recording(self) -> str:
        """SIGINT, as an operator's ^C: the recorder completes its file; returns its report."""
        p = self.procs["record"]
        # Its CPU time so far (utime + stime), for the test's report of what recording costs.
        fields = Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[1].split()
        cpu_s = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        self.signal("record", signal.SIGINT)
        code = self.wait_exit("record", 60 * SLOW)
        assert code == 0, f"softgait record exited {code}: {self.log('record')[-2000:]}"
        return f"{self.log('record').strip()} (CPU {cpu_s:.1f} s)"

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

    def stop_daemon(self, timeout: float = 120) -> tuple[int, float, float]:
        """SIGTERM; (exit code, wall time and monotonic time of the signal)."""
        t, mono = time.time(), time.monotonic()
        self.daemon.send_signal(signal.SIGTERM)
        return self.daemon.wait(timeout=timeout), t, mono

    def stop(self) -> None:
        """Every process SIGTERMed (killed if it does not exit), the listeners closed."""
        for name in ("record", "softgaitd", "camera", "sma-sim", "candump", "recorder"):
            p = self.procs.get(name)
            if p and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(max(60, 30 * SLOW))
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        if self.bus:
            self.bus.close()
            self.bus = None
        if self.notify:
            self.notify.close()
            self.notify = None

    def alive(self, name: str) -> None:
        p = self.procs[name]
        assert p.poll() is None, (
            f"{name} exited with {p.returncode}; its log:\n{self.log(name)[-3000:]}"
        )

    def inject(self, line: str) -> None:
        """A fault for sma-sim now: NODE[.CHANNEL]:KIND."""
        with self.control.open("a") as f:
            f.write(line + "\n")

    def frames(self) -> list[tuple[float, int, bytes]]:
        """What candump has recorded so far (start_candump): (time, id, data)."""
        return candump_frames(self.dir / "candump.log")

    # the daemon's interfaces ---------------------------------------------------------------------

    def cli(self, *args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
        """The `softgait` command line against this robot's control socket."""
        out = subprocess.run(
            [exe("softgait"), *args, "--socket", str(self.socket)],
            capture_output=True, text=True, timeout=60 * SLOW, check=False,
        )  # fmt: skip
        if check:
            assert out.returncode == 0, f"softgait {' '.join(args)}: {out.stderr}{out.stdout}"
        return out

    def cli_status(self) -> Json:
        """`softgait status --json --config` (the reply: "status" and "loop"), or {"error":
        its stderr} when it fails."""
        r = subprocess.run(
            [exe("softgait"), "status", "--json", "--config", str(self.config)],
            capture_output=True, text=True, timeout=60 * SLOW,
        )  # fmt: skip
        if r.returncode != 0:
            return {"error": r.stderr}
        return json_object(r.stdout)

    def request(self, req: Json) -> Json:
        """One JSON request on the control socket (the protocol the CLI speaks)."""
        return json_object(self.raw_request(json.dumps(req).encode() + b"\n").decode())

    def status(self) -> Json | None:
        """The supervisor's status with the loop's figures under "loop" (None if not up)."""
        if not self.socket.exists():
            return None
        try:
            reply = self.request({"cmd": "status"})
        except (OSError, json.JSONDecodeError):
            return None
        if not reply.get("ok"):
            return None
        status: Json = reply["status"]
        status["loop"] = reply.get("loop") or {}
        return status

    def status_now(self) -> Json:
        """The status now (as status()); fails if the control socket does not answer."""
        s = self.status()
        assert s is not None, (
            f"the control socket does not answer; daemon log tail:\n{self.log('softgaitd')[-3000:]}"
        )
        return s

    @property
    def recorder(self) -> BusRecorder:
        """The bus recorder start() began."""
        assert self.bus is not None, "no bus recorder: the robot was not start()ed"
        return self.bus

    def rewards(self) -> str:
        reply = self.request({"cmd": "rewards"})
        assert reply.get("ok"), reply
        csv_text: str = reply["csv"]
        return csv_text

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

    def wait_log(self, name: str, text: str, timeout: float, after: int = 0) -> None:
        """Until the log of `name` (from character `after` on) says text."""
        deadline = time.monotonic() + timeout
        while text not in self.log(name)[after:]:
            self.alive(name)
            assert time.monotonic() < deadline, (
                f"{name} never printed {text!r} within {timeout:.0f}s; its log:\n"
                f"{self.log(name)[-3000:]}"
            )
            time.sleep(0.1)

    def wait_for(self, pred: Callable[[], T | None], timeout: float, what: str,
                 poll: float = 0.5) -> T:  # fmt: skip
        """Polls pred until it returns something truthy; fails naming what was awaited."""
        deadline = time.monotonic() + timeout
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

    def wait_status(self, pred: Callable[[Json], object], timeout: float, what: str) -> Json:
        def check() -> Json | None:
            s = self.status()
            return s if s is not None and pred(s) else None

        return self.wait_for(check, timeout, what)

    def wait_cli(
        self,
        what: str,
        cond: Callable[[Json, Json], object],
        timeout_s: float,
        poll: float = 1.0,
    ) -> Json:
        """Polls `softgait status --json` until cond(status, loop); returns the whole reply."""
        deadline = time.monotonic() + timeout_s
        st: Json = {}
        while time.monotonic() < deadline:
            assert self.daemon.poll() is None, f"softgaitd exited: {self.log('softgaitd')}"
            st = self.cli_status()
            if "status" in st and cond(st["status"], st["loop"]):
                return st
            time.sleep(poll)
        raise AssertionError(f"{what}: not within {timeout_s} s; last status {st}\n"
                             f"{self.log('softgaitd')[-3000:]}")  # fmt: skip

    def transitions(self) -> list[dict[str, str]]:
        return read_truth(self.truth)[0]

    def collisions(self) -> list[dict[str, str]]:
        """The camera's collisions so far (a camera started with a map): see `collisions`."""
        return collisions(self.truth)


LEARNED_HEADER = "from,to,dx,dy,dtheta,count,var_dx,var_dy,var_dtheta,weight,seconds"


def learned_state(table: Table, path: Path) -> None:
    """A state directory's learned-rewards.csv, as the daemon writes it, from a known table (a
    robot that learned it in an earlier run)."""
    lines = [LEARNED_HEADER]
    for (a, b), (dx, dy, dth) in sorted(table.items()):
        lines.append(f"{a},{b},{dx},{dy},{dth},5,0.0004,0.0004,0.04,5,0.4")
    path.write_text("\n".join(lines) + "\n")


def copy_artifacts(robot: Robot, dest: Path) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    for p in robot.dir.iterdir():
        if p.is_file() and p.suffix in (".log", ".csv", ".toml"):
            shutil.copy(p, dest / p.name)


def vcan_camera(robot: Robot) -> None:
    """The daemon vcan tests' camera: the paper's table, no ground-truth file."""
    robot.start_camera("--can-interface", "socketcan", truth_csv=False)


def vcan_robot(dir: Path, name: str, loop: Doc = VCAN_LOOP, vision: bool = True) -> Robot:
    """The daemon vcan tests' robot, started: candump on the bus, sma-sim, the camera (unless
    not `vision`) and softgaitd under a NotifyListener (robot.sd_notify) with WATCHDOG_S."""
    service = f"softgait/test-{os.getpid()}-{name}"
    robot = Robot(dir, timing=VCAN_TIMING, service=service,
                  doc=vcan_config(dir, service, loop=loop))  # fmt: skip
    robot.start_candump()
    robot.start_boards()
    if vision:
        vcan_camera(robot)
    robot.start_daemon(WATCHDOG_S)
    return robot
