//! Risk-aware planning: gaits whose bounds hold in truth with a chosen probability, and an
//! objective that weighs the learned mean against its uncertainty (issue 13 item 4; the T-RO
//! 2025 follow-up of the paper, Freeman, Mahendran and Vikas, treats rewards as distributions).
//!
//! Why: a gait is chosen because its learned J is high, so it is truly lower on average (the
//! winner's curse). With the learned means a gait planned at J_y = 0.97 against the bound 1 was
//! truly 0.8 in one e2e run. Each arc a's learned mean is off its truth by an error of variance
//! v_a (the caller's: the learner's s_a^2 / W_a); a gait that uses arc a u_a times is off by
//! sum u_a e_a, of variance sigma_J^2 = sum u_a^2 v_a (the same error repeats u_a times).
//!
//! - **Bounds** become lo + z sigma_J <= J <= hi - z sigma_J on every bounded component, so that
//!   each holds in truth with probability Phi(z) under Gaussian errors (z = 1.645: 95 %). sigma_J
//!   depends on the gait (quadratically in how often it repeats an arc), which makes the
//!   constraint non-linear. So the ILP is solved with the bounds tightened by the margins
//!   z sigma_J of the gait found, the margins only growing, until a gait keeps its own margins
//!   (at most [`MAX_ROUNDS`] plans); and that again at shorter l_max (2/3, 1/2, 1/3, 1/4 of it),
//!   since a shorter gait repeats its arcs less. The best gait that keeps its own margins is
//!   returned: every answer keeps its promise, but it is the best found, not a proven optimum
//!   of the chance-constrained problem. Standing still (sigma 0) keeps any bound around 0.
//! - **Objective:** sum u_a (mean_a -/+ kappa sqrt(v_a)), so the mean less kappa times a
//!   linear stand-in for sigma_J (sum u_a sqrt(v_a) >= sigma_J): it prefers arcs it knows.
//!
//! z = 0 and kappa = 0 is [`plan`] on the means.

use super::{Plan, PlanError, PlanRequest, plan};
use crate::gait::Circulation;
use crate::graph::{Graph, Transition};
use crate::rewards::{ArcStats, Component, Reward, Rewards};
use crate::task::{Bound, TOLERANCE};
use thiserror::Error;

/// Tightening rounds per gait length tried (each plan has the request's time limit).
pub const MAX_ROUNDS: u32 = 6;

/// How much risk a plan takes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Risk {
    /// Each bound holds in truth with probability Phi(z): 0 is the means' plan, 1.645 is 95 %.
    pub z: f64,
    /// The objective is the mean less kappa standard deviations (per arc, summed).
    pub kappa: f64,
}

impl Risk {
    /// Neither margins nor penalty: the plan on the learned means.
    pub const NONE: Risk = Risk { z: 0.0, kappa: 0.0 };
}

/// A risk-aware plan.
#[derive(Debug, Clone, PartialEq)]
pub struct RiskPlan {
    /// The gait, with `objective` its J on the learned means (not the penalised one).
    pub plan: Plan,
    /// sigma_J: the standard deviation of the gait's J about its truth, per component.
    pub sigma: Reward,
    /// The margins z sigma_J the final plan's bounds were tightened by.
    pub margins: Reward,
    /// How many plans it took in all.
    pub rounds: u32,
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum RiskError {
    #[error("risk: z and kappa must be finite and >= 0, not z = {z}, kappa = {kappa}")]
    BadRisk { z: f64, kappa: f64 },
    #[error("transition {0}: its uncertainty is not a finite variance >= 0")]
    BadVariance(String),
    #[error(transparent)]
    Plan(#[from] PlanError),
    #[error(
        "no gait found keeps its bounds with probability Phi({z}): the widest margin needed, \
         {margin:.3} on {component}, is too much for [{lo}, {hi}]"
    )]
    TooUncertain {
        z: f64,
        component: &'static str,
        margin: f64,
        lo: f64,
        hi: f64,
    },
}

/// sigma_J of a circulation: sqrt(sum u_a^2 v_a) per component.
pub fn circulation_sigma(c: &Circulation, variance: &dyn Fn(Transition) -> Reward) -> Reward {
    let mut s2 = Reward::new(0.0, 0.0, 0.0);
    for (t, uses) in c.iter() {
        let u = f64::from(uses);
        s2 += variance(t) * (u * u);
    }
    Reward::new(s2.dx.sqrt(), s2.dy.sqrt(), s2.dtheta.sqrt())
}

/// Plans `req` on `rewards` with the risk taken as [`Risk`] says. `variance(t)` is the variance
/// of arc t's learned mean about its truth.
pub fn plan_with_risk(
    graph: &Graph,
    rewards: &Rewards,
    variance: &dyn Fn(Transition) -> Reward,
    req: &PlanRequest,
    risk: Risk,
) -> Result<RiskPlan, RiskError> {
    if !(risk.z.is_finite() && risk.z >= 0.0 && risk.kappa.is_finite() && risk.kappa >= 0.0) {
        return Err(RiskError::BadRisk {
            z: risk.z,
            kappa: risk.kappa,
        });
    }
    let oc = req.objective.component();
    let sign = if req.objective.maximise() { 1.0 } else { -1.0 };
    // The penalised table: the objective's component moved against the objective by kappa
    // standard deviations; the others as learned (the bounds use the means plus margins).
    let mut penalised = rewards.clone();
    for t in graph.transitions() {
        let v = checked_variance(variance, rewards, t)?;
        if risk.kappa > 0.0
            && let Some(stats) = rewards.get(t)
        {
            let moved = shifted(stats, oc, -sign * risk.kappa * v.get(oc).sqrt());
            penalised
                .set(t, moved)
                .map_err(|e| PlanError::BadRequest(e.to_string()))?;
        }
    }
    // Shorter gaits repeat arcs less (an arc used u times counts u^2 in sigma_J^2), so the
    // search is repeated at shorter l_max too; the best gait that keeps its own margins wins.
    let lengths: Vec<Option<u32>> = match req.l_max {
        Some(l) => {
            let mut v: Vec<Option<u32>> = [l, l * 2 / 3, l / 2, l / 3, l / 4]
                .into_iter()
                .filter(|&k| k == l || k >= 2)
                .map(Some)
                .collect();
            v.dedup();
            v
        }
        None => vec![None],
    };
    let value = |p: &Plan, sd_sum: f64| sign * p.objective.get(oc) - risk.kappa * sd_sum;
    let mut best: Option<(f64, RiskPlan)> = None;
    let mut rounds = 0;
    let mut widest = (0.0, Component::Y);
    // One time limit for the whole call, as for [`plan`]: each plan gets what is left.
    let t0 = std::time::Instant::now();
    let mut first = true;
    let mut proven = false;
    let mut timed_out = false;
    'lengths: for l_max in lengths {
        let mut margins = Reward::ZERO;
        for _ in 0..MAX_ROUNDS {
            let Some(bounds) = tightened(req, margins) else {
                break;
            };
            let left = req.time_limit_s - t0.elapsed().as_secs_f64();
            if left <= 0.0 {
                timed_out = true;
                break 'lengths;
            }
            let mut r = req.clone();
            r.l_max = l_max;
            r.bounds = bounds;
            r.time_limit_s = left;
            rounds += 1;
            let mut p = match plan(graph, &penalised, &r) {
                Ok(p) => p,
                Err(PlanError::Infeasible) => break,
                // Out of time or a solver error: the best gait found so far still keeps its
                // promise.
                Err(_) if best.is_some() => break 'lengths,
                Err(e) => return Err(e.into()),
            };
            // J on the learned means, not the penalised table.
            let mut j = Reward::ZERO;
            let mut sd_sum = 0.0;
            for (t, uses) in p.circulation.iter() {
                if let Some(m) = rewards.mean(t) {
                    j += m * f64::from(uses);
                }
                sd_sum += f64::from(uses) * variance(t).get(oc).sqrt();
            }
            p.objective = j;
            let sigma = circulation_sigma(&p.circulation, variance);
            let mut needed = margins;
            for c in Component::ALL {
                let b = req.bounds.get(c);
                if b.lo == f64::NEG_INFINITY && b.hi == f64::INFINITY {
                    continue;
                }
                let m = risk.z * sigma.get(c);
                if m > needed.get(c) {
                    set(&mut needed, c, m);
                }
                if m > widest.0 {
                    widest = (m, c);
                }
            }
            let keeps = Component::ALL.iter().all(|&c| {
                let b = req.bounds.get(c);
                let m = risk.z * sigma.get(c);
                let j = p.objective.get(c);
                j >= b.lo + m - TOLERANCE && j <= b.hi - m + TOLERANCE
            });
            if keeps {
                let v = value(&p, sd_sum);
                if best.as_ref().is_none_or(|(bv, _)| v > *bv + TOLERANCE) {
                    best = Some((
                        v,
                        RiskPlan {
                            plan: p,
                            sigma,
                            margins,
                            rounds: 0,
                        },
                    ));
                }
                if first {
                    // The penalised optimum itself keeps its margins: nothing shorter or
                    // tighter can beat it.
                    proven = true;
                    break 'lengths;
                }
                break;
            }
            first = false;
            margins = needed;
        }
        first = false;
    }
    if best.is_none()
        && Component::ALL
            .iter()
            .all(|&c| req.bounds.get(c).contains(0.0))
    {
        // Standing still keeps every bound around 0 with certainty (sigma 0).
        let mut r = req.clone();
        r.bounds = crate::task::Bounds {
            x: Bound { lo: 0.0, hi: 0.0 },
            y: Bound { lo: 0.0, hi: 0.0 },
            theta: Bound { lo: 0.0, hi: 0.0 },
        };
        r.shortest_among_ties = true;
        r.time_limit_s = (req.time_limit_s - t0.elapsed().as_secs_f64()).max(0.0);
        rounds += 1;
        let p = match plan(graph, rewards, &r) {
            Ok(p) => p,
            Err(PlanError::BadRequest(_)) if timed_out || r.time_limit_s == 0.0 => {
                return Err(PlanError::NoSolutionInTime(req.time_limit_s).into());
            }
            Err(e) => return Err(e.into()),
        };
        if p.gait.is_empty() {
            let sigma = Reward::ZERO;
            best = Some((
                0.0,
                RiskPlan {
                    plan: p,
                    sigma,
                    margins: Reward::ZERO,
                    rounds: 0,
                },
            ));
        }
    }
    match best {
        Some((_, mut p)) => {
            p.rounds = rounds;
            // Optimal only when the first plan kept its margins; else the best found.
            p.plan.optimal &= proven || p.plan.gait.is_empty();
            Ok(p)
        }
        None => {
            let b = req.bounds.get(widest.1);
            Err(RiskError::TooUncertain {
                z: risk.z,
                component: widest.1.name(),
                margin: widest.0,
                lo: b.lo,
                hi: b.hi,
            })
        }
    }
}

/// Arc t's variance, refused (by the arc's name) unless every component is finite and >= 0.
pub(super) fn checked_variance(
    variance: &dyn Fn(Transition) -> Reward,
    rewards: &Rewards,
    t: Transition,
) -> Result<Reward, RiskError> {
    let v = variance(t);
    if [v.dx, v.dy, v.dtheta]
        .iter()
        .all(|x| x.is_finite() && *x >= 0.0)
    {
        Ok(v)
    } else {
        Err(RiskError::BadVariance(crate::gait::transition_name(
            &rewards.model(),
            t,
        )))
    }
}

/// `stats` with component c of its mean moved by `by`; its count and variance kept.
pub(super) fn shifted(stats: &ArcStats, c: Component, by: f64) -> ArcStats {
    let mut mean = stats.mean();
    let moved_to = mean.get(c) + by;
    set(&mut mean, c, moved_to);
    match stats.variance() {
        Some(var) => ArcStats::with_variance(mean, stats.count(), var),
        None => ArcStats::from_mean(mean, stats.count()),
    }
}

/// The request's bounds tightened by the margins (widened, for negative ones); None when one
/// leaves nothing.
pub fn tightened(req: &PlanRequest, margins: Reward) -> Option<crate::task::Bounds> {
    let mut out = req.bounds;
    for c in Component::ALL {
        let b = req.bounds.get(c);
        let m = margins.get(c);
        let tight = Bound {
            lo: b.lo + m,
            hi: b.hi - m,
        };
        if tight.lo > tight.hi {
            return None;
        }
        match c {
            Component::X => out.x = tight,
            Component::Y => out.y = tight,
            Component::Theta => out.theta = tight,
        }
    }
    Some(out)
}

pub(super) fn set(r: &mut Reward, c: Component, v: f64) {
    match c {
        Component::X => r.dx = v,
        Component::Y => r.dy = v,
        Component::Theta => r.dtheta = v,
    }
}
