//! Step 3, learning: each transition's reward R_i = [dx, dy, dtheta], the robot-frame
//! displacement it produces on this surface, with the statistics of the samples behind it.
//!
//! CSV form (the paper's table in `examples/paper-rewards.csv`), read and written by [`csv`]:
//! ```text
//! from,to,dx,dy,dtheta
//! 000,001,0,0,0
//! ```
//! [`Rewards::to_csv_with_stats`] adds `count,var_dx,var_dy,var_dtheta`; the daemon's learned
//! table adds `weight,seconds` too. All three forms read back. A row without a count is taken as
//! one sample (count 1, variance unknown).

pub mod csv;

use self::csv::{ArcReader, ArcRow, Columns, PLANNER_LIMIT, Records, Seen};
pub use self::csv::{CsvError, CsvProblem};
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

    /// Reads a complete table for `model`: every one of its n(n-1) transitions exactly once, in
    /// any of the three column sets of [`csv`] (the learner's `weight,seconds` are not kept).
    pub fn from_csv(text: &str, model: Model) -> Result<Rewards, CsvError> {
        let mut reader = ArcReader::new(text, model, &Columns::ALL)?;
        let mut rewards = Rewards::new(model);
        for row in &mut reader {
            let row = row?;
            let slot = rewards.slot(row.transition);
            // The reader gives only transitions of `model`, so the slot exists.
            if let Some(i) = slot {
                rewards.arcs[i] = Some(ArcStats::with_variance(row.mean, row.count, row.variance));
            }
        }
        reader.check_complete()?;
        Ok(rewards)
    }

    /// Reads a complete table whose robot follows from the table: the number of limbs from the
    /// width of the first state, `behaviours` given (2 for SMA limbs).
    pub fn from_csv_inferred(text: &str, behaviours: usize) -> Result<Rewards, CsvError> {
        let headers: Vec<&[&str]> = Columns::ALL.iter().map(|c| c.names()).collect();
        let (mut records, _) = Records::open(text, &headers)?;
        let first = records.next().ok_or_else(|| CsvError {
            line: None,
            field: None,
            problem: CsvProblem::Empty {
                expected: format!("`{}`", Columns::Means.header()),
            },
        })??;
        let width = first.text(0).chars().count();
        let model = Model::new(width, behaviours)
            .map_err(|source| first.error("from", CsvProblem::Model { source }))?;
        Rewards::from_csv(text, model)
    }

    fn rows(&self) -> impl Iterator<Item = ArcRow> + '_ {
        self.iter().map(|(t, s)| ArcRow {
            count: s.count(),
            variance: s.variance().unwrap_or(Reward::ZERO),
            weight: s.count() as f64,
            ..ArcRow::mean(t, s.mean())
        })
    }

    /// The mean rewards, header `from,to,dx,dy,dtheta`, rows in state order. An error (naming
    /// the arc's line and field) for a table [`Rewards::from_csv`] would refuse row by row: a
    /// reward beyond [`MAX_DISPLACEMENT`] or [`MAX_ROTATION_DEG`], or more than
    /// [`csv::MAX_CSV_BYTES`] of text. A table missing arcs is written: it is what is known.
    pub fn to_csv(&self) -> Result<String, CsvError> {
        csv::write(self.model, Columns::Means, PLANNER_LIMIT, self.rows())
    }

    /// As [`Rewards::to_csv`], plus each transition's sample count and variance (0 while fewer
    /// than two samples).
    pub fn to_csv_with_stats(&self) -> Result<String, CsvError> {
        csv::write(self.model, Columns::Stats, PLANNER_LIMIT, self.rows())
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

    /// Reads `from,to,seconds`: every transition of `model` once, each time positive.
    pub fn from_csv(text: &str, model: Model) -> Result<TransitionTimes, CsvError> {
        let (records, _) = Records::open(text, &[&["from", "to", "seconds"]])?;
        let n = model.state_count();
        let mut times = TransitionTimes::uniform(model, 0.0);
        let mut seen = Seen::new(model);
        for row in records {
            let row = row?;
            let t = row.transition(&model)?;
            seen.add(&row, t)?;
            let s = row.number(2, "seconds")?;
            if s <= 0.0 {
                return Err(row.error(
                    "seconds",
                    CsvProblem::NotPositive {
                        text: row.text(2).to_string(),
                    },
                ));
            }
            times.seconds[t.from.index() * n + t.to.index()] = s;
        }
        seen.complete()?;
        Ok(times)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER: &str = include_str!("../../examples/paper-rewards.csv");

    fn model() -> Model {
        Model::sma(3).unwrap()
    }

    fn t(m: &Model, a: &str, b: &str) -> Transition {
        Transition::new(m.parse_state(a).unwrap(), m.parse_state(b).unwrap())
    }

    #[test]
    fn reads_the_papers_table() {
        let r = Rewards::from_csv_inferred(PAPER, 2).unwrap();
        let m = r.model();
        assert_eq!(m.limbs(), 3);
        assert_eq!(r.iter().count(), 56);
        assert_eq!(
            r.mean(t(&m, "001", "111")).unwrap(),
            Reward::new(3.5, 0.5, 0.0)
        );
        assert_eq!(r.get(t(&m, "001", "111")).unwrap().count(), 1);
        // Round trip through both CSV forms.
        assert_eq!(Rewards::from_csv(&r.to_csv().unwrap(), m).unwrap(), r);
        assert_eq!(
            Rewards::from_csv(&r.to_csv_with_stats().unwrap(), m).unwrap(),
            r
        );
        // Windows line ends and a byte-order mark read the same.
        let crlf = format!("\u{feff}{}", PAPER.replace('\n', "\r\n"));
        assert_eq!(Rewards::from_csv(&crlf, m).unwrap(), r);
    }

    fn replace_line(line: usize, new: &str) -> String {
        PAPER
            .lines()
            .enumerate()
            .map(|(i, l)| if i + 1 == line { new } else { l })
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn errors_name_line_and_field() {
        let m = model();
        let e = Rewards::from_csv(&replace_line(5, "000,100,abc,0,0"), m).unwrap_err();
        assert_eq!(e.to_string(), "line 5, field `dx`: `abc` is not a number");
        let e = Rewards::from_csv(&replace_line(7, "000,110,0,NaN,5"), m).unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 7, field `dy`: `NaN` is not a finite number"
        );
        let e = Rewards::from_csv(&replace_line(3, "000,0010,0,0,0"), m).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("line 3, field `to`: state `0010` has 4 digits"),
            "{e}"
        );
        let e = Rewards::from_csv(&replace_line(9, "021,000,0,0,0"), m).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("line 9, field `from`: state `021`: limb 2 has `2`"),
            "{e}"
        );
        // Line 3 is 000,010: repeating 000,001 there duplicates line 2 and leaves 000,010 missing.
        let e = Rewards::from_csv(&replace_line(3, "000,001,1,1,1"), m).unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 3: duplicate arc 000->001 (first given on line 2)"
        );
        let e = Rewards::from_csv(&replace_line(3, "# dropped"), m).unwrap_err();
        assert_eq!(
            e.to_string(),
            "missing arc 000->010: no line gives it (1 arcs missing in all)"
        );
        let e = Rewards::from_csv(&replace_line(1, "from,to,x,y,theta"), m).unwrap_err();
        assert!(matches!(e.problem, CsvProblem::Header { .. }), "{e}");
        assert_eq!(e.line, Some(1));
        let e = Rewards::from_csv(&replace_line(4, "000,011,0,0"), m).unwrap_err();
        assert_eq!(e.to_string(), "line 4: expected 5 fields, found 4");
        let e = Rewards::from_csv("", m).unwrap_err();
        assert!(matches!(e.problem, CsvProblem::Empty { .. }), "{e}");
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
    fn a_table_with_quoted_cells_reads_as_the_plain_one() {
        // As a spreadsheet saves it: every cell quoted, so `000` keeps its leading zeros.
        let quoted: String = PAPER
            .lines()
            .map(|l| {
                if l.starts_with('#') || l.trim().is_empty() {
                    format!("{l}\n")
                } else {
                    let cells: Vec<String> = l.split(',').map(|c| format!("\"{c}\"")).collect();
                    format!("{}\n", cells.join(","))
                }
            })
            .collect();
        assert!(quoted.contains("\"000\",\"001\""), "{quoted}");
        let plain = Rewards::from_csv_inferred(PAPER, 2).unwrap();
        assert_eq!(Rewards::from_csv_inferred(&quoted, 2).unwrap(), plain);
        assert_eq!(Rewards::from_csv(&quoted, plain.model()).unwrap(), plain);
    }

    #[test]
    fn line_numbers_count_blank_and_comment_lines() {
        let m = model();
        let text = PAPER.replacen("000,010,0,0,0", "\n# a note\n\n000,010,zz,0,0", 1);
        let e = Rewards::from_csv(&text, m).unwrap_err();
        assert_eq!(e.to_string(), "line 6, field `dx`: `zz` is not a number");
        let e = TransitionTimes::from_csv(
            "\n# times\nfrom,to,seconds\n\n00,01,x\n",
            Model::sma(2).unwrap(),
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 5, field `seconds`: `x` is not a number"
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

    #[test]
    fn transition_times() {
        let m = Model::sma(2).unwrap();
        let mut text = String::from("from,to,seconds\n");
        for a in m.states() {
            for b in m.states() {
                if a != b {
                    text.push_str(&format!(
                        "{},{},{}\n",
                        m.format_state(a),
                        m.format_state(b),
                        1 + a.index()
                    ));
                }
            }
        }
        let times = TransitionTimes::from_csv(&text, m).unwrap();
        assert_eq!(times.get(t(&m, "10", "00")), Some(3.0));
        let bad = text.replace("10,00,3", "10,00,-3");
        let e = TransitionTimes::from_csv(&bad, m).unwrap_err();
        assert!(e.to_string().contains("field `seconds`"), "{e}");
    }
}
