"""Publish-to-receive latency: Python PosePublisher -> Rust PoseSubscriber (pose_probe).

Prints median, p99 and p99.9 of (receive time - Pose.publish_ns) at 100 Hz and 1 kHz, with the
Rust side either spinning on drain() or sleeping on the event service (PoseSubscriber::wait).
Run: .venv/bin/python vision-bridge/bench/latency.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import time
import uuid
from pathlib import Path
from typing import Any

from softgait_vision import PosePublisher

REPO = Path(__file__).resolve().parents[2]


def probe_path() -> Path:
    subprocess.run(["cargo", "build", "--quiet", "--release", "-p", "softgait", "--example",
                    "pose_probe"], cwd=REPO, check=True)  # fmt: skip
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    return target / "release" / "examples" / "pose_probe"


def run(probe: Path, rate_hz: float, seconds: float, spin: bool, rt: bool) -> dict[str, Any]:
    service = f"softgait/bench/{uuid.uuid4().hex[:8]}"
    count = int(rate_hz * seconds)
    cmd = [str(probe), "receive", "--service", service, "--count", str(count), "--quiet",
           "--timeout-ms", str(int(seconds * 1000 + 20_000))]  # fmt: skip
    if spin:
        cmd.append("--spin")
    if rt:  # the subscriber at SCHED_FIFO 50, as the daemon's loop runs; needs CAP_SYS_NICE
        cmd = ["chrt", "-f", "50", *cmd]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert json.loads(proc.stdout.readline()) == {"ready": True}
    with PosePublisher(service) as pub:
        if not pub.wait_for_subscriber(10):
            raise SystemExit("the Rust subscriber never connected")
        period = 1.0 / rate_hz
        start = time.monotonic()
        for i in range(count):
            pub.publish(float(i), 0.0, 0.0)
            next_t = start + (i + 1) * period
            while (delay := next_t - time.monotonic()) > 0:
                time.sleep(delay if delay > 0.0005 else 0)
        out, _ = proc.communicate(timeout=60)
    result: dict[str, Any] = json.loads(out.splitlines()[-1])
    result["rate_hz"] = rate_hz
    result["mode"] = "spin" if spin else "wait"
    return result


def main() -> None:
    import iceoryx2

    iceoryx2.set_log_level_from_env_or(iceoryx2.LogLevel.Error)
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=10.0, help="per run (default 10)")
    parser.add_argument("--rt", action="store_true", help="run the Rust subscriber SCHED_FIFO")
    args = parser.parse_args()
    probe = probe_path()
    load = Path("/proc/loadavg").read_text().split()[:3]
    print(
        f"# {os.cpu_count()} CPUs, load average {' '.join(load)} (other work skews the tails); "
        f"subscriber {'SCHED_FIFO 50' if args.rt else 'normal priority'}"
    )
    print(f"{'rate':>7} {'mode':>5} {'samples':>8} {'lost':>5} {'median':>9} {'p99':>9} "
          f"{'p99.9':>9} {'max':>9}  (microseconds)")  # fmt: skip
    for rate in (100.0, 1000.0):
        for spin in (True, False):
            r = run(probe, rate, args.seconds, spin, args.rt)
            lat, st = r["latency_ns"], r["stats"]
            print(
                f"{rate:>5.0f}Hz {r['mode']:>5} {lat['count']:>8} {st['frames_lost']:>5} "
                f"{lat['median'] / 1e3:>9.1f} {lat['p99'] / 1e3:>9.1f} "
                f"{lat['p999'] / 1e3:>9.1f} {lat['max'] / 1e3:>9.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
