//! The drift test's false-alarm rate and detection delay, measured on a simulated robot.
//!
//! The daemon's own learning ([`Learner`]), planner (the real ILP) and drift detector, fed by a
//! simulated body on the paper's reward table and a simulated camera with the e2e tests' noise
//! (0.02 length units and 0.2 degrees per pose, independent per frame; the end pose of one
//! transition is the start pose of the next, as in the executor). Each life explores (or loads
//! a learned table), plans +x, and walks the gait on an unchanged surface; ARL0 is the mean
//! number of periods between false alarms (walked periods / alarms). Detection: after a few
//! periods the surface changes (the e2e's slippery table, x reversed; half the stride; 10 %
//! less x) and the periods to the alarm are counted.
//!
//! "old" is the detector as it was: the plan-time J(L) as the reference and the sum of the
//! arcs' floored variances as the period's variance. "new" is the daemon's: the prediction of
//! the estimates at each period's start ([`GaitDriftTest`], as the supervisor runs it).
//!
//! `cargo test -p softgait --test drift_arl` asserts; the figures (many more periods, release
//! build): `cargo test --release -p softgait --test drift_arl -- --ignored --nocapture`.

mod support;
use planner::gait::Gait;
use planner::graph::Graph;
use planner::model::Model;
use planner::optimize::{Bound, Objective, PlanRequest, plan};
use softgait::config::{Drift as DriftConfig, Learning as LearningConfig};
use softgait::pose::{Pose, flags};
use softgait::supervisor::drift::{DriftDetector, GaitDriftTest};
use softgait::supervisor::learning::{Learner, body_frame_reward, exploration_gait};
use softgait_rt::events::Observation;
use support::paper_truth;

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn uniform(&mut self) -> f64 {
        ((self.next() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

#[derive(Clone, Copy)]
struct Noise {
    xy: f64,
    theta_deg: f64,
    slip: [f64; 3],
}

struct Sim {
    truth: Vec<[f64; 3]>,
    world: [f64; 3],
    seen: Option<Pose>,
    rng: Rng,
    noise: Noise,
    /// Probability that a transition's end pose is a frame from before the body moved (a camera
    /// lagging behind, as in a stalled VM): its sample misses the motion, the next has it twice.
    late: f64,
    t: u64,
}

impl Sim {
    fn camera(&mut self) -> Pose {
        let n = self.noise;
        Pose {
            capture_ns: self.t,
            publish_ns: self.t,
            sequence: 0,
            x: self.world[0] + n.xy * self.rng.normal(),
            y: self.world[1] + n.xy * self.rng.normal(),
            theta: self.world[2] + (n.theta_deg * self.rng.normal()).to_radians(),
            quality: 1.0,
            flags: flags::VALID | flags::SIMULATED,
            source_id: 0,
            reserved: 0,
        }
    }
    fn transition(
        &mut self,
        from: usize,
        to: usize,
        walk_pos: Option<u16>,
        end: bool,
    ) -> Observation {
        if self.seen.is_none() {
            self.seen = Some(self.camera());
        }
        let mut r = self.truth[from * 8 + to];
        for (r, slip) in r.iter_mut().zip(self.noise.slip) {
            *r += slip * self.rng.normal();
        }
        let before = self.world;
        let (s, c) = self.world[2].sin_cos();
        self.world[0] += c * r[0] - s * r[1];
        self.world[1] += s * r[0] + c * r[1];
        self.world[2] += r[2].to_radians();
        self.t += 500_000_000;
        let end_pose = if self.rng.uniform() < self.late {
            let now = self.world;
            self.world = before;
            let p = self.camera();
            self.world = now;
            p
        } else {
            self.camera()
        };
        let o = Observation {
            generation: 1,
            walk_pos,
            period_end: end,
            from: from as u16,
            to: to as u16,
            started_ns: self.t - 500_000_000,
            matched_ns: self.t - 100_000_000,
            ended_ns: self.t,
            start: self.seen,
            end: Some(end_pose),
            passage: Default::default(),
        };
        self.seen = Some(end_pose);
        o
    }
}

fn learning(reps: u32) -> LearningConfig {
    LearningConfig {
        forgetting: 0.9,
        outlier_sigma: 4.0,
        min_samples: 5,
        min_sigma: [0.1, 0.1, 1.0],
        explore_repetitions: reps,
        prior: None,
        max_step: None,
        max_switch_spread_ms: 200,
        risk_z: 0.0,
        risk_kappa: 0.0,
        ..Default::default()
    }
}

/// The config's defaults (examples/paper-robot.toml), threshold h.
fn drift_config(h: f64) -> DriftConfig {
    DriftConfig {
        slack_sigma: 0.5,
        threshold_sigma: h,
        min_periods: 3,
    }
}

/// The default threshold.
const H: f64 = 5.0;

fn request(graph: &Graph, start: usize) -> PlanRequest {
    let mut r = PlanRequest::new(Objective::PlusX, 15);
    r.bounds.y = Bound::symmetric(1.0);
    r.bounds.theta = Bound::symmetric(5.0);
    r.start = graph
        .model()
        .state(start)
        .ok()
        .filter(|s| graph.contains_state(*s));
    r
}

/// The old detector's period sigma: sqrt of the sum of the arcs' floored variances.
fn old_sigma(l: &Learner, gait: &Gait, floor: [f64; 3]) -> [f64; 3] {
    let mut var = [0.0; 3];
    for t in gait.transitions() {
        let v = l
            .get(t.from.index(), t.to.index())
            .map_or([0.0; 3], |e| e.variance());
        for c in 0..3 {
            var[c] += v[c].max(floor[c] * floor[c]);
        }
    }
    var.map(f64::sqrt)
}

#[derive(Clone, Copy)]
enum Start {
    /// Explore every arc this many times.
    Explore(u32),
    /// A learned table of the true rewards (the e2e surface test's state directory: 5 samples,
    /// variance 0.0004 / 0.04).
    Exact,
}

#[derive(Clone, Copy)]
struct Scenario {
    name: &'static str,
    start: Start,
    /// Limb 2 stuck relaxed after learning: the gait on the 4 remaining states.
    stuck_limb2: bool,
    noise: Noise,
    late: f64,
}

const CAMERA: Noise = Noise {
    xy: 0.02,
    theta_deg: 0.2,
    slip: [0.0; 3],
};

fn scenarios() -> Vec<Scenario> {
    let base = Scenario {
        name: "",
        start: Start::Explore(1),
        stuck_limb2: false,
        noise: CAMERA,
        late: 0.0,
    };
    vec![
        Scenario {
            name: "explored 1x (e2e walk)",
            ..base
        },
        Scenario {
            name: "explored 3x (default)",
            start: Start::Explore(3),
            ..base
        },
        Scenario {
            name: "exact table (e2e surface)",
            start: Start::Exact,
            ..base
        },
        Scenario {
            name: "explored 1x, limb 2 stuck",
            stuck_limb2: true,
            ..base
        },
        Scenario {
            name: "explored 3x, slip 0.05/0.05/0.5",
            start: Start::Explore(3),
            noise: Noise {
                slip: [0.05, 0.05, 0.5],
                ..CAMERA
            },
            ..base
        },
        Scenario {
            name: "explored 1x, 1% late frames",
            late: 0.01,
            ..base
        },
        Scenario {
            name: "exact table, 1% late frames",
            start: Start::Exact,
            late: 0.01,
            ..base
        },
        Scenario {
            name: "explored 3x, 1% late frames",
            start: Start::Explore(3),
            late: 0.01,
            ..base
        },
    ]
}

/// A surface change: the true reward table becomes `f(table)`.
#[derive(Clone, Copy)]
struct Change {
    name: &'static str,
    f: fn([f64; 3]) -> [f64; 3],
}

fn changes() -> Vec<Change> {
    vec![
        Change {
            name: "x reversed (e2e slippery)",
            f: |r| [-r[0], r[1], r[2]],
        },
        Change {
            name: "half stride",
            f: |r| [0.5 * r[0], 0.5 * r[1], r[2]],
        },
        Change {
            name: "10% less x",
            f: |r| [0.9 * r[0], r[1], r[2]],
        },
    ]
}

/// Both detectors on one walk.
struct Detectors {
    /// The old test: no cap on |z|.
    old: DriftDetector,
    new: GaitDriftTest,
    /// The new test without the cap on |z| (for the figures).
    uncapped: GaitDriftTest,
    planned: [f64; 3],
    old_sigma: [f64; 3],
}

/// A life: learn, plan, and return the learner, gait and simulator ready to walk.
fn life(sc: &Scenario, seed: u64, h: f64) -> (Learner, Gait, Sim, Detectors) {
    let model = Model::sma(3).unwrap();
    let full = Graph::complete(model);
    let reps = match sc.start {
        Start::Explore(k) => k,
        Start::Exact => 1,
    };
    let lc = learning(reps);
    let mut sim = Sim {
        truth: paper_truth(),
        world: [0.0; 3],
        seen: None,
        rng: Rng(0x9E37_79B9_7F4A_7C15 ^ seed.wrapping_mul(0x2545_F491_4F6C_DD1D)),
        noise: sc.noise,
        late: sc.late,
        t: 1,
    };
    let mut l = Learner::new(model, &lc);
    let mut at = 0;
    match sc.start {
        Start::Explore(k) => {
            let ex = exploration_gait(&full, k, Some(0)).unwrap();
            for t in ex.transitions() {
                let o = sim.transition(t.from.index(), t.to.index(), None, false);
                l.observe(&o);
            }
            at = ex.walk().last().unwrap().index();
        }
        Start::Exact => {
            let dir = std::env::temp_dir()
                .join(format!("softgait-drift-arl-{}-{seed}", std::process::id()));
            std::fs::create_dir_all(&dir).unwrap();
            let mut text = String::from(
                "from,to,dx,dy,dtheta,count,var_dx,var_dy,var_dtheta,weight,seconds\n",
            );
            for a in 0..8 {
                for b in (0..8).filter(|&b| b != a) {
                    let r = sim.truth[a * 8 + b];
                    text += &format!(
                        "{a:03b},{b:03b},{},{},{},5,0.0004,0.0004,0.04,5,0.4\n",
                        r[0], r[1], r[2]
                    );
                }
            }
            std::fs::write(dir.join(softgait::supervisor::learning::LEARNED_FILE), text).unwrap();
            assert!(l.load(&dir).unwrap());
            std::fs::remove_dir_all(&dir).ok();
        }
    }
    let graph = if sc.stuck_limb2 {
        at &= !0b010;
        Graph::complete(model).with_stuck_limb(model.stuck_limb(2, 0).unwrap())
    } else {
        full
    };
    let p = plan(&graph, &l.rewards(), &request(&graph, at)).unwrap();
    // Onto the walk (transit not counted, as in the executor).
    let walk0 = p.gait.walk()[0].index();
    if walk0 != at {
        let o = sim.transition(at, walk0, None, false);
        l.observe(&o);
    }
    let dc = drift_config(h);
    let d = Detectors {
        old: DriftDetector::new(&dc).with_cap(f64::INFINITY),
        new: GaitDriftTest::new(&dc, 1, p.gait.clone(), &l),
        uncapped: GaitDriftTest::with_detector(
            DriftDetector::new(&dc).with_cap(f64::INFINITY),
            1,
            p.gait.clone(),
            &l,
        ),
        planned: [p.objective.dx, p.objective.dy, p.objective.dtheta],
        old_sigma: old_sigma(&l, &p.gait, lc.min_sigma),
    };
    (l, p.gait, sim, d)
}

/// Walks one period as the supervisor does (the prediction is taken before the period's first
/// sample is learned) and returns whether (old, new) fired.
fn period(l: &mut Learner, gait: &Gait, sim: &mut Sim, d: &mut Detectors) -> [bool; 3] {
    period_z(l, gait, sim, d).0
}

/// [`period`], and the (old, new) detectors' z of each component.
fn period_z(
    l: &mut Learner,
    gait: &Gait,
    sim: &mut Sim,
    d: &mut Detectors,
) -> ([bool; 3], [[f64; 3]; 2]) {
    let mut new = None;
    let mut uncapped = None;
    let walk: Vec<usize> = gait.walk().iter().map(|s| s.index()).collect();
    let n = walk.len() - 1;
    let mut observed = [0.0; 3];
    for i in 0..n {
        let o = sim.transition(walk[i], walk[i + 1], Some(i as u16), i + 1 == n);
        let x = body_frame_reward(o.start.as_ref().unwrap(), o.end.as_ref().unwrap());
        (0..3).for_each(|c| observed[c] += x[c]);
        let update = l.observe(&o);
        if let Some(r) = d.new.observe(&o, &update) {
            new = Some(r);
        }
        if let Some(r) = d.uncapped.observe(&o, &update) {
            uncapped = Some(r);
        }
    }
    let old = d.old.observe_period(observed, d.planned, d.old_sigma);
    let new = new.expect("every period is complete");
    assert!((0..3).all(|c| (new.observed[c] - observed[c]).abs() < 1e-9));
    let uncapped = uncapped.expect("every period is complete");
    (
        [
            old.drift.is_some(),
            new.drift.is_some(),
            uncapped.drift.is_some(),
        ],
        [old.z, new.z],
    )
}

#[derive(Debug, Default, Clone, Copy)]
struct FalseAlarms {
    walked: [u64; 3],
    alarms: [u64; 3],
    /// Sums of z and z^2 per component over the periods each of old and new walked.
    z: [[f64; 3]; 2],
    z2: [[f64; 3]; 2],
}

impl FalseAlarms {
    /// Mean periods between false alarms (walked periods / alarms; a lower bound when none).
    fn arl0(&self, k: usize) -> f64 {
        self.walked[k] as f64 / self.alarms[k].max(1) as f64
    }
    /// Mean and standard deviation of z of component `c` (0 old, 1 new detector).
    fn z_stats(&self, k: usize, c: usize) -> (f64, f64) {
        let n = self.walked[k] as f64;
        let m = self.z[k][c] / n;
        (m, (self.z2[k][c] / n - m * m).max(0.0).sqrt())
    }

    fn show(&self, k: usize) -> String {
        if self.alarms[k] == 0 {
            format!("> {:>7}", self.walked[k])
        } else {
            format!("{:>9.0}", self.arl0(k))
        }
    }
}

/// Walks `lives` lives of `periods` periods on the unchanged surface. Each detector counts the
/// periods up to its first alarm (after which the daemon would forget and re-explore).
fn false_alarms(sc: &Scenario, lives: u64, periods: u32, h: f64) -> FalseAlarms {
    let mut fa = FalseAlarms::default();
    for seed in 0..lives {
        let (mut l, gait, mut sim, mut d) = life(sc, seed + 1, h);
        let mut done = [false; 3];
        for _ in 0..periods {
            let (fired, z) = period_z(&mut l, &gait, &mut sim, &mut d);
            for (k, fired) in fired.into_iter().enumerate() {
                if !done[k] {
                    if k < 2 {
                        for (c, z) in z[k].iter().enumerate() {
                            fa.z[k][c] += z;
                            fa.z2[k][c] += z * z;
                        }
                    }
                    fa.walked[k] += 1;
                    if fired {
                        fa.alarms[k] += 1;
                        done[k] = true;
                    }
                }
            }
            if done == [true; 3] {
                break;
            }
        }
    }
    fa
}

/// Periods from a surface change to each detector's alarm (None: not within `max` periods),
/// over `lives` lives that walked `before` periods on the old surface first. Lives in which a
/// detector fired before the change do not count for it.
fn delays(sc: &Scenario, ch: &Change, lives: u64, before: u32, max: u32) -> [Vec<Option<u32>>; 3] {
    let mut out = [Vec::new(), Vec::new(), Vec::new()];
    for seed in 0..lives {
        let (mut l, gait, mut sim, mut d) = life(sc, 1000 + seed, H);
        let mut early = [false; 3];
        for _ in 0..before {
            let fired = period(&mut l, &gait, &mut sim, &mut d);
            (0..3).for_each(|k| early[k] |= fired[k]);
        }
        sim.truth = sim.truth.iter().map(|r| (ch.f)(*r)).collect();
        let mut at = [None; 3];
        for p in 1..=max {
            let fired = period(&mut l, &gait, &mut sim, &mut d);
            for (k, fired) in fired.into_iter().enumerate() {
                if fired && at[k].is_none() {
                    at[k] = Some(p);
                }
            }
        }
        for k in 0..3 {
            if !early[k] {
                out[k].push(at[k]);
            }
        }
    }
    out
}

fn summary(d: &[Option<u32>]) -> String {
    let hit: Vec<u32> = d.iter().flatten().copied().collect();
    if hit.is_empty() {
        return format!("missed {}/{}", d.len(), d.len());
    }
    let mean = f64::from(hit.iter().sum::<u32>()) / hit.len() as f64;
    let missed = d.len() - hit.len();
    format!(
        "mean {mean:.1} max {}{}",
        hit.iter().max().unwrap(),
        if missed > 0 {
            format!(" missed {missed}/{}", d.len())
        } else {
            String::new()
        }
    )
}

/// A long walk on an unchanged surface raises no alarm at the default threshold, and the e2e
/// surface change and a halved stride are detected within 3 periods, in every scenario.
#[test]
fn no_false_alarm_on_an_unchanged_surface_and_real_changes_detected_at_once() {
    for sc in scenarios() {
        let fa = false_alarms(&sc, 6, 400, H);
        assert_eq!(
            fa.alarms[1], 0,
            "{}: {} false alarms in {} periods",
            sc.name, fa.alarms[1], fa.walked[1]
        );
        for ch in &changes()[..2] {
            let [_, new, _] = delays(&sc, ch, 3, 5, 10);
            assert!(
                new.iter().all(|d| d.is_some_and(|p| p <= 3)),
                "{} / {}: {new:?}",
                sc.name,
                ch.name
            );
        }
    }
}

/// The old detector (plan-time reference) fires on an unchanged surface within a few thousand
/// periods when the table was learned from one exploration pass: the test above would fail on it.
#[test]
fn the_old_detector_raised_false_alarms() {
    let fa = false_alarms(&scenarios()[0], 20, 400, H);
    assert!(fa.alarms[0] > 0, "{fa:?}");
    assert_eq!(fa.alarms[1], 0, "{fa:?}");
}

/// The figures: ARL0 and detection delays, old vs new, for every scenario.
#[test]
#[ignore]
fn figures() {
    println!("drift test at h = 5, k = 0.5 (periods); ARL0 = mean periods between false alarms");
    println!(
        "{:<34} {:>10} {:>10} {:>11}   z of x, y, theta (mean/sd): old | new",
        "scenario", "old ARL0", "new ARL0", "new, no cap"
    );
    for sc in scenarios() {
        let fa = false_alarms(&sc, 100, 1000, H);
        let z = |k: usize| {
            (0..3)
                .map(|c| {
                    let (m, s) = fa.z_stats(k, c);
                    format!("{m:+.2}/{s:.2}")
                })
                .collect::<Vec<_>>()
                .join(" ")
        };
        println!(
            "{:<34} {:>10} {:>10} {:>11}   {} | {}",
            sc.name,
            fa.show(0),
            fa.show(1),
            fa.show(2),
            z(0),
            z(1)
        );
    }
    println!("the margin: ARL0 at lower thresholds h");
    for sc in [scenarios()[0], scenarios()[4]] {
        println!(
            "{:<40} {:>10} {:>10} {:>11}",
            sc.name, "old", "new", "new, no cap"
        );
        for h in [2.0, 3.0, 4.0, 5.0] {
            let fa = false_alarms(&sc, 100, 1000, h);
            println!(
                "  h = {h:<34} {:>10} {:>10} {:>11}",
                fa.show(0),
                fa.show(1),
                fa.show(2)
            );
        }
    }
    println!("detection delay after the change (periods), 30 lives, 5 periods before");
    for sc in scenarios() {
        for ch in changes() {
            let [old, new, _] = delays(&sc, &ch, 30, 5, 30);
            println!(
                "{:<34} {:<26} old {:<24} new {}",
                sc.name,
                ch.name,
                summary(&old),
                summary(&new)
            );
        }
    }
}
