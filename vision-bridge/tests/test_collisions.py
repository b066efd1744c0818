"""The synthetic camera's map (`--map`): every ground-truth collision of the robot's disc with an
obstacle or the table's edge, counted once per contact, logged and in the truth CSV."""

import csv
import io
import subprocess
import sys
from pathlib import Path

import can
import pytest
from test_cli import cli
from test_ground_truth import PAPER, feed

from softgait_vision.map import Circle, Map, MapError, Polygon, parse_map, read_map
from softgait_vision.protocol import Status, encode_status
from softgait_vision.rewards import Pose2, Reward, RewardTable
from softgait_vision.sim import (
    DEFAULT_LIMBS,
    CameraModel,
    GroundTruth,
    SyntheticCamera,
    TruthWriter,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
import harness  # the e2e tests' reader of the truth CSV, from tests/

ONE_LIMB = [(1, 0)]
TABLE = (0.0, 0.0, 300.0, 200.0)


def line_table(up: float, down: float) -> RewardTable:
    """One limb: activating moves the robot `up` along its x axis, relaxing `down`."""
    return RewardTable(1, {("0", "1"): Reward(up, 0, 0), ("1", "0"): Reward(down, 0, 0)}, "line")


def walk(gt: GroundTruth, steps: int) -> None:
    """Toggles the limb `steps` times; every change is one applied arc (no coincidence window)."""
    for _ in range(steps):
        t = len(gt.transitions) + 1
        feed(gt, 100 * t, 0, gt.state == "0")


def truth(
    table: RewardTable, m: Map, start: tuple[float, float], limbs: list[tuple[int, int]] = ONE_LIMB
) -> GroundTruth:
    initial = "0" * len(limbs)
    return GroundTruth(
        table, limbs, start=Pose2(*start), coincidence_ms=0, initial=initial, map=m,
        now_ns=lambda: 7,
    )  # fmt: skip


def names(gt: GroundTruth) -> list[str]:
    return [c.obstacle for c in gt.collisions]


# A circle of radius 20 at (100, 100) and a robot of radius 10 on y = 100: contact while the
# centre is within 30 of it, 70 < x < 130 (touching at exactly 30 is not contact, as the planner).
CIRCLE_MAP = Map(TABLE, 10.0, (Circle((100.0, 100.0), 20.0),))


def test_walking_into_a_circle_counts_one_collision_while_in_contact() -> None:
    gt = truth(line_table(10, 10), CIRCLE_MAP, (20, 100))
    walk(gt, 5)  # to x = 70: touching, not overlapping
    assert gt.collisions == [] and gt.contacts == ()
    walk(gt, 1)  # to x = 80: contact begins
    assert names(gt) == ["circle 0"]
    (c,) = gt.collisions
    assert (c.pose.x, c.pose.y) == pytest.approx((80, 100))
    assert (c.from_state, c.to_state) == ("1", "0")  # the sixth arc
    assert c.t_ns == gt.transitions[-1].t_ns
    assert gt.transitions[-1].collisions == (c,)
    walk(gt, 4)  # x = 90 .. 120, still in contact: no new collision
    assert list(gt.contacts) == ["circle 0"]
    assert names(gt) == ["circle 0"]
    assert all(t.collisions == () for t in gt.transitions[6:])
    walk(gt, 2)  # x = 130 (left it), 140
    assert gt.contacts == () and names(gt) == ["circle 0"]


def test_leaving_and_touching_again_counts_two() -> None:
    gt = truth(line_table(10, -10), CIRCLE_MAP, (70, 100))  # back and forth: 80, 70, 80
    walk(gt, 1)
    assert names(gt) == ["circle 0"]
    walk(gt, 1)  # back to 70: out of contact
    assert gt.contacts == () and len(gt.collisions) == 1
    walk(gt, 1)
    assert names(gt) == ["circle 0", "circle 0"]
    assert [c.to_state for c in gt.collisions] == ["1", "1"]


def test_the_tables_edge_counts() -> None:
    gt = truth(line_table(10, 10), CIRCLE_MAP, (280, 100))
    walk(gt, 1)  # x = 290: the disc reaches x = 300, still on the table
    assert gt.collisions == []
    walk(gt, 1)  # x = 300: half of it over the edge
    assert names(gt) == ["edge"]
    walk(gt, 3)  # off the table and on: one episode
    assert names(gt) == ["edge"]
    # Every edge, not only x1; and a start pose in contact counts at the start.
    for start in [(5.0, 100.0), (150.0, 195.0), (150.0, 9.0), (295.0, 100.0)]:
        gt = truth(line_table(0, 0), CIRCLE_MAP, start)
        assert names(gt) == ["edge"], start
        (c,) = gt.collisions
        assert (c.from_state, c.to_state, c.t_ns) == ("", "", 7)


def test_a_step_across_a_thin_polygon_counts() -> None:
    wall = Polygon(((150.0, 50.0), (151.0, 50.0), (151.0, 150.0), (150.0, 150.0)))
    m = Map(TABLE, 2.0, (), (wall,))
    gt = truth(line_table(100, 100), m, (100, 100))
    walk(gt, 1)  # 100 -> 200 in one step: both ends 50 from the wall, the segment through it
    assert names(gt) == ["polygon 0"]
    assert gt.contacts == ()
    assert gt.collisions[0].pose.x == pytest.approx(200)
    # And a point robot (radius 0) across it, and a circle jumped across.
    gt = truth(line_table(100, 100), Map(TABLE, 0.0, (), (wall,)), (100, 100))
    walk(gt, 1)
    assert names(gt) == ["polygon 0"]
    gt = truth(line_table(100, 100), Map(TABLE, 1.0, (Circle((150.0, 100.0), 3.0),)), (100, 100))
    walk(gt, 1)
    assert names(gt) == ["circle 0"]


def test_polygon_contact_by_distance_and_inside() -> None:
    square = Polygon(((100.0, 100.0), (120.0, 100.0), (120.0, 120.0), (100.0, 120.0)))
    m = Map(TABLE, 5.0, (), (square,))
    assert m.contacts_at((110, 110)) == ["polygon 0"]  # centre inside
    assert m.contacts_at((96, 110)) == ["polygon 0"]  # 4 from the side
    assert m.contacts_at((96.5, 96.5)) == ["polygon 0"]  # 4.95 from the corner
    assert m.contacts_at((96, 96)) == []  # 5.66 from the corner
    assert m.contacts_at((94, 110)) == []
    assert m.contacts_along((90, 90), (130, 90)) == []
    assert m.contacts_along((90, 130), (130, 90)) == ["polygon 0"]  # through it, diagonally


def test_a_robot_that_touches_nothing_counts_zero() -> None:
    # The paper's gait, near a circle and a polygon it passes 1 unit clear of, never at an edge.
    table = RewardTable.from_csv(PAPER)
    gt = GroundTruth(
        table, DEFAULT_LIMBS, start=Pose2(100, 100), coincidence_ms=0, initial="111",
        map=Map(TABLE, 10.0),
    )  # fmt: skip
    gait = ["110", "111", "011", "111"] * 5  # from 111: +6 in x a period, single-limb changes
    t = 0
    for state in gait:
        for ch, bit in enumerate(state):
            t += 1
            feed(gt, t, ch, bit == "1")
    path = [(100.0, 100.0)] + [(tr.pose.x, tr.pose.y) for tr in gt.transitions]
    assert len(path) > 10 and max(x for x, _ in path) - 100 > 25, "the robot did not walk"
    ys = [y for _, y in path]
    xs = [x for x, _ in path]
    # Obstacles placed 1 unit (more than the disc's radius) beside the walk's extent.
    top, bottom = max(ys) + 10 + 1, min(ys) - 10 - 1
    circle = Circle((xs[ys.index(max(ys))], top + 20), 20.0)  # right above the walk's top
    poly = Polygon(((min(xs), bottom), (max(xs), bottom), (max(xs), bottom - 5)))
    m = Map(TABLE, 10.0, (circle,), (poly,))
    gt2 = GroundTruth(
        table, DEFAULT_LIMBS, start=Pose2(100, 100), coincidence_ms=0, initial="111", map=m,
    )  # fmt: skip
    t = 0
    for state in gait:
        for ch, bit in enumerate(state):
            t += 1
            feed(gt2, t, ch, bit == "1")
    assert len(gt2.transitions) == len(gt.transitions)
    assert gt2.collisions == [] and gt.collisions == []
    assert all(tr.contacts == () for tr in gt2.transitions)
    # The same walk with the circle 2 units nearer does hit it.
    m3 = Map(TABLE, 10.0, (Circle((circle.center[0], circle.center[1] - 2), 20.0),), (poly,))
    gt3 = GroundTruth(
        table, DEFAULT_LIMBS, start=Pose2(100, 100), coincidence_ms=0, initial="111", map=m3,
    )  # fmt: skip
    t = 0
    for state in gait:
        for ch, bit in enumerate(state):
            t += 1
            feed(gt3, t, ch, bit == "1")
    assert names(gt3) and set(names(gt3)) == {"circle 0"}


class NoBus:
    def recv(self, timeout: float = 0.0) -> None:
        return None


def status_msg(channel: int, activated: bool) -> can.Message:
    can_id, data = encode_status(Status(1, channel, 0, 0, 0, 25.0, activated, ()))
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


def test_the_camera_logs_and_writes_collisions(tmp_path: Path) -> None:
    gt = GroundTruth(
        line_table(10, -10), ONE_LIMB, start=Pose2(70, 100), coincidence_ms=0, initial="0",
        map=Map(TABLE, 10.0, (Circle((100.0, 100.0), 20.0),)),
    )  # fmt: skip
    path = tmp_path / "truth.csv"
    log: list[str] = []
    with path.open("w", newline="") as f:
        cam = SyntheticCamera(
            NoBus(), gt, CameraModel(), lambda *_: None, truth_writer=TruthWriter(f),
            log=log.append,
        )  # fmt: skip
        cam._capture()
        for i, on in enumerate([True, False, True]):  # 80 (hit), 70 (left), 80 (hit again)
            cam._handle(status_msg(0, on), 1000 + i)
            cam._capture()
        # Every row is flushed as written: a reader sees it before the file is closed.
        text = path.read_bytes().decode()
    assert b"\r" not in path.read_bytes()
    assert text.endswith("\n")
    rows = list(csv.DictReader(io.StringIO(text)))
    assert [r["kind"] for r in rows] == [
        "frame", "transition", "collision", "frame", "transition", "frame",
        "transition", "collision", "frame",
    ]  # fmt: skip
    hits = [r for r in rows if r["kind"] == "collision"]
    assert [r["contact"] for r in hits] == ["circle 0", "circle 0"]
    assert [(r["from"], r["to"], r["state"]) for r in hits] == [("0", "1", "1")] * 2
    assert [float(r["x"]) for r in hits] == [80.0, 80.0]
    assert [r["t_ns"] for r in hits] == ["1000", "1002"]
    assert [r["contact"] for r in rows if r["kind"] == "frame"] == ["", "circle 0", "", "circle 0"]
    assert [r["contact"] for r in rows if r["kind"] == "transition"] == ["circle 0", "", "circle 0"]
    assert [m for m in log if "collision" in m] == [
        "warning: collision 1: the robot hit circle 0 after arc 0 -> 1, at (80.000, 100.000, "
        "0.00 deg)",
        "warning: collision 2: the robot hit circle 0 after arc 0 -> 1, at (80.000, 100.000, "
        "0.00 deg)",
    ]
    # The e2e harness's readers: collisions, and transitions and frames as before.
    assert harness.collisions(path) == hits
    transitions, frames = harness.read_truth(path)
    assert [r["to"] for r in transitions] == ["1", "0", "1"] and len(frames) == 4
    # A row still being written (no newline yet) is not read as a row.
    with path.open("a") as f:
        f.write("collision,1003,1,0,1,80.0")
    assert harness.collisions(path) == hits


def test_without_a_map_nothing_is_tested_and_the_csv_keeps_its_rows() -> None:
    gt = GroundTruth(line_table(1000, 1000), ONE_LIMB, coincidence_ms=0, initial="0")
    walk(gt, 3)
    assert gt.collisions == [] and gt.contacts == ()
    out = io.StringIO()
    TruthWriter(out).transition(gt.transitions[0])
    header, row = out.getvalue().split("\n")[:2]
    assert header.endswith(",outlier,contact")
    assert row.startswith("transition,") and row.endswith(",")


GOOD = (
    "[table]\nbounds = [0, 0, 300, 200]\nrobot_radius = 15\n"
    "[[circle]]\ncenter = [150, 100]\nradius = 40\n"
    "[[polygon]]\npoints = [[200, 20], [240, 20], [240, 60]]\n"
)


def test_a_good_map_reads(tmp_path: Path) -> None:
    p = tmp_path / "map.toml"
    p.write_text(GOOD + "[[polygon]]\npoints = [[10.5, 20], [40, 20], [40, 60], [10, 60]]\n")
    m = read_map(p)
    assert m.bounds == TABLE and m.robot_radius == 15
    assert m.circles == (Circle((150, 100), 40),)
    assert [len(q.points) for q in m.polygons] == [3, 4]
    assert m.names == ["edge", "circle 0", "polygon 0", "polygon 1"]
    assert parse_map("[table]\nbounds = [0, 0, 1, 1]\nrobot_radius = 0\n", "m").circles == ()


BAD_MAPS = [
    ("[table]\nbounds = [0, 0, 300, 200\nrobot_radius = 15\n", "at line 3"),
    (GOOD.replace("radius = 40", "raduis = 40"), "line 6: unknown key 'raduis' in circle 0"),
    (
        GOOD.replace("robot_radius = 15", "robot_radius = 15\nsize = 3"),
        "line 4: unknown key 'size'",
    ),
    (GOOD + "[pose]\nx = 1\n", "line 9: unknown key 'pose' in the map"),
    (GOOD.replace("radius = 40", "radius = -4"), "circle 0: radius -4: expected radius > 0"),
    (GOOD.replace("center = [150, 100]", "center = [150]"), "circle 0: center: expected 2 num"),
    (GOOD + "[[polygon]]\npoints = [[0, 0], [1, 1]]\n", "polygon 1: needs 3 to 1024 points"),
    (GOOD + "[[polygon]]\npoints = [[0, 0], [1, 1], [2, nan]]\n", "polygon 1: every point"),
    (GOOD.replace("[0, 0, 300, 200]", "[300, 0, 0, 200]"), "table bounds [300.0, 0.0, 0.0, 200.0]"),
    (GOOD.replace("robot_radius = 15", "robot_radius = -1"), "robot_radius -1.0: expected"),
    (GOOD.replace("robot_radius = 15", "robot_radius = 100"), "robot does not fit on the table"),
    (GOOD.replace("robot_radius = 15", "robot_radius = '15'"), "robot_radius: expected a number"),
    (GOOD.replace("[table]\n", "[tabel]\n"), "unknown key 'tabel'"),
    ("[[circle]]\ncenter = [1, 1]\nradius = 1\n", "missing [table]"),
    ("[table]\nbounds = [0, 0, 300, 200]\n", "[table]: missing robot_radius"),
    (GOOD.replace("[[circle]]", "[circle]"), "circle must be an array of tables"),
]


@pytest.mark.parametrize("text,message", BAD_MAPS)
def test_bad_maps_give_clear_errors(text: str, message: str, tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(MapError) as e:
        read_map(p)
    assert str(e.value).startswith(f"map {p}: "), e.value
    assert message in str(e.value)


@pytest.mark.parametrize(
    "text,message",
    [BAD_MAPS[0], BAD_MAPS[1], BAD_MAPS[4], BAD_MAPS[6], (None, "cannot read map /nonexistent")],
)
def test_the_cli_refuses_a_bad_map_with_exit_2(
    text: str | None, message: str, tmp_path: Path
) -> None:
    p = Path("/nonexistent/map.toml")
    if text is not None:
        p = tmp_path / "bad.toml"
        p.write_text(text)
    done = cli("sim", "--rewards", PAPER, "--can-interface", "virtual", "--map", p)
    assert done.returncode == 2, done.stderr
    assert f"softgait-vision sim: error: {'map ' + str(p) if text else ''}" in done.stderr
    assert message in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


def test_the_cli_reports_a_start_pose_on_the_edge(service: str, tmp_path: Path) -> None:
    m = tmp_path / "map.toml"
    m.write_text(GOOD)
    truth_csv = tmp_path / "truth.csv"
    done = subprocess.run(
        [Path(sys.executable).parent / "softgait-vision", "sim", "--rewards", PAPER,
         "--can-interface", "virtual", "--can-channel", "maptest", "--service", service,
         "--initial-state", "000", "--duration", "0.5", "--map", m, "--truth-csv", truth_csv,
         "--start", "10", "100", "0"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "map " + str(m) + ": 1 circles, 1 polygons, robot radius 15" in done.stderr
    assert (
        "softgait-vision sim: warning: collision 1: the robot hit edge at the start pose, at "
        "(10.000, 100.000, 0.00 deg)" in done.stderr
    )
    assert ", 1 collisions, " in done.stderr
    assert b"\r" not in truth_csv.read_bytes()
    (hit,) = harness.collisions(truth_csv)
    assert (hit["contact"], hit["from"], hit["to"], hit["x"]) == ("edge", "", "", "10.000000")
    _, frames = harness.read_truth(truth_csv)
    assert frames and all(f["contact"] == "edge" for f in frames)
