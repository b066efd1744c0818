//! What the supervisor publishes for the socket thread to answer reads from.

use super::mailbox::Mailbox;
use super::reply::{gait_reply, graph_reply, line_of, rewards_reply, route_reply};
use crate::protocol::Status;
use crate::supervisor::Supervisor;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What the socket thread answers reads from: published by the supervisor thread.
#[derive(Debug, Clone)]
pub struct Snapshot {
    pub status: Status,
    pub rate_hz: u32,
    pub limbs: usize,
    /// Whole reply lines (newline included), shared by every client that asks.
    pub rewards: Arc<[u8]>,
    pub gait: Arc<[u8]>,
    pub graph: Arc<[u8]>,
    pub route: Arc<[u8]>,
}

/// What the supervisor thread and the socket thread share.
#[derive(Debug)]
pub struct Shared {
    snapshot: Mutex<Arc<Snapshot>>,
    pub mailbox: Mailbox,
}

impl Shared {
    pub fn new(sup: &Supervisor) -> Shared {
        Shared {
            snapshot: Mutex::new(Arc::new(Snapshot {
                status: sup.status().clone(),
                rate_hz: sup.rate_hz(),
                limbs: sup.learner().model().limbs(),
                rewards: line_of(rewards_reply(sup)),
                gait: line_of(gait_reply(sup)),
                graph: line_of(graph_reply(sup)),
                route: line_of(route_reply(sup)),
            })),
            mailbox: Mailbox::default(),
        }
    }

    pub(super) fn snapshot(&self) -> Arc<Snapshot> {
        Arc::clone(&self.snapshot.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

/// What, when it changes, makes the rendered parts stale: the plan's generation, the faulty
/// limbs, the mode, the task, the navigator's route count.
type Major = (Option<u64>, Vec<usize>, String, String, u64);

/// The supervisor side of the snapshot: the status after every poll, the rendered parts
/// (rewards, strip, SVG) when the plan, the faults or the mode change, and at most every
/// [`Publisher::HEAVY_EVERY`] while only learning changes them.
#[derive(Debug, Default)]
pub struct Publisher {
    major: Option<Major>,
    observations: u64,
    last_heavy: Option<Instant>,
    last_status: Option<Instant>,
    status_key: Option<[u64; 18]>,
}

impl Publisher {
    pub const HEAVY_EVERY: Duration = Duration::from_millis(250);
    /// The status alone is published at most this often (the supervisor polls every few ms;
    /// serialising it each time costs the emulated guest's one CPU more than it is worth).
    pub const STATUS_EVERY: Duration = Duration::from_millis(20);

    /// Publishes what changed, the status at most every [`Publisher::STATUS_EVERY`].
    pub fn publish(&mut self, sup: &Supervisor, shared: &Shared) {
        self.publish_with(sup, shared, false);
    }

    /// Publishes now (after a command, before its reply goes out).
    pub fn publish_now(&mut self, sup: &Supervisor, shared: &Shared) {
        self.publish_with(sup, shared, true);
    }

    fn publish_with(&mut self, sup: &Supervisor, shared: &Shared, now: bool) {
        let st = sup.status();
        let major = (
            st.plan.as_ref().map(|p| p.generation),
            st.faulty_limbs.clone(),
            format!("{:?}", st.mode),
            sup.task().objective.to_string(),
            st.navigation.as_ref().map_or(0, |n| n.routes + 1),
        );
        let old = shared.snapshot();
        let heavy = self.major.as_ref() != Some(&major)
            || (st.observations != self.observations
                && self
                    .last_heavy
                    .is_none_or(|t| t.elapsed() >= Self::HEAVY_EVERY));
        // What the status shows changes only with these (and the error text with its
        // length); it is serialised only then, or once a second, never on every idle poll.
        let key = [
            st.observations,
            st.accepted,
            st.rejected,
            st.without_pose,
            st.drifts,
            st.dropped_events,
            st.running_generation.unwrap_or(0),
            st.adopted_ns.unwrap_or(0),
            st.last_fault_ns.unwrap_or(0),
            st.coverage.0 as u64,
            st.coverage.1 as u64,
            u64::from(st.vision_fresh),
            st.last_error.as_ref().map_or(0, |e| e.len() as u64 + 1),
            st.last_period
                .as_ref()
                .map_or(0, |p| u64::from(p.period) + 1),
            // The navigator's progress.
            st.navigation.as_ref().map_or(0, |n| n.phase as u64 + 1),
            st.navigation.as_ref().map_or(0, |n| n.replans),
            st.navigation
                .as_ref()
                .map_or(0, |n| n.transitions_left as u64),
            st.navigation
                .as_ref()
                .and_then(|n| n.why.as_ref())
                .map_or(0, |w| w.len() as u64 + 1),
        ];
        let due = self
            .last_status
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(1));
        if !heavy
            && !due
            && (self.status_key == Some(key)
                || self
                    .last_status
                    .is_some_and(|t| t.elapsed() < Self::STATUS_EVERY))
            && !(now && self.status_key != Some(key))
        {
            return;
        }
        self.status_key = Some(key);
        self.last_status = Some(Instant::now());
        let next = if heavy {
            self.major = Some(major);
            self.observations = st.observations;
            self.last_heavy = Some(Instant::now());
            Snapshot {
                status: sup.status().clone(),
                rate_hz: sup.rate_hz(),
                limbs: old.limbs,
                rewards: line_of(rewards_reply(sup)),
                gait: line_of(gait_reply(sup)),
                graph: line_of(graph_reply(sup)),
                route: line_of(route_reply(sup)),
            }
        } else {
            Snapshot {
                status: sup.status().clone(),
                ..(*old).clone()
            }
        };
        *shared.snapshot.lock().unwrap_or_else(|p| p.into_inner()) = Arc::new(next);
    }
}
