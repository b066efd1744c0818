"""Ground truth: rewards composed in SE(2), one arc per observed state change."""

import itertools
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from softgait_vision.protocol import Status
from softgait_vision.rewards import Pose2, Reward, RewardTable, RewardTableError
from softgait_vision.sim import DEFAULT_LIMBS, GroundTruth, SimConfigError, Transition

PAPER = Path(__file__).resolve().parents[2] / "examples" / "paper-rewards.csv"
MS = 1_000_000


def se2(x: float, y: float, theta_deg: float) -> np.ndarray:
    t = math.radians(theta_deg)
    return np.array([[math.cos(t), -math.sin(t), x], [math.sin(t), math.cos(t), y], [0, 0, 1]])


def expected_pose(
    table: RewardTable,
    states: Sequence[str],
    start: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> tuple[float, float, float]:
    """Independent check: multiply homogeneous SE(2) matrices of the table's rewards."""
    m = se2(*start)
    for a, b in itertools.pairwise(states):
        r = table.arcs[a, b]
        m = m @ se2(r.dx, r.dy, r.dtheta_deg)
    return float(m[0, 2]), float(m[1, 2]), math.degrees(math.atan2(m[1, 0], m[0, 0]))


def status(channel: int, activated: bool, node: int = 1) -> Status:
    return Status(node, channel, 0, 100 if activated else 0, 0, 25.0, activated, ())


def feed(gt: GroundTruth, t_ms: int, channel: int, activated: bool) -> list[Transition]:
    return gt.on_status(status(channel, activated), t_ms * MS)


@pytest.fixture
def table() -> RewardTable:
    return RewardTable.from_csv(PAPER)


def test_paper_table_loads(table: RewardTable) -> None:
    assert table.limbs == 3 and len(table.arcs) == 56
    r = table.arcs["001", "111"]
    assert (r.dx, r.dy, r.dtheta_deg) == (3.5, 0.5, 0.0)


def test_a_gait_composes_in_se2(table: RewardTable) -> None:
    gt = GroundTruth(table, DEFAULT_LIMBS, coincidence_ms=25, initial="000")
    states = ["000", "100", "110", "010", "011", "111", "000", "010", "100"]
    t = 0
    for a, b in itertools.pairwise(states):
        t += 100
        for ch in range(3):
            if a[ch] != b[ch]:
                feed(gt, t + ch, ch, b[ch] == "1")  # one status frame per channel
    gt.advance((t + 100) * MS)
    assert [(tr.from_state, tr.to_state) for tr in gt.transitions] == list(
        itertools.pairwise(states)
    )
    x, y, th = expected_pose(table, states)
    assert gt.pose.x == pytest.approx(x) and gt.pose.y == pytest.approx(y)
    assert math.degrees(gt.pose.theta) == pytest.approx(th)
    # Rotation matters: 010 -> 100 turns 30 deg, so the following steps are not plain sums.
    assert abs(gt.pose.y - sum(table.arcs[a, b].dy for a, b in itertools.pairwise(states))) > 0.1


def test_limbs_switching_together_are_one_arc(table: RewardTable) -> None:
    gt = GroundTruth(table, DEFAULT_LIMBS, coincidence_ms=25, initial="000")
    feed(gt, 0, 1, True)
    feed(gt, 5, 2, True)  # within the window: 000 -> 011 is one arc
    assert gt.transitions == []
    gt.advance(30 * MS)
    assert [(t.from_state, t.to_state, t.t_ns) for t in gt.transitions] == [("000", "011", 0)]
    x, y, _th = expected_pose(table, ["000", "011"])
    assert (gt.pose.x, gt.pose.y) == pytest.approx((x, y))


def test_staggered_switching_passes_through_the_uncommanded_state(table: RewardTable) -> None:
    gt = GroundTruth(table, DEFAULT_LIMBS, coincidence_ms=25, initial="000")
    feed(gt, 0, 2, True)
    feed(gt, 300, 1, True)  # 300 ms later: 000 -> 001, then 001 -> 011
    gt.advance(400 * MS)
    assert [(t.from_state, t.to_state) for t in gt.transitions] == [("000", "001"), ("001", "011")]
    x, y, th = expected_pose(table, ["000", "001", "011"])
    assert (gt.pose.x, gt.pose.y) == pytest.approx((x, y))
    assert math.degrees(gt.pose.theta) == pytest.approx(th)


def test_a_flicker_inside_the_window_moves_nothing(table: RewardTable) -> None:
    gt = GroundTruth(table, DEFAULT_LIMBS, coincidence_ms=25, initial="000")
    feed(gt, 0, 0, True)
    feed(gt, 10, 0, False)
    gt.advance(50 * MS)
    assert gt.transitions == [] and gt.pose == Pose2()


def test_unmapped_channels_are_ignored(table: RewardTable) -> None:
    gt = GroundTruth(table, DEFAULT_LIMBS, coincidence_ms=0, initial="000")
    gt.on_status(status(3, True), 0)
    gt.on_status(status(0, True, node=2), 0)
    assert gt.state == "000" and gt.transitions == []


def test_a_camera_started_mid_walk_learns_the_state_before_moving_anything(
    table: RewardTable,
) -> None:
    """Started while the robot stands in 110, the camera must not invent the arc 000 -> 110."""
    gt = GroundTruth(table, DEFAULT_LIMBS, coincidence_ms=25)
    assert not gt.synced
    feed(gt, 0, 0, True)
    feed(gt, 1, 1, True)
    assert not gt.synced, "limb 3 has not reported yet"
    feed(gt, 2, 2, False)
    gt.advance(100 * MS)
    assert gt.synced and gt.state == "110"
    assert gt.transitions == [] and gt.pose == Pose2()
    # From then on changes are arcs as usual.
    feed(gt, 200, 0, False)
    gt.advance(300 * MS)
    assert [(t.from_state, t.to_state) for t in gt.transitions] == [("110", "010")]
    x, y, _th = expected_pose(table, ["110", "010"])
    assert (gt.pose.x, gt.pose.y) == pytest.approx((x, y))


def test_a_bad_initial_state_is_named(table: RewardTable) -> None:
    with pytest.raises(SimConfigError, match="initial state '01' must be 3 digits"):
        GroundTruth(table, DEFAULT_LIMBS, initial="01")


def test_limb_count_must_match_the_table(table: RewardTable) -> None:
    with pytest.raises(SimConfigError, match="2 limbs mapped but reward table"):
        GroundTruth(table, [(1, 0), (1, 1)])
    with pytest.raises(SimConfigError, match="share"):
        GroundTruth(table, [(1, 0), (1, 0), (1, 1)])


@pytest.mark.parametrize(
    "text,message",
    [
        ("a,b\n", "header must be"),
        ("from,to,dx,dy,dtheta\n000,001,1,2\n", ":2: expected 5 fields"),
        ("from,to,dx,dy,dtheta\n000,0a1,1,2,3\n", "field 'to'"),
        ("from,to,dx,dy,dtheta\n000,001,1,x,3\n", "field 'dy': 'x' is not a number"),
        ("from,to,dx,dy,dtheta\n000,000,1,1,3\n", "self-loop"),
        ("from,to,dx,dy,dtheta\n000,01,1,1,3\n", "must have 3 limbs"),
        ("from,to,dx,dy,dtheta\n000,001,1,1,nan\n", "not finite"),
        ("from,to,dx,dy,dtheta\n", "no arcs"),
    ],
)
def test_bad_reward_tables_name_the_problem(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "r.csv"
    p.write_text(text)
    with pytest.raises(RewardTableError, match=message):
        RewardTable.from_csv(p)


def test_the_daemons_learned_table_reads_with_its_statistics_columns(tmp_path: Path) -> None:
    # learned-rewards.csv as the daemon writes it (daemon/src/learning.rs), with what the planner
    # also accepts: a byte-order mark, comment lines and quoted cells.
    p = tmp_path / "learned-rewards.csv"
    p.write_text(
        "\ufefffrom,to,dx,dy,dtheta,count,var_dx,var_dy,var_dtheta,weight,seconds\n"
        "# learned on the test table\n"
        '"000","001",1.5,-0.25,3,4,0.01,0.02,0.5,3.4,1.2\n'
        "001,000,-1.5,0.25,-3,0,0,0,0,0,0\n"
    )
    table = RewardTable.from_csv(p)
    assert table.limbs == 3
    assert table.arcs["000", "001"] == Reward(1.5, -0.25, 3.0)
    assert table.arcs["001", "000"] == Reward(-1.5, 0.25, -3.0)
    assert RewardTable.from_text(p.read_text(), "reply").arcs == table.arcs


def test_softgait_rewards_output_reads_with_its_sample_statistics() -> None:
    # `softgait rewards` prints the means with their sample statistics (the planner's Stats
    # column set); the e2e harness reads the daemon's table that way.
    text = (
        "from,to,dx,dy,dtheta,count,var_dx,var_dy,var_dtheta\n"
        "000,001,1.5,-0.25,3,4,0.01,0.02,0.5\n001,000,-1.5,0.25,-3,0,0,0,0\n"
    )
    table = RewardTable.from_text(text, "softgait rewards")
    assert table.arcs["000", "001"] == Reward(1.5, -0.25, 3.0)
    assert len(table.arcs) == 2


@pytest.mark.parametrize(
    "text,message",
    [
        (
            "from,to,dx,dy,dtheta,count,var_dx,var_dy,var_dtheta,weight,seconds\n000,001,1,2,3\n",
            ":2: expected 11 fields, got 5",
        ),
        (
            "from,to,dx,dy,dtheta,count,var_dx,var_dy,var_dtheta,weight,seconds\n"
            "000,001,1,2,3,4,x,0,0,0,0\n",
            ":2: field 'var_dx': 'x' is not a number",
        ),
        ("from,to,dx,dy,dtheta,count\n000,001,1,2,3,4\n", ":1: header must be"),
        ("# only a comment\n", ":1: header must be"),
    ],
)
def test_bad_learned_tables_name_the_line_and_field(text: str, message: str) -> None:
    with pytest.raises(RewardTableError, match=message):
        RewardTable.from_text(text, "learned-rewards.csv")
