//! The main thread's watchers: the pose publishers by node identity (which camera died, left
//! or appeared since the last check) and the CAN controller's state from the loop's counters
//! (the loop cannot log); `softgaitd` logs what they report, once each.

use crate::config::Config;

/// What changed among the pose service's publisher nodes (camera processes) between two checks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PublisherChange {
    /// A node seen with publishers is gone: `died` when its process was found dead (SIGKILL,
    /// a crash), else it left or someone else (a restarted camera) already removed its remains.
    Gone { name: String, id: u128, died: bool },
    /// A node with publishers appeared (a camera started or came back).
    Live { name: String, id: u128 },
}

/// Follows the publisher nodes by identity, not by count: a camera killed and restarted
/// between two checks is one node gone and another live, though the count of live publishers
/// never changed; a dead node that cannot be cleaned up is reported once, not every check.
#[derive(Debug, Default)]
pub struct PublisherWatch {
    live: Vec<(u128, String)>,
    dead_reported: Vec<u128>,
}

impl PublisherWatch {
    pub fn update(&mut self, nodes: &[crate::pose::PublisherNode]) -> Vec<PublisherChange> {
        let mut out = Vec::new();
        let is_dead = |id: u128| nodes.iter().any(|n| n.id == id && !n.alive);
        for (id, name) in &self.live {
            if !nodes.iter().any(|n| n.id == *id && n.alive) {
                out.push(PublisherChange::Gone {
                    name: name.clone(),
                    id: *id,
                    died: is_dead(*id),
                });
                self.dead_reported.push(*id);
            }
        }
        // Dead without ever being seen alive (started and killed between two checks, or dead
        // before the daemon started).
        for n in nodes.iter().filter(|n| !n.alive) {
            if !self.dead_reported.contains(&n.id) {
                out.push(PublisherChange::Gone {
                    name: n.name.clone(),
                    id: n.id,
                    died: true,
                });
                self.dead_reported.push(n.id);
            }
        }
        for n in nodes.iter().filter(|n| n.alive) {
            if !self.live.iter().any(|(id, _)| *id == n.id) {
                out.push(PublisherChange::Live {
                    name: n.name.clone(),
                    id: n.id,
                });
            }
        }
        self.live = nodes
            .iter()
            .filter(|n| n.alive)
            .map(|n| (n.id, n.name.clone()))
            .collect();
        // Remember reported deaths only while their nodes are still listed.
        self.dead_reported.retain(|id| is_dead(*id));
        out
    }
}

/// Logs the CAN controller's state changes that the real-time loop publishes (it cannot log):
/// bus-off once per bus-off, its end, and entries into error-passive.
#[derive(Debug, Default)]
pub struct BusWatch {
    state: u8,
    bus_offs: u64,
    error_passives: u64,
}

/// What [`BusWatch`] logs after one look.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct BusChanges {
    pub bus_off: bool,
    pub error_passive: bool,
    /// The bus is back from bus-off, in this state.
    pub back: Option<crate::io::BusState>,
}

impl BusWatch {
    pub fn changes(&mut self, state: u8, bus_offs: u64, passives: u64) -> BusChanges {
        use crate::io::BusState;
        let mut c = BusChanges {
            // Counted, so a bus-off shorter than this thread's look is still logged.
            bus_off: bus_offs > self.bus_offs,
            ..BusChanges::default()
        };
        c.error_passive =
            !c.bus_off && passives > self.error_passives && state == BusState::ErrorPassive as u8;
        let was_off = c.bus_off || self.state == BusState::BusOff as u8;
        if was_off && state != BusState::BusOff as u8 {
            c.back = Some(BusState::from_u8(state));
        }
        self.state = state;
        self.bus_offs = bus_offs;
        self.error_passives = passives;
        c
    }

    pub fn check(&mut self, io: &crate::io::IoStats, interface: &str) {
        use std::sync::atomic::Ordering::Relaxed;
        let c = self.changes(
            io.can_state.load(Relaxed),
            io.can_bus_offs.load(Relaxed),
            io.can_error_passives.load(Relaxed),
        );
        if c.bus_off {
            tracing::warn!(
                interface,
                bus_offs = self.bus_offs,
                "CAN bus-off: the controller left the bus and the boards cannot be commanded; \
                 every limb is treated as faulted and every channel is sent 0 until the bus \
                 is back"
            );
        }
        if c.error_passive {
            tracing::warn!(
                interface,
                "CAN error-passive: errors are piling up on the bus (wiring, termination, a \
                 failing node); still commanding the boards"
            );
        }
        if let Some(state) = c.back {
            tracing::info!(
                interface,
                state = state.name(),
                "CAN bus back: the limbs return as their boards report"
            );
        }
    }
}

pub fn pose_cfg_for_monitor(cfg: &Config) -> crate::pose::PoseServiceConfig {
    crate::pose::PoseServiceConfig {
        service: cfg.pose.service.clone(),
        iceoryx2_config: cfg.pose.iceoryx2_config.clone(),
        node_name: "softgaitd-monitor".into(),
    }
}

/// Looks at the pose publishers every second (iceoryx2 reports no dead publisher, so the main
/// thread looks, off the loop): counts them into the loop's statistics and logs each camera that
/// died, left or appeared, and a failing check once until one succeeds again.
pub struct PoseWatch {
    /// None: the monitor could not be opened (said once); nothing is checked.
    monitor: Option<crate::pose::PoseMonitor>,
    publishers: PublisherWatch,
    last_check: std::time::Instant,
    failing: bool,
}

impl PoseWatch {
    pub fn new(cfg: &Config) -> PoseWatch {
        use std::time::{Duration, Instant};
        let monitor = match crate::pose::PoseMonitor::new(&pose_cfg_for_monitor(cfg)) {
            Ok(m) => Some(m),
            Err(e) => {
                tracing::warn!("pose publisher monitor unavailable: {e}");
                None
            }
        };
        PoseWatch {
            monitor,
            publishers: PublisherWatch::default(),
            last_check: Instant::now() - Duration::from_secs(10),
            failing: false,
        }
    }

    /// Checks the publishers if a second passed since the last check.
    pub fn check(&mut self, io: &crate::io::IoStats) {
        use std::sync::atomic::Ordering;
        use std::time::{Duration, Instant};
        use tracing::{info, warn};
        let Some(m) = &self.monitor else {
            return;
        };
        if self.last_check.elapsed() < Duration::from_secs(1) {
            return;
        }
        self.last_check = Instant::now();
        let mut nodes = Vec::new();
        match m.check_publisher_nodes(|n| nodes.push(n)) {
            Ok(h) => {
                io.pose_publishers_alive
                    .store(h.alive_publishers as u64, Ordering::Relaxed);
                io.pose_publishers_dead
                    .store(h.dead_publishers as u64, Ordering::Relaxed);
                for change in self.publishers.update(&nodes) {
                    match change {
                        PublisherChange::Gone { name, id, died } => {
                            let how = if died { "died" } else { "left" };
                            let id = format!("{id:x}");
                            let alive = h.alive_publishers;
                            if alive == 0 {
                                warn!(
                                    node = %name, id, how, alive_publishers = alive,
                                    "a pose publisher died or left; walking open-loop until \
                                     poses return"
                                );
                            } else {
                                warn!(
                                    node = %name, id, how, alive_publishers = alive,
                                    "a pose publisher died or left; others still publish"
                                );
                            }
                        }
                        PublisherChange::Live { name, id } => info!(
                            node = %name,
                            id = %format_args!("{id:x}"),
                            alive_publishers = h.alive_publishers,
                            "a pose publisher is live"
                        ),
                    }
                }
            }
            Err(e) => {
                // Once until a check succeeds again, not every second.
                if !self.failing {
                    warn!("checking the pose publishers: {e}");
                }
                self.failing = true;
                return;
            }
        }
        self.failing = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::BusState;
    use crate::pose::PublisherNode;

    fn node(id: u128, alive: bool) -> PublisherNode {
        PublisherNode {
            id,
            name: format!("camera-{id}"),
            publishers: 1,
            alive,
        }
    }

    fn gone(id: u128, died: bool) -> PublisherChange {
        PublisherChange::Gone {
            name: format!("camera-{id}"),
            id,
            died,
        }
    }

    fn live(id: u128) -> PublisherChange {
        PublisherChange::Live {
            name: format!("camera-{id}"),
            id,
        }
    }

    #[test]
    fn a_killed_camera_is_one_warning_however_its_death_is_seen() {
        // Seen dead by this check (then cleaned up by it): one warning, none after.
        let mut w = PublisherWatch::default();
        assert_eq!(w.update(&[node(1, true)]), [live(1)]);
        assert_eq!(w.update(&[node(1, true)]), []);
        assert_eq!(w.update(&[node(1, false)]), [gone(1, true)]);
        assert_eq!(w.update(&[]), []);
        // Cleaned up by someone else before this check saw it dead: still one warning.
        let mut w = PublisherWatch::default();
        w.update(&[node(1, true)]);
        assert_eq!(w.update(&[]), [gone(1, false)]);
        assert_eq!(w.update(&[]), []);
        // A dead node whose cleanup keeps failing is reported once, not every second.
        let mut w = PublisherWatch::default();
        w.update(&[node(1, true)]);
        assert_eq!(w.update(&[node(1, false)]), [gone(1, true)]);
        assert_eq!(w.update(&[node(1, false)]), []);
        assert_eq!(w.update(&[node(1, false)]), []);
    }

    #[test]
    fn a_camera_killed_and_restarted_between_two_checks_is_seen() {
        // The count of live publishers stays 1 throughout: only identity shows it.
        let mut w = PublisherWatch::default();
        w.update(&[node(1, true)]);
        assert_eq!(w.update(&[node(2, true)]), [gone(1, false), live(2)]);
        // The new camera cleaned the old one up: or the old one is still listed dead.
        let mut w = PublisherWatch::default();
        w.update(&[node(1, true)]);
        assert_eq!(
            w.update(&[node(1, false), node(2, true)]),
            [gone(1, true), live(2)]
        );
        assert_eq!(w.update(&[node(2, true)]), []);
        // A camera that started and was killed between two checks.
        let mut w = PublisherWatch::default();
        w.update(&[node(2, true)]);
        assert_eq!(w.update(&[node(2, true), node(3, false)]), [gone(3, true)]);
        assert_eq!(w.update(&[node(2, true)]), []);
    }

    #[test]
    fn bus_off_is_logged_once_and_its_end_once() {
        let off = BusState::BusOff as u8;
        let active = BusState::ErrorActive as u8;
        let passive = BusState::ErrorPassive as u8;
        let mut w = BusWatch::default();
        assert_eq!(w.changes(active, 0, 0), BusChanges::default());
        let c = w.changes(off, 1, 0);
        assert!(c.bus_off && c.back.is_none(), "{c:?}");
        assert_eq!(w.changes(off, 1, 0), BusChanges::default());
        assert_eq!(w.changes(active, 1, 0).back, Some(BusState::ErrorActive));
        assert_eq!(w.changes(active, 1, 0), BusChanges::default());
        // A bus-off over between two looks: both said.
        let c = w.changes(active, 2, 0);
        assert!(c.bus_off && c.back == Some(BusState::ErrorActive), "{c:?}");
        // Error-passive: once per entry.
        assert!(w.changes(passive, 2, 1).error_passive);
        assert!(!w.changes(passive, 2, 1).error_passive);
        assert!(!w.changes(active, 2, 1).error_passive);
        assert!(w.changes(passive, 2, 2).error_passive);
    }
}
