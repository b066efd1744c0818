//! Does the choice of gait depend on arcs the robot knows too little (issue 13 item 4)? If so,
//! which arcs would decide it?
//!
//! The chosen gait (the incumbent I) is put against the best challenger C its uncertainty allows.
//! With mu_a the learned mean of arc a, v_a the variance of that mean, z the confidence, the
//! objective's sign s (+1 when maximising) and u_G(a) how often gait G uses arc a:
//!
//! - **The gain** of C over I is the most C could beat I by if every arc the two use a different
//!   number of times were off by z standard deviations in C's favour:
//!   s sum (u_C - u_I) mu_a + z sum |u_C - u_I| sqrt(v_a), on the objective's component. Arcs
//!   the two use equally count the same in both and decide nothing.
//! - **The search** for C plans on a duel table: every arc I uses valued pessimistically,
//!   mu_a - s z sqrt(v_a), every other arc optimistically, mu_a + s z sqrt(v_a). That is the gain
//!   exactly for a challenger that uses I's arcs at most as often as I does; one that uses them
//!   more is under-valued by the search (the exact value is piecewise linear in the uses, which a
//!   single value per arc cannot hold), but its gain is computed exactly.
//! - **The bounds** are widened by z sigma_J of the challenger (a gait the means put just outside
//!   a bound may be inside it in truth), found as in [`super::risk`]: the margins only grow, at
//!   most [`super::risk::MAX_ROUNDS`] plans. A challenger must keep the bounds within its own
//!   z sigma_J.
//!
//! When the gain is small (the caller's threshold), no plausible error in the table changes the
//! decision. When it is large, the arcs with u_C(a) != u_I(a) are the ones whose samples decide.
//! The per-arc spread sum |u_C - u_I| sqrt(v) is a linear stand-in for the standard deviation of
//! the difference (it is >= it), so the gain errs towards sampling, not against it.

use super::risk::{
    MAX_ROUNDS, RiskError, checked_variance, circulation_sigma, set, shifted, tightened,
};
use super::{Plan, PlanError, PlanRequest, plan};
use crate::gait::Circulation;
use crate::graph::{Graph, Transition};
use crate::rewards::{Component, Reward, Rewards};
use crate::task::TOLERANCE;

/// The best challenger to a chosen gait, and the arcs that would decide between them.
#[derive(Debug, Clone, PartialEq)]
pub struct Challenge {
    /// The challenger's plan, its `objective` J on the learned means.
    pub plan: Plan,
    /// How much more the challenger could make than the incumbent in the objective's direction
    /// if every arc the two use differently were off by z standard deviations in its favour.
    pub gain: f64,
    /// The arcs the two gaits use a different number of times, the largest uncertainty on the
    /// objective's component (|u_C - u_I| sqrt(v)) first.
    pub arcs: Vec<Transition>,
}

/// The best challenger to `incumbent` (a circulation on `graph`, usually the plan of `req` on
/// `rewards`) at confidence `z`; None when it is the incumbent itself (nothing the uncertainty
/// allows beats it). `variance(t)` is the variance of arc t's learned mean about its truth.
pub fn challenge(
    graph: &Graph,
    rewards: &Rewards,
    variance: &dyn Fn(Transition) -> Reward,
    req: &PlanRequest,
    incumbent: &Circulation,
    z: f64,
) -> Result<Option<Challenge>, RiskError> {
    if !(z.is_finite() && z >= 0.0) {
        return Err(RiskError::BadRisk { z, kappa: 0.0 });
    }
    let oc = req.objective.component();
    let sign = if req.objective.maximise() { 1.0 } else { -1.0 };
    // The duel table: the incumbent's arcs pessimistic, every other arc optimistic.
    let mut duel = rewards.clone();
    for t in graph.transitions() {
        let v = checked_variance(variance, rewards, t)?;
        let Some(stats) = rewards.get(t) else {
            continue;
        };
        let toward = if incumbent.uses(t) > 0 { -1.0 } else { 1.0 };
        let moved = shifted(stats, oc, toward * sign * z * v.get(oc).sqrt());
        duel.set(t, moved)
            .map_err(|e| PlanError::BadRequest(e.to_string()))?;
    }
    let value = |c: &Circulation| -> f64 {
        c.iter()
            .filter_map(|(t, u)| duel.mean(t).map(|m| m.get(oc) * f64::from(u)))
            .sum::<f64>()
            * sign
    };
    let t0 = std::time::Instant::now();
    let mut margins = Reward::ZERO;
    let mut best: Option<(f64, Plan)> = None;
    for _ in 0..MAX_ROUNDS {
        let Some(bounds) = tightened(req, margins * -1.0) else {
            break;
        };
        let left = req.time_limit_s - t0.elapsed().as_secs_f64();
        if left <= 0.0 {
            break;
        }
        let mut r = req.clone();
        r.bounds = bounds;
        r.time_limit_s = left;
        let mut p = match plan(graph, &duel, &r) {
            Ok(p) => p,
            // Nothing within the widened bounds (the incumbent standing still, say), or out of
            // time with a challenger in hand.
            Err(PlanError::Infeasible) => break,
            Err(_) if best.is_some() => break,
            Err(e) => return Err(e.into()),
        };
        let mut j = Reward::ZERO;
        for (t, u) in p.circulation.iter() {
            if let Some(m) = rewards.mean(t) {
                j += m * f64::from(u);
            }
        }
        p.objective = j;
        // Plausible: its J on the means within the bounds widened by its own z sigma_J.
        let sigma = circulation_sigma(&p.circulation, variance);
        let mut needed = margins;
        let mut plausible = true;
        for c in Component::ALL {
            let b = req.bounds.get(c);
            if b.lo == f64::NEG_INFINITY && b.hi == f64::INFINITY {
                continue;
            }
            let m = z * sigma.get(c);
            if m > needed.get(c) {
                set(&mut needed, c, m);
            }
            let jc = j.get(c);
            plausible &= jc >= b.lo - m - TOLERANCE && jc <= b.hi + m + TOLERANCE;
        }
        if plausible {
            let v = value(&p.circulation);
            if best.as_ref().is_none_or(|(bv, _)| v > *bv + TOLERANCE) {
                best = Some((v, p));
            }
        }
        if needed == margins {
            break;
        }
        margins = needed;
    }
    let Some((_, challenger)) = best else {
        return Ok(None);
    };
    // The exact gain of the challenger found: the difference on the means, plus z spreads of
    // every arc the two use differently.
    let mut gain = 0.0;
    let mut arcs: Vec<(f64, Transition)> = Vec::new();
    for t in graph.transitions() {
        let (uc, ui) = (challenger.circulation.uses(t), incumbent.uses(t));
        if uc == ui {
            continue;
        }
        let mu = rewards.mean(t).map_or(0.0, |m| m.get(oc));
        let spread = f64::from(uc.abs_diff(ui)) * variance(t).get(oc).sqrt();
        gain += sign * (f64::from(uc) - f64::from(ui)) * mu + z * spread;
        arcs.push((spread, t));
    }
    if arcs.is_empty() || gain <= TOLERANCE {
        return Ok(None);
    }
    arcs.sort_by(|a, b| b.0.total_cmp(&a.0));
    Ok(Some(Challenge {
        plan: challenger,
        gain,
        arcs: arcs.into_iter().map(|(_, t)| t).collect(),
    }))
}
