"""Real iceoryx2 shared memory: Python to Python, Python to Rust, Rust to Python."""

import ctypes
import dataclasses
import math
import subprocess
import sys
import time
from pathlib import Path

import iceoryx2 as iox2
import pytest
from conftest import StartProbe

from softgait_vision import (
    FLAG_VALID,
    SERVICE_SETTINGS,
    PosePublisher,
    PoseSubscriber,
    PoseTransportError,
    Received,
)


def test_python_to_python(service: str) -> None:
    with PoseSubscriber(service) as sub, PosePublisher(service, source_id=3) as pub:
        t0 = time.monotonic_ns()
        sent = [
            pub.publish(0.5 * i, -1.5 * i, 0.1 * i, quality=0.75, capture_ns=t0 + i)
            for i in range(5)
        ]
        sent.append(pub.publish(0.0, 0.0, 0.0, valid=False))
        assert sub.wait(1.0), "the event service did not wake the subscriber"
        got = sub.drain()
        assert [r.pose.as_dict() for r in got] == [p.as_dict() for p in sent]
        assert [r.pose.sequence for r in got] == list(range(6))
        assert all(r.pose.source_id == 3 for r in got)
        assert [r.pose.valid for r in got] == [True] * 5 + [False]
        assert got[2].pose.x == 1.0 and got[2].pose.theta == pytest.approx(0.2)
        assert all(0 <= r.latency_ns < 1_000_000_000 for r in got)
        assert sub.drain() == []


def test_buffer_keeps_the_newest_sixteen(service: str) -> None:
    with PoseSubscriber(service) as sub, PosePublisher(service) as pub:
        for i in range(40):
            pub.publish(float(i), 0.0, 0.0)
        got = sub.drain()
        assert [r.pose.sequence for r in got] == list(range(24, 40))


def test_python_to_rust(service: str, pose_probe: Path, start_probe: StartProbe) -> None:
    probe = start_probe([pose_probe, "receive", "--service", service, "--count", "12"])
    with PosePublisher(service, source_id=9) as pub:
        assert pub.wait_for_subscriber(5.0)
        sent = []
        for i in range(12):  # fewer than the 16-sample buffer: none can be overwritten
            sent.append(pub.publish(i * 0.25, i * -0.5, math.pi / 20 * i, quality=0.5))
            time.sleep(0.002)
        lines = probe.finish()
    received = [line["pose"] for line in lines if line.get("ok")]
    assert received == [p.as_dict() for p in sent]
    stats = lines[-1]["stats"]
    assert stats["accepted"] == 12 and stats["frames_lost"] == 0


def test_rust_validation_of_python_poses(
    service: str, pose_probe: Path, start_probe: StartProbe
) -> None:
    probe = start_probe([pose_probe, "receive", "--service", service, "--count", "4"])
    with PosePublisher(service) as pub:
        assert pub.wait_for_subscriber(5.0)
        t = time.monotonic_ns()
        pub.publish(1.0, 1.0, 0.0, capture_ns=t)
        pub.publish(float("nan"), 1.0, 0.0, capture_ns=t + 1)
        pub.publish(1.0, 1.0, 0.0, capture_ns=t)  # out of order
        pub.publish(1.0, 1.0, 0.0, capture_ns=t - 2_000_000_000)  # stale and out of order
        lines = probe.finish()
    verdicts = [line for line in lines if "ok" in line]
    assert verdicts[0]["ok"]
    assert "NonFinite" in verdicts[1]["rejection"]
    assert "NonMonotonic" in verdicts[2]["rejection"]
    assert "NonMonotonic" in verdicts[3]["rejection"]


def test_rust_to_python(service: str, pose_probe: Path) -> None:
    import subprocess

    with PoseSubscriber(service) as sub:
        proc = subprocess.Popen(
            [str(pose_probe), "publish", "--service", service, "--count", "10", "--rate-hz", "200"],
            stdout=subprocess.PIPE,
            text=True,
        )
        got: list[Received] = []
        deadline = time.monotonic() + 10
        while len(got) < 10 and time.monotonic() < deadline:
            got += sub.receive(0.2)
        proc.wait(timeout=10)
    assert proc.returncode == 0
    assert [r.pose.sequence for r in got] == list(range(10))
    for r in got:
        i = r.pose.sequence
        assert (r.pose.x, r.pose.y) == (i, 2.0 * i)
        assert r.pose.theta == pytest.approx(0.01 * i)
        assert r.pose.flags == FLAG_VALID and r.pose.source_id == 42
        assert r.pose.quality == 0.5


def test_a_different_layout_is_refused(service: str) -> None:
    class WrongPose(ctypes.Structure):
        _fields_ = [("x", ctypes.c_double)]

        @staticmethod
        def type_name() -> str:
            return "softgait::PoseV1"

    with PosePublisher(service):
        node = (
            iox2.NodeBuilder.new()
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        with pytest.raises(Exception, match="IncompatibleTypes"):
            (
                node.service_builder(iox2.ServiceName.new(service))
                .publish_subscribe(WrongPose)
                .open_or_create()
            )
        del node


def test_bad_service_name_and_config_are_clear(tmp_path: Path) -> None:
    with pytest.raises(PoseTransportError, match="invalid pose service name"):
        PosePublisher("")
    with pytest.raises(PoseTransportError, match="no such file"):
        PosePublisher("softgait/x", tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[global\n")
    with pytest.raises(PoseTransportError, match=r"bad\.toml"):
        PosePublisher("softgait/x", bad)
    with pytest.raises(ValueError, match="source_id"):
        PosePublisher("softgait/x", source_id=-1)


def test_config_file_separates_the_two_sides(
    service: str, tmp_path: Path, pose_probe: Path, start_probe: StartProbe
) -> None:
    config = tmp_path / "iceoryx2.toml"
    config.write_text('[global]\nprefix = "sgtest_"\n')
    probe = start_probe(
        [
            pose_probe,
            "receive",
            "--service",
            service,
            "--count",
            "1",
            "--iceoryx2-config",
            config,
            "--timeout-ms",
            "5000",
        ]
    )
    with PosePublisher(service) as other:
        time.sleep(0.05)
        assert other.subscriber_count() == 0, "a subscriber with another config must not meet us"
    with PosePublisher(service, config) as pub:
        assert pub.wait_for_subscriber(5.0)
        pub.publish(7.0, 8.0, 0.0)
        lines = probe.finish()
    assert lines[0]["pose"]["x"] == 7.0


def test_a_service_created_by_rust_has_the_python_settings(
    service: str, pose_probe: Path, start_probe: StartProbe
) -> None:
    """The Rust side creates the service; what iceoryx2 stored is what Python asks for."""
    probe = start_probe([pose_probe, "receive", "--service", service, "--count", "1"])
    with PosePublisher(service) as pub:
        ps = pub._pubsub.static_config
        ev = pub._event.static_config
        got = {
            "subscriber_max_buffer_size": ps.subscriber_max_buffer_size,
            "history_size": ps.history_size,
            "max_publishers": ps.max_publishers,
            "max_subscribers": ps.max_subscribers,
            "max_nodes": ps.max_nodes,
            "max_notifiers": ev.max_notifiers,
            "max_listeners": ev.max_listeners,
        }
        assert got == dataclasses.asdict(SERVICE_SETTINGS)
        assert ev.max_nodes == SERVICE_SETTINGS.max_nodes
        assert ps.has_safe_overflow  # a slow subscriber loses the oldest, never blocks the camera
        assert pub.wait_for_subscriber(5.0)
        pub.publish(1.0, 2.0, 3.0)
        probe.finish()


def test_a_node_without_a_config_file_logs_no_config_warning(service: str) -> None:
    # Issue 13: iceoryx2's lookup of config files warned "No config file was loaded" on every
    # start; the defaults are now given explicitly. In a fresh interpreter: the warning comes
    # once per process, at the first node.
    code = (
        "import sys, iceoryx2 as iox2\n"
        "from softgait_vision import PosePublisher\n"
        "iox2.set_log_level(iox2.LogLevel.Debug)\n"
        "with PosePublisher(sys.argv[1]) as pub:\n"
        "    pub.publish(1.0, 2.0, 0.0)\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", code, service], capture_output=True, text=True, timeout=60
    )
    assert run.returncode == 0, run.stderr
    logged = run.stdout + run.stderr
    assert "No config file" not in logged, logged
