//! Figures for deciding samples (`optimize::decide`): after exploring (k samples of every arc),
//! sample more only the arcs the choice of gait depends on, and compare the true J of the gait
//! finally chosen with two baselines in the same run, on the same samples:
//!
//! - **after exploring**: the plan on the means of the k samples (what the daemon did before);
//! - **same budget, even**: as many extra samples as deciding took, spread over every arc in
//!   turn (so that deciding is judged against more data, not only against less).
//!
//! Deciding here samples exactly the arcs `challenge` names; the daemon walks a closed walk
//! covering them, which also samples the transitions that connect them, so its extra
//! transitions are more than the extra samples counted here.
//!
//! Regret is the true optimum's J (the plan on the true table) less the chosen gait's true J,
//! on the objective's component (in its direction); a gait that breaks a bound in truth is
//! counted apart ("broke": deciding does not aim at that, `learning.risk_z` does), and its
//! regret can be negative. Noise per
//! arc and component is drawn once per seed (dx, dy sd 0.05-0.25, dtheta 0.5-2.5 degrees, like
//! the e2e camera), with the daemon's floors on the standard deviation (0.1, 0.1, 1.0).
//!
//! `cargo bench -p planner --bench decide` (SOFTGAIT_BENCH_QUICK=1: fewer seeds).

use planner::optimize::decide::challenge;
use planner::*;

const PAPER: &str = include_str!("../../examples/paper-rewards.csv");
/// Samples per arc while exploring (the daemon's learning.explore_repetitions).
const K: u32 = 3;
/// The most samples deciding takes an arc to (learning.decide_max_samples).
const CAP: u32 = 9;
/// Deciding rounds at most (learning.decide_rounds).
const ROUNDS: u32 = 3;
/// Confidence of the challenge (learning.decide_z).
const Z: f64 = 1.0;
/// A gain below this fraction of |J| is not worth walking for (learning.decide_margin).
const MARGIN: f64 = 0.03;
const FLOOR: [f64; 3] = [0.1, 0.1, 1.0];

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn unit(&mut self) -> f64 {
        ((self.next() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.unit(), self.unit());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// Rewards as a camera learns them (as in the plan bench): continuous, dy and dtheta
/// correlated with dx.
fn learned_like(m: Model, rng: &mut Rng) -> Rewards {
    let mut r = Rewards::new(m);
    for a in m.states() {
        for b in m.states() {
            if a != b {
                let dx = 1.5 * rng.normal();
                let mean = Reward::new(
                    dx,
                    0.25 * dx + 0.4 * rng.normal(),
                    3.0 * dx + 3.0 * rng.normal(),
                );
                r.set(Transition::new(a, b), ArcStats::from_mean(mean, 1))
                    .unwrap();
            }
        }
    }
    r
}

/// What the robot has seen of each arc: sums of its samples.
struct Seen {
    truth: Rewards,
    sd: std::collections::HashMap<Transition, Reward>,
    sums: std::collections::HashMap<Transition, (u32, Reward, Reward)>,
    rng: Rng,
}

impl Seen {
    fn sample(&mut self, t: Transition, n: u32) {
        let mu = self.truth.mean(t).unwrap();
        let sd = self.sd[&t];
        let e = self
            .sums
            .entry(t)
            .or_insert((0, Reward::ZERO, Reward::ZERO));
        for _ in 0..n {
            let x = Reward::new(
                mu.dx + sd.dx * self.rng.normal(),
                mu.dy + sd.dy * self.rng.normal(),
                mu.dtheta + sd.dtheta * self.rng.normal(),
            );
            e.0 += 1;
            e.1 += x;
            e.2 += Reward::new(x.dx * x.dx, x.dy * x.dy, x.dtheta * x.dtheta);
        }
    }
    fn count(&self, t: Transition) -> u32 {
        self.sums.get(&t).map_or(0, |e| e.0)
    }
    /// The means, and the variance of each mean (sample variance floored, over n).
    fn table(&self) -> (Rewards, std::collections::HashMap<Transition, Reward>) {
        let mut r = Rewards::new(self.truth.model());
        let mut v = std::collections::HashMap::new();
        for (&t, &(n, s, s2)) in &self.sums {
            let n = f64::from(n);
            let mean = s * (1.0 / n);
            let var = |c: Component| {
                let m = mean.get(c);
                let raw = ((s2.get(c) - n * m * m) / (n - 1.0).max(1.0)).max(0.0);
                raw.max(FLOOR[c as usize] * FLOOR[c as usize]) / n
            };
            r.set(t, ArcStats::from_mean(mean, n as u64)).unwrap();
            v.insert(
                t,
                Reward::new(var(Component::X), var(Component::Y), var(Component::Theta)),
            );
        }
        (r, v)
    }
}

fn true_j(truth: &Rewards, c: &Circulation) -> Reward {
    c.iter()
        .map(|(t, u)| truth.mean(t).unwrap() * f64::from(u))
        .fold(Reward::ZERO, |a, b| a + b)
}

struct Outcome {
    regret: [f64; 3],
    broke: [bool; 3],
    extra: u32,
    rounds: u32,
}

fn run(truth: Rewards, req: &PlanRequest, seed: u64) -> Outcome {
    let m = truth.model();
    let g = Graph::complete(m);
    let oc = req.objective.component();
    let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let mut sd = std::collections::HashMap::new();
    for t in g.transitions() {
        sd.insert(
            t,
            Reward::new(
                0.05 + 0.2 * rng.unit(),
                0.05 + 0.2 * rng.unit(),
                0.5 + 2.0 * rng.unit(),
            ),
        );
    }
    let best = plan(&g, &truth, req).unwrap();
    let sign = if req.objective.maximise() { 1.0 } else { -1.0 };
    let judge = |c: &Circulation| {
        let j = true_j(&truth, c);
        (
            sign * (best.objective.get(oc) - j.get(oc)),
            !req.bounds.contain(j),
        )
    };
    let mut seen = Seen {
        truth: truth.clone(),
        sd,
        sums: Default::default(),
        rng: Rng(seed ^ 0x5eed),
    };
    for t in g.transitions() {
        seen.sample(t, K);
    }
    let (means, _) = seen.table();
    let after = plan(&g, &means, req).unwrap();
    // The even baseline continues from the same samples in its own copy.
    let mut even = Seen {
        truth: truth.clone(),
        sd: seen.sd.clone(),
        sums: seen.sums.clone(),
        rng: Rng(seed ^ 0xe0e0),
    };
    let mut chosen = after.clone();
    let (mut extra, mut rounds) = (0, 0);
    for _ in 0..ROUNDS {
        let (means, var) = seen.table();
        let variance = |t: Transition| var.get(&t).copied().unwrap_or(Reward::ZERO);
        chosen = plan(&g, &means, req).unwrap();
        let Some(c) = challenge(&g, &means, &variance, req, &chosen.circulation, Z).unwrap() else {
            break;
        };
        let floor = FLOOR[oc as usize];
        if c.gain <= (MARGIN * chosen.objective.get(oc).abs()).max(floor) {
            break;
        }
        let mut took = 0;
        for t in c.arcs {
            let n = K.min(CAP.saturating_sub(seen.count(t)));
            seen.sample(t, n);
            took += n;
        }
        if took == 0 {
            break;
        }
        extra += took;
        rounds += 1;
    }
    if rounds > 0 {
        let (means, _) = seen.table();
        chosen = plan(&g, &means, req).unwrap();
    }
    let arcs = g.transitions();
    for i in 0..extra as usize {
        even.sample(arcs[(i + seed as usize) % arcs.len()], 1);
    }
    let (even_means, _) = even.table();
    let spread = plan(&g, &even_means, req).unwrap();
    let (ra, ba) = judge(&after.circulation);
    let (rd, bd) = judge(&chosen.circulation);
    let (re, be) = judge(&spread.circulation);
    Outcome {
        regret: [ra, rd, re],
        broke: [ba, bd, be],
        extra,
        rounds,
    }
}

fn pct(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn report(name: &str, outcomes: &[Outcome], arcs: usize) {
    println!(
        "\n{name}: {} seeds, {arcs} arcs explored {K} times each",
        outcomes.len()
    );
    println!(
        "{:<22} {:>8} {:>8} {:>8} {:>8} {:>7} {:>8}",
        "gait chosen", "mean", "median", "p90", "max", "optimal", "broke"
    );
    let names = ["after exploring", "deciding samples", "same budget, even"];
    let mut means = [0.0; 3];
    for (i, n) in names.iter().enumerate() {
        let mut r: Vec<f64> = outcomes.iter().map(|o| o.regret[i]).collect();
        let mean = r.iter().sum::<f64>() / r.len() as f64;
        means[i] = mean;
        let optimal = r.iter().filter(|x| x.abs() < 1e-6).count();
        let broke = outcomes.iter().filter(|o| o.broke[i]).count();
        println!(
            "{:<22} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>7} {:>8}",
            format!("regret, {n}"),
            mean,
            pct(&mut r, 0.5),
            pct(&mut r, 0.9),
            pct(&mut r, 1.0),
            optimal,
            broke
        );
    }
    // Like for like: the seeds where no policy's gait breaks a bound in truth.
    let kept: Vec<&Outcome> = outcomes
        .iter()
        .filter(|o| !o.broke.iter().any(|b| *b))
        .collect();
    let kept_mean =
        |i: usize| kept.iter().map(|o| o.regret[i]).sum::<f64>() / kept.len().max(1) as f64;
    println!(
        "on the {} seeds where every policy's gait keeps its bounds in truth: mean regret {:.3}, \
         {:.3}, {:.3}",
        kept.len(),
        kept_mean(0),
        kept_mean(1),
        kept_mean(2)
    );
    let mut extra: Vec<f64> = outcomes.iter().map(|o| f64::from(o.extra)).collect();
    let decided = outcomes.iter().filter(|o| o.rounds > 0).count();
    println!(
        "extra samples (deciding, and the even baseline): median {:.0}, p90 {:.0}, max {:.0} \
         ({:.0} % of exploring's median); seeds that sampled: {decided}",
        pct(&mut extra, 0.5),
        pct(&mut extra, 0.9),
        pct(&mut extra, 1.0),
        100.0 * pct(&mut extra, 0.5) / (arcs as f64 * f64::from(K)),
    );
    // A ratio only means something when both regrets are positive (a gait that breaks a bound
    // in truth can make more than the optimum, so a mean can be negative).
    let ratio = |a: f64, b: f64| {
        if a >= 0.0 && b > 1e-9 {
            format!("{:.2}", a / b)
        } else {
            "n/a".into()
        }
    };
    println!(
        "mean regret, deciding / after exploring: {}; deciding / same budget even: {} (on the \
         seeds that keep their bounds: {}, {})",
        ratio(means[1], means[0]),
        ratio(means[1], means[2]),
        ratio(kept_mean(1), kept_mean(0)),
        ratio(kept_mean(1), kept_mean(2))
    );
}

fn main() {
    let quick = std::env::var_os("SOFTGAIT_BENCH_QUICK").is_some();
    let seeds: u64 = if quick { 10 } else { 100 };
    let paper = Rewards::from_csv_inferred(PAPER, 2).unwrap();
    for objective in [Objective::PlusX, Objective::MinusX] {
        let req = PlanRequest::paper(objective);
        let o: Vec<Outcome> = (1..=seeds).map(|s| run(paper.clone(), &req, s)).collect();
        report(
            &format!(
                "paper's table, {}, |J_y| <= 1, |J_theta| <= 5, l_max 15",
                objective.name()
            ),
            &o,
            56,
        );
    }
    for limbs in [3, 4] {
        let m = Model::sma(limbs).unwrap();
        let req = PlanRequest::paper(Objective::PlusX);
        let o: Vec<Outcome> = (1..=seeds / 2)
            .map(|s| run(learned_like(m, &mut Rng(s * 7919 + 1)), &req, s))
            .collect();
        report(
            &format!(
                "learned-like tables, {limbs} limbs, +x, |J_y| <= 1, |J_theta| <= 5, l_max 15"
            ),
            &o,
            m.transition_count(),
        );
    }
}
