"""The synthetic camera: a simulator that stands in for a camera watching the robot.

It listens on the CAN bus to the SMA boards' status frames, learns each limb's actual behaviour
from the activation feedback (status flags bit 0), integrates the robot's true pose from a
ground-truth reward table and publishes what a camera would see: the true pose at the camera rate,
with noise, latency, dropouts and outliers, all optional.

Ground truth, precisely (what happens when limbs do not switch together):

* The robot's actual state is the vector of the limbs' activation feedback bits, limb 1 leftmost,
  as the boards last reported them. The camera does not know it until every limb has reported
  once: those first reports set the state without moving the robot, and no frame is published
  before then (a camera started mid-walk would otherwise apply a made-up arc from 000 to wherever
  the robot is, and the daemon would learn it as a reward). `GroundTruth(initial="000")` instead
  assumes a known state from the start (the unit tests' setting).
* A change of the actual state opens a coincidence window (`coincidence_ms`, default 25 ms, a
  little more than one status period): changes reported within it belong to the same transition,
  because one board reports its channels in consecutive frames and limbs switched together should
  count as one arc. When the window closes, the arc from the previous state to the state then
  reported is applied, all at once, at the moment of the first change (a step; the paper's rewards
  are net displacements between rest states). A flicker that returns to the old state within the
  window applies nothing.
* Limbs that switch further apart than the window are separate transitions: commanded 000 -> 011
  with limb 3 activating 0.3 s before limb 2 gives the arcs 000 -> 001 and 001 -> 011, each with its
  own reward from the table, even though the daemon never commanded 001. Every pair of states is an
  arc of the complete graph, so every observed change has a reward; an arc missing from a sparse
  table moves the robot by nothing and is counted in `unknown_arcs`.
* A surface change swaps the reward table at its time, or when asked to
  (`SyntheticCamera.request_surface_change`, which the CLI calls on SIGUSR1); arcs committed from
  then on use the new one.
* Time is the kernel's: a status report counts from when the CAN socket received it (its receive
  timestamp), and every report received before a frame is captured is applied before it. A camera
  that falls behind its socket (a slow start, a loaded machine) so still shows the robot as it was
  at each capture instant, instead of replaying a backlog of reports as if they were new (which
  merged several transitions into one made-up arc and put moves in the wrong frames).

Collisions, with a map (`GroundTruth(map=...)`, `--map`; softgait_vision.map): each applied arc
is a step, and the robot's disc (the map's robot_radius, centred on the pose) swept along the
straight segment from the old position to the new one is tested against every circle, every
polygon and the table's edge, so a step that jumps across a thin obstacle still hits it. A
collision is an episode per obstacle: it counts once when contact begins (something the swept disc
touches that the disc did not touch before the step), not again while the disc stays in contact;
leaving and touching again is a second one. A start pose already in contact counts as a collision
at start. Each is in `GroundTruth.collisions`, logged, counted on exit and written to the truth CSV.
The map can be replaced while the camera runs (`GroundTruth.set_map`; the CLI re-reads its `--map`
on SIGHUP, as the daemon takes `softgait map FILE`): an obstacle put where the disc stands counts as
a collision then.
"""

from __future__ import annotations

import csv
import heapq
import math
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from .map import Map, MapError
from .pose import FLAG_SIMULATED
from .protocol import FrameError, Status, decode_status, is_status_id
from .rewards import Pose2, Reward, RewardTable, wrap_angle

DEFAULT_LIMBS: list[tuple[int, int]] = [(1, 0), (1, 1), (1, 2)]
"""The paper's three-limb robot: one board (node 1), channels 0..2 (examples/paper-robot.toml)."""


class SimConfigError(ValueError):
    """A synthetic camera option is wrong; the message names it."""


def parse_limb(text: str) -> tuple[int, int]:
    """'NODE:CHANNEL' -> (node, channel), e.g. '1:2'."""
    parts = text.split(":")
    if len(parts) != 2:
        raise SimConfigError(f"limb {text!r}: expected NODE:CHANNEL, e.g. 1:0")
    try:
        node, channel = int(parts[0]), int(parts[1])
    except ValueError:
        raise SimConfigError(f"limb {text!r}: node and channel must be integers") from None
    if not 1 <= node <= 127:
        raise SimConfigError(f"limb {text!r}: node {node} is outside 1..127")
    if not 0 <= channel <= 3:
        raise SimConfigError(f"limb {text!r}: channel {channel} is outside 0..3")
    return node, channel


def limbs_from_robot_config(path: str | Path) -> list[tuple[int, int]]:
    """The [[limb]] node/channel list of a softgaitd config file (examples/paper-robot.toml)."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except OSError as e:
        raise SimConfigError(f"cannot read robot config {path}: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise SimConfigError(f"robot config {path}: {e}") from None
    entries = doc.get("limb")
    if not isinstance(entries, list) or not entries:
        raise SimConfigError(f"robot config {path} has no [[limb]] entries")
    limbs = []
    for i, entry in enumerate(entries, start=1):
        if not isinstance(entry, dict) or "node" not in entry or "channel" not in entry:
            raise SimConfigError(f"robot config {path}: limb {i} needs node and channel")
        limbs.append(parse_limb(f"{entry['node']}:{entry['channel']}"))
    return limbs


def pose_service_from_robot_config(path: str | Path) -> tuple[str | None, Path | None]:
    """The [pose] service and iceoryx2_config of a softgaitd config (relative to its folder)."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except OSError as e:
        raise SimConfigError(f"cannot read robot config {path}: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise SimConfigError(f"robot config {path}: {e}") from None
    pose = doc.get("pose", {})
    if not isinstance(pose, dict):
        raise SimConfigError(f"robot config {path}: [pose] must be a table")
    service = pose.get("service")
    config = pose.get("iceoryx2_config")
    if service is not None and not isinstance(service, str):
        raise SimConfigError(f"robot config {path}: pose.service must be a string")
    if config is not None and not isinstance(config, str):
        raise SimConfigError(f"robot config {path}: pose.iceoryx2_config must be a string")
    return service, (path.parent / config) if config is not None else None


def check_limbs(limbs: list[tuple[int, int]], table: RewardTable) -> None:
    if len(set(limbs)) != len(limbs):
        raise SimConfigError(f"two limbs share a (node, channel): {limbs}")
    if len(limbs) != table.limbs:
        raise SimConfigError(
            f"{len(limbs)} limbs mapped but reward table {table.source} "
            f"has {table.limbs}-limb states"
        )


@dataclass(frozen=True)
class Collision:
    """Contact with an obstacle began: at t_ns, the step from_state -> to_state (both empty for a
    start pose in contact) took the robot's disc into `obstacle` ("circle 0", "polygon 1",
    "edge"); `pose` is the pose after the step."""

    t_ns: int
    obstacle: str
    pose: Pose2
    from_state: str
    to_state: str


@dataclass(frozen=True)
class Transition:
    t_ns: int
    from_state: str
    to_state: str
    reward: Reward | None
    pose: Pose2
    """The pose after the transition."""
    collisions: tuple[Collision, ...] = ()
    """The collisions the step began (with a map)."""
    contacts: tuple[str, ...] = ()
    """What the disc touches at `pose` (with a map)."""


class GroundTruth:
    """The robot's true state and pose, driven by status reports (see the module doc)."""

    def __init__(
        self,
        table: RewardTable,
        limbs: list[tuple[int, int]],
        *,
        start: Pose2 | None = None,
        coincidence_ms: float = 25.0,
        initial: str | None = None,
        map: Map | None = None,
        now_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        check_limbs(limbs, table)
        if not (coincidence_ms >= 0 and math.isfinite(coincidence_ms)):
            raise SimConfigError(f"coincidence window must be >= 0 ms, got {coincidence_ms}")
        if initial is not None and (len(initial) != len(limbs) or set(initial) - {"0", "1"}):
            raise SimConfigError(f"initial state {initial!r} must be {len(limbs)} digits of 0/1")
        self.table = table
        self.limb_index = {limb: i for i, limb in enumerate(limbs)}
        self.actual = list(initial) if initial is not None else ["0"] * len(limbs)
        self.state = "".join(self.actual)
        # Limbs not yet heard from; the state is unknown (and nothing moves) until none are left.
        self.unheard = set() if initial is not None else set(range(len(limbs)))
        self.pose = start or Pose2()
        self.window_ns = round(coincidence_ms * 1e6)
        self.pending_since: int | None = None
        self.transitions: list[Transition] = []
        self.unknown_arcs = 0
        self.map = map
        self.collisions: list[Collision] = []
        self.contacts: tuple[str, ...] = ()
        """What the robot's disc touches now (with a map)."""
        if map is not None:
            self.contacts = tuple(map.contacts_at((self.pose.x, self.pose.y)))
            t0 = now_ns()
            self.collisions += [Collision(t0, o, self.pose, "", "") for o in self.contacts]

    def set_map(self, map: Map, t_ns: int) -> list[Collision]:
        """Replaces the map from t_ns on; returns the collisions it began (an obstacle, or the
        table's edge, now where the disc stands), which are also in `collisions`."""
        # Obstacles are named by their place in the file, so every contact is with a new one.
        self.map = map
        self.contacts = tuple(map.contacts_at((self.pose.x, self.pose.y)))
        began = [Collision(t_ns, o, self.pose, "", "") for o in self.contacts]
        self.collisions += began
        return began

    def on_status(self, status: Status, t_ns: int) -> list[Transition]:
        """Takes one status report at t_ns; returns the transitions it completed."""
        bit = "1" if status.activated else "0"
        i = self.limb_index.get((status.node, status.channel))
        unchanged = i is None or (self.actual[i] == bit and not self.unheard)
        if unchanged and self.pending_since is None:
            return []  # most reports: no window to close, none to open
        done = self.advance(t_ns)
        if i is None:
            return done
        self.actual[i] = bit
        if self.unheard:
            self.unheard.discard(i)
            self.state = "".join(self.actual)
            return done
        if self.pending_since is None and "".join(self.actual) != self.state:
            self.pending_since = t_ns
        done += self.advance(t_ns)
        return done

    def advance(self, t_ns: int) -> list[Transition]:
        """Closes a coincidence window that has elapsed by t_ns."""
        if self.pending_since is None or t_ns - self.pending_since < self.window_ns:
            return []
        t0, self.pending_since = self.pending_since, None
        new = "".join(self.actual)
        if new == self.state:
            return []
        reward = self.table.reward(self.state, new)
        old = self.pose
        if reward is None:
            self.unknown_arcs += 1
        else:
            self.pose = self.pose.compose(reward)
        began: tuple[Collision, ...] = ()
        if self.map is not None:
            swept = self.map.contacts_along((old.x, old.y), (self.pose.x, self.pose.y))
            began = tuple(
                Collision(t0, o, self.pose, self.state, new)
                for o in swept
                if o not in self.contacts
            )
            self.collisions += began
            self.contacts = tuple(self.map.contacts_at((self.pose.x, self.pose.y)))
        transition = Transition(t0, self.state, new, reward, self.pose, began, self.contacts)
        self.state = new
        self.transitions.append(transition)
        return [transition]

    @property
    def synced(self) -> bool:
        """Whether every limb has reported, so the state (and the pose) is known."""
        return not self.unheard

    @property
    def deadline_ns(self) -> int | None:
        """When the open coincidence window closes, if one is open."""
        return None if self.pending_since is None else self.pending_since + self.window_ns


@dataclass
class CameraModel:
    """What the camera adds to the truth. Lengths in table units, angles in degrees."""

    rate_hz: float = 60.0
    noise_xy: float = 0.0
    noise_theta_deg: float = 0.0
    latency_ms: float = 0.0
    dropout: float = 0.0
    outlier_rate: float = 0.0
    outlier_distance: float = 10.0
    seed: int | None = None
    rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        if not 30.0 <= self.rate_hz <= 120.0:
            raise SimConfigError(f"camera rate must be 30..120 Hz, got {self.rate_hz}")
        for name in ("noise_xy", "noise_theta_deg", "latency_ms", "outlier_distance"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise SimConfigError(f"{name.replace('_', '-')} must be >= 0, got {v}")
        for name in ("dropout", "outlier_rate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise SimConfigError(f"{name.replace('_', '-')} must be in 0..1, got {v}")
        self.rng = np.random.default_rng(self.seed)

    def observe(self, truth: Pose2) -> tuple[Pose2, bool] | None:
        """What one frame shows: None for a dropped frame, else (pose, is_outlier)."""
        if self.dropout and self.rng.random() < self.dropout:
            return None
        x, y, theta = truth.x, truth.y, truth.theta
        if self.noise_xy:
            x += self.rng.normal(0.0, self.noise_xy)
            y += self.rng.normal(0.0, self.noise_xy)
        if self.noise_theta_deg:
            theta += math.radians(self.rng.normal(0.0, self.noise_theta_deg))
        outlier = bool(self.outlier_rate and self.rng.random() < self.outlier_rate)
        if outlier:
            direction = self.rng.uniform(0.0, math.tau)
            x += self.outlier_distance * math.cos(direction)
            y += self.outlier_distance * math.sin(direction)
            theta += self.rng.uniform(-math.pi, math.pi)
        return Pose2(x, y, wrap_angle(theta)), outlier


TRUTH_COLUMNS = [
    "kind", "t_ns", "state", "from", "to", "x", "y", "theta_deg",
    "seq", "published", "seen_x", "seen_y", "seen_theta_deg", "outlier", "contact",
]  # fmt: skip


class TruthWriter:
    """Ground truth as CSV: one row per transition, per collision and per camera frame.

    Lines end in LF (not csv's default CRLF) and each row is flushed as written, so a reader
    tailing the file sees whole rows. `contact`: for a collision row the obstacle hit
    ("circle 0", "polygon 1", "edge"); for transition and frame rows what the disc touches at
    that pose, joined by ";" (empty without a map, or when nothing)."""

    def __init__(self, stream: IO[str]) -> None:
        self.stream = stream
        self.writer = csv.writer(stream, lineterminator="\n")
        self._row(TRUTH_COLUMNS)

    def _row(self, row: list[Any]) -> None:
        self.writer.writerow(row)
        self.stream.flush()

    def transition(self, t: Transition) -> None:
        self._row(
            ["transition", t.t_ns, t.to_state, t.from_state, t.to_state,
             f"{t.pose.x:.6f}", f"{t.pose.y:.6f}", f"{math.degrees(t.pose.theta):.6f}",
             "", "", "", "", "", "", ";".join(t.contacts)]
        )  # fmt: skip

    def collision(self, c: Collision, state: str) -> None:
        self._row(
            ["collision", c.t_ns, state, c.from_state, c.to_state,
             f"{c.pose.x:.6f}", f"{c.pose.y:.6f}", f"{math.degrees(c.pose.theta):.6f}",
             "", "", "", "", "", "", c.obstacle]
        )  # fmt: skip

    def frame(
        self,
        t_ns: int,
        state: str,
        truth: Pose2,
        seq: int,
        seen: tuple[Pose2, bool] | None,
        contacts: tuple[str, ...] = (),
    ) -> None:
        row: list[Any] = [
            "frame",
            t_ns,
            state,
            "",
            "",
            f"{truth.x:.6f}",
            f"{truth.y:.6f}",
            f"{math.degrees(truth.theta):.6f}",
            seq,
        ]
        if seen is None:
            row += [0, "", "", "", ""]
        else:
            p, outlier = seen
            row += [1, f"{p.x:.6f}", f"{p.y:.6f}", f"{math.degrees(p.theta):.6f}", int(outlier)]
        row.append(";".join(contacts))
        self._row(row)

    def flush(self) -> None:
        self.stream.flush()


Publish = Callable[[Pose2, int, int], None]
"""publish(pose, capture_ns, sequence)"""


@dataclass
class SurfaceChange:
    at_s: float | None
    """Seconds after the camera's start; None: only when requested (SIGUSR1 in the CLI)."""
    table: RewardTable


class SyntheticCamera:
    """Runs the camera: CAN in, poses out, until stopped or `duration_s` passes."""

    MAX_DRAIN = 10_000
    """Frames handled before one capture at most (a babbling board must not stop the camera)."""

    def __init__(
        self,
        bus: Any,
        truth: GroundTruth,
        camera: CameraModel,
        publish: Publish,
        *,
        surface_changes: list[SurfaceChange] | None = None,
        truth_writer: TruthWriter | None = None,
        log: Callable[[str], None] | None = None,
        read_map: Callable[[], Map] | None = None,
    ) -> None:
        self.bus = bus
        self.truth = truth
        self.camera = camera
        self.publish = publish
        # Timed changes in time order, then the ones only requested, in the order given: a
        # request takes the first still pending, so it can also bring a timed one forward.
        self.surface_changes = sorted(
            surface_changes or [], key=lambda s: (s.at_s is None, s.at_s or 0.0)
        )
        # Requests from signal handlers, as counts: a handler can run between any two bytecodes,
        # so a flag read and then cleared could lose one that came in between.
        self._change_requests = 0
        self._changes_taken = 0
        self._change_why = "requested"
        self.read_map = read_map
        """Reads the map again (`request_map_reload`); None: the camera has no map file."""
        self._map_requests = 0
        self._map_reloads = 0
        self._map_why = "requested"
        self.truth_writer = truth_writer
        self.log = log or (lambda _msg: None)
        self.sequence = 0
        self.frames_published = 0
        self.bad_frames = 0
        self.stopped = False
        self._queue: list[tuple[int, int, int, Pose2]] = []  # (publish_at, seq, capture, pose)
        self.collisions_reported = 0
        for c in truth.collisions:  # a start pose in contact
            self._on_collision(c, truth.state)

    def _on_collision(self, c: Collision, state: str, how: str = "at the start pose") -> None:
        self.collisions_reported += 1
        n = self.collisions_reported
        how = f"after arc {c.from_state} -> {c.to_state}" if c.from_state else how
        self.log(
            f"warning: collision {n}: the robot hit {c.obstacle} {how}, at "
            f"({c.pose.x:.3f}, {c.pose.y:.3f}, {math.degrees(c.pose.theta):.2f} deg)"
        )
        if self.truth_writer:
            self.truth_writer.collision(c, state)

    def stop(self) -> None:
        self.stopped = True

    def request_surface_change(self, why: str = "requested") -> None:
        """Switches to the next pending surface change's table at the loop's next pass.

        Only sets a flag, so a signal handler may call it; `why` goes into the log line."""
        self._change_why = why
        self._change_requests += 1

    def request_map_reload(self, why: str = "requested") -> None:
        """Reads the map again at the loop's next pass (only sets a flag: a signal handler may
        call it)."""
        self._map_why = why
        self._map_requests += 1

    def _reload_map(self, why: str, t_ns: int) -> None:
        if self.read_map is None:
            self.log(f"map reload {why}, but the camera was started without --map: nothing to read")
            return
        try:
            new = self.read_map()
        except MapError as e:
            # A map being edited must not stop the camera nor lose the one in use.
            self.log(f"warning: map reload {why}: {e}; the map in use stays")
            return
        for c in self.truth.set_map(new, t_ns):
            self._on_collision(c, self.truth.state, "where the new map put it")
        self.log(
            f"map reloaded ({why}): {len(new.circles)} circles, {len(new.polygons)} polygons, "
            f"robot radius {new.robot_radius:g}"
        )

    def _change_surface(self, change: SurfaceChange, when: str) -> None:
        check_limbs(list(self.truth.limb_index), change.table)
        self.truth.table = change.table
        self.log(f"surface change ({when}): rewards from {change.table.source}")

    def _on_transitions(self, done: list[Transition]) -> None:
        for t in done:
            if t.reward is None:
                self.log(f"no reward for arc {t.from_state} -> {t.to_state}; robot not moved")
            if self.truth_writer:
                self.truth_writer.transition(t)
            for c in t.collisions:
                self._on_collision(c, t.to_state)

    def _capture(self) -> None:
        # A camera sees the robot as it is at the capture instant, so every status frame the
        # kernel received before it must be applied first: a camera that lags behind its CAN
        # socket (a slow start, a loaded machine) would publish stale poses with fresh capture
        # times, and the daemon would learn a transition's move as part of the next one.
        self._drain()
        now = time.monotonic_ns()
        if not self.truth.synced:
            return  # where the robot is becomes known with the boards' first reports
        self._on_transitions(self.truth.advance(now))
        seen = self.camera.observe(self.truth.pose)
        if self.truth_writer:
            self.truth_writer.frame(
                now, self.truth.state, self.truth.pose, self.sequence, seen, self.truth.contacts
            )
        if seen is not None:
            publish_at = now + round(self.camera.latency_ms * 1e6)
            heapq.heappush(self._queue, (publish_at, self.sequence, now, seen[0]))
        self.sequence += 1

    def _drain(self) -> None:
        """Handles every frame already received (bounded, so a babbling bus cannot stall us)."""
        for _ in range(self.MAX_DRAIN):
            if not self._receive(0.0):
                return

    def _receive(self, timeout_s: float) -> bool:
        """Handles at most one frame, waiting up to timeout_s; false when none came."""
        msg = self.bus.recv(timeout=timeout_s)
        if msg is None:
            return False
        self._handle(msg, frame_time_ns(msg))
        return True

    def _handle(self, msg: Any, now: int) -> None:
        if msg.is_error_frame or not is_status_id(msg.arbitration_id) or msg.is_extended_id:
            return
        try:
            status = decode_status(msg.arbitration_id, bytes(msg.data), remote=msg.is_remote_frame)
        except FrameError as e:
            self.bad_frames += 1
            # A flood of garbage must not become a flood of log lines.
            if self.bad_frames <= 5 or self.bad_frames % 1000 == 0:
                self.log(f"ignoring bad status frame ({self.bad_frames} so far): {e}")
            return
        self._on_transitions(self.truth.on_status(status, now))

    def run(self, duration_s: float | None = None) -> None:
        period_ns = round(1e9 / self.camera.rate_hz)
        start = time.monotonic_ns()
        end = None if duration_s is None else start + round(duration_s * 1e9)
        next_frame = start
        changes = list(self.surface_changes)
        while not self.stopped:
            now = time.monotonic_ns()
            if end is not None and now >= end:
                break
            while changes and (at := changes[0].at_s) is not None and now >= start + at * 1e9:
                self._change_surface(changes.pop(0), f"{at:g} s after start")
            if (pending := self._change_requests - self._changes_taken) > 0:
                self._changes_taken += pending
                why, avail = self._change_why, len(changes)
                for _ in range(min(pending, avail)):
                    self._change_surface(changes.pop(0), why)
                if pending > avail:
                    # One line however many came (a flood of signals is not a flood of lines).
                    self.log(f"surface change {why}, but no table is left: the surface stays")
            if self._map_reloads != (n := self._map_requests):
                self._map_reloads = n  # several requests since the last pass: one read serves
                self._reload_map(self._map_why, now)
            if now >= next_frame:
                self._capture()
                next_frame += period_ns
                if next_frame <= now:  # fell behind (a stall): skip frames, keep the phase
                    missed = (now - next_frame) // period_ns + 1
                    next_frame += missed * period_ns
            while self._queue and self._queue[0][0] <= now:
                _, seq, capture, pose = heapq.heappop(self._queue)
                self.publish(pose, capture, seq)
                self.frames_published += 1
            wake = [next_frame]
            if self._queue:
                wake.append(self._queue[0][0])
            if self.truth.deadline_ns is not None:
                wake.append(self.truth.deadline_ns)
            if end is not None:
                wake.append(end)
            timeout = max(0, min(wake) - time.monotonic_ns()) / 1e9
            # Short waits keep SIGTERM/SIGINT handling prompt.
            self._receive(min(timeout, 0.05))
        if self.truth_writer:
            self.truth_writer.flush()


def frame_time_ns(msg: Any) -> int:
    """When the kernel received a CAN frame, on CLOCK_MONOTONIC (the poses' clock).

    python-can gives the socket's receive timestamp (SO_TIMESTAMP) on the wall clock; its age now
    is the same on both clocks. Without one (0), or one the wall clock has since jumped across
    (in the future, or older than a status period could sit in a socket), the frame counts as
    received now.
    """
    now = time.monotonic_ns()
    stamp = getattr(msg, "timestamp", 0.0) or 0.0
    if stamp <= 0:
        return now
    age_ns = time.time_ns() - round(stamp * 1e9)
    return now - age_ns if 0 <= age_ns <= 10_000_000_000 else now


def publisher_sink(publisher: Any) -> Publish:
    """Adapts a PosePublisher to the camera's publish callback."""

    def publish(pose: Pose2, capture_ns: int, sequence: int) -> None:
        publisher.publish(
            pose.x, pose.y, pose.theta, quality=1.0, capture_ns=capture_ns,
            flags=FLAG_SIMULATED, sequence=sequence,
        )  # fmt: skip

    return publish
