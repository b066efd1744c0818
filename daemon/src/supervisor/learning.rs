//! Online learning of the transition rewards R_i = [dx, dy, dtheta] (the paper's step 3).
//!
//! Each completed transition with poses at both ends gives one sample: the body-frame
//! displacement (the world delta rotated by the heading at the start, an SE(2) composition
//! start^-1 * end) and the heading change in degrees wrapped to (-180, 180]. Each arc keeps an
//! exponentially forgetting mean and variance (factor lambda per new sample), so the estimate
//! follows a surface that changes; samples beyond k sigma are rejected once the arc has enough
//! samples (a slipped marker, a bumped robot), unless they keep coming (then the surface changed
//! and the arc restarts from the new samples).
//!
//! With no prior, the robot explores first: a closed walk that uses every allowed arc k times
//! (the graph of allowed transitions is complete on its states, hence Eulerian); arcs a lap
//! left short of k samples are then walked by the shortest closed walk covering only them
//! ([`covering_gait`]). Learned rewards persist in the state directory with atomic writes and are
//! reloaded at start.

use crate::config::{Learning as LearningConfig, MAX_STEP_LIMIT, state_string};
use crate::pose::Pose;
use nalgebra::{Isometry2, Vector2};
use planner::gait::{Circulation, Gait};
use planner::graph::{Graph, Transition};
use planner::model::Model;
use planner::rewards::csv::{self as table, ArcReader, ArcRow, Columns, CsvError};
use planner::rewards::{ArcStats, Reward, Rewards, TransitionTimes};
use planner::text::ReadError;
use softgait_rt::events::{Observation, Passage};
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// Name of the learned-state file in the state directory (the planner's CSV codec, with the
/// learner's columns: [`Columns::Learner`]).
pub const LEARNED_FILE: &str = "learned-rewards.csv";
/// Largest learned-state file read or written: the planner's bound on any table (a 256-state
/// robot's full table is about 10 MB); a bigger file is not ours.
pub const MAX_LEARNED_FILE_BYTES: u64 = table::MAX_CSV_BYTES;
// The daemon's other CSV reads (the prior, `softgait plan`) use config's bound: the same.
const _: () = assert!(crate::config::MAX_CSV_BYTES == table::MAX_CSV_BYTES);
/// Heading change wrapped to (-180, 180] degrees.
pub fn wrap_degrees(d: f64) -> f64 {
    let r = d.rem_euclid(360.0);
    if r > 180.0 { r - 360.0 } else { r }
}

/// The reward of moving from pose `a` to pose `b`: displacement in a's body frame, and the
/// heading change in degrees (poses carry theta in radians).
pub fn body_frame_reward(a: &Pose, b: &Pose) -> [f64; 3] {
    let ia = Isometry2::new(Vector2::new(a.x, a.y), a.theta);
    let ib = Isometry2::new(Vector2::new(b.x, b.y), b.theta);
    let d = ia.inverse() * ib;
    [
        d.translation.vector.x,
        d.translation.vector.y,
        wrap_degrees((b.theta - a.theta).to_degrees()),
    ]
}

/// What is learned about one arc.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArcEstimate {
    /// Effective number of samples, sum of lambda^age.
    pub weight: f64,
    /// Sum of the squared weights, sum of lambda^(2 age): the mean's variance is
    /// sigma^2 * weight2 / weight^2 (sigma^2 / n without forgetting).
    weight2: f64,
    pub mean: [f64; 3],
    /// Weighted sum of squared deviations.
    m2: [f64; 3],
    /// Samples accepted.
    pub count: u64,
    pub rejected: u64,
    consecutive_rejected: u32,
    /// Mean duration of the transition (start to feedback match), seconds.
    pub seconds: f64,
    /// Seeded from a prior table, not yet confirmed by a sample of this robot.
    pub prior_only: bool,
}

impl ArcEstimate {
    fn new(sample: [f64; 3], seconds: f64) -> ArcEstimate {
        ArcEstimate {
            weight: 1.0,
            weight2: 1.0,
            mean: sample,
            m2: [0.0; 3],
            count: 1,
            rejected: 0,
            consecutive_rejected: 0,
            seconds,
            prior_only: false,
        }
    }

    /// Per-component variance (0 until two samples).
    pub fn variance(&self) -> [f64; 3] {
        if self.weight <= 1.0 {
            return [0.0; 3];
        }
        let d = self.weight - 1.0;
        // Rounding can leave m2 a hair below zero; a variance never is.
        [self.m2[0] / d, self.m2[1] / d, self.m2[2] / d].map(|v| v.max(0.0))
    }

    /// How much the mean itself is uncertain, relative to one sample: weight2 / weight^2, the
    /// inverse of the effective sample count (1 for a single sample or a prior).
    pub fn mean_variance_factor(&self) -> f64 {
        (self.weight2 / (self.weight * self.weight)).clamp(0.0, 1.0)
    }

    /// Adds a sample with forgetting: old weight times lambda, plus one.
    #[allow(clippy::needless_range_loop)] // three parallel arrays, one index
    fn add(&mut self, x: [f64; 3], seconds: f64, lambda: f64) {
        self.weight = lambda * self.weight + 1.0;
        self.weight2 = lambda * lambda * self.weight2 + 1.0;
        for c in 0..3 {
            let delta = x[c] - self.mean[c];
            self.mean[c] += delta / self.weight;
            self.m2[c] = lambda * self.m2[c] + delta * (x[c] - self.mean[c]);
        }
        self.seconds += (seconds - self.seconds) / self.weight;
        self.count += 1;
        self.consecutive_rejected = 0;
    }
}

/// The learned rewards' prediction of one gait period's reward, for the drift test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeriodPrediction {
    /// J(L): the sum of the walk's arc means [dx, dy, dtheta].
    pub mean: [f64; 3],
    /// Standard deviation of an observed period about `mean`, per component.
    pub sigma: [f64; 3],
}

/// The outcome of one observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Update {
    /// The sample updated the arc's estimate.
    Accepted { sample: [f64; 3] },
    /// The sample was more than k sigma off and ignored.
    Rejected { sample: [f64; 3], sigmas: f64 },
    /// So many samples in a row were off that the arc restarted from the newest.
    Restarted { sample: [f64; 3] },
    /// The sample is more than one transition can do (beyond [`Learner::max_step`]): a pose
    /// from somewhere else (a second publisher, a re-anchored outlier). Never learned, and it
    /// does not count towards restarting the arc.
    Implausible { sample: [f64; 3], component: usize },
    /// The limbs switched further apart than `learning.max_switch_spread_ms`: the robot passed
    /// through another state (the observation's `passage.via`, the one held longest), so the
    /// sample is the sum of two arcs. Not learned, and not counted towards restarting the arc.
    PassedThrough { sample: [f64; 3] },
    /// No sample: a pose was missing (vision stale) or the arc is not a transition.
    Skipped,
}

#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    /// Too many rejected copies of a learned file are kept already (none is deleted).
    #[error("{path}: 10,000 rejected copies already kept beside it: clean up the state directory")]
    TooManyRejected { path: String },
    #[error("{path}: {source}")]
    File {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// The learned table could not be read (too large, not UTF-8, an I/O error).
    #[error("{path}: {source}")]
    Read {
        path: String,
        #[source]
        source: ReadError,
    },
    /// A row of the learned table breaks the codec's rules (`path:line: field `f`: ...`).
    #[error("{}", source.in_file(path))]
    Table {
        path: String,
        #[source]
        source: CsvError,
    },
    #[error(
        "arc {from} -> {to}: {component} = {value} is more than one transition can do (limit {limit})"
    )]
    Implausible {
        from: String,
        to: String,
        component: &'static str,
        value: f64,
        limit: f64,
    },
    /// The table about to be saved would not read back: nothing was written.
    #[error("not saved to {path}: it would not read back ({source})")]
    WouldNotReadBack {
        path: String,
        #[source]
        source: CsvError,
    },
    #[error("exploration: {0}")]
    Explore(#[source] planner::GaitError),
    /// A connecting walk between two states of the graph does not exist (never on a complete
    /// graph).
    #[error("exploration: no allowed walk from {from} to {to}")]
    Unreachable { from: String, to: String },
}

/// The reward estimates of every arc of one robot.
#[derive(Debug, Clone)]
pub struct Learner {
    model: Model,
    n: usize,
    arcs: Vec<Option<ArcEstimate>>,
    lambda: f64,
    outlier_sigma: f64,
    min_samples: u32,
    min_sigma: [f64; 3],
    /// Largest |dx|, |dy|, |dtheta| one transition can produce: a sample beyond is implausible,
    /// and a table holding such a value is refused.
    max_step: [f64; 3],
    /// Limbs further apart than this passed through a third state (`learning.max_switch_spread_ms`).
    max_spread_ns: u64,
    /// Per arc: samples in a row that passed through a third state.
    passed_in_a_row: Vec<u32>,
}

const COMPONENTS: [&str; 3] = ["dx", "dy", "dtheta"];

impl Learner {
    pub fn new(model: Model, cfg: &LearningConfig) -> Learner {
        let n = model.state_count();
        Learner {
            model,
            n,
            arcs: vec![None; n * n],
            lambda: cfg.forgetting,
            outlier_sigma: cfg.outlier_sigma,
            min_samples: cfg.min_samples,
            min_sigma: cfg.min_sigma,
            max_step: MAX_STEP_LIMIT,
            max_spread_ns: u64::from(cfg.max_switch_spread_ms) * 1_000_000,
            passed_in_a_row: vec![0; n * n],
        }
    }

    /// Bounds every sample and every loaded or seeded value to what one transition can do
    /// (at most [`MAX_STEP_LIMIT`] per component).
    pub fn with_max_step(mut self, max_step: [f64; 3]) -> Learner {
        for c in 0..3 {
            self.max_step[c] = max_step[c].abs().min(MAX_STEP_LIMIT[c]);
        }
        self
    }

    /// The per-transition bound on |dx|, |dy|, |dtheta|.
    pub fn max_step(&self) -> [f64; 3] {
        self.max_step
    }

    /// The first component of `x` beyond the per-transition bound, if any.
    fn implausible(&self, x: &[f64; 3]) -> Option<usize> {
        (0..3).find(|&c| !x[c].is_finite() || x[c].abs() > self.max_step[c])
    }

    fn implausible_error(&self, from: usize, to: usize, c: usize, value: f64) -> LearnError {
        let m = self.model.limbs();
        LearnError::Implausible {
            from: state_string(from as u32, m),
            to: state_string(to as u32, m),
            component: COMPONENTS[c],
            value,
            limit: self.max_step[c],
        }
    }

    pub fn model(&self) -> Model {
        self.model
    }

    fn slot(&self, from: usize, to: usize) -> Option<usize> {
        (from < self.n && to < self.n && from != to).then_some(from * self.n + to)
    }

    pub fn get(&self, from: usize, to: usize) -> Option<&ArcEstimate> {
        self.slot(from, to).and_then(|i| self.arcs[i].as_ref())
    }

    /// Seeds arcs that have no estimate from a prior table (e.g. the paper's), each as one
    /// sample, so this robot's own samples soon outweigh it. A prior with a value beyond the
    /// per-transition bound is refused whole (nothing is seeded).
    pub fn seed(&mut self, prior: &Rewards, default_seconds: f64) -> Result<(), LearnError> {
        for (t, s) in prior.iter() {
            let m = s.mean();
            let x = [m.dx, m.dy, m.dtheta];
            if let Some(c) = self.implausible(&x) {
                return Err(self.implausible_error(t.from.index(), t.to.index(), c, x[c]));
            }
        }
        for (t, s) in prior.iter() {
            if let Some(i) = self.slot(t.from.index(), t.to.index())
                && self.arcs[i].is_none()
            {
                let m = s.mean();
                let mut e = ArcEstimate::new([m.dx, m.dy, m.dtheta], default_seconds);
                e.count = 0;
                e.prior_only = true;
                self.arcs[i] = Some(e);
            }
        }
        Ok(())
    }

    /// Learns from one observation.
    pub fn observe(&mut self, o: &Observation) -> Update {
        let Some((i, x, seconds)) = self.sample_of(o) else {
            return Update::Skipped;
        };
        if let Some(component) = self.implausible(&x) {
            if let Some(e) = self.arcs[i].as_mut() {
                e.rejected += 1;
            }
            return Update::Implausible {
                sample: x,
                component,
            };
        }
        let spread = o.switch_spread_ns();
        if spread > self.max_spread_ns {
            // The robot went from -> via -> to: the sample is two arcs' sum. Learned only once the
            // arc does it every time (then it is what commanding this arc does here).
            let run = &mut self.passed_in_a_row[i];
            *run = run.saturating_add(1);
            if *run < self.min_samples {
                return Update::PassedThrough { sample: x };
            }
        } else {
            self.passed_in_a_row[i] = 0;
        }
        let lambda = self.lambda;
        let Some(e) = self.arcs[i].as_mut() else {
            self.arcs[i] = Some(ArcEstimate::new(x, seconds));
            return Update::Accepted { sample: x };
        };
        if e.prior_only {
            // The first own sample replaces the prior.
            *e = ArcEstimate::new(x, seconds);
            return Update::Accepted { sample: x };
        }
        if e.count >= u64::from(self.min_samples) {
            let var = e.variance();
            let sigmas = (0..3)
                .map(|c| (x[c] - e.mean[c]).abs() / var[c].sqrt().max(self.min_sigma[c]))
                .fold(0.0, f64::max);
            if sigmas > self.outlier_sigma {
                e.rejected += 1;
                e.consecutive_rejected += 1;
                if e.consecutive_rejected >= self.min_samples {
                    let rejected = e.rejected;
                    *e = ArcEstimate::new(x, seconds);
                    e.rejected = rejected;
                    return Update::Restarted { sample: x };
                }
                return Update::Rejected { sample: x, sigmas };
            }
        }
        e.add(x, seconds, lambda);
        Update::Accepted { sample: x }
    }

    /// The two real arcs of a transition whose limbs switched further apart than
    /// `max_switch_spread_ms`, each with its own poses: `from -> via` (the start pose to the pose
    /// held in `via` after settling) and `via -> to` (that pose to the end pose). None where they
    /// cannot be separated: the limbs did not switch apart, no pose was held in `via`, an end
    /// has no pose, or the feedback passed through more than the one state (a part's own limbs
    /// switched further apart than the limit). Each part is then learned as any transition.
    pub fn parts(&self, o: &Observation) -> Option<[Observation; 2]> {
        let p = &o.passage;
        if o.switch_spread_ns() <= self.max_spread_ns || p.via_ns == 0 {
            return None;
        }
        let (Some(_), Some(held), Some(_)) = (o.start, p.via_pose, o.end) else {
            return None;
        };
        let left_ns = p.via_since_ns.saturating_add(p.via_ns);
        let first = Observation {
            to: p.via,
            matched_ns: p.via_since_ns,
            ended_ns: held.capture_ns,
            end: Some(held),
            passage: Passage {
                switched_ns: p.switched_ns,
                ..Passage::default()
            },
            ..*o
        };
        // Its time is the whole transition's: its limbs were driven from the start.
        let second = Observation {
            from: p.via,
            start: Some(held),
            passage: Passage {
                switched_ns: left_ns,
                ..Passage::default()
            },
            ..*o
        };
        (first.switch_spread_ns() <= self.max_spread_ns
            && second.switch_spread_ns() <= self.max_spread_ns)
            .then_some([first, second])
    }

    /// The arc slot, the sample and the transition's duration of an observation with poses at
    /// both ends.
    fn sample_of(&self, o: &Observation) -> Option<(usize, [f64; 3], f64)> {
        let (Some(a), Some(b)) = (o.start.as_ref(), o.end.as_ref()) else {
            return None;
        };
        let i = self.slot(o.from as usize, o.to as usize)?;
        let x = body_frame_reward(a, b);
        if !x.iter().all(|v| v.is_finite()) {
            return None;
        }
        Some((i, x, o.matched_ns.saturating_sub(o.started_ns) as f64 / 1e9))
    }

    /// Learns an observation's sample with no outlier test (for a copy that follows what
    /// another learner accepted, as the drift test's reference does). False if it had none.
    pub fn add_sample(&mut self, o: &Observation) -> bool {
        let Some((i, x, seconds)) = self.sample_of(o) else {
            return false;
        };
        if self.implausible(&x).is_some() {
            return false;
        }
        let lambda = self.lambda;
        match self.arcs[i].as_mut() {
            Some(e) if !e.prior_only => e.add(x, seconds, lambda),
            _ => self.arcs[i] = Some(ArcEstimate::new(x, seconds)),
        }
        true
    }

    /// Forgets everything learned on `graph`'s arcs (after drift: re-explore).
    pub fn forget(&mut self) {
        self.arcs.iter_mut().for_each(|a| *a = None);
    }

    /// The estimates as the planner's reward table (arcs with no estimate are absent).
    pub fn rewards(&self) -> Rewards {
        let mut r = Rewards::new(self.model);
        for from in 0..self.n {
            for to in 0..self.n {
                let Some(e) = self.get(from, to) else {
                    continue;
                };
                let (Ok(f), Ok(t)) = (self.model.state(from), self.model.state(to)) else {
                    continue;
                };
                let v = e.variance();
                let stats = ArcStats::with_variance(
                    Reward::new(e.mean[0], e.mean[1], e.mean[2]),
                    e.count.max(1),
                    Reward::new(v[0], v[1], v[2]),
                );
                // Both states come from the model, so the arc is valid.
                let _ = r.set(Transition::new(f, t), stats);
            }
        }
        r
    }

    /// The variance of arc from -> to's learned mean about its truth: the sample variance
    /// (floored by min_sigma) times sum w^2 / (sum w)^2 of its forgetting weights; None unknown.
    pub fn mean_variance(&self, from: usize, to: usize) -> Option<[f64; 3]> {
        let e = self.get(from, to)?;
        let v = e.variance();
        let f = e.mean_variance_factor();
        Some(std::array::from_fn(|c| {
            v[c].max(self.min_sigma[c] * self.min_sigma[c]) * f
        }))
    }

    /// [`Self::mean_variance`] of arc t as a reward (0 for an arc with no estimate), as the
    /// planner's risk-aware and deciding plans take it.
    pub fn mean_variance_of(&self, t: Transition) -> Reward {
        self.mean_variance(t.from.index(), t.to.index())
            .map_or(Reward::ZERO, |v| Reward::new(v[0], v[1], v[2]))
    }

    /// What the estimates predict for one period of `gait` (see [`super::drift`] for why this
    /// variance): J(L) = the sum over the walk of the arcs' means, and per component
    ///   sigma^2 = sum over the walk of s_i^2  +  sum over the arcs of (u_i s_i)^2 / n_i,
    /// the period's own noise plus the uncertainty of the means (arc i used u_i times a period,
    /// s_i its sample standard deviation floored by min_sigma, n_i its effective sample count).
    /// None if an arc of the gait has no estimate.
    #[allow(clippy::needless_range_loop)] // three parallel arrays, one index
    pub fn predict_period(&self, gait: &Gait) -> Option<PeriodPrediction> {
        let mut p = PeriodPrediction {
            mean: [0.0; 3],
            sigma: [0.0; 3],
        };
        for (t, uses) in gait.circulation().iter() {
            let e = self.get(t.from.index(), t.to.index())?;
            let v = e.variance();
            let u = f64::from(uses);
            for c in 0..3 {
                let s2 = v[c].max(self.min_sigma[c] * self.min_sigma[c]);
                p.mean[c] += u * e.mean[c];
                p.sigma[c] += u * s2 + u * u * s2 * e.mean_variance_factor();
            }
        }
        p.sigma = p.sigma.map(f64::sqrt);
        Some(p)
    }

    /// Learned mean durations where known, `default_s` elsewhere (for t_max).
    pub fn times(&self, default_s: f64) -> TransitionTimes {
        let mut times = TransitionTimes::uniform(self.model, default_s);
        for from in 0..self.n {
            for to in 0..self.n {
                if let (Some(e), Ok(f), Ok(t)) = (
                    self.get(from, to),
                    self.model.state(from),
                    self.model.state(to),
                ) && e.count > 0
                    && e.seconds > 0.0
                {
                    times.set(Transition::new(f, t), e.seconds);
                }
            }
        }
        times
    }

    /// Learning progress on `graph`: arcs with at least `k` own samples, and all arcs.
    pub fn coverage(&self, graph: &Graph, k: u64) -> (usize, usize) {
        let arcs = graph.transitions();
        let done = arcs
            .iter()
            .filter(|t| {
                self.get(t.from.index(), t.to.index())
                    .is_some_and(|e| !e.prior_only && e.count >= k)
            })
            .count();
        (done, arcs.len())
    }

    /// The arcs of `graph` still short of `k` own samples, each as many times as it still
    /// needs (a prior or a rejected sample counts for nothing): what exploring has left to do.
    pub fn missing(&self, graph: &Graph, k: u32) -> Circulation {
        let mut c = Circulation::new();
        for t in graph.transitions() {
            let have = self
                .get(t.from.index(), t.to.index())
                .filter(|e| !e.prior_only)
                .map_or(0, |e| e.count);
            let need = u64::from(k).saturating_sub(have);
            c.add(t, u32::try_from(need).unwrap_or(k));
        }
        c
    }

    /// Whether every arc of `graph` has an estimate (own or prior), so a plan can be made.
    pub fn complete_on(&self, graph: &Graph) -> bool {
        graph
            .transitions()
            .iter()
            .all(|t| self.get(t.from.index(), t.to.index()).is_some())
    }

    /// Writes the estimates to `dir`/learned-rewards.csv atomically.
    pub fn save(&self, dir: &Path) -> Result<PathBuf, LearnError> {
        self.save_as(dir, LEARNED_FILE)
    }

    /// Writes the estimates to `dir`/`name` atomically (same format as [`Learner::save`]). The
    /// planner's codec reads the text back with [`Learner::load`]'s own rules before it is
    /// written: a table the daemon would refuse at its next start is never written (the old file
    /// stays).
    pub fn save_as(&self, dir: &Path, name: &str) -> Result<PathBuf, LearnError> {
        let path = dir.join(name);
        let out = table::write(self.model, Columns::Learner, self.limit(), self.rows()).map_err(
            |source| LearnError::WouldNotReadBack {
                path: path.display().to_string(),
                source,
            },
        )?;
        std::fs::create_dir_all(dir).map_err(|source| LearnError::File {
            path: dir.display().to_string(),
            source,
        })?;
        atomic_write(&path, out.as_bytes())?;
        Ok(path)
    }

    /// The per-transition bound as the codec's limit on |dx|, |dy|, |dtheta|.
    fn limit(&self) -> Reward {
        Reward::new(self.max_step[0], self.max_step[1], self.max_step[2])
    }

    /// Every estimate as a row of the learned table, in state order.
    fn rows(&self) -> impl Iterator<Item = ArcRow> + '_ {
        let model = self.model;
        self.arcs.iter().enumerate().filter_map(move |(i, e)| {
            let e = e.as_ref()?;
            let (from, to) = (model.state(i / self.n).ok()?, model.state(i % self.n).ok()?);
            let v = e.variance();
            Some(ArcRow {
                transition: Transition::new(from, to),
                mean: Reward::new(e.mean[0], e.mean[1], e.mean[2]),
                count: e.count,
                variance: Reward::new(v[0], v[1], v[2]),
                // Weight 0 marks a prior not yet confirmed by a sample.
                weight: if e.prior_only { 0.0 } else { e.weight },
                seconds: e.seconds,
            })
        })
    }

    /// Loads `dir`/learned-rewards.csv if it exists (Ok(false) if not). On an error nothing
    /// changes: the caller decides what to do with the file (the daemon keeps it aside).
    pub fn load(&mut self, dir: &Path) -> Result<bool, LearnError> {
        let path = dir.join(LEARNED_FILE);
        let p = path.display().to_string();
        // Bounded: /dev/zero or a huge file is refused, not read until memory runs out.
        let text = match planner::text::read_file_bounded(&path, MAX_LEARNED_FILE_BYTES) {
            Ok(text) => text,
            Err(e) if e.io().map(std::io::Error::kind) == Some(std::io::ErrorKind::NotFound) => {
                return Ok(false);
            }
            Err(source) => return Err(LearnError::Read { path: p, source }),
        };
        self.arcs = self
            .parse_table(&text)
            .map_err(|source| LearnError::Table { path: p, source })?;
        Ok(true)
    }

    /// Parses a learned table (the text of `learned-rewards.csv`) with the planner's codec:
    /// every value finite, variances, weights and durations not negative, means within the
    /// per-transition bound, each arc at most once.
    fn parse_table(&self, text: &str) -> Result<Vec<Option<ArcEstimate>>, CsvError> {
        let mut arcs = vec![None; self.n * self.n];
        let reader =
            ArcReader::new(text, self.model, &[Columns::Learner])?.with_limit(self.limit());
        for row in reader {
            let row = row?;
            let (from, to) = (row.transition.from.index(), row.transition.to.index());
            let Some(slot) = self.slot(from, to) else {
                continue;
            };
            let weight = row.weight;
            let d = (weight - 1.0).max(0.0);
            let v = row.variance;
            arcs[slot] = Some(ArcEstimate {
                weight: weight.max(1.0),
                weight2: weight2_of(weight.max(1.0), self.lambda),
                mean: [row.mean.dx, row.mean.dy, row.mean.dtheta],
                m2: [v.dx * d, v.dy * d, v.dtheta * d],
                count: row.count,
                rejected: 0,
                consecutive_rejected: 0,
                seconds: row.seconds,
                prior_only: weight == 0.0,
            });
        }
        Ok(arcs)
    }
}

/// The sum of squared weights that goes with `weight` = sum of lambda^age over n samples (the
/// file keeps only the weight): lambda^n = 1 - weight (1 - lambda), and the squares sum to
/// (1 - lambda^2n) / (1 - lambda^2). Without forgetting both are n.
fn weight2_of(weight: f64, lambda: f64) -> f64 {
    if lambda >= 1.0 {
        return weight;
    }
    let ln = (1.0 - weight * (1.0 - lambda)).clamp(0.0, 1.0);
    ((1.0 - ln * ln) / (1.0 - lambda * lambda)).clamp(1.0, weight)
}

/// The exploration gait: a closed walk over every arc of `graph` exactly `k` times, starting at
/// `start` when it is on the graph. Every state of a complete graph has in-degree = out-degree,
/// so the k-fold arc multiset is a connected circulation and has an Eulerian circuit.
pub fn exploration_gait(graph: &Graph, k: u32, start: Option<usize>) -> Result<Gait, LearnError> {
    let model = graph.model();
    let mut c = Circulation::new();
    for t in graph.transitions() {
        c.add(t, k.max(1));
    }
    let start = start
        .and_then(|s| model.state(s).ok())
        .filter(|&s| graph.contains_state(s) && !graph.successors(s).is_empty());
    Gait::from_circulation(&c, start, &model).map_err(LearnError::Explore)
}

/// The shortest closed walk on `graph` that starts at `start` (when it is on the graph) and
/// uses every arc of `demand` at least as often as `demand` says: the demanded arcs plus the
/// fewest connecting arcs (a directed Chinese-postman / rural-postman walk). With every arc
/// demanded k times it is the full exploration lap ([`exploration_gait`]); after a lap that
/// missed a few arcs, a short walk to those arcs only (issue 13: a camera gap over two arcs
/// cost a whole second lap).
///
/// Why this is the minimum: the connecting arcs X must balance every state (each state left as
/// often as entered) and join the demand's connected parts (and `start`) into one. A part P
/// whose states are entered p_P times more than they are left (summed over its states where
/// that is so) needs p_P arcs of X leaving it, and, when there are several parts, at least one
/// however balanced it is: |X| >= sum over parts of max(p_P, 1), or p with a single part. The
/// construction meets the bound on a complete graph (which the daemon's graph is, on the states
/// it allows): the parts are put in a ring, each part's surplus states are listed against its
/// deficit states (one stand-in state for a balanced part), and each surplus is joined to the
/// next deficit in the ring, so that every part's last surplus leads into the next part. Where
/// an arc is not allowed its shortest allowed path is used instead, which keeps the balance.
pub fn covering_gait(
    graph: &Graph,
    demand: &Circulation,
    start: Option<usize>,
) -> Result<Gait, LearnError> {
    let model = graph.model();
    let start = start
        .and_then(|s| model.state(s).ok())
        .filter(|&s| graph.contains_state(s) && !graph.successors(s).is_empty());
    let mut c = Circulation::new();
    for (t, k) in demand.iter() {
        if graph.contains(t) {
            c.add(t, k);
        }
    }
    if c.is_empty() {
        return Ok(Gait::empty());
    }
    let mut parts = c.components();
    if let Some(s) = start
        && !parts.iter().any(|p| p.contains(&s))
    {
        parts.push(vec![s]);
    }
    // Net entries minus exits per state index.
    let mut net = vec![0i64; model.state_count()];
    for (t, k) in c.iter() {
        net[t.to.index()] += i64::from(k);
        net[t.from.index()] -= i64::from(k);
    }
    // Per part, in ring order: states that must be left more (surplus of entries) and states
    // that must be entered more, with multiplicity; the same length within a part.
    let ring = parts.len() > 1;
    let (mut tails, mut heads) = (Vec::new(), Vec::new());
    for part in &parts {
        let before = tails.len();
        for &s in part {
            let d = net[s.index()];
            for _ in 0..d.max(0) {
                tails.push(s);
            }
            for _ in 0..(-d).max(0) {
                heads.push(s);
            }
        }
        if ring && tails.len() == before {
            tails.push(part[0]);
            heads.push(part[0]);
        }
    }
    let n = tails.len();
    for (i, &from) in tails.iter().enumerate() {
        // In a ring each surplus goes to the next deficit, so a part's last one crosses into
        // the next part; within one part any pairing balances (surplus and deficit states
        // differ, so no pair is a self-loop).
        let to = heads[if ring { (i + 1) % n } else { i }];
        connect(graph, &mut c, from, to)?;
    }
    Gait::from_circulation(&c, start, &model).map_err(LearnError::Explore)
}

/// Adds the arc `from -> to` to `c`, or its shortest allowed path where the arc is not allowed.
fn connect(
    graph: &Graph,
    c: &mut Circulation,
    from: planner::model::State,
    to: planner::model::State,
) -> Result<(), LearnError> {
    let t = Transition::new(from, to);
    if graph.contains(t) {
        c.add(t, 1);
        return Ok(());
    }
    let model = graph.model();
    let path =
        planner::gait::transit_path(graph, from, to).ok_or_else(|| LearnError::Unreachable {
            from: model.format_state(from),
            to: model.format_state(to),
        })?;
    for w in path.windows(2) {
        c.add(Transition::new(w[0], w[1]), 1);
    }
    Ok(())
}

/// Writes `bytes` to `path` so that a crash leaves either the old or the new file, never a
/// torn one: write a temporary file in the same directory, fsync it, rename it over `path`,
/// then fsync the directory so the rename itself is durable.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<(), LearnError> {
    let io = |source: std::io::Error, p: &Path| LearnError::File {
        path: p.display().to_string(),
        source,
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "state".into());
    let tmp = dir.join(format!(".{name}.tmp.{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp).map_err(|e| io(e, &tmp))?;
        f.write_all(bytes).map_err(|e| io(e, &tmp))?;
        f.sync_all().map_err(|e| io(e, &tmp))?;
        drop(f);
        std::fs::rename(&tmp, path).map_err(|e| io(e, path))?;
        let d = std::fs::File::open(dir).map_err(|e| io(e, dir))?;
        d.sync_all().map_err(|e| io(e, dir))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::flags;
    use planner::model::State;
    use softgait_rt::events::Passage;

    fn pose(x: f64, y: f64, theta_deg: f64) -> Pose {
        Pose {
            capture_ns: 0,
            publish_ns: 0,
            sequence: 0,
            x,
            y,
            theta: theta_deg.to_radians(),
            quality: 1.0,
            flags: flags::VALID,
            source_id: 0,
            reserved: 0,
        }
    }

    fn obs(from: u16, to: u16, a: Pose, b: Pose) -> Observation {
        Observation {
            generation: 1,
            walk_pos: Some(0),
            period_end: false,
            from,
            to,
            started_ns: 0,
            matched_ns: 2_000_000_000,
            ended_ns: 2_100_000_000,
            start: Some(a),
            end: Some(b),
            passage: Default::default(),
        }
    }

    fn cfg() -> LearningConfig {
        LearningConfig {
            forgetting: 1.0,
            outlier_sigma: 4.0,
            min_samples: 5,
            min_sigma: [0.1, 0.1, 1.0],
            explore_repetitions: 2,
            prior: None,
            max_step: None,
            max_switch_spread_ms: 200,
            risk_z: 0.0,
            risk_kappa: 0.0,
            ..Default::default()
        }
    }

    #[test]
    fn body_frame_displacement_rotates_by_the_start_heading() {
        // Facing +y (90 deg), moving +1 in world y is +1 forward in the body frame.
        let r = body_frame_reward(&pose(2.0, 3.0, 90.0), &pose(2.0, 4.0, 100.0));
        assert!((r[0] - 1.0).abs() < 1e-12 && r[1].abs() < 1e-12, "{r:?}");
        assert!((r[2] - 10.0).abs() < 1e-9);
        // Facing -x, a world step of -1 in y is to the robot's right: body y = +1 (left is +y
        // when facing +x; facing -x, world -y is the robot's left).
        let r = body_frame_reward(&pose(0.0, 0.0, 180.0), &pose(0.0, -1.0, 180.0));
        assert!(r[0].abs() < 1e-12 && (r[1] - 1.0).abs() < 1e-12, "{r:?}");
        // Heading change across the +-180 seam wraps.
        let r = body_frame_reward(&pose(0.0, 0.0, 175.0), &pose(0.0, 0.0, -175.0));
        assert!((r[2] - 10.0).abs() < 1e-9, "{r:?}");
        assert_eq!(wrap_degrees(180.0), 180.0);
        assert_eq!(wrap_degrees(-180.0), 180.0);
        assert_eq!(wrap_degrees(540.5), -179.5);
    }

    /// 011 -> 101 that stood in 001 for a second (limb 2 relaxed 1 s before limb 1 activated):
    /// the pose held there splits it into its two real arcs, each learned from its own poses.
    #[test]
    fn a_transition_through_another_state_is_learned_as_its_two_real_arcs() {
        let model = Model::sma(3).unwrap();
        let mut l = Learner::new(model, &cfg());
        // Facing +y: the first arc moves 1 forward and turns 90 deg left, the second 2 forward.
        let (a, held, b) = (
            pose(0.0, 0.0, 90.0),
            pose(0.0, 1.0, 180.0),
            pose(-2.0, 1.0, 180.0),
        );
        let through = |held: Option<Pose>, first_switch_s: f64, left_s: f64| Observation {
            passage: Passage {
                switched_ns: (first_switch_s * 1e9) as u64,
                via: 0b001,
                via_since_ns: (first_switch_s * 1e9) as u64,
                via_ns: ((left_s - first_switch_s) * 1e9) as u64,
                via_pose: held.map(|p| Pose {
                    capture_ns: 1_500_000_000,
                    ..p
                }),
            },
            ..obs(0b011, 0b101, a, b)
        };
        // Left 001 when it matched 101, at 2 s.
        let o = through(Some(held), 0.5, 2.0);
        let [first, second] = l.parts(&o).expect("separable: a pose was held in 001");
        assert_eq!((first.from, first.to), (0b011, 0b001));
        assert_eq!((second.from, second.to), (0b001, 0b101));
        assert_eq!((first.started_ns, first.matched_ns), (0, 500_000_000));
        assert_eq!((second.started_ns, second.matched_ns), (0, 2_000_000_000));
        assert_eq!(
            (first.switch_spread_ns(), second.switch_spread_ns()),
            (0, 0)
        );
        // The commanded arc is not learned from it; each real arc is, in its own start frame.
        assert!(matches!(l.observe(&o), Update::PassedThrough { .. }));
        for (part, want) in [(first, [1.0, 0.0, 90.0]), (second, [2.0, 0.0, 0.0])] {
            let Update::Accepted { sample } = l.observe(&part) else {
                panic!("{part:?} not learned");
            };
            for c in 0..3 {
                assert!((sample[c] - want[c]).abs() < 1e-9, "{sample:?} != {want:?}");
            }
        }
        assert_eq!(l.get(0b011, 0b001).unwrap().count, 1);
        assert_eq!(l.get(0b001, 0b101).unwrap().count, 1);
        assert!(
            l.get(0b011, 0b101).is_none(),
            "the commanded arc learned nothing"
        );

        // Not separable: no pose held in 001; the limbs within the limit (one arc); or the
        // feedback went on through more states before matching (the second part's own limbs
        // 0.3 s apart, limit 0.2 s).
        assert!(l.parts(&through(None, 0.5, 2.0)).is_none());
        assert!(l.parts(&through(Some(held), 1.9, 2.0)).is_none());
        let longer = through(Some(held), 0.5, 1.7);
        assert!(
            l.parts(&longer).is_none(),
            "left 001 at 1.7 s, matched at 2 s"
        );
        let mut no_end = through(Some(held), 0.5, 2.0);
        no_end.end = None;
        assert!(l.parts(&no_end).is_none());
    }

    #[test]
    fn a_sample_through_another_state_is_not_learned_unless_the_arc_always_does_that() {
        let model = Model::sma(3).unwrap();
        let mut l = Learner::new(model, &cfg());
        let (a, b) = (pose(0.0, 0.0, 0.0), pose(1.0, 0.0, 0.0));
        // Matched at 2 s; the first limb switched 0.3 s before (limit 0.2 s): 3 -> 1 -> 5.
        let apart = |first_switch_s: f64| Observation {
            passage: Passage {
                switched_ns: (first_switch_s * 1e9) as u64,
                via: 1,
                via_ns: 300_000_000,
                ..Passage::default()
            },
            ..obs(3, 5, a, b)
        };
        for _ in 0..2 {
            assert!(matches!(
                l.observe(&obs(3, 5, a, b)),
                Update::Accepted { .. }
            ));
        }
        let o = apart(1.7);
        assert_eq!(o.passage.via, 1);
        assert!(
            o.switch_spread_ns().abs_diff(300_000_000) < 1_000,
            "0.3 s apart"
        );
        let u = l.observe(&o);
        assert!(matches!(u, Update::PassedThrough { .. }), "{u:?}");
        assert_eq!(l.get(3, 5).unwrap().count, 2, "not learned");
        // 0.15 s apart is within the limit: learned, and the run of pass-throughs starts again.
        assert!(matches!(l.observe(&apart(1.85)), Update::Accepted { .. }));
        // An arc that passes through every time is what commanding it does: after min_samples
        // (5) in a row, learned.
        for i in 1..5 {
            assert!(
                matches!(l.observe(&apart(1.7)), Update::PassedThrough { .. }),
                "{i}"
            );
        }
        assert!(matches!(l.observe(&apart(1.7)), Update::Accepted { .. }));
        assert_eq!(l.get(3, 5).unwrap().count, 4);
    }

    #[test]
    fn mean_variance_and_outliers() {
        let model = Model::sma(3).unwrap();
        let mut l = Learner::new(model, &cfg());
        // Facing 30 deg, each sample moves 1 forward +- 0.1 noise (pattern), no turn.
        let th = 30f64.to_radians();
        for i in 0..10 {
            let d = 1.0 + if i % 2 == 0 { 0.1 } else { -0.1 };
            let b = pose(d * th.cos(), d * th.sin(), 30.0);
            assert!(matches!(
                l.observe(&obs(1, 7, pose(0.0, 0.0, 30.0), b)),
                Update::Accepted { .. }
            ));
        }
        let e = *l.get(1, 7).unwrap();
        assert_eq!(e.count, 10);
        assert!((e.mean[0] - 1.0).abs() < 1e-9 && e.mean[1].abs() < 1e-9);
        // Sample variance of +-0.1 alternating: 10 * 0.01 / 9.
        assert!(
            (e.variance()[0] - 0.1 / 9.0).abs() < 1e-9,
            "{:?}",
            e.variance()
        );
        assert!((e.seconds - 2.0).abs() < 1e-9);
        // A sample 5 forward is far beyond 4 sigma: rejected, the mean stays.
        let far = pose(5.0 * th.cos(), 5.0 * th.sin(), 30.0);
        assert!(matches!(
            l.observe(&obs(1, 7, pose(0.0, 0.0, 30.0), far)),
            Update::Rejected { .. }
        ));
        assert_eq!(l.get(1, 7).unwrap().count, 10);
        // But when they keep coming, the surface changed: the arc restarts.
        let mut last = Update::Skipped;
        for _ in 0..4 {
            last = l.observe(&obs(1, 7, pose(0.0, 0.0, 30.0), far));
        }
        assert!(matches!(last, Update::Restarted { .. }), "{last:?}");
        assert!((l.get(1, 7).unwrap().mean[0] - 5.0).abs() < 1e-9);
        // Missing poses are skipped.
        let mut o = obs(1, 7, pose(0.0, 0.0, 0.0), pose(1.0, 0.0, 0.0));
        o.end = None;
        assert_eq!(l.observe(&o), Update::Skipped);
    }

    #[test]
    fn a_period_prediction_counts_the_noise_and_the_means_uncertainty() {
        let model = Model::sma(3).unwrap();
        let mut l = Learner::new(model, &cfg());
        // 000 -> 100: 1.0 +- 0.2 (10 samples); 100 -> 000: exactly -0.5 (floored to 0.1).
        for i in 0..10 {
            let d = if i % 2 == 0 { 1.2 } else { 0.8 };
            l.observe(&obs(0, 4, pose(0.0, 0.0, 0.0), pose(d, 0.0, 0.0)));
            l.observe(&obs(4, 0, pose(0.0, 0.0, 0.0), pose(-0.5, 0.0, 0.0)));
        }
        let walk = [0, 4, 0, 4, 0].map(|s| model.state(s).unwrap()).to_vec();
        let gait = Gait::from_walk(walk, &Graph::complete(model)).unwrap();
        let p = l.predict_period(&gait).unwrap();
        assert!((p.mean[0] - 1.0).abs() < 1e-9, "{p:?}");
        // Each arc used twice a period: noise 2 s^2, the mean's error twice over: 4 s^2 / n.
        let s2: f64 = 10.0 * 0.04 / 9.0;
        let want: f64 = 2.0 * s2 + 4.0 * s2 / 10.0 + 2.0 * 0.01 + 4.0 * 0.01 / 10.0;
        assert!(
            (p.sigma[0] - want.sqrt()).abs() < 1e-9,
            "{p:?} vs {}",
            want.sqrt()
        );
        // Theta: all floored at 1 degree.
        assert!(
            (p.sigma[2] - (4.0f64 + 8.0 / 10.0).sqrt()).abs() < 1e-9,
            "{p:?}"
        );
        // An arc with no estimate: no prediction.
        let walk = [0, 2, 0].map(|s| model.state(s).unwrap()).to_vec();
        let gait = Gait::from_walk(walk, &Graph::complete(model)).unwrap();
        assert_eq!(l.predict_period(&gait), None);
    }

    #[test]
    fn the_means_uncertainty_survives_a_restart_of_the_daemon() {
        let dir = std::env::temp_dir().join(format!("softgait-learn-w2-{}", std::process::id()));
        let model = Model::sma(3).unwrap();
        let c = LearningConfig {
            forgetting: 0.9,
            ..cfg()
        };
        let mut l = Learner::new(model, &c);
        for i in 0..7 {
            let x = 1.0 + 0.1 * f64::from(i % 2);
            l.observe(&obs(2, 5, pose(0.0, 0.0, 0.0), pose(x, 0.0, 0.0)));
        }
        let before = l.get(2, 5).unwrap().mean_variance_factor();
        // Seven samples under forgetting 0.9: sum w^2 / (sum w)^2.
        let (w, w2): (f64, f64) = (0..7).fold((0.0, 0.0), |(a, b), k| {
            (a + 0.9f64.powi(k), b + 0.81f64.powi(k))
        });
        assert!((before - w2 / (w * w)).abs() < 1e-12, "{before}");
        l.save(&dir).unwrap();
        let mut back = Learner::new(model, &c);
        assert!(back.load(&dir).unwrap());
        let after = back.get(2, 5).unwrap().mean_variance_factor();
        assert!((after - before).abs() < 1e-9, "{after} vs {before}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_sample_beyond_one_transition_is_never_learned_and_never_restarts_the_arc() {
        let model = Model::sma(3).unwrap();
        let mut l = Learner::new(model, &cfg()).with_max_step([20.0, 20.0, 180.0]);
        for i in 0..10 {
            let x = 1.0 + 0.01 * f64::from(i % 2);
            l.observe(&obs(1, 7, pose(0.0, 0.0, 0.0), pose(x, 0.0, 0.0)));
        }
        let before = *l.get(1, 7).unwrap();
        // A second publisher alternating between 0 and 1e300 (the attack), and values
        // merely far off: none is learned, however many come.
        for k in 0..50 {
            let far = [1e300, -2.9e302, 21.0, 1e6][k % 4];
            let u = l.observe(&obs(1, 7, pose(0.0, 0.0, 0.0), pose(far, 0.0, 0.0)));
            assert!(
                matches!(u, Update::Implausible { component: 0, .. }),
                "{far}: {u:?}"
            );
            let u = l.observe(&obs(1, 7, pose(far, 0.0, 0.0), pose(0.0, far, 0.0)));
            assert!(matches!(u, Update::Implausible { .. }), "{far}: {u:?}");
        }
        let after = l.get(1, 7).unwrap();
        assert_eq!((after.mean, after.count), (before.mean, before.count));
        // The drift test's reference copy skips them too.
        assert!(!l.add_sample(&obs(1, 7, pose(0.0, 0.0, 0.0), pose(1e300, 0.0, 0.0))));
        // A good sample still counts as one.
        assert!(matches!(
            l.observe(&obs(1, 7, pose(0.0, 0.0, 0.0), pose(1.0, 0.0, 0.0))),
            Update::Accepted { .. }
        ));
    }

    #[test]
    fn a_prior_beyond_one_transition_is_refused_naming_the_arc() {
        let model = Model::sma(3).unwrap();
        let mut prior = Rewards::new(model);
        let t = Transition::new(model.state(0).unwrap(), model.state(4).unwrap());
        prior
            .set(t, ArcStats::from_mean(Reward::new(1e12, 0.0, 0.0), 1))
            .unwrap();
        let mut l = Learner::new(model, &cfg());
        let e = l.seed(&prior, 3.0).unwrap_err().to_string();
        assert!(
            e.contains("000 -> 100") && e.contains("dx = 1000000000000"),
            "{e}"
        );
        assert!(l.get(0, 4).is_none(), "nothing seeded");
    }

    #[test]
    fn a_learned_file_with_absurd_or_negative_values_is_an_error_naming_line_and_field() {
        let dir = std::env::temp_dir().join(format!("softgait-learn-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let model = Model::sma(3).unwrap();
        let mut l = Learner::new(model, &cfg()).with_max_step([20.0, 20.0, 180.0]);
        let header = Columns::Learner.header();
        for (row, want) in [
            ("000,001,-2.9e302,0,0,3,1,1,1,3,1", ":2: field `dx`"),
            ("000,001,1,0,0,3,inf,1,1,3,1", ":2: field `var_dx`"),
            ("000,001,1,0,0,3,1,-1,1,3,1", ":2: field `var_dy`"),
            ("000,001,1,0,0,3,1,1,1,3,-2", ":2: field `seconds`"),
            ("000,001,1,25,0,3,1,1,1,3,1", ":2: field `dy`"),
        ] {
            std::fs::write(dir.join(LEARNED_FILE), format!("{header}\n{row}\n")).unwrap();
            let e = l.load(&dir).unwrap_err().to_string();
            assert!(e.contains(want), "{row}: {e}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        /// Whatever the poses (any finite values, absurd ones included), what the learner saves
        /// it loads back, with the same estimates.
        #[test]
        fn whatever_is_learned_is_saved_and_read_back(
            prior in proptest::collection::vec(
                proptest::option::of((-40f64..=40.0, -40f64..=40.0, -180f64..=180.0)), 64),
            samples in proptest::collection::vec(
                (0u16..8, 0u16..8,
                 proptest::prop_oneof![
                     -1e308f64..1e308,
                     -1e7f64..1e7,
                     -30f64..30.0,
                     proptest::strategy::Just(0.0),
                 ],
                 -30f64..30.0, -720f64..720.0, -4f64..4.0),
                0..120),
        ) {
            let model = Model::sma(3).unwrap();
            let c = LearningConfig { forgetting: 0.9, min_samples: 2, ..cfg() };
            let mut l = Learner::new(model, &c).with_max_step([40.0, 40.0, 180.0]);
            for (from, to, x, y, th, start_th) in samples {
                l.observe(&obs(from, to, pose(0.0, 0.0, start_th), pose(x, y, start_th + th)));
            }
            // Arcs not observed yet come from a prior (weight 0 in the file).
            let mut p = Rewards::new(model);
            for (i, m) in prior.iter().enumerate() {
                if let (Some((dx, dy, dth)), Ok(a), Ok(b)) = (m, model.state(i / 8), model.state(i % 8))
                    && a != b
                {
                    let stats = ArcStats::from_mean(Reward::new(*dx, *dy, *dth), 1);
                    p.set(Transition::new(a, b), stats).unwrap();
                }
            }
            l.seed(&p, 2.5).unwrap();
            let dir = std::env::temp_dir().join(format!(
                "softgait-learn-prop-{}-{:?}", std::process::id(), std::thread::current().id()));
            l.save(&dir).unwrap();
            let mut back = Learner::new(model, &c).with_max_step([40.0, 40.0, 180.0]);
            proptest::prop_assert!(back.load(&dir).unwrap());
            for from in 0..8 {
                for to in 0..8 {
                    let (a, b) = (l.get(from, to), back.get(from, to));
                    proptest::prop_assert_eq!(a.is_some(), b.is_some());
                    if let (Some(a), Some(b)) = (a, b) {
                        proptest::prop_assert_eq!(a.mean, b.mean);
                        proptest::prop_assert_eq!(a.count, b.count);
                        proptest::prop_assert_eq!(a.prior_only, b.prior_only);
                        proptest::prop_assert_eq!(a.seconds, b.seconds);
                        if !a.prior_only {
                            proptest::prop_assert_eq!(a.weight, b.weight);
                        }
                        for (va, vb) in a.variance().iter().zip(b.variance()) {
                            proptest::prop_assert!((va - vb).abs() <= 1e-12 * va.abs().max(1e-300), "{va} vs {vb}");
                        }
                    }
                }
            }
            // And what was read back saves to the same table.
            let again = dir.join("again");
            back.save(&again).unwrap();
            let first = std::fs::read_to_string(dir.join(LEARNED_FILE)).unwrap();
            let second = std::fs::read_to_string(again.join(LEARNED_FILE)).unwrap();
            proptest::prop_assert_eq!(first.lines().count(), second.lines().count());
            std::fs::remove_dir_all(&dir).ok();
        }
    }

    #[test]
    fn a_learned_table_with_quoted_cells_loads() {
        // As a spreadsheet saves the file: every cell quoted, so `000` keeps its leading zeros.
        let dir =
            std::env::temp_dir().join(format!("softgait-learn-quoted-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let text = concat!(
            "\"from\",\"to\",\"dx\",\"dy\",\"dtheta\",\"count\",\"var_dx\",\"var_dy\",",
            "\"var_dtheta\",\"weight\",\"seconds\"\n",
            "\"000\",\"001\",\"1.5\",\"-0.5\",\"2\",\"4\",\"0.01\",\"0.02\",\"0.5\",\"4\",\"2.25\"\n",
        );
        std::fs::write(dir.join(LEARNED_FILE), text).unwrap();
        let mut l = Learner::new(Model::sma(3).unwrap(), &cfg());
        assert!(l.load(&dir).unwrap());
        let e = l.get(0, 1).unwrap();
        assert_eq!((e.mean, e.count, e.seconds), ([1.5, -0.5, 2.0], 4, 2.25));
        assert!((e.variance()[2] - 0.5).abs() < 1e-12, "{:?}", e.variance());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_learned_file_over_16_mib_is_refused_after_a_bounded_read() {
        let dir = std::env::temp_dir().join(format!("softgait-learn-big-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut text = Columns::Learner.header();
        text.push('\n');
        let row = "000,001,1,0,0,3,1,1,1,3,1\n";
        text.push_str(row);
        // Blank lines up to 17 MiB: a table the codec would read, but too large a file.
        text.push_str(&"\n".repeat((17 << 20) - text.len()));
        std::fs::write(dir.join(LEARNED_FILE), &text).unwrap();
        let mut l = Learner::new(Model::sma(3).unwrap(), &cfg());
        let e = l.load(&dir).unwrap_err();
        assert!(matches!(e, LearnError::Read { .. }), "{e:?}");
        assert!(
            e.to_string()
                .ends_with("larger than 16777216 bytes: not the expected text file"),
            "{e}"
        );
        assert!(l.get(0, 1).is_none(), "nothing loaded");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_fullest_table_of_the_largest_robot_saves_and_loads() {
        // MAX_LIMBS = 8 SMA limbs: 65,280 arcs, every cell at its longest text (17 significant
        // digits with an exponent, a 20-digit count): the file stays within the 16 MiB bound.
        let model = Model::sma(crate::config::MAX_LIMBS).unwrap();
        let mut l = Learner::new(model, &cfg());
        let long = -1.234_567_890_123_456_7e-300;
        let e = ArcEstimate {
            weight: 10.0 / 3.0,
            weight2: 1.0,
            mean: [long; 3],
            // Variances of 17 digits with an exponent too.
            m2: [2.345_678_901_234_567e-290; 3],
            count: u64::MAX,
            rejected: 0,
            consecutive_rejected: 0,
            seconds: 1.234_567_890_123_456_7e-300,
            prior_only: false,
        };
        l.arcs = (0..l.n * l.n)
            .map(|i| (i / l.n != i % l.n).then_some(e))
            .collect();
        let dir = std::env::temp_dir().join(format!("softgait-learn-full-{}", std::process::id()));
        let path = l.save(&dir).unwrap();
        let size = std::fs::metadata(&path).unwrap().len();
        eprintln!("8 limbs, 65280 arcs, longest cells: {size} bytes");
        assert!(size > 14 << 20 && size <= MAX_LEARNED_FILE_BYTES, "{size}");
        let mut back = Learner::new(model, &cfg());
        assert!(back.load(&dir).unwrap());
        assert_eq!(back.get(3, 200).unwrap().count, u64::MAX);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn forgetting_follows_a_changed_surface() {
        let model = Model::sma(3).unwrap();
        let mut l = Learner::new(
            model,
            &LearningConfig {
                forgetting: 0.8,
                outlier_sigma: 1e9,
                ..cfg()
            },
        );
        for _ in 0..50 {
            l.observe(&obs(0, 3, pose(0.0, 0.0, 0.0), pose(1.0, 0.0, 0.0)));
        }
        for _ in 0..20 {
            l.observe(&obs(0, 3, pose(0.0, 0.0, 0.0), pose(2.0, 0.0, 0.0)));
        }
        let m = l.get(0, 3).unwrap().mean[0];
        // 0.8^20 ~ 1 %: the old surface is nearly forgotten.
        assert!(m > 1.98 && m < 2.0, "{m}");
    }

    #[test]
    fn exploration_covers_every_arc_k_times() {
        let model = Model::sma(3).unwrap();
        let graph = Graph::complete(model);
        let g = exploration_gait(&graph, 3, Some(5)).unwrap();
        assert_eq!(g.len(), 56 * 3);
        assert_eq!(g.start(), model.state(5).ok());
        let c = g.circulation();
        for t in graph.transitions() {
            assert_eq!(c.uses(t), 3);
        }
        // With limb 2 stuck: only the 4 remaining states, 12 arcs.
        let stuck = model.stuck_limb(2, 0).unwrap();
        let g2 =
            exploration_gait(&Graph::complete(model).with_stuck_limb(stuck), 1, Some(2)).unwrap();
        assert_eq!(g2.len(), 12);
        assert!(g2.walk().iter().all(|s| s.index() & 0b010 == 0));
    }

    /// A covering gait's checks: a closed walk on the graph from `start`, every demanded arc
    /// at least as often as demanded; returns its length.
    fn check_covering(graph: &Graph, demand: &Circulation, start: usize) -> usize {
        let g = covering_gait(graph, demand, Some(start)).unwrap();
        assert_eq!(g.start().map(|s| s.index()), Some(start), "{:?}", g.walk());
        assert!(g.transitions().all(|t| graph.contains(t)));
        let c = g.circulation();
        for (t, k) in demand.iter() {
            assert!(c.uses(t) >= k, "{t:?}: {} of {k}", c.uses(t));
        }
        g.len()
    }

    /// The lower bound on the connecting arcs, counted independently of the construction:
    /// each part (with the start as a part of its own when off the demand) must be left by as
    /// many extra arcs as its states are entered more than left, and by at least one when there
    /// are several parts.
    fn connecting_lower_bound(demand: &Circulation, start: State) -> usize {
        let mut parts = demand.components();
        if !parts.iter().any(|p| p.contains(&start)) {
            parts.push(vec![start]);
        }
        let surplus = |part: &Vec<State>| -> usize {
            part.iter()
                .map(|&s| {
                    let into: i64 = demand
                        .iter()
                        .filter(|(t, _)| t.to == s)
                        .map(|(_, k)| i64::from(k))
                        .sum();
                    let out: i64 = demand
                        .iter()
                        .filter(|(t, _)| t.from == s)
                        .map(|(_, k)| i64::from(k))
                        .sum();
                    (into - out).max(0) as usize
                })
                .sum()
        };
        let several = parts.len() > 1;
        parts
            .iter()
            .map(|p| {
                if several {
                    surplus(p).max(1)
                } else {
                    surplus(p)
                }
            })
            .sum()
    }

    #[test]
    fn the_covering_walk_of_every_arc_is_the_full_lap() {
        let model = Model::sma(3).unwrap();
        let graph = Graph::complete(model);
        let l = Learner::new(model, &cfg());
        let missing = l.missing(&graph, 3);
        assert_eq!(missing.len(), 56 * 3);
        assert_eq!(check_covering(&graph, &missing, 5), 56 * 3);
        assert_eq!(
            covering_gait(&graph, &missing, Some(5)).unwrap(),
            exploration_gait(&graph, 3, Some(5)).unwrap()
        );
        assert!(
            covering_gait(&graph, &Circulation::new(), Some(5))
                .unwrap()
                .is_empty()
        );
    }

    #[test]
    fn after_a_lap_that_lost_two_arcs_only_they_are_walked_again() {
        // Issue 13 item 2: the lap from 000 lost its last two arcs, 110 -> 111 -> 000, and the
        // robot is heading to 001 (the lap's second state) when the supervisor re-plans.
        let model = Model::sma(3).unwrap();
        let graph = Graph::complete(model);
        let mut l = Learner::new(model, &cfg());
        for t in graph.transitions() {
            let (a, b) = (t.from.index() as u16, t.to.index() as u16);
            if (a, b) != (0b110, 0b111) && (a, b) != (0b111, 0) {
                l.observe(&obs(a, b, pose(0.0, 0.0, 0.0), pose(1.0, 0.0, 0.0)));
            }
        }
        assert_eq!(l.coverage(&graph, 1), (54, 56));
        let missing = l.missing(&graph, 1);
        assert_eq!(missing.len(), 2);
        // 001 -> 110 -> 111 -> 000 -> 001: the two arcs and two connecting ones (the minimum:
        // 001 is off the missing arcs, so it must be left once and the arcs' part entered once).
        let g = covering_gait(&graph, &missing, Some(0b001)).unwrap();
        let walk: Vec<usize> = g.walk().iter().map(|s| s.index()).collect();
        assert_eq!(walk, [0b001, 0b110, 0b111, 0b000, 0b001]);
        // Twice as many samples asked for: each missing arc twice, the rest once.
        let missing2 = l.missing(&graph, 2);
        assert_eq!(missing2.len(), 54 + 2 * 2);
        let n = check_covering(&graph, &missing2, 0);
        assert_eq!(
            n,
            missing2.len() + connecting_lower_bound(&missing2, model.state(0).unwrap())
        );
        // A prior counts for nothing: a seeded learner still has everything to explore.
        let mut seeded = Learner::new(model, &cfg());
        seeded.seed(&l.rewards(), 1.0).unwrap();
        assert_eq!(seeded.missing(&graph, 1).len(), 56);
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]
        /// Whatever arcs are missing, and from wherever, the covering walk covers them with the
        /// fewest connecting arcs there can be; on the graph of a stuck limb too.
        #[test]
        fn the_covering_walk_is_minimal(
            uses in proptest::collection::vec(proptest::prop_oneof![
                4 => proptest::strategy::Just(0u32), 1 => 1u32..4], 64),
            start in 0usize..8,
            stuck in proptest::option::of(1usize..=3),
        ) {
            let model = Model::sma(3).unwrap();
            let mut graph = Graph::complete(model);
            if let Some(k) = stuck {
                graph.apply_stuck_limb(model.stuck_limb(k, 0).unwrap());
            }
            let mut demand = Circulation::new();
            for t in graph.transitions() {
                demand.add(t, uses[t.from.index() * 8 + t.to.index()]);
            }
            let s = model.state(start).unwrap();
            proptest::prop_assume!(graph.contains_state(s));
            let n = if demand.is_empty() { 0 } else { check_covering(&graph, &demand, start) };
            let want = if demand.is_empty() { 0 } else {
                demand.len() + connecting_lower_bound(&demand, s)
            };
            proptest::prop_assert_eq!(n, want);
        }
    }

    #[test]
    fn persists_atomically_and_reloads() {
        let dir = std::env::temp_dir().join(format!("softgait-learn-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let model = Model::sma(3).unwrap();
        let mut l = Learner::new(
            model,
            &LearningConfig {
                forgetting: 0.9,
                ..cfg()
            },
        );
        for i in 0..6 {
            let x = 1.0 + 0.01 * f64::from(i);
            l.observe(&obs(2, 5, pose(0.0, 0.0, 0.0), pose(x, 0.5, 3.0)));
        }
        let prior = Rewards::from_csv(
            &std::fs::read_to_string(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../examples/paper-rewards.csv"
            ))
            .unwrap(),
            model,
        )
        .unwrap();
        l.seed(&prior, 3.0).unwrap();
        assert!(l.complete_on(&Graph::complete(model)));
        assert_eq!(l.coverage(&Graph::complete(model), 1), (1, 56));
        let path = l.save(&dir).unwrap();
        let mut back = Learner::new(model, &cfg());
        assert!(back.load(&dir).unwrap());
        let (a, b) = (l.get(2, 5).unwrap(), back.get(2, 5).unwrap());
        assert_eq!(a.count, b.count);
        for c in 0..3 {
            assert!((a.mean[c] - b.mean[c]).abs() < 1e-12);
            assert!((a.variance()[c] - b.variance()[c]).abs() < 1e-12);
        }
        assert!(back.get(1, 7).unwrap().prior_only);
        assert_eq!(
            back.rewards().mean(Transition::new(
                model.state(1).unwrap(),
                model.state(7).unwrap()
            )),
            Some(Reward::new(3.5, 0.5, 0.0))
        );
        // No temporary file is left behind.
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
        // A corrupt file is an error naming line and field, not a panic.
        let text = std::fs::read_to_string(&path)
            .unwrap()
            .replacen("000,001,0,", "000,001,zz,", 1);
        std::fs::write(&path, text).unwrap();
        let e = back.load(&dir).unwrap_err().to_string();
        assert!(e.contains(":2: field `dx`"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
