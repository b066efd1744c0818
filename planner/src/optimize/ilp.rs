//! The ILP search: the flow or cycle formulation per region, branched on connectivity.

#![allow(clippy::needless_range_loop)]

use super::arcs::*;
use super::backends::*;
use super::request::*;
use crate::gait::Circulation;
use crate::model::State;
use crate::rewards::Component;
use std::time::Instant;

/// A region of the search for a connected optimum: states it may not visit, and sets S that
/// some transition must leave.
#[derive(Clone)]
pub(crate) struct Region {
    pub(crate) banned: Vec<bool>,
    pub(crate) crossings: Vec<Vec<bool>>,
    /// An upper bound on the score of any gait in the region (the parent's optimum).
    pub(crate) bound: f64,
}

impl Region {
    /// Whether arc flows keep to the region.
    pub(crate) fn contains(&self, arcs: &Arcs, flows: &[u32]) -> bool {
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
pub(crate) struct Found {
    pub(crate) best: Option<Hint>,
    pub(crate) optimal: bool,
    pub(crate) bound: Option<f64>,
}

pub(crate) struct Search<'a> {
    pub(crate) arcs: &'a Arcs,
    pub(crate) cycle_arcs: Option<&'a [Vec<usize>]>,
    pub(crate) req: &'a PlanRequest,
    pub(crate) deadline: Instant,
    pub(crate) stats: &'a mut PlanStats,
}

impl Search<'_> {
    /// Score of arc flows, higher is better: the task's component (signed), or in the
    /// tie-break, fewer transitions.
    pub(crate) fn score(&self, flows: &[u32], tie: Option<f64>) -> f64 {
        match tie {
            Some(_) => -(flows.iter().map(|&f| f as f64).sum::<f64>()),
            None => score(self.req, self.arcs, flows),
        }
    }

    /// The smallest improvement that counts: no two gaits' scores differ by less than the
    /// rewards' common step (one transition in the tie-break); without a step, float noise.
    pub(crate) fn step(&self, tie: Option<f64>, at: f64) -> f64 {
        if tie.is_some() {
            return 1.0;
        }
        let c = self.req.objective.component();
        resolution_of(self.arcs.reward.iter().map(|r| r.get(c))).unwrap_or(1e-9 * at.abs().max(1.0))
    }

    /// Branch and bound over connectivity. The ILP without connectivity is solved in a region;
    /// if its optimum falls apart into parts, A (the first part) and B (the others), every
    /// connected gait of the region either avoids A, or avoids B, or visits both and so has a
    /// transition leaving A and one leaving B: three regions that cover every walkable gait and
    /// exclude this optimum. Each region's ILP only has to beat the incumbent (a cutoff row), so most die
    /// at their first LP. The result is optimal among gaits a robot can walk.
    pub(crate) fn run(
        &mut self,
        tie: Option<f64>,
        start: Option<Hint>,
    ) -> Result<Found, PlanError> {
        let n = self.arcs.states.len();
        let mut best: Option<(f64, Hint)> = start.map(|h| (self.score(&h.flows, tie), h));
        let mut open = vec![Region {
            banned: vec![false; n],
            crossings: Vec::new(),
            bound: f64::INFINITY,
        }];
        let sign = if self.req.objective.maximise() {
            1.0
        } else {
            -1.0
        };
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

/// The best connected part of a disconnected flow that satisfies every bound by itself.
pub(crate) fn best_part(
    arcs: &Arcs,
    flows: &[u32],
    parts: &[Vec<State>],
    req: &PlanRequest,
) -> Option<Hint> {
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

/// The cycle formulation's values for a gait found by the flow formulation, if each of its
/// simple cycles is one the cycle formulation may use.
pub(crate) fn cycle_hint(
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

pub(crate) struct RoundOut {
    pub(crate) flows: Vec<u32>,
    pub(crate) cycle_counts: Vec<u32>,
    pub(crate) optimal: bool,
    pub(crate) bound: Option<f64>,
    pub(crate) variables: usize,
}

/// Sums weighted expressions, merging repeated columns (solvers want each column once per row).
pub(crate) fn combine<'a>(
    parts: impl IntoIterator<Item = (&'a Lin, f64)>,
    scratch: &mut Vec<f64>,
) -> Lin {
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

#[allow(clippy::too_many_arguments)]
pub(crate) fn solve_round(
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
        maximise: req.objective.maximise(),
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
    let component = req.objective.component();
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

pub(crate) fn to_count(v: f64) -> u32 {
    if v > 0.5 { v.round() as u32 } else { 0 }
}
