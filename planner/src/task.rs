//! The task vocabulary: what a gait should do ([`Objective`]), within which bounds on J(L)
//! ([`Bound`]: `E` for [-E, E], `LO..HI`), and within which length per period (`l_max`
//! transitions or `t_max` seconds). One [`Task`], one [`Task::validate`], for every caller: the
//! daemon's config `[task]` table, the control socket's `task` request, `softgait task` and
//! `softgait plan`. [`crate::PlanRequest::for_task`] turns a task into what the solver runs.
//!
//! Text form ([`FromStr`] and [`Display`](fmt::Display) round-trip): the objective, then
//! `key=value` pairs in any order: `+x eps_y=1 eps_theta=-5..2.5 l_max=15`. With the `serde`
//! feature, the table form: `{"objective":"+x","eps_y":1,"eps_theta":[-5,2.5],"l_max":15}` (a
//! bound is a number e for [-e, e] or a pair [lo, hi]).

use crate::rewards::{Component, Reward};
use std::fmt;
use std::str::FromStr;
use thiserror::Error;

/// The most transitions one period of a gait may have (a task's l_max, and the cap on any gait
/// when only t_max bounds it).
pub const MAX_L_MAX: u32 = 1000;

/// The longest period a time budget may ask for, in seconds (one hour).
pub const MAX_T_MAX_S: f64 = 3600.0;

/// Slack allowed when checking a solution against its bounds (the solvers' feasibility
/// tolerance is about 1e-9 relative).
pub const TOLERANCE: f64 = 1e-6;

/// What the gait should do: move along or against one component of J(L).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Objective {
    PlusX,
    MinusX,
    PlusY,
    MinusY,
    PlusTheta,
    MinusTheta,
}

impl Objective {
    pub const ALL: [Objective; 6] = [
        Objective::PlusX,
        Objective::MinusX,
        Objective::PlusY,
        Objective::MinusY,
        Objective::PlusTheta,
        Objective::MinusTheta,
    ];

    /// The component the objective optimises.
    pub fn component(self) -> Component {
        match self {
            Objective::PlusX | Objective::MinusX => Component::X,
            Objective::PlusY | Objective::MinusY => Component::Y,
            Objective::PlusTheta | Objective::MinusTheta => Component::Theta,
        }
    }

    /// Whether the component is maximised (+) or minimised (-).
    pub fn maximise(self) -> bool {
        matches!(
            self,
            Objective::PlusX | Objective::PlusY | Objective::PlusTheta
        )
    }

    /// "+x", "-theta", ...
    pub fn name(self) -> &'static str {
        match self {
            Objective::PlusX => "+x",
            Objective::MinusX => "-x",
            Objective::PlusY => "+y",
            Objective::MinusY => "-y",
            Objective::PlusTheta => "+theta",
            Objective::MinusTheta => "-theta",
        }
    }
}

impl fmt::Display for Objective {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Text that is not an objective. (The paper calls the objective its task, hence the wording.)
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("unknown task `{0}`: expected +x, -x, +y, -y, +theta or -theta")]
pub struct ObjectiveError(pub String);

impl FromStr for Objective {
    type Err = ObjectiveError;
    fn from_str(s: &str) -> Result<Objective, ObjectiveError> {
        Objective::ALL
            .into_iter()
            .find(|o| o.name() == s)
            .ok_or_else(|| ObjectiveError(s.to_string()))
    }
}

/// An interval [lo, hi] for one component of J(L). In a [`Task`] both ends are finite (checked
/// by [`Bound::check`]); in a plan request infinite ends mean no bound ([`Bound::FREE`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bound {
    pub lo: f64,
    pub hi: f64,
}

/// What is wrong with a bound.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum BoundError {
    #[error("`{0}` is not a number (a bound is E for [-E, E], or LO..HI)")]
    NotANumber(String),
    #[error("bounds must be finite numbers, not {0}")]
    NotFinite(f64),
    #[error(
        "{0} is negative: a number e means [-e, e], so it must be >= 0 (give an interval, \
         LO..HI or [lo, hi], for one that excludes 0)"
    )]
    NegativeTolerance(f64),
    #[error("lower bound {lo} is above upper bound {hi}")]
    Empty { lo: f64, hi: f64 },
}

impl Bound {
    pub const FREE: Bound = Bound {
        lo: f64::NEG_INFINITY,
        hi: f64::INFINITY,
    };

    /// [-eps, +eps].
    pub fn symmetric(eps: f64) -> Bound {
        Bound { lo: -eps, hi: eps }
    }

    /// [-eps_minus, +eps_plus], the paper's asymmetric tolerances.
    pub fn asymmetric(eps_minus: f64, eps_plus: f64) -> Bound {
        Bound {
            lo: -eps_minus,
            hi: eps_plus,
        }
    }

    /// A tolerance e, checked: finite and >= 0, giving [-e, e].
    pub fn tolerance(e: f64) -> Result<Bound, BoundError> {
        if !e.is_finite() {
            return Err(BoundError::NotFinite(e));
        }
        if e < 0.0 {
            return Err(BoundError::NegativeTolerance(e));
        }
        Ok(Bound::symmetric(e))
    }

    /// An interval [lo, hi], checked: finite, lo <= hi.
    pub fn interval(lo: f64, hi: f64) -> Result<Bound, BoundError> {
        let b = Bound { lo, hi };
        b.check()?;
        Ok(b)
    }

    /// Both ends finite and lo <= hi: what a task's bound must be.
    pub fn check(&self) -> Result<(), BoundError> {
        for v in [self.lo, self.hi] {
            if !v.is_finite() {
                return Err(BoundError::NotFinite(v));
            }
        }
        if self.lo > self.hi {
            return Err(BoundError::Empty {
                lo: self.lo,
                hi: self.hi,
            });
        }
        Ok(())
    }

    /// Whether it is [-e, e] for some e (written as `E`).
    pub fn is_symmetric(&self) -> bool {
        self.lo == -self.hi && self.hi >= 0.0
    }

    /// Whether `v` lies within the bound, allowing the solver's rounding.
    pub fn contains(&self, v: f64) -> bool {
        v >= self.lo - TOLERANCE && v <= self.hi + TOLERANCE
    }
}

/// `E` for [-E, E], `LO..HI` otherwise (shortest text that reads back to the same numbers).
impl fmt::Display for Bound {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_symmetric() {
            write!(f, "{}", self.hi)
        } else {
            write!(f, "{}..{}", self.lo, self.hi)
        }
    }
}

/// `E` (a tolerance, >= 0) or `LO..HI`, both finite, LO <= HI.
impl FromStr for Bound {
    type Err = BoundError;
    fn from_str(s: &str) -> Result<Bound, BoundError> {
        let num = |t: &str| {
            t.trim()
                .parse::<f64>()
                .map_err(|_| BoundError::NotANumber(t.trim().to_string()))
        };
        match s.split_once("..") {
            Some((lo, hi)) => Bound::interval(num(lo)?, num(hi)?),
            None => Bound::tolerance(num(s)?),
        }
    }
}

/// Bounds on each component of J(L).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub x: Bound,
    pub y: Bound,
    pub theta: Bound,
}

impl Default for Bounds {
    fn default() -> Self {
        Bounds {
            x: Bound::FREE,
            y: Bound::FREE,
            theta: Bound::FREE,
        }
    }
}

impl Bounds {
    pub fn get(&self, c: Component) -> Bound {
        match c {
            Component::X => self.x,
            Component::Y => self.y,
            Component::Theta => self.theta,
        }
    }

    /// Whether a reward satisfies all three bounds.
    pub fn contain(&self, r: Reward) -> bool {
        Component::ALL
            .into_iter()
            .all(|c| self.get(c).contains(r.get(c)))
    }
}

/// The gait task: the paper's ILP objective and its constraints.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct Task {
    pub objective: Objective,
    /// Bounds on the gait's total reward per component; absent: unbounded.
    #[cfg_attr(
        feature = "serde",
        serde(default, skip_serializing_if = "Option::is_none")
    )]
    pub eps_x: Option<Bound>,
    #[cfg_attr(
        feature = "serde",
        serde(default, skip_serializing_if = "Option::is_none")
    )]
    pub eps_y: Option<Bound>,
    #[cfg_attr(
        feature = "serde",
        serde(default, skip_serializing_if = "Option::is_none")
    )]
    pub eps_theta: Option<Bound>,
    /// At most this many transitions per gait period (the paper's l_max).
    #[cfg_attr(
        feature = "serde",
        serde(default, skip_serializing_if = "Option::is_none")
    )]
    pub l_max: Option<u32>,
    /// Or at most this many seconds per period, with per-arc times (t_max).
    #[cfg_attr(
        feature = "serde",
        serde(default, skip_serializing_if = "Option::is_none")
    )]
    pub t_max: Option<f64>,
}

/// A field of a [`Task`], named as the config, the control socket and the text form name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TaskField {
    Objective,
    EpsX,
    EpsY,
    EpsTheta,
    LMax,
    TMax,
}

impl TaskField {
    pub const ALL: [TaskField; 6] = [
        TaskField::Objective,
        TaskField::EpsX,
        TaskField::EpsY,
        TaskField::EpsTheta,
        TaskField::LMax,
        TaskField::TMax,
    ];

    /// `objective`, `eps_x`, ..., `t_max`.
    pub fn key(self) -> &'static str {
        match self {
            TaskField::Objective => "objective",
            TaskField::EpsX => "eps_x",
            TaskField::EpsY => "eps_y",
            TaskField::EpsTheta => "eps_theta",
            TaskField::LMax => "l_max",
            TaskField::TMax => "t_max",
        }
    }
}

impl fmt::Display for TaskField {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.key())
    }
}

/// What is wrong with a task (or its text), and in which field: `field` is None for the task
/// as a whole (neither l_max nor t_max). Shown as `field: problem`; the config and the control
/// socket name the field `task.FIELD` themselves, from [`TaskError::field`].
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{}{problem}", field.map(|f| format!("{f}: ")).unwrap_or_default())]
pub struct TaskError {
    pub field: Option<TaskField>,
    pub problem: TaskProblem,
}

/// The problems a task can have (see [`TaskError`] for where).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TaskProblem {
    #[error(transparent)]
    Objective(ObjectiveError),
    #[error(transparent)]
    Bound(BoundError),
    #[error("give l_max or t_max")]
    NoLength,
    #[error("give l_max or t_max, not both")]
    BothLengths,
    #[error("must be at least 1")]
    LMaxZero,
    #[error("{0} transitions per period is more than the {MAX_L_MAX} allowed")]
    LMaxTooLarge(u32),
    #[error("must be a positive number of seconds, not {0:?}")]
    TMaxNotPositive(f64),
    // Debug: 1e300, not its 301 digits.
    #[error("{0:?} s per period is more than the {MAX_T_MAX_S} s allowed")]
    TMaxTooLarge(f64),
    #[error("a time budget needs the transitions' times")]
    NoTimes,
    // The text form only.
    #[error("no objective: a task starts with +x, -x, +y, -y, +theta or -theta")]
    NoObjective,
    #[error("`{0}` is not KEY=VALUE")]
    NotKeyValue(String),
    #[error("`{0}` is not a key: expected eps_x, eps_y, eps_theta, l_max or t_max")]
    UnknownKey(String),
    #[error("given twice")]
    Repeated,
    #[error("`{0}` is not a whole number")]
    NotAWholeNumber(String),
    #[error("`{0}` is not a number")]
    NotANumber(String),
}

impl TaskError {
    fn at(field: TaskField, problem: TaskProblem) -> TaskError {
        TaskError {
            field: Some(field),
            problem,
        }
    }

    /// The field at fault (None: the task as a whole).
    pub fn field(&self) -> Option<TaskField> {
        self.field
    }

    /// What is wrong, without the field.
    pub fn problem(&self) -> &TaskProblem {
        &self.problem
    }
}

impl Task {
    /// A task with the objective and l_max, nothing bounded.
    pub fn new(objective: Objective, l_max: u32) -> Task {
        Task {
            objective,
            eps_x: None,
            eps_y: None,
            eps_theta: None,
            l_max: Some(l_max),
            t_max: None,
        }
    }

    /// The paper's experiment: l_max = 15, |J^y| <= 1, |J^theta| <= 5.
    pub fn paper(objective: Objective) -> Task {
        Task {
            eps_y: Some(Bound::symmetric(1.0)),
            eps_theta: Some(Bound::symmetric(5.0)),
            ..Task::new(objective, 15)
        }
    }

    /// The one check of a task: every bound finite with lo <= hi, exactly one of l_max (1 to
    /// [`MAX_L_MAX`]) and t_max (in (0, [`MAX_T_MAX_S`]] seconds).
    pub fn validate(&self) -> Result<(), TaskError> {
        for (field, b) in self.bound_fields() {
            if let Some(b) = b {
                b.check()
                    .map_err(|e| TaskError::at(field, TaskProblem::Bound(e)))?;
            }
        }
        match (self.l_max, self.t_max) {
            (None, None) => Err(TaskError {
                field: None,
                problem: TaskProblem::NoLength,
            }),
            (Some(_), Some(_)) => Err(TaskError::at(TaskField::TMax, TaskProblem::BothLengths)),
            (Some(0), None) => Err(TaskError::at(TaskField::LMax, TaskProblem::LMaxZero)),
            (Some(l), None) if l > MAX_L_MAX => {
                Err(TaskError::at(TaskField::LMax, TaskProblem::LMaxTooLarge(l)))
            }
            (None, Some(t)) if !(t.is_finite() && t > 0.0) => Err(TaskError::at(
                TaskField::TMax,
                TaskProblem::TMaxNotPositive(t),
            )),
            (None, Some(t)) if t > MAX_T_MAX_S => {
                Err(TaskError::at(TaskField::TMax, TaskProblem::TMaxTooLarge(t)))
            }
            _ => Ok(()),
        }
    }

    fn bound_fields(&self) -> [(TaskField, Option<Bound>); 3] {
        [
            (TaskField::EpsX, self.eps_x),
            (TaskField::EpsY, self.eps_y),
            (TaskField::EpsTheta, self.eps_theta),
        ]
    }

    /// The bounds on J(L) a plan uses: an absent bound is [`Bound::FREE`].
    pub fn bounds(&self) -> Bounds {
        let free = |b: Option<Bound>| b.unwrap_or(Bound::FREE);
        Bounds {
            x: free(self.eps_x),
            y: free(self.eps_y),
            theta: free(self.eps_theta),
        }
    }

    /// Sets one field from its text (`--eps-y 1`, `l_max=15`): the text form's and the command
    /// lines' one parser of a field's value. Nothing is validated across fields here.
    pub fn set(&mut self, field: TaskField, value: &str) -> Result<(), TaskError> {
        let at = |p| TaskError::at(field, p);
        let bound = |v: &str| v.parse::<Bound>().map_err(|e| at(TaskProblem::Bound(e)));
        match field {
            TaskField::Objective => {
                self.objective = value.parse().map_err(|e| at(TaskProblem::Objective(e)))?;
            }
            TaskField::EpsX => self.eps_x = Some(bound(value)?),
            TaskField::EpsY => self.eps_y = Some(bound(value)?),
            TaskField::EpsTheta => self.eps_theta = Some(bound(value)?),
            TaskField::LMax => {
                self.l_max = Some(
                    value
                        .trim()
                        .parse()
                        .map_err(|_| at(TaskProblem::NotAWholeNumber(value.to_string())))?,
                );
            }
            TaskField::TMax => {
                self.t_max = Some(
                    value
                        .trim()
                        .parse()
                        .map_err(|_| at(TaskProblem::NotANumber(value.to_string())))?,
                );
            }
        }
        Ok(())
    }
}

/// The objective, then ` key=value` for each field given, in a fixed order.
impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.objective)?;
        for (field, b) in self.bound_fields() {
            if let Some(b) = b {
                write!(f, " {field}={b}")?;
            }
        }
        if let Some(l) = self.l_max {
            write!(f, " l_max={l}")?;
        }
        if let Some(t) = self.t_max {
            write!(f, " t_max={t}")?;
        }
        Ok(())
    }
}

/// `OBJECTIVE [KEY=VALUE]...`, validated ([`Task::validate`]): text that parses is a task
/// that can be planned.
impl FromStr for Task {
    type Err = TaskError;
    fn from_str(s: &str) -> Result<Task, TaskError> {
        let mut words = s.split_whitespace();
        let first = words.next().ok_or(TaskError {
            field: None,
            problem: TaskProblem::NoObjective,
        })?;
        let mut task = Task {
            objective: Objective::PlusX,
            eps_x: None,
            eps_y: None,
            eps_theta: None,
            l_max: None,
            t_max: None,
        };
        task.set(TaskField::Objective, first)?;
        let mut seen = Vec::new();
        for w in words {
            let (key, value) = w.split_once('=').ok_or_else(|| TaskError {
                field: None,
                problem: TaskProblem::NotKeyValue(w.to_string()),
            })?;
            let field = TaskField::ALL[1..]
                .iter()
                .copied()
                .find(|f| f.key() == key)
                .ok_or_else(|| TaskError {
                    field: None,
                    problem: TaskProblem::UnknownKey(key.to_string()),
                })?;
            if seen.contains(&field) {
                return Err(TaskError::at(field, TaskProblem::Repeated));
            }
            seen.push(field);
            task.set(field, value)?;
        }
        task.validate()?;
        Ok(task)
    }
}

#[cfg(feature = "serde")]
mod wire {
    //! The table form: an objective is its name; a bound is a number e ([-e, e], e >= 0) or a
    //! pair [lo, hi] (checked for order and finiteness by [`Task::validate`], so that a config
    //! can name the key).
    use super::{Bound, BoundError, Objective};
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    impl Serialize for Objective {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            s.serialize_str(self.name())
        }
    }

    impl<'de> Deserialize<'de> for Objective {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            let s = String::deserialize(d)?;
            s.parse().map_err(serde::de::Error::custom)
        }
    }

    impl Serialize for Bound {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            if self.is_symmetric() {
                s.serialize_f64(self.hi)
            } else {
                [self.lo, self.hi].serialize(s)
            }
        }
    }

    impl<'de> Deserialize<'de> for Bound {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            #[derive(Deserialize)]
            #[serde(untagged)]
            enum Raw {
                Sym(f64),
                Pair([f64; 2]),
            }
            match Raw::deserialize(d) {
                // Said as what it is: -1 would otherwise become the empty interval [1, -1].
                Ok(Raw::Sym(e)) if e < 0.0 => {
                    Err(serde::de::Error::custom(BoundError::NegativeTolerance(e)))
                }
                Ok(Raw::Sym(e)) => Ok(Bound::symmetric(e)),
                Ok(Raw::Pair([lo, hi])) => Ok(Bound { lo, hi }),
                Err(_) => Err(serde::de::Error::custom(
                    "a bound is a number e (meaning [-e, e]) or a pair [lo, hi]",
                )),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn problem(text: &str) -> (Option<TaskField>, TaskProblem) {
        let e = text.parse::<Task>().unwrap_err();
        (e.field, e.problem)
    }

    #[test]
    fn the_paper_task_reads_and_writes() {
        let t: Task = "+x eps_y=1 eps_theta=5 l_max=15".parse().unwrap();
        assert_eq!(t, Task::paper(Objective::PlusX));
        assert_eq!(t.to_string(), "+x eps_y=1 eps_theta=5 l_max=15");
        let t: Task = "-theta  t_max=30.5 eps_x=-0.5..2".parse().unwrap();
        assert_eq!(t.eps_x, Some(Bound { lo: -0.5, hi: 2.0 }));
        assert_eq!(t.to_string(), "-theta eps_x=-0.5..2 t_max=30.5");
        let b = t.bounds();
        assert_eq!((b.y, b.theta), (Bound::FREE, Bound::FREE));
    }

    #[test]
    fn each_validation_error_names_its_field() {
        use TaskField::{EpsTheta, EpsX, EpsY, LMax, TMax};
        let cases: [(&str, Option<TaskField>, &str); 12] = [
            ("", None, "no objective"),
            ("x l_max=3", Some(TaskField::Objective), "unknown task `x`"),
            ("+x", None, "give l_max or t_max"),
            ("+x l_max=3 t_max=2", Some(TMax), "not both"),
            ("+x l_max=0", Some(LMax), "at least 1"),
            (
                "+x l_max=1001",
                Some(LMax),
                "1001 transitions per period is more than the 1000",
            ),
            ("+x l_max=-1", Some(LMax), "`-1` is not a whole number"),
            (
                "+x t_max=0",
                Some(TMax),
                "positive number of seconds, not 0",
            ),
            (
                "+x t_max=3600.5",
                Some(TMax),
                "3600.5 s per period is more than the 3600 s",
            ),
            ("+x l_max=3 eps_y=-1", Some(EpsY), "-1 is negative"),
            (
                "+x l_max=3 eps_theta=5..2.5",
                Some(EpsTheta),
                "lower bound 5 is above upper",
            ),
            ("+x l_max=3 eps_x=inf", Some(EpsX), "finite"),
        ];
        for (text, field, want) in cases {
            let e = text.parse::<Task>().unwrap_err();
            assert_eq!(e.field, field, "{text}: {e}");
            assert!(e.to_string().contains(want), "{text}: `{e}` lacks `{want}`");
            if let Some(f) = field {
                assert!(e.to_string().starts_with(&format!("{f}: ")), "{e}");
            }
        }
        assert_eq!(
            problem("+x l_max=3 l_max=4"),
            (Some(LMax), TaskProblem::Repeated)
        );
        assert_eq!(
            problem("+x speed=3"),
            (None, TaskProblem::UnknownKey("speed".into()))
        );
        assert_eq!(
            problem("+x 15"),
            (None, TaskProblem::NotKeyValue("15".into()))
        );
        assert!(matches!(
            problem("+x l_max=3 eps_y=one").1,
            TaskProblem::Bound(BoundError::NotANumber(_))
        ));
        // Built in memory (a config, a request), the same validation.
        let mut t = Task::new(Objective::MinusY, 3);
        t.eps_x = Some(Bound {
            lo: f64::NAN,
            hi: 1.0,
        });
        assert_eq!(t.validate().unwrap_err().field, Some(EpsX));
        // The limits themselves are allowed.
        "+x l_max=1000".parse::<Task>().unwrap();
        "+x t_max=3600".parse::<Task>().unwrap();
    }

    fn finite() -> impl Strategy<Value = f64> {
        prop_oneof![
            (-1e6f64..1e6),
            (-1000i32..1000).prop_map(f64::from),
            Just(0.0),
            Just(-0.0),
            Just(1e-300),
        ]
    }

    fn bound() -> impl Strategy<Value = Bound> {
        prop_oneof![
            finite().prop_map(|e| Bound::symmetric(e.abs())),
            (finite(), finite()).prop_map(|(a, b)| Bound {
                lo: a.min(b),
                hi: a.max(b)
            }),
        ]
    }

    fn task() -> impl Strategy<Value = Task> {
        (
            prop::sample::select(Objective::ALL.to_vec()),
            prop::option::of(bound()),
            prop::option::of(bound()),
            prop::option::of(bound()),
            prop_oneof![
                (1..=MAX_L_MAX).prop_map(|l| (Some(l), None)),
                (1e-6f64..=MAX_T_MAX_S).prop_map(|t| (None, Some(t))),
            ],
        )
            .prop_map(
                |(objective, eps_x, eps_y, eps_theta, (l_max, t_max))| Task {
                    objective,
                    eps_x,
                    eps_y,
                    eps_theta,
                    l_max,
                    t_max,
                },
            )
    }

    proptest! {
        #[test]
        fn every_valid_task_round_trips_through_its_text(t in task()) {
            prop_assert!(t.validate().is_ok());
            let text = t.to_string();
            let back: Task = text.parse().map_err(|e| TestCaseError::fail(format!("{text}: {e}")))?;
            prop_assert_eq!(&back, &t, "{}", text);
            prop_assert_eq!(back.to_string(), text);
        }

        #[test]
        fn every_valid_bound_round_trips_through_its_text(b in bound()) {
            let back: Bound = b.to_string().parse().unwrap();
            prop_assert_eq!(back, b);
        }
    }

    #[cfg(feature = "serde")]
    proptest! {
        #[test]
        fn every_valid_task_round_trips_through_json(t in task()) {
            let json = serde_json::to_string(&t).unwrap();
            let back: Task = serde_json::from_str(&json).unwrap();
            prop_assert_eq!(back, t, "{}", json);
        }
    }

    #[cfg(feature = "serde")]
    #[test]
    fn the_table_form_is_the_configs() {
        let t: Task =
            serde_json::from_str(r#"{"objective":"+x","eps_y":1,"eps_theta":[-5,2.5],"l_max":15}"#)
                .unwrap();
        assert_eq!(t.eps_theta, Some(Bound { lo: -5.0, hi: 2.5 }));
        assert_eq!(
            serde_json::to_string(&t).unwrap(),
            r#"{"objective":"+x","eps_y":1.0,"eps_theta":[-5.0,2.5],"l_max":15}"#
        );
        let e = serde_json::from_str::<Task>(r#"{"objective":"+x","eps_y":-1}"#).unwrap_err();
        assert!(e.to_string().contains("-1 is negative"), "{e}");
        let e = serde_json::from_str::<Task>(r#"{"objective":"x"}"#).unwrap_err();
        assert!(e.to_string().contains("unknown task `x`"), "{e}");
        let e = serde_json::from_str::<Task>(r#"{"objective":"+x","speed":1}"#).unwrap_err();
        assert!(e.to_string().contains("unknown field `speed`"), "{e}");
    }
}
