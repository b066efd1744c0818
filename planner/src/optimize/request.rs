//! What a plan is asked for (task, bounds, budgets, formulation, solver) and what it answers.

use crate::cycles::{CycleBounds, CycleError};
use crate::gait::{Circulation, CycleCount, Gait};
use crate::model::State;
use crate::rewards::{Component, Reward, TransitionTimes};
pub use crate::task::{Bound, Bounds, MAX_L_MAX, MAX_T_MAX_S, Objective, TOLERANCE};
use crate::task::{Task, TaskError, TaskField, TaskProblem};
use std::str::FromStr;
use thiserror::Error;

/// Which exact method to solve with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Formulation {
    /// The dedicated search over closed walks (branch and bound with Lagrangian bounds by
    /// dynamic programming over (state, transitions left)): the default. Requests whose longest
    /// gait exceeds 100 transitions go to the flow ILP.
    #[default]
    Search,
    /// The ILP with one integer flow per arc and conservation at every state, branched on
    /// connectivity (the cross-check; scales in l_max).
    Flow,
    /// The paper's ILP: one integer per enumerated simple cycle.
    Cycles,
}

impl Formulation {
    /// "search", "flow" or "cycles".
    pub fn name(self) -> &'static str {
        match self {
            Formulation::Search => "search",
            Formulation::Flow => "flow",
            Formulation::Cycles => "cycles",
        }
    }
}

impl FromStr for Formulation {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "search" => Ok(Formulation::Search),
            "flow" => Ok(Formulation::Flow),
            "cycles" => Ok(Formulation::Cycles),
            _ => Err(format!(
                "unknown formulation `{s}`: expected search, flow or cycles"
            )),
        }
    }
}

/// The ILP solver, and how it is driven.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backend {
    /// microlp, pure Rust (always available), driven directly: the default, because only
    /// directly can the search set microlp's pruning tolerance to the rewards' common step
    /// (exact pruning of nodes that could only tie the incumbent), which good_lp does not pass
    /// through; see planner/README.md for the measured difference.
    #[default]
    MicroLp,
    /// The same microlp through good_lp's `microlp` backend (always available): same optimum
    /// value, default 1e-9 pruning tolerance, so slower.
    GoodLpMicroLp,
    /// HiGHS (only with the `highs` cargo feature).
    Highs,
}

/// A time budget: t(L) = sum over transitions of T_j x uses <= t_max.
#[derive(Debug, Clone, PartialEq)]
pub struct TimeBudget {
    pub t_max: f64,
    pub times: TransitionTimes,
}

/// Everything that defines one gait optimisation.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanRequest {
    pub objective: Objective,
    /// Bounds on J(L); the task's own component may be bounded too.
    pub bounds: Bounds,
    /// len(L) <= l_max.
    pub l_max: Option<u32>,
    /// t(L) <= t_max (with or instead of l_max).
    pub time_budget: Option<TimeBudget>,
    pub formulation: Formulation,
    /// Which simple cycles the cycle formulation may use (the paper's figures show 3-4).
    pub cycle_bounds: CycleBounds,
    /// The state the robot is in: the walk starts there, or a transit path leads to it.
    pub start: Option<State>,
    /// Limit for the whole plan (every ILP solve and round of cuts together), in seconds.
    /// When it cuts the search short, the plan is the best connected gait found, with its gap.
    pub time_limit_s: f64,
    pub backend: Backend,
    /// At most this many simple cycles are enumerated for the cycle formulation.
    pub max_cycles: usize,
    /// At most this many connectivity branchings (each splits a disconnected optimum three
    /// ways); past it, the best connected gait found, with its gap.
    pub max_cut_rounds: usize,
    /// Start the cycle formulation's search from the flow formulation's gait.
    pub warm_start: bool,
    /// Among gaits of equal value, return one with the fewest transitions (standing still when
    /// nothing beats it): a second, usually tiny, search once the optimum is proven.
    pub shortest_among_ties: bool,
}

impl PlanRequest {
    /// A request with the given objective and l_max, nothing bounded, the search, microlp,
    /// 10 s for the whole plan.
    pub fn new(objective: Objective, l_max: u32) -> PlanRequest {
        PlanRequest {
            objective,
            bounds: Bounds::default(),
            l_max: Some(l_max),
            time_budget: None,
            formulation: Formulation::Search,
            cycle_bounds: CycleBounds::default(),
            start: None,
            time_limit_s: 10.0,
            backend: Backend::MicroLp,
            max_cycles: 200_000,
            max_cut_rounds: 50,
            warm_start: true,
            shortest_among_ties: true,
        }
    }

    /// The paper's experiment: l_max = 15, |J^y| <= 1, |J^theta| <= 5.
    pub fn paper(objective: Objective) -> PlanRequest {
        let mut r = PlanRequest::new(objective, 15);
        r.bounds.y = Bound::symmetric(1.0);
        r.bounds.theta = Bound::symmetric(5.0);
        r
    }
}

impl PlanRequest {
    /// The request for a task ([`Task::validate`]d first): its objective, bounds and length;
    /// `times` are the transitions' times a `t_max` budget needs (ignored without one). The
    /// rest as [`PlanRequest::new`].
    pub fn for_task(task: &Task, times: Option<TransitionTimes>) -> Result<PlanRequest, TaskError> {
        task.validate()?;
        let mut req = PlanRequest::new(task.objective, 0);
        req.l_max = task.l_max;
        req.bounds = task.bounds();
        if let Some(t_max) = task.t_max {
            let times = times.ok_or(TaskError {
                field: Some(TaskField::TMax),
                problem: TaskProblem::NoTimes,
            })?;
            req.time_budget = Some(TimeBudget { t_max, times });
        }
        Ok(req)
    }

    /// Checks the budgets against [`MAX_L_MAX`] and [`MAX_T_MAX_S`] and returns the request the
    /// searches run: l_max capped at [`MAX_L_MAX`] when only t_max is given, and bounds beyond
    /// anything a gait can reach dropped (|J| <= MAX_L_MAX times the most one transition does),
    /// so no solver sees a huge right-hand side.
    pub(crate) fn normalised(&self) -> Result<PlanRequest, PlanError> {
        if let Some(l) = self.l_max
            && l > MAX_L_MAX
        {
            return Err(PlanError::LMaxTooLarge(l));
        }
        if let Some(tb) = &self.time_budget
            && !(tb.t_max > 0.0 && tb.t_max <= MAX_T_MAX_S)
        {
            return Err(PlanError::TMaxOutOfRange(tb.t_max));
        }
        let mut req = self.clone();
        if req.l_max.is_none() && req.time_budget.is_some() {
            req.l_max = Some(MAX_L_MAX);
        }
        for c in Component::ALL {
            let reach = f64::from(MAX_L_MAX) * Reward::limit(c);
            let b = match c {
                Component::X => &mut req.bounds.x,
                Component::Y => &mut req.bounds.y,
                Component::Theta => &mut req.bounds.theta,
            };
            if b.lo > reach || b.hi < -reach {
                // Checked for emptiness and NaN later, with the other bound errors.
                if b.lo <= b.hi {
                    return Err(PlanError::Infeasible);
                }
                continue;
            }
            if b.lo < -reach {
                b.lo = f64::NEG_INFINITY;
            }
            if b.hi > reach {
                b.hi = f64::INFINITY;
            }
        }
        Ok(req)
    }
}

/// Counters of the work a plan took.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PlanStats {
    /// ILP solves (1 + rounds of connectivity cuts, + the tie-break's toward fewer transitions).
    pub solves: usize,
    /// Connectivity branchings (disconnected optima split into three regions).
    pub cuts: usize,
    /// Simple cycles enumerated (cycle formulation only).
    pub simple_cycles: Option<usize>,
    /// Integer variables of the first solve.
    pub variables: usize,
    /// Search nodes (partial walks) the walk search expanded.
    pub nodes: usize,
    /// Completion tables (one dynamic programme over (state, transitions left) each) it built.
    pub tables: usize,
}

/// An optimal (or best found) gait.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The closed walk; empty when the best gait is standing still.
    pub gait: Gait,
    /// From the request's start state to the gait's first state (both included), when the gait
    /// does not pass through the start state; empty otherwise.
    pub transit: Vec<State>,
    pub circulation: Circulation,
    /// J(L) of one period of the gait.
    pub objective: Reward,
    /// len(L).
    pub length: usize,
    /// t(L), when a time budget was given.
    pub time: Option<f64>,
    /// The simple cycles with counts: the ILP's own for the cycle formulation, else the
    /// decomposition of the walk.
    pub cycles: Vec<CycleCount>,
    /// Whether the solver proved the gait optimal (false when a time limit cut it short).
    pub optimal: bool,
    /// The best bound the solver proved on the optimised component (an upper bound when
    /// maximising), when it reports one.
    pub bound: Option<f64>,
    /// The optimality gap |bound - value| / max(|bound|, 1): 0 when proven optimal, None when
    /// the solver gave no bound.
    pub gap: Option<f64>,
    pub stats: PlanStats,
}

impl Plan {
    /// The optimised component's value.
    pub fn value(&self, objective: Objective) -> f64 {
        self.objective.get(objective.component())
    }
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlanError {
    #[error("transition {0} has no reward: measure it or remove it from the graph")]
    MissingReward(String),
    #[error("infeasible: no gait satisfies the bounds and the budget")]
    Infeasible,
    #[error("the solver found no gait within its time limit of {0} s")]
    NoSolutionInTime(f64),
    #[error("bad request: {0}")]
    BadRequest(String),
    #[error("the start state {0} is not in the graph")]
    StartNotInGraph(String),
    #[error("no path leads from the start state {0} to the gait")]
    StartCannotReachGait(String),
    #[error("{0}")]
    Cycles(#[from] CycleError),
    #[error("the optimum was still disconnected after {0} rounds of connectivity cuts")]
    CutRounds(usize),
    #[error("solver error: {0}")]
    Solver(String),
    #[error(
        "bad request: l_max = {0} is above the most a plan takes, {max} transitions",
        max = MAX_L_MAX
    )]
    LMaxTooLarge(u32),
    #[error(
        "bad request: t_max = {0:?} s is not a number of seconds in (0, {max}]",
        max = MAX_T_MAX_S
    )]
    TMaxOutOfRange(f64),
    #[error("transition {arc}: its time {seconds:?} s is not a number of seconds in (0, {max}]", max = MAX_T_MAX_S)]
    TimeOutOfRange { arc: String, seconds: f64 },
    #[error("transition {arc}: {}", reward_problem(*component, *value))]
    RewardOutOfRange {
        arc: String,
        component: Component,
        value: f64,
    },
}

fn reward_problem(c: Component, v: f64) -> String {
    format!(
        "d{} = {v:?} is beyond what one transition can do (|d{}| <= {})",
        c.name(),
        c.name(),
        Reward::limit(c)
    )
}
