"""The systemd units: clean under `systemd-analyze verify`, softgaitd's exposure score at most 2.0,
and the daemon really running under the unit's restrictions: as an unprivileged user without any
capability, with only the unit's LimitRTPRIO and LimitMEMLOCK granting real-time scheduling and
locked memory.

What this does not cover: the sandboxing systemd itself applies (namespaces, the system-call
filter, RestrictAddressFamilies, ProtectSystem) needs systemd as PID 1; the throwaway VM's PID 1 is
a busybox script. `systemd-analyze security` checks those settings statically.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from harness import REPO, SLOW, VCAN, VISION, Json, Robot, exe, json_object

UNITS = REPO / "systemd"
ANALYZE = shutil.which("systemd-analyze") or ""
needs_analyze = pytest.mark.skipif(not ANALYZE, reason="systemd-analyze is not installed")
UID = 64_990  # stands in for the sysusers.d "softgait" system user (no passwd entry needed)


def unit_setting(unit: str, key: str) -> str:
    for line in (UNITS / unit).read_text().splitlines():
        if line.startswith(key + "="):
            return line.split("=", 1)[1].strip()
    raise AssertionError(f"{unit} has no {key}=")


def limits_argv(rtprio: str | None = None, memlock: str | None = None) -> list[str]:
    """setpriv + prlimit: the unit's User=, CapabilityBoundingSet=, NoNewPrivileges= and limits."""
    rtprio = rtprio or unit_setting("softgaitd.service", "LimitRTPRIO")
    memlock = memlock or unit_setting("softgaitd.service", "LimitMEMLOCK")
    memlock = "unlimited" if memlock == "infinity" else memlock
    return [
        "prlimit", f"--rtprio={rtprio}", f"--memlock={memlock}", "--",
        "setpriv", f"--reuid={UID}", f"--regid={UID}", "--clear-groups",
        "--inh-caps=-all", "--bounding-set=-all", "--no-new-privs", "--",
    ]  # fmt: skip


@needs_analyze
def test_units_verify_clean(tmp_path: Path) -> None:
    # verify insists that ExecStart= exists; on a build machine the install paths do not, so the
    # units are checked as written (only that complaint allowed) and as installed (a copy with the
    # built programs at those paths: nothing at all allowed).
    out = subprocess.run(
        [ANALYZE, "verify", "--man=no", *(str(p) for p in sorted(UNITS.glob("*.service")))],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    complaints = [
        line for line in out.stderr.splitlines() if line and "is not executable" not in line
    ]
    assert not complaints, out.stderr
    programs = {
        "/usr/local/bin/softgaitd": exe("softgaitd"),
        "/usr/local/bin/softgait": exe("softgait"),
        "/opt/softgait/venv/bin/softgait-vision": VISION,
    }
    for unit in UNITS.glob("*.service"):
        text = unit.read_text()
        for installed, built in programs.items():
            text = text.replace(installed, built)
        (tmp_path / unit.name).write_text(text)
    out = subprocess.run(
        [ANALYZE, "verify", "--man=no", *(str(p) for p in sorted(tmp_path.glob("*.service")))],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert out.returncode == 0 and not out.stderr.strip(), out.stderr


@needs_analyze
@pytest.mark.parametrize(
    ("unit", "limit"),
    [
        ("softgaitd.service", 2.0),
        ("softgait-vision.service", 2.0),
        ("softgait-record.service", 2.0),
    ],
)
def test_security_exposure(unit: str, limit: float) -> None:
    out = subprocess.run(
        [ANALYZE, "security", "--offline=yes", "--no-pager", str(UNITS / unit)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    m = re.search(r"Overall exposure level for \S+: ([0-9.]+)", out.stdout)
    assert m, f"no exposure level in the output:\n{out.stdout[-2000:]}{out.stderr}"
    score = float(m.group(1))
    print(f"{unit}: exposure {score}")
    assert score <= limit, f"{unit} scores {score}, above {limit}:\n{out.stdout}"


def bench_as_user(*limits: str) -> Json:
    argv = [*limits_argv(*limits), exe("softgaitd"), "--bench-loop", "1", "--rate", "200",
            "--priority", "80", "--json"]  # fmt: skip
    out = subprocess.run(argv, capture_output=True, text=True, timeout=120 * SLOW, check=False)
    if "failed to set the RTPRIO resource limit" in out.stderr:
        pytest.skip(
            "this root may not raise resource limits (a container); tests/run runs it in the VM"
        )
    assert out.returncode == 0, f"{' '.join(argv)}:\n{out.stderr}"
    return json_object(out.stdout)


@pytest.mark.skipif(os.geteuid() != 0, reason="setpriv to another user needs root")
@pytest.mark.skipif(not shutil.which("setpriv"), reason="util-linux setpriv is missing")
def test_rt_and_memlock_come_from_the_units_limits() -> None:
    granted = bench_as_user()
    assert granted["fifo"] and granted["locked"], (
        f"as uid {UID} with the unit's limits: {granted['warnings']}"
    )
    # Without the limits the same user gets neither, so the limits are what grants them (and the
    # daemon says why, rather than failing).
    refused = bench_as_user("0", "65536")
    assert not refused["fifo"] and not refused["locked"], refused
    assert refused["warnings"], "no warning when real-time scheduling is refused"


@pytest.mark.skipif(not VCAN, reason="needs vcan: run through tests/vm/vcan-run")
@pytest.mark.skipif(os.geteuid() != 0, reason="setpriv to another user needs root")
def test_daemon_walks_as_the_units_user_with_its_limits(tmp_path: Path) -> None:
    # The unit's user owns the state and runtime folders (StateDirectory=, RuntimeDirectory=), and
    # the camera runs as the same user (iceoryx2's shared memory is owner-only).
    base = Path("/tmp") / f"softgait-e2e-unit-{os.getpid()}"
    base.mkdir(mode=0o755)
    robot = Robot(base / "robot")
    for p in (base, robot.dir, robot.state):
        os.chown(p, UID, UID)
    for p in robot.dir.iterdir():
        os.chown(p, UID, UID)
    # As installed (README): an explicit iceoryx2 config that both sides read. Its own root path
    # and prefix: /tmp/iceoryx2 here belongs to root (the other tests), as a foreign user's would.
    iox = robot.dir / "iceoryx2.toml"
    iox.write_text(f'[global]\nroot-path = "{base}/iceoryx2/"\nprefix = "iox2e2e_"\n')
    os.chown(iox, UID, UID)
    robot.override_config(
        {
            "loop": {"priority": 80, "lock_memory": True},
            "pose": {"iceoryx2_config": "iceoryx2.toml"},
        }
    )
    robot.wrap = limits_argv()
    try:
        robot.start("--noise-xy", "0.02")
        s = robot.wait_status(lambda s: s["coverage"][0] > 3, 120 * SLOW, "it learns as that user")
        pid = robot.procs["softgaitd"].pid
        st = Path(f"/proc/{pid}/status").read_text()
        assert re.search(rf"^Uid:\s+{UID}\s", st, re.M), st
        assert re.search(r"^CapEff:\s+0+$", st, re.M), "the daemon holds capabilities"
        policies = set()
        for task in Path(f"/proc/{pid}/task").iterdir():
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
            policies.add(int(fields[38]))  # field 41: policy (1 = SCHED_FIFO)
        assert 1 in policies, f"no SCHED_FIFO thread in the daemon: policies {policies}"
        assert (robot.state / "learned-rewards.csv").stat().st_uid == UID or s["coverage"][0] < 56
        mode = robot.socket.stat().st_mode & 0o777
        assert mode == 0o660, f"control socket mode {oct(mode)}"
    finally:
        robot.stop()
        shutil.rmtree(base, ignore_errors=True)
