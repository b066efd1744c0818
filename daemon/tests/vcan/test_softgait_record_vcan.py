"""`softgait record` on a real vcan interface, as a real process: a recorder that falls behind
the bus (here stopped by SIGSTOP through a flood, as a loaded machine would deschedule it) loses
frames in the kernel, and the recording says how many. Every frame sent is either in the file or
counted lost; none is lost silently.

Runs where tests/vm/vcan-run provides vcan (SOFTGAIT_VCAN), with SOFTGAIT_BIN_DIR naming the built
softgait, as tests/run does."""

import errno
import re
import signal
import socket
import struct
import subprocess
import time
from pathlib import Path

import pytest

from harness import SLOW, VCAN, exe, read_recording

pytestmark = pytest.mark.skipif(not VCAN, reason="needs a vcan interface (tests/vm/vcan-run)")

# A status frame one byte long from node 0x7F: no board sends it, so each is the flood's.
FLOOD_ID = 0x1FF


def send(sock: socket.socket, can_id: int, data: bytes) -> None:
    """One frame, waiting out a full transmit queue (ENOBUFS) rather than losing it."""
    frame = struct.pack("=IB3x8s", can_id, len(data), data.ljust(8, b"\0"))
    for _ in range(10_000):
        try:
            sock.send(frame)
            return
        except OSError as e:
            if e.errno != errno.ENOBUFS:
                raise
            time.sleep(0.001)
    raise AssertionError(f"frame {can_id:#x} not sent: the transmit queue stayed full")


def test_frames_the_recorder_falls_behind_on_are_counted_lost(tmp_path: Path) -> None:
    out = tmp_path / "flood.mcap"
    recorder = subprocess.Popen(
        [exe("softgait"), "record", str(out), "--can", VCAN, "--no-poses", "--no-status"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        # The sources open before the file does: once it exists, the socket is reading.
        part = out.with_name(out.name + ".part")
        deadline = time.monotonic() + 30 * SLOW
        while not part.exists():
            assert recorder.poll() is None, recorder.communicate()
            assert time.monotonic() < deadline, "softgait record did not open its file"
            time.sleep(0.05)
        time.sleep(0.5)
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        sock.bind((VCAN,))
        flood = 3000  # the socket's buffer holds about 550
        recorder.send_signal(signal.SIGSTOP)
        for i in range(flood):
            send(sock, FLOOD_ID, bytes([i % 256]))
        recorder.send_signal(signal.SIGCONT)
        # The kernel tells a socket its drops with the next frame it queues.
        time.sleep(1.0 * SLOW)
        send(sock, FLOOD_ID, b"\xff")
        sent = flood + 1
        time.sleep(2.0 * SLOW)
        sock.close()
        recorder.send_signal(signal.SIGINT)
        stdout, stderr = recorder.communicate(timeout=60 * SLOW)
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait()
    assert recorder.returncode == 0, f"softgait record exited {recorder.returncode}: {stderr!r}"
    summary = stdout.decode()
    said = re.search(r"\((\d+) CAN frames lost\)", summary)
    assert said, f"no CAN frames said lost: {summary!r}"
    lost = int(said.group(1))
    rec = read_recording(out)
    ours = sum(m.body["id"] == FLOOD_ID for m in rec.on("/can"))
    notes = [e for e in rec.events() if "CAN frames lost" in e]
    print(f"flood of {sent}: {ours} recorded, {lost} lost; {notes}")
    assert 0 < ours < sent, f"{ours} of {sent} recorded"
    assert ours + lost >= sent, f"{sent} sent, {ours} recorded, {lost} said lost: some silently"
    # The recording says it too, where an operator reads the run.
    assert notes and notes[-1].endswith(f"{lost} in all"), notes
