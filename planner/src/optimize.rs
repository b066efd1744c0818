//! Step 4, optimisation: the paper's integer linear program, solved with microlp (driven
//! directly by default, or through good_lp) or HiGHS through good_lp.
//!
//! Maximise (or minimise) one component of J(L) over circulations L, with the other components
//! bounded (J^y in [-eps_y-, eps_y+], J^theta in [-eps_theta-, eps_theta+]) and len(L) <= l_max,
//! or the time-weighted t(L) = sum T_j L_j <= t_max. Two exact formulations with the same optimum:
//!
//! - [`Formulation::Cycles`], the paper's: one integer x_i >= 0 per simple cycle c_i,
//!   L = sum x_i c_i. Needs every simple cycle (16,064 for three limbs), so it does not scale.
//! - [`Formulation::Flow`]: one integer flow f_a >= 0 per arc with conservation at every state.
//!   Every balanced integer flow is a sum of simple cycles and vice versa, so the feasible
//!   circulations, and the optimum, are the same; the model has n(n-1) variables.
//!
//! A circulation may fall apart into loops that share no state; no robot can run that. When the
//! optimum does, the search branches on connectivity (see `Search::run`) until no region can
//! hold a better connected gait, so the result is optimal among gaits a robot can actually walk.
//! Among equal optima a second search picks the one with the fewest transitions.

// Arc data lives in parallel vectors indexed by arc; index loops read clearest here.
#![allow(clippy::needless_range_loop)]

use crate::cycles::{CycleBounds, CycleError, simple_cycles};
use crate::gait::{Circulation, CycleCount, Gait, transit_path};
use crate::graph::{Graph, Transition};
use crate::model::State;
use crate::rewards::{Component, Reward, Rewards, TransitionTimes};
use std::str::FromStr;
use std::time::Instant;
use thiserror::Error;

/// What the gait should do: move along or against one component of J(L).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Task {
    PlusX,
    MinusX,
    PlusY,
    MinusY,
    PlusTheta,
    MinusTheta,
}

impl Task {
    pub const ALL: [Task; 6] = [
        Task::PlusX,
        Task::MinusX,
        Task::PlusY,
        Task::MinusY,
        Task::PlusTheta,
        Task::MinusTheta,
    ];

    /// The component the task optimises.
    pub fn component(self) -> Component {
        match self {
            Task::PlusX | Task::MinusX => Component::X,
            Task::PlusY | Task::MinusY => Component::Y,
            Task::PlusTheta | Task::MinusTheta => Component::Theta,
        }
    }

    /// Whether the component is maximised (+) or minimised (-).
    pub fn maximise(self) -> bool {
        matches!(self, Task::PlusX | Task::PlusY | Task::PlusTheta)
    }

    /// "+x", "-theta", ...
    pub fn name(self) -> &'static str {
        match self {
            Task::PlusX => "+x",
            Task::MinusX => "-x",
            Task::PlusY => "+y",
            Task::MinusY => "-y",
            Task::PlusTheta => "+theta",
            Task::MinusTheta => "-theta",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("unknown task `{0}`: expected +x, -x, +y, -y, +theta or -theta")]
pub struct TaskError(String);

impl FromStr for Task {
    type Err = TaskError;
    fn from_str(s: &str) -> Result<Task, TaskError> {
        Task::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| TaskError(s.to_string()))
    }
}

/// An interval [lo, hi] for one component of J(L); infinite ends mean no bound.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bound {
    pub lo: f64,
    pub hi: f64,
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

    /// Whether `v` lies within the bound, allowing the solver's rounding.
    pub fn contains(&self, v: f64) -> bool {
        v >= self.lo - TOLERANCE && v <= self.hi + TOLERANCE
    }
}

/// Slack allowed when checking a solution against its bounds (the solvers' feasibility
/// tolerance is about 1e-9 relative).
pub const TOLERANCE: f64 = 1e-6;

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

/// Which exact ILP to solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Formulation {
    /// Integer flow per arc with conservation at every state (scales; the default).
    #[default]
    Flow,
    /// The paper's: one integer per enumerated simple cycle.
    Cycles,
}

impl FromStr for Formulation {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "flow" => Ok(Formulation::Flow),
            "cycles" => Ok(Formulation::Cycles),
            _ => Err(format!(
                "unknown formulation `{s}`: expected flow or cycles"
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
    pub task: Task,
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
    /// A request with the given task and l_max, nothing bounded, the flow formulation, microlp,
    /// 10 s for the whole plan.
    pub fn new(task: Task, l_max: u32) -> PlanRequest {
        PlanRequest {
            task,
            bounds: Bounds::default(),
            l_max: Some(l_max),
            time_budget: None,
            formulation: Formulation::Flow,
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
    pub fn paper(task: Task) -> PlanRequest {
        let mut r = PlanRequest::new(task, 15);
        r.bounds.y = Bound::symmetric(1.0);
        r.bounds.theta = Bound::symmetric(5.0);
        r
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
    pub fn value(&self, task: Task) -> f64 {
        self.objective.get(task.component())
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
}

/// The arcs of the ILP and their data.
struct Arcs {
    list: Vec<Transition>,
    reward: Vec<Reward>,
    time: Vec<f64>,
    /// Upper bound on each arc's uses.
    ub: Vec<f64>,
    /// States of the graph, and each arc's endpoints as positions in it.
    states: Vec<State>,
    ends: Vec<(usize, usize)>,
}

/// Plans a gait: solves the ILP, enforces connectivity, and turns the circulation into a walk.
///
/// With a start state, only the states the robot can reach from it are used, so the gait is
/// always one it can get to.
pub fn plan(graph: &Graph, rewards: &Rewards, req: &PlanRequest) -> Result<Plan, PlanError> {
    // The time limit holds for the whole plan (every round of cuts, and the cycle
    // formulation's warm start), so the caller, a control loop, can count on it; that needs a
    // clock, read here only for the budget, as the solver does internally for each solve.
    let limit = std::time::Duration::try_from_secs_f64(req.time_limit_s)
        .ok()
        .filter(|d| !d.is_zero())
        .ok_or_else(|| {
            PlanError::BadRequest(format!(
                "the solver time limit must be positive, not {}",
                req.time_limit_s
            ))
        })?;
    plan_until(graph, rewards, req, Instant::now() + limit)
}

fn plan_until(
    graph: &Graph,
    rewards: &Rewards,
    req: &PlanRequest,
    deadline: Instant,
) -> Result<Plan, PlanError> {
    let reachable;
    let graph = match req.start {
        Some(s) if !graph.contains_state(s) => {
            return Err(PlanError::StartNotInGraph(graph.model().format_state(s)));
        }
        Some(s) => {
            reachable = reachable_from(graph, s);
            &reachable
        }
        None => graph,
    };
    let arcs = collect_arcs(graph, rewards, req)?;
    let cycles = match req.formulation {
        Formulation::Flow => None,
        Formulation::Cycles => Some(simple_cycles(graph, req.cycle_bounds, req.max_cycles)?),
    };
    let cycle_arcs: Option<Vec<Vec<usize>>> = cycles.as_ref().map(|cs| {
        cs.iter()
            .map(|c| {
                (0..c.len())
                    .filter_map(|i| {
                        let t = Transition::new(c[i], c[(i + 1) % c.len()]);
                        arcs.list.binary_search(&t).ok()
                    })
                    .collect()
            })
            .collect()
    });

    // The cycle formulation starts from the flow formulation's gait, split into its simple
    // cycles (when they are all allowed): a strong incumbent from a much smaller model.
    let mut hint = match (&cycles, &cycle_arcs) {
        (Some(cs), Some(ca)) if req.warm_start => {
            let mut flow_req = req.clone();
            flow_req.formulation = Formulation::Flow;
            flow_req.start = None;
            plan_until(graph, rewards, &flow_req, deadline)
                .ok()
                .and_then(|p| cycle_hint(&p, cs, ca, arcs.list.len()))
        }
        _ => None,
    };
    // The flow formulation starts from the best gait made of one or two short cycles repeated
    // (cheap to find, often close): the search then prunes from the start, and a time limit
    // still leaves a gait that moves.
    if hint.is_none() && cycles.is_none() {
        hint = short_cycle_gait(graph, &arcs, req).map(|f| Hint {
            decision: f.clone(),
            flows: f,
        });
    }
    // Standing still is feasible whenever every bound admits 0: as a starting incumbent it
    // guarantees an answer (with its gap) even when the time limit stops the search early.
    if hint.is_none() && req.bounds.contain(Reward::ZERO) {
        let k = cycles.as_ref().map_or(arcs.list.len(), Vec::len);
        hint = Some(Hint {
            decision: vec![0; k],
            flows: vec![0; arcs.list.len()],
        });
    }
    let mut stats = PlanStats {
        simple_cycles: cycles.as_ref().map(Vec::len),
        ..PlanStats::default()
    };
    let mut ctx = Search {
        arcs: &arcs,
        cycle_arcs: cycle_arcs.as_deref(),
        req,
        deadline,
        stats: &mut stats,
    };
    let first = ctx.run(None, hint)?;
    // Once the optimum is proven, a second search for the shortest gait worth as much: ties go
    // to fewer transitions, and to standing still when nothing beats it. Its incumbent is the
    // first optimum, so it can only shorten the gait; the first search's proof and bound stand.
    let best = match first {
        Found {
            best: Some(h),
            optimal: true,
            ..
        } if req.shortest_among_ties && h.flows.iter().any(|&f| f > 0) => {
            let value = measure(&arcs, &h.flows).0.get(req.task.component());
            let fallback = h.clone();
            match ctx.run(Some(value), Some(h)) {
                Ok(Found { best: Some(s), .. }) => Found {
                    best: Some(s),
                    ..first
                },
                _ => Found {
                    best: Some(fallback),
                    ..first
                },
            }
        }
        other => other,
    };
    let Some(h) = best.best else {
        return Err(if best.optimal {
            PlanError::Infeasible
        } else if stats.cuts >= req.max_cut_rounds {
            PlanError::CutRounds(req.max_cut_rounds)
        } else {
            PlanError::NoSolutionInTime(req.time_limit_s)
        });
    };
    let mut circ = Circulation::new();
    for (a, &f) in h.flows.iter().enumerate() {
        circ.add(arcs.list[a], f);
    }
    let out = RoundOut {
        cycle_counts: if cycles.is_some() {
            h.decision
        } else {
            Vec::new()
        },
        flows: h.flows,
        optimal: best.optimal,
        bound: best.bound,
        variables: stats.variables,
    };
    finish(
        graph,
        rewards,
        req,
        &arcs,
        circ,
        out,
        cycles.as_deref(),
        stats,
    )
}

/// A region of the search for a connected optimum: states it may not visit, and sets S that
/// some transition must leave.
#[derive(Clone)]
struct Region {
    banned: Vec<bool>,
    crossings: Vec<Vec<bool>>,
    /// An upper bound on the score of any gait in the region (the parent's optimum).
    bound: f64,
}

impl Region {
    /// Whether arc flows keep to the region.
    fn contains(&self, arcs: &Arcs, flows: &[u32]) -> bool {
        let uses = |a: usize| flows[a] > 0;
        (0..flows.len()).all(|a| {
            let (u, w) = arcs.ends[a];
            !uses(a) || !(self.banned[u] || self.banned[w])
        }) && self.crossings.iter().all(|inside| {
            (0..flows.len()).any(|a| {
                let (u, w) = arcs.ends[a];
                uses(a) && inside[u] && !inside[w]
            })
        })
    }
}

/// The outcome of a search: the best connected gait found, whether it is proven best, and the
/// proven bound on the optimised component (user space).
struct Found {
    best: Option<Hint>,
    optimal: bool,
    bound: Option<f64>,
}

struct Search<'a> {
    arcs: &'a Arcs,
    cycle_arcs: Option<&'a [Vec<usize>]>,
    req: &'a PlanRequest,
    deadline: Instant,
    stats: &'a mut PlanStats,
}

impl Search<'_> {
    /// Score of arc flows, higher is better: the task's component (signed), or in the
    /// tie-break, fewer transitions.
    fn score(&self, flows: &[u32], tie: Option<f64>) -> f64 {
        match tie {
            Some(_) => -(flows.iter().map(|&f| f as f64).sum::<f64>()),
            None => score(self.req, self.arcs, flows),
        }
    }

    /// The smallest improvement that counts: no two gaits' scores differ by less than the
    /// rewards' common step (one transition in the tie-break); without a step, float noise.
    fn step(&self, tie: Option<f64>, at: f64) -> f64 {
        if tie.is_some() {
            return 1.0;
        }
        let c = self.req.task.component();
        resolution_of(self.arcs.reward.iter().map(|r| r.get(c))).unwrap_or(1e-9 * at.abs().max(1.0))
    }

    /// Branch and bound over connectivity. The ILP without connectivity is solved in a region;
    /// if its optimum falls apart into parts, A (the first part) and B (the others), every
    /// connected gait of the region either avoids A, or avoids B, or visits both and so has a
    /// transition leaving A and one leaving B: three regions that cover every walkable gait and
    /// exclude this optimum. Each region's ILP only has to beat the incumbent (a cutoff row), so most die
    /// at their first LP. The result is optimal among gaits a robot can walk.
    fn run(&mut self, tie: Option<f64>, start: Option<Hint>) -> Result<Found, PlanError> {
        let n = self.arcs.states.len();
        let mut best: Option<(f64, Hint)> = start.map(|h| (self.score(&h.flows, tie), h));
        let mut open = vec![Region {
            banned: vec![false; n],
            crossings: Vec::new(),
            bound: f64::INFINITY,
        }];
        let sign = if self.req.task.maximise() { 1.0 } else { -1.0 };
        let user = |score: f64| {
            if tie.is_some() {
                None
            } else {
                Some(sign * score)
            }
        };
        loop {
            // Best bound first: the search closes the gap from the top.
            let Some(i) = (0..open.len()).max_by(|&a, &b| open[a].bound.total_cmp(&open[b].bound))
            else {
                let bound = best.as_ref().map(|b| b.0);
                return Ok(Found {
                    best: best.map(|b| b.1),
                    optimal: true,
                    bound: bound.and_then(user),
                });
            };
            let region = open.swap_remove(i);
            let inc = best.as_ref().map(|b| b.0);
            if let Some(v) = inc
                && region.bound < v + self.step(tie, v) * 0.5
            {
                continue;
            }
            let left = self.deadline.saturating_duration_since(Instant::now());
            let out_of_budget = self.stats.cuts >= self.req.max_cut_rounds;
            if left.is_zero() || out_of_budget {
                let top = open.iter().map(|r| r.bound).fold(region.bound, f64::max);
                return Ok(Found {
                    bound: user(top.max(inc.unwrap_or(f64::NEG_INFINITY)))
                        .filter(|b| b.is_finite()),
                    best: best.map(|b| b.1),
                    optimal: false,
                });
            }
            // An incumbent that lies in the region is the solver's warm start (it prunes with
            // it); otherwise a cutoff row demands a better score.
            let warm = best
                .as_ref()
                .filter(|b| region.contains(self.arcs, &b.1.flows))
                .map(|b| &b.1);
            let cutoff = match warm {
                Some(_) => None,
                None => inc.map(|v| v + self.step(tie, v) * 0.5),
            };
            let res = solve_round(
                self.arcs,
                self.cycle_arcs,
                &region,
                warm,
                self.req,
                left.as_secs_f64(),
                tie,
                cutoff,
            );
            self.stats.solves += 1;
            let out = match res {
                Ok(out) => out,
                // Nothing in this region beats the incumbent.
                Err(PlanError::Infeasible) => continue,
                Err(PlanError::NoSolutionInTime(_)) => {
                    let top = open.iter().map(|r| r.bound).fold(region.bound, f64::max);
                    return Ok(Found {
                        bound: user(top).filter(|b| b.is_finite()),
                        best: best.map(|b| b.1),
                        optimal: false,
                    });
                }
                Err(e) => return Err(e),
            };
            if self.stats.variables == 0 {
                self.stats.variables = out.variables;
            }
            let mut circ = Circulation::new();
            for (a, &f) in out.flows.iter().enumerate() {
                circ.add(self.arcs.list[a], f);
            }
            let value = self.score(&out.flows, tie);
            let parts = circ.components();
            // The region's proven bound: its optimum, or the solver's bound when time ran out.
            let region_bound = match (out.optimal, out.bound) {
                (true, _) => value,
                (false, Some(b)) if tie.is_none() => sign * b,
                _ => region.bound,
            };
            if parts.len() <= 1 {
                // A solve cut short by the time limit may return less than the incumbent.
                if best.as_ref().is_none_or(|b| value > b.0) {
                    best = Some((
                        value,
                        Hint {
                            decision: if self.cycle_arcs.is_some() {
                                out.cycle_counts
                            } else {
                                out.flows.clone()
                            },
                            flows: out.flows,
                        },
                    ));
                }
            } else {
                // The best part that is feasible on its own is a connected gait (flow
                // formulation; the cycle formulation's parts are not in its variables).
                if self.cycle_arcs.is_none()
                    && tie.is_none()
                    && let Some(h) = best_part(self.arcs, &out.flows, &parts, self.req)
                {
                    let v = self.score(&h.flows, tie);
                    if best.as_ref().is_none_or(|b| v > b.0) {
                        best = Some((v, h));
                    }
                }
                self.stats.cuts += 1;
                let pos = |s: State| self.arcs.states.binary_search(&s).unwrap_or(0);
                let mut a_set = vec![false; n];
                for &s in &parts[0] {
                    a_set[pos(s)] = true;
                }
                let mut b_set = vec![false; n];
                for part in &parts[1..] {
                    for &s in part {
                        b_set[pos(s)] = true;
                    }
                }
                let mut avoid_a = region.clone();
                let mut avoid_b = region.clone();
                let mut cross = region.clone();
                for v in 0..n {
                    avoid_a.banned[v] |= a_set[v];
                    avoid_b.banned[v] |= b_set[v];
                }
                cross.crossings.push(a_set);
                cross.crossings.push(b_set);
                // Equal bounds pop the last pushed first: the regions that avoid a part are
                // smaller ILPs whose optima prune the crossing region (4 branchings instead of 6
                // on the bench's worst 4-limb instance).
                for mut r in [cross, avoid_a, avoid_b] {
                    r.bound = region_bound;
                    open.push(r);
                }
            }
            if !out.optimal {
                // Time ran out inside this solve.
                let top = open.iter().map(|r| r.bound).fold(region_bound, f64::max);
                return Ok(Found {
                    bound: user(top).filter(|b| b.is_finite()),
                    best: best.map(|b| b.1),
                    optimal: false,
                });
            }
        }
    }
}

/// A feasible gait of one short (2-3 transition) simple cycle repeated, or two such cycles
/// sharing a state, each repeated: the best found, as arc flows. None if none is feasible.
fn short_cycle_gait(graph: &Graph, arcs: &Arcs, req: &PlanRequest) -> Option<Vec<u32>> {
    struct Short {
        arcs: Vec<usize>,
        states: Vec<State>,
        j: Reward,
        len: f64,
        time: f64,
    }
    let mut found: Vec<Short> = Vec::new();
    crate::cycles::for_each_cycle(graph, CycleBounds::between(2, 3), |c| {
        let mut s = Short {
            arcs: Vec::with_capacity(c.len()),
            states: c.to_vec(),
            j: Reward::ZERO,
            len: c.len() as f64,
            time: 0.0,
        };
        for i in 0..c.len() {
            let t = Transition::new(c[i], c[(i + 1) % c.len()]);
            if let Ok(a) = arcs.list.binary_search(&t) {
                s.j += arcs.reward[a];
                s.time += arcs.time.get(a).copied().unwrap_or(0.0);
                s.arcs.push(a);
            }
        }
        found.push(s);
        // Bounded work on big robots: the first 200,000 cycles are plenty for an incumbent.
        found.len() < 200_000
    });
    let comp = req.task.component();
    let sign = if req.task.maximise() { 1.0 } else { -1.0 };
    let fits = |j: Reward, len: f64, time: f64| {
        req.bounds.contain(j)
            && req.l_max.is_none_or(|l| len <= l as f64)
            && req
                .time_budget
                .as_ref()
                .is_none_or(|t| time <= t.t_max + TOLERANCE)
    };
    let max_k = |c: &Short| -> u32 {
        let mut k = req.l_max.map_or(u32::MAX, |l| (l as f64 / c.len) as u32);
        if let Some(t) = &req.time_budget {
            k = k.min((t.t_max / c.time + 1e-9) as u32);
        }
        k.min(64)
    };
    // (value, cycle a, times a, cycle b, times b)
    let mut best: Option<(f64, usize, u32, usize, u32)> = None;
    let mut consider = |v: f64, a: usize, ka: u32, b: usize, kb: u32| {
        if best.is_none_or(|x| v > x.0) {
            best = Some((v, a, ka, b, kb));
        }
    };
    for (i, c) in found.iter().enumerate() {
        for k in 1..=max_k(c) {
            let kf = k as f64;
            if fits(c.j * kf, c.len * kf, c.time * kf) {
                consider(sign * c.j.get(comp) * kf, i, k, i, 0);
            }
        }
    }
    // Pairs among the most promising cycles (value per transition, bounds ignored).
    let mut order: Vec<usize> = (0..found.len()).collect();
    order.sort_by(|&a, &b| {
        let va = sign * found[a].j.get(comp) / found[a].len;
        let vb = sign * found[b].j.get(comp) / found[b].len;
        vb.total_cmp(&va)
    });
    order.truncate(48);
    for (x, &a) in order.iter().enumerate() {
        for &b in &order[x + 1..] {
            let (ca, cb) = (&found[a], &found[b]);
            if !ca.states.iter().any(|s| cb.states.contains(s)) {
                continue;
            }
            for ka in 1..=max_k(ca) {
                for kb in 1..=max_k(cb) {
                    let (fa, fb) = (ka as f64, kb as f64);
                    let j = ca.j * fa + cb.j * fb;
                    if fits(j, ca.len * fa + cb.len * fb, ca.time * fa + cb.time * fb) {
                        consider(sign * j.get(comp), a, ka, b, kb);
                    }
                }
            }
        }
    }
    let (_, a, ka, b, kb) = best?;
    let mut flows = vec![0u32; arcs.list.len()];
    for &x in &found[a].arcs {
        flows[x] += ka;
    }
    for &x in &found[b].arcs {
        flows[x] += kb;
    }
    Some(flows)
}

/// J(L), len(L) and t(L) of arc flows.
fn measure(arcs: &Arcs, flows: &[u32]) -> (Reward, f64, f64) {
    let mut j = Reward::ZERO;
    let (mut len, mut time) = (0.0, 0.0);
    for (a, &f) in flows.iter().enumerate() {
        if f > 0 {
            j += arcs.reward[a] * f as f64;
            len += f as f64;
            time += arcs.time.get(a).copied().unwrap_or(0.0) * f as f64;
        }
    }
    (j, len, time)
}

fn feasible(req: &PlanRequest, arcs: &Arcs, flows: &[u32]) -> bool {
    let (j, len, time) = measure(arcs, flows);
    req.bounds.contain(j)
        && req.l_max.is_none_or(|l| len <= l as f64)
        && req
            .time_budget
            .as_ref()
            .is_none_or(|t| time <= t.t_max + TOLERANCE)
}

fn score(req: &PlanRequest, arcs: &Arcs, flows: &[u32]) -> f64 {
    let v = measure(arcs, flows).0.get(req.task.component());
    if req.task.maximise() { v } else { -v }
}

fn better(req: &PlanRequest, arcs: &Arcs, a: &[u32], b: &[u32]) -> bool {
    score(req, arcs, a) > score(req, arcs, b)
}

/// The best connected part of a disconnected flow that satisfies every bound by itself.
fn best_part(arcs: &Arcs, flows: &[u32], parts: &[Vec<State>], req: &PlanRequest) -> Option<Hint> {
    let mut best: Option<Vec<u32>> = None;
    for part in parts {
        let f: Vec<u32> = (0..flows.len())
            .map(|a| {
                let from = arcs.states[arcs.ends[a].0];
                if part.binary_search(&from).is_ok() {
                    flows[a]
                } else {
                    0
                }
            })
            .collect();
        if feasible(req, arcs, &f) && best.as_ref().is_none_or(|b| better(req, arcs, &f, b)) {
            best = Some(f);
        }
    }
    best.map(|f| Hint {
        decision: f.clone(),
        flows: f,
    })
}

/// `graph` without the states that cannot be reached from `start`.
fn reachable_from(graph: &Graph, start: State) -> Graph {
    let n = graph.model().state_count();
    let mut seen = vec![false; n];
    seen[start.index()] = true;
    let mut todo = vec![start];
    while let Some(u) = todo.pop() {
        for v in graph.successors(u) {
            if !seen[v.index()] {
                seen[v.index()] = true;
                todo.push(v);
            }
        }
    }
    let mut g = graph.clone();
    for s in graph.states() {
        if !seen[s.index()] {
            g.remove_state(s);
        }
    }
    g
}

/// The cycle formulation's values for a gait found by the flow formulation, if each of its
/// simple cycles is one the cycle formulation may use.
fn cycle_hint(
    p: &Plan,
    cycles: &[Vec<State>],
    cycle_arcs: &[Vec<usize>],
    na: usize,
) -> Option<Hint> {
    let index: std::collections::HashMap<&[State], usize> = cycles
        .iter()
        .enumerate()
        .map(|(i, c)| (c.as_slice(), i))
        .collect();
    let mut decision = vec![0u32; cycles.len()];
    let mut flows = vec![0u32; na];
    for c in &p.cycles {
        let i = *index.get(c.states.as_slice())?;
        decision[i] += c.count;
        for &a in &cycle_arcs[i] {
            flows[a] += c.count;
        }
    }
    Some(Hint { decision, flows })
}

fn collect_arcs(graph: &Graph, rewards: &Rewards, req: &PlanRequest) -> Result<Arcs, PlanError> {
    let m = graph.model();
    if rewards.model() != m {
        return Err(PlanError::BadRequest(format!(
            "the rewards are for {} limbs with {} behaviours, the graph for {} with {}",
            rewards.model().limbs(),
            rewards.model().behaviours(),
            m.limbs(),
            m.behaviours()
        )));
    }
    if req.l_max.is_none() && req.time_budget.is_none() {
        return Err(PlanError::BadRequest(
            "give l_max or t_max: without a budget the gait is unbounded".into(),
        ));
    }
    if !(req.time_limit_s > 0.0 && req.time_limit_s.is_finite()) {
        return Err(PlanError::BadRequest(format!(
            "the solver time limit must be positive, not {}",
            req.time_limit_s
        )));
    }
    for c in Component::ALL {
        let b = req.bounds.get(c);
        if b.lo.is_nan() || b.hi.is_nan() || b.lo > b.hi {
            return Err(PlanError::BadRequest(format!(
                "the bound on {} is empty: [{}, {}]",
                c.name(),
                b.lo,
                b.hi
            )));
        }
    }
    let list = graph.transitions();
    let states = graph.states();
    let mut reward = Vec::with_capacity(list.len());
    let mut time = Vec::with_capacity(list.len());
    let mut ends = Vec::with_capacity(list.len());
    for &t in &list {
        let r = rewards
            .mean(t)
            .ok_or_else(|| PlanError::MissingReward(crate::gait::transition_name(&m, t)))?;
        reward.push(r);
        if let Some(tb) = &req.time_budget {
            if tb.times.model() != m {
                return Err(PlanError::BadRequest(
                    "the transition times are for a different robot".into(),
                ));
            }
            let s = tb.times.get(t).filter(|s| *s > 0.0).ok_or_else(|| {
                PlanError::BadRequest(format!(
                    "transition {} has no positive time",
                    crate::gait::transition_name(&m, t)
                ))
            })?;
            time.push(s);
        }
        let pos = |s: State| states.binary_search(&s).unwrap_or(0);
        ends.push((pos(t.from), pos(t.to)));
    }
    // An arc used k times needs k returns through other arcs, so 2k <= len(L) <= l_max, and
    // k (T_a + T_min) <= t_max. Tight bounds make the LP relaxation, and so the search, smaller.
    let t_min = time.iter().copied().fold(f64::INFINITY, f64::min);
    let ub = (0..list.len())
        .map(|a| {
            let mut u = f64::INFINITY;
            if let Some(l) = req.l_max {
                u = u.min((l / 2) as f64);
            }
            if let Some(tb) = &req.time_budget {
                u = u.min((tb.t_max / (time[a] + t_min) + 1e-9).floor().max(0.0));
            }
            u
        })
        .collect();
    Ok(Arcs {
        list,
        reward,
        time,
        ub,
        states,
        ends,
    })
}

struct RoundOut {
    flows: Vec<u32>,
    cycle_counts: Vec<u32>,
    optimal: bool,
    bound: Option<f64>,
    variables: usize,
}

/// A known feasible, connected solution to start the search from: the value of each decision
/// variable (arc flows or cycle counts) and the resulting arc flows.
#[derive(Clone)]
struct Hint {
    decision: Vec<u32>,
    flows: Vec<u32>,
}

/// A linear expression over the ILP's columns.
type Lin = Vec<(usize, f64)>;

#[derive(Clone, Copy)]
struct Col {
    lo: f64,
    hi: f64,
    integer: bool,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Op {
    Le,
    Ge,
    Eq,
}

struct Row {
    lin: Lin,
    op: Op,
    rhs: f64,
}

/// The ILP of one round in solver-neutral form, so that microlp can be driven directly (its
/// pruning tolerance is not reachable through good_lp, its statistics only through
/// `MicroLpSolution::into_inner`) and through good_lp, and HiGHS through good_lp.
struct Ilp {
    cols: Vec<Col>,
    rows: Vec<Row>,
    objective: Lin,
    maximise: bool,
    initial: Vec<(usize, f64)>,
    /// Every feasible objective value is an integer multiple of this (when known), so the
    /// search may drop any node that cannot beat the incumbent by a whole step.
    resolution: Option<f64>,
    /// A bound on |objective| over all feasible solutions (to turn the step into the solver's
    /// relative pruning tolerance).
    magnitude: f64,
}

impl Ilp {
    fn col(&mut self, lo: f64, hi: f64, integer: bool) -> usize {
        self.cols.push(Col { lo, hi, integer });
        self.cols.len() - 1
    }
    fn row(&mut self, lin: Lin, op: Op, rhs: f64) {
        self.rows.push(Row { lin, op, rhs });
    }
}

/// Sums weighted expressions, merging repeated columns (solvers want each column once per row).
fn combine<'a>(parts: impl IntoIterator<Item = (&'a Lin, f64)>, scratch: &mut Vec<f64>) -> Lin {
    let mut touched = Vec::new();
    for (lin, w) in parts {
        if w == 0.0 {
            continue;
        }
        for &(c, k) in lin {
            if c >= scratch.len() {
                scratch.resize(c + 1, 0.0);
            }
            if scratch[c] == 0.0 {
                touched.push(c);
            }
            scratch[c] += w * k;
        }
    }
    touched.sort_unstable();
    touched.dedup();
    let mut out = Vec::with_capacity(touched.len());
    for c in touched {
        let v = scratch[c];
        scratch[c] = 0.0;
        if v != 0.0 {
            out.push((c, v));
        }
    }
    out
}

/// The common step of a set of values: the largest of a few usual units (1, 1/2, 1/4, 1/10, ...)
/// of which every value is an integer multiple (to within float noise), if any.
fn resolution_of(values: impl Iterator<Item = f64> + Clone) -> Option<f64> {
    const STEPS: [f64; 12] = [
        1.0, 0.5, 0.25, 0.2, 0.125, 0.1, 0.05, 0.025, 0.01, 0.005, 0.001, 0.0001,
    ];
    STEPS.into_iter().find(|&q| {
        values.clone().all(|v| {
            let k = v / q;
            v.is_finite() && (k - k.round()).abs() <= 1e-9 * k.abs().max(1.0)
        })
    })
}

#[allow(clippy::too_many_arguments)]
fn solve_round(
    arcs: &Arcs,
    cycle_arcs: Option<&[Vec<usize>]>,
    region: &Region,
    hint: Option<&Hint>,
    req: &PlanRequest,
    limit: f64,
    tie: Option<f64>,
    cutoff: Option<f64>,
) -> Result<RoundOut, PlanError> {
    let na = arcs.list.len();
    // Arcs that touch a state the region bans carry nothing.
    let banned: Vec<bool> = arcs
        .ends
        .iter()
        .map(|&(u, w)| region.banned[u] || region.banned[w])
        .collect();
    let mut ilp = Ilp {
        cols: Vec::new(),
        rows: Vec::new(),
        objective: Vec::new(),
        maximise: req.task.maximise(),
        initial: Vec::new(),
        resolution: None,
        magnitude: 1.0,
    };
    // f_a: a column per arc, or the sum of the cycle columns through it.
    let mut flow: Vec<Lin> = vec![Vec::new(); na];
    let mut decision: Vec<usize> = Vec::new();
    match cycle_arcs {
        None => {
            for a in 0..na {
                let v = ilp.col(0.0, if banned[a] { 0.0 } else { arcs.ub[a] }, true);
                flow[a].push((v, 1.0));
                decision.push(v);
            }
            // Conservation: every state is left as often as it is entered.
            let mut net: Vec<Lin> = vec![Vec::new(); arcs.states.len()];
            for (a, &(u, w)) in arcs.ends.iter().enumerate() {
                net[u].push((decision[a], 1.0));
                net[w].push((decision[a], -1.0));
            }
            for lin in net {
                if !lin.is_empty() {
                    ilp.row(lin, Op::Eq, 0.0);
                }
            }
        }
        Some(cycles) => {
            for c in cycles {
                let len = c.len() as f64;
                let mut ub = f64::INFINITY;
                if let Some(l) = req.l_max {
                    ub = ub.min((l as f64 / len).floor());
                }
                if let Some(tb) = &req.time_budget {
                    let t: f64 = c.iter().map(|&a| arcs.time[a]).sum();
                    ub = ub.min((tb.t_max / t + 1e-9).floor());
                }
                if c.iter().any(|&a| banned[a]) {
                    ub = 0.0;
                }
                let v = ilp.col(0.0, ub.max(0.0), true);
                for &a in c {
                    flow[a].push((v, 1.0));
                }
                decision.push(v);
            }
        }
    }
    let mut scratch = Vec::new();
    // J(L) per component.
    let total: Vec<Lin> = Component::ALL
        .into_iter()
        .map(|c| {
            combine(
                (0..na).map(|a| (&flow[a], arcs.reward[a].get(c))),
                &mut scratch,
            )
        })
        .collect();
    for (k, c) in Component::ALL.into_iter().enumerate() {
        let b = req.bounds.get(c);
        if b.lo.is_finite() {
            ilp.row(total[k].clone(), Op::Ge, b.lo);
        }
        if b.hi.is_finite() {
            ilp.row(total[k].clone(), Op::Le, b.hi);
        }
    }
    let len = combine(flow.iter().map(|f| (f, 1.0)), &mut scratch);
    if let Some(l) = req.l_max {
        ilp.row(len.clone(), Op::Le, l as f64);
    }
    if let Some(tb) = &req.time_budget {
        let t = combine((0..na).map(|a| (&flow[a], arcs.time[a])), &mut scratch);
        ilp.row(t, Op::Le, tb.t_max);
    }
    // The region's crossings: some transition leaves S (integer flows: at least one).
    for inside in &region.crossings {
        let leaving = (0..na).filter(|&a| {
            let (u, w) = arcs.ends[a];
            inside[u] && !inside[w]
        });
        let lin = combine(leaving.map(|a| (&flow[a], 1.0)), &mut scratch);
        ilp.row(lin, Op::Ge, 1.0);
    }
    if let Some(h) = hint {
        ilp.initial.extend(
            decision
                .iter()
                .zip(&h.decision)
                .map(|(&v, &k)| (v, k as f64)),
        );
    }
    let component = req.task.component();
    ilp.objective = total[component as usize].clone();
    // Every gait's value is sum_a f_a r_a with integer f_a: a multiple of the rewards' common
    // step. |J| <= len(L) max|r| bounds it.
    ilp.resolution = resolution_of(arcs.reward.iter().map(|r| r.get(component)));
    let max_r = arcs
        .reward
        .iter()
        .map(|r| r.get(component).abs())
        .fold(0.0, f64::max);
    let max_len = match (req.l_max, &req.time_budget) {
        (Some(l), _) => l as f64,
        (None, Some(tb)) => {
            let t_min = arcs.time.iter().copied().fold(f64::INFINITY, f64::min);
            (tb.t_max / t_min).floor()
        }
        (None, None) => f64::INFINITY,
    };
    ilp.magnitude = (max_len * max_r).max(1.0);
    if let Some(best) = tie {
        // The tie-break: the shortest gait among those worth the optimum. With a common step
        // q, anything within q/2 of the optimum equals it; without one, float noise only.
        let slack = ilp
            .resolution
            .map_or(1e-9 * best.abs().max(1.0), |q| q / 2.0);
        if ilp.maximise {
            ilp.row(ilp.objective.clone(), Op::Ge, best - slack);
        } else {
            ilp.row(ilp.objective.clone(), Op::Le, best + slack);
        }
        ilp.objective = len;
        ilp.maximise = false;
        // len(L) is a whole number.
        ilp.resolution = Some(1.0);
        ilp.magnitude = max_len.max(1.0);
    }
    // Only gaits that beat the incumbent's score by a step: a region with none is infeasible,
    // which the solver usually sees at its first LP.
    if let Some(c) = cutoff {
        match tie {
            Some(_) => ilp.row(ilp.objective.clone(), Op::Le, -c),
            None if ilp.maximise => ilp.row(ilp.objective.clone(), Op::Ge, c),
            None => ilp.row(ilp.objective.clone(), Op::Le, -c),
        }
    }
    let (values, optimal, bound) = match req.backend {
        Backend::MicroLp => run_microlp(&ilp, limit)?,
        Backend::GoodLpMicroLp => run_good_lp_microlp(&ilp, limit)?,
        Backend::Highs => run_highs(&ilp, limit)?,
    };
    let eval = |lin: &Lin| lin.iter().map(|&(c, k)| values[c] * k).sum::<f64>();
    let flows = flow.iter().map(|f| to_count(eval(f))).collect();
    let cycle_counts = if cycle_arcs.is_some() {
        decision.iter().map(|&v| to_count(values[v])).collect()
    } else {
        Vec::new()
    };
    Ok(RoundOut {
        flows,
        cycle_counts,
        optimal,
        bound,
        variables: decision.len(),
    })
}

fn to_count(v: f64) -> u32 {
    if v > 0.5 { v.round() as u32 } else { 0 }
}

/// Column values, whether proven optimal, and the proven bound on the objective.
type Solved = (Vec<f64>, bool, Option<f64>);

fn run_microlp(ilp: &Ilp, limit: f64) -> Result<Solved, PlanError> {
    use microlp::{ComparisonOp, LinearExpr, OptimizationDirection, Problem, SolveOutcome};
    let mut p = Problem::new(if ilp.maximise {
        OptimizationDirection::Maximize
    } else {
        OptimizationDirection::Minimize
    });
    let mut obj = vec![0.0; ilp.cols.len()];
    for &(c, k) in &ilp.objective {
        obj[c] += k;
    }
    let vars: Vec<microlp::Variable> = ilp
        .cols
        .iter()
        .zip(&obj)
        .map(|(c, &k)| {
            if c.integer {
                let clamp = |v: f64| v.clamp(i32::MIN as f64, i32::MAX as f64) as i32;
                p.add_integer_var(k, (clamp(c.lo.ceil()), clamp(c.hi.floor())))
            } else {
                p.add_var(k, (c.lo, c.hi))
            }
        })
        .collect();
    for r in &ilp.rows {
        let mut e = LinearExpr::empty();
        for &(c, k) in &r.lin {
            e.add(vars[c], k);
        }
        let op = match r.op {
            Op::Le => ComparisonOp::Le,
            Op::Ge => ComparisonOp::Ge,
            Op::Eq => ComparisonOp::Eq,
        };
        p.add_constraint(e, op, r.rhs);
    }
    let mut opts = microlp::SolveOptions::default();
    opts.time_limit = Some(std::time::Duration::from_secs_f64(limit.max(0.0)));
    if !ilp.initial.is_empty() {
        opts.warm_start = Some(ilp.initial.iter().map(|&(c, v)| (vars[c], v)).collect());
    }
    // No gait's value lies strictly between two multiples of the step, so a node whose bound
    // does not beat the incumbent by (almost) a whole step holds nothing better: microlp's
    // relative pruning tolerance, scaled so that it stays below one step for every possible
    // incumbent (|incumbent| <= magnitude).
    if let Some(q) = ilp.resolution {
        opts.tolerances.prune_epsilon = 0.9 * q / ilp.magnitude.max(1.0);
    }
    let sol = match p.solve_with(opts) {
        Ok(SolveOutcome::Solution(s)) => s,
        Ok(SolveOutcome::Interrupted(_)) => return Err(PlanError::NoSolutionInTime(limit)),
        Err(microlp::Error::Infeasible) => return Err(PlanError::Infeasible),
        Err(microlp::Error::Unbounded) => {
            return Err(PlanError::BadRequest("the objective is unbounded".into()));
        }
        Err(e) => return Err(PlanError::Solver(e.to_string())),
    };
    let optimal = matches!(sol.status(), microlp::SolutionStatus::Optimal);
    let values = vars.iter().map(|&v| sol.var_value(v)).collect();
    Ok((values, optimal, sol.stats().best_bound))
}

/// The round's ILP as a good_lp problem: the variables in column order, the objective, and
/// the rows as constraints (each backend adds them to its own model).
fn good_lp_problem(
    ilp: &Ilp,
) -> (
    good_lp::variable::UnsolvedProblem,
    Vec<good_lp::Variable>,
    Vec<good_lp::Constraint>,
) {
    use good_lp::{Expression, ProblemVariables, variable};
    let mut pv = ProblemVariables::new();
    let vars: Vec<good_lp::Variable> = ilp
        .cols
        .iter()
        .map(|c| {
            let v = variable().min(c.lo).max(c.hi);
            pv.add(if c.integer { v.integer() } else { v })
        })
        .collect();
    let expr = |lin: &Lin| {
        let mut e = Expression::with_capacity(lin.len());
        for &(c, k) in lin {
            e.add_mul(k, vars[c]);
        }
        e
    };
    let objective = expr(&ilp.objective);
    let problem = if ilp.maximise {
        pv.maximise(objective)
    } else {
        pv.minimise(objective)
    };
    let rows = ilp
        .rows
        .iter()
        .map(|r| {
            let e = expr(&r.lin);
            match r.op {
                Op::Le => e.leq(r.rhs),
                Op::Ge => e.geq(r.rhs),
                Op::Eq => e.eq(r.rhs),
            }
        })
        .collect();
    (problem, vars, rows)
}

/// microlp through good_lp: the same ILP and the same exact optimality (good_lp asks microlp
/// for a zero MIP gap), but with microlp's default pruning tolerance (1e-9 relative), since
/// good_lp has no way to pass the step-wide one `run_microlp` sets: the search explores the
/// nodes that could only tie the incumbent, which makes it slower, never different in value.
fn run_good_lp_microlp(ilp: &Ilp, limit: f64) -> Result<Solved, PlanError> {
    use good_lp::{
        ResolutionError, Solution, SolutionStatus, SolverModel, WithInitialSolution, WithTimeLimit,
    };
    let (problem, vars, rows) = good_lp_problem(ilp);
    let mut model = problem
        .using(good_lp::microlp)
        .with_time_limit(limit.max(0.0));
    if !ilp.initial.is_empty() {
        model = model.with_initial_solution(ilp.initial.iter().map(|&(c, v)| (vars[c], v)));
    }
    for r in rows {
        model = model.with(r);
    }
    let sol = model.solve().map_err(|e| match e {
        ResolutionError::Infeasible => PlanError::Infeasible,
        ResolutionError::Unbounded => PlanError::BadRequest("the objective is unbounded".into()),
        // good_lp's words for microlp's interrupted outcome: no feasible gait before the limit.
        ResolutionError::Other(s) if s.contains("Time limit") => PlanError::NoSolutionInTime(limit),
        other => PlanError::Solver(other.to_string()),
    })?;
    // good_lp maps microlp's termination: ProvenOptimal -> Optimal; time (or node) limit with
    // an incumbent -> TimeLimit, which is "not proven optimal". (GapLimit cannot happen with
    // the zero gap.)
    let optimal = matches!(sol.status(), SolutionStatus::Optimal);
    let values = vars.iter().map(|&v| sol.value(v)).collect();
    // good_lp's own Solution has no bound; its escape hatch to microlp's solution does.
    let bound = sol.into_inner().stats().best_bound;
    Ok((values, optimal, bound))
}

#[cfg(feature = "highs")]
fn run_highs(ilp: &Ilp, limit: f64) -> Result<Solved, PlanError> {
    use good_lp::{
        ResolutionError, Solution, SolutionStatus, SolverModel, WithInitialSolution, WithTimeLimit,
    };
    let (problem, vars, rows) = good_lp_problem(ilp);
    // Exact optimality, as with microlp (HiGHS stops at a 0.01% relative gap by default).
    let mut model = problem
        .using(good_lp::highs)
        .set_threads(1)
        .set_mip_rel_gap(0.0)
        .map_err(|e| PlanError::Solver(e.to_string()))?
        .with_time_limit(limit.max(1e-3));
    if !ilp.initial.is_empty() {
        model = model.with_initial_solution(ilp.initial.iter().map(|&(c, v)| (vars[c], v)));
    }
    for r in rows {
        model = model.with(r);
    }
    let sol = model.solve().map_err(|e| match e {
        ResolutionError::Infeasible => PlanError::Infeasible,
        ResolutionError::Unbounded => PlanError::BadRequest("the objective is unbounded".into()),
        ResolutionError::Other(s) if s.contains("Time limit") => PlanError::NoSolutionInTime(limit),
        // What good_lp makes of HiGHS stopping at its time limit before any solution.
        other if other.to_string().contains("NoSolutionFound") => {
            PlanError::NoSolutionInTime(limit)
        }
        other => PlanError::Solver(other.to_string()),
    })?;
    // good_lp calls HiGHS's "optimal" GapLimit when any gap remains; with the relative gap set
    // to 0 that is only HiGHS's absolute tolerance (1e-6).
    let optimal = matches!(
        sol.status(),
        SolutionStatus::Optimal | SolutionStatus::GapLimit
    );
    Ok((vars.iter().map(|&v| sol.value(v)).collect(), optimal, None))
}

#[cfg(not(feature = "highs"))]
fn run_highs(_: &Ilp, _: f64) -> Result<Solved, PlanError> {
    Err(PlanError::BadRequest(
        "this build has no HiGHS: rebuild the planner with the `highs` feature".into(),
    ))
}

#[allow(clippy::too_many_arguments)]
fn finish(
    graph: &Graph,
    rewards: &Rewards,
    req: &PlanRequest,
    arcs: &Arcs,
    circ: Circulation,
    out: RoundOut,
    cycles: Option<&[Vec<State>]>,
    stats: PlanStats,
) -> Result<Plan, PlanError> {
    let m = graph.model();
    let objective = circ.reward(rewards).unwrap_or(Reward::ZERO);
    let time = req.time_budget.as_ref().map(|_| {
        circ.iter()
            .map(|(t, k)| {
                let a = arcs.list.binary_search(&t).unwrap_or(0);
                arcs.time[a] * k as f64
            })
            .sum()
    });
    // The walk starts at the robot's state when the gait passes through it; otherwise at the
    // gait state nearest to it, with the transit path to get there.
    let mut transit = Vec::new();
    let entry = match req.start {
        Some(s) if !circ.is_empty() => {
            let on = circ.states();
            if on.binary_search(&s).is_ok() {
                Some(s)
            } else {
                let best = on
                    .iter()
                    .filter_map(|&g| transit_path(graph, s, g))
                    .min_by_key(|p| p.len())
                    .ok_or_else(|| PlanError::StartCannotReachGait(m.format_state(s)))?;
                let e = best.last().copied();
                transit = best;
                e
            }
        }
        _ => None,
    };
    let gait = Gait::from_circulation(&circ, entry, &m)
        .map_err(|e| PlanError::Solver(format!("internal: {e}")))?;
    let cycles = match cycles {
        Some(cs) => cs
            .iter()
            .zip(&out.cycle_counts)
            .filter(|(_, k)| **k > 0)
            .map(|(c, &k)| CycleCount {
                states: c.clone(),
                count: k,
            })
            .collect(),
        None => gait.cycles(),
    };
    let value = objective.get(req.task.component());
    let gap = if out.optimal {
        Some(0.0)
    } else {
        out.bound
            .map(|b| ((b - value).abs() / b.abs().max(1.0)).max(0.0))
    };
    // A gait that reaches the proven bound is optimal, however the search ended.
    let optimal = out.optimal || gap.is_some_and(|g| g <= 1e-9);
    Ok(Plan {
        bound: out.bound,
        gap,
        length: circ.len(),
        gait,
        transit,
        circulation: circ,
        objective,
        time,
        cycles,
        optimal,
        stats,
    })
}
