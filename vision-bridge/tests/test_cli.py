"""The command line: clear errors for bad arguments, clean exits on SIGTERM/SIGINT, dead nodes."""

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from conftest import StartProbe, run_json_lines
from test_ground_truth import PAPER

from softgait_vision import PosePublisher, PoseSubscriber, Received

VENV_BIN = Path(sys.executable).parent


def cli(*args: object, timeout: float = 30) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "softgait_vision.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def test_console_script_is_installed() -> None:
    assert (VENV_BIN / "softgait-vision").is_file()


def test_version_is_the_packages_and_the_package_is_typed() -> None:
    from importlib.metadata import version
    from importlib.resources import files

    done = cli("--version")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"softgait-vision {version('softgait-vision')}", done.stdout
    # PEP 561: a project that imports softgait_vision gets its types checked by mypy.
    assert files("softgait_vision").joinpath("py.typed").is_file()


@pytest.mark.parametrize(
    "args,message",
    [
        (["sim", "--rewards", "/nonexistent.csv"], "cannot read reward table /nonexistent.csv"),
        (["sim", "--rewards", PAPER, "--rate", "500", "--can-interface", "virtual"], "30..120 Hz"),
        (["sim", "--rewards", PAPER, "--limb", "1:9"], "channel 9 is outside 0..3"),
        (["sim", "--rewards", PAPER, "--limb", "1:0", "--limb", "1:1"], "2 limbs mapped"),
        (["sim", "--rewards", PAPER, "--surface-change", "soon"], "expected SECONDS=CSV"),
        (["sim", "--rewards", PAPER, "--dropout", "2"], "probability in 0..1"),
        (
            [
                "sim",
                "--rewards",
                PAPER,
                "--can-interface",
                "socketcan",
                "--can-channel",
                "nosuchcan0",
            ],
            "cannot open CAN socketcan channel 'nosuchcan0'",
        ),
        (
            ["sim", "--rewards", PAPER, "--can-interface", "virtual", "--service", ""],
            "invalid pose service name",
        ),
        (["sim", "--rewards", PAPER, "--start", "0", "nan", "0"], "initial pose must be finite"),
        (["sim", "--rewards", PAPER, "--initial-state", "0x0"], "initial state '0x0' must be 3"),
        (["echo", "--iceoryx2-config", "/nonexistent.toml"], "no such file"),
        (["echo", "--count", "0"], "--count must be > 0"),
        (["aruco", "--source", "x", "--reference", "1:0:0"], "at least 4 reference markers"),
        (["aruco", "--source", "x", "--reference", "1:0"], "expected ID:X:Y"),
        (
            [
                "aruco",
                "--source",
                "/nonexistent.avi",
                "--reference",
                "1:0:0",
                "--reference",
                "2:1:0",
                "--reference",
                "3:1:1",
                "--reference",
                "4:0:1",
            ],
            "no such camera or video file",
        ),
        (
            [
                "aruco",
                "--source",
                "0",
                "--dictionary",
                "DICT_NOPE",
                "--reference",
                "1:0:0",
                "--reference",
                "2:1:0",
                "--reference",
                "3:1:1",
                "--reference",
                "4:0:1",
            ],
            "unknown ArUco dictionary",
        ),
        (["aruco", "--source", "x", "--reference", "1:0:0:nan"], "must be finite"),
        (
            ["aruco", "--source", "x", "--reference-size", "0", "--reference", "1:0:0"],
            "--reference-size must be > 0",
        ),
        (
            [
                "aruco",
                "--source",
                "x",
                "--calibration",
                "/nonexistent.yaml",
                "--reference",
                "1:0:0",
            ],
            "calibration file /nonexistent.yaml: no such file",
        ),
        (["calibrate", "--board", "7by5", "--source", "x", "--output", "c.yaml"], "COLSxROWS"),
        (["calibrate", "--source", "/nonexistent.avi", "--output", "c.yaml"], "no such camera"),
        (["calibrate", "--output", "c.yaml"], "--source and --output are needed"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_arguments_give_clear_errors(args: list[str], message: str) -> None:
    done = cli(*args)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


def test_errors_and_warnings_carry_their_priority_to_the_journal(tmp_path: Path) -> None:
    """Under systemd (JOURNAL_STREAM names stderr) each log line starts with its syslog
    priority, which journald takes as the line's: `journalctl -p warning` shows the camera's."""
    stderr = tmp_path / "stderr"
    with stderr.open("w") as f:
        st = os.fstat(f.fileno())
        env = {**os.environ, "JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        code = (
            "from softgait_vision.log import logger, say\n"
            "log = logger('sim')\n"
            "say(log, 'warning: map reload: bad')\n"
            "say(log, 'surface change')\n"
            "log.error('error: CAN vcan0: down\\nsecond line')\n"
        )
        subprocess.run([sys.executable, "-c", code], stderr=f, env=env, check=True, timeout=30)
    assert stderr.read_text().splitlines() == [
        "<4>softgait-vision sim: warning: map reload: bad",
        "<6>softgait-vision sim: surface change",
        "<3>softgait-vision sim: error: CAN vcan0: down",
        "<3>second line",
    ]
    # A real failure of the command, through the journal: priority 3 (err).
    with stderr.open("w") as f:
        st = os.fstat(f.fileno())
        env = {**os.environ, "JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        argv = [sys.executable, "-m", "softgait_vision.cli", "sim", "--rewards", "/nonexistent.csv"]
        done = subprocess.run(argv, stderr=f, env=env, check=False, timeout=30)
    assert done.returncode == 2
    assert stderr.read_text().startswith("<3>softgait-vision sim: error: "), stderr.read_text()
    # Not the journal (JOURNAL_STREAM names another stream): the lines as a terminal shows them.
    plain = cli("sim", "--rewards", "/nonexistent.csv")
    assert plain.stderr.startswith("softgait-vision sim: error: "), plain.stderr


def start_sim(service: str, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            VENV_BIN / "softgait-vision",
            "sim",
            "--rewards",
            PAPER,
            "--can-interface",
            "virtual",
            "--can-channel",
            "sigtest",
            "--service",
            service,
            "--rate",
            "60",
            "--initial-state",  # no boards on this bus: nothing would report
            "000",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # A camera that does not stop can be asked where it is (SIGABRT dumps every thread).
        env={**os.environ, "PYTHONFAULTHANDLER": "1"},
        # SIGINT as a terminal sends it: a runner started in the background by a
        # non-interactive shell has SIGINT ignored, the camera inherited that and (rightly, as
        # Python does) kept it ignored: that, not the camera, made this test hang twice.
        preexec_fn=_default_sigint,
    )


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def wait_for_poses(service: str, n: int = 3) -> list[Received]:
    with PoseSubscriber(service) as sub:
        got: list[Received] = []
        deadline = time.monotonic() + 15
        while len(got) < n and time.monotonic() < deadline:
            got += sub.receive(0.2)
    assert len(got) >= n, "the simulator published nothing"
    return got


def test_sigusr1_switches_to_the_next_surface_change_table(service: str, tmp_path: Path) -> None:
    ice = tmp_path / "ice.csv"
    ice.write_text(Path(PAPER).read_text())
    # The tables in order: the timed ones by time (this one brought forward), then signal= ones.
    proc = start_sim(
        service, "--surface-change", f"signal={ice}", "--surface-change", f"3600={PAPER}"
    )
    try:
        wait_for_poses(service)  # running, so the handler is installed
        for _ in range(3):
            proc.send_signal(signal.SIGUSR1)
            time.sleep(0.5)
        assert proc.poll() is None, "SIGUSR1 killed the camera"
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "SIGUSR1 (kill -USR1" in err, err
    changes = [line for line in err.splitlines() if "surface change" in line]
    assert changes == [
        f"softgait-vision sim: surface change (on SIGUSR1): rewards from {PAPER}",
        f"softgait-vision sim: surface change (on SIGUSR1): rewards from {ice}",
        "softgait-vision sim: surface change on SIGUSR1, but no table is left: the surface stays",
    ], err


def test_sighup_reads_the_map_again_and_a_bad_one_keeps_the_old(
    service: str, tmp_path: Path
) -> None:
    table = "[table]\nbounds = [-50, -50, 50, 50]\nrobot_radius = 3\n"
    map_file = tmp_path / "table.toml"
    map_file.write_text(table)
    proc = start_sim(service, "--map", str(map_file))
    assert proc.stderr is not None
    lines: queue.Queue[str] = queue.Queue()

    def read() -> None:
        for x in proc.stderr or []:
            lines.put(x)

    threading.Thread(target=read, daemon=True).start()
    seen: list[str] = []

    def hup_until(text: str) -> None:
        """SIGHUP, then the camera's stderr until a line with `text` (the next file is written
        only once this one was read, however slow the machine)."""
        proc.send_signal(signal.SIGHUP)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            try:
                line = lines.get(timeout=0.2)
            except queue.Empty:
                assert proc.poll() is None, f"SIGHUP killed the camera before {text!r}: {seen}"
                continue
            seen.append(line.rstrip("\n"))
            if text in line:
                return
        raise AssertionError(f"no {text!r} within 20 s: {seen}")

    try:
        wait_for_poses(service)  # running, so the handler is installed
        # A post put where the robot stands (the origin): contact with a new obstacle.
        map_file.write_text(table + "[[circle]]\ncenter = [1, 0]\nradius = 2\n")
        hup_until("map reloaded")
        map_file.write_text(table + "[[circle]]\ncenter = [1, 0]\nradius = -2\n")
        hup_until("the map in use stays")
        map_file.unlink()
        hup_until("cannot read map")
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
        time.sleep(0.2)  # the reader thread takes the last lines
        while not lines.empty():
            seen.append(lines.get().rstrip("\n"))
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, seen
    got = [x for x in seen if "map" in x and "publishing" not in x]
    assert len(got) == 4, seen
    assert "collision 1: the robot hit circle 0 where the new map put it" in got[0], seen
    assert got[1].endswith("map reloaded (on SIGHUP): 1 circles, 0 polygons, robot radius 3")
    assert "warning: map reload on SIGHUP: map " in got[2] and "radius" in got[2], seen
    assert got[2].endswith("; the map in use stays"), seen
    assert "cannot read map" in got[3] and got[3].endswith("the map in use stays"), seen
    assert "1 collisions" in seen[-1], seen


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signals_exit_cleanly_without_a_dead_node(
    service: str, pose_probe: Path, sig: signal.Signals
) -> None:
    proc = start_sim(service)
    try:
        wait_for_poses(service)
        proc.send_signal(sig)
        try:
            # 30 s: a loaded CI machine, not a slow exit (it takes well under a second).
            _out, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            # Say where it was.
            proc.send_signal(signal.SIGABRT)
            _out, err = proc.communicate(timeout=30)
            pytest.fail(f"{sig.name} did not stop the camera within 30 s; its threads:\n{err}")
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "poses published" in err
    (health,) = run_json_lines([pose_probe, "health", "--service", service])
    assert health["dead_publishers"] == 0 and health["dead_nodes_removed"] == 0
    assert health["publishers_before"] == 0


def test_a_killed_publisher_is_found_dead_and_cleaned(
    service: str, pose_probe: Path, start_probe: StartProbe
) -> None:
    """The daemon's situation: subscribed while the camera is SIGKILLed and restarted."""
    watch = start_probe(
        [pose_probe, "watch", "--service", service, "--duration-ms", "60000", "--interval-ms", "50"]
    )
    lines: queue.Queue[dict[str, Any]] = queue.Queue()
    out = watch.proc.stdout
    assert out is not None

    def read() -> None:
        for x in out:
            lines.put(json.loads(x))

    threading.Thread(target=read, daemon=True).start()

    def until(predicate: Callable[[dict[str, Any]], bool], what: str) -> dict[str, Any]:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            try:
                h = lines.get(timeout=0.5)
            except queue.Empty:
                continue
            if predicate(h):
                return h
        raise AssertionError(f"the watcher never saw {what}")

    proc = start_sim(service)
    try:
        until(lambda h: h["alive_publishers"] == 1 and h["received"] > 0, "the live camera")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        h = until(lambda h: h["dead_nodes_removed"] >= 1, "the dead camera cleaned up")
        assert h["alive_publishers"] == 0 and h["publishers"] == 0
        # A restarted camera is seen again by the same subscriber.
        proc = start_sim(service)
        until(lambda h: h["alive_publishers"] == 1, "the restarted camera")
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=10)
        watch.proc.kill()


def test_echo_prints_poses(service: str) -> None:
    proc = start_sim(service)
    try:
        wait_for_poses(service, 1)
        done = subprocess.run(
            [VENV_BIN / "softgait-vision", "echo", "--service", service, "--count", "5", "--json"],
            capture_output=True,
            text=True,
            timeout=20,
            check=False,
        )
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert done.returncode == 0, done.stderr
    poses = [json.loads(line) for line in done.stdout.splitlines()]
    assert len(poses) == 5
    assert [p["sequence"] for p in poses] == list(
        range(poses[0]["sequence"], poses[0]["sequence"] + 5)
    )
    assert all(p["receive_ns"] >= p["publish_ns"] >= p["capture_ns"] for p in poses)


def test_a_users_own_publisher_unwinds_on_sigterm(service: str, pose_probe: Path) -> None:
    """The three-line API in someone's script: SIGTERM removes the node (exit status 128+15)."""
    script = (
        "import time\n"
        "from softgait_vision import PosePublisher\n"
        f"publisher = PosePublisher({service!r})\n"
        "while True:\n"
        "    publisher.publish(1.0, 2.0, 0.5)\n"
        "    time.sleep(0.01)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE, text=True)
    try:
        wait_for_poses(service)
        proc.terminate()
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err
    (health,) = run_json_lines([pose_probe, "health", "--service", service])
    assert health["publishers_before"] == 0 and health["dead_nodes_removed"] == 0


def test_a_new_publisher_cleans_up_after_a_killed_one(service: str) -> None:
    script = (
        "import time\n"
        "from softgait_vision import PosePublisher\n"
        f"publisher = PosePublisher({service!r})\n"
        "while True:\n"
        "    publisher.publish(1.0, 2.0, 0.5)\n"
        "    time.sleep(0.01)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script])
    try:
        wait_for_poses(service)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    # A new node finds the dead one on the service and removes it (iceoryx2 does when the service
    # is opened; PosePublisher also cleans dead nodes first): only the new publisher is counted.
    with PosePublisher(service):
        with PoseSubscriber(service) as sub:
            assert sub.publisher_count() == 1, "the dead publisher is still registered"


def test_sim_takes_limbs_service_and_iceoryx2_config_from_the_daemon_config(
    service: str, tmp_path: Path, pose_probe: Path, start_probe: StartProbe
) -> None:
    (tmp_path / "iox.toml").write_text('[global]\nprefix = "sgrobot_"\n')
    limbs = "".join(f"[[limb]]\nnode = 1\nchannel = {c}\n" for c in range(3))
    robot = tmp_path / "robot.toml"
    robot.write_text(f'{limbs}[pose]\nservice = "{service}"\niceoryx2_config = "iox.toml"\n')
    probe = start_probe(
        [pose_probe, "receive", "--service", service, "--iceoryx2-config",
         tmp_path / "iox.toml", "--count", "3"]
    )  # fmt: skip
    sim = subprocess.Popen(
        [VENV_BIN / "softgait-vision", "sim", "--rewards", PAPER, "--robot-config", robot,
         "--can-interface", "virtual", "--initial-state", "000", "--duration", "20"],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        lines = probe.finish(timeout=30)
    finally:
        sim.terminate()
        sim.communicate(timeout=10)
    assert sum(1 for line in lines if line.get("ok")) == 3
    (tmp_path / "iox.toml").unlink()
    done = cli("sim", "--rewards", PAPER, "--robot-config", robot, "--can-interface", "virtual")
    assert done.returncode == 2 and "iox.toml: no such file" in done.stderr, done.stderr


@pytest.mark.parametrize("command", ["sim", "aruco"])
def test_a_camera_that_cannot_publish_says_why_and_exits_1(
    service: str, tmp_path: Path, command: str
) -> None:
    """Every publisher slot of the pose service taken (real iceoryx2): the camera must not run
    silently publishing nothing; it names the service and the limit and exits 1."""
    from softgait_vision import SERVICE_SETTINGS

    if command == "sim":
        args = ["sim", "--rewards", PAPER, "--can-interface", "virtual", "--initial-state", "000"]
    else:
        import cv2
        import numpy as np

        video = tmp_path / "one.avi"
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, (64, 48))
        writer.write(np.full((48, 64, 3), 200, np.uint8))
        writer.release()
        refs = ["1:0:0", "2:600:0", "3:600:400", "4:0:400"]
        args = ["aruco", "--source", video, *[f"--reference={r}" for r in refs]]
    taken = [PosePublisher(service) for _ in range(SERVICE_SETTINGS.max_publishers)]
    try:
        with PoseSubscriber(service) as sub:
            assert sub.publisher_count() == SERVICE_SETTINGS.max_publishers
            done = cli(*args, "--service", service, timeout=60)
    finally:
        for p in taken:
            p.close()
    assert done.returncode == 1, done.stderr
    limit = SERVICE_SETTINGS.max_publishers
    assert f"cannot publish on service {service!r}" in done.stderr, done.stderr
    assert f"all {limit} publisher slots are taken" in done.stderr, done.stderr
    assert f"max_publishers is {limit}" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr
