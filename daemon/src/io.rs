//! The daemon's real hardware and pose side of the loop: the SMA driver boards over driver-can's
//! SocketCAN [`Bus`] (an implementation of [`Hardware`]) and the iceoryx2 pose subscriber (an
//! implementation of [`PoseSource`]), together as [`RobotIo`], the `IO` of `rt::run_loop`.
//!
//! Everything is built before the loop starts; `read`, `write` and `latest_pose` do not allocate
//! or block (driver-can's drain/send and the subscriber's drain are allocation-free). What the
//! rest of the process wants to see (bus and vision counters) is published in [`IoStats`], plain
//! relaxed atomics.

use crate::config::{Config, MAX_LIMBS};
use crate::executor::{Commands, Feedback, Hardware, PoseSource, limb_bit};
use crate::pose::{Pose, PoseSubscriber};
use driver_can::bus::{Bus, BusConfig, BusEvent, Filters};
use driver_can::monitor::BoardMonitor;
use driver_can::{
    Channel, Command, Duty, Faults, MAX_CHANNELS, Message, NmtCommand, NmtState, NodeId,
};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

const MS: u64 = 1_000_000;
/// Placeholder wiring for unused limb slots.
const CHANNEL_0: Channel = match Channel::new(0) {
    Some(c) => c,
    None => panic!("channel 0 exists"),
};

/// Counters of the bus and the pose subscriber, for the status (relaxed: each value stands alone).
#[derive(Debug, Default)]
pub struct IoStats {
    pub can_rx_frames: AtomicU64,
    pub can_tx_frames: AtomicU64,
    pub can_tx_dropped: AtomicU64,
    pub can_invalid_frames: AtomicU64,
    pub can_error_frames: AtomicU64,
    pub can_bus_off: AtomicBool,
    pub can_bus_offs: AtomicU64,
    pub can_downs: AtomicU64,
    /// Limbs (state layout) the hardware reports faulted right now.
    pub hw_faulted: AtomicU64,
    /// Limbs whose feedback is current.
    pub hw_known: AtomicU64,
    pub pose_received: AtomicU64,
    pub pose_accepted: AtomicU64,
    /// Rejected as NaN/infinite/bad quality.
    pub pose_malformed: AtomicU64,
    pub pose_not_detected: AtomicU64,
    /// Rejected as out of order (not after the previous capture) or from the future.
    pub pose_out_of_order: AtomicU64,
    pub pose_stale: AtomicU64,
    pub pose_teleports: AtomicU64,
    pub pose_frames_lost: AtomicU64,
    /// Capture time of the newest accepted pose (0: none yet).
    pub pose_last_capture_ns: AtomicU64,
    /// Whether the loop had a fresh pose on its last tick.
    pub pose_fresh: AtomicBool,
    /// Publishers alive / dead on the pose service (from the process's monitor thread).
    pub pose_publishers_alive: AtomicU64,
    pub pose_publishers_dead: AtomicU64,
}

impl IoStats {
    /// The counters as JSON, for the status's `"io"`.
    pub fn to_json(&self, now_ns: u64) -> serde_json::Value {
        let r = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let last = r(&self.pose_last_capture_ns);
        serde_json::json!({
            "can": {
                "rx_frames": r(&self.can_rx_frames),
                "tx_frames": r(&self.can_tx_frames),
                "tx_dropped": r(&self.can_tx_dropped),
                "invalid_frames": r(&self.can_invalid_frames),
                "error_frames": r(&self.can_error_frames),
                "bus_off": self.can_bus_off.load(Ordering::Relaxed),
                "bus_offs": r(&self.can_bus_offs),
                "downs": r(&self.can_downs),
                "faulted_mask": r(&self.hw_faulted),
                "known_mask": r(&self.hw_known),
            },
            "vision": {
                "fresh": self.pose_fresh.load(Ordering::Relaxed),
                "last_pose_age_ms": (last != 0).then(|| now_ns.saturating_sub(last) as f64 / 1e6),
                "received": r(&self.pose_received),
                "accepted": r(&self.pose_accepted),
                "rejected_malformed": r(&self.pose_malformed),
                "rejected_not_detected": r(&self.pose_not_detected),
                "rejected_out_of_order": r(&self.pose_out_of_order),
                "rejected_stale": r(&self.pose_stale),
                "rejected_teleport": r(&self.pose_teleports),
                "frames_lost": r(&self.pose_frames_lost),
                "publishers_alive": r(&self.pose_publishers_alive),
                "publishers_dead": r(&self.pose_publishers_dead),
            }
        })
    }
}

/// Opening the bus failed.
#[derive(Debug, thiserror::Error)]
pub enum CanError {
    #[error("bus.daemon_node {0} is not a CANopen node id")]
    DaemonNode(u8),
    #[error("limb {limb}: node {node} channel {channel} is not a valid board address")]
    Wiring { limb: usize, node: u8, channel: u8 },
    #[error(transparent)]
    Open(#[from] driver_can::bus::OpenError),
}

/// One driver board and the limbs it drives.
#[derive(Debug, Clone, Copy)]
struct Board {
    node: NodeId,
    /// Limb index (0-based) per channel.
    limb_of: [Option<usize>; MAX_CHANNELS],
    seq: u8,
    last_duty: [Duty; MAX_CHANNELS],
    last_sent_ns: u64,
    /// Last NMT start sent to it (re-sent when it reports another state).
    last_start_ns: u64,
}

/// The SMA driver boards as the loop's [`Hardware`].
///
/// Feedback: a limb is known while its channel's status frame is younger than
/// `bus.board_timeout_ms`, activated as that frame says, and faulted when its status or an EMCY
/// reports a fault (open circuit, overcurrent, overtemperature, on-time limit), when its board
/// is silent for `bus.board_timeout_ms` (after a start-up grace of the same length plus a
/// second), or while the bus is off. A command timeout (the board missed our heartbeat) is the
/// daemon's own lateness, not the limb's: it is not a limb fault.
///
/// Commands: a board's command frame goes out at once when one of its duties changes and is
/// refreshed every `bus.command_ms`; the daemon's heartbeat every `bus.heartbeat_ms`. While the
/// bus is off every duty is sent as 0.
pub struct CanHardware {
    bus: Bus,
    monitor: BoardMonitor,
    limbs: usize,
    wiring: [(NodeId, Channel); MAX_LIMBS],
    boards: [Option<Board>; MAX_LIMBS],
    daemon_node: NodeId,
    heartbeat_ns: u64,
    command_ns: u64,
    board_timeout_ns: u64,
    started_ns: u64,
    last_heartbeat_ns: u64,
    bus_off: bool,
    stats: std::sync::Arc<crate::rt::LoopStats>,
}

impl CanHardware {
    /// Opens the configured interface (it must exist) and NMT-starts every board.
    pub fn open(
        cfg: &Config,
        stats: std::sync::Arc<crate::rt::LoopStats>,
    ) -> Result<CanHardware, CanError> {
        let daemon_node =
            NodeId::new(cfg.bus.daemon_node).ok_or(CanError::DaemonNode(cfg.bus.daemon_node))?;
        let mut wiring = [(daemon_node, CHANNEL_0); MAX_LIMBS];
        let mut boards: [Option<Board>; MAX_LIMBS] = [None; MAX_LIMBS];
        for (k, l) in cfg.limbs.iter().enumerate().take(MAX_LIMBS) {
            let wrong = CanError::Wiring {
                limb: k + 1,
                node: l.node,
                channel: l.channel,
            };
            let (Some(node), Some(ch)) = (NodeId::new(l.node), Channel::new(l.channel)) else {
                return Err(wrong);
            };
            wiring[k] = (node, ch);
            let slot = boards
                .iter_mut()
                .find(|b| b.is_none_or(|b| b.node == node))
                .ok_or(wrong)?;
            let b = slot.get_or_insert(Board {
                node,
                limb_of: [None; MAX_CHANNELS],
                seq: 0,
                last_duty: [Duty::OFF; MAX_CHANNELS],
                last_sent_ns: 0,
                last_start_ns: 0,
            });
            b.limb_of[ch.index()] = Some(k);
        }
        let mut bus_cfg = BusConfig::new(&cfg.bus.interface, Filters::DAEMON);
        bus_cfg.max_frames_per_drain = 1024;
        let bus = Bus::open(bus_cfg)?;
        let now = crate::rt::monotonic_ns();
        let mut hw = CanHardware {
            bus,
            monitor: BoardMonitor::new(),
            limbs: cfg.limbs.len().min(MAX_LIMBS),
            wiring,
            boards,
            daemon_node,
            heartbeat_ns: u64::from(cfg.bus.heartbeat_ms) * MS,
            command_ns: u64::from(cfg.bus.command_ms) * MS,
            board_timeout_ns: u64::from(cfg.bus.board_timeout_ms) * MS,
            started_ns: now,
            last_heartbeat_ns: 0,
            bus_off: false,
            stats,
        };
        // Heartbeat first, so a board that starts does not time us out at once.
        hw.send_heartbeat(now);
        hw.nmt_all(NmtCommand::Start, now);
        Ok(hw)
    }

    /// The board view (for tests and the status).
    pub fn monitor(&self) -> &BoardMonitor {
        &self.monitor
    }

    /// Sends an NMT command to every board of the robot (start at open; stop at exit).
    pub fn nmt_all(&mut self, command: NmtCommand, now_ns: u64) {
        for b in self.boards.iter_mut().flatten() {
            let _ = self.bus.send(&Message::Nmt {
                command,
                node: Some(b.node),
            });
            if command == NmtCommand::Start {
                b.last_start_ns = now_ns;
            }
        }
        self.publish();
    }

    /// Every channel at zero, sent now (the safe state), then NMT stop for every board: what
    /// the daemon does on its way out.
    pub fn shut_down(&mut self) {
        let now = crate::rt::monotonic_ns();
        self.write(now, &Commands::all_cool(self.limbs));
        self.send_all(now, true);
        self.nmt_all(NmtCommand::Stop, now);
    }

    fn send_heartbeat(&mut self, now_ns: u64) {
        let _ = self.bus.send(&Message::Heartbeat {
            node: self.daemon_node,
            state: NmtState::Operational,
        });
        self.last_heartbeat_ns = now_ns;
    }

    fn send_all(&mut self, now_ns: u64, force: bool) {
        for b in self.boards.iter_mut().flatten() {
            if force || now_ns.saturating_sub(b.last_sent_ns) >= self.command_ns {
                b.seq = b.seq.wrapping_add(1);
                let _ = self.bus.send(&Message::Command(Command {
                    node: b.node,
                    seq: b.seq,
                    duty: b.last_duty,
                }));
                b.last_sent_ns = now_ns;
            }
        }
    }

    fn publish(&self) {
        let s = self.bus.stats();
        let st = &self.stats.io;
        st.can_rx_frames.store(s.rx_frames, Ordering::Relaxed);
        st.can_tx_frames.store(s.tx_frames, Ordering::Relaxed);
        st.can_tx_dropped.store(s.tx_dropped, Ordering::Relaxed);
        st.can_invalid_frames.store(s.rx_invalid, Ordering::Relaxed);
        st.can_error_frames
            .store(s.rx_error_frames, Ordering::Relaxed);
        st.can_downs.store(s.downs, Ordering::Relaxed);
        st.can_bus_off.store(self.bus_off, Ordering::Relaxed);
    }
}

/// Faults that make a limb unusable (a command timeout is the daemon's, not the limb's).
fn limb_faults(f: Faults) -> bool {
    let mut f = f;
    f.remove(Faults::COMMAND_TIMEOUT);
    !f.is_empty()
}

impl Hardware for CanHardware {
    fn read(&mut self, now_ns: u64) -> Feedback {
        let monitor = &mut self.monitor;
        let bus_off = &mut self.bus_off;
        let mut reopened = false;
        let mut bus_offs = 0u64;
        self.bus.drain(|ev| {
            monitor.observe(&ev);
            match ev {
                BusEvent::Error { frame, .. } => {
                    if frame.bus_off() {
                        if !*bus_off {
                            bus_offs += 1;
                        }
                        *bus_off = true;
                    } else if frame.restarted() {
                        *bus_off = false;
                    }
                }
                // Frames again after a bus-off: the controller is back.
                BusEvent::Message { .. } => *bus_off = false,
                BusEvent::Reopened => reopened = true,
                _ => {}
            }
        });
        if bus_offs > 0 {
            self.stats
                .io
                .can_bus_offs
                .fetch_add(bus_offs, Ordering::Relaxed);
        }
        if reopened {
            // A re-created interface may mean rebooted boards.
            self.nmt_all(NmtCommand::Start, now_ns);
        }
        let in_grace = now_ns.saturating_sub(self.started_ns) < self.board_timeout_ns + 1_000 * MS;
        let mut fb = Feedback::default();
        for k in 0..self.limbs {
            let (node, ch) = self.wiring[k];
            let bit = limb_bit(self.limbs, k + 1);
            let view = self.monitor.board(node);
            if let Some((s, t)) = view.status[ch.index()]
                && now_ns.saturating_sub(t) <= self.board_timeout_ns
            {
                fb.known |= bit;
                if s.activated {
                    fb.activated |= bit;
                }
                if limb_faults(s.faults) {
                    fb.faulted |= bit;
                }
            }
            if limb_faults(view.emcy_faults[ch.index()]) {
                fb.faulted |= bit;
            }
            let silent = self.monitor.is_silent(node, now_ns, self.board_timeout_ns);
            if (silent && !in_grace) || self.bus_off {
                fb.faulted |= bit;
            }
        }
        // A board that is heard but not operational (rebooted, or not started yet) is started
        // again, at most every 500 ms.
        for b in self.boards.iter_mut().flatten() {
            let state = self.monitor.board(b.node).state;
            if matches!(state, Some(s) if s != NmtState::Operational)
                && now_ns.saturating_sub(b.last_start_ns) >= 500 * MS
            {
                let _ = self.bus.send(&Message::Nmt {
                    command: NmtCommand::Start,
                    node: Some(b.node),
                });
                b.last_start_ns = now_ns;
            }
        }
        self.stats
            .io
            .hw_faulted
            .store(u64::from(fb.faulted), Ordering::Relaxed);
        self.stats
            .io
            .hw_known
            .store(u64::from(fb.known), Ordering::Relaxed);
        fb
    }

    fn write(&mut self, now_ns: u64, commands: &Commands) {
        if now_ns.saturating_sub(self.last_heartbeat_ns) >= self.heartbeat_ns {
            self.send_heartbeat(now_ns);
        }
        for b in self.boards.iter_mut().flatten() {
            let mut duty = [Duty::OFF; MAX_CHANNELS];
            for (ch, limb) in b.limb_of.iter().enumerate() {
                if let Some(k) = *limb
                    && let Some(c) = commands.as_slice().get(k)
                    && !self.bus_off
                {
                    duty[ch] = Duty::saturating(c.duty);
                }
            }
            if duty != b.last_duty {
                b.last_duty = duty;
                b.last_sent_ns = 0; // send now
            }
        }
        self.send_all(now_ns, false);
        self.publish();
    }
}

/// The iceoryx2 pose subscriber as the loop's [`PoseSource`], with its counters published.
pub struct VisionSource {
    sub: PoseSubscriber,
    stats: std::sync::Arc<crate::rt::LoopStats>,
}

impl VisionSource {
    pub fn new(sub: PoseSubscriber, stats: std::sync::Arc<crate::rt::LoopStats>) -> VisionSource {
        VisionSource { sub, stats }
    }
}

impl PoseSource for VisionSource {
    fn latest_pose(&mut self, now_ns: u64) -> Option<Pose> {
        let pose = self.sub.latest(now_ns);
        let s = *self.sub.stats();
        let st = &self.stats.io;
        st.pose_received.store(s.received, Ordering::Relaxed);
        st.pose_accepted.store(s.accepted, Ordering::Relaxed);
        st.pose_malformed.store(s.malformed, Ordering::Relaxed);
        st.pose_not_detected
            .store(s.not_detected, Ordering::Relaxed);
        st.pose_out_of_order
            .store(s.non_monotonic + s.from_future, Ordering::Relaxed);
        st.pose_stale.store(s.stale, Ordering::Relaxed);
        st.pose_teleports.store(s.teleports, Ordering::Relaxed);
        st.pose_frames_lost.store(s.frames_lost, Ordering::Relaxed);
        if let Some(p) = self.sub.last_accepted() {
            st.pose_last_capture_ns
                .store(p.capture_ns, Ordering::Relaxed);
        }
        st.pose_fresh.store(pose.is_some(), Ordering::Relaxed);
        pose
    }
}

/// The loop's `IO`: the boards and the camera.
pub struct RobotIo {
    pub can: CanHardware,
    pub vision: VisionSource,
}

impl Hardware for RobotIo {
    #[inline]
    fn read(&mut self, now_ns: u64) -> Feedback {
        self.can.read(now_ns)
    }
    #[inline]
    fn write(&mut self, now_ns: u64, commands: &Commands) {
        self.can.write(now_ns, commands)
    }
}

impl PoseSource for RobotIo {
    #[inline]
    fn latest_pose(&mut self, now_ns: u64) -> Option<Pose> {
        self.vision.latest_pose(now_ns)
    }
}
