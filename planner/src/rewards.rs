//! Step 3, learning: each transition's reward R_i = [dx, dy, dtheta], the robot-frame
//! displacement it produces on this surface, with the statistics of the samples behind it.
//!
//! CSV form (the paper's table in `examples/paper-rewards.csv`), read and written by the codec
//! in [`csv`]:
//! ```text
//! from,to,dx,dy,dtheta
//! 000,001,0,0,0
//! ```
//! [`Rewards::to_csv_with_stats`] adds `count,var_dx,var_dy,var_dtheta`; the daemon's learned
//! table adds `weight,seconds` too. All three forms read back. A row without a count is taken as
//! one sample (count 1, variance unknown).

// The CSV forms of `Rewards` and `TransitionTimes` live in the codec, which uses this module's
// types (and not the other way round). Behind the default feature `csv`, so a crate that only
// runs gaits (the daemon's real-time core) does not take the csv crate and its serde.
#[cfg(feature = "csv")]
pub mod csv;

use crate::graph::{Graph, Transition};
use crate::model::{Model, State};
use thiserror::Error;

/// A transition reward, or the summed reward J(L) of a gait.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Reward {
    pub dx: f64,
    pub dy: f64,
    pub dtheta: f64,
}

/// The most |dx| or |dy| one transition can produce, in the table's length unit (1 km in mm):
/// far beyond any soft robot's step, and small enough that sums over [`crate::MAX_L_MAX`]
/// transitions stay well inside what the solvers handle (a table with dx = 1e308 made microlp
/// panic).
pub const MAX_DISPLACEMENT: f64 = 1e6;

/// The most |dtheta| one transition can produce, in degrees (learned headings are wrapped to
/// (-180, 180] degrees per transition).
pub const MAX_ROTATION_DEG: f64 = 360.0;

/// One component of a reward: x, y or theta.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Component {
    X,
    Y,
    Theta,
}

impl Component {
    pub const ALL: [Component; 3] = [Component::X, Component::Y, Component::Theta];

    pub fn name(self) -> &'static str {
        match self {
            Component::X => "x",
            Component::Y => "y",
            Component::Theta => "theta",
        }
    }
}

impl Reward {
    pub const ZERO: Reward = Reward {
        dx: 0.0,
        dy: 0.0,
        dtheta: 0.0,
    };

    pub fn new(dx: f64, dy: f64, dtheta: f64) -> Reward {
        Reward { dx, dy, dtheta }
    }

    pub fn get(&self, c: Component) -> f64 {
        match c {
            Component::X => self.dx,
            Component::Y => self.dy,
            Component::Theta => self.dtheta,
        }
    }

    pub fn is_finite(&self) -> bool {
        self.dx.is_finite() && self.dy.is_finite() && self.dtheta.is_finite()
    }

    /// The most one transition can move a component: [`MAX_DISPLACEMENT`] for x and y,
    /// [`MAX_ROTATION_DEG`] for theta.
    pub fn limit(c: Component) -> f64 {
        match c {
            Component::X | Component::Y => MAX_DISPLACEMENT,
            Component::Theta => MAX_ROTATION_DEG,
        }
    }

    /// The first component that is not finite or beyond what one transition can do, with its
    /// value; None for a physically possible reward.
    pub fn out_of_range(&self) -> Option<(Component, f64)> {
        Component::ALL.into_iter().find_map(|c| {
            let v = self.get(c);
            (v.is_nan() || v.abs() > Reward::limit(c)).then_some((c, v))
        })
    }

    fn map2(self, o: Reward, f: impl Fn(f64, f64) -> f64) -> Reward {
        Reward::new(f(self.dx, o.dx), f(self.dy, o.dy), f(self.dtheta, o.dtheta))
    }
}

impl std::ops::Add for Reward {
    type Output = Reward;
    fn add(self, o: Reward) -> Reward {
        self.map2(o, |a, b| a + b)
    }
}

impl std::ops::AddAssign for Reward {
    fn add_assign(&mut self, o: Reward) {
        *self = *self + o;
    }
}

impl std::ops::Sub for Reward {
    type Output = Reward;
    fn sub(self, o: Reward) -> Reward {
        self.map2(o, |a, b| a - b)
    }
}

impl std::ops::Mul<f64> for Reward {
    type Output = Reward;
    fn mul(self, k: f64) -> Reward {
        Reward::new(self.dx * k, self.dy * k, self.dtheta * k)
    }
}

/// What is known about one transition's reward: the running mean of its samples, their number
/// and (Welford's) sum of squared deviations, from which the variance follows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArcStats {
    mean: Reward,
    count: u64,
    m2: Reward,
}

impl ArcStats {
    /// A reward known as a mean of `count` samples of unknown spread.
    pub fn from_mean(mean: Reward, count: u64) -> ArcStats {
        ArcStats {
            mean,
            count,
            m2: Reward::ZERO,
        }
    }

    /// A mean with the sample variance of its `count` samples.
    pub fn with_variance(mean: Reward, count: u64, variance: Reward) -> ArcStats {
        let k = count.saturating_sub(1) as f64;
        ArcStats {
            mean,
            count,
            m2: variance * k,
        }
    }

    pub fn mean(&self) -> Reward {
        self.mean
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// The sample variance of each component, once there are two samples or more.
    pub fn variance(&self) -> Option<Reward> {
        (self.count >= 2).then(|| self.m2 * (1.0 / (self.count - 1) as f64))
    }

    /// Adds one observed sample (Welford's update: exact running mean and variance).
    pub fn record(&mut self, sample: Reward) {
        self.count += 1;
        let n = self.count as f64;
        let delta = sample - self.mean;
        self.mean += delta * (1.0 / n);
        let delta2 = sample - self.mean;
        self.m2 += delta.map2(delta2, |a, b| a * b);
    }

    /// Adds one sample but weighs the past as at most `window` samples, so the mean keeps
    /// following a surface that changes (an exponential moving average once the window is full).
    pub fn record_windowed(&mut self, sample: Reward, window: u64) {
        let window = window.max(2);
        if self.count < window {
            self.record(sample);
            return;
        }
        let alpha = 1.0 / window as f64;
        let delta = sample - self.mean;
        self.mean += delta * alpha;
        let k = (window - 1) as f64;
        let var = self.m2 * (1.0 / k);
        let var = (var + delta.map2(delta, |a, b| a * b * alpha)) * (1.0 - alpha);
        self.m2 = var * k;
        self.count = window;
    }
}

/// Errors updating rewards.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum RewardsError {
    #[error("transition {0} is not a transition of this robot")]
    NotATransition(String),
    #[error("reward sample for {0} is not finite")]
    NotFinite(String),
}

/// The reward matrix R: per transition, its reward statistics (or nothing yet).
#[derive(Debug, Clone, PartialEq)]
pub struct Rewards {
    model: Model,
    // Indexed from * n + to; None for an arc never measured (and for the diagonal).
    arcs: Vec<Option<ArcStats>>,
}

impl Rewards {
    /// No transition measured yet.
    pub fn new(model: Model) -> Rewards {
        let n = model.state_count();
        Rewards {
            model,
            arcs: vec![None; n * n],
        }
    }

    pub fn model(&self) -> Model {
        self.model
    }

    fn slot(&self, t: Transition) -> Option<usize> {
        let n = self.model.state_count();
        (self.model.contains(t.from) && self.model.contains(t.to) && t.from != t.to)
            .then(|| t.from.index() * n + t.to.index())
    }

    fn name(&self, t: Transition) -> String {
        format!(
            "{}->{}",
            self.model.format_state(t.from),
            self.model.format_state(t.to)
        )
    }

    /// The statistics of a transition, if it has been measured.
    pub fn get(&self, t: Transition) -> Option<&ArcStats> {
        self.slot(t).and_then(|i| self.arcs[i].as_ref())
    }

    /// The mean reward R_i of a transition, if it has been measured.
    pub fn mean(&self, t: Transition) -> Option<Reward> {
        self.get(t).map(|s| s.mean())
    }

    /// Sets a transition's statistics (e.g. restored from a file).
    pub fn set(&mut self, t: Transition, stats: ArcStats) -> Result<(), RewardsError> {
        if !stats.mean().is_finite() {
            return Err(RewardsError::NotFinite(self.name(t)));
        }
        let i = self
            .slot(t)
            .ok_or_else(|| RewardsError::NotATransition(self.name(t)))?;
        self.arcs[i] = Some(stats);
        Ok(())
    }

    /// Forgets a transition's reward.
    pub fn clear(&mut self, t: Transition) {
        if let Some(i) = self.slot(t) {
            self.arcs[i] = None;
        }
    }

    /// Online learning: adds one observed sample of a transition's reward and returns the
    /// updated statistics. `window` = None keeps the exact mean of all samples; Some(w) weighs
    /// the past as at most w samples so that the estimate follows a changing surface.
    pub fn record(
        &mut self,
        t: Transition,
        sample: Reward,
        window: Option<u64>,
    ) -> Result<ArcStats, RewardsError> {
        if !sample.is_finite() {
            return Err(RewardsError::NotFinite(self.name(t)));
        }
        let i = self
            .slot(t)
            .ok_or_else(|| RewardsError::NotATransition(self.name(t)))?;
        let stats = self.arcs[i].get_or_insert(ArcStats::from_mean(sample, 0));
        match window {
            None => stats.record(sample),
            Some(w) => stats.record_windowed(sample, w),
        }
        Ok(*stats)
    }

    /// All measured transitions with their statistics, sorted by (from, to).
    pub fn iter(&self) -> impl Iterator<Item = (Transition, &ArcStats)> + '_ {
        let n = self.model.state_count();
        self.arcs.iter().enumerate().filter_map(move |(i, s)| {
            s.as_ref().map(|s| {
                (
                    Transition::new(
                        State::from_index_unchecked(i / n),
                        State::from_index_unchecked(i % n),
                    ),
                    s,
                )
            })
        })
    }

    /// The transitions of `graph` that have no reward yet.
    pub fn missing(&self, graph: &Graph) -> Vec<Transition> {
        graph
            .transitions()
            .into_iter()
            .filter(|&t| self.get(t).is_none())
            .collect()
    }

    /// The paper's pruning of `graph`: removes every transition whose reward components all
    /// have a magnitude below `threshold` (they hardly move the robot), and every transition
    /// that has no reward at all. Returns the number of transitions removed.
    pub fn prune_below(&self, graph: &mut Graph, threshold: f64) -> usize {
        graph.retain_transitions(|t| {
            self.mean(t).is_some_and(|r| {
                r.dx.abs() >= threshold || r.dy.abs() >= threshold || r.dtheta.abs() >= threshold
            })
        })
    }
}

/// Per-transition durations T_j in seconds, for the time budget t(L) <= t_max.
/// CSV header `from,to,seconds`, every transition of the model once.
#[derive(Debug, Clone, PartialEq)]
pub struct TransitionTimes {
    model: Model,
    seconds: Vec<f64>,
}

impl TransitionTimes {
    /// Every transition takes `seconds`.
    pub fn uniform(model: Model, seconds: f64) -> TransitionTimes {
        let n = model.state_count();
        TransitionTimes {
            model,
            seconds: vec![seconds; n * n],
        }
    }

    pub fn model(&self) -> Model {
        self.model
    }

    /// The time of a transition of this model.
    pub fn get(&self, t: Transition) -> Option<f64> {
        let n = self.model.state_count();
        (self.model.contains(t.from) && self.model.contains(t.to) && t.from != t.to)
            .then(|| self.seconds[t.from.index() * n + t.to.index()])
    }

    /// Sets a transition's time; it must be finite and positive.
    pub fn set(&mut self, t: Transition, seconds: f64) -> bool {
        let n = self.model.state_count();
        let ok = self.model.contains(t.from)
            && self.model.contains(t.to)
            && t.from != t.to
            && seconds.is_finite()
            && seconds > 0.0;
        if ok {
            self.seconds[t.from.index() * n + t.to.index()] = seconds;
        }
        ok
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> Model {
        Model::sma(3).unwrap()
    }

    fn t(m: &Model, a: &str, b: &str) -> Transition {
        Transition::new(m.parse_state(a).unwrap(), m.parse_state(b).unwrap())
    }

    #[test]
    fn pruning_drops_transitions_that_hardly_move() {
        let m = Model::sma(2).unwrap();
        let mut g = Graph::complete(m);
        let mut r = Rewards::new(m);
        for (k, t) in g.transitions().into_iter().enumerate() {
            // Transition k moves k/10 in theta only; one transition has no reward at all.
            if k != 3 {
                let mean = Reward::new(0.0, 0.0, k as f64 / 10.0);
                r.set(t, ArcStats::from_mean(mean, 1)).unwrap();
            }
        }
        // 0.0 .. 0.4 are below 0.45 (k = 0, 1, 2, 4), plus the unmeasured k = 3.
        assert_eq!(r.prune_below(&mut g, 0.45), 5);
        assert_eq!(g.transition_count(), 7);
        assert!(
            g.transitions()
                .iter()
                .all(|&t| r.mean(t).unwrap().dtheta >= 0.45)
        );
    }

    #[test]
    fn online_update_tracks_mean_and_variance() {
        let m = model();
        let mut r = Rewards::new(m);
        let a = t(&m, "000", "111");
        for x in [1.0, 2.0, 3.0, 4.0] {
            r.record(a, Reward::new(x, -x, 0.0), None).unwrap();
        }
        let s = r.get(a).unwrap();
        assert_eq!(s.count(), 4);
        assert!((s.mean().dx - 2.5).abs() < 1e-12);
        assert!((s.mean().dy + 2.5).abs() < 1e-12);
        let v = s.variance().unwrap();
        assert!((v.dx - 5.0 / 3.0).abs() < 1e-12);
        assert!(r.record(a, Reward::new(f64::NAN, 0.0, 0.0), None).is_err());
        assert!(r.record(t(&m, "000", "000"), Reward::ZERO, None).is_err());
        // A windowed estimate follows a surface that changes.
        for _ in 0..200 {
            r.record(a, Reward::new(10.0, 0.0, 0.0), Some(10)).unwrap();
        }
        let s = r.get(a).unwrap();
        assert!((s.mean().dx - 10.0).abs() < 1e-3);
        assert_eq!(s.count(), 10);
    }
}
