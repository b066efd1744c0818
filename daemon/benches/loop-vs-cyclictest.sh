#!/usr/bin/env bash
# Wake-up latency of softgaitd's bare real-time loop against cyclictest (Debian's rt-tests), at the
# same rate, priority and CPU, in the same run: first on an otherwise idle machine, then while the
# paper's robot is re-planned over and over (`softgait plan` in a loop), as the daemon's supervisor
# would. Both tools run in alternating chunks (order swapped every round) so that changes in the
# machine's background load hit both alike; each tool's histograms are merged and summarised by
# the same code. Prints p50/p99/p99.9/max of both, the ratio of the p99.9s, overruns, and the
# loop's CPU use and RSS.
#
#   daemon/benches/loop-vs-cyclictest.sh [SECONDS] [RATE_HZ] [PRIORITY] [CPU]
#   (environment: ROUNDS=6 chunks per tool; SOFTGAIT_PLAN_BIN overrides the `softgait` binary
#   used for the re-plan load)
#
# Needs root (or CAP_SYS_NICE and a memlock limit) for SCHED_FIFO and mlockall; without it both
# tools run at normal priority and the figures say so ("fifo": false).
set -euo pipefail
cd "$(dirname "$0")/../.."

DURATION=${1:-60}
RATE=${2:-1000}
PRIO=${3:-80}
CPU=${4:-1}
INTERVAL_US=$((1000000 / RATE))
ROUNDS=${ROUNDS:-6}
CHUNK=$(( (DURATION + ROUNDS - 1) / ROUNDS ))

if ! command -v cyclictest >/dev/null; then
  echo "installing rt-tests (cyclictest)" >&2
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends rt-tests >/dev/null
fi

cargo build --release -q -p softgait --bins
BIN="${CARGO_TARGET_DIR:-target}/release"
WORK=$(mktemp -d)
trap 'kill "${LOAD_PID:-}" 2>/dev/null || true; rm -rf "$WORK"' EXIT

# The re-plan load: the paper's robot, +x, l_max 15, as `softgait plan` is called by tools.
PLAN=("${SOFTGAIT_PLAN_BIN:-$BIN/softgait}" plan --rewards "$PWD/examples/paper-rewards.csv"
      --objective +x --l-max 15 --eps-y 1 --eps-theta 5 --json)
if ! "${PLAN[@]}" >/dev/null 2>&1; then
  echo "note: \`softgait plan\` is not available in this build; the loaded run is skipped" >&2
  PLAN=()
fi

sg_chunk() { # label round
  "$BIN/softgaitd" --bench-loop "$CHUNK" --rate "$RATE" --priority "$PRIO" --cpu "$CPU" \
    --histfile "$WORK/$1.sg.$2.hist" --json >"$WORK/$1.sg.$2.json"
}

ct_chunk() { # label round
  cyclictest -q -m -t1 -p "$PRIO" -a "$CPU" -i "$INTERVAL_US" -D "$CHUNK" -h 20000 \
    --histfile="$WORK/$1.ct.$2.hist" >/dev/null
}

measure() { # label
  for r in $(seq 1 "$ROUNDS"); do
    if [ $((r % 2)) -eq 1 ]; then
      sg_chunk "$1" "$r"; ct_chunk "$1" "$r"
    else
      ct_chunk "$1" "$r"; sg_chunk "$1" "$r"
    fi
  done
}

load_start() {
  ( while true; do "${PLAN[@]}" >/dev/null; done ) &
  LOAD_PID=$!
}

load_stop() {
  kill "$LOAD_PID" 2>/dev/null || true
  wait "$LOAD_PID" 2>/dev/null || true
  LOAD_PID=
}

echo "== idle machine: $ROUNDS x ${CHUNK}s per tool at ${RATE} Hz, SCHED_FIFO ${PRIO}, CPU ${CPU}" >&2
measure idle
LABELS=(idle)
if [ ${#PLAN[@]} -gt 0 ]; then
  echo "== while re-planning the paper's robot in a loop" >&2
  load_start
  measure replan
  load_stop
  LABELS+=(replan)
fi

python3 - "$WORK" "${LABELS[@]}" <<'PY'
import glob, json, sys

work, labels = sys.argv[1], sys.argv[2:]

def read_hist(paths):
    # Lines "USEC COUNT" (latency truncated to whole microseconds), then "# ..." lines.
    counts, overflow, maxv = {}, 0, 0
    for path in paths:
        for line in open(path):
            if line.startswith("# Histogram Overflows:"):
                overflow += int(line.split(":")[1].split()[0])
            elif line.startswith("# Max Latencies:"):
                maxv = max(maxv, int(line.split(":")[1].split()[0]))
            elif line and line[0].isdigit():
                us, c = line.split()[:2]
                counts[int(us)] = counts.get(int(us), 0) + int(c)
    return counts, overflow, maxv

def summary(paths):
    counts, overflow, maxv = read_hist(paths)
    total = sum(counts.values()) + overflow
    def q(p):
        # Upper edge of the 1 us bucket that holds the quantile, capped at the maximum.
        rank, seen = max(1, -(-int(p * total * 1000) // 1000)), 0
        for us in sorted(counts):
            seen += counts[us]
            if seen >= rank:
                return min(us + 1, maxv)
        return maxv
    return {"p50_us": q(0.5), "p99_us": q(0.99), "p999_us": q(0.999), "max_us": maxv,
            "samples": total}

out = {}
for label in labels:
    sg = summary(sorted(glob.glob(f"{work}/{label}.sg.*.hist")))
    ct = summary(sorted(glob.glob(f"{work}/{label}.ct.*.hist")))
    runs = [json.load(open(p)) for p in sorted(glob.glob(f"{work}/{label}.sg.*.json"))]
    sg["overruns"] = sum(r["overruns"] for r in runs)
    sg["ticks"] = sum(r["ticks"] for r in runs)
    sg["fifo"] = all(r["fifo"] for r in runs)
    sg["cpu_percent"] = round(sum(r["cpu_percent"] for r in runs) / len(runs), 3)
    sg["rss_kib"] = max(r["rss_kib"] for r in runs)
    ratio = sg["p999_us"] / ct["p999_us"] if ct["p999_us"] else float("nan")
    out[label] = {"softgaitd": sg, "cyclictest": ct, "p999_ratio": round(ratio, 3)}
    print(f"{label:>7}: softgaitd  p50 {sg['p50_us']} p99 {sg['p99_us']} p99.9 {sg['p999_us']} "
          f"max {sg['max_us']} us; {sg['overruns']} overruns in {sg['ticks']} ticks "
          f"(fifo={sg['fifo']}); CPU {sg['cpu_percent']:.2f} %, RSS {sg['rss_kib']} KiB")
    print(f"{'':>7}  cyclictest p50 {ct['p50_us']} p99 {ct['p99_us']} p99.9 {ct['p999_us']} "
          f"max {ct['max_us']} us in {ct['samples']} samples")
    print(f"{'':>7}  p99.9 ratio softgaitd/cyclictest = {ratio:.2f} (target <= 1.1)")
print(json.dumps(out))
PY
