//! Step 3, learning: each transition's reward R_i = [dx, dy, dtheta], the robot-frame
//! displacement it produces on this surface, with the statistics of the samples behind it.
//!
//! CSV form (the paper's table in `examples/paper-rewards.csv`):
//! ```text
//! from,to,dx,dy,dtheta
//! 000,001,0,0,0
//! ```
//! [`Rewards::to_csv_with_stats`] adds `count,var_dx,var_dy,var_dtheta`; both forms read back. A
//! row without a count is taken as one sample (count 1, variance unknown).

use crate::graph::{Graph, Transition};
use crate::model::{Model, ModelError, State};
use std::fmt::Write as _;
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

/// Errors reading a reward (or transition time) table. Each names its line and field.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CsvError {
    #[error("the table is empty: expected the header `{expected}`")]
    Empty { expected: String },
    #[error("line {line}: the header must be `{expected}`, found `{found}`")]
    Header {
        line: usize,
        expected: String,
        found: String,
    },
    #[error("line {line}: expected {expected} fields, found {found}")]
    FieldCount {
        line: usize,
        expected: usize,
        found: usize,
    },
    #[error("line {line}, field `{field}`: {problem}")]
    Field {
        line: usize,
        field: String,
        problem: String,
    },
    #[error("line {line}: duplicate arc {from}->{to} (first given on line {first})")]
    Duplicate {
        line: usize,
        first: usize,
        from: String,
        to: String,
    },
    #[error(
        "line {line}: arc {from}->{to}: {field} = {value} is beyond what one transition can do (|{field}| <= {})",
        field_limit(field)
    )]
    OutOfRange {
        line: usize,
        from: String,
        to: String,
        field: String,
        value: String,
    },
    #[error("missing arc {from}->{to}: no line gives it ({missing} arcs missing in all)")]
    Missing {
        from: String,
        to: String,
        missing: usize,
    },
}

fn field_limit(field: &str) -> f64 {
    if field == "dtheta" {
        MAX_ROTATION_DEG
    } else {
        MAX_DISPLACEMENT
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

const HEADER: [&str; 5] = ["from", "to", "dx", "dy", "dtheta"];
const STATS_HEADER: [&str; 4] = ["count", "var_dx", "var_dy", "var_dtheta"];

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

    /// Reads a complete table for `model`: every one of its n(n-1) transitions exactly once.
    pub fn from_csv(text: &str, model: Model) -> Result<Rewards, CsvError> {
        let table = Table::parse(text, &HEADER, &STATS_HEADER)?;
        let mut rewards = Rewards::new(model);
        let mut first_line = vec![0usize; model.state_count() * model.state_count()];
        for row in &table.rows {
            let from = row.state(0, "from", &model)?;
            let to = row.state(1, "to", &model)?;
            if from == to {
                return Err(row.field_error(1, "to", "an arc must change state (from = to)"));
            }
            let slot = from.index() * model.state_count() + to.index();
            if first_line[slot] != 0 {
                return Err(CsvError::Duplicate {
                    line: row.line,
                    first: first_line[slot],
                    from: model.format_state(from),
                    to: model.format_state(to),
                });
            }
            first_line[slot] = row.line;
            let mean = Reward::new(
                row.number(2, "dx")?,
                row.number(3, "dy")?,
                row.number(4, "dtheta")?,
            );
            if let Some((c, _)) = mean.out_of_range() {
                let i = 2 + c as usize;
                return Err(CsvError::OutOfRange {
                    line: row.line,
                    from: model.format_state(from),
                    to: model.format_state(to),
                    field: HEADER[i].to_string(),
                    value: row.text(i).to_string(),
                });
            }
            let stats = if table.with_stats {
                let count = row.count(5, "count")?;
                let var = Reward::new(
                    row.number(6, "var_dx")?,
                    row.number(7, "var_dy")?,
                    row.number(8, "var_dtheta")?,
                );
                ArcStats::with_variance(mean, count, var)
            } else {
                ArcStats::from_mean(mean, 1)
            };
            rewards.arcs[slot] = Some(stats);
        }
        missing_check(&model, &first_line)?;
        Ok(rewards)
    }

    /// Reads a complete table whose robot follows from the table: the number of limbs from the
    /// width of the first state, `behaviours` given (2 for SMA limbs).
    pub fn from_csv_inferred(text: &str, behaviours: usize) -> Result<Rewards, CsvError> {
        let table = Table::parse(text, &HEADER, &STATS_HEADER)?;
        let first = table.rows.first().ok_or_else(|| CsvError::Empty {
            expected: HEADER.join(","),
        })?;
        let width = first.fields.first().map(|f| f.chars().count()).unwrap_or(0);
        let model = Model::new(width, behaviours)
            .map_err(|e| first.field_error(0, "from", &e.to_string()))?;
        Rewards::from_csv(text, model)
    }

    /// The mean rewards, header `from,to,dx,dy,dtheta`, rows in state order.
    pub fn to_csv(&self) -> String {
        let mut out = HEADER.join(",");
        out.push('\n');
        for (t, s) in self.iter() {
            let m = s.mean();
            let _ = writeln!(
                out,
                "{},{},{},{},{}",
                self.model.format_state(t.from),
                self.model.format_state(t.to),
                m.dx,
                m.dy,
                m.dtheta
            );
        }
        out
    }

    /// As [`Rewards::to_csv`], plus each transition's sample count and variance (0 while fewer
    /// than two samples).
    pub fn to_csv_with_stats(&self) -> String {
        let mut out = HEADER.join(",");
        out.push(',');
        out.push_str(&STATS_HEADER.join(","));
        out.push('\n');
        for (t, s) in self.iter() {
            let m = s.mean();
            let v = s.variance().unwrap_or(Reward::ZERO);
            let _ = writeln!(
                out,
                "{},{},{},{},{},{},{},{},{}",
                self.model.format_state(t.from),
                self.model.format_state(t.to),
                m.dx,
                m.dy,
                m.dtheta,
                s.count(),
                v.dx,
                v.dy,
                v.dtheta
            );
        }
        out
    }
}

fn missing_check(model: &Model, first_line: &[usize]) -> Result<(), CsvError> {
    let n = model.state_count();
    let missing: Vec<usize> = (0..n * n)
        .filter(|&i| i / n != i % n && first_line[i] == 0)
        .collect();
    match missing.first() {
        None => Ok(()),
        Some(&i) => Err(CsvError::Missing {
            from: model.format_state(State::from_index_unchecked(i / n)),
            to: model.format_state(State::from_index_unchecked(i % n)),
            missing: missing.len(),
        }),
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

    pub fn from_csv(text: &str, model: Model) -> Result<TransitionTimes, CsvError> {
        let table = Table::parse(text, &["from", "to", "seconds"], &[])?;
        let n = model.state_count();
        let mut times = TransitionTimes::uniform(model, 0.0);
        let mut first_line = vec![0usize; n * n];
        for row in &table.rows {
            let from = row.state(0, "from", &model)?;
            let to = row.state(1, "to", &model)?;
            if from == to {
                return Err(row.field_error(1, "to", "an arc must change state (from = to)"));
            }
            let slot = from.index() * n + to.index();
            if first_line[slot] != 0 {
                return Err(CsvError::Duplicate {
                    line: row.line,
                    first: first_line[slot],
                    from: model.format_state(from),
                    to: model.format_state(to),
                });
            }
            first_line[slot] = row.line;
            let s = row.number(2, "seconds")?;
            if s <= 0.0 {
                return Err(row.field_error(2, "seconds", &format!("`{s}` is not positive")));
            }
            times.seconds[slot] = s;
        }
        missing_check(&model, &first_line)?;
        Ok(times)
    }
}

/// A parsed CSV table: a fixed header, optionally followed by extra columns that must then all
/// be present; blank lines and lines starting with `#` are skipped.
struct Table {
    rows: Vec<Row>,
    with_stats: bool,
}

struct Row {
    line: usize,
    fields: Vec<String>,
}

impl Table {
    fn parse(text: &str, header: &[&str], optional: &[&str]) -> Result<Table, CsvError> {
        // A byte-order mark (spreadsheets write one) is not part of the header.
        let mut lines = text
            .trim_start_matches('\u{feff}')
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
        let expected = header.join(",");
        let (hline, htext) = lines.next().ok_or_else(|| CsvError::Empty {
            expected: expected.clone(),
        })?;
        let found: Vec<String> = htext.split(',').map(|f| f.trim().to_string()).collect();
        let with_stats = if found == header {
            false
        } else if !optional.is_empty()
            && found.len() == header.len() + optional.len()
            && found[..header.len()] == *header
            && found[header.len()..] == *optional
        {
            true
        } else {
            let expected = if optional.is_empty() {
                expected
            } else {
                format!("{expected}` or `{expected},{}", optional.join(","))
            };
            return Err(CsvError::Header {
                line: hline,
                expected,
                found: htext.to_string(),
            });
        };
        let width = header.len() + if with_stats { optional.len() } else { 0 };
        let mut rows = Vec::new();
        for (line, l) in lines {
            let fields: Vec<String> = l.split(',').map(|f| f.trim().to_string()).collect();
            if fields.len() != width {
                return Err(CsvError::FieldCount {
                    line,
                    expected: width,
                    found: fields.len(),
                });
            }
            rows.push(Row { line, fields });
        }
        Ok(Table { rows, with_stats })
    }
}

impl Row {
    fn field_error(&self, _i: usize, field: &str, problem: &str) -> CsvError {
        CsvError::Field {
            line: self.line,
            field: field.to_string(),
            problem: problem.to_string(),
        }
    }

    fn text(&self, i: usize) -> &str {
        self.fields.get(i).map(String::as_str).unwrap_or("")
    }

    fn state(&self, i: usize, field: &str, model: &Model) -> Result<State, CsvError> {
        model.parse_state(self.text(i)).map_err(|e| {
            let problem = match e {
                ModelError::WrongWidth { text, found, limbs } => {
                    format!("state `{text}` has {found} digits, expected {limbs} (one per limb)")
                }
                ModelError::BadDigit {
                    text,
                    limb,
                    digit,
                    max,
                } => format!("state `{text}`: limb {limb} has `{digit}`, not a behaviour 0..{max}"),
                other => other.to_string(),
            };
            self.field_error(i, field, &problem)
        })
    }

    fn number(&self, i: usize, field: &str) -> Result<f64, CsvError> {
        let t = self.text(i);
        let v: f64 = t
            .parse()
            .map_err(|_| self.field_error(i, field, &format!("`{t}` is not a number")))?;
        if !v.is_finite() {
            return Err(self.field_error(i, field, &format!("`{t}` is not a finite number")));
        }
        Ok(v)
    }

    fn count(&self, i: usize, field: &str) -> Result<u64, CsvError> {
        let t = self.text(i);
        t.parse().map_err(|_| {
            self.field_error(i, field, &format!("`{t}` is not a whole number of samples"))
        })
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
        assert_eq!(Rewards::from_csv(&r.to_csv(), m).unwrap(), r);
        assert_eq!(Rewards::from_csv(&r.to_csv_with_stats(), m).unwrap(), r);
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
        assert!(matches!(e, CsvError::Header { line: 1, .. }));
        let e = Rewards::from_csv(&replace_line(4, "000,011,0,0"), m).unwrap_err();
        assert_eq!(e.to_string(), "line 4: expected 5 fields, found 4");
        assert!(matches!(
            Rewards::from_csv("", m),
            Err(CsvError::Empty { .. })
        ));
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
