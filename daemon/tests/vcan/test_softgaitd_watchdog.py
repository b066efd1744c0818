"""softgaitd's systemd watchdog follows the real-time loop, not the process: a real stall.

The daemon's loop thread runs SCHED_FIFO 50 pinned to CPU 1 (from its config), and the daemon
keeps its other threads (SCHED_OTHER) off CPU 1. A SCHED_FIFO 99 busy loop on CPU 1 starves the
loop and nothing else, so a pinger that did not look at the loop would go on pinging. The test
listens on $NOTIFY_SOCKET as systemd would and asserts: the other threads are off the loop's CPU;
the tick counter stops while the control socket still answers; no WATCHDOG=1 after one interval
of grace until the stall ends; the stall's warning in the log; pings again within an interval
after it.

Needs two CPUs, and root for SCHED_FIFO: tests/run runs it with SOFTGAIT_VM_SMP=2 in the guest:
    SOFTGAIT_VM_SMP=2 tests/vm/vcan-run .venv/bin/python -m pytest -q -s -p no:cacheprovider \\
        daemon/tests/vcan/test_softgaitd_watchdog.py
"""

import contextlib
import itertools
import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import pytest

from harness import VCAN, VCAN_LOOP, WATCHDOG_S, Robot, vcan_robot

pytestmark = pytest.mark.skipif(not VCAN, reason="needs a vcan interface (tests/vm/vcan-run)")

LOOP_CPU = 1
LOOP_PRIORITY = 50
STALL_S = 4 * WATCHDOG_S


class Thread(NamedTuple):
    tid: int
    name: str
    state: str
    policy: int
    priority: int
    last_cpu: int
    cpus: set[int]


def threads(pid: int) -> list[Thread]:
    """The daemon's threads, from /proc (a thread that ends while read is left out)."""
    out: list[Thread] = []
    try:
        tasks = sorted(Path(f"/proc/{pid}/task").iterdir(), key=lambda t: int(t.name))
    except FileNotFoundError:
        return out
    for task in tasks:
        try:
            # Fields after the command's closing parenthesis, from field 3: state; processor is
            # field 39, rt_priority 40, policy 41.
            f = (task / "stat").read_text().rsplit(")", 1)[1].split()
            name = (task / "comm").read_text().strip()
            cpus = os.sched_getaffinity(int(task.name))
        except (FileNotFoundError, ProcessLookupError):
            continue
        out.append(Thread(int(task.name), name, f[0], int(f[38]), int(f[37]), int(f[36]), cpus))
    return out


def rt_thread(pid: int) -> Thread:
    """The loop's thread."""
    for t in threads(pid):
        if t.name == "softgait-rt":
            return t
    raise AssertionError(f"no softgait-rt thread in {pid}")


def where_threads_wait(pid: int) -> str:
    """What each of the daemon's threads is doing: for a failure's message."""
    lines = []
    for t in threads(pid):
        base = Path(f"/proc/{pid}/task/{t.tid}")
        try:
            wchan = (base / "wchan").read_text().strip()
        except OSError as e:
            wchan = f"wchan: {e}"
        try:
            stack = " < ".join(
                line.split()[-1] for line in (base / "stack").read_text().splitlines()
            )
        except OSError as e:
            stack = f"stack: {e}"
        lines.append(
            f"{t.tid} {t.name} {t.state} on CPU {t.last_cpu} of {sorted(t.cpus)}: {wchan}: {stack}"
        )
    return "\n".join(lines)


def hog_running(hog: "subprocess.Popen[bytes]") -> float:
    """When the hog runs: its shell exec'd, SCHED_FIFO on the loop's CPU alone."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if hog.poll() is not None:
            raise AssertionError(f"the hog exited with {hog.returncode}")
        try:
            running = Path(f"/proc/{hog.pid}/comm").read_text().strip() == "sh"
            placed = os.sched_getscheduler(hog.pid) == os.SCHED_FIFO
            placed = placed and os.sched_getaffinity(hog.pid) == {LOOP_CPU}
        except (FileNotFoundError, ProcessLookupError):
            continue  # reaped between poll() and here: poll() says so next round
        if running and placed:
            return time.monotonic()
        time.sleep(0.02)
    raise AssertionError("the hog did not start within 60 s")


@contextlib.contextmanager
def off_the_loop_cpu() -> Iterator[None]:
    """Every thread of this process (the sd_notify listener's too, which stamps each ping) and
    each process it starts, off the loop's CPU while the block runs."""
    tids = [int(t) for t in os.listdir("/proc/self/task")]
    before = {tid: os.sched_getaffinity(tid) for tid in tids}
    try:
        for tid, cpus in before.items():
            os.sched_setaffinity(tid, cpus - {LOOP_CPU})
        yield
    finally:
        for tid, cpus in before.items():
            with contextlib.suppress(ProcessLookupError):
                os.sched_setaffinity(tid, cpus)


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
    rt = rt_thread(robot.daemon.pid)
    assert (rt.policy, rt.priority, rt.cpus) == (os.SCHED_FIFO, LOOP_PRIORITY, {LOOP_CPU}), (
        f"the loop thread is not SCHED_FIFO {LOOP_PRIORITY} on CPU {LOOP_CPU}: {rt}\n"
        f"{robot.log('softgaitd')[-2000:]}"
    )
    # Nothing else of the daemon's may run on the loop's CPU, so nothing else stalls with it.
    others = [t for t in threads(robot.daemon.pid) if t.tid != rt.tid]
    assert others and all(LOOP_CPU not in t.cpus for t in others), others
    assert f"the daemon's other threads run off the loop's CPU {LOOP_CPU}" in robot.log("softgaitd")

    # This test's own threads and processes (softgait status among them) off the loop's CPU, as
    # an operator's shell is on a robot whose loop has its CPU: a client queued behind the hog
    # would time out for its own sake, not the daemon's (in the guest, softgait status took
    # 8.5-9.9 s on the hog's CPU against 0.4-1.1 s off it).
    with off_the_loop_cpu():
        # The hog: a shell busy loop, SCHED_FIFO 99 on the loop's CPU. The stall starts when the
        # shell runs (taskset and chrt exec'd, so on the loop's CPU at FIFO 99), not when it was
        # asked for: on a loaded host the execs take seconds of the grace.
        hog = subprocess.Popen(
            ["taskset", "-c", str(LOOP_CPU), "chrt", "-f", "99", "sh", "-c", "while :; do :; done"]
        )
        try:
            t_start = hog_running(hog)
            time.sleep(WATCHDOG_S)
            # The rest of the daemon runs: its control socket answers, and the loop's tick
            # counter stands still.
            a = robot.cli_status()
            time.sleep(STALL_S - WATCHDOG_S - 2)
            b = robot.cli_status()
            assert "loop" in a and "loop" in b, (a, b, where_threads_wait(robot.daemon.pid))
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
