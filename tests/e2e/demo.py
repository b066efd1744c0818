"""The demo: the paper's three-limb robot in simulation on vcan, narrated live.

softgaitd drives simulated SMA boards (sma-sim) over CAN and learns from a synthetic camera
(softgait-vision sim) over iceoryx2: it explores every transition, plans the +x gait from what it
learned, loses limb 2 and re-plans, gets it back, then goes to a goal behind a post, closed loop
on the camera, which reports any collision, and stops. At the end it writes into
--out: route.svg (the table, the post, the route planned last and the path walked),
trajectory.svg and trajectory.pdf (one figure, with axes and time: ground truth against the poses
the daemon was sent and the transition ends it learned from or rejected, the events marked),
gait-graph.svg and gait-graph-limb-2-failed.svg (the daemon's live state graph with its gait,
before and after the fault), learned-rewards.csv, observations.csv (the daemon's log of every
transition's poses, sample and outcome), run.mcap (`softgait record`'s recording of the whole run:
open it in Foxglove with systemd/foxglove-layout.json), and the processes' logs.

Run it with ./demo (which sets up, builds and starts this through tests/vm/vcan-run).
"""

from __future__ import annotations

import argparse
import itertools
import math
import shutil
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path

# Run as a script (./demo): the shared harness, tests/harness, from tests/ as conftest.py puts it.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from harness import (
    PAPER,
    SLOW,
    Json,
    Robot,
    copy_artifacts,
    plan_on,
    pose_of,
    read_rewards,
    read_truth,
)
from harness.plots import trajectory_plot

# The last act's table, around where the robot stands when it begins (the camera and the daemon
# take it then, so a user's surface, which leaves the robot anywhere, gets the same act): a post of
# radius POST_R at POST ahead along the table's x axis, the goal GOAL beyond it, the robot a disc
# of ROBOT_R; in the paper's units, scaled by the +x gait's stride against the paper's (34.5), so
# that a surface with strides ten times longer or shorter gets the same act.
POST, POST_R, GOAL, TOLERANCE, ROBOT_R, PAPER_STRIDE = 30.0, 8.0, 60.0, 4.0, 3.0, 34.5


def say(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def progress(
    robot: Robot, until: Callable[[Json], object], what: str, timeout: float, every: float = 3.0
) -> Json:
    """Prints one line of progress every `every` seconds until `until(status)` holds."""
    deadline = time.monotonic() + timeout
    next_print = 0.0
    while True:
        robot.alive("softgaitd")
        s = robot.status()
        if s is not None and until(s):
            return s
        if time.monotonic() > deadline:
            sys.exit(f"demo: timed out waiting until {what}; see {robot.dir}/softgaitd.log")
        if s is not None and time.monotonic() >= next_print:
            next_print = time.monotonic() + every
            rows = robot.transitions()
            pos = f"x {float(rows[-1]['x']):6.1f} y {float(rows[-1]['y']):6.1f}" if rows else ""
            cov = s["coverage"]
            mode = ("waiting" if s.get("waiting_for_poses")
                    else "deciding" if s.get("deciding") else s["mode"])  # fmt: skip
            say(f"  {mode:<9} arcs learned {cov[0]:2}/{cov[1]}  transitions {len(rows):3}  "
                f"poses accepted {s['accepted']:3}  {pos}")  # fmt: skip
        time.sleep(0.5)


def show_plan(s: Json, title: str) -> None:
    p = s["plan"]
    j = p["planned"]
    say(f"{title}: J(L) = ({j[0]:.1f}, {j[1]:.1f}, {j[2]:.1f}) over {len(p['walk']) - 1} "
        f"transitions, solved in {p['solve_ms']:.1f} ms")  # fmt: skip
    say(f"  gait: {' '.join(p['walk'])}")


def act_map(x: float, y: float, k: float) -> str:
    return (
        f"# softgait demo: the table around the robot at ({x:.3f}, {y:.3f}), a post ahead\n"
        f"[table]\nbounds = [{x - 30 * k:.3f}, {y - 45 * k:.3f}, {x + (GOAL + 30) * k:.3f}, "
        f"{y + 45 * k:.3f}]\nrobot_radius = {ROBOT_R * k:.4g}\n"
        f"[[circle]]\ncenter = [{x + POST * k:.3f}, {y:.3f}]\nradius = {POST_R * k:.4g}\n"
    )


def standing(robot: Robot, what: str) -> tuple[float, float]:
    """Waits until the robot really stands (no transition in the camera's truth for 3 s, 6 in the
    guest, so the arc under way and the relaxing one are done); returns its true position."""
    deadline = time.monotonic() + 120 * SLOW
    n, since = -1, time.monotonic()
    while time.monotonic() - since < max(3.0, SLOW):
        robot.alive("softgaitd")
        if (m := len(robot.transitions())) != n:
            n, since = m, time.monotonic()
        if time.monotonic() > deadline:
            sys.exit(f"demo: the robot did not stand still {what}; see {robot.dir}")
        time.sleep(0.5)
    x, y, _ = pose_of(read_truth(robot.truth)[1][-1])
    return x, y


def navigate(
    robot: Robot, map_file: Path, stride: float, out: Path, events: list[tuple[int, str]]
) -> str | None:
    """The last act, on three limbs again: to a goal behind a post, closed loop. None when the
    robot arrived without touching anything, else what went wrong. (On two limbs the paper's
    robot turns slowly: the same route takes 187 transitions instead of 33;
    tests/e2e/test_navigate.py fails limb 2 mid-route.)"""
    k = min(max(stride / PAPER_STRIDE, 0.01), 100.0)
    robot.cli("stop")
    x, y = standing(robot, "after the stop")
    map_file.write_text(act_map(x, y, k))
    reloads = robot.log("camera").count("map reloaded")
    robot.signal("camera", signal.SIGHUP)  # the camera reads its --map again: it judges the act
    deadline = time.monotonic() + 30 * SLOW
    while robot.log("camera").count("map reloaded") == reloads:
        if time.monotonic() > deadline:
            return f"the camera did not take the act's map (its log: {robot.dir}/camera.log)"
        time.sleep(0.2)
    robot.cli("map", str(map_file))
    gx, gy, tol = x + GOAL * k, y, TOLERANCE * k
    say(f"GOTO ({gx:.1f}, {gy:.1f}) within {tol:.3g}: a post of radius {POST_R * k:.3g} "
        f"stands at ({x + POST * k:.1f}, {y:.1f}), between it and the robot at "
        f"({x:.1f}, {y:.1f})")  # fmt: skip
    hits_before = len(robot.collisions())
    robot.cli("goto", f"{gx:.4f}", f"{gy:.4f}", "--tolerance", f"{tol:.4g}")
    events.append((time.monotonic_ns(), "goto"))
    # Bounded well inside ./demo's guest limit (1800 s), so a stuck robot is reported, and its
    # logs kept, rather than the guest cut off.
    deadline = time.monotonic() + 150 * SLOW
    shown = ""
    n: Json = {}
    while time.monotonic() < deadline:
        robot.alive("softgaitd")
        n = robot.status_now().get("navigation") or {}
        left = n.get("distance_left")
        line = (f"  {n.get('phase', '?'):<8} {left if left is not None else float('nan'):5.1f} "
                f"to go, {n.get('transitions_left') or 0:3} transitions left, gait "
                f"{n.get('gait') or '-'}, {n.get('replans') or 0} re-plans")  # fmt: skip
        if line != shown:
            say(line)
            shown = line
        if n.get("phase") in ("arrived", "failed", "cancelled"):
            break
        time.sleep(2.0)
    svg = robot.request({"cmd": "route"})
    if svg.get("ok"):
        (out / "route.svg").write_text(svg["svg"])
    hits = robot.collisions()[hits_before:]
    if hits:
        return f"the camera saw {len(hits)} collision(s): {hits[0]}"
    if n.get("phase") != "arrived":
        return f"navigation {n.get('phase')}: {n.get('why')}"
    tx, ty = standing(robot, "at the goal")
    miss = math.hypot(tx - gx, ty - gy)
    events.append((time.monotonic_ns(), "arrived"))
    say(f"arrived after {n.get('routes')} route(s) and {n.get('replans')} re-plan(s): the "
        f"camera's ground truth puts the robot {miss:.2f} from the goal; "
        "collisions it saw: 0")  # fmt: skip
    # The navigator's tolerance is on its own (noisy) pose; an eighth more on the truth.
    if miss > tol * 1.125:
        return f"the robot stands {miss:.2f} from the goal, beyond the tolerance {tol:.3g}"
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="folder for the plots and logs")
    ap.add_argument("--work", type=Path, default=Path("/tmp/softgait-demo"))
    ap.add_argument("--rewards", type=Path, default=PAPER,
                    help="the surface: a 3-limb reward table (CSV) the camera simulates and the "
                    "demo compares against (default: the paper's)")  # fmt: skip
    args = ap.parse_args()
    try:
        truth = read_rewards(args.rewards.read_text(), str(args.rewards))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        sys.exit(f"demo: --rewards {args.rewards}: {e}")
    if len(truth) != 56:
        sys.exit(f"demo: --rewards {args.rewards}: {len(truth)} arcs; the demo's robot has 3 "
                 "limbs, so its table needs all 56 (8 states, every ordered pair)")  # fmt: skip
    table = "the paper's table" if args.rewards == PAPER else args.rewards.name
    args.out.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(args.work, ignore_errors=True)
    robot = Robot(args.work)
    events: list[tuple[int, str]] = []
    t_start = time.monotonic()
    say("starting sma-sim (one board, three SMA limbs), the synthetic camera and softgaitd on "
        f"{robot.config.read_text().split('interface = ')[1].split()[0]}")  # fmt: skip
    map_file = robot.dir / "table.toml"
    map_file.write_text("# until the last act: the table only\n[table]\n"
                        "bounds = [-1e9, -1e9, 1e9, 1e9]\nrobot_radius = 0\n")  # fmt: skip
    act_failed: str | None = "not reached"

    try:
        robot.start("--noise-xy", "0.02", "--noise-theta", "0.2", "--seed", "1",
                    rewards=args.rewards.resolve(), map=map_file)  # fmt: skip
        robot.start_recording(robot.dir / "run.mcap")
        say("recording the run: softgait record (poses, the CAN bus, the daemon's events) into "
            "run.mcap")  # fmt: skip
        say("waiting for the camera: exploring begins with the first fresh pose (a transition "
            "walked blind would teach nothing)")  # fmt: skip
        t_wait = time.monotonic()
        progress(robot, lambda s: not s.get("waiting_for_poses"), "the camera is live", 300 * SLOW)
        say(f"the camera is live after {time.monotonic() - t_wait:.0f} s; exploring: walking "
            "every one of the 56 transitions of 3 limbs to learn its reward")  # fmt: skip
        s = progress(robot, lambda s: s["mode"] == "walking" and s["plan"] is not None,
                     "exploration ends", 900 * SLOW)  # fmt: skip
        learned = read_rewards(robot.rewards())
        errs = sorted((max(abs(learned[a][i] - truth[a][i]) for i in (0, 1)), a) for a in truth)
        median, (worst, arc) = errs[len(errs) // 2][0], errs[-1]
        say(f"learned all 56 rewards; dx/dy error against {table}: median "
            f"{median:.3f}, worst {worst:.3f} ({arc[0]} -> {arc[1]})")  # fmt: skip
        laps = s.get("deciding_laps", 0)
        say(f"then {laps} deciding lap(s): walks over the arcs the choice of gait depended on "
            "(another gait could have beaten the plan within the learned uncertainty)"
            if laps else "no deciding lap: no gait within the learned uncertainty could beat "
            "the plan by more than 3 %")  # fmt: skip
        walk = s["plan"]["walk"]
        say("the arcs of the gait it plans:")
        for a, b in dict.fromkeys(itertools.pairwise(walk)):  # each arc once, in walk order
            r, t = learned[a, b], truth[a, b]
            say(f"  {a} -> {b}: learned ({r[0]:5.2f}, {r[1]:5.2f}, {r[2]:5.1f})"
                f"   true ({t[0]:5.2f}, {t[1]:5.2f}, {t[2]:5.1f})")  # fmt: skip
        show_plan(s, "planned +x gait")
        best = plan_on(args.rewards)
        say(f"  (the planner on {table}, exact: J_x = {best['objective']['x']} by "
            f"{' '.join(best['walk'])})")  # fmt: skip
        events.append((time.monotonic_ns(), "walking +x"))
        graph = robot.request({"cmd": "graph"})
        if graph.get("ok"):
            (args.out / "gait-graph.svg").write_text(graph["svg"])
        n = len(robot.transitions())
        period = len(s["plan"]["walk"]) - 1
        progress(robot, lambda _s: len(robot.transitions()) >= n + 2 * period,
                 "two periods are walked", 300 * SLOW)  # fmt: skip
        say("FAULT: limb 2's SMA coil goes open-circuit (sma-sim reports an EMCY)")
        robot.inject("1.1:open-circuit")
        s = progress(robot, lambda s: s["plan"] and 2 in s["plan"]["stuck_limbs"]
                     and s["running_generation"] == s["plan"]["generation"],
                     "a gait without limb 2 runs", 120 * SLOW)  # fmt: skip
        events.append((s["last_fault_ns"] or time.monotonic_ns(), "limb 2 fails"))
        say(f"  fault: {s['last_fault']}")
        lat = (s["adopted_ns"] - s["last_fault_ns"]) / 1e6 if s["last_fault_ns"] else float("nan")
        show_plan(s, f"re-planned without re-learning ({lat:.1f} ms fault -> new gait)")
        n = len(robot.transitions())
        progress(robot, lambda _s: len(robot.transitions()) >= n + 2 * (len(s["plan"]["walk"]) - 1),
                 "two periods on three limbs", 300 * SLOW)  # fmt: skip
        graph = robot.request({"cmd": "graph"})
        if graph.get("ok"):
            (args.out / "gait-graph-limb-2-failed.svg").write_text(graph["svg"])
        say("REPAIR: limb 2's coil is fixed (sma-sim clears the fault)")
        robot.inject("1.1:clear")
        s = progress(robot, lambda s: not s["faulty_limbs"] and s["plan"]
                     and not s["plan"]["stuck_limbs"]
                     and s["running_generation"] == s["plan"]["generation"],
                     "the three-limb gait runs again", 120 * SLOW)  # fmt: skip
        events.append((time.monotonic_ns(), "limb 2 back"))
        show_plan(s, "planned again on three limbs")
        stride = math.hypot(*s["plan"]["planned"][:2])
        act_failed = navigate(robot, map_file, stride, args.out, events)
        (args.out / "learned-rewards.csv").write_text(robot.rewards())
        say("SIGTERM: softgaitd puts every channel at zero, saves the rewards, stops the boards")
        robot.signal("softgaitd", signal.SIGTERM)
        robot.wait_exit("softgaitd", 30 * SLOW)
        say(f"recorded {robot.stop_recording()}")
    finally:
        robot.stop()
        copy_artifacts(robot, args.out / "logs")
        if (robot.dir / "run.mcap").exists():
            shutil.copy(robot.dir / "run.mcap", args.out / "run.mcap")
    observations = robot.state / "observations.csv"
    if observations.exists():
        shutil.copy(observations, args.out / "observations.csv")
    trajectory_plot(robot.truth, observations, args.out / "trajectory.svg", events)
    rows = robot.transitions()
    say(f"done in {time.monotonic() - t_start:.0f} s: {len(rows)} transitions, the robot ended at "
        f"x {float(rows[-1]['x']):.1f}, y {float(rows[-1]['y']):.1f}")  # fmt: skip
    for name in ("trajectory.svg", "trajectory.pdf", "route.svg", "gait-graph.svg",
                 "gait-graph-limb-2-failed.svg", "learned-rewards.csv", "observations.csv",
                 "run.mcap", "logs/"):  # fmt: skip
        say(f"  {args.out / name}")
    if act_failed:
        say(f"demo: the last act failed: {act_failed}")
        # On a user's surface a goal no gait can reach is the surface's, said, not a failure of
        # the demo; touching the post or missing the goal is one on any surface.
        theirs = args.rewards != PAPER and act_failed.startswith("navigation failed")
        return 0 if theirs else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
