//! Plan latency: graph -> connected optimal gait -> walk, as figures (not a timed test).
//!
//! `cargo bench -p planner` (or `planner/bench/run`, which also prepares the Python anchor);
//! `cargo bench -p planner --features highs` adds HiGHS rows to the random-rewards table.
//! Sections: the paper's robot (both formulations), microlp direct vs through good_lp, random
//! rewards at m = 3..6 limbs, simple cycle counts and enumeration time, and the paper's own
//! Python pipeline as the anchor.
//! Environment: SOFTGAIT_BENCH_QUICK=1 for fewer runs; SOFTGAIT_BENCH_PYTHON to pick the Python
//! (default: the repository's .venv); SOFTGAIT_BENCH_NO_ANCHOR=1 to skip it.

use planner::*;
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

const PAPER: &str = include_str!("../../examples/paper-rewards.csv");

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Times `runs` plans (after one warm-up) and returns (median ms, max ms, last plan).
fn time_plan(g: &Graph, r: &Rewards, req: &PlanRequest, runs: usize) -> (f64, f64, Plan) {
    let mut last = plan(g, r, req).expect("the benchmark's plans are feasible");
    let mut t = Vec::with_capacity(runs);
    for _ in 0..runs {
        let t0 = Instant::now();
        last = plan(g, r, req).expect("the benchmark's plans are feasible");
        t.push(ms(t0.elapsed()));
    }
    let max = t.iter().copied().fold(0.0, f64::max);
    (median(t), max, last)
}

/// xorshift64*: random rewards without a dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn int(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.next() % (hi - lo + 1) as u64) as i64
    }
}

/// Rewards shaped like the paper's table: about a third of the transitions do nothing, the
/// others move in halves of a unit and turn by whole degrees.
fn random_rewards(m: Model, seed: u64) -> Rewards {
    let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let mut r = Rewards::new(m);
    for a in m.states() {
        for b in m.states() {
            if a == b {
                continue;
            }
            let mean = if rng.int(0, 2) == 0 {
                Reward::ZERO
            } else {
                Reward::new(
                    rng.int(-8, 8) as f64 / 2.0,
                    rng.int(-3, 3) as f64 / 2.0,
                    rng.int(-15, 15) as f64,
                )
            };
            r.set(Transition::new(a, b), ArcStats::from_mean(mean, 1))
                .expect("a transition of the model");
        }
    }
    r
}

fn quick() -> bool {
    std::env::var_os("SOFTGAIT_BENCH_QUICK").is_some()
}

/// `cargo bench -p planner -- random cycles`: only the named sections (paper, backends, random,
/// cycles, anchor); all of them without names.
fn wanted(section: &str) -> bool {
    let names: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    names.is_empty() || names.iter().any(|n| n == section)
}

fn main() {
    let runs = if quick() { 21 } else { 201 };
    println!(
        "# planner benchmark ({:?}; {} CPUs)",
        backends(),
        num_cpus()
    );
    let rewards = Rewards::from_csv_inferred(PAPER, 2).expect("the paper's table");
    let m = rewards.model();
    let intact = Graph::complete(m);
    let failed = Graph::complete(m).with_stuck_limb(m.stuck_limb(2, 0).expect("limb 2"));

    let mut rust_flow_paper = Vec::new();
    let mut rust_cycles_paper = Vec::new();
    if wanted("paper") {
        println!(
            "\n## The paper's robot (3 limbs, 8 states, 56 transitions), l_max 15, |y| <= 1, |theta| <= 5"
        );
        println!(
            "{:<28} {:>8} {:>10} {:>10} {:>8} {:>8}",
            "case", "J^x", "median ms", "max ms", "optimal", "solves"
        );
        for (name, g) in [("intact", &intact), ("limb 2 failed", &failed)] {
            for task in [Task::PlusX, Task::MinusX] {
                let req = PlanRequest::paper(task);
                let (med, max, p) = time_plan(g, &rewards, &req, runs);
                if name == "intact" {
                    rust_flow_paper.push((task, med));
                }
                println!(
                    "{:<28} {:>8} {:>10.3} {:>10.3} {:>8} {:>8}",
                    format!("flow {} {name}", task.name()),
                    p.objective.dx,
                    med,
                    max,
                    p.optimal,
                    p.stats.solves
                );
            }
        }
        for (name, g, bounds, n) in [
            ("limb 2 failed", &failed, CycleBounds::default(), runs),
            (
                "intact, cycles 3..4",
                &intact,
                CycleBounds::between(3, 4),
                runs / 4,
            ),
            ("intact, all cycles", &intact, CycleBounds::default(), 3),
        ] {
            for task in [Task::PlusX, Task::MinusX] {
                let mut req = PlanRequest::paper(task);
                req.formulation = Formulation::Cycles;
                req.cycle_bounds = bounds;
                req.time_limit_s = 60.0;
                let (med, max, p) = time_plan(g, &rewards, &req, n.max(1));
                if name == "intact, all cycles" {
                    rust_cycles_paper.push((task, med));
                }
                println!(
                    "{:<28} {:>8} {:>10.3} {:>10.3} {:>8} {:>8}",
                    format!("cycles {} {name}", task.name()),
                    p.objective.dx,
                    med,
                    max,
                    p.optimal,
                    p.stats.solves
                );
            }
        }
    }

    if wanted("backends") {
        println!(
            "\n## microlp driven directly (step-wide pruning) vs through good_lp (default 1e-9 pruning), flow formulation, l_max 15, |y| <= 1, |theta| <= 5, time limit 10 s"
        );
        println!(
            "{:<26} {:>8} {:>12} {:>12} {:>8} {:>9}",
            "case", "J", "direct ms", "good_lp ms", "ratio", "optimal"
        );
        let m3 = Model::sma(3).expect("3 limbs");
        let m4 = Model::sma(4).expect("4 limbs");
        let mut cases: Vec<(String, Graph, Rewards, Task)> = Vec::new();
        for task in [Task::PlusX, Task::MinusX] {
            cases.push((
                format!("paper {}", task.name()),
                intact.clone(),
                rewards.clone(),
                task,
            ));
            cases.push((
                format!("paper failed {}", task.name()),
                failed.clone(),
                rewards.clone(),
                task,
            ));
        }
        for seed in 1..=3 {
            cases.push((
                format!("random m=3 seed {seed}"),
                Graph::complete(m3),
                random_rewards(m3, seed),
                Task::PlusX,
            ));
        }
        for seed in 1..=3 {
            cases.push((
                format!("random m=4 seed {seed}"),
                Graph::complete(m4),
                random_rewards(m4, seed),
                Task::PlusX,
            ));
        }
        let n = if quick() { 3 } else { 11 };
        let (mut sum_d, mut sum_g) = (0.0, 0.0);
        for (name, g, r, task) in &cases {
            let mut req = PlanRequest::paper(*task);
            let (d, _, pd) = time_plan(g, r, &req, n);
            req.backend = Backend::GoodLpMicroLp;
            let (v, _, pv) = time_plan(g, r, &req, n);
            sum_d += d;
            sum_g += v;
            println!(
                "{:<26} {:>8} {:>12.3} {:>12.3} {:>8.1} {:>9}",
                name,
                pd.value(*task),
                d,
                v,
                v / d,
                format!("{}/{}", pd.optimal, pv.optimal)
            );
            if pd.value(*task) != pv.value(*task) || pd.length != pv.length {
                println!(
                    "  ! the two disagree: {} (len {}) vs {} (len {})",
                    pd.value(*task),
                    pd.length,
                    pv.value(*task),
                    pv.length
                );
            }
        }
        println!(
            "sum of medians: direct {sum_d:.1} ms, good_lp {sum_g:.1} ms ({:.1}x)",
            sum_g / sum_d
        );
    }

    if wanted("random") {
        println!(
            "\n## Random rewards, flow formulation, +x, l_max 15, |y| <= 1, |theta| <= 5; time limit per plan 2 s (m <= 4), 0.45 s (m >= 5); cuts = instances needing connectivity cuts"
        );
        println!(
            "{:<8} {:<6} {:>7} {:>9} {:>10} {:>10} {:>10} {:>9} {:>8} {:>6}",
            "solver",
            "limbs",
            "states",
            "arcs",
            "median ms",
            "p90 ms",
            "max ms",
            "optimal",
            "max gap",
            "cuts"
        );
        for (backend, limbs) in backends()
            .into_iter()
            .flat_map(|b| (3..=6usize).map(move |l| (b, l)))
        {
            let model = Model::sma(limbs).expect("a small robot");
            let g = Graph::complete(model);
            let instances = if quick() { 3 } else { 10 };
            let per = match limbs {
                3 => runs / 4,
                4 => 11,
                5 => 5,
                _ => 3,
            }
            .max(1);
            // m = 5, 6: the limit (per plan, every round included) under the 500 ms target.
            let limit = if limbs <= 4 { 2.0 } else { 0.45 };
            let mut all = Vec::new();
            let mut optimal = 0;
            let mut gap: f64 = 0.0;
            let mut with_cuts = 0;
            let mut gap_unknown = false;
            for seed in 0..instances {
                let r = random_rewards(model, seed as u64 + 1);
                let mut req = PlanRequest::paper(Task::PlusX);
                req.time_limit_s = limit;
                req.backend = backend;
                let p = plan(&g, &r, &req).expect("feasible: standing still always is");
                for _ in 0..per {
                    let t0 = Instant::now();
                    let _ = plan(&g, &r, &req);
                    all.push(ms(t0.elapsed()));
                }
                if p.stats.cuts > 0 {
                    with_cuts += 1;
                }
                if p.optimal {
                    optimal += 1;
                } else {
                    match p.gap {
                        Some(g) => gap = gap.max(g),
                        None => gap_unknown = true,
                    }
                }
            }
            let max = all.iter().copied().fold(0.0, f64::max);
            let mut sorted = all.clone();
            sorted.sort_by(f64::total_cmp);
            let p90 = sorted[(sorted.len() * 9 / 10).min(sorted.len() - 1)];
            println!(
                "{:<8} {:<6} {:>7} {:>9} {:>10.3} {:>10.3} {:>10.3} {:>9} {:>8} {:>6}",
                format!("{backend:?}"),
                limbs,
                model.state_count(),
                g.transition_count(),
                median(all),
                p90,
                max,
                format!("{optimal}/{instances}"),
                if optimal == instances {
                    "-".to_string()
                } else if gap_unknown {
                    "?".to_string()
                } else {
                    format!("{:.1}%", gap * 100.0)
                },
                format!("{with_cuts}/{instances}")
            );
        }
    }

    if wanted("cycles") {
        println!(
            "\n## Simple cycles of the complete state graph (Johnson; bounded lengths: depth-limited)"
        );
        println!(
            "{:<6} {:>7} {:>12} {:>14} {:>12}",
            "limbs", "states", "lengths", "cycles", "enum ms"
        );
        for (limbs, bounds) in [
            (2, CycleBounds::default()),
            (3, CycleBounds::default()),
            (3, CycleBounds::between(3, 4)),
            (4, CycleBounds::between(2, 4)),
            (4, CycleBounds::between(2, 5)),
            (5, CycleBounds::between(2, 4)),
        ] {
            let g = Graph::complete(Model::sma(limbs).expect("a small robot"));
            let n = if quick() { 1 } else { 3 };
            let mut t = Vec::new();
            let mut count = 0;
            for _ in 0..n {
                let t0 = Instant::now();
                count = count_cycles(&g, bounds);
                t.push(ms(t0.elapsed()));
            }
            let lengths = match bounds.max_len {
                None => "all".to_string(),
                Some(h) => format!("{}..{h}", bounds.min_len),
            };
            println!(
                "{:<6} {:>7} {:>12} {:>14} {:>12.3}",
                limbs,
                1usize << limbs,
                lengths,
                count,
                median(t)
            );
        }
        println!(
            "(complete 16-state graph, all lengths: sum_k C(16,k)(k-1)! = {:.3e} cycles: not enumerable)",
            complete_cycle_count(16)
        );
    }
    if wanted("anchor") {
        if std::env::var_os("SOFTGAIT_BENCH_NO_ANCHOR").is_some() {
            return;
        }
        println!(
            "\n## Anchor: the paper's pipeline in Python (NetworkX simple_cycles + ILP over cycles, HiGHS)"
        );
        let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
        let python = std::env::var_os("SOFTGAIT_BENCH_PYTHON")
            .map(PathBuf::from)
            .unwrap_or_else(|| root.join(".venv/bin/python"));
        let out = Command::new(&python)
            .arg(root.join("planner/bench/anchor.py"))
            .arg(root.join("examples/paper-rewards.csv"))
            .args(["--runs", if quick() { "1" } else { "3" }])
            .output();
        let out = match out {
            Ok(o) if o.status.success() => o,
            Ok(o) => {
                println!(
                    "anchor failed: {}\n(run planner/bench/run, which installs networkx and highspy)",
                    String::from_utf8_lossy(&o.stderr).trim()
                );
                return;
            }
            Err(e) => {
                println!(
                    "anchor: cannot run {}: {e} (run tests/setup first)",
                    python.display()
                );
                return;
            }
        };
        println!(
            "{:<6} {:>8} {:>14} {:>16} {:>16} {:>12} {:>12}",
            "task",
            "J^x",
            "python ms",
            "rust flow ms",
            "rust cycles ms",
            "flow ratio",
            "cycles ratio"
        );
        for line in String::from_utf8_lossy(&out.stdout).lines() {
            let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
                continue;
            };
            let num = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
            let task = v["task"].as_str().unwrap_or("?");
            let py = num("median_ms");
            let flow = rust_flow_paper
                .iter()
                .find(|(t, _)| t.name() == task)
                .map(|x| x.1)
                .unwrap_or(f64::NAN);
            let cyc = rust_cycles_paper
                .iter()
                .find(|(t, _)| t.name() == task)
                .map(|x| x.1)
                .unwrap_or(f64::NAN);
            println!(
                "{:<6} {:>8} {:>14.1} {:>16.3} {:>16.1} {:>11.0}x {:>11.2}x",
                task,
                num("objective_x"),
                py,
                flow,
                cyc,
                py / flow,
                py / cyc
            );
            println!(
                "       (python: {} cycles enumerated in {:.1} ms, ILP {:.1} ms; networkx {}, highspy {})",
                num("simple_cycles"),
                num("enumerate_median_ms"),
                num("ilp_median_ms"),
                v["networkx"].as_str().unwrap_or("?"),
                v["highspy"].as_str().unwrap_or("?")
            );
        }
    }
}

fn complete_cycle_count(n: u32) -> f64 {
    let mut total = 0.0;
    for k in 2..=n {
        let mut c = 1.0f64;
        for i in 0..k {
            c = c * (n - i) as f64 / (i + 1) as f64;
        }
        let f: f64 = (1..k).map(|x| x as f64).product();
        total += c * f;
    }
    total
}

/// microlp, and HiGHS when built with `--features highs`.
fn backends() -> Vec<Backend> {
    let mut v = vec![Backend::MicroLp];
    if cfg!(feature = "highs") {
        v.push(Backend::Highs);
    }
    v
}

fn num_cpus() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}
