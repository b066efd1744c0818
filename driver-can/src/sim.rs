//! Simulated SMA driver boards: the behaviour behind the `sma-sim` binary.
//!
//! A [`Board`] is the firmware of one driver board: it obeys NMT, applies commands, watches the
//! daemon's heartbeat, runs a thermal model per channel, detects faults and reports them, and
//! says which frames it sends when. It does no I/O: `sma-sim` moves its frames over a real CAN
//! interface. Times are CLOCK_MONOTONIC nanoseconds.

use crate::protocol::{
    Channel, Command, Duty, Emcy, EmcyCode, ErrorRegister, Faults, MAX_CHANNELS, Message,
    NmtCommand, NmtState, NodeId, Status,
};
use std::time::Duration;

/// A heating channel switches off when less than this is left of its on-time limit: the
/// simulator steps at least every few milliseconds and wakes at the limit, so this keeps it
/// from ever heating past the limit.
const ON_TIME_MARGIN_NS: u64 = 1_000_000;

/// Default hold ceiling, percent: the on-time limit counts continuous time above this duty.
/// With the default thermal model a coil held at 40 % settles near 111 degC (activated, below
/// the 120 degC overtemperature), so holding at or below it is sustainable and guarded by the
/// overtemperature check alone; heating above it is what the on-time limit bounds.
pub const DEFAULT_HOLD_CEILING_PCT: u8 = 40;

/// A coil's thermal model and limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThermalParams {
    pub ambient_c: f64,
    /// Activates (austenite) when heated above this temperature...
    pub activate_c: f64,
    /// ...and relaxes when it cools below this one (hysteresis).
    pub relax_c: f64,
    /// Time from ambient to activation at full duty.
    pub activate_time: Duration,
    /// Time from the activation temperature down to relaxing, unpowered.
    pub relax_time: Duration,
    /// Above this the board switches the output off (overtemperature).
    pub overtemp_c: f64,
    /// PWM-averaged current at full duty.
    pub full_current_ma: f64,
    /// The output trips above this current.
    pub overcurrent_ma: f64,
}

impl Default for ThermalParams {
    /// Near a real SMA coil: about 1 s to activate at full duty, about 2.5 s to relax.
    fn default() -> Self {
        ThermalParams {
            ambient_c: 25.0,
            activate_c: 70.0,
            relax_c: 50.0,
            activate_time: Duration::from_millis(1000),
            relax_time: Duration::from_millis(2500),
            overtemp_c: 120.0,
            full_current_ma: 1000.0,
            overcurrent_ma: 3000.0,
        }
    }
}

/// Board parameters the simulator refuses, or a fault for a channel the board lacks.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error(
        "temperatures must be ambient < relax < activate, got {ambient} < {relax} < {activate}"
    )]
    Temperatures {
        ambient: f64,
        relax: f64,
        activate: f64,
    },
    #[error("activate and relax times must be positive")]
    Times,
    #[error("board {node}: {channels} channels, a board has 1..={max}", max = MAX_CHANNELS)]
    Channels { node: NodeId, channels: usize },
    #[error("a channel's slowness must be a finite factor in 0.1..=20, got {0}")]
    Slowness(f64),
    #[error("board {node} has no channel {channel} (it has {channels})")]
    NoChannel {
        node: NodeId,
        channel: usize,
        channels: usize,
    },
}

impl ThermalParams {
    /// First-order model dT/dt = (duty * gain - (T - ambient)) / tau, with tau and gain chosen so
    /// that cooling from activate_c to relax_c takes relax_time and heating from ambient to
    /// activate_c at full duty takes activate_time.
    pub fn tau_and_gain(&self) -> Result<(f64, f64), SimError> {
        let (a, on, off) = (self.ambient_c, self.activate_c, self.relax_c);
        if !(a < off && off < on) {
            return Err(SimError::Temperatures {
                ambient: a,
                relax: off,
                activate: on,
            });
        }
        let t_rel = self.relax_time.as_secs_f64();
        let t_act = self.activate_time.as_secs_f64();
        if t_rel <= 0.0 || t_act <= 0.0 {
            return Err(SimError::Times);
        }
        let tau = t_rel / ((on - a) / (off - a)).ln();
        let gain = (on - a) / (1.0 - (-t_act / tau).exp());
        Ok((tau, gain))
    }
}

/// Board-level settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardParams {
    pub channels: usize,
    pub thermal: ThermalParams,
    pub daemon_node: NodeId,
    pub status_period: Duration,
    pub heartbeat_period: Duration,
    /// Outputs go off when the daemon's heartbeat is missing this long.
    pub heartbeat_timeout: Duration,
    /// A channel is never driven above `hold_ceiling` continuously longer than this.
    pub on_time_limit: Duration,
    /// Duties at or below this are holding: not limited in time (overtemperature guards them).
    pub hold_ceiling: Duty,
    /// Frames per second a babbling board floods the bus with.
    pub babble_fps: u32,
}

impl Default for BoardParams {
    fn default() -> Self {
        BoardParams {
            channels: MAX_CHANNELS,
            thermal: ThermalParams::default(),
            daemon_node: NodeId::DAEMON_DEFAULT,
            status_period: Duration::from_millis(20),
            heartbeat_period: Duration::from_millis(50),
            heartbeat_timeout: Duration::from_millis(100),
            on_time_limit: Duration::from_secs(2),
            hold_ceiling: Duty::saturating(DEFAULT_HOLD_CEILING_PCT),
            babble_fps: 2000,
        }
    }
}

/// A fault injected into a board (or one of its channels).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Injection {
    /// The coil is disconnected: no current, no heating.
    OpenCircuit,
    /// The coil is shorted: the current exceeds the trip level whenever driven.
    Overcurrent,
    /// The board stops sending and receiving (a dead transceiver).
    Silent,
    /// The board floods the bus with invalid frames.
    Babble,
    /// Remove the injections on the board (or channel).
    Clear,
}

impl Injection {
    pub fn parse(s: &str) -> Option<Injection> {
        Some(match s {
            "open-circuit" | "open_circuit" => Injection::OpenCircuit,
            "overcurrent" | "short" => Injection::Overcurrent,
            "silent" => Injection::Silent,
            "babble" | "babbling" => Injection::Babble,
            "clear" => Injection::Clear,
            _ => return None,
        })
    }
}

#[derive(Debug, Clone, Default)]
struct ChannelState {
    temp_c: f64,
    activated: bool,
    commanded: Duty,
    applied: Duty,
    current_ma: f64,
    /// Heating power fraction driven since the last step (0 without current through the coil).
    heat: f64,
    /// Continuous heating so far, ns.
    on_ns: u64,
    /// This coil's thermal time constant: the board's, or a slow (or fast) limb's.
    tau: f64,
    faults: Faults,
    open_circuit: bool,
    shorted: bool,
}

/// The firmware of one simulated board.
#[derive(Debug, Clone)]
pub struct Board {
    pub node: NodeId,
    p: BoardParams,
    tau: f64,
    gain: f64,
    state: NmtState,
    ch: Vec<ChannelState>,
    seq_seen: u8,
    last_daemon_hb_ns: Option<u64>,
    timed_out: bool,
    silent: bool,
    babble: bool,
    babble_sent: u64,
    babble_since_ns: u64,
    last_step_ns: u64,
    next_status_ns: u64,
    next_hb_ns: u64,
    boot_sent: bool,
    /// Faults the last reset cleared, to report by EMCY no_error after the boot-up heartbeat:
    /// bit i channel i, bit 7 the board-wide command timeout.
    reset_cleared: u8,
    out: Vec<Message>,
    /// How many of `out` the last step returned.
    returned: usize,
}

impl Board {
    pub fn new(node: NodeId, p: BoardParams, now_ns: u64) -> Result<Board, SimError> {
        if p.channels == 0 || p.channels > MAX_CHANNELS {
            return Err(SimError::Channels {
                node,
                channels: p.channels,
            });
        }
        let (tau, gain) = p.thermal.tau_and_gain()?;
        let ch = (0..p.channels)
            .map(|_| ChannelState {
                temp_c: p.thermal.ambient_c,
                tau,
                ..ChannelState::default()
            })
            .collect();
        Ok(Board {
            node,
            p,
            tau,
            gain,
            state: NmtState::BootUp,
            ch,
            seq_seen: 0,
            last_daemon_hb_ns: None,
            timed_out: false,
            silent: false,
            babble: false,
            babble_sent: 0,
            babble_since_ns: now_ns,
            last_step_ns: now_ns,
            next_status_ns: now_ns,
            next_hb_ns: now_ns,
            boot_sent: false,
            reset_cleared: 0,
            out: Vec::new(),
            returned: 0,
        })
    }

    pub fn nmt_state(&self) -> NmtState {
        self.state
    }

    pub fn is_silent(&self) -> bool {
        self.silent
    }

    pub fn is_babbling(&self) -> bool {
        self.babble
    }

    /// Temperature, activation and applied duty of a channel (for tests and logs).
    pub fn channel(&self, ch: usize) -> Option<(f64, bool, Duty)> {
        self.ch.get(ch).map(|c| (c.temp_c, c.activated, c.applied))
    }

    fn emcy(&mut self, code: EmcyCode, channel: Option<usize>) {
        let mut all = Faults::NONE;
        for c in &self.ch {
            all.insert(c.faults);
        }
        let channel = channel.and_then(|c| Channel::new(c as u8));
        self.out.push(Message::Emcy(Emcy {
            node: self.node,
            code,
            register: ErrorRegister::from_faults(all),
            channel,
        }));
    }

    /// Makes one coil heat and cool `factor` times slower than the board's others (a thicker
    /// wire, a limb in the shade): it activates after `factor` x activate_time at full duty and
    /// relaxes after `factor` x relax_time, with the same steady state.
    pub fn set_slowness(&mut self, channel: usize, factor: f64) -> Result<(), SimError> {
        if !(factor.is_finite() && (0.1..=20.0).contains(&factor)) {
            return Err(SimError::Slowness(factor));
        }
        let channels = self.ch.len();
        let c = self.ch.get_mut(channel).ok_or(SimError::NoChannel {
            node: self.node,
            channel,
            channels,
        })?;
        c.tau = self.tau * factor;
        Ok(())
    }

    /// Injects (or clears) a fault; `channel: None` means every channel / the board.
    pub fn inject(&mut self, what: Injection, channel: Option<usize>) -> Result<(), SimError> {
        if let Some(c) = channel
            && c >= self.ch.len()
        {
            return Err(SimError::NoChannel {
                node: self.node,
                channel: c,
                channels: self.ch.len(),
            });
        }
        let range = match channel {
            Some(c) => c..c + 1,
            None => 0..self.ch.len(),
        };
        match what {
            Injection::OpenCircuit => self.ch[range]
                .iter_mut()
                .for_each(|c| c.open_circuit = true),
            Injection::Overcurrent => self.ch[range].iter_mut().for_each(|c| c.shorted = true),
            Injection::Silent => self.silent = true,
            Injection::Babble => self.babble = true,
            Injection::Clear => {
                for i in range {
                    let c = &mut self.ch[i];
                    c.shorted = false;
                    if std::mem::take(&mut c.open_circuit)
                        && c.faults.contains(Faults::OPEN_CIRCUIT)
                    {
                        c.faults.remove(Faults::OPEN_CIRCUIT);
                        self.emcy(EmcyCode::NoError, Some(i));
                    }
                }
                if channel.is_none() {
                    self.silent = false;
                    self.babble = false;
                }
            }
        }
        Ok(())
    }

    fn all_off(&mut self, forget_commands: bool) {
        for c in &mut self.ch {
            c.applied = Duty::OFF;
            if forget_commands {
                c.commanded = Duty::OFF;
            }
        }
    }

    /// Reset node and reset communication (the same on this board: it keeps no separate
    /// communication parameters): every fault flag and command forgotten, back to boot-up.
    fn reset(&mut self) {
        for (i, c) in self.ch.iter_mut().enumerate() {
            let mut own = c.faults;
            own.remove(Faults::COMMAND_TIMEOUT);
            if !own.is_empty() {
                self.reset_cleared |= 1 << i;
            }
            c.faults = Faults::NONE;
            c.commanded = Duty::OFF;
            c.applied = Duty::OFF;
            c.on_ns = 0;
        }
        if self.timed_out {
            self.reset_cleared |= 1 << 7;
        }
        self.timed_out = false;
        self.last_daemon_hb_ns = None;
        self.seq_seen = 0;
        self.state = NmtState::BootUp;
        self.boot_sent = false;
    }

    /// A frame received from the bus (at its kernel receive time).
    pub fn on_message(&mut self, msg: &Message, at_ns: u64) {
        if self.silent {
            return; // a dead transceiver hears nothing
        }
        match *msg {
            Message::Nmt { command, node } if node.is_none() || node == Some(self.node) => {
                match command {
                    NmtCommand::Start => {
                        if self.state != NmtState::BootUp {
                            self.state = NmtState::Operational;
                        }
                    }
                    NmtCommand::Stop => {
                        self.state = NmtState::Stopped;
                        self.all_off(true);
                    }
                    NmtCommand::EnterPreOperational => {
                        self.state = NmtState::PreOperational;
                        self.all_off(true);
                    }
                    NmtCommand::ResetNode | NmtCommand::ResetCommunication => self.reset(),
                }
            }
            // Only a daemon that says it is operational is driving: its other states (boot-up,
            // stopped, pre-operational) do not keep the outputs alive.
            Message::Heartbeat { node, state }
                if node == self.p.daemon_node && state == NmtState::Operational =>
            {
                self.last_daemon_hb_ns = Some(at_ns);
            }
            Message::Command(Command { node, seq, duty }) if node == self.node => {
                // PDOs only while operational, and only from a live daemon: a command during
                // heartbeat loss (or before the first heartbeat) is dropped, not kept for later.
                if self.state != NmtState::Operational
                    || self.timed_out
                    || !self.heartbeat_fresh(at_ns)
                {
                    return;
                }
                // A duty for a channel this board does not have means the sender's wiring is
                // wrong: the whole command is refused (seq_seen does not move).
                if duty[self.ch.len()..].iter().any(|d| !d.is_off()) {
                    return;
                }
                self.seq_seen = seq;
                for (i, c) in self.ch.iter_mut().enumerate() {
                    c.commanded = duty[i];
                }
            }
            _ => {}
        }
    }

    fn heartbeat_fresh(&self, now_ns: u64) -> bool {
        let limit = self.p.heartbeat_timeout.as_nanos() as u64;
        self.last_daemon_hb_ns
            .is_some_and(|t| now_ns.saturating_sub(t) <= limit)
    }

    /// Advances the board to `now_ns` and returns the messages it sends now.
    pub fn step(&mut self, now_ns: u64) -> &[Message] {
        // Drop what the last step returned; keep what was queued since (an EMCY no_error from
        // clearing an injected fault, between two steps), so it goes out now.
        self.out.drain(..self.returned.min(self.out.len()));
        let dt_ns = now_ns.saturating_sub(self.last_step_ns);
        self.last_step_ns = now_ns;
        let dt = dt_ns as f64 * 1e-9;

        // The interval since the last step ran with the outputs as they were set then.
        let th = self.p.thermal;
        for c in &mut self.ch {
            let t_ss = th.ambient_c + c.heat * self.gain;
            c.temp_c = t_ss + (c.temp_c - t_ss) * (-dt / c.tau).exp();
            if c.temp_c >= th.activate_c {
                c.activated = true;
            } else if c.temp_c < th.relax_c {
                c.activated = false;
            }
            // Only heating above the hold ceiling counts towards the on-time limit.
            if c.applied <= self.p.hold_ceiling {
                c.on_ns = 0;
            } else {
                c.on_ns += dt_ns;
            }
        }

        if !self.boot_sent {
            // boot-up heartbeat once, then pre-operational (CiA 301)
            self.boot_sent = true;
            self.out.push(Message::Heartbeat {
                node: self.node,
                state: NmtState::BootUp,
            });
            self.state = NmtState::PreOperational;
            self.next_hb_ns = now_ns + self.p.heartbeat_period.as_nanos() as u64;
            // Then what the reset cleared, as EMCY no_error (faults report their clearing).
            let cleared = std::mem::take(&mut self.reset_cleared);
            for i in 0..self.ch.len() {
                if cleared & (1 << i) != 0 {
                    self.emcy(EmcyCode::NoError, Some(i));
                }
            }
            if cleared & (1 << 7) != 0 {
                self.emcy(EmcyCode::NoError, None);
            }
        }

        // Consumer heartbeat: watched while operational (outputs are off otherwise), from the
        // first daemon heartbeat received since power-on or reset (CiA 301: consumption starts
        // at the first heartbeat); before it the outputs stay off without a timeout.
        if self.state == NmtState::Operational && self.last_daemon_hb_ns.is_none() {
            self.all_off(false);
        } else if self.state == NmtState::Operational {
            let fresh = self.heartbeat_fresh(now_ns);
            if !fresh && !self.timed_out {
                self.timed_out = true;
                self.all_off(true);
                self.ch
                    .iter_mut()
                    .for_each(|c| c.faults.insert(Faults::COMMAND_TIMEOUT));
                self.emcy(EmcyCode::CommandTimeout, None);
            } else if fresh && self.timed_out {
                self.timed_out = false;
                self.ch
                    .iter_mut()
                    .for_each(|c| c.faults.remove(Faults::COMMAND_TIMEOUT));
                self.emcy(EmcyCode::NoError, None);
            }
        } else {
            self.all_off(false);
        }

        // The outputs for the next interval.
        let limit_ns = self.p.on_time_limit.as_nanos() as u64;
        let operational = self.state == NmtState::Operational
            && !self.timed_out
            && self.last_daemon_hb_ns.is_some();
        let mut events: Vec<(EmcyCode, usize)> = Vec::new();
        for (i, c) in self.ch.iter_mut().enumerate() {
            let mut duty = if operational { c.commanded } else { Duty::OFF };
            if c.faults.contains(Faults::OVERCURRENT) {
                duty = Duty::OFF; // latched until reset
            }
            if c.faults.contains(Faults::OVERTEMPERATURE) {
                if c.temp_c < th.relax_c {
                    c.faults.remove(Faults::OVERTEMPERATURE);
                    events.push((EmcyCode::NoError, i));
                } else {
                    duty = Duty::OFF;
                }
            } else if c.temp_c > th.overtemp_c {
                c.faults.insert(Faults::OVERTEMPERATURE);
                events.push((EmcyCode::Overtemperature, i));
                duty = Duty::OFF;
            }
            if c.faults.contains(Faults::ON_TIME_LIMIT) {
                if c.commanded.is_off() {
                    c.faults.remove(Faults::ON_TIME_LIMIT);
                    events.push((EmcyCode::NoError, i));
                } else {
                    duty = Duty::OFF;
                }
            } else if duty > self.p.hold_ceiling && c.on_ns + ON_TIME_MARGIN_NS >= limit_ns {
                // Off at the limit (within one step's margin), never after it.
                duty = Duty::OFF;
                c.faults.insert(Faults::ON_TIME_LIMIT);
                events.push((EmcyCode::OnTimeLimit, i));
            }
            let frac = f64::from(duty.pct()) / 100.0;
            c.current_ma = if c.open_circuit {
                0.0
            } else if c.shorted {
                frac * th.overcurrent_ma * 5.0
            } else {
                frac * th.full_current_ma
            };
            if !duty.is_off() && c.current_ma > th.overcurrent_ma {
                duty = Duty::OFF; // the driver trips at once
                c.current_ma = 0.0;
                c.faults.insert(Faults::OVERCURRENT);
                events.push((EmcyCode::Overcurrent, i));
            }
            if !duty.is_off() && c.open_circuit && !c.faults.contains(Faults::OPEN_CIRCUIT) {
                c.faults.insert(Faults::OPEN_CIRCUIT);
                events.push((EmcyCode::OpenCircuit, i));
            }
            c.applied = duty;
            // Heating needs current through the coil.
            c.heat = if duty.is_off() || c.current_ma == 0.0 {
                0.0
            } else {
                f64::from(duty.pct()) / 100.0
            };
        }
        for (code, ch) in events {
            self.emcy(code, Some(ch));
        }

        if now_ns >= self.next_hb_ns {
            self.next_hb_ns =
                now_ns.max(self.next_hb_ns) + self.p.heartbeat_period.as_nanos() as u64;
            if self
                .out
                .first()
                .is_none_or(|m| !matches!(m, Message::Heartbeat { .. }))
            {
                self.out.push(Message::Heartbeat {
                    node: self.node,
                    state: self.state,
                });
            }
        }
        if self.state == NmtState::Operational && now_ns >= self.next_status_ns {
            self.next_status_ns =
                now_ns.max(self.next_status_ns) + self.p.status_period.as_nanos() as u64;
            for (i, c) in self.ch.iter().enumerate() {
                let Some(channel) = Channel::new(i as u8) else {
                    continue;
                };
                self.out.push(Message::Status(Status {
                    node: self.node,
                    channel,
                    seq_seen: self.seq_seen,
                    duty: c.applied,
                    current_ma: c.current_ma.round().clamp(0.0, 65535.0) as u16,
                    temperature_dc: (c.temp_c * 10.0).round().clamp(-32768.0, 32767.0) as i16,
                    activated: c.activated,
                    faults: c.faults,
                }));
            }
        }
        if self.silent {
            self.out.clear();
        }
        self.returned = self.out.len();
        &self.out
    }

    /// How many babble frames are due by `now_ns` (0 unless babbling).
    pub fn babble_due(&mut self, now_ns: u64) -> u64 {
        if !self.babble || self.silent {
            self.babble_since_ns = now_ns;
            self.babble_sent = 0;
            return 0;
        }
        let want = now_ns.saturating_sub(self.babble_since_ns) as u128
            * u128::from(self.p.babble_fps)
            / 1_000_000_000;
        let due = (want as u64).saturating_sub(self.babble_sent);
        self.babble_sent += due;
        due
    }

    /// When the board next needs [`Board::step`] at the latest.
    pub fn next_deadline_ns(&self) -> u64 {
        let mut t = self.next_hb_ns;
        if self.state == NmtState::Operational {
            t = t.min(self.next_status_ns);
        }
        let limit_ns = self.p.on_time_limit.as_nanos() as u64;
        for c in self.ch.iter().filter(|c| c.applied > self.p.hold_ceiling) {
            let left = limit_ns.saturating_sub(c.on_ns + ON_TIME_MARGIN_NS);
            t = t.min(self.last_step_ns + left);
        }
        t
    }
}

/// The i-th babble frame of a node: invalid frames on its own identifiers, cycling through
/// wrong lengths, reserved bits and out-of-range values (and ids the kernel filters away).
pub fn babble_frame(node: NodeId, i: u64) -> crate::protocol::Frame {
    use crate::protocol::{FC_EMCY, FC_STATUS, Frame};
    let n = u16::from(node.get());
    let pick = (i % 5) as u8;
    let (id, data): (u16, &[u8]) = match pick {
        0 => (FC_STATUS + n, &[0xFF, 0xFF, 0xFF]),
        1 => (FC_STATUS + n, &[0, 0, 0, 0, 0, 0, 0, 0xC0]),
        2 => (FC_STATUS + n, &[9, 0, 0, 0, 0, 0, 0, 0]),
        3 => (FC_EMCY + n, &[0x34, 0x12, 0, 0, 0, 0, 0, 0]),
        _ => (0x280 + n, &[0xAA; 8]),
    };
    Frame::new(id, data).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn node(n: u8) -> NodeId {
        NodeId::new(n).unwrap()
    }

    /// Runs a board at 1 ms steps with a live daemon heartbeat; returns activation time, ms.
    fn started_board() -> Board {
        let mut b = Board::new(node(1), BoardParams::default(), 0).unwrap();
        b.step(0);
        b.on_message(
            &Message::Nmt {
                command: NmtCommand::Start,
                node: None,
            },
            0,
        );
        b
    }

    fn command(b: &mut Board, duty: u8, now: u64) {
        b.on_message(
            &Message::Heartbeat {
                node: NodeId::DAEMON_DEFAULT,
                state: NmtState::Operational,
            },
            now,
        );
        b.on_message(
            &Message::Command(Command {
                node: node(1),
                seq: 1,
                duty: [Duty::saturating(duty), Duty::OFF, Duty::OFF, Duty::OFF],
            }),
            now,
        );
    }

    /// Channel 0 driven at full duty until it activates, then off until it relaxes: the two
    /// times, ms.
    fn activate_then_relax(b: &mut Board) -> (u64, u64) {
        let mut t = 0;
        while !b.channel(0).unwrap().1 {
            t += MS;
            command(b, 100, t);
            b.step(t);
            assert!(t < 10_000 * MS, "never activated");
        }
        let start = t;
        while b.channel(0).unwrap().1 {
            t += MS;
            command(b, 0, t);
            b.step(t);
            assert!(t < start + 20_000 * MS, "never relaxed");
        }
        (start / MS, (t - start) / MS)
    }

    #[test]
    fn activates_after_about_a_second_and_relaxes_after_about_two_and_a_half() {
        let (activate, relax) = activate_then_relax(&mut started_board());
        assert!(
            (950..=1050).contains(&activate),
            "activated after {activate} ms"
        );
        assert!((2300..=2700).contains(&relax), "relaxed after {relax} ms");
    }

    #[test]
    fn a_slow_channel_activates_and_relaxes_that_many_times_later() {
        let mut b = started_board();
        b.set_slowness(0, 1.5).unwrap();
        let (activate, relax) = activate_then_relax(&mut b);
        assert!(
            (1425..=1575).contains(&activate),
            "activated after {activate} ms"
        );
        assert!((3450..=4050).contains(&relax), "relaxed after {relax} ms");
        // The other channels keep the board's timing; a bad factor or channel is refused.
        assert_eq!(
            b.set_slowness(4, 2.0).unwrap_err().to_string(),
            "board 1 has no channel 4 (it has 4)"
        );
        assert!(matches!(
            b.set_slowness(1, f64::NAN),
            Err(SimError::Slowness(_))
        ));
        assert!(matches!(b.set_slowness(1, 0.0), Err(SimError::Slowness(_))));
    }

    #[test]
    fn heartbeat_loss_turns_outputs_off_and_on_time_limit_holds() {
        let mut b = started_board();
        command(&mut b, 100, MS);
        b.step(MS);
        assert_eq!(b.channel(0).unwrap().2, Duty::FULL);
        let out = b.step(150 * MS).to_vec(); // no heartbeat for 149 ms
        assert_eq!(b.channel(0).unwrap().2, Duty::OFF);
        assert!(
            out.iter()
                .any(|m| matches!(m, Message::Emcy(e) if e.code == EmcyCode::CommandTimeout))
        );

        let mut b = started_board();
        let mut t = MS;
        let mut limit_hit = None;
        while t < 3000 * MS {
            command(&mut b, 100, t);
            let out = b.step(t).to_vec();
            if out
                .iter()
                .any(|m| matches!(m, Message::Emcy(e) if e.code == EmcyCode::OnTimeLimit))
            {
                limit_hit = Some(t);
            }
            t += MS;
        }
        let hit = limit_hit.expect("on-time limit EMCY") / MS;
        assert!((2000..=2005).contains(&hit), "limit at {hit} ms");
        assert_eq!(
            b.channel(0).unwrap().2,
            Duty::OFF,
            "stays off while still commanded"
        );
    }

    /// The paper's +x optimum holds a limb activated for a whole period: at the hold duty the
    /// on-time limit does not cut it, it stays activated, and it never overheats; heating above
    /// the ceiling is still cut at the limit.
    #[test]
    fn holding_at_or_below_the_ceiling_is_not_time_limited() {
        let mut b = started_board();
        let mut t = MS;
        let mut emcys = Vec::new();
        while t < 12_000 * MS {
            // Heat at full duty for 1.2 s (activates after ~1 s), then hold at 30 %.
            command(&mut b, if t < 1200 * MS { 100 } else { 30 }, t);
            for m in b.step(t) {
                if let Message::Emcy(e) = m {
                    emcys.push((t / MS, e.code));
                }
            }
            t += MS;
        }
        assert!(emcys.is_empty(), "{emcys:?}");
        let (temp_c, activated, duty) = b.channel(0).unwrap();
        assert!(temp_c < 120.0, "held at {temp_c} degC");
        assert!(activated, "held limb relaxed");
        assert_eq!(duty.pct(), 30);

        // Exactly at the ceiling for as long: still no EMCY; just above it: cut at the limit.
        for (pct, cut) in [
            (DEFAULT_HOLD_CEILING_PCT, false),
            (DEFAULT_HOLD_CEILING_PCT + 1, true),
        ] {
            let mut b = started_board();
            let mut t = MS;
            let mut hit = None;
            while t < 4000 * MS {
                command(&mut b, pct, t);
                if b.step(t)
                    .iter()
                    .any(|m| matches!(m, Message::Emcy(e) if e.code == EmcyCode::OnTimeLimit))
                {
                    hit = Some(t / MS);
                }
                t += MS;
            }
            assert_eq!(hit.is_some(), cut, "{pct} %: on-time limit at {hit:?} ms");
            if let Some(ms) = hit {
                assert!((2000..=2005).contains(&ms), "{pct} %: limit at {ms} ms");
            }
        }
    }

    /// Clearing an injected open circuit between two steps sends EMCY no_error on the next step.
    #[test]
    fn clearing_an_injected_fault_reports_no_error() {
        let mut b = started_board();
        b.inject(Injection::OpenCircuit, Some(0)).unwrap();
        command(&mut b, 100, MS);
        let out = b.step(2 * MS).to_vec();
        assert!(
            out.iter()
                .any(|m| matches!(m, Message::Emcy(e) if e.code == EmcyCode::OpenCircuit))
        );
        b.inject(Injection::Clear, Some(0)).unwrap();
        let out = b.step(3 * MS).to_vec();
        assert!(
            out.iter()
                .any(|m| matches!(m, Message::Emcy(e) if e.code == EmcyCode::NoError)),
            "{out:?}"
        );
        assert!(!b.step(4 * MS).iter().any(|m| matches!(m, Message::Emcy(_))));
    }

    #[test]
    fn nothing_heats_before_nmt_start() {
        let mut b = Board::new(node(1), BoardParams::default(), 0).unwrap();
        b.step(0);
        command(&mut b, 100, MS);
        b.step(2 * MS);
        assert_eq!(b.channel(0).unwrap().2, Duty::OFF);
        assert_eq!(b.nmt_state(), NmtState::PreOperational);
    }

    fn emcys(out: &[Message]) -> Vec<(EmcyCode, Option<Channel>, u8)> {
        out.iter()
            .filter_map(|m| match m {
                Message::Emcy(e) => Some((e.code, e.channel, e.register.bits())),
                _ => None,
            })
            .collect()
    }

    fn status0(out: &[Message]) -> Option<Status> {
        out.iter().find_map(|m| match m {
            Message::Status(s) if s.channel.index() == 0 => Some(*s),
            _ => None,
        })
    }

    fn nmt(b: &mut Board, command: NmtCommand, now: u64) {
        b.on_message(
            &Message::Nmt {
                command,
                node: Some(node(1)),
            },
            now,
        );
    }

    /// A reset that clears a latched overcurrent says so: the boot-up heartbeat, then EMCY
    /// no_error for the channel with an empty error register; seq_seen starts over at 0.
    #[test]
    fn a_reset_reports_the_faults_it_cleared_and_forgets_seq_seen() {
        let mut b = started_board();
        b.inject(Injection::Overcurrent, Some(0)).unwrap();
        command(&mut b, 100, MS);
        let out = b.step(2 * MS).to_vec();
        assert_eq!(
            emcys(&out),
            [(EmcyCode::Overcurrent, Channel::new(0), 0b11)],
            "generic + current"
        );
        command(&mut b, 100, 20 * MS);
        let st = status0(b.step(30 * MS)).expect("status");
        assert_eq!((st.seq_seen, st.duty), (1, Duty::OFF), "latched off");
        for reset in [NmtCommand::ResetNode, NmtCommand::ResetCommunication] {
            b.inject(Injection::Clear, None).unwrap();
            b.inject(Injection::Overcurrent, Some(0)).unwrap();
            nmt(&mut b, NmtCommand::Start, 40 * MS);
            command(&mut b, 100, 40 * MS);
            b.step(41 * MS);
            assert!(b.ch[0].faults.contains(Faults::OVERCURRENT), "{reset:?}");
            nmt(&mut b, reset, 42 * MS);
            let out = b.step(43 * MS).to_vec();
            assert!(
                matches!(
                    out.first(),
                    Some(Message::Heartbeat {
                        state: NmtState::BootUp,
                        ..
                    })
                ),
                "{reset:?}: {out:?}"
            );
            assert_eq!(
                emcys(&out),
                [(EmcyCode::NoError, Channel::new(0), 0)],
                "{reset:?}"
            );
            assert_eq!(b.seq_seen, 0, "{reset:?}");
            assert_eq!(b.nmt_state(), NmtState::PreOperational);
            assert!(emcys(b.step(44 * MS)).is_empty(), "once");
        }
        // A reset with nothing to clear sends no EMCY.
        nmt(&mut b, NmtCommand::ResetNode, 50 * MS);
        assert!(emcys(b.step(51 * MS)).is_empty());
    }

    /// Consumer monitoring starts with the first operational daemon heartbeat: a board started
    /// before it waits with its outputs off, reports no timeout, and drops commands.
    #[test]
    fn heartbeat_monitoring_starts_at_the_first_operational_daemon_heartbeat() {
        let mut b = Board::new(node(1), BoardParams::default(), 0).unwrap();
        b.step(0);
        nmt(&mut b, NmtCommand::Start, MS);
        let cmd = Message::Command(Command {
            node: node(1),
            seq: 9,
            duty: [Duty::FULL, Duty::OFF, Duty::OFF, Duty::OFF],
        });
        b.on_message(&cmd, 2 * MS);
        let mut out = Vec::new();
        for t in (3..500).step_by(10) {
            out.extend_from_slice(b.step(t * MS));
        }
        assert!(
            emcys(&out).is_empty(),
            "no timeout before monitoring: {out:?}"
        );
        let st = status0(&out).expect("operational: status sent");
        assert_eq!((st.seq_seen, st.duty), (0, Duty::OFF), "command dropped");
        // A daemon heartbeat that says stopped (or pre-operational, boot-up) is not a live
        // daemon: monitoring does not start, commands are still dropped.
        for state in [
            NmtState::Stopped,
            NmtState::PreOperational,
            NmtState::BootUp,
        ] {
            let hb = Message::Heartbeat {
                node: NodeId::DAEMON_DEFAULT,
                state,
            };
            b.on_message(&hb, 500 * MS);
            b.on_message(&cmd, 500 * MS);
            assert!(emcys(b.step(501 * MS)).is_empty());
            assert_eq!(b.channel(0).unwrap().2, Duty::OFF, "{state:?}");
        }
        // The first operational one starts it: the command is taken, and silence then times out.
        command(&mut b, 100, 600 * MS);
        b.step(601 * MS);
        assert_eq!(b.channel(0).unwrap().2, Duty::FULL);
        let out = b.step(750 * MS).to_vec();
        assert_eq!(emcys(&out), [(EmcyCode::CommandTimeout, None, 0b1_0001)]);
        assert_eq!(b.channel(0).unwrap().2, Duty::OFF);
        // A command during the loss is dropped, not kept: when the heartbeat returns (EMCY
        // no_error) the output stays off until the next command.
        b.on_message(&cmd, 760 * MS);
        let hb = Message::Heartbeat {
            node: NodeId::DAEMON_DEFAULT,
            state: NmtState::Operational,
        };
        b.on_message(&hb, 770 * MS);
        let out = b.step(771 * MS).to_vec();
        assert_eq!(emcys(&out), [(EmcyCode::NoError, None, 0)]);
        assert_eq!(b.channel(0).unwrap().2, Duty::OFF);
        assert_eq!(b.seq_seen, 1, "the command during the loss was not applied");
    }

    /// Entering the safe state (heartbeat loss), NMT stop or pre-operational forgets the
    /// commanded duties, which clears an on-time-limit lock (EMCY no_error): a stale duty never
    /// comes back by itself.
    #[test]
    fn the_safe_state_stop_and_pre_operational_forget_duties_and_clear_the_on_time_lock() {
        for how in ["heartbeat loss", "stop", "pre-operational"] {
            let mut b = started_board();
            let mut t = MS;
            while !b.ch[0].faults.contains(Faults::ON_TIME_LIMIT) {
                command(&mut b, 100, t);
                b.step(t);
                t += MS;
                assert!(t < 3000 * MS, "{how}: no on-time limit");
            }
            match how {
                "heartbeat loss" => t += 150 * MS,
                "stop" => nmt(&mut b, NmtCommand::Stop, t),
                _ => nmt(&mut b, NmtCommand::EnterPreOperational, t),
            }
            let out = b.step(t).to_vec();
            assert!(
                emcys(&out)
                    .iter()
                    .any(|e| (e.0, e.1) == (EmcyCode::NoError, Channel::new(0))),
                "{how}: {out:?}"
            );
            assert!(!b.ch[0].faults.contains(Faults::ON_TIME_LIMIT), "{how}");
            assert!(b.ch[0].commanded.is_off(), "{how}: duty forgotten");
            // Back (heartbeat / NMT start): the output stays off until commanded again.
            nmt(&mut b, NmtCommand::Start, t + MS);
            b.on_message(
                &Message::Heartbeat {
                    node: NodeId::DAEMON_DEFAULT,
                    state: NmtState::Operational,
                },
                t + MS,
            );
            b.step(t + 2 * MS);
            assert_eq!(b.channel(0).unwrap().2, Duty::OFF, "{how}");
        }
    }

    /// A command with a duty for a channel the board does not have is refused whole.
    #[test]
    fn a_duty_for_a_missing_channel_refuses_the_command() {
        let p = BoardParams {
            channels: 2,
            ..BoardParams::default()
        };
        let mut b = Board::new(node(1), p, 0).unwrap();
        b.step(0);
        nmt(&mut b, NmtCommand::Start, 0);
        command(&mut b, 50, MS);
        b.step(2 * MS);
        assert_eq!((b.seq_seen, b.channel(0).unwrap().2.pct()), (1, 50));
        b.on_message(
            &Message::Command(Command {
                node: node(1),
                seq: 2,
                duty: [Duty::FULL, Duty::OFF, Duty::saturating(10), Duty::OFF],
            }),
            3 * MS,
        );
        b.step(4 * MS);
        assert_eq!(
            (b.seq_seen, b.channel(0).unwrap().2.pct()),
            (1, 50),
            "refused"
        );
    }
}
