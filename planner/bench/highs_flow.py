"""HiGHS on the plain arc-flow ILP, the reference of planner's benchmark.

One integer flow f_a in [0, floor(l_max / 2)] per transition, conservation at every state,
bounds on J^y and J^theta, len(L) <= l_max (and t(L) <= t_max with --times), maximise J^x (or
minimise with --task -x). No connectivity constraint, so its optimum is an upper bound on the
planner's. highspy, single thread, relative gap 0. Timed in process per table, from the table
in memory to the solution (model building included); prints one JSON object per table.

    .venv/bin/python planner/bench/highs_flow.py --l-max 15 --eps-y 1 --eps-theta 5 a.csv b.csv
"""

import argparse
import csv
import importlib.metadata
import json
import sys
import time

import highspy
import numpy as np

# (from, to, dx, dy, dtheta)
Arc = tuple[str, str, float, float, float]


def read_table(path: str) -> list[Arc]:
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f)]
    return [(r["from"], r["to"], float(r["dx"]), float(r["dy"]), float(r["dtheta"])) for r in rows]


def read_times(path: str) -> dict[tuple[str, str], float]:
    with open(path, newline="") as f:
        return {(r["from"], r["to"]): float(r["seconds"]) for r in csv.DictReader(f)}


def solve(
    arcs: list[Arc], a: argparse.Namespace, times: dict[tuple[str, str], float] | None
) -> tuple[float, str, float, float]:
    t0 = time.perf_counter()
    states = sorted({s for arc in arcs for s in arc[:2]})
    pos = {s: i for i, s in enumerate(states)}
    k = len(arcs)
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    h.setOptionValue("mip_rel_gap", 0.0)
    h.setOptionValue("time_limit", a.time_limit)
    inf = highspy.kHighsInf
    sign = 1.0 if a.task == "+x" else -1.0
    x = np.array([arc[2] for arc in arcs])
    y = np.array([arc[3] for arc in arcs])
    th = np.array([arc[4] for arc in arcs])
    ub = np.full(k, float(a.l_max // 2))
    h.addVars(k, np.zeros(k), ub)
    idx = np.arange(k, dtype=np.int32)
    h.changeColsCost(k, idx, -sign * x)
    h.changeColsIntegrality(k, idx, np.full(k, highspy.HighsVarType.kInteger))
    for s in states:
        cols: list[int] = []
        coef: list[float] = []
        for i, arc in enumerate(arcs):
            if pos[arc[0]] == pos[s]:
                cols.append(i)
                coef.append(1.0)
            elif pos[arc[1]] == pos[s]:
                cols.append(i)
                coef.append(-1.0)
        h.addRow(0.0, 0.0, len(cols), np.array(cols, dtype=np.int32), np.array(coef))
    h.addRow(-a.eps_y, a.eps_y, k, idx, y)
    h.addRow(-a.eps_theta, a.eps_theta, k, idx, th)
    h.addRow(-inf, float(a.l_max), k, idx, np.ones(k))
    if times is not None:
        t = np.array([times[(arc[0], arc[1])] for arc in arcs])
        h.addRow(-inf, a.t_max, k, idx, t)
    h.run()
    ms = (time.perf_counter() - t0) * 1e3
    status: str = h.modelStatusToString(h.getModelStatus())
    info = h.getInfo()
    return ms, status, sign * float(x @ np.round(h.getSolution().col_value)), float(info.mip_gap)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tables", nargs="+")
    ap.add_argument("--task", choices=["+x", "-x"], default="+x")
    ap.add_argument("--l-max", type=int, default=15)
    ap.add_argument("--eps-y", type=float, default=1.0)
    ap.add_argument("--eps-theta", type=float, default=5.0)
    ap.add_argument("--t-max", type=float)
    ap.add_argument("--times")
    ap.add_argument("--time-limit", type=float, default=60.0)
    a = ap.parse_args()
    times = read_times(a.times) if a.times else None
    version = importlib.metadata.version("highspy")
    for path in a.tables:
        ms, status, obj, gap = solve(read_table(path), a, times)
        print(
            json.dumps(
                {
                    "table": path,
                    "ms": ms,
                    "status": status,
                    "objective": obj,
                    "gap": gap,
                    "highspy": version,
                }
            )
        )
        sys.stdout.flush()


if __name__ == "__main__":
    main()
