//! The SMA driver boards over driver-can's SocketCAN bus as the loop's [`Hardware`].

use super::stats::{BusState, IoStats};
use crate::config::{Config, MAX_LIMBS};
use driver_can::bus::{Bus, BusConfig, BusEvent, ErrorFrame, Filters, err};
use driver_can::monitor::BoardMonitor;
use driver_can::{
    Channel, Command, Duty, Faults, MAX_CHANNELS, Message, NmtCommand, NmtState, NodeId,
};
use softgait_rt::hardware::{Commands, Feedback, Hardware, cause, limb_bit};
use std::sync::atomic::Ordering;

const MS: u64 = 1_000_000;
/// Placeholder wiring for unused limb slots.
const CHANNEL_0: Channel = match Channel::new(0) {
    Some(c) => c,
    None => panic!("channel 0 exists"),
};

/// Follows the controller's state through the bus's events: error frames (bus-off, the
/// controller's warning / passive / back-to-active reports, restarted), and the fact that frames
/// arrive at all. Bus-off ends with a "restarted" error frame, a reopened interface (`ip link`
/// down and up), or frames received again (some drivers restart without saying so).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusHealth {
    pub state: BusState,
    pub bus_offs: u64,
    pub error_passives: u64,
    pub controller_errors: u64,
}

impl BusHealth {
    pub fn observe(&mut self, ev: &BusEvent) {
        match ev {
            BusEvent::Error { frame, .. } => self.error_frame(frame),
            BusEvent::Message { .. } | BusEvent::Invalid { .. } => {
                if self.state == BusState::BusOff {
                    self.state = BusState::ErrorActive;
                }
            }
            BusEvent::Reopened => self.state = BusState::ErrorActive,
            BusEvent::Down { .. } | BusEvent::ReadFailed { .. } => {}
        }
    }

    fn error_frame(&mut self, f: &ErrorFrame) {
        if f.bus_off() {
            if self.state != BusState::BusOff {
                self.bus_offs += 1;
            }
            self.state = BusState::BusOff;
            return;
        }
        if f.restarted() {
            self.state = BusState::ErrorActive;
        }
        if f.class & err::CONTROLLER == 0 {
            return;
        }
        self.controller_errors += 1;
        if self.state == BusState::BusOff {
            // Only a restart ends bus-off.
            return;
        }
        if f.error_passive() {
            if self.state != BusState::ErrorPassive {
                self.error_passives += 1;
            }
            self.state = BusState::ErrorPassive;
        } else if f.error_warning() {
            self.state = BusState::ErrorWarning;
        } else if f.controller & err::CTRL_ACTIVE != 0 {
            self.state = BusState::ErrorActive;
        }
    }

    pub fn bus_off(&self) -> bool {
        self.state == BusState::BusOff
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

/// Everything of [`CanHardware`] but the socket: the wiring, what the boards and the
/// controller said, and the duties to send. Fed bus events, it gives the loop's feedback.
struct Robot {
    monitor: BoardMonitor,
    health: BusHealth,
    limbs: usize,
    wiring: [(NodeId, Channel); MAX_LIMBS],
    boards: [Option<Board>; MAX_LIMBS],
    board_timeout_ns: u64,
    /// A limb unreported this long is quiet ([`Feedback::quiet`]).
    quiet_ns: u64,
    started_ns: u64,
}

/// A limb's board is quiet after a quarter of `bus.board_timeout_ms` without its status (at
/// least 100 ms, five status periods; at most the timeout itself).
fn quiet_ns(board_timeout_ns: u64) -> u64 {
    (board_timeout_ns / 4).max(100 * MS).min(board_timeout_ns)
}

impl Robot {
    fn new(cfg: &Config, daemon_node: NodeId, now_ns: u64) -> Result<Robot, CanError> {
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
        Ok(Robot {
            monitor: BoardMonitor::new(),
            health: BusHealth::default(),
            limbs: cfg.limbs.len().min(MAX_LIMBS),
            wiring,
            boards,
            board_timeout_ns: u64::from(cfg.bus.board_timeout_ms) * MS,
            quiet_ns: quiet_ns(u64::from(cfg.bus.board_timeout_ms) * MS),
            started_ns: now_ns,
        })
    }

    fn observe(&mut self, ev: &BusEvent) {
        self.monitor.observe(ev);
        self.health.observe(ev);
    }

    /// The limbs as the boards report them at `now_ns`. While the bus is off or the interface
    /// is down (`bus_up` false) nothing can be heard or commanded: every limb is unknown and
    /// faulted.
    fn feedback(&self, now_ns: u64, bus_up: bool) -> Feedback {
        let mut fb = Feedback::default();
        let all = ((1u64 << self.limbs) - 1) as u32;
        if self.health.bus_off() || !bus_up {
            fb.faulted = all;
            fb.quiet = all;
            let why = if bus_up {
                cause::BUS_OFF
            } else {
                cause::BUS_DOWN
            };
            fb.causes[..self.limbs].fill(why);
            return fb;
        }
        let in_grace = now_ns.saturating_sub(self.started_ns) < self.board_timeout_ns + 1_000 * MS;
        for k in 0..self.limbs {
            let (node, ch) = self.wiring[k];
            let bit = limb_bit(self.limbs, k + 1);
            let view = self.monitor.board(node);
            let status_age = view.status[ch.index()].map(|(_, t)| now_ns.saturating_sub(t));
            if status_age.is_none_or(|a| a > self.quiet_ns) {
                fb.quiet |= bit;
                fb.causes[k] |= if self.monitor.is_silent(node, now_ns, self.quiet_ns) {
                    cause::BOARD_SILENT
                } else {
                    cause::NO_STATUS
                };
            }
            if let Some((s, t)) = view.status[ch.index()]
                && now_ns.saturating_sub(t) <= self.board_timeout_ns
            {
                fb.known |= bit;
                if s.activated {
                    fb.activated |= bit;
                }
                if limb_faults(s.faults) {
                    fb.faulted |= bit;
                    fb.causes[k] |= causes_of(s.faults);
                }
            }
            if limb_faults(view.emcy_faults[ch.index()]) {
                fb.faulted |= bit;
                fb.causes[k] |= causes_of(view.emcy_faults[ch.index()]);
            }
            if self.monitor.is_silent(node, now_ns, self.board_timeout_ns) && !in_grace {
                fb.faulted |= bit;
                fb.causes[k] |= cause::BOARD_SILENT;
            }
        }
        fb
    }

    /// Takes the executor's commands as each board's duties (all zero while the bus is off);
    /// a board whose duties changed is due at once.
    fn set_duties(&mut self, commands: &Commands) {
        let off = self.health.bus_off();
        for b in self.boards.iter_mut().flatten() {
            let mut duty = [Duty::OFF; MAX_CHANNELS];
            for (ch, limb) in b.limb_of.iter().enumerate() {
                if let Some(k) = *limb
                    && let Some(c) = commands.as_slice().get(k)
                    && !off
                {
                    duty[ch] = Duty::saturating(c.duty);
                }
            }
            if duty != b.last_duty {
                b.last_duty = duty;
                b.last_sent_ns = 0; // send now
            }
        }
    }
}

/// The SMA driver boards as the loop's [`Hardware`].
///
/// Feedback: a limb is known while its channel's status frame is younger than
/// `bus.board_timeout_ms`, activated as that frame says, and faulted when its status or an EMCY
/// reports a fault (open circuit, overcurrent, overtemperature, on-time limit), or when its
/// board is silent for `bus.board_timeout_ms` (after a start-up grace of the same length plus a
/// second). A command timeout (the board missed our heartbeat) is the daemon's own lateness,
/// not the limb's: it is not a limb fault.
///
/// Bus-off (the controller left the bus, [`BusHealth`]): the boards can be neither heard nor
/// commanded, so every limb is unknown and faulted (the executor cools everything and the
/// supervisor re-plans without them) and every duty is sent as 0; when the bus is back the
/// limbs return as their boards report again. The state is published in [`IoStats`] for the
/// status and the process's log.
///
/// Commands: a board's command frame goes out at once when one of its duties changes and is
/// refreshed every `bus.command_ms`; the daemon's heartbeat every `bus.heartbeat_ms`.
pub struct CanHardware {
    bus: Bus,
    robot: Robot,
    daemon_node: NodeId,
    heartbeat_ns: u64,
    command_ns: u64,
    last_heartbeat_ns: u64,
    /// Heartbeats the loop sent in a row without a send failing (saturating).
    heartbeats_in_a_row: u32,
    /// Every board is to be NMT-started once the heartbeat runs (at start, after a reopen).
    start_all: bool,
    stats: std::sync::Arc<IoStats>,
}

/// The boards are NMT-started only after this many heartbeats in a row from the loop: then the
/// heartbeat they start watching is the loop's steady one, not a lone frame sent at open.
const HEARTBEATS_BEFORE_START: u32 = 2;

impl CanHardware {
    /// Opens the configured interface (it must exist). Nothing is sent yet: the loop's first
    /// `write`s send the heartbeat, and the boards are NMT-started once it runs (a board
    /// started before the loop would time the daemon out while the loop starts).
    pub fn open(cfg: &Config, stats: std::sync::Arc<IoStats>) -> Result<CanHardware, CanError> {
        let daemon_node =
            NodeId::new(cfg.bus.daemon_node).ok_or(CanError::DaemonNode(cfg.bus.daemon_node))?;
        let now = softgait_rt::clock::monotonic_ns();
        let robot = Robot::new(cfg, daemon_node, now)?;
        let mut bus_cfg = BusConfig::new(&cfg.bus.interface, Filters::DAEMON);
        bus_cfg.max_frames_per_drain = 1024;
        let bus = Bus::open(bus_cfg)?;
        let hw = CanHardware {
            bus,
            robot,
            daemon_node,
            heartbeat_ns: u64::from(cfg.bus.heartbeat_ms) * MS,
            command_ns: u64::from(cfg.bus.command_ms) * MS,
            last_heartbeat_ns: 0,
            heartbeats_in_a_row: 0,
            start_all: true,
            stats,
        };
        hw.publish();
        Ok(hw)
    }

    /// The board view (for tests and the status).
    pub fn monitor(&self) -> &BoardMonitor {
        &self.robot.monitor
    }

    /// The controller's state.
    pub fn health(&self) -> BusHealth {
        self.robot.health
    }

    /// Sends an NMT command to every board of the robot (start at open; stop at exit).
    pub fn nmt_all(&mut self, command: NmtCommand, now_ns: u64) {
        for b in self.robot.boards.iter_mut().flatten() {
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
        let now = softgait_rt::clock::monotonic_ns();
        // No NMT start on the way out: the last heartbeat must not start a board just stopped.
        self.start_all = false;
        self.heartbeats_in_a_row = 0;
        self.write(now, &Commands::all_cool(self.robot.limbs));
        self.send_all(now, true);
        self.nmt_all(NmtCommand::Stop, now);
    }

    fn send_heartbeat(&mut self, now_ns: u64) {
        let sent = self.bus.send(&Message::Heartbeat {
            node: self.daemon_node,
            state: NmtState::Operational,
        });
        self.heartbeats_in_a_row = match sent {
            Ok(()) => self.heartbeats_in_a_row.saturating_add(1),
            Err(_) => 0,
        };
        self.last_heartbeat_ns = now_ns;
    }

    /// Right after a heartbeat, once the loop's heartbeat runs: NMT start for every board at
    /// first and after a reopen, and for a board heard in another state than operational
    /// (rebooted, or it missed the start), at most every 500 ms.
    fn start_boards(&mut self, now_ns: u64) {
        if self.heartbeats_in_a_row < HEARTBEATS_BEFORE_START {
            return;
        }
        if std::mem::take(&mut self.start_all) {
            self.nmt_all(NmtCommand::Start, now_ns);
            return;
        }
        for b in self.robot.boards.iter_mut().flatten() {
            let state = self.robot.monitor.board(b.node).state;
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
    }

    fn send_all(&mut self, now_ns: u64, force: bool) {
        for b in self.robot.boards.iter_mut().flatten() {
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
        let st = &*self.stats;
        st.can_rx_frames.store(s.rx_frames, Ordering::Relaxed);
        st.can_tx_frames.store(s.tx_frames, Ordering::Relaxed);
        st.can_tx_dropped.store(s.tx_dropped, Ordering::Relaxed);
        st.can_rx_dropped.store(s.rx_dropped, Ordering::Relaxed);
        st.can_invalid_frames.store(s.rx_invalid, Ordering::Relaxed);
        st.can_error_frames
            .store(s.rx_error_frames, Ordering::Relaxed);
        st.can_downs.store(s.downs, Ordering::Relaxed);
        let h = &self.robot.health;
        st.can_bus_off.store(h.bus_off(), Ordering::Relaxed);
        st.can_bus_offs.store(h.bus_offs, Ordering::Relaxed);
        st.can_state.store(h.state as u8, Ordering::Relaxed);
        st.can_error_passives
            .store(h.error_passives, Ordering::Relaxed);
        st.can_controller_errors
            .store(h.controller_errors, Ordering::Relaxed);
    }
}

/// Faults that make a limb unusable (a command timeout is the daemon's, not the limb's).
/// The board's fault bits as the loop's [`cause`] bits.
fn causes_of(f: Faults) -> u8 {
    [
        (Faults::OPEN_CIRCUIT, cause::OPEN_CIRCUIT),
        (Faults::OVERCURRENT, cause::OVERCURRENT),
        (Faults::OVERTEMPERATURE, cause::OVERTEMPERATURE),
        (Faults::ON_TIME_LIMIT, cause::ON_TIME_LIMIT),
    ]
    .iter()
    .filter(|(bit, _)| f.contains(*bit))
    .fold(0, |acc, (_, c)| acc | c)
}

fn limb_faults(f: Faults) -> bool {
    let mut f = f;
    f.remove(Faults::COMMAND_TIMEOUT);
    !f.is_empty()
}

impl Hardware for CanHardware {
    fn read(&mut self, now_ns: u64) -> Feedback {
        let robot = &mut self.robot;
        let mut reopened = false;
        self.bus.drain(|ev| {
            robot.observe(&ev);
            reopened |= matches!(ev, BusEvent::Reopened);
        });
        if reopened {
            // A re-created interface may mean rebooted boards: start them all once the
            // heartbeat runs again.
            self.start_all = true;
        }
        let fb = self.robot.feedback(now_ns, self.bus.is_up());
        self.stats
            .hw_faulted
            .store(u64::from(fb.faulted), Ordering::Relaxed);
        self.stats
            .hw_known
            .store(u64::from(fb.known), Ordering::Relaxed);
        self.stats
            .hw_activated
            .store(u64::from(fb.activated), Ordering::Relaxed);
        self.publish();
        fb
    }

    fn write(&mut self, now_ns: u64, commands: &Commands) {
        if self.heartbeats_in_a_row == 0
            || now_ns.saturating_sub(self.last_heartbeat_ns) >= self.heartbeat_ns
        {
            self.send_heartbeat(now_ns);
            self.start_boards(now_ns);
        }
        self.robot.set_duties(commands);
        self.send_all(now_ns, false);
        self.publish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use driver_can::bus::RxTime;
    use driver_can::{Status, bus::err};
    use socketcan::{CanErrorFrame, CanFrame, EmbeddedFrame as _, Frame as _};

    /// The paper's robot as `examples/paper-robot.toml` wires it, with a board timeout the
    /// silence test's times are written for.
    fn robot() -> Robot {
        let examples = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../examples"));
        let text = include_str!("../../../examples/paper-robot.toml");
        let mut cfg = Config::parse(text, "paper-robot.toml", examples).unwrap();
        cfg.bus.board_timeout_ms = 500;
        Robot::new(&cfg, NodeId::new(cfg.bus.daemon_node).unwrap(), 0).unwrap()
    }

    /// An error frame as the kernel delivers it: a SocketCAN frame with CAN_ERR_FLAG, parsed by
    /// driver-can's parser as `Bus::drain` does.
    fn error_event(class: u32, data: [u8; 8], t_ns: u64) -> BusEvent {
        let frame = CanFrame::Error(CanErrorFrame::new_error(class, &data).unwrap());
        assert_ne!(frame.id_word() & libc::CAN_ERR_FLAG, 0);
        BusEvent::Error {
            frame: ErrorFrame::parse(frame.id_word(), frame.data()),
            at: RxTime { mono_ns: t_ns },
        }
    }

    fn status(channel: u8, activated: bool, t_ns: u64) -> BusEvent {
        BusEvent::Message {
            msg: Message::Status(Status {
                node: NodeId::new(1).unwrap(),
                channel: Channel::new(channel).unwrap(),
                seq_seen: 0,
                duty: Duty::OFF,
                current_ma: 0,
                temperature_dc: 250,
                activated,
                faults: Faults::NONE,
            }),
            at: RxTime { mono_ns: t_ns },
        }
    }

    /// Each board's status frames and heartbeat at `t_ns`; limb 1 activated.
    fn boards_report(r: &mut Robot, t_ns: u64) {
        for ch in 0..3 {
            r.observe(&status(ch, ch == 0, t_ns));
        }
        r.observe(&BusEvent::Message {
            msg: Message::Heartbeat {
                node: NodeId::new(1).unwrap(),
                state: NmtState::Operational,
            },
            at: RxTime { mono_ns: t_ns },
        });
    }

    fn heat_all(r: &mut Robot) -> [Duty; MAX_CHANNELS] {
        let mut c = Commands::all_cool(3);
        for l in &mut c.limbs[..3] {
            l.duty = 100;
        }
        r.set_duties(&c);
        r.boards[0].unwrap().last_duty
    }

    #[test]
    fn bus_off_faults_every_limb_zeroes_every_channel_and_clears_on_restart() {
        let mut r = robot();
        let t = 2_000 * MS;
        boards_report(&mut r, t);
        let fb = r.feedback(t, true);
        assert_eq!((fb.known, fb.faulted), (0b111, 0), "{fb:?}");
        assert_eq!(fb.activated, limb_bit(3, 1));
        assert_eq!(heat_all(&mut r)[..3], [Duty::saturating(100); 3]);

        // The controller goes bus-off (its driver's error frame: CAN_ERR_BUSOFF).
        r.observe(&error_event(err::BUS_OFF, [0; 8], t + MS));
        assert_eq!(r.health.state, BusState::BusOff);
        let fb = r.feedback(t + 2 * MS, true);
        assert_eq!(fb.faulted, 0b111, "every limb faulted: {fb:?}");
        assert_eq!(fb.causes[..3], [cause::BUS_OFF; 3], "and says why");
        assert_eq!(fb.known, 0, "no limb's state is known while off the bus");
        assert_eq!(fb.activated, 0);
        assert_eq!(heat_all(&mut r), [Duty::OFF; MAX_CHANNELS], "every duty 0");
        // Controller reports while off (passive counters) do not end it; a second bus-off
        // frame is the same bus-off.
        r.observe(&error_event(
            err::CONTROLLER,
            [0, err::CTRL_TX_PASSIVE, 0, 0, 0, 0, 255, 0],
            t + 3 * MS,
        ));
        r.observe(&error_event(err::BUS_OFF, [0; 8], t + 4 * MS));
        assert!(r.health.bus_off());
        assert_eq!(r.health.bus_offs, 1);

        // Restarted (CAN_ERR_RESTARTED): back on the bus; limbs return as the boards report.
        r.observe(&error_event(err::RESTARTED, [0; 8], t + 5 * MS));
        assert_eq!(r.health.state, BusState::ErrorActive);
        boards_report(&mut r, t + 6 * MS);
        let fb = r.feedback(t + 7 * MS, true);
        assert_eq!((fb.known, fb.faulted), (0b111, 0), "{fb:?}");
        assert_eq!(heat_all(&mut r)[..3], [Duty::saturating(100); 3]);
    }

    #[test]
    fn frames_received_again_or_a_reopened_interface_end_bus_off() {
        let mut r = robot();
        r.observe(&error_event(err::BUS_OFF, [0; 8], MS));
        assert!(r.health.bus_off());
        // A driver that restarts without a "restarted" frame: the boards are heard again.
        boards_report(&mut r, 2 * MS);
        assert_eq!(r.health.state, BusState::ErrorActive);
        r.observe(&error_event(err::BUS_OFF, [0; 8], 3 * MS));
        r.observe(&BusEvent::Reopened);
        assert_eq!(r.health.state, BusState::ErrorActive);
        assert_eq!(r.health.bus_offs, 2);
    }

    #[test]
    fn error_passive_and_warning_are_reported_but_limbs_stay_commanded() {
        let mut r = robot();
        let t = 2_000 * MS;
        boards_report(&mut r, t);
        r.observe(&error_event(
            err::CONTROLLER,
            [0, err::CTRL_RX_WARNING, 0, 0, 0, 0, 0, 97],
            t,
        ));
        assert_eq!(r.health.state, BusState::ErrorWarning);
        r.observe(&error_event(
            err::CONTROLLER,
            [0, err::CTRL_TX_PASSIVE, 0, 0, 0, 0, 128, 0],
            t,
        ));
        r.observe(&error_event(
            err::CONTROLLER,
            [0, err::CTRL_TX_PASSIVE, 0, 0, 0, 0, 130, 0],
            t,
        ));
        assert_eq!(r.health.state, BusState::ErrorPassive);
        assert_eq!(
            (r.health.error_passives, r.health.controller_errors),
            (1, 3)
        );
        // Error-passive still sends and receives: the limbs are commanded as usual.
        let fb = r.feedback(t + MS, true);
        assert_eq!((fb.known, fb.faulted), (0b111, 0));
        assert_eq!(heat_all(&mut r)[..3], [Duty::saturating(100); 3]);
        // Frames flowing do not say the error counters went down; CAN_ERR_CRTL_ACTIVE does.
        boards_report(&mut r, t + 2 * MS);
        assert_eq!(r.health.state, BusState::ErrorPassive);
        r.observe(&error_event(
            err::CONTROLLER,
            [0, err::CTRL_ACTIVE, 0, 0, 0, 0, 0, 0],
            t + 3 * MS,
        ));
        assert_eq!(r.health.state, BusState::ErrorActive);
        // Lost arbitration, a protocol violation: counted in the bus's error frames, no state.
        r.observe(&error_event(
            err::PROTOCOL | err::BUS_ERROR,
            [0; 8],
            t + 4 * MS,
        ));
        assert_eq!(r.health.state, BusState::ErrorActive);
    }

    #[test]
    fn a_silent_board_faults_its_limbs_after_the_grace() {
        let mut r = robot();
        boards_report(&mut r, 0);
        // Within the start-up grace (timeout + 1 s) silence is not a fault...
        assert_eq!(r.feedback(1_400 * MS, true).faulted, 0);
        // ...after it, a board unheard for board_timeout_ms faults every limb it drives.
        let fb = r.feedback(1_600 * MS, true);
        assert_eq!((fb.known, fb.faulted), (0, 0b111), "{fb:?}");
        assert_eq!(fb.causes[..3], [cause::BOARD_SILENT; 3]);
        assert!(!r.health.bus_off());
    }

    #[test]
    fn a_limb_fault_says_what_the_board_reported() {
        let mut r = robot();
        let t = 2_000 * MS;
        boards_report(&mut r, t);
        // Limb 2's channel reports an open coil in its status; limb 3's board sends an EMCY
        // overtemperature for it.
        let BusEvent::Message {
            msg: Message::Status(mut st),
            at,
        } = status(1, false, t + MS)
        else {
            unreachable!()
        };
        st.faults = Faults::OPEN_CIRCUIT;
        r.observe(&BusEvent::Message {
            msg: Message::Status(st),
            at,
        });
        r.observe(&BusEvent::Message {
            msg: Message::Emcy(driver_can::Emcy {
                node: NodeId::new(1).unwrap(),
                code: driver_can::EmcyCode::Overtemperature,
                channel: Channel::new(2),
                register: driver_can::ErrorRegister::NONE,
            }),
            at: RxTime { mono_ns: t + MS },
        });
        let fb = r.feedback(t + 2 * MS, true);
        assert_eq!(fb.faulted, 0b011, "{fb:?}");
        assert_eq!(
            fb.causes[..3],
            [0, cause::OPEN_CIRCUIT, cause::OVERTEMPERATURE]
        );
        assert_eq!(cause::describe(fb.causes[1]), "open circuit");
        assert_eq!(
            cause::describe(cause::OVERCURRENT | cause::BOARD_SILENT),
            "overcurrent, board silent"
        );
        assert_eq!(cause::describe(0), "unknown");
    }

    /// A board killed while its limbs heat: a quarter of the board timeout later (500 ms here:
    /// 125 ms, at least 100) its limbs are quiet, with the board named as the cause, well
    /// before the timeout makes them faulted. A board that heartbeats without status (rebooted,
    /// pre-operational) is quiet as "no status"; an interface that is down faults every limb.
    #[test]
    fn quiet_boards_say_why_and_a_down_interface_faults_every_limb() {
        let mut r = robot();
        let t = 2_000 * MS;
        boards_report(&mut r, t);
        let fb = r.feedback(t + 90 * MS, true);
        assert_eq!((fb.quiet, fb.faulted), (0, 0), "{fb:?}");
        let fb = r.feedback(t + 130 * MS, true);
        assert_eq!(
            (fb.quiet, fb.faulted, fb.known),
            (0b111, 0, 0b111),
            "{fb:?}"
        );
        assert_eq!(fb.causes[..3], [cause::BOARD_SILENT; 3]);
        // The board is back, heartbeating pre-operational, no status yet.
        r.observe(&BusEvent::Message {
            msg: Message::Heartbeat {
                node: NodeId::new(1).unwrap(),
                state: NmtState::PreOperational,
            },
            at: RxTime {
                mono_ns: t + 600 * MS,
            },
        });
        let fb = r.feedback(t + 610 * MS, true);
        assert_eq!((fb.quiet, fb.faulted, fb.known), (0b111, 0, 0), "{fb:?}");
        assert_eq!(fb.causes[..3], [cause::NO_STATUS; 3]);
        assert_eq!(
            cause::describe(cause::NO_STATUS),
            "no status from its board"
        );
        boards_report(&mut r, t + 700 * MS);
        assert_eq!(r.feedback(t + 710 * MS, true).quiet, 0);

        let fb = r.feedback(t + 720 * MS, false);
        assert_eq!((fb.faulted, fb.known), (0b111, 0), "{fb:?}");
        assert_eq!(fb.causes[..3], [cause::BUS_DOWN; 3]);
        assert_eq!(cause::describe(cause::BUS_DOWN), "CAN interface down");
    }
}
