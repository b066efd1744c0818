"""The surface changes under a walking robot: the sim's scheduled reward-table change.

The robot starts with rewards already learned (a state directory from an earlier run on the
paper's table), so it walks the +x optimum at once. At SURFACE_S the synthetic camera switches to
a table on which every transition pushes the other way along x (a surface that slips backwards):
the planned period reward no longer matches what is observed, the daemon declares drift, keeps the
old table aside, re-explores, and walks the optimum of the new surface.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from harness import (
    PAPER,
    SLOW,
    VCAN,
    Robot,
    copy_artifacts,
    learned_state,
    plan_on,
    read_rewards,
    walk_reward,
)

pytestmark = pytest.mark.skipif(not VCAN, reason="needs vcan: run through tests/vm/vcan-run")

SURFACE_S = 45  # seconds of walking on the old surface (the physics runs in real time)


def test_surface_change_is_detected_relearned_and_replanned(
    tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    true = read_rewards(PAPER.read_text())
    slippery = {a: (-dx, dy, dth) for a, (dx, dy, dth) in true.items()}
    new_csv = tmp_path / "slippery.csv"
    new_csv.write_text(
        "from,to,dx,dy,dtheta\n"
        + "".join(f"{a},{b},{r[0]},{r[1]},{r[2]}\n" for (a, b), r in sorted(slippery.items()))
    )
    robot = Robot(tmp_path / "robot")
    learned_state(true, robot.state / "learned-rewards.csv")
    try:
        robot.start("--noise-xy", "0.02", "--noise-theta", "0.2", "--seed", "7",
                    "--surface-change", f"{SURFACE_S}={new_csv}")  # fmt: skip
        t_start = time.monotonic()
        s = robot.wait_status(lambda s: s["mode"] == "walking", 60 * SLOW, "it walks at once")
        old_walk = s["plan"]["walk"]
        assert walk_reward(true, old_walk)[0] > 30, f"not the paper's +x optimum: {old_walk}"
        assert s["drifts"] == 0
        # The camera started before the daemon: its clock is ahead, so this is after the change.
        time.sleep(max(0.0, SURFACE_S - (time.monotonic() - t_start)) + 2)
        s = robot.status_now()
        false_alarms, gen0 = s["drifts"], s["plan"]["generation"]
        print(f"drifts declared on the unchanged surface: {false_alarms}")
        s = robot.wait_status(
            lambda s: s["drifts"] > false_alarms or (s["mode"] == "exploring" and false_alarms),
            240 * SLOW, "drift is declared on the new surface",
        )  # fmt: skip
        print(f"drift declared {time.monotonic() - t_start - SURFACE_S:.1f} s after the change")
        assert (robot.state / "learned-rewards.before-drift.csv").exists(), (
            "the table learned before the drift was not kept"
        )
        s = robot.wait_status(
            lambda s: s["mode"] == "walking" and s["plan"]["generation"] > gen0
            and s["plan"]["kind"] != "explore" and s["coverage"][0] == s["coverage"][1]
            and walk_reward(slippery, s["plan"]["walk"])[0] > 0,
            600 * SLOW, "re-learned and re-planned for the new surface",
        )  # fmt: skip
        new_walk = s["plan"]["walk"]
        best = plan_on(new_csv)
        jx = walk_reward(slippery, new_walk)[0]
        assert jx >= 0.9 * best["objective"]["x"], (
            f"the new gait {new_walk} makes J_x {jx:.2f} on the new surface; its optimum is "
            f"{best['objective']['x']} ({best['walk']})"
        )
        assert walk_reward(slippery, old_walk)[0] < 0, "the old gait would go backwards now"
        print(
            f"new gait {new_walk}: J_x {jx:.2f} on the new surface "
            f"(optimum {best['objective']['x']})"
        )
        learned = read_rewards(robot.rewards())
        worst = max(abs(learned[a][0] - slippery[a][0]) for a in slippery)
        assert worst < 0.3, f"re-learned dx off by {worst:.2f} from the new surface"
    finally:
        robot.stop()
        out = request.config.getoption("--artifacts", default=None)
        if out:
            copy_artifacts(robot, Path(out) / "surface")
