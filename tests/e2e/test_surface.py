"""The surface changes under a walking robot: the sim's scheduled reward-table change.

The robot starts with rewards already learned (a state directory from an earlier run on the
paper's table), so it walks the +x optimum at once. At SURFACE_S the synthetic camera switches to
a table on which every transition pushes the other way along x (a surface that slips backwards):
the planned period reward no longer matches what is observed, the daemon declares drift, keeps the
old table aside, re-explores, and walks the optimum of the new surface.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from harness import PAPER, SLOW, VCAN, Robot, copy_artifacts, plan_on, read_rewards, walk_reward

pytestmark = pytest.mark.skipif(not VCAN, reason="needs vcan: run through tests/vm/vcan-run")

SURFACE_S = 30 * SLOW
HEADER = "from,to,dx,dy,dtheta,count,var_dx,var_dy,var_dtheta,weight,seconds"


def learned_state(table: dict, path: Path) -> None:
    """A state directory's learned-rewards.csv, as the daemon writes it, from a known table."""
    lines = [HEADER]
    for (a, b), (dx, dy, dth) in sorted(table.items()):
        lines.append(f"{a},{b},{dx},{dy},{dth},5,0.0004,0.0004,0.04,5,0.4")
    path.write_text("\n".join(lines) + "\n")


def test_surface_change_is_detected_relearned_and_replanned(tmp_path, request):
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
        s = robot.wait_status(lambda s: s["mode"] == "walking", 60 * SLOW, "it walks at once")
        old_walk = s["plan"]["walk"]
        assert walk_reward(true, old_walk)[0] > 30, f"not the paper's +x optimum: {old_walk}"
        assert s["drifts"] == 0
        s = robot.wait_status(
            lambda s: s["drifts"] >= 1, SURFACE_S + 240 * SLOW, "drift is declared"
        )
        assert (robot.state / "learned-rewards.before-drift.csv").exists(), (
            "the table learned before the drift was not kept"
        )
        kept = read_rewards((robot.state / "learned-rewards.before-drift.csv").read_text())
        assert max(abs(kept[a][0] - true[a][0]) for a in true) < 0.3, "the kept table changed"
        s = robot.wait_status(
            lambda s: s["mode"] == "walking" and s["plan"]["walk"] != old_walk
            and s["coverage"][0] == s["coverage"][1],
            600 * SLOW, "re-learned and re-planned",
        )  # fmt: skip
        new_walk = s["plan"]["walk"]
        best = plan_on(new_csv)
        jx = walk_reward(slippery, new_walk)[0]
        assert jx >= 0.9 * best["objective"]["x"], (
            f"the new gait {new_walk} makes J_x {jx:.2f} on the new surface; its optimum is "
            f"{best['objective']['x']} ({best['walk']})"
        )
        assert walk_reward(slippery, old_walk)[0] < 0, "the old gait would go backwards now"
        learned = read_rewards(robot.rewards())
        worst = max(abs(learned[a][0] - slippery[a][0]) for a in slippery)
        assert worst < 0.3, f"re-learned dx off by {worst:.2f} from the new surface"
    finally:
        robot.stop()
        out = request.config.getoption("--artifacts", default=None)
        if out:
            copy_artifacts(robot, Path(out) / "surface")
