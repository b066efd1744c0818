"""`softgait metrics` against a real OpenMetrics parser (prometheus_client's).

No daemon runs on the host, so the status comes from a file: `softgait metrics --from-status
FILE` reads a status reply as `softgait status --json` prints it. The binary is found in
SOFTGAIT_BIN_DIR (tests/run exports it), else target/debug. `--format prometheus` (the text
format node_exporter's textfile collector reads) is checked with prometheus_client's parser of
that format, and with `promtool check metrics` where promtool is installed (skipped otherwise).

    SOFTGAIT_BIN_DIR=target/ci .venv/bin/python -m pytest -q daemon/tests/openmetrics
"""

import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
from prometheus_client.openmetrics.parser import text_string_to_metric_families
from prometheus_client.parser import (
    text_string_to_metric_families as prometheus_text_to_metric_families,
)
from prometheus_client.samples import Sample

REPO = Path(__file__).resolve().parents[3]


def softgait() -> str:
    explicit = os.environ.get("SOFTGAIT_BIN_DIR")
    base = Path(explicit) if explicit else REPO / "target" / "debug"
    path = base / "softgait"
    if not path.exists():
        pytest.fail(f"{path} is missing: cargo build -p softgait (or set SOFTGAIT_BIN_DIR)")
    return str(path)


def reply(**status: Any) -> dict[str, Any]:
    """A status reply as the daemon sends it (protocol.rs StatusReply), walking +x."""
    base: dict[str, Any] = {
        "mode": "walking",
        "plan": {
            "generation": 5,
            "kind": "task",
            "walk": ["000", "011", "111", "000"],
            "planned": [34.5, -1.0, 3.0],
            "sigma": [0.5, 0.5, 0.5],
            "optimal": True,
            "solve_ms": 12.5,
            "stuck_limbs": [],
        },
        "running_generation": 5,
        "coverage": [42, 56],
        "observations": 300,
        "accepted": 280,
        "rejected": 7,
        "implausible": 3,
        "without_pose": 10,
        "last_period": None,
        "drifts": 1,
        "faulty_limbs": [2],
        "last_fault": 'hardware fault: limb 2 (left): "open" circuit\\',
        "vision_fresh": True,
        "last_fault_ns": 1_000_000_000,
        "adopted_ns": 1_004_500_000,
        "last_error": None,
        "dropped_events": 0,
        "faults": 4,
        "replans": 6,
    }
    base.update(status)
    return {
        "ok": True,
        "version": 1,
        "status": base,
        "loop": {
            "ticks": 123456,
            "overruns": 9,
            "last_late_us": 12.0,
            "max_late_us": 310.0,
            "rate_hz": 1000,
            "io": {
                "can": {
                    "rx_frames": 1000,
                    "tx_frames": 2000,
                    "tx_dropped": 1,
                    "rx_dropped": 7,
                    "invalid_frames": 2,
                    "error_frames": 3,
                    "bus_off": False,
                    "bus_offs": 1,
                    "state": "error-warning",
                    "error_passives": 0,
                    "controller_errors": 5,
                    "downs": 0,
                    "faulted_mask": 2,
                    "known_mask": 7,
                },
                "vision": {
                    "fresh": True,
                    "last_pose_age_ms": 33.0,
                    "received": 500,
                    "accepted": 490,
                    "rejected_malformed": 1,
                    "rejected_not_detected": 2,
                    "rejected_out_of_order": 3,
                    "rejected_stale": 4,
                    "rejected_teleport": 0,
                    "rejected_other_source": 0,
                    "reanchors": 1,
                    "frames_lost": 6,
                    "publishers_alive": 1,
                    "publishers_dead": 0,
                },
            },
            "latency": {
                "count": 123456,
                "sum_us": 1234560.0,
                "p50_us": 8.0,
                "p90_us": 15.0,
                "p99_us": 40.0,
                "p999_us": 120.0,
                "max_us": 310.0,
            },
        },
    }


def metrics(tmp_path: Path, body: dict[str, Any], *options: str) -> str:
    f = tmp_path / "status.json"
    f.write_text(json.dumps(body) + "\n")
    out = subprocess.run(
        [softgait(), "metrics", "--from-status", str(f), *options],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


def parse(text: str) -> dict[str, tuple[str, str, list[Sample]]]:
    """Family name -> (type, unit, samples); the parser raises on anything not OpenMetrics."""
    # prometheus_client's parser has no annotations (the rest of the package does).
    families = text_string_to_metric_families(text)  # type: ignore[no-untyped-call]
    return {f.name: (f.type, f.unit, f.samples) for f in families}


def value(samples: list[Sample], name: str, **labels: str) -> float:
    hits = [s.value for s in samples if s.name == name and s.labels == labels]
    assert len(hits) == 1, (name, labels, samples)
    return float(hits[0])


def test_the_parser_accepts_the_text_and_reads_the_status_figures(tmp_path: Path) -> None:
    text = metrics(tmp_path, reply())
    fam = parse(text)
    assert all(name.startswith("softgait_") for name in fam)

    typ, unit, s = fam["softgait_loop_wakeup_latency_seconds"]
    assert (typ, unit) == ("summary", "seconds")
    name = "softgait_loop_wakeup_latency_seconds"
    assert value(s, name, quantile="0.5") == pytest.approx(8e-6)
    assert value(s, name, quantile="0.99") == pytest.approx(40e-6)
    assert value(s, name, quantile="0.999") == pytest.approx(120e-6)
    assert value(s, name + "_count") == 123456
    assert value(s, name + "_sum") == pytest.approx(1.23456)

    for family, total in [
        ("softgait_loop_overruns", 9),
        ("softgait_loop_ticks", 123456),
        ("softgait_can_rx_frames", 1000),
        ("softgait_can_invalid_frames", 2),
        ("softgait_can_rx_dropped_frames", 7),
        ("softgait_replans", 6),
        ("softgait_faults", 4),
        ("softgait_drifts", 1),
    ]:
        typ, _, s = fam[family]
        assert typ == "counter", family
        assert value(s, family + "_total") == total, family

    _, _, s = fam["softgait_pose_rejected"]
    assert value(s, "softgait_pose_rejected_total", reason="stale") == 4
    assert value(s, "softgait_pose_rejected_total", reason="malformed") == 1
    typ, unit, s = fam["softgait_pose_age_seconds"]
    assert (typ, unit) == ("gauge", "seconds")
    assert value(s, "softgait_pose_age_seconds") == pytest.approx(0.033)
    _, _, s = fam["softgait_mode"]
    assert value(s, "softgait_mode", mode="walking") == 1
    assert value(s, "softgait_mode", mode="exploring") == 0
    _, _, s = fam["softgait_can_state"]
    assert value(s, "softgait_can_state", state="error-warning") == 1
    assert value(s, "softgait_can_state", state="bus-off") == 0
    _, unit, s = fam["softgait_coverage_ratio"]
    assert unit == "ratio"
    assert value(s, "softgait_coverage_ratio") == pytest.approx(0.75)
    _, _, s = fam["softgait_fault_to_gait_seconds"]
    assert value(s, "softgait_fault_to_gait_seconds") == pytest.approx(0.0045)


def test_a_stopped_robot_without_figures_still_parses(tmp_path: Path) -> None:
    body = reply(mode="stopped", plan=None, adopted_ns=None, last_error="planning failed")
    del body["loop"]["latency"]  # an older daemon: no live histogram
    body["loop"]["io"]["vision"]["last_pose_age_ms"] = None
    body["loop"]["io"]["can"]["state"] = 'odd "state"\\'
    fam = parse(metrics(tmp_path, body))
    assert "softgait_loop_wakeup_latency_seconds" not in fam
    assert "softgait_pose_age_seconds" not in fam
    assert "softgait_plan_generation" not in fam
    _, _, s = fam["softgait_loop_wakeup_latency_max_seconds"]
    assert value(s, "softgait_loop_wakeup_latency_max_seconds") == pytest.approx(310e-6)
    _, _, s = fam["softgait_mode"]
    assert value(s, "softgait_mode", mode="stopped") == 1
    # A label value with quotes and a backslash survives the escaping.
    _, _, s = fam["softgait_can_state"]
    assert value(s, "softgait_can_state", state='odd "state"\\') == 1


def test_the_parser_is_strict_enough_to_catch_a_broken_text(tmp_path: Path) -> None:
    text = metrics(tmp_path, reply())
    assert text.endswith("\n# EOF\n")
    # Without the end marker, or with a counter sample not named _total, it refuses: the checks
    # above are a parser's, not a lenient reader's.
    with pytest.raises(ValueError):
        parse(text.removesuffix("# EOF\n"))
    with pytest.raises(ValueError):
        parse(text.replace("softgait_faults_total 4", "softgait_faults 4"))


def test_a_file_that_is_not_a_status_reply_is_refused(tmp_path: Path) -> None:
    f = tmp_path / "status.json"
    f.write_text('{"ok":true,"version":1,"csv":""}\n')
    out = subprocess.run(
        [softgait(), "metrics", "--from-status", str(f)],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert out.returncode == 1, out.stderr  # a bad file, not an unreachable daemon
    assert out.stdout == ""
    assert "not the expected one" in out.stderr, out.stderr


def test_the_prometheus_format_reads_as_node_exporter_reads_it(tmp_path: Path) -> None:
    text = metrics(tmp_path, reply(), "--format", "prometheus")
    assert "# EOF" not in text
    fam = {f.name: f for f in prometheus_text_to_metric_families(text)}
    # Counters keep their type and help (read as this format, the OpenMetrics text's would not).
    faults = fam["softgait_faults"]
    assert faults.type == "counter"
    assert faults.documentation.startswith("Limb faults")
    assert [(s.name, s.value) for s in faults.samples] == [("softgait_faults_total", 4)]
    rejected = fam["softgait_pose_rejected"]
    assert rejected.type == "counter"
    assert {s.labels["reason"]: s.value for s in rejected.samples}["stale"] == 4
    latency = fam["softgait_loop_wakeup_latency_seconds"]
    assert latency.type == "summary"
    assert {s.labels.get("quantile"): s.value for s in latency.samples}["0.99"] == pytest.approx(
        40e-6
    )


@pytest.mark.skipif(shutil.which("promtool") is None, reason="promtool is not installed")
def test_promtool_finds_no_problem_in_the_prometheus_format(tmp_path: Path) -> None:
    text = metrics(tmp_path, reply(), "--format", "prometheus")
    out = subprocess.run(
        ["promtool", "check", "metrics"],
        input=text,
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert out.returncode == 0, out.stdout + out.stderr
