"""The shared harness's configs: every variant is the paper robot's fixture with keys overridden,
and what it writes is a config softgaitd accepts (a file the daemon would refuse is never
written). `softgaitd --check-config` only reads the file, but the configs name SOFTGAIT_VCAN."""

from __future__ import annotations

import subprocess
import tomllib
from pathlib import Path

import pytest

from harness import (
    PAPER,
    REPO,
    VCAN,
    Robot,
    dumps,
    exe,
    merged,
    paper_robot,
    vcan_config,
    write_config,
)

pytestmark = pytest.mark.skipif(
    not VCAN, reason="the configs name SOFTGAIT_VCAN (tests/vm/vcan-run)"
)


def check_config(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [exe("softgaitd"), "--check-config", str(path)],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip


def test_every_variant_is_the_fixture_and_softgaitd_accepts_it(tmp_path: Path) -> None:
    fixture = paper_robot()
    assert [(limb["node"], limb["channel"]) for limb in fixture["limb"]] == [(1, 0), (1, 1), (1, 2)]
    # The commented example config is the same robot.
    example = tomllib.loads((REPO / "examples" / "paper-robot.toml").read_text())
    assert example["limb"] == fixture["limb"]
    e2e = Robot(tmp_path / "e2e", prior=PAPER, reps=2)
    vcan = Robot(tmp_path / "vcan", doc=vcan_config(tmp_path / "vcan", "softgait/harness-test"))
    figures = tmp_path / "figures.toml"
    write_config(
        figures,
        vcan_config(tmp_path, "softgait/figures", rate_hz=1000, bus={}, loop={"lock_memory": True}),
    )
    for path in (e2e.config, vcan.config, figures):
        doc = tomllib.loads(path.read_text())
        assert doc["limb"] == fixture["limb"], path
        done = check_config(path)
        assert done.returncode == 0, f"{path}:\n{path.read_text()}\n{done.stderr}"
    # The overrides are there: the e2e robot's learning, the vcan robot's timing and paths.
    assert e2e.doc is not None and vcan.doc is not None
    assert e2e.doc["learning"]["prior"] == str(PAPER)
    assert e2e.doc["learning"]["explore_repetitions"] == 2
    assert vcan.doc["transition"] == {"timeout_s": 4.0, "settle_s": 0.8}
    assert vcan.socket == tmp_path / "vcan" / "control.sock"
    # A key deleted (None) is left out, and softgaitd still accepts the result.
    vcan.override_config({"bus": {"command_ms": None}, "loop": {"rate_hz": 100}})
    text = vcan.config.read_text()
    assert "command_ms" not in text and "rate_hz = 100" in text
    assert check_config(vcan.config).returncode == 0


def test_the_toml_writer_reads_back_or_refuses() -> None:
    doc = {
        "pose": {"service": 'quote " backslash \\ tab \t newline \n del \x7f é'},
        "limb": [{"name": "a", "node": 1}, {"name": "b", "node": 2}],
        "learning": {"min_sigma": [0.1, 0.1, 1.0], "on": True},
        "transition": {"timeout_s": 4.0, "arc": [{"from": "001", "to": "111", "time_s": 2.5}]},
    }
    assert tomllib.loads(dumps(doc)) == doc
    assert merged(doc, {"learning": {"on": None}})["learning"] == {"min_sigma": [0.1, 0.1, 1.0]}
    with pytest.raises(ValueError, match=r"learning\.forgetting: nan is not a finite number"):
        dumps({"learning": {"forgetting": float("nan")}})
    with pytest.raises(TypeError, match=r"bus\.interface: cannot write a NoneType"):
        dumps({"bus": {"interface": None}})
    with pytest.raises(TypeError, match=r"learning\.min_sigma\[1\]: cannot write a dict"):
        dumps({"learning": {"min_sigma": [0.1, {"x": 1}]}})
