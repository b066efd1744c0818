//! Plan latency: graph -> connected optimal gait -> walk, as figures (not a timed test).
//!
//! `cargo bench -p planner` (or `planner/bench/run`, which also prepares the Python anchor);
//! `cargo bench -p planner --features highs` adds HiGHS rows to the random-rewards table.
//! Sections: the paper's robot (both formulations), microlp direct vs through good_lp, random
//! rewards at m = 3..6 limbs in three families (grid, learned-like, the paper's table with a
//! camera's noise) against HiGHS on the arc-flow ILP (highspy), simple cycle counts and enumeration time, and the paper's own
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
    /// Uniform in (0, 1).
    fn unit(&mut self) -> f64 {
        ((self.next() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    /// Standard normal (Box-Muller).
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.unit(), self.unit());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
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

/// Rewards as a camera learns them: every transition moves (continuous values, no common
/// step), dx with sd 1.5, and slip (dy) and turn (dtheta) correlated with dx as a real limb's.
fn learned_rewards(m: Model, seed: u64) -> Rewards {
    let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let mut r = Rewards::new(m);
    for a in m.states() {
        for b in m.states() {
            if a == b {
                continue;
            }
            let dx = 1.5 * rng.normal();
            let mean = Reward::new(
                dx,
                0.25 * dx + 0.4 * rng.normal(),
                3.0 * dx + 3.0 * rng.normal(),
            );
            r.set(Transition::new(a, b), ArcStats::from_mean(mean, 1))
                .expect("a transition of the model");
        }
    }
    r
}

/// The paper's table as the demo learns it: each arc's mean off by a camera's noise (sd 0.15
/// length units, 1.5 degrees), as in the demo's learned-rewards.csv.
fn paper_learned(paper: &Rewards, seed: u64) -> Rewards {
    let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let mut r = paper.clone();
    for (t, s) in paper.iter() {
        let m = s.mean();
        let noisy = Reward::new(
            m.dx + 0.15 * rng.normal(),
            m.dy + 0.15 * rng.normal(),
            m.dtheta + 1.5 * rng.normal(),
        );
        r.set(t, ArcStats::from_mean(noisy, 20))
            .expect("a transition of the model");
    }
    r
}

#[derive(Clone, Copy, PartialEq)]
enum Family {
    Grid,
    Learned,
    PaperLearned,
}

impl Family {
    fn name(self) -> &'static str {
        match self {
            Family::Grid => "grid",
            Family::Learned => "learned",
            Family::PaperLearned => "paper+noise",
        }
    }
    fn rewards(self, m: Model, seed: u64) -> Rewards {
        match self {
            Family::Grid => random_rewards(m, seed),
            Family::Learned => learned_rewards(m, seed),
            Family::PaperLearned => paper_learned(
                &Rewards::from_csv_inferred(PAPER, 2).expect("the paper's table"),
                seed,
            ),
        }
    }
}

/// The budget of one row: l_max, or t_max with every transition 1 s (activating limb 1: 2 s).
#[derive(Clone, Copy)]
enum Budget {
    L(u32),
    T(f64),
}

fn times_for(m: Model) -> TransitionTimes {
    let mut t = TransitionTimes::uniform(m, 1.0);
    let top = m.state_count() / 2;
    for a in m.states() {
        for b in m.states() {
            if a != b && b.index() >= top && a.index() < top {
                t.set(Transition::new(a, b), 2.0);
            }
        }
    }
    t
}

fn times_csv(m: Model, t: &TransitionTimes) -> String {
    let mut out = String::from("from,to,seconds\n");
    for a in m.states() {
        for b in m.states() {
            if a != b {
                let s = t.get(Transition::new(a, b)).unwrap_or(1.0);
                out.push_str(&format!(
                    "{},{},{s}\n",
                    m.format_state(a),
                    m.format_state(b)
                ));
            }
        }
    }
    out
}

fn percentile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    if s.is_empty() {
        return f64::NAN;
    }
    s[((s.len() as f64 * q).ceil() as usize).clamp(1, s.len()) - 1]
}

fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The softgait command line, for whole-process figures: SOFTGAIT_BIN, else target/release.
fn softgait_bin() -> Option<PathBuf> {
    let p = std::env::var_os("SOFTGAIT_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("target/release/softgait"));
    p.is_file().then_some(p)
}

fn python() -> PathBuf {
    std::env::var_os("SOFTGAIT_BENCH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join(".venv/bin/python"))
}

/// HiGHS on the arc-flow ILP of each table (planner/bench/highs_flow.py): ms per table, or
/// None when highspy cannot run.
fn highs_times(tables: &[PathBuf], budget: Budget, times: Option<&PathBuf>) -> Option<Vec<f64>> {
    let mut cmd = Command::new(python());
    cmd.arg(repo_root().join("planner/bench/highs_flow.py"));
    match budget {
        Budget::L(l) => {
            cmd.args(["--l-max", &l.to_string()]);
        }
        Budget::T(t) => {
            cmd.args(["--l-max", &MAX_L_MAX.to_string(), "--t-max", &t.to_string()]);
            cmd.arg("--times").arg(times?);
        }
    }
    cmd.args(["--eps-y", "1", "--eps-theta", "5"]).args(tables);
    let out = cmd.output().ok().filter(|o| o.status.success())?;
    let v: Vec<f64> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["ms"].as_f64())
        .collect();
    (v.len() == tables.len()).then_some(v)
}

/// `softgait plan` on one table, whole process: wall ms and whether it proved the gait optimal.
fn process_time(
    bin: &PathBuf,
    table: &PathBuf,
    budget: Budget,
    times: Option<&PathBuf>,
    limit: f64,
) -> Option<(f64, bool)> {
    let mut cmd = Command::new(bin);
    cmd.arg("plan").arg("--rewards").arg(table);
    cmd.args(["--time-limit", &limit.to_string()]);
    cmd.args([
        "--objective",
        "+x",
        "--eps-y",
        "1",
        "--eps-theta",
        "5",
        "--json",
    ]);
    match budget {
        Budget::L(l) => {
            cmd.args(["--l-max", &l.to_string()]);
        }
        Budget::T(t) => {
            cmd.args(["--t-max", &t.to_string()])
                .arg("--times")
                .arg(times?);
        }
    }
    let t0 = Instant::now();
    let out = cmd.output().ok().filter(|o| o.status.success())?;
    let took = ms(t0.elapsed());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
    Some((took, v["optimal"].as_bool().unwrap_or(false)))
}

/// Per family, size and budget over 20 seeds: the walk search in process (median, p90, max,
/// proven optimal) and whole process (`softgait plan`), and HiGHS on the arc-flow ILP of the same
/// tables in the same run, with the ratio of the sums.
fn random_section(runs: usize) {
    let seeds: u64 = if quick() { 5 } else { 20 };
    let bin = softgait_bin();
    println!(
        "\n## Random robots, +x, |y| <= 1, |theta| <= 5, walk search (the default): {seeds} seeds per row at l_max 15 (time limit 10 s), {} for l_max 30 and t_max 20 s (limit 2 s; every transition 1 s, activating limb 1 2 s)",
        seeds.div_ceil(2)
    );
    println!(
        "(in process: plan() from the table in memory to the walk; process: `softgait plan --json` wall time{}; HiGHS: highspy 1 thread on the arc-flow ILP without connectivity, in process, model building included; ratio = sum HiGHS / sum process)",
        if bin.is_none() {
            ", not run: build target/release/softgait or set SOFTGAIT_BIN"
        } else {
            ""
        }
    );
    println!(
        "{:<12} {:<6} {:<8} {:>9} {:>9} {:>9} {:>8} {:>10} {:>10} {:>9} {:>10} {:>7}",
        "family",
        "limbs",
        "budget",
        "median",
        "p90",
        "max",
        "proven",
        "proc med",
        "proc max",
        "nodes",
        "HiGHS sum",
        "ratio"
    );
    let dir = std::env::temp_dir().join(format!("planner-bench-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let mut rows: Vec<(Family, usize, Budget)> = vec![(Family::PaperLearned, 3, Budget::L(15))];
    for fam in [Family::Learned, Family::Grid] {
        for limbs in 3..=6 {
            rows.push((fam, limbs, Budget::L(15)));
        }
    }
    for limbs in 4..=6 {
        rows.push((Family::Learned, limbs, Budget::L(30)));
        rows.push((Family::Learned, limbs, Budget::T(20.0)));
    }
    let _ = runs;
    for (fam, limbs, budget) in rows {
        let model = Model::sma(limbs).expect("a small robot");
        let g = Graph::complete(model);
        let times = times_for(model);
        let times_path = dir.join(format!("times-{limbs}.csv"));
        let _ = std::fs::write(&times_path, times_csv(model, &times));
        let (mut inproc, mut procs, mut tables, mut nodes) =
            (Vec::new(), Vec::new(), Vec::new(), 0);
        let mut proven = 0;
        // l_max 30 and t_max: reported, no target yet; fewer seeds and a 2 s limit keep the
        // run short.
        let (row_seeds, limit) = match budget {
            Budget::L(15) => (seeds, 10.0),
            _ => (seeds.div_ceil(2), 2.0),
        };
        for seed in 1..=row_seeds {
            let r = fam.rewards(model, seed);
            let mut req = PlanRequest::paper(Objective::PlusX);
            req.time_limit_s = limit;
            match budget {
                Budget::L(l) => req.l_max = Some(l),
                Budget::T(t) => {
                    req.l_max = None;
                    req.time_budget = Some(TimeBudget {
                        t_max: t,
                        times: times.clone(),
                    });
                }
            }
            let t0 = Instant::now();
            let p = plan(&g, &r, &req).expect("feasible: standing still always is");
            inproc.push(ms(t0.elapsed()));
            nodes += p.stats.nodes;
            if p.optimal {
                proven += 1;
            }
            let path = dir.join(format!("{}-{limbs}-{seed}.csv", fam.name()));
            let _ = std::fs::write(&path, r.to_csv().expect("the bench's rewards are in range"));
            if let Some(b) = &bin
                && let Some((t, _)) = process_time(b, &path, budget, Some(&times_path), limit)
            {
                procs.push(t);
            }
            tables.push(path);
        }
        let highs = highs_times(&tables, budget, Some(&times_path));
        let bname = match budget {
            Budget::L(l) => format!("l {l}"),
            Budget::T(t) => format!("t {t} s"),
        };
        let ours: f64 = if procs.len() == tables.len() {
            procs.iter().sum()
        } else {
            inproc.iter().sum()
        };
        println!(
            "{:<12} {:<6} {:<8} {:>9.2} {:>9.2} {:>9.2} {:>8} {:>10} {:>10} {:>9} {:>10} {:>7}",
            fam.name(),
            limbs,
            bname,
            median(inproc.clone()),
            percentile(&inproc, 0.9),
            inproc.iter().copied().fold(0.0, f64::max),
            format!("{proven}/{row_seeds}"),
            if procs.is_empty() {
                "-".into()
            } else {
                format!("{:.2}", median(procs.clone()))
            },
            if procs.is_empty() {
                "-".into()
            } else {
                format!("{:.2}", procs.iter().copied().fold(0.0, f64::max))
            },
            nodes / row_seeds as usize,
            highs
                .as_ref()
                .map_or("-".into(), |h| format!("{:.0}", h.iter().sum::<f64>())),
            highs.as_ref().map_or("-".into(), |h| format!(
                "{:.1}x",
                h.iter().sum::<f64>() / ours
            )),
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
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
            "case", "J^x", "median ms", "max ms", "optimal", "work"
        );
        println!("(work: search nodes for the search, ILP solves otherwise)");
        for (name, g) in [("intact", &intact), ("limb 2 failed", &failed)] {
            for task in [Objective::PlusX, Objective::MinusX] {
                let req = PlanRequest::paper(task);
                let (med, max, p) = time_plan(g, &rewards, &req, runs);
                if name == "intact" {
                    rust_flow_paper.push((task, med));
                }
                println!(
                    "{:<28} {:>8} {:>10.3} {:>10.3} {:>8} {:>8}",
                    format!("search {} {name}", task.name()),
                    p.objective.dx,
                    med,
                    max,
                    p.optimal,
                    p.stats.nodes
                );
                let mut req = req.clone();
                req.formulation = Formulation::Flow;
                let (med, max, p) = time_plan(g, &rewards, &req, runs);
                println!(
                    "{:<28} {:>8} {:>10.3} {:>10.3} {:>8} {:>8}",
                    format!("flow ILP {} {name}", task.name()),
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
            for task in [Objective::PlusX, Objective::MinusX] {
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
        let mut cases: Vec<(String, Graph, Rewards, Objective)> = Vec::new();
        for task in [Objective::PlusX, Objective::MinusX] {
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
                Objective::PlusX,
            ));
        }
        for seed in 1..=3 {
            cases.push((
                format!("random m=4 seed {seed}"),
                Graph::complete(m4),
                random_rewards(m4, seed),
                Objective::PlusX,
            ));
        }
        let n = if quick() { 3 } else { 11 };
        let (mut sum_d, mut sum_g) = (0.0, 0.0);
        for (name, g, r, task) in &cases {
            let mut req = PlanRequest::paper(*task);
            req.formulation = Formulation::Flow;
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
        random_section(runs);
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
            "rust search ms",
            "rust cycles ms",
            "search ratio",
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
