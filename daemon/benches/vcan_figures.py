"""Figures of the whole daemon on a CAN bus (prints them; not a test).

Runs the release softgaitd at 1 kHz with sma-sim and softgait-vision sim on vcan, seeded with the
paper's table so that it walks +x at once, then
- CPU use and RSS of the softgaitd process over a window of walking (/proc/PID/stat, status);
- fault latency: an open coil injected into sma-sim; from the EMCY frame on the bus to the first
  command frame of the re-planned gait (the first non-zero duty after the all-zero command that
  the fault causes; when the new gait's first transition only cools, that waits for the cooling
  too), and to the all-zero command, both timestamped by candump on the same bus; with the loop's
  own stamps (status last_fault_ns -> adopted_ns, the tick that writes the new gait's first
  command) and the plan time beside it.

    SOFTGAIT_BIN_DIR=target/release \
        tests/vm/vcan-run .venv/bin/python daemon/benches/vcan_figures.py

Where the kernel has no vcan, tests/vm/vcan-run runs it in an emulated (TCG) guest 15-50x slower
than real hardware: CPU figures are then upper bounds and latencies lower-bound nothing.
"""

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

VCAN = os.environ.get("SOFTGAIT_VCAN", "vcan0")
BIN = Path(os.environ.get("SOFTGAIT_BIN_DIR", "target/release"))
ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "examples" / "paper-rewards.csv"
VISION = Path(sys.executable).parent / "softgait-vision"
WINDOW_S = float(os.environ.get("SOFTGAIT_FIGURES_WINDOW_S", "20"))
FAULTS = [int(c) for c in os.environ.get("SOFTGAIT_FIGURES_FAULTS", "012012")]

# The robot config is the daemon vcan tests' (the harness's), so the figures are of the robot that
# those tests check.
sys.path.insert(0, str(ROOT / "tests"))
from harness import Json, candump_frames, json_object, vcan_config, write_config  # noqa: E402


def config(tmp: Path) -> Path:
    """The vcan tests' robot at 1 kHz with memory locked, seeded with the paper's table."""
    doc = vcan_config(
        tmp, f"softgait/figures-{os.getpid()}", rate_hz=1000, bus={},
        loop={"lock_memory": True}, learning={"prior": str(PAPER)},
        socket_path=Path(f"/tmp/softgait-figures-{os.getpid()}.sock"),
    )  # fmt: skip
    doc["bus"]["interface"] = VCAN  # this script's (vcan0 without SOFTGAIT_VCAN)
    return write_config(tmp / "robot.toml", doc, "vcan_figures: the vcan tests' robot at 1 kHz")


def status(cfg: Path) -> Json:
    r = subprocess.run(
        [BIN / "softgait", "status", "--json", "--config", cfg],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    return json_object(r.stdout) if r.returncode == 0 else {}


def wait_for(cfg: Path, what: str, cond: Callable[[Json], object], timeout_s: float) -> Json:
    deadline = time.monotonic() + timeout_s
    st: Json = {}
    while time.monotonic() < deadline:
        st = status(cfg)
        if st and cond(st["status"]):
            return st
        time.sleep(0.5)
    log = (cfg.parent / "logs").read_text()[-4000:]
    raise SystemExit(f"vcan_figures: {what} not within {timeout_s} s; status {st}\n{log}")


def cpu_ticks(pid: int) -> int:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])  # utime + stime


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def main() -> None:
    tmp = Path(tempfile.mkdtemp(prefix="softgait-figures-"))
    cfg = config(tmp)
    control = tmp / "sma-control"
    control.write_text("")
    dump_path = tmp / "candump.log"
    procs: list[subprocess.Popen[Any]] = []
    with dump_path.open("w") as dump, (tmp / "logs").open("w") as log:
        procs.append(subprocess.Popen(["candump", "-ta", "-L", VCAN], stdout=dump))
        sma = subprocess.Popen(
            [BIN / "sma-sim", "--iface", VCAN, "--board", "1:3", "--activate-ms", "300",
             "--relax-ms", "300", "--heartbeat-timeout-ms", "600", "--control", control],
            stdout=subprocess.PIPE, stderr=log, text=True,
        )  # fmt: skip
        procs.append(sma)
        assert sma.stdout is not None
        sma.stdout.readline()
        procs.append(
            subprocess.Popen(
                [
                    VISION,
                    "sim",
                    "--rewards",
                    PAPER,
                    "--can-channel",
                    VCAN,
                    "--robot-config",
                    cfg,
                    "--rate",
                    "30",
                    "--coincidence-ms",
                    "600",
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        )
        daemon = subprocess.Popen([BIN / "softgaitd", "--config", cfg], stdout=log, stderr=log)
        procs.append(daemon)
        try:
            wait_for(
                cfg, "walking", lambda s: s["mode"] == "walking" and s["observations"] > 3, 600
            )
            hz = os.sysconf("SC_CLK_TCK")
            st0 = status(cfg)
            c0, t0 = cpu_ticks(daemon.pid), time.monotonic()
            time.sleep(WINDOW_S)
            c1, t1 = cpu_ticks(daemon.pid), time.monotonic()
            st1 = status(cfg)
            cpu = (c1 - c0) / hz / (t1 - t0) * 100
            rss = rss_kib(daemon.pid)
            ticks = st1["loop"]["ticks"] - st0["loop"]["ticks"]
            overruns = st1["loop"]["overruns"] - st0["loop"]["overruns"]

            samples = []
            for ch in FAULTS:
                limb = ch + 1
                mark = time.time()
                gen = status(cfg)["status"]["plan"]["generation"]
                with control.open("a") as f:
                    f.write(f"1.{ch}:open-circuit\n")

                def replanned(s: Json, limb: int = limb, gen: int = gen) -> bool:
                    return bool(
                        limb in s["faulty_limbs"]
                        and s["plan"]["generation"] > gen
                        and s["running_generation"] == s["plan"]["generation"]
                    )

                st = wait_for(cfg, f"re-plan around limb {limb}", replanned, 120)
                time.sleep(1.0)
                dump.flush()
                fr = candump_frames(dump_path)
                emcy = next(
                    t for t, i, d in fr
                    if i == 0x081 and t >= mark and d[:2] == b"\x01\xff" and d[3] == ch
                )  # fmt: skip
                after = [(t, d) for t, i, d in fr if i == 0x201 and t >= emcy]
                zero = next(t for t, d in after if d[1:4] == b"\0\0\0")
                first = next(t for t, d in after if t > zero and d[1:4] != b"\0\0\0")
                s = st["status"]
                samples.append(
                    {
                        "limb": limb,
                        "bus_ms": (first - emcy) * 1e3,
                        "safe_ms": (zero - emcy) * 1e3,
                        "loop_ms": (s["adopted_ns"] - s["last_fault_ns"]) / 1e6,
                        "plan_ms": s["plan"]["solve_ms"],
                    }
                )
                with control.open("a") as f:
                    f.write(f"1.{ch}:clear\n")
                # The board reports the fault cleared (EMCY no_error): the limb comes back.
                wait_for(
                    cfg,
                    f"limb {limb} back",
                    lambda s: (
                        not s["faulty_limbs"] and s["running_generation"] == s["plan"]["generation"]
                    ),
                    120,
                )
                time.sleep(2.0)
        finally:
            for p in reversed(procs):
                p.terminate()
                try:
                    p.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    p.kill()
    bus = [s["bus_ms"] for s in samples]
    safe = [s["safe_ms"] for s in samples]
    out = {
        "where": os.environ.get("SOFTGAIT_VCAN_HOST", "unknown"),
        "rate_hz": 1000,
        "cpu_percent": round(cpu, 2),
        "rss_kib": rss,
        "window_s": round(t1 - t0, 1),
        "ticks": ticks,
        "overruns": overruns,
        "fault_to_new_gait_bus_ms": {
            "median": round(statistics.median(bus), 2),
            "max": round(max(bus), 2),
            "samples": [round(b, 2) for b in bus],
        },
        "fault_emcy_to_all_zero_command_ms": [round(b, 2) for b in safe],
        "fault_to_new_gait_loop_ms": [round(s["loop_ms"], 2) for s in samples],
        "plan_ms": [round(s["plan_ms"], 2) for s in samples],
    }
    print(json.dumps(out))
    print(
        f"softgaitd at 1 kHz on {out['where']}: CPU {out['cpu_percent']} % of one core, RSS "
        f"{rss / 1024:.1f} MiB, {overruns} overruns in {ticks} ticks; fault EMCY on the bus -> "
        f"first command of the new gait: median {out['fault_to_new_gait_bus_ms']['median']} ms, "
        f"max {out['fault_to_new_gait_bus_ms']['max']} ms over {len(bus)} faults "
        f"(plan {statistics.median(out['plan_ms']):.2f} ms median; a sample is long when the new "
        f"gait's first transition only cools); EMCY -> all-zero command: median "
        f"{statistics.median(safe):.2f} ms"
    )


if __name__ == "__main__":
    main()
