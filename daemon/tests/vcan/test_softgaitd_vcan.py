"""softgaitd end to end on a real SocketCAN interface (vcan), as real processes.

The daemon (`softgaitd --config`), simulated SMA boards (`sma-sim`, driver-can) and the synthetic
camera (`softgait-vision sim`, which integrates the pose from the paper's reward table as the
boards' activation feedback changes) talk over vcan and iceoryx2 shared memory; the test talks to
the daemon with `softgait status --json`, watches the bus with candump (can-utils) and listens
as systemd would on the daemon's $NOTIFY_SOCKET (READY=1, WATCHDOG=1, STOPPING=1).

Runs where tests/vm/vcan-run provides vcan (SOFTGAIT_VCAN) and SOFTGAIT_BIN_DIR names the built
softgaitd, softgait and sma-sim:
    tests/vm/vcan-run .venv/bin/python -m pytest -q -p no:cacheprovider daemon/tests/vcan
Thermal timing is fast (0.3 s to activate or relax) and the loop runs at 200 Hz because the
emulated guest is 15-50 times slower than a real machine; timeouts are loose for the same reason.
"""

import csv
import itertools
import json
import signal
import socket
import struct
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from harness import (
    PAPER,
    VCAN,
    WATCHDOG_S,
    Json,
    Robot,
    exe,
    plan_on,
    read_rewards,
    vcan_camera,
    vcan_robot,
)

pytestmark = pytest.mark.skipif(not VCAN, reason="needs a vcan interface (tests/vm/vcan-run)")


@pytest.fixture
def robot(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Robot]:
    r = vcan_robot(tmp_path, request.node.name)
    yield r
    r.stop()


def test_learns_the_paper_table_from_scratch_walks_x_survives_a_fault_and_stops_safe(
    robot: Robot,
) -> None:
    # 0. sd_notify: READY=1 once, when the control socket exists and the loop runs.
    deadline = time.monotonic() + 120
    while not robot.sd_notify.got("READY=1") and time.monotonic() < deadline:
        assert robot.daemon.poll() is None, f"softgaitd exited: {robot.log('softgaitd')}"
        time.sleep(0.2)
    ready = robot.sd_notify.got("READY=1")
    assert len(ready) == 1, (robot.sd_notify.messages, robot.log("softgaitd")[-3000:])
    assert ready[0][1], "READY=1 before the control socket existed"
    st = robot.cli_status()
    assert st.get("loop", {}).get("ticks", 0) > 0, f"READY=1 but the loop does not tick: {st}"

    # 1. No prior: explore every arc once, learn, plan +x; the table learned through real frames
    # and shared memory is the paper's, and so is the plan.
    st = robot.wait_cli(
        "learned and walking the +x plan",
        lambda s, _l: (
            s["mode"] == "walking"
            and s["plan"]
            and s["plan"]["kind"] == "task"
            and s["running_generation"] == s["plan"]["generation"]
        ),
        timeout_s=900,
    )
    learned = robot.state / "learned-rewards.csv"
    assert learned.exists(), "learned rewards not persisted"
    got = subprocess.run(
        [exe("softgait"), "rewards", "--config", str(robot.config)],
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    rows = list(csv.DictReader(got.splitlines()))
    truth = read_rewards(PAPER.read_text(), str(PAPER))
    assert len(rows) == len(truth) == 56, got
    for r in rows:
        want = truth[(r["from"], r["to"])]
        have = (float(r["dx"]), float(r["dy"]), float(r["dtheta"]))
        assert have == pytest.approx(want, abs=1e-3), (r, want)
    # The plan's +x objective is the optimum the planner finds on the paper's table.
    want_walk = plan_on(PAPER)["walk"]
    want_x = sum(truth[(a, b)][0] for a, b in itertools.pairwise(want_walk))
    assert st["status"]["plan"]["planned"][0] == pytest.approx(want_x, abs=1e-3), st["status"]
    assert st["loop"]["io"]["vision"]["fresh"] is True
    assert st["loop"]["io"]["can"]["invalid_frames"] == 0
    # It walks +x: a whole period observed with the planned reward.
    st = robot.wait_cli(
        "a full +x period observed",
        lambda s, _l: s["last_period"] is not None and s["last_period"]["observed"][0] > 1.0,
        timeout_s=300,
    )
    period = st["status"]["last_period"]
    assert period["observed"] == pytest.approx(period["planned"], abs=1e-3), period

    # 2. Limb 2's coil opens (sma-sim fault injection): EMCY -> limb fault -> re-plan without it.
    generation = st["status"]["plan"]["generation"]
    with robot.control.open("a") as f:
        f.write("1.1:open-circuit\n")
    st = robot.wait_cli(
        "re-planned around limb 2",
        lambda s, _l: (
            s["faulty_limbs"] == [2]
            and s["plan"]["generation"] > generation
            and s["plan"]["stuck_limbs"] == [2]
            and s["running_generation"] == s["plan"]["generation"]
        ),
        timeout_s=300,
    )
    assert all(state[1] == "0" for state in st["status"]["plan"]["walk"]), st["status"]["plan"]
    assert "limb 2 (left): open circuit" in st["status"]["last_fault"], st["status"]["last_fault"]
    # The re-planned gait is walked: transitions go on.
    seen = st["status"]["observations"]
    robot.wait_cli("walking without limb 2", lambda s, _l: s["observations"] > seen + 3, 300)

    # 3. The camera process dies (SIGKILL: iceoryx2 reports nothing): the daemon notices the dead
    # publisher, walks on open-loop with learning paused, and resumes when a camera returns.
    robot.procs["camera"].kill()
    robot.procs["camera"].wait()
    st = robot.wait_cli(
        "vision lost",
        lambda s, lp: (
            not s["vision_fresh"]
            and not lp["io"]["vision"]["fresh"]
            and lp["io"]["vision"]["publishers_alive"] == 0
        ),
        timeout_s=120,
    )
    blind = st["status"]["without_pose"]
    robot.wait_cli("walking open-loop", lambda s, _l: s["without_pose"] > blind + 2, 300)
    # One clear warning for the killed camera (its node seen dead), however long it stays away.
    lines = robot.log("softgaitd").splitlines()
    died = [ln for ln in lines if "a pose publisher died or left" in ln]
    assert len(died) == 1, died
    assert 'how="died"' in died[0], died
    vcan_camera(robot)
    accepted = st["status"]["accepted"]
    robot.wait_cli(
        "vision back, learning again",
        lambda s, lp: (
            s["vision_fresh"]
            and lp["io"]["vision"]["publishers_alive"] >= 1
            and s["accepted"] > accepted + 2
        ),
        timeout_s=300,
    )
    log = robot.log("softgaitd")
    assert log.count("a pose publisher died or left") == 1, log[-3000:]
    # The first camera at start, and the one that came back.
    assert log.count("a pose publisher is live") == 2, log[-3000:]

    # 4. CAN errors as the controller's driver reports them: error frames (CAN_ERR_FLAG | class)
    # on the interface, written here with cansend. First error-passive (CAN_ERR_CRTL with
    # CAN_ERR_CRTL_TX_PASSIVE, 128 transmit errors): shown and logged, but the boards are still
    # commanded; CAN_ERR_CRTL_ACTIVE ends it.
    faulty = robot.cli_status()["status"]["faulty_limbs"]
    subprocess.run(["cansend", VCAN, "20000004#0020000000008000"], check=True)
    st = robot.wait_cli(
        "error-passive shown",
        lambda _s, lp: lp["io"]["can"]["state"] == "error-passive",
        timeout_s=60,
    )
    assert st["status"]["faulty_limbs"] == faulty and not st["loop"]["io"]["can"]["bus_off"], st
    assert st["loop"]["io"]["can"]["error_passives"] == 1, st["loop"]["io"]["can"]
    subprocess.run(["cansend", VCAN, "20000004#0040000000000000"], check=True)
    robot.wait_cli(
        "error-active again",
        lambda _s, lp: lp["io"]["can"]["state"] == "error-active",
        timeout_s=60,
    )
    assert robot.log("softgaitd").count("CAN error-passive") == 1

    # Then bus-off (CAN_ERR_BUSOFF). Off the bus nothing is heard, so the boards are paused
    # (SIGSTOP) until the controller "restarts" (CAN_ERR_RESTARTED). Every limb is faulted and
    # every channel commanded 0 while off; then the limbs come back.
    generation = robot.cli_status()["status"]["plan"]["generation"]
    robot.procs["sma-sim"].send_signal(signal.SIGSTOP)
    time.sleep(0.5)
    # The error frame from a socket of the test's own, sent right after t_off: starting
    # cansend in the emulated guest took about half of the 1 s bound below (CI log, 0.50 s).
    with socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as can:
        can.bind((VCAN,))
        t_off = time.time()
        can.send(struct.pack("=IB3x8s", 0x20000040, 8, bytes(8)))  # CAN_ERR_BUSOFF
    st = robot.wait_cli(
        "bus-off: every limb faulted",
        lambda s, lp: (
            lp["io"]["can"]["bus_off"]
            and lp["io"]["can"]["state"] == "bus-off"
            and s["faulty_limbs"] == [1, 2, 3]
            and lp["io"]["can"]["known_mask"] == 0
        ),
        timeout_s=120,
    )
    # The daemon's status said bus-off by now: every command frame from here on is all-zero.
    t_known = time.time()
    assert st["loop"]["io"]["can"]["bus_offs"] == 1, st["loop"]["io"]["can"]
    s = st["status"]
    print(f"bus-off: mode {s['mode']}, last fault {s['last_fault']!r}, error {s['last_error']!r}")
    assert s["mode"] == "stopped" and "every limb is faulted" in s["last_error"], s
    time.sleep(1.0)
    commands = [(t, d) for t, i, d in robot.frames() if i == 0x201 and t >= t_off]
    assert commands, "no command frames after the bus-off"
    zero = next((t for t, d in commands if d[1:4] == b"\0\0\0"), None)
    assert zero is not None and zero - t_off < 1.0, commands[:5]
    # Not "every frame after the first zero one": a gait in its relaxed state commands zeros
    # too, so the first zero frame after the error frame need not be the safe state (a
    # clean-clone run with a CPU hog on the host failed that way).
    heated = [
        (round(t - t_off, 3), d[1:4].hex())
        for t, d in commands
        if t >= t_known and d[1:4] != b"\0\0\0"
    ]
    assert not heated, f"heated after the daemon reported bus-off: {heated[:5]}"
    print(f"bus-off error frame -> all-zero command frame: {(zero - t_off) * 1e3:.1f} ms")
    subprocess.run(["cansend", VCAN, "20000100#0000000000000000"], check=True)
    robot.procs["sma-sim"].send_signal(signal.SIGCONT)
    st = robot.wait_cli(
        "bus back: limbs 1 and 3 recovered, a new gait running",
        lambda s, lp: (
            not lp["io"]["can"]["bus_off"]
            and lp["io"]["can"]["state"] == "error-active"
            and 1 not in s["faulty_limbs"]
            and 3 not in s["faulty_limbs"]
            and s["plan"]["generation"] > generation
            and s["running_generation"] == s["plan"]["generation"]
            and s["mode"] == "walking"
        ),
        timeout_s=300,
    )
    assert st["status"]["last_error"] is None, st["status"]
    seen = st["status"]["observations"]
    robot.wait_cli("walking after the bus-off", lambda s, _l: s["observations"] > seen + 2, 300)
    log = robot.log("softgaitd")
    # The bus-off warning once (the limb fault it causes names it as the cause, too).
    assert log.count("CAN bus-off: the controller left the bus") == 1, log[-3000:]
    assert "limb 1 (front): CAN bus-off" in log, log[-3000:]
    assert log.count("CAN bus back") == 1, log[-3000:]

    # 5. SIGTERM: every channel to zero at once (within a tick, plus the guest's slowness), the
    # boards NMT-stopped, the rewards flushed, exit 0.
    code, t_signal, mono_signal = robot.stop_daemon()
    assert code == 0, robot.log("softgaitd")
    time.sleep(0.5)
    # The watchdog was pinged all along (learning, walking, the fault, the camera's death) at
    # a third of the interval. The properties, not the host's luck: on average no faster than
    # that (a late ping followed by an on-time one is a short gap, and fine), and never a gap
    # long enough for systemd to act.
    pings = [t for t, _c in robot.sd_notify.got("WATCHDOG=1") if t < mono_signal]
    assert len(pings) >= 10, robot.sd_notify.messages
    assert pings[0] >= ready[0][0], "WATCHDOG=1 before READY=1"
    gaps = sorted(b - a for a, b in itertools.pairwise([ready[0][0], *pings]))
    mean = (pings[-1] - ready[0][0]) / len(pings)
    print(f"watchdog pings: {len(pings)}, gaps {gaps[0]:.2f}/{mean:.2f}/{gaps[-1]:.2f} s "
          f"(min/mean/max; interval {WATCHDOG_S} s)")  # fmt: skip
    assert mean > WATCHDOG_S / 3 * 0.9, f"pinged faster than needed: mean gap {mean:.3f} s"
    assert gaps[-1] < WATCHDOG_S, gaps[-5:]
    stopping = robot.sd_notify.got("STOPPING=1")
    assert len(stopping) == 1 and stopping[0][0] >= mono_signal, robot.sd_notify.messages
    time.sleep(0.5)
    frames = robot.frames()
    commands = [(t, d) for t, i, d in frames if i == 0x201]
    assert commands, "no command frames on the bus"
    after = [(t, d) for t, d in commands if t >= t_signal - 0.001]
    assert after, "no command after SIGTERM"
    first_safe = next((t for t, d in after if d[1:4] == b"\0\0\0"), None)
    assert first_safe is not None, after
    assert all(d[1:4] == b"\0\0\0" for t, d in after if t >= first_safe), "heated after stop"
    print(f"SIGTERM -> all-zero command frame on the bus: {(first_safe - t_signal) * 1e3:.1f} ms")
    # Generous for the emulated guest; on a real machine this is one tick (5 ms here).
    assert first_safe - t_signal < 1.0
    nmt_stop = [t for t, i, d in frames if i == 0x000 and d[:1] == b"\x02" and t >= first_safe]
    assert nmt_stop, "no NMT stop after the safe state"
    assert learned.exists()
    assert "softgaitd stopped" in robot.log("softgaitd")


def test_the_control_socket_answers_whatever_other_clients_do(robot: Robot) -> None:
    """30 clients that keep asking for the graph and never read, and 200 task changes in one
    write: `softgait status` is still answered promptly, and the tasks coalesce."""
    st = robot.wait_cli("a gait", lambda s, _: s["mode"] in ("exploring", "walking"), timeout_s=180)
    sock_path = str(robot.socket)
    stop = threading.Event()

    def raw_status() -> float:
        """How long the daemon takes to answer a status on a new connection (no CLI start-up)."""
        t0 = time.monotonic()
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(120)
            s.connect(sock_path)
            s.sendall(b'{"cmd":"status"}\n')
            reply = b""
            while not reply.endswith(b"\n"):
                chunk = s.recv(65536)
                assert chunk, "closed without a reply"
                reply += chunk
        assert json.loads(reply)["ok"]
        return time.monotonic() - t0

    quiet = raw_status()

    conns: list[socket.socket] = []

    def never_read() -> None:
        """Asks for the graph over and over and never reads. Its writes block in the kernel
        once the daemon stops taking them, at no CPU: non-blocking sends retried every 50 ms by
        30 threads took most of the guest's one emulated CPU, and the bounds below then measured
        the test, not the daemon. The daemon drops it after STALL; it connects again."""
        lines = b'{"cmd":"graph"}\n' * 64
        while not stop.is_set():
            conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            conns.append(conn)
            try:
                conn.connect(sock_path)
                while not stop.is_set():
                    conn.sendall(lines)
            except OSError:
                time.sleep(0.05)
            finally:
                conns.remove(conn)
                conn.close()

    attackers = [threading.Thread(target=never_read, daemon=True) for _ in range(30)]
    for a in attackers:
        a.start()
    try:
        time.sleep(2.0)
        cli = 0.0
        for _ in range(3):
            t0 = time.monotonic()
            st = robot.cli_status()
            cli = max(cli, time.monotonic() - t0)
            assert "status" in st, st
        attacked = max(raw_status() for _ in range(10))
        # 200 task changes in one write; the last asks for -x.
        tasks = [
            {"objective": "+x", "eps_y": 1, "eps_theta": 5, "l_max": 2 + i % 14} for i in range(199)
        ]
        tasks.append({"objective": "-x", "eps_y": 1, "eps_theta": 5, "l_max": 15})
        batch = "".join(json.dumps({"cmd": "task", "task": t}) + "\n" for t in tasks)
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(120)
            s.connect(sock_path)
            s.sendall(batch.encode())
            behind_tasks = raw_status()
            replies: list[Json] = []
            buf = b""
            while len(replies) < 200:
                chunk = s.recv(65536)
                assert chunk, f"connection closed after {len(replies)} replies"
                buf += chunk
                *lines, buf = buf.split(b"\n")
                replies += [json.loads(x) for x in lines]
    finally:
        stop.set()
        for c in list(conns):
            try:
                c.shutdown(socket.SHUT_RDWR)  # wakes a sendall blocked on it
            except OSError:
                pass
        for a in attackers:
            a.join(timeout=10)
    applied = [i for i, r in enumerate(replies) if r.get("applied")]
    superseded = sum(1 for r in replies if r.get("superseded"))
    print(f"status replies: quiet {quiet:.3f} s; under 30 never-reading clients: slowest "
          f"{attacked:.3f} s (softgait status {cli:.2f} s); behind 200 pipelined tasks: "
          f"{behind_tasks:.3f} s; the tasks: {len(applied)} carried out {applied}, {superseded} "
          "superseded")  # fmt: skip
    assert all(r["ok"] for r in replies), replies
    assert len(applied) + superseded == 200
    assert 1 <= len(applied) <= 3 and applied[-1] == 199, applied
    # The old socket on the supervisor thread took 6 s and more per round of these clients.
    assert max(attacked, behind_tasks) < 3.0, (attacked, behind_tasks)
    assert robot.daemon.poll() is None, robot.log("softgaitd")
    # The robot still answers and still has its gait; the last task is the daemon's.
    st = robot.cli_status()
    assert st["status"]["mode"] in ("exploring", "walking"), st
