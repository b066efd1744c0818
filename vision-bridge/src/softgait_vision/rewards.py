"""The ground-truth reward table and SE(2) composition.

A reward R = (dx, dy, dtheta) is the displacement one transition produces, in the robot's own
frame at the start of the transition (dtheta in degrees, as in the paper's table). Applying it to
a table pose (x, y, theta) composes in SE(2): the robot-frame step is rotated by theta first.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

# The columns of a reward table, and of the daemon's learned table (its learner's statistics
# after the rewards: daemon/src/learning.rs).
PLAIN_COLUMNS = ("from", "to", "dx", "dy", "dtheta")
# The planner's three column sets (planner/src/rewards/csv.rs): the means, with their sample
# statistics (`softgait rewards`), and the learner's file (learned-rewards.csv).
STATS_COLUMNS = (*PLAIN_COLUMNS, "count", "var_dx", "var_dy", "var_dtheta")
LEARNED_COLUMNS = (*STATS_COLUMNS, "weight", "seconds")
HEADERS = (PLAIN_COLUMNS, STATS_COLUMNS, LEARNED_COLUMNS)


class RewardTableError(ValueError):
    """A reward table file is malformed; the message names the file, line and field."""


@dataclass(frozen=True)
class Reward:
    dx: float
    dy: float
    dtheta_deg: float


@dataclass(frozen=True)
class Pose2:
    """A planar pose on the table; theta in radians."""

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0

    def compose(self, r: Reward) -> Pose2:
        """This pose moved by a robot-frame reward."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Pose2(
            self.x + c * r.dx - s * r.dy,
            self.y + s * r.dx + c * r.dy,
            wrap_angle(self.theta + math.radians(r.dtheta_deg)),
        )


def wrap_angle(theta: float) -> float:
    """theta in (-pi, pi]."""
    wrapped = math.remainder(theta, math.tau)
    return math.pi if wrapped == -math.pi else wrapped


class RewardTable:
    """Rewards per arc (from-state, to-state); states are digit strings, limb 1 leftmost."""

    def __init__(self, limbs: int, arcs: dict[tuple[str, str], Reward], source: str) -> None:
        self.limbs = limbs
        self.arcs = arcs
        self.source = source

    def reward(self, from_state: str, to_state: str) -> Reward | None:
        return self.arcs.get((from_state, to_state))

    @classmethod
    def from_csv(cls, path: str | Path) -> RewardTable:
        """Reads a reward table file (see `from_text`)."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as e:
            raise RewardTableError(f"cannot read reward table {path}: {e.strerror}") from None
        return cls.from_text(text, str(path))

    @classmethod
    def from_text(cls, text: str, source: str) -> RewardTable:
        """Parses `from,to,dx,dy,dtheta` (examples/paper-rewards.csv), the same with the sample
        statistics (`softgait rewards`), or the learner's file (learned-rewards.csv); lines
        starting with `#` are comments, as the planner reads them. Errors name `source`, the line
        and the field."""
        arcs: dict[tuple[str, str], Reward] = {}
        limbs: int | None = None
        header: list[str] | None = None
        for line_no, line in enumerate(text.splitlines(), start=1):
            if line_no == 1:
                line = line.removeprefix("\ufeff")
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            row = next(csv.reader([line]))
            if header is None:
                header = [h.strip() for h in row]
                if tuple(header) not in HEADERS:
                    forms = " or ".join(",".join(h) for h in HEADERS)
                    raise RewardTableError(
                        f"{source}:{line_no}: header must be {forms}, got {line!r}"
                    )
                continue
            if len(row) != len(header):
                raise RewardTableError(
                    f"{source}:{line_no}: expected {len(header)} fields, got {len(row)}"
                )
            a, b = row[0].strip(), row[1].strip()
            for name, state in (("from", a), ("to", b)):
                if not state or any(ch not in "01" for ch in state):
                    raise RewardTableError(
                        f"{source}:{line_no}: field {name!r}: state {state!r} must be digits 0/1"
                    )
            if limbs is None:
                limbs = len(a)
            if len(a) != limbs or len(b) != limbs:
                raise RewardTableError(
                    f"{source}:{line_no}: states must have {limbs} limbs, got {a!r} -> {b!r}"
                )
            if a == b:
                raise RewardTableError(f"{source}:{line_no}: arc {a} -> {b} is a self-loop")
            values = []
            for name, cell in zip(header[2:], row[2:], strict=True):
                try:
                    v = float(cell)
                except ValueError:
                    raise RewardTableError(
                        f"{source}:{line_no}: field {name!r}: {cell.strip()!r} is not a number"
                    ) from None
                if not math.isfinite(v):
                    raise RewardTableError(f"{source}:{line_no}: field {name!r} is not finite")
                values.append(v)
            if (a, b) in arcs:
                raise RewardTableError(f"{source}:{line_no}: arc {a} -> {b} appears twice")
            arcs[(a, b)] = Reward(*values[:3])
        if header is None:
            raise RewardTableError(f"{source}:1: header must be {','.join(PLAIN_COLUMNS)}")
        if limbs is None:
            raise RewardTableError(f"{source}: no arcs")
        return cls(limbs, arcs, source)
