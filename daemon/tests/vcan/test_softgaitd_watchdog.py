"""softgaitd's systemd watchdog follows the real-time loop, not the process: a real stall.

The daemon's loop thread runs SCHED_FIFO 50 pinned to CPU 1 (from its config). A SCHED_FIFO 99
busy loop on CPU 1 starves that thread and nothing else: RT throttling and CPU 0 leave the
daemon's other threads (SCHED_OTHER) running, so a pinger that did not look at the loop would go
on pinging. The test listens on $NOTIFY_SOCKET as systemd would and asserts: the tick counter
stops while the control socket still answers; no WATCHDOG=1 after one interval of grace until
the stall ends; the stall's warning in the log; pings again within an interval after it.

Needs two CPUs, and root for SCHED_FIFO: tests/run runs it with SOFTGAIT_VM_SMP=2 in the guest:
    SOFTGAIT_VM_SMP=2 tests/vm/vcan-run .venv/bin/python -m pytest -q -s -p no:cacheprovider \\
        daemon/tests/vcan/test_softgaitd_watchdog.py
"""

import itertools
import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from harness import VCAN, VCAN_LOOP, WATCHDOG_S, Robot, vcan_robot

pytestmark = pytest.mark.skipif(not VCAN, reason="needs a vcan interface (tests/vm/vcan-run)")

LOOP_CPU = 1
LOOP_PRIORITY = 50
STALL_S = 4 * WATCHDOG_S


def rt_thread(pid: int) -> tuple[int, int, int, set[int]]:
    """The loop thread: (tid, scheduling policy, RT priority, CPUs it may run on)."""
    for task in Path(f"/proc/{pid}/task").iterdir():
        if (task / "comm").read_text().strip() == "softgait-rt":
            # Fields after the command's closing parenthesis; policy is field 41, rt_priority 40.
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
            tid = int(task.name)
            return tid, int(fields[38]), int(fields[37]), os.sched_getaffinity(tid)
    raise AssertionError(f"no softgait-rt thread in {pid}")


def wait_pings(robot: Robot, n: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while len(robot.sd_notify.got("WATCHDOG=1")) < n:
        assert time.monotonic() < deadline, (
            robot.sd_notify.messages,
            robot.log("softgaitd")[-3000:],
        )
        assert robot.daemon.poll() is None, robot.log("softgaitd")
        time.sleep(0.2)


@pytest.fixture
def robot(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Robot]:
    r = vcan_robot(
        tmp_path,
        request.node.name,
        loop={**VCAN_LOOP, "priority": LOOP_PRIORITY, "cpu": LOOP_CPU},
        vision=False,
    )
    yield r
    r.stop()


def test_watchdog_pings_stop_while_the_loop_is_starved_and_resume_after(robot: Robot) -> None:
    assert (os.cpu_count() or 1) >= 2, "needs 2 CPUs (SOFTGAIT_VM_SMP=2 in the guest)"
    wait_pings(robot, 3, timeout_s=120)
    assert len(robot.sd_notify.got("READY=1")) == 1
    tid, policy, prio, cpus = rt_thread(robot.daemon.pid)
    assert (policy, prio, cpus) == (os.SCHED_FIFO, LOOP_PRIORITY, {LOOP_CPU}), (
        f"the loop thread {tid} is not SCHED_FIFO {LOOP_PRIORITY} on CPU {LOOP_CPU}: "
        f"{policy, prio, cpus}\n{robot.log('softgaitd')[-2000:]}"
    )

    # The hog: a shell busy loop, SCHED_FIFO 99 on the loop's CPU.
    t_start = time.monotonic()
    hog = subprocess.Popen(
        ["chrt", "-f", "99", "taskset", "-c", str(LOOP_CPU), "sh", "-c", "while :; do :; done"]
    )
    try:
        time.sleep(WATCHDOG_S)
        # The rest of the daemon runs: its control socket answers, and the loop's tick counter
        # stands still.
        a = robot.cli_status()
        time.sleep(STALL_S - WATCHDOG_S - 2)
        b = robot.cli_status()
        assert "loop" in a and "loop" in b, (a, b)
        assert b["loop"]["ticks"] == a["loop"]["ticks"], "the loop kept ticking under the hog"
        remaining = t_start + STALL_S - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)
    finally:
        hog.kill()
        hog.wait()
    t_end = time.monotonic()
    assert robot.daemon.poll() is None, robot.log("softgaitd")

    # Pings again once the loop ticks, and the loop really ticks.
    deadline = t_end + 3 * WATCHDOG_S
    while not [t for t, _c in robot.sd_notify.got("WATCHDOG=1") if t > t_end]:
        assert time.monotonic() < deadline, (
            robot.sd_notify.messages,
            robot.log("softgaitd")[-3000:],
        )
        time.sleep(0.2)
    c = robot.cli_status()
    assert c["loop"]["ticks"] > b["loop"]["ticks"], (b["loop"], c["loop"])

    pings = [t for t, _c in robot.sd_notify.got("WATCHDOG=1")]
    during = [round(t - t_start, 2) for t in pings if t_start + WATCHDOG_S < t < t_end]
    before = [t for t in pings if t < t_start]
    after = [t for t in pings if t > t_end]
    gaps = [b - a for a, b in itertools.pairwise(before)]
    print(
        f"watchdog: pings before the stall every {min(gaps):.2f}-{max(gaps):.2f} s; "
        f"last before / first after the {STALL_S:.0f} s stall: "
        f"{max(t for t in pings if t <= t_start + WATCHDOG_S) - t_start:+.2f} s / "
        f"{after[0] - t_end:+.2f} s after its end; ticks frozen at {a['loop']['ticks']}"
    )
    assert during == [], f"pinged while the loop was starved (s after the hog started): {during}"
    # Resumes promptly: the gate pings within a ping period (a third of the interval) of the
    # loop's first tick; two intervals leave room for a guest on a loaded host to schedule it.
    assert after[0] - t_end < 2 * WATCHDOG_S, "no ping within two intervals of the loop's return"
    log = robot.log("softgaitd")
    assert log.count("the real-time loop made no progress: watchdog not pinged") == 1, log[-3000:]
    assert log.count("the real-time loop makes progress again") == 1, log[-3000:]
