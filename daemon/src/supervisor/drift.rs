//! Drift detection: has the surface changed under the robot?
//!
//! After each complete period of the running gait, the observed period reward (the sum of its
//! transitions' body-frame samples, the paper's J(L) as measured) is compared with what the
//! learned rewards predict for it, standardised per component, and fed to a two-sided CUSUM
//! (Page's test) on each component:
//!
//!   z = (observed - predicted) / sigma,  S+ = max(0, S+ + z - k),  S- = max(0, S- - z - k),
//!   drift when S+ > h or S- > h  (k slack, h threshold, in standard deviations, from the config).
//!
//! What is compared with what, and why (measured with `tests/drift_arl.rs` on the simulated
//! robot with the e2e camera noise; figures below):
//!
//! * The prediction is that of the estimates at the start of each period, not the plan-time
//!   J(L). The plan-time J(L) is a sum of means learned from few samples (one per arc after one
//!   exploration pass), and the planner chose the gait because that sum is large (the winner's
//!   curse): its error is a bias that is the same in every period, and a CUSUM adds a constant
//!   bias up until it fires, however small k is. That was the false alarms: a mean 1,692
//!   periods between them after one exploration pass, 299 with a limb stuck (few, small arcs).
//!   The estimates go on learning while the gait is walked, so the prediction sharpens.
//! * The reference the prediction comes from is a copy of the learner taken when the gait is
//!   adopted, which learns only the samples the learner accepted, and keeps an arc's old
//!   estimate once the learner restarted it. A restart is the learner's own verdict that the arc
//!   changed; following it would let a gait that uses an arc five times a period absorb a
//!   changed surface within one period, before the test has seen it twice.
//! * sigma^2 = sum over the walk of s_i^2 + sum over the arcs of (u_i s_i)^2 / n_i: the period's
//!   own noise plus the uncertainty of the means the prediction is made of (arc i used u_i times
//!   a period, s_i its sample standard deviation, n_i its effective sample count under
//!   forgetting). Few samples give a variance that is often far too small, so s_i is floored
//!   by learning.min_sigma, which should be at least one sample's noise. The first term is an
//!   upper bound: the end pose of a transition is the start pose of the next, so the camera
//!   noise of the inner poses cancels in the period sum (exactly for the heading, whose period
//!   sum is the change between the first and last pose; for x and y up to the turn between
//!   transitions, Var ~ s_p^2 (2 + sum 2 (1 - cos dtheta_j)) + s_theta^2 sum b_j^2 with b_j the
//!   body displacement of transition j), while slip of the body from transition to transition
//!   adds up. A per-arc variance cannot tell the two apart, so the bound is kept: it errs
//!   towards fewer false alarms. Measured, the standard deviation of z is 0.09 with the e2e
//!   camera noise alone (the floor 0.1 is three times one sample's noise there) and 0.5 with
//!   slip noise: the test is conservative, and a change of less than about one period sigma
//!   (10 % of x on the small arcs of a limb-stuck gait) goes unnoticed.
//! * One period alone never declares drift: |z| is capped at k + 0.6 h before it enters the
//!   sums, so it takes two strongly deviating periods in a row. A camera frame that arrives late
//!   at a period's boundary moves a transition's motion into the next period (z of -8 then +8);
//!   without the cap, 1 % late frames gave a false alarm every 1,577 periods.
//!
//! Simulated ARL0 (mean periods between false alarms, h = 5, k = 0.5), old -> new: explored
//! once 1,692 -> none in 100,000; explored 3 times none -> none; limb 2 stuck 299 -> none;
//! slip noise (0.05, 0.05, 0.5 deg per transition) 331 -> none; 1 % late frames 482 -> none.
//! Detection: the e2e's reversed x, a halved stride and 10 % less x in 2 periods (old: 1); on
//! the small arcs of the limb-stuck gait 10 % less x is under one sigma of a period and is not
//! found (the old test found it in 24 of 30 lives, helped by its own bias). Figures:
//! `cargo test --release -p softgait --test drift_arl -- --ignored --nocapture`.
//!
//! The decision and its evidence are returned as data so they can go to the log and the status.

use super::learning::{Learner, PeriodPrediction, Update};
use crate::config::Drift as DriftConfig;
use planner::gait::Gait;
use softgait_rt::events::Observation;

/// Reward component names, for evidence.
pub const COMPONENTS: [&str; 3] = ["x", "y", "theta"];

/// One period's test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeriodReport {
    /// Periods seen since the last reset.
    pub period: u32,
    pub observed: [f64; 3],
    /// What the learned rewards predicted for the period, J(L).
    pub planned: [f64; 3],
    /// Standardised residual per component.
    pub z: [f64; 3],
    pub s_pos: [f64; 3],
    pub s_neg: [f64; 3],
    /// Set when the detector decides the surface changed.
    pub drift: Option<DriftEvidence>,
}

/// Why the detector fired.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriftEvidence {
    /// 0 = x, 1 = y, 2 = theta.
    pub component: usize,
    /// +1: the robot gets more than planned in that component, -1 less.
    pub direction: i8,
    /// The CUSUM statistic that crossed the threshold.
    pub statistic: f64,
    pub threshold: f64,
    pub periods: u32,
    /// The last period's standardised residual in that component (not capped).
    pub z: f64,
}

impl std::fmt::Display for DriftEvidence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} reward {} than planned: CUSUM {:.2} > {:.2} after {} periods (last z {:.1})",
            COMPONENTS[self.component.min(2)],
            if self.direction > 0 {
                "higher"
            } else {
                "lower"
            },
            self.statistic,
            self.threshold,
            self.periods,
            self.z
        )
    }
}

/// Two-sided CUSUM on each reward component.
#[derive(Debug, Clone)]
pub struct DriftDetector {
    k: f64,
    h: f64,
    min_periods: u32,
    /// |z| is capped here before it enters the sums.
    clip: f64,
    s_pos: [f64; 3],
    s_neg: [f64; 3],
    periods: u32,
}

impl DriftDetector {
    pub fn new(cfg: &DriftConfig) -> DriftDetector {
        DriftDetector {
            k: cfg.slack_sigma,
            h: cfg.threshold_sigma,
            min_periods: cfg.min_periods,
            // One period adds at most 0.6 h to a sum: two are needed to pass h.
            clip: cfg.slack_sigma + 0.6 * cfg.threshold_sigma,
            s_pos: [0.0; 3],
            s_neg: [0.0; 3],
            periods: 0,
        }
    }

    /// The same test with |z| capped at `cap` instead (infinity: not at all), for experiments.
    pub fn with_cap(mut self, cap: f64) -> DriftDetector {
        self.clip = cap;
        self
    }

    /// Starts over (after a re-plan or re-exploration).
    pub fn reset(&mut self) {
        self.s_pos = [0.0; 3];
        self.s_neg = [0.0; 3];
        self.periods = 0;
    }

    /// Tests one complete period. `sigma` must be > 0 per component (floored by the caller);
    /// the reported z is not capped, the sums use it capped.
    pub fn observe_period(
        &mut self,
        observed: [f64; 3],
        planned: [f64; 3],
        sigma: [f64; 3],
    ) -> PeriodReport {
        self.periods += 1;
        let mut z = [0.0; 3];
        let mut drift: Option<DriftEvidence> = None;
        for c in 0..3 {
            z[c] = (observed[c] - planned[c]) / sigma[c].max(f64::MIN_POSITIVE);
            let zc = z[c].clamp(-self.clip, self.clip);
            self.s_pos[c] = (self.s_pos[c] + zc - self.k).max(0.0);
            self.s_neg[c] = (self.s_neg[c] - zc - self.k).max(0.0);
            if self.periods < self.min_periods {
                continue;
            }
            for (stat, direction) in [(self.s_pos[c], 1), (self.s_neg[c], -1)] {
                if stat > self.h && drift.is_none_or(|d| stat - self.h > d.statistic - d.threshold)
                {
                    drift = Some(DriftEvidence {
                        component: c,
                        direction,
                        statistic: stat,
                        threshold: self.h,
                        periods: self.periods,
                        z: z[c],
                    });
                }
            }
        }
        PeriodReport {
            period: self.periods,
            observed,
            planned,
            z,
            s_pos: self.s_pos,
            s_neg: self.s_neg,
            drift,
        }
    }
}

/// The drift test of one walked gait: the reference estimates, the period sums and the CUSUM.
/// Fed every transition with what the learner made of it.
#[derive(Debug, Clone)]
pub struct GaitDriftTest {
    generation: u64,
    gait: Gait,
    reference: Learner,
    /// Arcs (from * n + to) the learner restarted since adoption: the reference keeps them.
    restarted: Vec<bool>,
    n: usize,
    periods: PeriodAccumulator,
    prediction: Option<PeriodPrediction>,
    detector: DriftDetector,
}

impl GaitDriftTest {
    /// Starts the test of `gait` (generation `generation`) from the learner's estimates now.
    pub fn new(cfg: &DriftConfig, generation: u64, gait: Gait, learner: &Learner) -> Self {
        Self::with_detector(DriftDetector::new(cfg), generation, gait, learner)
    }

    /// The same with a given detector (e.g. [`DriftDetector::with_cap`]).
    pub fn with_detector(
        detector: DriftDetector,
        generation: u64,
        gait: Gait,
        learner: &Learner,
    ) -> Self {
        let n = learner.model().state_count();
        GaitDriftTest {
            generation,
            gait,
            reference: learner.clone(),
            restarted: vec![false; n * n],
            n,
            periods: PeriodAccumulator::default(),
            prediction: None,
            detector,
        }
    }

    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// The prediction for one period of the gait from the reference estimates now.
    pub fn prediction(&self) -> Option<PeriodPrediction> {
        self.reference.predict_period(&self.gait)
    }

    /// One transition and the learner's `update` from it; the period's test when it closes one.
    pub fn observe(&mut self, o: &Observation, update: &Update) -> Option<PeriodReport> {
        if o.generation != self.generation {
            return None;
        }
        if o.walk_pos == Some(0) {
            // Predicted before any of the period's own samples are learned.
            self.prediction = self.prediction();
        }
        let arc = usize::from(o.from) * self.n + usize::from(o.to);
        let sample = match *update {
            Update::Accepted { sample } => {
                if !self.restarted.get(arc).copied().unwrap_or(true) {
                    self.reference.add_sample(o);
                }
                Some(sample)
            }
            Update::Restarted { sample } => {
                if let Some(r) = self.restarted.get_mut(arc) {
                    *r = true;
                }
                Some(sample)
            }
            Update::Rejected { sample, .. } => Some(sample),
            // No step of this robot: the period has no reward to test, as with a missing pose.
            // Two arcs' sum, not the gait's: as uninformative for the period as a missing pose.
            Update::Implausible { .. } | Update::PassedThrough { .. } | Update::Skipped => None,
        };
        let observed = self.periods.push(self.generation, o, sample)?;
        let p = self.prediction.take()?;
        Some(self.detector.observe_period(observed, p.mean, p.sigma))
    }
}

/// Sums one gait period's observed rewards from the observation stream. A period counts only
/// if every one of its transitions, in walk order, had a sample (vision was fresh throughout).
#[derive(Debug, Clone, Default)]
pub struct PeriodAccumulator {
    generation: u64,
    next_pos: u16,
    sum: [f64; 3],
    ok: bool,
}

impl PeriodAccumulator {
    /// Adds a transition and its sample (None: no pose). Returns the period's total when `o`
    /// closes a complete period of generation `generation`.
    pub fn push(
        &mut self,
        generation: u64,
        o: &Observation,
        sample: Option<[f64; 3]>,
    ) -> Option<[f64; 3]> {
        let Some(pos) = o.walk_pos else {
            return None; // transit onto the walk: not part of any period
        };
        if o.generation != generation {
            return None;
        }
        if generation != self.generation || pos == 0 {
            self.generation = generation;
            self.next_pos = 0;
            self.sum = [0.0; 3];
            self.ok = pos == 0;
        }
        if pos != self.next_pos {
            self.ok = false;
        }
        self.next_pos = pos.wrapping_add(1);
        match sample {
            Some(s) => (0..3).for_each(|c| self.sum[c] += s[c]),
            None => self.ok = false,
        }
        if o.period_end {
            let done = self.ok.then_some(self.sum);
            self.ok = false;
            return done;
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> DriftConfig {
        DriftConfig {
            slack_sigma: 0.5,
            threshold_sigma: 5.0,
            min_periods: 3,
        }
    }

    /// Deterministic noise in [-1, 1].
    fn noise(i: u32) -> f64 {
        let x = (i.wrapping_mul(2_654_435_761) >> 8) as f64 / (1u32 << 24) as f64;
        2.0 * x - 1.0
    }

    #[test]
    fn no_alarm_on_the_planned_surface() {
        let mut d = DriftDetector::new(&cfg());
        for i in 0..500 {
            let obs = [
                4.0 + 0.8 * noise(i),
                0.3 * noise(i + 7),
                2.0 * noise(i + 13),
            ];
            let r = d.observe_period(obs, [4.0, 0.0, 0.0], [0.8, 0.3, 2.0]);
            assert!(r.drift.is_none(), "false alarm at period {i}: {r:?}");
        }
    }

    #[test]
    fn detects_a_drop_in_x_within_a_few_periods() {
        let mut d = DriftDetector::new(&cfg());
        for i in 0..20 {
            let r = d.observe_period([4.0 + 0.5 * noise(i), 0.0, 0.0], [4.0, 0.0, 0.0], [1.0; 3]);
            assert!(r.drift.is_none());
        }
        // The surface turns slippery: x per period halves (a 2 sigma drop).
        let mut fired = None;
        for i in 0..20 {
            let r = d.observe_period([2.0 + 0.5 * noise(i), 0.0, 0.0], [4.0, 0.0, 0.0], [1.0; 3]);
            if let Some(e) = r.drift {
                fired = Some((i, e));
                break;
            }
        }
        let (after, e) = fired.expect("drift detected");
        assert!(after <= 5, "took {after} periods");
        assert_eq!((e.component, e.direction), (0, -1));
        assert!(e.statistic > e.threshold);
        assert!(e.to_string().contains("x reward lower than planned"));
    }

    #[test]
    fn min_periods_holds_the_alarm_back() {
        let mut d = DriftDetector::new(&cfg());
        let r1 = d.observe_period([100.0, 0.0, 0.0], [0.0; 3], [1.0; 3]);
        let r2 = d.observe_period([100.0, 0.0, 0.0], [0.0; 3], [1.0; 3]);
        let r3 = d.observe_period([100.0, 0.0, 0.0], [0.0; 3], [1.0; 3]);
        assert!(r1.drift.is_none() && r2.drift.is_none());
        assert!(r3.drift.is_some());
        d.reset();
        assert!(
            d.observe_period([100.0, 0.0, 0.0], [0.0; 3], [1.0; 3])
                .drift
                .is_none()
        );
    }

    #[test]
    fn one_odd_period_cannot_declare_drift_but_two_in_a_row_do() {
        let mut d = DriftDetector::new(&cfg());
        for _ in 0..5 {
            assert!(
                d.observe_period([0.0; 3], [0.0; 3], [1.0; 3])
                    .drift
                    .is_none()
            );
        }
        // A single period 50 sigma off (a late frame, a bump) adds only k + 0.6 h - k = 3.
        let r = d.observe_period([50.0, 0.0, 0.0], [0.0; 3], [1.0; 3]);
        assert!(r.drift.is_none(), "{r:?}");
        assert_eq!(r.z[0], 50.0, "the reported z is not capped");
        assert!((r.s_pos[0] - 3.0).abs() < 1e-12);
        for _ in 0..10 {
            assert!(
                d.observe_period([0.0; 3], [0.0; 3], [1.0; 3])
                    .drift
                    .is_none()
            );
        }
        // Two in a row: drift at the second.
        assert!(
            d.observe_period([50.0, 0.0, 0.0], [0.0; 3], [1.0; 3])
                .drift
                .is_none()
        );
        let e = d
            .observe_period([50.0, 0.0, 0.0], [0.0; 3], [1.0; 3])
            .drift
            .expect("two periods far off");
        assert_eq!((e.component, e.direction), (0, 1));
    }

    fn pose(x: f64) -> crate::pose::Pose {
        crate::pose::Pose {
            capture_ns: 0,
            publish_ns: 0,
            sequence: 0,
            x,
            y: 0.0,
            theta: 0.0,
            quality: 1.0,
            flags: crate::pose::flags::VALID,
            source_id: 0,
            reserved: 0,
        }
    }

    /// Transition `pos` of the gait 000 -> 100 -> 000, moving `dx` forward.
    fn step(pos: u16, dx: f64) -> Observation {
        let (from, to) = if pos == 0 { (0, 4) } else { (4, 0) };
        Observation {
            start: Some(pose(0.0)),
            end: Some(pose(dx)),
            from,
            to,
            ..ob(1, pos, pos == 1)
        }
    }

    #[test]
    fn the_reference_learns_on_but_keeps_an_arc_the_learner_restarted() {
        use crate::config::Learning;
        use planner::graph::Graph;
        use planner::model::Model;
        let model = Model::sma(3).unwrap();
        let lcfg = Learning {
            forgetting: 0.9,
            outlier_sigma: 4.0,
            min_samples: 5,
            min_sigma: [0.1, 0.1, 1.0],
            explore_repetitions: 1,
            prior: None,
            max_step: None,
            max_switch_spread_ms: 200,
            risk_z: 0.0,
            risk_kappa: 0.0,
            ..Default::default()
        };
        let mut learner = Learner::new(model, &lcfg);
        // One sample per arc, 0.1 off for 000 -> 100 (as after one exploration pass).
        learner.observe(&step(0, 1.1));
        learner.observe(&step(1, -0.5));
        let walk = [0, 4, 0].map(|s| model.state(s).unwrap()).to_vec();
        let gait = Gait::from_walk(walk, &Graph::complete(model)).unwrap();
        let mut t = GaitDriftTest::new(&cfg(), 1, gait, &learner);
        assert!((t.prediction().unwrap().mean[0] - 0.6).abs() < 1e-9);
        let period = |t: &mut GaitDriftTest, learner: &mut Learner, a: f64| {
            let mut report = None;
            for (pos, dx) in [(0, a), (1, -0.5)] {
                let o = step(pos, dx);
                let u = learner.observe(&o);
                report = t.observe(&o, &u);
            }
            report.expect("a complete period")
        };
        // The true 000 -> 100 is 1.0: the prediction learns it, no alarm.
        for _ in 0..200 {
            let r = period(&mut t, &mut learner, 1.0);
            assert!(r.drift.is_none(), "{r:?}");
        }
        assert!((t.prediction().unwrap().mean[0] - 0.5).abs() < 1e-6);
        // The surface changes: 000 -> 100 gives 3.0. The learner rejects, then restarts from
        // the new samples; the reference keeps the old estimate, so the test goes on seeing it.
        let mut fired = None;
        for i in 1..=6 {
            if let Some(e) = period(&mut t, &mut learner, 3.0).drift {
                fired = Some((i, e));
                break;
            }
        }
        let (after, e) = fired.expect("drift declared");
        assert_eq!((after, e.component, e.direction), (2, 0, 1));
        for _ in 0..5 {
            period(&mut t, &mut learner, 3.0);
        }
        assert!((learner.get(0, 4).unwrap().mean[0] - 3.0).abs() < 1e-9);
        assert!((t.prediction().unwrap().mean[0] - 0.5).abs() < 1e-6);
    }

    fn ob(generation: u64, pos: u16, end: bool) -> Observation {
        Observation {
            generation,
            walk_pos: Some(pos),
            period_end: end,
            from: 0,
            to: 1,
            started_ns: 0,
            matched_ns: 0,
            ended_ns: 0,
            start: None,
            end: None,
            passage: Default::default(),
        }
    }

    #[test]
    fn periods_count_only_when_complete() {
        let mut a = PeriodAccumulator::default();
        let s = Some([1.0, 0.5, -1.0]);
        // Joining mid-period: the first partial period does not count.
        assert_eq!(a.push(1, &ob(1, 1, false), s), None);
        assert_eq!(a.push(1, &ob(1, 2, true), s), None);
        // A full period of three.
        assert_eq!(a.push(1, &ob(1, 0, false), s), None);
        assert_eq!(a.push(1, &ob(1, 1, false), s), None);
        assert_eq!(a.push(1, &ob(1, 2, true), s), Some([3.0, 1.5, -3.0]));
        // One missing pose spoils the period.
        a.push(1, &ob(1, 0, false), s);
        a.push(1, &ob(1, 1, false), None);
        assert_eq!(a.push(1, &ob(1, 2, true), s), None);
        // Another generation's observations are ignored.
        assert_eq!(a.push(2, &ob(1, 0, true), s), None);
    }
}
