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

mod arcs;
mod backends;
pub mod decide;
mod ilp;
mod request;
pub mod risk;
mod walks;

pub use request::*;

use crate::cycles::simple_cycles;
use crate::gait::{Circulation, CycleCount, Gait, transit_path};
use crate::graph::{Graph, Transition};
use crate::model::State;
use crate::rewards::{Reward, Rewards};
use arcs::*;
use ilp::*;
use std::time::Instant;
use walks::{SEARCH_MAX_LEN, WalkSearch};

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
    let req = req.normalised()?;
    let deadline = Instant::now().checked_add(limit).ok_or_else(|| {
        PlanError::BadRequest(format!(
            "the solver time limit {} s is beyond the clock",
            req.time_limit_s
        ))
    })?;
    plan_until(graph, rewards, &req, deadline)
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
    // The longest gait the budgets allow: l_max, and t_max over the quickest transition.
    let longest = {
        let mut l = f64::from(req.l_max.unwrap_or(MAX_L_MAX));
        if let Some(tb) = &req.time_budget {
            let t_min = arcs.time.iter().copied().fold(f64::INFINITY, f64::min);
            l = l.min((tb.t_max / t_min + 1e-9).floor());
        }
        l.max(0.0) as u32
    };
    // Walks too long for the search's tables go to the flow ILP.
    let fallback;
    let req = match req.formulation {
        Formulation::Search if longest > SEARCH_MAX_LEN => {
            let mut r = req.clone();
            r.formulation = Formulation::Flow;
            fallback = r;
            &fallback
        }
        _ => req,
    };
    if req.formulation == Formulation::Search {
        // No short-cycle hint: the search's own first tables offer better walks, sooner (the
        // hint's enumeration of 2- and 3-cycles was half the time at m = 6).
        let found = WalkSearch::new(&arcs, req, longest, deadline).run(None);
        let stats = PlanStats {
            nodes: found.nodes,
            tables: found.duals,
            ..PlanStats::default()
        };
        let Some(flows) = found.flows else {
            return Err(if found.optimal {
                PlanError::Infeasible
            } else {
                PlanError::NoSolutionInTime(req.time_limit_s)
            });
        };
        let mut circ = Circulation::new();
        for (a, &f) in flows.iter().enumerate() {
            circ.add(arcs.list[a], f);
        }
        let out = RoundOut {
            cycle_counts: Vec::new(),
            flows,
            optimal: found.optimal,
            bound: found.bound,
            variables: 0,
        };
        return finish(graph, rewards, req, &arcs, circ, out, None, stats);
    }
    let cycles = match req.formulation {
        Formulation::Search | Formulation::Flow => None,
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
            let value = measure(&arcs, &h.flows).0.get(req.objective.component());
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
    let value = objective.get(req.objective.component());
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
