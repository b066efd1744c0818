"""One robot's life on vcan: learn from scratch, walk +x, lose limb 2, change task, lose the camera,
meet garbage, and stop by SIGTERM and SIGKILL. The tests run in file order on one robot (a module
fixture), since each scenario starts from where the previous one left the robot.

Run: tests/e2e/run (builds, then runs this under tests/vm/vcan-run).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import re
import signal
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from harness import (
    HOST,
    PAPER,
    REPO,
    SLOW,
    VCAN,
    Json,
    Robot,
    body_dx,
    command_duties,
    copy_artifacts,
    plan_on,
    pose_of,
    read_recording,
    read_rewards,
    sample_counts,
    walk_reward,
)
from harness.recording import Message

pytestmark = pytest.mark.skipif(not VCAN, reason="needs vcan: run through tests/vm/vcan-run")

NOISE = ("--noise-xy", "0.02", "--noise-theta", "0.2", "--seed", "6")
TRUE = read_rewards(PAPER.read_text())


@pytest.fixture(scope="module")
def robot(
    tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest
) -> Iterator[Robot]:
    r = Robot(tmp_path_factory.mktemp("walk"))
    r.start(*NOISE)
    # Recorded from the start to the limb's repair (test_the_recording_holds_the_run).
    r.start_recording(r.dir / "run.mcap")
    yield r
    r.stop()
    out = request.config.getoption("--artifacts", default=None)
    if out:
        copy_artifacts(r, Path(out) / "walk")


def walking(s: Json) -> bool:
    """Walking a planned gait that the loop has adopted."""
    plan = s.get("plan")
    return (
        s["mode"] == "walking"
        and plan is not None
        and s["running_generation"] == plan["generation"]
    )


def adopted(gen: int) -> Callable[[Json], bool]:
    return lambda s: (s.get("running_generation") or 0) >= gen and s["mode"] == "walking"


def truth_after(robot: Robot, t_ns: int) -> list[dict[str, str]]:
    return [r for r in robot.transitions() if int(r["t_ns"]) >= t_ns]


def follows_walk(states: list[str], walk: list[str]) -> int:
    """How many of the consecutive transitions in `states` are arcs of the closed walk."""
    arcs = set(itertools.pairwise(walk))
    return sum((a, b) in arcs for a, b in itertools.pairwise(states))


def planned_vs_true(what: str, s: Json) -> None:
    """Prints the plan's J against its true J (the winner's curse: a gait chosen for its learned
    sum is planned optimistically)."""
    planned = s["plan"]["planned"]
    true = walk_reward(TRUE, s["plan"]["walk"])
    print(
        f"{what}: planned J ({planned[0]:.2f}, {planned[1]:.2f}, {planned[2]:.1f}), true "
        f"({true[0]:.2f}, {true[1]:.2f}, {true[2]:.1f}), {s['plan']['walk']}"
    )


def test_learns_from_scratch_then_walks_plus_x(robot: Robot) -> None:
    t_start = time.monotonic()
    s = robot.wait_status(lambda s: s["mode"] == "exploring", 60 * SLOW, "it explores")
    assert s["plan"] is None or s["plan"]["kind"] == "explore", s["plan"]
    # Until the camera's first fresh pose the robot stands: nothing is walked blind.
    if s["waiting_for_poses"]:
        assert s["observations"] == 0 and s["plan"] is None, s
    s = robot.wait_status(walking, 600 * SLOW, "exploration ends and a gait is walked")
    print(
        f"explored: walking {time.monotonic() - t_start:.0f} s after the daemon started, "
        f"{s['observations']} transitions ({s['without_pose']} without a pose, "
        f"{s['rejected']} rejected, {s['passed_through']} through another state), "
        f"{s['deciding_laps']} deciding laps"
    )
    planned_vs_true("+x", s)
    # Deciding samples end in the task's gait, within learning.decide_rounds laps.
    assert s["deciding"] is None and 0 <= s["deciding_laps"] <= 3, s
    covered, arcs = s["coverage"]
    assert arcs == 56 and covered == 56, f"coverage {s['coverage']}: every arc of 3 limbs"

    # The learned table is close to the truth (the camera's noise is 0.02 / 0.2 deg).
    learned = read_rewards(robot.rewards())
    assert set(learned) == set(TRUE), "the learned table has every arc of the complete graph"
    # Noise 0.02 / 0.2 deg. A few arcs may be learned as something else, correctly: when the VM
    # stalls, limbs that switch in one commanded transition can land outside the camera's
    # coincidence window, and the truth then applies two arcs (e.g. 110 -> 111 -> 101).
    errs = sorted(
        (max(abs(learned[a][0] - TRUE[a][0]), abs(learned[a][1] - TRUE[a][1])), a) for a in TRUE
    )
    errs_th = sorted((abs(learned[a][2] - TRUE[a][2]), a) for a in TRUE)
    close = sum(e < 0.3 for e, _ in errs)
    print(f"learned: median dx/dy error {errs[28][0]:.3f}, worst {errs[-1]}, {close}/56 within 0.3")
    assert errs[28][0] < 0.1, f"median dx/dy error {errs[28][0]:.3f}"
    assert close >= 52, f"only {close} of 56 arcs within 0.3 of the truth; worst {errs[-4:]}"
    assert sum(e < 3.0 for e, _ in errs_th) >= 52, f"dtheta errors: worst {errs_th[-4:]}"
    # Persisted in the state directory as well.
    on_disk = read_rewards((robot.state / "learned-rewards.csv").read_text())
    assert set(on_disk) == set(TRUE)
    # The observation log says what each sample was: every accepted one is there, each arc's
    # samples lie around its true reward, and dx is the start-to-end move in the start's frame.
    with (robot.state / "observations.csv").open() as f:
        observed = list(csv.DictReader(f))
    used = [r for r in observed if r["outcome"] in ("learned", "restarted")]
    # Exploring began with the camera live: the first transitions have their poses (before
    # the daemon waited for them, the guest's first 7-17 were walked blind). Two are allowed
    # to a camera stall longer than stale_ms right after its first pose.
    leading = next(i for i, r in enumerate(observed) if r["outcome"] != "no_pose")
    assert leading <= 2, f"the first {leading} transitions were walked without a pose"
    assert len(used) >= s["accepted"], f"{len(used)} samples logged, {s['accepted']} accepted"
    assert {(r["from"], r["to"]) for r in used} == set(TRUE), "a sample for every arc"
    sample_errs = sorted(abs(float(r["dx"]) - TRUE[r["from"], r["to"]][0]) for r in used)
    assert sample_errs[len(sample_errs) // 2] < 0.1, f"median sample dx error {sample_errs}"
    for r in used:
        th = math.radians(float(r["start_theta_deg"]))
        wx = float(r["end_x"]) - float(r["start_x"])
        wy = float(r["end_y"]) - float(r["start_y"])
        assert float(r["dx"]) == pytest.approx(wx * math.cos(th) + wy * math.sin(th), abs=1e-4)
        turn = (float(r["end_theta_deg"]) - float(r["start_theta_deg"]) + 180) % 360 - 180
        assert float(r["dtheta_deg"]) == pytest.approx(turn, abs=1e-3), r

    # The gait is (nearly) the true optimum: its true J(L) against the planner on the true table.
    best = plan_on(PAPER)
    walk = s["plan"]["walk"]
    jx, jy, jth = walk_reward(TRUE, walk)
    assert jx >= 0.9 * best["objective"]["x"], (
        f"gait {walk} makes J_x = {jx:.2f} on the true table; the optimum is "
        f"{best['objective']['x']} ({best['walk']})"
    )
    assert abs(jy) <= 1.5 and abs(jth) <= 7, f"true J of the gait ({jx}, {jy}, {jth})"

    # And the robot really goes +x (ground truth): one period forward by most of J_x, along the
    # gait (after a transit onto it, at most two arcs).
    t0 = s["adopted_ns"]
    robot.wait_for(
        lambda: len(truth_after(robot, t0)) >= len(walk) + 2, 120 * SLOW, "a full period is walked"
    )
    rows = truth_after(robot, t0)
    states = [r["to"] for r in rows]
    gained = body_dx(rows[0], rows[-1])
    assert gained > 0.5 * jx, f"one period moved {gained:.2f} along +x (J_x {jx:.2f}): {states}"
    assert follows_walk(states, walk) >= len(states) - 3, (
        f"the robot's transitions {states} do not follow the gait {walk}"
    )


def test_task_change_swaps_the_gait(robot: Robot) -> None:
    s = robot.status_now()
    old = s["plan"]["walk"]
    robot.task("-x")
    s = robot.wait_status(
        lambda s: s["plan"]["walk"] != old and s["running_generation"] == s["plan"]["generation"],
        60 * SLOW, "a -x gait runs",
    )  # fmt: skip
    walk = s["plan"]["walk"]
    planned_vs_true("-x", s)
    jx, _, _ = walk_reward(TRUE, walk)
    assert jx < -20, f"the -x gait {walk} makes J_x {jx} on the true table"
    # The command line sees the same: status, gait, graph and rewards.
    cli = json.loads(robot.cli("status", "--json").stdout)
    assert cli["status"]["plan"]["walk"] == walk if "status" in cli else cli["plan"]["walk"] == walk
    gait = json.loads(robot.cli("gait", "--json").stdout)
    assert gait["walk"] == walk, gait
    robot.cli("graph", "--svg", str(robot.dir / "graph.svg"))
    assert (robot.dir / "graph.svg").read_text().lstrip().startswith(("<svg", "<?xml"))
    robot.cli("rewards", "-o", str(robot.dir / "rewards.csv"))
    assert len(read_rewards((robot.dir / "rewards.csv").read_text())) == 56
    t0 = s["adopted_ns"]
    robot.wait_for(
        lambda: len(truth_after(robot, t0)) >= len(walk) + 2, 120 * SLOW, "a period of -x"
    )
    rows = truth_after(robot, t0)
    assert body_dx(rows[0], rows[-1]) < 0, "the robot does not go -x"
    robot.task("+x")
    robot.wait_status(
        lambda s: walk_reward(TRUE, s["plan"]["walk"])[0] > 20
        and s["running_generation"] == s["plan"]["generation"],
        60 * SLOW, "back to +x",
    )  # fmt: skip


def test_limb_2_fails_mid_walk(robot: Robot) -> None:
    before = robot.status()
    assert before is not None and walking(before)
    samples = before["accepted"]
    robot.inject("1.1:open-circuit")  # limb 2 = board 1, channel 1
    s = robot.wait_status(
        lambda s: 2 in s["faulty_limbs"] and s["plan"] and 2 in s["plan"]["stuck_limbs"]
        and s["running_generation"] == s["plan"]["generation"],
        60 * SLOW, "limb 2 is faulty and a gait without it runs",
    )  # fmt: skip
    walk = s["plan"]["walk"]
    # The operator is told what the board said, not just "hardware fault".
    assert "limb 2 (left): open circuit" in (s["last_fault"] or ""), s["last_fault"]
    assert all(state[1] == "0" for state in walk), f"the new gait {walk} uses limb 2"
    assert s["mode"] == "walking", "re-planned, not re-exploring"
    assert s["coverage"] == before["coverage"], "no re-learning after a limb fault"
    best = plan_on(PAPER, "--fail-limb", "2")
    planned_vs_true(f"limb 2 failed (optimum {best['objective']['x']})", s)
    jx, _, _ = walk_reward(TRUE, walk)
    # Nearly: on 4 states the arcs are small, so noise may pick the optimum's near-twin.
    assert jx >= best["objective"]["x"] - 1.0, f"{walk}: J_x {jx} vs {best['objective']}"
    # Keeps going +x, only through states with limb 2 relaxed, and the swap happened at a
    # boundary: every transition after adoption is a whole arc of the new gait or its transit.
    t0 = s["adopted_ns"]
    robot.wait_for(
        lambda: len(truth_after(robot, t0)) >= len(walk) + 2, 120 * SLOW, "a period on 3 limbs"
    )
    rows = truth_after(robot, t0)
    states = [r["to"] for r in rows]
    assert all(x[1] == "0" for x in states), f"limb 2 moved after the fault: {states}"
    assert body_dx(rows[0], rows[-1]) > 0, f"no +x progress after the fault: {states}"
    assert follows_walk(states, walk) >= len(states) - 3, f"{states} vs gait {walk}"
    assert robot.status_now()["accepted"] > samples, "learning goes on"


def test_limb_2_repaired_comes_back(robot: Robot) -> None:
    """The coil is repaired (sma-sim clears the fault): the full gait is planned again."""
    s0 = robot.status_now()
    assert 2 in s0["faulty_limbs"], "needs the fault of test_limb_2_fails_mid_walk"
    robot.inject("1.1:clear")
    robot.wait_status(
        lambda s: not s["faulty_limbs"] and s["plan"] and not s["plan"]["stuck_limbs"]
        and s["running_generation"] == s["plan"]["generation"],
        40 * SLOW, "limb 2 is back in the gait",
    )  # fmt: skip


def test_the_recording_holds_the_run(robot: Robot) -> None:
    """`softgait record` ran beside the robot from the start: its MCAP file, read with Foxglove's
    reader, holds the poses the daemon learned from, the bus as candump saw it, and the run's
    events, each topic in time order."""
    out = robot.dir / "run.mcap"
    began = time.monotonic()
    report = robot.stop_recording()
    print(f"recording: {report}")
    stopped = time.monotonic()
    rec = read_recording(out)
    read = time.monotonic()
    print(f"recording: stopped in {stopped - began:.1f} s, read in {read - stopped:.1f} s")
    for topic in ("/robot/pose", "/tf", "/can", "/status", "/events"):
        times = [m.log_time_ns for m in rec.on(topic)]
        assert times, f"nothing on {topic}"
        assert times == sorted(times), f"{topic} is not in time order"
        assert rec.counted[topic] == len(times), f"{topic}: the summary counts another number"
    poses = rec.on("/robot/pose")
    assert rec.on("/robot/pose")[0].schema == "foxglove.PoseInFrame"
    assert len(rec.on("/tf")) == len(poses) > 200, len(poses)

    # The poses the daemon took at the transitions' ends are the recording's (the same camera
    # frames; the same monotonic clock, shifted to wall time by one offset).
    offset = time.time_ns() - time.monotonic_ns()
    recorded = [
        (m.log_time_ns, m.body["pose"]["position"]["x"], m.body["pose"]["position"]["y"])
        for m in poses
    ]
    with (robot.state / "observations.csv").open() as f:
        ends = [
            (int(r["end_capture_ns"]) + offset, float(r["end_x"]), float(r["end_y"]))
            for r in csv.DictReader(f)
            if r["outcome"] == "learned"
        ]
    first, last = recorded[0][0], recorded[-1][0]
    ends = [e for e in ends if first + 1e9 < e[0] < last - 1e9]
    found = sum(
        any(abs(t - et) < 1e9 and abs(x - ex) < 2e-6 and abs(y - ey) < 2e-6 for t, x, y in recorded)
        for et, ex, ey in ends
    )
    # A pose reaches the recorder late when the guest stalls: kept. One overwritten in the
    # subscriber's 16-frame buffer by a longer stall is lost, and the recording says how many
    # (the camera's sequence has a gap), as it says what its own queue dropped: each missing
    # end pose must be among those.
    lost_note = r"camera frames lost \(gaps in the camera's sequence\), (\d+) in all"
    said_lost = [int(g.group(1)) for e in rec.events() if (g := re.search(lost_note, e))]
    # And what the recorder's own queue dropped (said at the end), poses among it.
    dropped_note = r"(\d+) messages dropped"
    said_dropped = [int(g.group(1)) for e in rec.events() if (g := re.search(dropped_note, e))]
    lost = (said_lost[-1] if said_lost else 0) + sum(said_dropped)
    print(f"recording: {found}/{len(ends)} learned transitions' end poses, {lost} frames lost")
    assert len(ends) > 50 and found >= 0.8 * len(ends), f"{found} of {len(ends)} end poses"
    assert len(ends) - found <= lost, f"{len(ends) - found} end poses missing, {lost} said lost"

    # The bus: every status and command frame candump saw while recording, the recording has.
    can = rec.on("/can")
    t0, t1 = can[0].log_time_ns / 1e9 + 1, can[-1].log_time_ns / 1e9 - 1
    seen = Counter((f.id, f.data) for f in robot.recorder.since(t0) if f.t < t1)
    got = Counter((m.body["id"], bytes.fromhex(m.body["data"])) for m in can)
    missing = sum((seen - got).values())
    # Frames the kernel dropped when the recorder fell behind the bus, the recording says.
    can_note = r"CAN frames lost \(the kernel dropped them.*\), (\d+) in all"
    can_lost = max((int(g.group(1)) for e in rec.events() if (g := re.search(can_note, e))),
                   default=0)  # fmt: skip
    print(
        f"recording: {sum(seen.values()) - missing}/{sum(seen.values())} of candump's frames,"
        f" {can_lost} said lost"
    )
    assert sum(seen.values()) > 500, seen
    assert missing <= 0.01 * sum(seen.values()) + can_lost + sum(said_dropped), missing
    kinds = Counter(m.body["kind"] for m in can)
    assert kinds["status"] and kinds["command"] and kinds["heartbeat"], kinds
    status = next(m.body for m in can if m.body["kind"] == "status")
    assert {"node", "channel", "duty_pct", "temperature_c", "activated"} <= set(status["decoded"])

    # The events: what an operator would look for, in order.
    said = rec.events()
    walked = next(i for i, e in enumerate(said) if e.startswith("gait ") and "(task)" in e)
    faulty = said.index("limb 2 faulty")
    assert walked < faulty < said.index("limb 2 repaired"), said
    fault = next(m.body for m in rec.on("/events") if m.body["message"].startswith("fault: "))
    assert "limb 2 (left): open circuit" in fault["message"] and fault["level"] == 3, fault
    assert "mode exploring -> walking" in said or said[1].startswith("daemon exploring"), said
    assert said[-1] == "recording stopped", said[-3:]
    modes = {m.body["status"]["mode"] for m in rec.on("/status")}
    assert "walking" in modes, modes

    # Every message path of the Foxglove layout the README ships finds data in this recording.
    layout = json.loads((REPO / "systemd" / "foxglove-layout.json").read_text())
    paths = [p["value"] for c in layout["configById"].values() for p in c.get("paths", [])] + [
        c["topicPath"] for c in layout["configById"].values() if "topicPath" in c
    ]
    paths += [t for c in layout["configById"].values() for t in c.get("topics", {})]
    paths += [c["topicToRender"] for c in layout["configById"].values() if "topicToRender" in c]
    for path in paths:
        on = re.match(r"[^.{]+", path)
        assert on, path
        assert any(message_path_value(path, m) is not None for m in rec.on(on.group(0))), path
    print(f"recording: checked in {time.monotonic() - began:.1f} s in all")


def message_path_value(path: str, m: Message) -> object:
    """What Foxglove's message path (`/topic{field==value}.field{k==v}.leaf`, the subset the
    layout uses) takes from one message, or None."""
    topic = re.match(r"[^.{]+", path)
    assert topic, path
    if m.topic != topic.group(0):
        return None
    value: object = m.body
    for name, filters in re.findall(r"\.?([A-Za-z_]*)((?:\{[^}]*\})*)", path[topic.end() :]):
        if name:
            if not isinstance(value, dict) or name not in value:
                return None
            value = value[name]
        for k, v in re.findall(r"\{(\w+)==([^}]+)\}", filters):
            if not isinstance(value, dict) or json.dumps(value.get(k)) != v.replace("'", '"'):
                return None
    return value


def test_camera_dies_and_comes_back(robot: Robot) -> None:
    robot.signal("camera", signal.SIGKILL)
    robot.procs["camera"].wait(30)
    # Dead: no pose can be captured after this (the poses' clock, CLOCK_MONOTONIC, as here).
    killed_ns = time.monotonic_ns()
    s0 = robot.status_now()
    s = robot.wait_status(
        lambda s: not s["vision_fresh"] and s["without_pose"] > s0["without_pose"] + 2,
        90 * SLOW, "transitions go on without poses",
    )  # fmt: skip
    assert s["mode"] == "walking", "walks open-loop"
    accepted = s["accepted"]
    time.sleep(3 * SLOW)
    s = robot.status_now()
    assert s["accepted"] == accepted, "learning is paused while the camera is gone"
    assert s["drifts"] == s0["drifts"], "no drift declared from missing poses"
    # The camera comes back where the robot really is (the boards kept walking it).
    last = robot.transitions()
    start = pose_of(last[-1]) if last else None
    restarted_ns = time.monotonic_ns()
    robot.start_camera(*NOISE, truth=robot.dir / "truth-2.csv", start=start)
    s = robot.wait_status(
        lambda s: s["vision_fresh"] and s["accepted"] > accepted + 2,
        120 * SLOW, "learning resumes with the new camera",
    )  # fmt: skip
    died = robot.log("softgaitd").count("a pose publisher died or left")
    assert died == 1, f"the killed camera is said {died} times in the daemon's log, not once"
    robot.truth = robot.dir / "truth-2.csv"
    # The jump from the last pose of the killed camera to the first of the new one must not be
    # learned as a reward. The daemon's observation log says which poses each sample came from:
    # no learned sample may start before the kill and end after it.
    with (robot.state / "observations.csv").open() as f:
        samples = [r for r in csv.DictReader(f) if r["outcome"] in ("learned", "restarted")]
    spanning = [
        r for r in samples
        if int(r["start_capture_ns"]) < killed_ns < int(r["end_capture_ns"])
    ]  # fmt: skip
    assert not spanning, f"learned across the camera restart: {spanning}"
    after = [r for r in samples if int(r["end_capture_ns"]) > killed_ns]
    assert len(after) >= 3, f"only {len(after)} samples learned after the restart"
    assert all(int(r["start_capture_ns"]) > restarted_ns for r in after), after
    # And the table as a whole stays close to the truth. Not every arc: a commanded transition
    # whose limbs switch further apart than the camera's coincidence window (a limb held long
    # relaxes later) is, correctly, learned as the two arcs the camera saw (e.g. 111 -> 100 ->
    # 000 for 111 -> 000), which test_learns_from_scratch_then_walks_plus_x allows as well.
    learned = read_rewards(robot.rewards())
    off = sorted((abs(learned[a][0] - TRUE[a][0]), a) for a in TRUE)
    assert sum(e < 0.3 for e, _ in off) >= 52, f"dx errors, worst: {off[-5:]}"


def test_garbage_floods_bad_poses_and_garbled_requests(robot: Robot) -> None:
    from softgait_vision import PosePublisher

    s0 = robot.status_now()
    t_garbage = time.monotonic()
    rewards0 = read_rewards(robot.rewards())
    # Bus: frames on the daemon's ids with wrong lengths, and a flood of them.
    bus = robot.recorder
    for i in range(2000):
        bus.send(0x181, bytes([i % 256]))  # a status frame one byte long
        bus.send(0x081, b"\xff")  # a truncated EMCY
        if i % 200 == 0:
            time.sleep(0.01)
    # Poses: NaN, out of order, teleporting, from a second publisher on the daemon's service.
    now = time.monotonic_ns()
    with PosePublisher(robot.service, source_id=9, node_name="e2e-bad-poses") as bad:
        bad.publish(math.nan, 0.0, 0.0, capture_ns=now)
        bad.publish(0.0, math.inf, 0.0, capture_ns=now)
        bad.publish(1.0, 1.0, 0.0, capture_ns=now - 10_000_000_000)  # older than the last seen
        # A teleport, three times: the daemon drains the two publishers in no set order, so a
        # camera frame captured just after one of these can arrive first and make it out of order.
        # The camera's frames in between are accepted, so three are no run that would re-anchor.
        for _ in range(3):
            bad.publish(1e6, -1e6, 0.0, capture_ns=time.monotonic_ns())
            time.sleep(0.1 * SLOW)
    # Control: garbage, a wrong command, a truncated line, a huge line.
    for payload in (b"\x00\xff garbage\n", b'{"cmd":"fly"}\n', b'{"cmd":"task","task":\n',
                    b"[" * 100_000 + b"\n"):  # fmt: skip
        reply = robot.raw_request(payload)
        assert reply, f"no reply to {payload[:30]!r}"
        answer = json.loads(reply)
        assert answer.get("ok") is False and answer.get("error"), f"{payload[:30]!r}: {answer}"
    time.sleep(2 * SLOW)
    s = robot.status_now()
    assert s["mode"] == "walking" and s["plan"]["walk"] == s0["plan"]["walk"], "the gait stays"
    io = s["loop"].get("io") or {}
    can_io, vision = io.get("can") or {}, io.get("vision") or {}
    can0 = (s0["loop"].get("io") or {}).get("can") or {}
    # Each garbage frame is counted: as invalid, or as dropped by the kernel when the flood
    # outran the daemon's receive buffer (a starved guest does not read every 10 ms).
    invalid = can_io.get("invalid_frames", 0) - can0.get("invalid_frames", 0)
    dropped = can_io.get("rx_dropped", 0) - can0.get("rx_dropped", 0)
    print(f"4000 garbage frames: {invalid} counted invalid, {dropped} dropped by the kernel")
    assert invalid > 0 and invalid + dropped >= 4000, f"4000 garbage frames not counted: {can_io}"
    assert vision.get("rejected_malformed", 0) >= 2, f"NaN/inf poses not rejected: {vision}"
    # The old pose and the three teleports come from a second source while the camera is live:
    # refused as such; or, when the flood above stalled the camera past the stale time (it can,
    # in the guest), as out of order, stale or a teleport.
    vision0 = (s0["loop"].get("io") or {}).get("vision") or {}
    kinds = ("other_source", "out_of_order", "stale", "teleport")
    refused = sum(vision.get(f"rejected_{k}", 0) - vision0.get(f"rejected_{k}", 0) for k in kinds)
    assert refused >= 4, f"the old pose and the teleports not all refused: {vision}"
    ticks = s["loop"]["ticks"] - s0["loop"]["ticks"]
    missed = s["loop"]["overruns"] - s0["loop"]["overruns"]
    print(f"during the garbage: {ticks} ticks, {missed} missed deadlines")
    if HOST == "vm-tcg":
        # Under software emulation the guest's one vCPU is shared by every process and stalls
        # with the host: missed deadlines there measure the emulator (54 % in one clean-clone
        # run, under 10 % in the one before, on the same code), so only that the loop kept
        # ticking is asserted (a stalled loop stops counting ticks).
        expected = (time.monotonic() - t_garbage) * robot.timing.rate_hz
        assert ticks >= expected / 2, f"{ticks} ticks in a window of {expected:.0f}: it stalled"
    else:
        # Natively at most 1 %; in a KVM guest 10 %.
        assert missed <= max(5, ticks // (10 if SLOW > 1 else 100)), (
            f"{missed} of {ticks} deadlines missed during the garbage"
        )
    # Learning went on meanwhile (real poses), so the rewards may move, but none is corrupted:
    # they stay as close to the truth as before the garbage.
    rewards = read_rewards(robot.rewards())
    close0 = sum(abs(rewards0[a][0] - TRUE[a][0]) < 0.3 for a in TRUE)
    close = sum(abs(rewards[a][0] - TRUE[a][0]) < 0.3 for a in TRUE)
    assert close >= close0 - 1, f"{close0} arcs within 0.3 of the truth before, {close} after"


def test_a_second_publisher_alternating_0_and_1e300_poisons_nothing(robot: Robot) -> None:
    """The issue's attack: a second pose publisher on the daemon's service alternating between 0
    and 1e300. Before, it re-anchored the teleport check, the learner restarted arcs from it, and
    the saved table (dx -2.9e302, var_dx inf) made the daemon refuse to start. Now: no re-anchor,
    the camera's poses still learned, every reward finite and as close to the truth as before, the
    zeros refused as a second source's; the
    SIGTERM scenario after this one restarts from the file saved here."""
    from softgait_vision import PosePublisher

    s0 = robot.status_now()
    rewards0 = read_rewards(robot.rewards())
    v0 = s0["loop"]["io"]["vision"]
    deadline = time.monotonic() + 6.0 * SLOW
    sent = 0
    with PosePublisher(robot.service, source_id=7, node_name="e2e-second-publisher") as bad:
        while time.monotonic() < deadline:
            x = 0.0 if sent % 2 == 0 else 1e300
            bad.publish(x, x, 0.0, capture_ns=time.monotonic_ns())
            sent += 1
            time.sleep(0.01)
    s = robot.status_now()
    vision = s["loop"]["io"]["vision"]
    assert vision["reanchors"] == v0.get("reanchors", 0), f"re-anchored on the attacker: {vision}"
    assert vision["rejected_malformed"] - v0["rejected_malformed"] >= sent // 3, vision
    # The zeros are plausible where the robot walked back near the origin: refused as a second
    # source's while the camera is live (taken, they made the drift test re-explore the robot).
    assert vision["rejected_other_source"] - v0.get("rejected_other_source", 0) >= sent // 3, vision
    assert s["accepted"] > s0["accepted"], "the camera's poses were still learned from"
    assert s["mode"] == "walking" and s["plan"]["walk"] == s0["plan"]["walk"], "the gait stays"
    rewards = read_rewards(robot.rewards())
    assert all(math.isfinite(v) and abs(v) < 1e3 for r in rewards.values() for v in r), rewards
    close0 = sum(abs(rewards0[a][0] - TRUE[a][0]) < 0.3 for a in TRUE)
    close = sum(abs(rewards[a][0] - TRUE[a][0]) < 0.3 for a in TRUE)
    assert close >= close0 - 1, f"{close0} arcs within 0.3 of the truth before, {close} after"
    print(f"second publisher: {sent} poses; vision {vision}")


def test_sigterm_zeroes_every_channel_and_restarts_without_exploring(robot: Robot) -> None:
    s0 = robot.status_now()
    assert walking(s0)
    tick = 1.0 / robot.timing.rate_hz
    t_kill = time.time()
    robot.signal("softgaitd", signal.SIGTERM)
    assert robot.wait_exit("softgaitd", 30 * SLOW) == 0, robot.log("softgaitd")[-2000:]
    time.sleep(0.5)
    cmds = robot.recorder.commands(since=t_kill)
    assert cmds, "no command frame after SIGTERM: the safe state was never sent"
    # Only commands already under way when the signal came may still heat: a time bound, not a
    # frame count, because in the loaded TCG guest the signal can take a few ticks to be handled
    # (two heating frames in one clean-clone run, 50 ms apart).
    first_zero = next((i for i, f in enumerate(cmds) if not any(command_duties(f))), None)
    assert first_zero is not None, f"no all-zero frame after SIGTERM: {cmds[:5]}"
    bound = 0.05 * SLOW
    late = [(round(f.t - t_kill, 3), command_duties(f)) for f in cmds[:first_zero]]
    assert cmds[first_zero].t - t_kill <= bound, f"heating {bound} s after SIGTERM: {late}"
    assert all(not any(command_duties(f)) for f in cmds[first_zero:])
    print(f"SIGTERM -> all-zero command frame: {1000 * (cmds[first_zero].t - t_kill):.1f} ms "
          f"(tick {1000 * tick:.1f} ms)")  # fmt: skip
    saved = (robot.state / "learned-rewards.csv").read_text()
    assert set(read_rewards(saved)) == set(TRUE), "the rewards are on disk"

    t_restart = time.monotonic()
    robot.start_daemon()
    s = robot.wait_status(lambda s: s["plan"] is not None, 60 * SLOW, "the restart plans")
    assert s["mode"] == "walking", f"restarted into {s['mode']}: it should plan from disk"
    assert s["coverage"][0] == s["coverage"][1], s["coverage"]
    print(f"restart to a plan: {time.monotonic() - t_restart:.1f} s")


def test_sigkill_boards_time_out_and_rewards_survive(robot: Robot) -> None:
    robot.wait_status(walking, 60 * SLOW, "walking again")
    flushed = (robot.state / "learned-rewards.csv").read_text()
    t_kill = time.time()
    robot.signal("softgaitd", signal.SIGKILL)
    robot.wait_exit("softgaitd", 10)
    timeout = robot.timing.board_heartbeat_timeout_ms / 1000
    time.sleep(timeout + 1.0 * SLOW)
    # The boards noticed the daemon's heartbeat stop and switched every output off by themselves.
    late = [f for f in robot.recorder.statuses(since=t_kill + timeout + 0.5 * SLOW)]
    assert late, "the boards stopped reporting"
    assert all(f.data[2] == 0 for f in late), (
        f"a channel still driven {timeout:.2f}s after the daemon died: "
        f"{[(f.data[0], f.data[2]) for f in late if f.data[2]][:5]}"
    )
    assert not robot.recorder.commands(since=t_kill + 0.05), "commands after SIGKILL"
    kept = (robot.state / "learned-rewards.csv").read_text()
    assert read_rewards(kept) == read_rewards(flushed) or len(read_rewards(kept)) == 56
    robot.start_daemon()
    s = robot.wait_status(lambda s: s["plan"] is not None, 60 * SLOW, "the restart plans")
    assert s["mode"] == "walking", "plans from the rewards as last flushed"
    back_text = robot.rewards()
    back, on_disk = read_rewards(back_text), read_rewards(kept)
    # The restarted daemon walks and learns at once: an arc it has observed again since may have
    # moved. Every other arc is exactly as flushed.
    seen, flushed_seen = sample_counts(back_text), sample_counts(kept)
    unchanged = [a for a in on_disk if seen[a] == flushed_seen[a]]
    assert len(unchanged) >= 40, f"only {len(unchanged)} arcs not observed since the restart"
    worst = max(abs(back[a][i] - on_disk[a][i]) for a in unchanged for i in range(3))
    assert worst < 1e-6, f"the restart's rewards differ from the file by {worst}"
