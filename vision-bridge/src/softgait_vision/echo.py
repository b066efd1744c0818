"""`softgait-vision echo`: subscribe and print poses, the rate and the latency."""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import TextIO

from .transport import PoseSubscriber, Received, Shutdown


def _percentile(sorted_values: list[int], q: float) -> int:
    if not sorted_values:
        return 0
    return sorted_values[min(len(sorted_values) - 1, round((len(sorted_values) - 1) * q))]


def format_pose(r: Received) -> str:
    p = r.pose
    return (
        f"seq {p.sequence:>7}  x {p.x:>9.3f}  y {p.y:>9.3f}  "
        f"theta {math.degrees(p.theta):>8.2f} deg"
        f"  q {p.quality:.2f}  {'valid' if p.valid else 'NOT FOUND'}"
        f"  age {r.age_ns / 1e6:7.2f} ms  transport {r.latency_ns / 1e3:7.1f} us"
    )


def run_echo(
    service: str,
    iceoryx2_config: str | Path | None,
    *,
    count: int | None,
    duration_s: float | None,
    every: float,
    as_json: bool,
    out: TextIO = sys.stdout,
) -> int:
    """Prints poses until count/duration is reached or a signal arrives; returns the exit code."""
    received = 0
    window: list[Received] = []
    last_report = time.monotonic()
    last_sequence: int | None = None
    lost = 0
    start = time.monotonic()
    with PoseSubscriber(service, iceoryx2_config) as sub:
        print(
            f"# listening on {service!r} ({sub.publisher_count()} publisher(s) connected)",
            file=sys.stderr,
        )
        try:
            while count is None or received < count:
                if duration_s is not None and time.monotonic() - start >= duration_s:
                    break
                for r in sub.receive(0.2):
                    received += 1
                    window.append(r)
                    if last_sequence is not None and r.pose.sequence > last_sequence + 1:
                        lost += r.pose.sequence - last_sequence - 1
                    last_sequence = r.pose.sequence
                    if as_json:
                        print(
                            json.dumps({**r.pose.as_dict(), "receive_ns": r.receive_ns}), file=out
                        )
                    else:
                        print(format_pose(r), file=out)
                    if count is not None and received >= count:
                        break
                now = time.monotonic()
                if not as_json and now - last_report >= every:
                    span = now - last_report
                    lat = sorted(r.latency_ns for r in window)
                    ages = sorted(r.age_ns for r in window)
                    print(
                        f"# {len(window) / span:6.1f} Hz, {sub.publisher_count()} publisher(s), "
                        f"transport median {_percentile(lat, 0.5) / 1e3:.1f} us "
                        f"p99 {_percentile(lat, 0.99) / 1e3:.1f} us, capture age median "
                        f"{_percentile(ages, 0.5) / 1e6:.2f} ms, {lost} frame(s) lost so far",
                        file=out,
                    )
                    window = []
                    last_report = now
                out.flush()
        except (KeyboardInterrupt, Shutdown):
            pass
    return 0
