//! Deciding samples (issue 13 item 4): when exploring ends, does the choice of gait depend on
//! arcs the robot knows too little? `planner::optimize::decide` puts the task's plan against the
//! best challenger the learned uncertainty allows (learning.decide_z standard deviations). While
//! the challenger could beat the plan by more than learning.decide_margin of |J| (and more than
//! the camera's floor, learning.min_sigma), the arcs the two use differently are walked by the
//! shortest closed walk covering them, explore_repetitions more samples each (none past
//! learning.decide_max_samples), and the task planned again: at most learning.decide_rounds
//! laps after each exploration. Then the robot walks the plan.
//!
//! Only at the end of exploring: a re-plan after a fault or a task change walks at once (a
//! robot that lost a limb should move on, not detour), on the table as learned. With
//! learning.risk_z the challenger keeps the bounds the plan kept (tightened by its margins);
//! with learning.risk_kappa the plan was chosen on a penalised objective, but deciding compares
//! on the means.

use super::Supervisor;
use crate::protocol::DecidingStatus;
use planner::gait::Circulation;
use planner::graph::{Graph, Transition};
use planner::optimize::decide::{Challenge, challenge};
use planner::optimize::{Plan, PlanRequest};
use planner::rewards::{Reward, Rewards};
use softgait_rt::events::Observation;
use softgait_rt::program::{GaitKind, GaitProgram};
use softgait_rt::slot::Offer;
use tracing::{info, warn};

/// A deciding lap under way: the loop may enter its walk anywhere (it takes a new gait at the
/// boundary after the one it is heading to), so the lap is over once it walked as many arcs of
/// the walk as the walk has, every arc once, not at the walk's first period end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct DecidingLap {
    generation: u64,
    len: usize,
    walked: usize,
}

impl DecidingLap {
    /// Counts `o` if it is an arc of the lap's walk (not a transit onto it); true when the lap
    /// is walked.
    pub(super) fn walked(&mut self, o: &Observation) -> bool {
        if o.generation == self.generation && o.walk_pos.is_some() {
            self.walked += 1;
        }
        self.walked >= self.len
    }
}

impl Supervisor {
    /// Nothing is being decided (any more): no lap under way, none in the status.
    pub(super) fn end_deciding(&mut self) {
        self.deciding_lap = None;
        self.status.deciding = None;
    }

    /// Whether the plan `p` (of `req` on `rewards`) is to be decided first; if so, the deciding
    /// lap was offered and the mode stays Exploring.
    pub(super) fn decide(
        &mut self,
        offer: &mut Offer<GaitProgram>,
        graph: &Graph,
        rewards: &Rewards,
        req: &PlanRequest,
        p: &Plan,
    ) -> bool {
        let l = &self.cfg.learning;
        if l.decide_z == 0.0 || self.decide_round >= l.decide_rounds {
            return false;
        }
        let z = l.decide_z;
        let learner = &self.learner;
        let variance = |t: Transition| learner.mean_variance_of(t);
        // The solver is a dependency: a panic in it must not take the supervisor thread down;
        // the plan is then walked undecided.
        let found = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            challenge(graph, rewards, &variance, req, &p.circulation, z)
        }));
        let c: Challenge = match found {
            Ok(Ok(Some(c))) => c,
            Ok(Ok(None)) => return false,
            Ok(Err(e)) => {
                warn!(error = %e, "deciding samples: no challenge could be planned; walking the plan");
                return false;
            }
            Err(panic) => {
                warn!(
                    panic = %super::panic_message(panic.as_ref()),
                    "deciding samples: the planner panicked; walking the plan"
                );
                return false;
            }
        };
        let oc = req.objective.component();
        let floor = l.min_sigma[oc as usize];
        let worth = (l.decide_margin * p.objective.get(oc).abs()).max(floor);
        if c.gain <= worth {
            return false;
        }
        let k = u64::from(l.explore_repetitions);
        let cap = u64::from(l.decide_max_samples);
        let mut need = Circulation::new();
        for &t in &c.arcs {
            let n = self
                .learner
                .get(t.from.index(), t.to.index())
                .map_or(0, |e| e.count);
            let more = k.min(cap.saturating_sub(n));
            if more > 0 {
                need.add(t, more as u32);
            }
        }
        if need.is_empty() {
            info!(
                gain = c.gain,
                "deciding samples: the arcs that would decide are at learning.decide_max_samples; \
                 walking the plan"
            );
            return false;
        }
        let start = self
            .model
            .state(self.last_state as usize)
            .ok()
            .filter(|s| graph.contains_state(*s))
            .map(|s| s.index());
        let gait = match super::learning::covering_gait(graph, &need, start) {
            Ok(g) => g,
            Err(e) => {
                warn!(error = %e, "deciding samples: no walk covers the arcs; walking the plan");
                return false;
            }
        };
        self.decide_round += 1;
        let j = |r: Reward| [r.dx, r.dy, r.dtheta];
        let names = |t: Transition| {
            format!(
                "{}>{}",
                self.model.format_state(t.from),
                self.model.format_state(t.to)
            )
        };
        let status = DecidingStatus {
            round: self.decide_round,
            arcs: need.iter().map(|(t, _)| names(t)).collect(),
            planned: j(p.objective),
            challenger: j(c.plan.objective),
            gain: c.gain,
        };
        self.offer_gait(offer, GaitKind::Explore, &gait, graph, [0.0; 3], true, 0.0);
        if self.mode != super::Mode::Exploring {
            // The lap could not be run (offer_gait stopped): nothing is being decided.
            return true;
        }
        self.status.deciding_laps += 1;
        self.deciding_lap = Some(DecidingLap {
            generation: self.plan.as_ref().map_or(0, |p| p.generation),
            len: gait.len(),
            walked: 0,
        });
        info!(
            round = status.round,
            arcs = %status.arcs.join(" "),
            planned = ?status.planned,
            challenger = ?status.challenger,
            gain = c.gain,
            worth,
            walk = gait.len(),
            gait = %self.gait_text(),
            "deciding samples: another gait could beat the plan if the arcs they use differently \
             were off by decide_z standard deviations; walking those arcs"
        );
        self.status.deciding = Some(status);
        true
    }
}
