//! The arcs a plan may use with their data, checked against the request; the short-cycle
//! incumbent; measures of arc flows shared by the searches.

#![allow(clippy::needless_range_loop)]

use super::request::*;
use crate::cycles::CycleBounds;
use crate::graph::{Graph, Transition};
use crate::model::State;
use crate::rewards::{Component, Reward, Rewards};

/// The arcs of the ILP and their data.
pub(crate) struct Arcs {
    pub(crate) list: Vec<Transition>,
    pub(crate) reward: Vec<Reward>,
    pub(crate) time: Vec<f64>,
    /// Upper bound on each arc's uses.
    pub(crate) ub: Vec<f64>,
    /// States of the graph, and each arc's endpoints as positions in it.
    pub(crate) states: Vec<State>,
    pub(crate) ends: Vec<(usize, usize)>,
}

/// A feasible gait of one short (2-3 transition) simple cycle repeated, or two such cycles
/// sharing a state, each repeated: the best found, as arc flows. None if none is feasible.
pub(crate) fn short_cycle_gait(graph: &Graph, arcs: &Arcs, req: &PlanRequest) -> Option<Vec<u32>> {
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
    let comp = req.objective.component();
    let sign = if req.objective.maximise() { 1.0 } else { -1.0 };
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
pub(crate) fn measure(arcs: &Arcs, flows: &[u32]) -> (Reward, f64, f64) {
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

pub(crate) fn feasible(req: &PlanRequest, arcs: &Arcs, flows: &[u32]) -> bool {
    let (j, len, time) = measure(arcs, flows);
    req.bounds.contain(j)
        && req.l_max.is_none_or(|l| len <= l as f64)
        && req
            .time_budget
            .as_ref()
            .is_none_or(|t| time <= t.t_max + TOLERANCE)
}

pub(crate) fn score(req: &PlanRequest, arcs: &Arcs, flows: &[u32]) -> f64 {
    let v = measure(arcs, flows).0.get(req.objective.component());
    if req.objective.maximise() { v } else { -v }
}

pub(crate) fn better(req: &PlanRequest, arcs: &Arcs, a: &[u32], b: &[u32]) -> bool {
    score(req, arcs, a) > score(req, arcs, b)
}

/// `graph` without the states that cannot be reached from `start`.
pub(crate) fn reachable_from(graph: &Graph, start: State) -> Graph {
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

pub(crate) fn collect_arcs(
    graph: &Graph,
    rewards: &Rewards,
    req: &PlanRequest,
) -> Result<Arcs, PlanError> {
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
        // The daemon builds rewards in memory, so the CSV reader's check is made here too.
        if let Some((component, value)) = r.out_of_range() {
            return Err(PlanError::RewardOutOfRange {
                arc: crate::gait::transition_name(&m, t),
                component,
                value,
            });
        }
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
            if s > MAX_T_MAX_S {
                return Err(PlanError::TimeOutOfRange {
                    arc: crate::gait::transition_name(&m, t),
                    seconds: s,
                });
            }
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

/// A known feasible, connected solution to start the search from: the value of each decision
/// variable (arc flows or cycle counts) and the resulting arc flows.
#[derive(Clone)]
pub(crate) struct Hint {
    pub(crate) decision: Vec<u32>,
    pub(crate) flows: Vec<u32>,
}

/// The common step of a set of values: the largest of a few usual units (1, 1/2, 1/4, 1/10, ...)
/// of which every value is an integer multiple (to within float noise), if any.
pub(crate) fn resolution_of(values: impl Iterator<Item = f64> + Clone) -> Option<f64> {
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
