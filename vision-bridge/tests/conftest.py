"""Shared fixtures: unique service names and the Rust pose_probe binary."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]
PYTHON = sys.executable


@pytest.fixture
def service() -> str:
    """A service name no other test (or a running daemon) uses."""
    return f"softgait/test/{uuid.uuid4().hex[:12]}"


def _target_dir() -> Path:
    return Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))


@pytest.fixture(scope="session")
def pose_probe() -> Path:
    """Builds (if needed) and returns daemon/examples/pose_probe, the Rust end of the tests."""
    # SOFTGAIT_CARGO_PROFILE: the profile tests/run built everything with (ci), so that nothing
    # is compiled again; --workspace for the same reason (the workspace's features).
    profile = os.environ.get("SOFTGAIT_CARGO_PROFILE", "dev")
    subprocess.run(
        ["cargo", "build", "-q", "--workspace", "--profile", profile, "--example", "pose_probe"],
        cwd=REPO,
        check=True,
    )
    path = _target_dir() / ("debug" if profile == "dev" else profile) / "examples" / "pose_probe"
    assert path.is_file(), f"cargo built no {path}"
    return path


def run_json_lines(cmd: list[str | Path], timeout: float = 30) -> list[dict[str, Any]]:
    """Runs a command that prints JSON lines; fails the test with its stderr if it fails."""
    done = subprocess.run(
        [str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, check=False
    )
    assert done.returncode == 0, f"{cmd} failed ({done.returncode}):\n{done.stderr}"
    return [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]


class Probe:
    """A pose_probe process started in the background."""

    def __init__(self, cmd: list[str | Path]) -> None:
        self.proc = subprocess.Popen(
            [str(c) for c in cmd], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        assert self.proc.stdout is not None
        first = self.proc.stdout.readline()
        if not first:
            _, err = self.proc.communicate(timeout=10)
            raise AssertionError(f"{cmd} exited before it was ready:\n{err}")
        assert json.loads(first) == {"ready": True}, first

    def finish(self, timeout: float = 30) -> list[dict[str, Any]]:
        out, err = self.proc.communicate(timeout=timeout)
        assert self.proc.returncode == 0, f"probe failed ({self.proc.returncode}):\n{err}"
        return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


# start_probe(cmd): a Probe, killed at the test's end if it still runs.
StartProbe = Callable[[list[str | Path]], Probe]


@pytest.fixture
def start_probe() -> Iterator[StartProbe]:
    started: list[Probe] = []

    def start(cmd: list[str | Path]) -> Probe:
        probe = Probe(cmd)
        started.append(probe)
        return probe

    yield start
    for probe in started:
        if probe.proc.poll() is None:
            probe.proc.kill()
            probe.proc.wait()
