"""Navigation on vcan, closed loop on the synthetic camera (with its noise), judged from outside:
the camera's ground truth says where the robot really is and whether its disc ever touched an
obstacle or the table's edge (`softgait-vision sim --map`).

The robot starts with the paper's rewards already learned (a state directory from an earlier
run), on a table with a post in the middle. In file order on one robot: a goal behind the post;
an S-shaped path; limb 2 fails mid-route; the camera stops mid-route; goals it must refuse.

Run: tests/e2e/run -k navigate (builds, then runs this under tests/vm/vcan-run).
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from harness import (
    PAPER,
    SLOW,
    VCAN,
    Json,
    Robot,
    copy_artifacts,
    learned_state,
    pose_of,
    read_rewards,
    read_truth,
)

pytestmark = pytest.mark.skipif(not VCAN, reason="needs vcan: run through tests/vm/vcan-run")

NOISE = ("--noise-xy", "0.02", "--noise-theta", "0.2", "--seed", "11")
MAP = """\
# The paper's table for navigating: a post in the middle, the robot (radius 3) at the origin.
[table]
bounds = [-25, -40, 100, 40]
robot_radius = 3
[[circle]]
center = [30, 0]
radius = 6
"""
TOLERANCE = 4.0
# A route here is 20-60 transitions of about a second each in the emulated guest.
ROUTE_S = 150 * SLOW


@pytest.fixture(scope="module")
def robot(
    tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest
) -> Iterator[Robot]:
    r = Robot(tmp_path_factory.mktemp("navigate"))
    learned_state(read_rewards(PAPER.read_text()), r.state / "learned-rewards.csv")
    map_file = r.dir / "table.toml"
    map_file.write_text(MAP)
    r.start(*NOISE, map=map_file)
    try:
        # With rewards learned it walks its task (+x, toward the post) at once: stopped at the
        # next boundary, so that every route starts from rest and clear of the post.
        r.wait_status(lambda s: s["mode"] == "walking", 60 * SLOW, "it walks at once")
        r.cli("stop")
        r.wait_status(lambda s: s["mode"] == "stopped", 60 * SLOW, "it stands")
        # The loop's view (status.vision_fresh is the last transition's, and a standing robot
        # makes none).
        r.wait_status(lambda s: s["loop"]["io"]["vision"]["fresh"], 60 * SLOW, "poses arrive")
        assert not r.collisions(), f"it touched before navigating: {r.collisions()}"
    except AssertionError as e:
        out_dir = request.config.getoption("--artifacts", default=None)
        if out_dir:
            r.stop()
            copy_artifacts(r, Path(out_dir) / "navigate")
        raise AssertionError(f"{e}\ncamera log:\n{r.log('camera')[-3000:]}") from None
    out = r.cli("map", str(map_file))
    assert "map set" in out.stdout, out.stdout
    yield r
    r.stop()
    out_dir = request.config.getoption("--artifacts", default=None)
    if out_dir:
        copy_artifacts(r, Path(out_dir) / "navigate")


@pytest.fixture(autouse=True)
def artifacts_each(robot: Robot, request: pytest.FixtureRequest) -> Iterator[None]:
    """The logs after every scenario, not only at the module's end (a guest cut off by its time
    limit keeps what the scenarios before wrote)."""
    yield
    out_dir = request.config.getoption("--artifacts", default=None)
    if out_dir:
        copy_artifacts(robot, Path(out_dir) / f"navigate-{request.node.name}")


def nav(s: Json) -> Json:
    n: Json = s.get("navigation") or {}
    return n


def true_pose(robot: Robot) -> tuple[float, float, float]:
    """Where the robot really is: the camera's latest ground-truth frame."""
    frames = read_truth(robot.truth)[1]
    assert frames, "the camera wrote no frame"
    return pose_of(frames[-1])


def settled(robot: Robot, what: str, timeout: float = 0.0) -> Json:
    """Waits until the navigator arrives, fails or is cancelled, printing its progress (pytest -s
    shows it) every 10 s."""
    deadline = time.monotonic() + (timeout or ROUTE_S)
    shown = 0.0
    while True:
        s = robot.status_now()
        n = nav(s)
        if n.get("phase") in ("arrived", "failed", "cancelled"):
            return s
        if time.monotonic() - shown > 10:
            shown = time.monotonic()
            print(f"  {what}: {n.get('phase')} pose {n.get('pose')} left {n.get('distance_left')}"
                  f" transitions {n.get('transitions_left')} re-plans {n.get('replans')}"
                  f" routes {n.get('routes')} plan_ms {n.get('plan_ms')} ({n.get('why')});"
                  f" vision {s['loop'].get('io', {}).get('vision')}",
                  flush=True)  # fmt: skip
        assert time.monotonic() < deadline, (
            f"{what}: not within {timeout or ROUTE_S:.0f} s: {n}\n{robot.log('softgaitd')[-4000:]}"
        )
        robot.alive("softgaitd")
        robot.alive("camera")
        time.sleep(1.0)


def arrive(robot: Robot, what: str) -> Json:
    s = settled(robot, what)
    assert nav(s)["phase"] == "arrived", f"{what}: {nav(s)}"
    assert s["mode"] == "stopped", "arrived: standing"
    return s


def no_collisions(robot: Robot) -> None:
    hits = robot.collisions()
    assert not hits, f"the robot touched: {hits}"


def close_to(robot: Robot, x: float, y: float) -> float:
    # The camera's frames lag the last arc by at most a frame: wait for the robot to stand.
    time.sleep(2 * SLOW)
    px, py, _ = true_pose(robot)
    d = math.hypot(px - x, py - y)
    assert d <= TOLERANCE + 0.5, f"the robot stands at ({px:.2f}, {py:.2f}), {d:.2f} from the goal"
    return d


def walking_a_route(robot: Robot) -> None:
    """Waits until the robot walks a route with more than 8 transitions left (room for a fault
    or a camera stop mid-route)."""
    robot.wait_status(
        lambda s: nav(s).get("phase") == "walking" and nav(s)["transitions_left"] > 8,
        120 * SLOW, "walking a route",
    )  # fmt: skip


def test_goes_around_the_post_to_a_goal_behind_it(robot: Robot) -> None:
    out = robot.cli("goto", "60", "0", "--tolerance", str(TOLERANCE))
    assert "goto" in out.stdout, out.stdout
    robot.wait_status(lambda s: s["mode"] == "navigating", 30 * SLOW, "it navigates")
    arrive(robot, "arrived behind the post")
    close_to(robot, 60, 0)
    no_collisions(robot)
    # It went around: while beside the post its center was clear of the post's disc.
    beside = [pose_of(f) for f in read_truth(robot.truth)[1] if 24 <= float(f["x"]) <= 36]
    assert beside, "never beside the post"
    assert min(math.hypot(x - 30, y) for x, y, _ in beside) > 9, "through the post"


def test_follows_an_s_shaped_path(robot: Robot) -> None:
    path = robot.dir / "s-path.csv"
    path.write_text("x,y\n45,18\n20,18\n8,-12\n-8,-12\n")
    t0 = len(read_truth(robot.truth)[1])
    robot.cli("follow", str(path), "--half-width", "10", "--tolerance", str(TOLERANCE))
    s = arrive(robot, "the path's end")
    close_to(robot, -8, -12)
    no_collisions(robot)
    walked = [pose_of(f) for f in read_truth(robot.truth)[1][t0:]]
    for wx, wy in ((45, 18), (20, 18), (8, -12)):
        nearest = min(math.hypot(x - wx, y - wy) for x, y, _ in walked)
        assert nearest <= 10 + 1, f"waypoint ({wx}, {wy}) missed by {nearest:.1f}"
    assert nav(s)["target"] == "follow"


def test_limb_2_fails_mid_route_and_the_route_is_planned_again(robot: Robot) -> None:
    robot.cli("goto", "60", "-15", "--tolerance", str(TOLERANCE))
    walking_a_route(robot)
    replans = nav(robot.status_now())["replans"]
    robot.inject("1.1:open-circuit")  # limb 2 = board 1, channel 1
    robot.wait_status(lambda s: 2 in s["faulty_limbs"], 60 * SLOW, "limb 2 is faulty")
    s = robot.wait_status(
        lambda s: nav(s).get("phase") in ("arrived", "failed"), ROUTE_S, "arrived on two limbs"
    )
    n = nav(s)
    if n["phase"] == "failed":
        # Allowed only with a reason a user can act on.
        assert "no route" in (n["why"] or "") or "no gait" in (n["why"] or ""), n
    else:
        close_to(robot, 60, -15)
        assert n["replans"] > replans, n
    no_collisions(robot)
    assert s["mode"] != "exploring", "nothing re-learned"
    robot.inject("1.1:clear")
    robot.wait_status(lambda s: not s["faulty_limbs"], 60 * SLOW, "limb 2 is back")


def test_the_camera_stops_mid_route_and_the_robot_waits_for_it(robot: Robot) -> None:
    robot.cli("goto", "5", "20", "--tolerance", str(TOLERANCE))
    walking_a_route(robot)
    robot.signal("camera", signal.SIGSTOP)
    try:
        s = robot.wait_status(
            lambda s: nav(s).get("phase") in ("standing", "stopping")
            and s["loop"]["io"]["vision"]["fresh"] is False,
            60 * SLOW, "it stops without poses",
        )  # fmt: skip
        # Standing: no transition while the camera is out.
        obs = robot.wait_status(lambda s: nav(s).get("phase") == "standing", 30 * SLOW, "stands")[
            "observations"
        ]
        time.sleep(5 * SLOW)
        assert robot.status_now()["observations"] == obs, "it walked without poses"
        assert "pose" in (nav(s)["why"] or ""), nav(s)
    finally:
        robot.signal("camera", signal.SIGCONT)
    arrive(robot, "arrived once the camera is back")
    close_to(robot, 5, 20)
    no_collisions(robot)


def test_goals_it_cannot_reach_are_refused_with_the_reason(robot: Robot) -> None:
    refused = 5  # softgait's exit code for a request the daemon refused (daemon/README.md)
    inside = robot.cli("goto", "30", "0", check=False)
    assert inside.returncode == refused and "inside obstacle" in inside.stderr, inside.stderr
    off = robot.cli("goto", "500", "0", check=False)
    assert off.returncode == refused and "outside the table" in off.stderr, off.stderr
    # An enclosed goal: the daemon's map gets a ring of walls around (70, 25).
    ring = robot.dir / "ring.toml"
    walls = [
        [[60, 15], [80, 15], [80, 17], [60, 17]],
        [[60, 33], [80, 33], [80, 35], [60, 35]],
        [[60, 15], [62, 15], [62, 35], [60, 35]],
        [[78, 15], [80, 15], [80, 35], [78, 35]],
    ]
    ring.write_text(MAP + "".join(f"[[polygon]]\npoints = {w}\n" for w in walls))
    robot.cli("map", str(ring))
    robot.cli("goto", "70", "25", "--tolerance", "2")
    s = robot.wait_status(
        lambda s: nav(s).get("phase") in ("failed", "arrived"), ROUTE_S, "a refusal"
    )
    assert nav(s)["phase"] == "failed", nav(s)
    assert "no route" in (nav(s)["why"] or ""), nav(s)
    assert s["mode"] == "stopped"
    no_collisions(robot)
