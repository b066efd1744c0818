"""The paper's own pipeline in Python, as the anchor for planner's benchmark.

NetworkX `simple_cycles` enumerates every simple cycle of the fully connected state graph, then an
ILP over the cycles (one integer x_i per cycle, the paper's formulation) is solved with HiGHS
(highspy). Timed in process, from the reward table already in memory to the optimal cycle
counts; prints one JSON object per task on stdout.

    .venv/bin/python planner/bench/anchor.py examples/paper-rewards.csv --runs 5
"""

import argparse
import csv
import importlib.metadata
import json
import statistics
import sys
import time

import highspy
import networkx as nx
import numpy as np

# (from, to) -> (dx, dy, dtheta)
Rewards = dict[tuple[str, str], tuple[float, float, float]]


def read_rewards(path: str) -> Rewards:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {
        (r["from"], r["to"]): (float(r["dx"]), float(r["dy"]), float(r["dtheta"])) for r in rows
    }


def plan(
    rewards: Rewards, sign: float, l_max: int, eps_y: float, eps_theta: float
) -> tuple[float, int, float, float]:
    """One run of the pipeline: graph, simple cycles, ILP over cycles. Returns (J^x, timings)."""
    t0 = time.perf_counter()
    g = nx.DiGraph()
    for (a, b), r in rewards.items():
        g.add_edge(a, b, r=r)
    cycles = list(nx.simple_cycles(g))
    t1 = time.perf_counter()
    # J_i = R c_i and len(c_i) per cycle.
    k = len(cycles)
    j = np.zeros((k, 3))
    lengths = np.zeros(k)
    for i, c in enumerate(cycles):
        for a, b in zip(c, c[1:] + c[:1], strict=True):
            j[i] += g.edges[a, b]["r"]
        lengths[i] = len(c)
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    inf = highspy.kHighsInf
    cost = -sign * j[:, 0]  # HiGHS minimises
    upper = np.floor(l_max / lengths)
    h.addVars(k, np.zeros(k), upper)
    h.changeColsCost(k, np.arange(k, dtype=np.int32), cost)
    h.changeColsIntegrality(
        k, np.arange(k, dtype=np.int32), np.full(k, highspy.HighsVarType.kInteger)
    )
    idx = np.arange(k, dtype=np.int32)
    for coeffs, lo, hi in (
        (j[:, 1], -eps_y, eps_y),
        (j[:, 2], -eps_theta, eps_theta),
        (lengths, -inf, l_max),
    ):
        h.addRow(lo, hi, k, idx, coeffs)
    h.run()
    t2 = time.perf_counter()
    status = h.getModelStatus()
    if status != highspy.HighsModelStatus.kOptimal:
        raise SystemExit(f"anchor: HiGHS status {h.modelStatusToString(status)}")
    x = np.round(h.getSolution().col_value)
    jx = float(j[:, 0] @ x)
    return jx, k, (t1 - t0) * 1e3, (t2 - t1) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rewards")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--l-max", type=int, default=15)
    ap.add_argument("--eps-y", type=float, default=1.0)
    ap.add_argument("--eps-theta", type=float, default=5.0)
    a = ap.parse_args()
    rewards = read_rewards(a.rewards)
    for task, sign in (("+x", 1.0), ("-x", -1.0)):
        totals: list[float] = []
        enum_ms: list[float] = []
        ilp_ms: list[float] = []
        for _ in range(a.runs):
            jx, k, te, ti = plan(rewards, sign, a.l_max, a.eps_y, a.eps_theta)
            totals.append(te + ti)
            enum_ms.append(te)
            ilp_ms.append(ti)
        print(
            json.dumps(
                {
                    "task": task,
                    "objective_x": jx,
                    "simple_cycles": k,
                    "runs": a.runs,
                    "median_ms": statistics.median(totals),
                    "enumerate_median_ms": statistics.median(enum_ms),
                    "ilp_median_ms": statistics.median(ilp_ms),
                    "networkx": nx.__version__,
                    "highspy": importlib.metadata.version("highspy"),
                }
            )
        )
    sys.stdout.flush()


if __name__ == "__main__":
    main()
