"""A robot with a deliberately slow limb, learned from scratch on vcan: the arcs it really makes.

Limb 2's coil (board channel 1) heats and cools eight times slower than the others (sma-sim
--slow): from cold it activates after 1.6 s and relaxes after 2.4 s, where limbs 1 and 3 take 200
and 300 ms; re-heated 0.3 s after relaxing it activates after 0.85 s, the others after 0.15 s, so
its spreads never come near the 0.18 s limit. Every commanded transition that switches limb 2
together with another limb therefore passes through a third state: 24 of the 56 arcs. The camera
(softgait-vision sim) applies the two arcs the robot really made; the daemon's feedback sees the
limbs switch 0.6-2.4 s apart and learns each of the two real arcs from its own poses (the one held
in the third state splits them), refuses the sample as the commanded arc until the arc does it
every time (learning.min_samples in a row), then learns what commanding the arc does here: the two
real arcs composed. The test asserts that the learned table is that, that the split-off arcs are
their true arcs, that the gait planned on it moves the robot about as planned (the camera's
measure), and that the refusals were counted. A first version with the limb four times slower
failed once in a clean-clone run: re-heated soon after relaxing, that limb activated 0.45 s in,
0.17 s after the other limb relaxed, at the limit; the arc 101 -> 110 was learned from a mixture.

Run: tests/e2e/run tests/e2e/test_slow_limb.py (tests/run runs it with the other scenarios).
"""

from __future__ import annotations

import csv
import math
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest

from harness import (
    DAEMON_NODE,
    NODE,
    PAPER,
    SLOW,
    VCAN,
    Json,
    Robot,
    copy_artifacts,
    read_rewards,
    walk_reward,
)

pytestmark = pytest.mark.skipif(not VCAN, reason="needs vcan: run through tests/vm/vcan-run")

NOISE = ("--noise-xy", "0.02", "--noise-theta", "0.2", "--seed", "11")
TRUE = read_rewards(PAPER.read_text())
FACTOR = 8.0
Reward = tuple[float, float, float]


@pytest.fixture(scope="module")
def robot(
    tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest
) -> Iterator[Robot]:
    r = Robot(tmp_path_factory.mktemp("slow-limb"))
    # The slow coil needs 1.6 s of full duty from cold: the daemon's heat limit and the board's
    # on-time limit above it are raised to match (the e2e robot's are 1 s and 2 s). Three passes
    # in a row make a passing arc's sample what commanding it does (the e2e robot asks five).
    r.override_config({
        "sma": {"max_heat_s": 3.0, "board_on_time_limit_s": 5.0},
        "learning": {"min_samples": 3},
    })  # fmt: skip
    boards = ("--daemon-node", str(DAEMON_NODE), "--on-time-limit-ms", "5000",
              "--slow", f"{NODE}.1:{FACTOR}")  # fmt: skip
    r.start(*NOISE, boards=boards)
    yield r
    r.stop()
    out = request.config.getoption("--artifacts", default=None)
    if out:
        copy_artifacts(r, Path(out) / "slow-limb")


def compose(a: Reward, b: Reward) -> Reward:
    """Arc a, then arc b in the body frame a ended in: the move in a's start frame."""
    th = math.radians(a[2])
    return (
        a[0] + math.cos(th) * b[0] - math.sin(th) * b[1],
        a[1] + math.sin(th) * b[0] + math.cos(th) * b[1],
        a[2] + b[2],
    )


def walking(s: Json) -> bool:
    plan = s.get("plan")
    return bool(
        s["mode"] == "walking"
        and plan is not None
        and plan["kind"] == "task"
        and s["running_generation"] == plan["generation"]
    )


def test_a_slow_limb_is_learned_as_the_arcs_it_really_makes(robot: Robot) -> None:
    s = robot.wait_status(walking, 900 * SLOW, "exploration ends and a gait is walked")
    assert tuple(s["coverage"]) == (56, 56), s["coverage"]
    print(
        f"slow limb: {s['observations']} transitions explored, {s['accepted']} learned, "
        f"{s['passed_through']} refused as passing through a third state"
    )

    # What each commanded transition really did, from the observation log (its own rows, not the
    # split-off parts): how far apart its limbs switched, and the state passed through. The slow
    # limb switches 0.9-2.4 s after the start, the others within 0.3 s: a spread over 0.4 s is
    # the slow limb's. (The thermal model has hysteresis: a limb re-heated soon after relaxing
    # activates sooner, so a fast-only arc can land near the 0.18 s limit in some samples and
    # not others; such an arc has no one true value and is left out of the table check below.)
    with (robot.state / "observations.csv").open() as f:
        observed = list(csv.DictReader(f))
    assert robot.doc is not None
    limit_ms = float(robot.doc["learning"]["max_switch_spread_ms"])
    spreads: dict[tuple[str, str], list[tuple[float, str]]] = {}
    for r in observed:
        if not r["part_of"] and r["dx"]:
            spreads.setdefault((r["from"], r["to"]), []).append(
                (float(r["switch_spread_ms"]), r["via"])
            )
    # The arcs that switch limb 2 with another limb: limb 2 is the middle digit.
    slow_arcs = {a for a in TRUE if a[0][1] != a[1][1] and (a[0][0], a[0][2]) != (a[1][0], a[1][2])}
    assert len(slow_arcs) == 24
    split = {a for a, xs in spreads.items() if sum(ms > 400 for ms, _ in xs) > len(xs) / 2}
    assert split == slow_arcs, (
        f"arcs passing through a third state for the slow limb: {sorted(split)}; expected "
        f"those switching limb 2 with another: {sorted(slow_arcs)}"
    )
    # Each was refused until it passed through every time (min_samples in a row), and said so.
    assert s["passed_through"] >= 2 * len(slow_arcs), s["passed_through"]
    # One behaviour in every sample: split by the slow limb, or all within the limit.
    consistent = {
        a for a, xs in spreads.items()
        if all(ms > 400 for ms, _ in xs) or all(ms <= limit_ms for ms, _ in xs)
    }  # fmt: skip
    vias = {a: Counter(v for _, v in spreads[a]).most_common(1)[0][0] for a in split}

    # And each such transition was split at the pose held in the third state into its two
    # real arcs, learned from their own poses: those samples lie around the real arcs' truth.
    parts = [r for r in observed if r["part_of"]]
    learned_parts = [r for r in parts if r["outcome"] in ("learned", "restarted")]
    part_errs = sorted(
        max(abs(float(r["dx"]) - TRUE[r["from"], r["to"]][0]),
            abs(float(r["dy"]) - TRUE[r["from"], r["to"]][1]))
        for r in learned_parts
    )  # fmt: skip
    print(
        f"slow limb: {len(parts)} real arcs split off ({s['separated']} in the status), "
        f"{len(learned_parts)} learned, median error {part_errs[len(part_errs) // 2]:.3f}"
    )
    assert s["separated"] == len(parts) and len(parts) >= s["passed_through"], s
    assert all(r["part_of"].split(">") in ([a, b] for a, b in slow_arcs) for r in parts)
    assert part_errs[len(part_errs) // 2] < 0.1, part_errs
    assert sum(e < 0.3 for e in part_errs) >= 0.9 * len(part_errs), part_errs

    # The learned table is what commanding each arc does on this robot: the true arc, or for a
    # passing arc the two real arcs composed. Most passing arcs differ from their direct truth,
    # so a daemon that learned the commanded arc's table, or the sum as the direct arc, fails.
    learned = read_rewards(robot.rewards())
    expected: dict[tuple[str, str], Reward] = {
        a: compose(TRUE[a[0], vias[a]], TRUE[vias[a], a[1]]) if a in split else TRUE[a]
        for a in TRUE
    }
    errs = sorted(
        (max(abs(learned[a][0] - expected[a][0]), abs(learned[a][1] - expected[a][1])), a)
        for a in consistent
    )
    close = sum(e < 0.3 for e, _ in errs)
    naive = sum(
        max(abs(learned[a][0] - TRUE[a][0]), abs(learned[a][1] - TRUE[a][1])) < 0.3
        for a in slow_arcs
    )
    print(
        f"slow limb: {close}/{len(errs)} arcs of one behaviour within 0.3 of what commanding "
        f"them does, median {errs[len(errs) // 2][0]:.3f}, worst {errs[-3:]}; left out: "
        f"{sorted(set(TRUE) - consistent)}; {naive}/24 passing arcs within 0.3 of the direct arc"
    )
    assert len(errs) >= 40, f"only {len(errs)} arcs behaved one way in every sample"
    assert errs[len(errs) // 2][0] < 0.1, f"median dx/dy error {errs[len(errs) // 2][0]:.3f}"
    assert close >= 0.9 * len(errs), f"only {close} of {len(errs)} learned right: {errs[-4:]}"
    assert naive <= 12, f"{naive} of 24 passing arcs equal their direct arc: the test tells nothing"

    # The gait is planned on that table, and the robot makes about what was planned, as the
    # camera measures each period (the status's last_period).
    walk = s["plan"]["walk"]
    planned = s["plan"]["planned"][0]
    print(
        f"slow limb: gait {walk}: planned J_x {planned:.2f}, on the table of what commanding "
        f"each arc does {walk_reward(expected, walk)[0]:.2f}"
    )
    # And measured per period by the camera, as the status shows it.
    period = robot.wait_status(
        lambda st: walking(st) and st["last_period"] is not None
        and st["last_period"]["period"] >= 2,
        240 * SLOW,
        "two periods of the gait are walked",
    )["last_period"]  # fmt: skip
    print(f"slow limb: last period observed {period['observed']}, planned {period['planned']}")
    assert period["observed"][0] >= 0.7 * period["planned"][0], period
