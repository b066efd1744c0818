//! The run's events, found by comparing two status replies: what changed between two statuses
//! of the control socket's watch stream becomes one log message each (a mode, a gait with its walk, a fault with
//! its cause, a re-plan, a drift, learning progress, the camera and the bus).

use super::writer::Level;
use crate::protocol::{Mode, PlanSummary, StatusReply};

/// One event for the recording's log channel.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    pub level: Level,
    pub message: String,
}

fn info(message: String) -> Event {
    Event {
        level: Level::Info,
        message,
    }
}

fn warning(message: String) -> Event {
    Event {
        level: Level::Warning,
        message,
    }
}

fn triple(v: [f64; 3]) -> String {
    format!("({:.2}, {:.2}, {:.2})", v[0], v[1], v[2])
}

/// A gait as the log says it: kind, generation, planned J(L) with its spread, the walk.
pub fn gait_text(p: &PlanSummary) -> String {
    let mut t = format!(
        "gait {} ({}): J = {} ± {}, {} transitions, walk {}",
        p.generation,
        p.kind.name(),
        triple(p.planned),
        triple(p.sigma),
        p.walk.len().saturating_sub(1),
        p.walk.join(" ")
    );
    t.push_str(&format!(
        ", solved in {:.1} ms{}",
        p.solve_ms,
        if p.optimal {
            ""
        } else {
            " (not proven optimal)"
        }
    ));
    if !p.stuck_limbs.is_empty() {
        t.push_str(&format!(", limbs {:?} held relaxed", p.stuck_limbs));
    }
    t
}

/// What changed from `before` (None: the first reply) to `now`.
pub fn changes(before: Option<&StatusReply>, now: &StatusReply) -> Vec<Event> {
    let s = &now.status;
    let mut out = Vec::new();
    let Some(b) = before else {
        out.push(info(format!(
            "daemon {}: {}/{} arcs learned, {} observations",
            s.mode.name(),
            s.coverage.0,
            s.coverage.1,
            s.observations
        )));
        if let Some(p) = &s.plan {
            out.push(info(gait_text(p)));
        }
        if !s.faulty_limbs.is_empty() {
            out.push(warning(format!("limbs {:?} faulty", s.faulty_limbs)));
        }
        return out;
    };
    let p = &b.status;
    if s.mode != p.mode {
        out.push(info(format!("mode {} -> {}", p.mode.name(), s.mode.name())));
    }
    if s.waiting_for_poses && !p.waiting_for_poses {
        out.push(info(
            "waiting for the first fresh pose before exploring".into(),
        ));
    }
    let generation = |x: &Option<PlanSummary>| x.as_ref().map(|p| p.generation);
    if generation(&s.plan) != generation(&p.plan)
        && let Some(plan) = &s.plan
    {
        out.push(info(gait_text(plan)));
    }
    if s.faults > p.faults || s.last_fault != p.last_fault {
        out.push(warning(format!(
            "fault: {}",
            s.last_fault.as_deref().unwrap_or("(no cause given)")
        )));
    }
    for k in &s.faulty_limbs {
        if !p.faulty_limbs.contains(k) {
            out.push(warning(format!("limb {k} faulty")));
        }
    }
    for k in &p.faulty_limbs {
        if !s.faulty_limbs.contains(k) {
            out.push(info(format!("limb {k} repaired")));
        }
    }
    if s.replans > p.replans {
        out.push(info(format!("re-plan ({} since the start)", s.replans)));
    }
    if s.drifts > p.drifts {
        let why = s
            .last_period
            .as_ref()
            .and_then(|l| l.drift.clone())
            .unwrap_or_else(|| "the surface changed".into());
        out.push(warning(format!("drift: {why}")));
    }
    if s.coverage != p.coverage {
        out.push(info(format!(
            "learned {}/{} arcs ({} observations, {} accepted)",
            s.coverage.0, s.coverage.1, s.observations, s.accepted
        )));
    }
    if let Some(l) = &s.last_period
        && p.last_period.as_ref().map(|x| x.period) != Some(l.period)
        && s.mode == Mode::Walking
    {
        out.push(info(format!(
            "period {}: observed {} against planned {}",
            l.period,
            triple(l.observed),
            triple(l.planned)
        )));
    }
    if s.vision_fresh != p.vision_fresh && s.mode != Mode::Stopped {
        out.push(if s.vision_fresh {
            info("poses fresh again: closed loop".into())
        } else {
            warning("no fresh pose: walking open-loop, learning paused".into())
        });
    }
    if s.last_error != p.last_error
        && let Some(e) = &s.last_error
    {
        out.push(Event {
            level: Level::Error,
            message: e.clone(),
        });
    }
    if s.dropped_events > p.dropped_events {
        out.push(warning(format!(
            "the loop dropped {} events (its ring was full)",
            s.dropped_events - p.dropped_events
        )));
    }
    let phase = |x: &StatusReply| x.status.navigation.as_ref().map(|n| n.phase);
    if phase(now) != phase(b)
        && let Some(n) = &s.navigation
    {
        let mut t = format!(
            "navigation {} to ({:.1}, {:.1}): {}",
            n.target,
            n.goal[0],
            n.goal[1],
            n.phase.name()
        );
        if let Some(why) = &n.why {
            t.push_str(&format!(" ({why})"));
        }
        out.push(info(t));
    }
    let (cp, cn) = (&b.rt.io.can, &now.rt.io.can);
    if cn.state != cp.state {
        out.push(if cn.state == "error-active" {
            info(format!("CAN bus {}", cn.state))
        } else {
            warning(format!("CAN bus {}", cn.state))
        });
    }
    out
}
