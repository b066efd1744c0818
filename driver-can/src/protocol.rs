//! The SMA driver-board protocol: typed messages <-> classic CAN frames.
//!
//! `PROTOCOL.md` and `sma.dbc` in this crate are the specification; `test-vectors.json` pins every
//! layout, and both this codec and the Python side test against it. Identifiers follow the CANopen
//! CiA 301 predefined connection set (function code in the top 4 bits, node id in the low 7), so
//! standard analysers label the traffic; the payloads are softgait's own.
//!
//! Decoding is total: every `(id, data)` either decodes or gives a [`DecodeError`] naming what is
//! wrong. Encoding cannot fail: the typed messages only hold values that have an encoding.

use std::fmt;

/// Channels one board drives at most. Four fit the command frame (a duty byte each) and match
/// common four-output MOSFET driver boards; status is one frame per channel.
pub const MAX_CHANNELS: usize = 4;

/// CiA 301 function codes (identifier bits 10..7).
pub const FC_NMT: u16 = 0x000;
pub const FC_EMCY: u16 = 0x080;
pub const FC_STATUS: u16 = 0x180;
pub const FC_COMMAND: u16 = 0x200;
pub const FC_HEARTBEAT: u16 = 0x700;

/// Payload lengths (DLC) of each frame kind.
pub const LEN_NMT: usize = 2;
pub const LEN_EMCY: usize = 8;
pub const LEN_STATUS: usize = 8;
pub const LEN_COMMAND: usize = 1 + MAX_CHANNELS;
pub const LEN_HEARTBEAT: usize = 1;

/// A CANopen node id, 1..=127.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(u8);

impl NodeId {
    /// The daemon's default node id (it heartbeats as a node of its own).
    pub const DAEMON_DEFAULT: NodeId = NodeId(0x7F);

    /// `Some` for 1..=127.
    pub const fn new(id: u8) -> Option<NodeId> {
        if id >= 1 && id <= 0x7F {
            Some(NodeId(id))
        } else {
            None
        }
    }

    pub const fn get(self) -> u8 {
        self.0
    }
}

impl fmt::Display for NodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// A channel index on a board, 0..MAX_CHANNELS.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Channel(u8);

impl Channel {
    pub const fn new(ch: u8) -> Option<Channel> {
        if (ch as usize) < MAX_CHANNELS {
            Some(Channel(ch))
        } else {
            None
        }
    }

    pub const fn get(self) -> u8 {
        self.0
    }

    pub const fn index(self) -> usize {
        self.0 as usize
    }
}

impl fmt::Display for Channel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// Heating duty of one channel in percent, 0..=100.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub struct Duty(u8);

impl Duty {
    pub const OFF: Duty = Duty(0);
    pub const FULL: Duty = Duty(100);

    pub const fn new(pct: u8) -> Option<Duty> {
        if pct <= 100 { Some(Duty(pct)) } else { None }
    }

    /// Clamps to 0..=100 (for values computed by the caller, not read from the wire).
    pub const fn saturating(pct: u8) -> Duty {
        if pct > 100 { Duty(100) } else { Duty(pct) }
    }

    pub const fn pct(self) -> u8 {
        self.0
    }

    pub const fn is_off(self) -> bool {
        self.0 == 0
    }
}

/// NMT commands (CiA 301 command specifiers).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NmtCommand {
    Start = 0x01,
    Stop = 0x02,
    EnterPreOperational = 0x80,
    ResetNode = 0x81,
    ResetCommunication = 0x82,
}

impl NmtCommand {
    pub const fn from_byte(b: u8) -> Option<NmtCommand> {
        Some(match b {
            0x01 => NmtCommand::Start,
            0x02 => NmtCommand::Stop,
            0x80 => NmtCommand::EnterPreOperational,
            0x81 => NmtCommand::ResetNode,
            0x82 => NmtCommand::ResetCommunication,
            _ => return None,
        })
    }

    pub const fn name(self) -> &'static str {
        match self {
            NmtCommand::Start => "start",
            NmtCommand::Stop => "stop",
            NmtCommand::EnterPreOperational => "enter_pre_operational",
            NmtCommand::ResetNode => "reset_node",
            NmtCommand::ResetCommunication => "reset_communication",
        }
    }
}

/// NMT states as a heartbeat reports them (CiA 301).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NmtState {
    BootUp = 0x00,
    Stopped = 0x04,
    Operational = 0x05,
    PreOperational = 0x7F,
}

impl NmtState {
    pub const fn from_byte(b: u8) -> Option<NmtState> {
        Some(match b {
            0x00 => NmtState::BootUp,
            0x04 => NmtState::Stopped,
            0x05 => NmtState::Operational,
            0x7F => NmtState::PreOperational,
            _ => return None,
        })
    }

    pub const fn name(self) -> &'static str {
        match self {
            NmtState::BootUp => "boot_up",
            NmtState::Stopped => "stopped",
            NmtState::Operational => "operational",
            NmtState::PreOperational => "pre_operational",
        }
    }
}

/// Per-channel fault bits of a status frame (byte 7, bits 1..5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Faults(u8);

impl Faults {
    pub const NONE: Faults = Faults(0);
    pub const OPEN_CIRCUIT: Faults = Faults(1 << 0);
    pub const OVERCURRENT: Faults = Faults(1 << 1);
    pub const OVERTEMPERATURE: Faults = Faults(1 << 2);
    pub const ON_TIME_LIMIT: Faults = Faults(1 << 3);
    pub const COMMAND_TIMEOUT: Faults = Faults(1 << 4);
    const ALL: u8 = 0x1F;

    /// Names in bit order, as the test vectors spell them.
    pub const NAMES: [(&'static str, Faults); 5] = [
        ("open_circuit", Faults::OPEN_CIRCUIT),
        ("overcurrent", Faults::OVERCURRENT),
        ("overtemperature", Faults::OVERTEMPERATURE),
        ("on_time_limit", Faults::ON_TIME_LIMIT),
        ("command_timeout", Faults::COMMAND_TIMEOUT),
    ];

    pub const fn bits(self) -> u8 {
        self.0
    }

    pub const fn from_bits(bits: u8) -> Option<Faults> {
        if bits & !Faults::ALL == 0 {
            Some(Faults(bits))
        } else {
            None
        }
    }

    pub const fn contains(self, other: Faults) -> bool {
        self.0 & other.0 == other.0
    }

    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }

    pub const fn union(self, other: Faults) -> Faults {
        Faults(self.0 | other.0)
    }

    pub fn insert(&mut self, other: Faults) {
        self.0 |= other.0;
    }

    pub fn remove(&mut self, other: Faults) {
        self.0 &= !other.0;
    }
}

/// EMCY error codes: CiA 301 codes where one fits, manufacturer-specific (0xFFxx) where none does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EmcyCode {
    /// 0x0000: "error reset or no error": the channel's fault has cleared.
    NoError = 0x0000,
    /// 0x2320: short circuit / overcurrent at the output.
    Overcurrent = 0x2320,
    /// 0x4210: excess temperature (the coil's estimate passed its limit).
    Overtemperature = 0x4210,
    /// 0x8130: life guard / heartbeat error: the daemon's heartbeat stopped, outputs are off.
    CommandTimeout = 0x8130,
    /// 0xFF01: open circuit (duty commanded, no current flows: broken or unplugged coil).
    OpenCircuit = 0xFF01,
    /// 0xFF02: the channel heated for its whole on-time limit and was switched off.
    OnTimeLimit = 0xFF02,
}

impl EmcyCode {
    pub const fn from_u16(v: u16) -> Option<EmcyCode> {
        Some(match v {
            0x0000 => EmcyCode::NoError,
            0x2320 => EmcyCode::Overcurrent,
            0x4210 => EmcyCode::Overtemperature,
            0x8130 => EmcyCode::CommandTimeout,
            0xFF01 => EmcyCode::OpenCircuit,
            0xFF02 => EmcyCode::OnTimeLimit,
            _ => return None,
        })
    }

    pub const fn name(self) -> &'static str {
        match self {
            EmcyCode::NoError => "no_error",
            EmcyCode::Overcurrent => "overcurrent",
            EmcyCode::Overtemperature => "overtemperature",
            EmcyCode::CommandTimeout => "command_timeout",
            EmcyCode::OpenCircuit => "open_circuit",
            EmcyCode::OnTimeLimit => "on_time_limit",
        }
    }

    /// The status fault bit that goes with this code.
    pub const fn fault(self) -> Faults {
        match self {
            EmcyCode::NoError => Faults::NONE,
            EmcyCode::Overcurrent => Faults::OVERCURRENT,
            EmcyCode::Overtemperature => Faults::OVERTEMPERATURE,
            EmcyCode::CommandTimeout => Faults::COMMAND_TIMEOUT,
            EmcyCode::OpenCircuit => Faults::OPEN_CIRCUIT,
            EmcyCode::OnTimeLimit => Faults::ON_TIME_LIMIT,
        }
    }
}

/// The CiA 301 error register (object 1001h) carried in EMCY byte 2: the board's errors now.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct ErrorRegister(u8);

impl ErrorRegister {
    pub const NONE: ErrorRegister = ErrorRegister(0);
    pub const GENERIC: ErrorRegister = ErrorRegister(1 << 0);
    pub const CURRENT: ErrorRegister = ErrorRegister(1 << 1);
    pub const TEMPERATURE: ErrorRegister = ErrorRegister(1 << 3);
    pub const COMMUNICATION: ErrorRegister = ErrorRegister(1 << 4);
    pub const MANUFACTURER: ErrorRegister = ErrorRegister(1 << 7);
    /// Voltage (bit 2), device profile (bit 5) and the reserved bit 6 are never set by our boards.
    const DEFINED: u8 = 0b1001_1011;

    pub const fn bits(self) -> u8 {
        self.0
    }

    pub const fn from_bits(bits: u8) -> Option<ErrorRegister> {
        if bits & !ErrorRegister::DEFINED == 0 {
            Some(ErrorRegister(bits))
        } else {
            None
        }
    }

    /// The register for a set of active faults.
    pub const fn from_faults(f: Faults) -> ErrorRegister {
        let mut r = 0u8;
        if f.0 != 0 {
            r |= Self::GENERIC.0;
        }
        if f.0 & Faults::OVERCURRENT.0 != 0 {
            r |= Self::CURRENT.0;
        }
        if f.0 & Faults::OVERTEMPERATURE.0 != 0 {
            r |= Self::TEMPERATURE.0;
        }
        if f.0 & Faults::COMMAND_TIMEOUT.0 != 0 {
            r |= Self::COMMUNICATION.0;
        }
        if f.0 & (Faults::OPEN_CIRCUIT.0 | Faults::ON_TIME_LIMIT.0) != 0 {
            r |= Self::MANUFACTURER.0;
        }
        ErrorRegister(r)
    }
}

/// Command 0x200+node: the heating duty of every channel, and a sequence counter the board echoes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Command {
    pub node: NodeId,
    /// Wraps at 255; the board reports the last one it applied in its status.
    pub seq: u8,
    /// Channels the board does not have must be [`Duty::OFF`].
    pub duty: [Duty; MAX_CHANNELS],
}

/// Status 0x180+node: one frame per channel, every status period while operational.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Status {
    pub node: NodeId,
    pub channel: Channel,
    /// Sequence of the last command the board applied.
    pub seq_seen: u8,
    /// The duty the channel is driven at now (0 in the safe state, whatever was commanded).
    pub duty: Duty,
    /// Coil current, mA (averaged over the PWM period).
    pub current_ma: u16,
    /// Coil temperature estimate, 0.1 degC.
    pub temperature_dc: i16,
    /// Activation feedback: the SMA is in its activated (contracted) phase.
    pub activated: bool,
    pub faults: Faults,
}

impl Status {
    pub fn temperature_c(&self) -> f32 {
        f32::from(self.temperature_dc) / 10.0
    }
}

/// EMCY 0x080+node: a fault appeared (or cleared, [`EmcyCode::NoError`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Emcy {
    pub node: NodeId,
    pub code: EmcyCode,
    pub register: ErrorRegister,
    /// `None` for a board-wide fault (command timeout).
    pub channel: Option<Channel>,
}

/// Every message of the protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Message {
    /// NMT 0x000, from the daemon. `node: None` addresses every board.
    Nmt {
        command: NmtCommand,
        node: Option<NodeId>,
    },
    /// Heartbeat 0x700+node, from every board and the daemon.
    Heartbeat {
        node: NodeId,
        state: NmtState,
    },
    Command(Command),
    Status(Status),
    Emcy(Emcy),
}

/// A classic CAN data frame with an 11-bit identifier, as the codec sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Frame {
    pub id: u16,
    pub len: u8,
    pub data: [u8; 8],
}

impl Frame {
    /// `None` when the id needs more than 11 bits or data is longer than 8 bytes.
    pub fn new(id: u16, data: &[u8]) -> Option<Frame> {
        if id > 0x7FF || data.len() > 8 {
            return None;
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Some(Frame {
            id,
            len: data.len() as u8,
            data: d,
        })
    }

    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(8))]
    }
}

/// The kind of frame an identifier announces, for error messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FrameKind {
    Nmt,
    Emcy,
    Status,
    Command,
    Heartbeat,
}

impl FrameKind {
    pub const fn name(self) -> &'static str {
        match self {
            FrameKind::Nmt => "NMT",
            FrameKind::Emcy => "EMCY",
            FrameKind::Status => "status",
            FrameKind::Command => "command",
            FrameKind::Heartbeat => "heartbeat",
        }
    }
}

impl fmt::Display for FrameKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a frame does not decode. [`DecodeError::kind`] is the name the test vectors use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, thiserror::Error)]
pub enum DecodeError {
    #[error("identifier {id:#05x} is not part of the SMA driver protocol")]
    UnknownId { id: u32 },
    #[error("{kind} frame {id:#05x} has {got} data bytes, expected {expected}")]
    WrongLength {
        kind: FrameKind,
        id: u16,
        expected: u8,
        got: usize,
    },
    #[error("{kind} frame {id:#05x}: reserved bits {bits:#04x} set in byte {byte}")]
    ReservedBits {
        kind: FrameKind,
        id: u16,
        byte: u8,
        bits: u8,
    },
    #[error("{kind} frame {id:#05x}: channel {value} out of range 0..{max}", max = MAX_CHANNELS)]
    ChannelOutOfRange { kind: FrameKind, id: u16, value: u8 },
    #[error("{kind} frame {id:#05x}: duty {value} % on channel {channel} is above 100 %")]
    DutyOutOfRange {
        kind: FrameKind,
        id: u16,
        channel: u8,
        value: u8,
    },
    #[error("NMT frame addresses node {value}, outside 0..=127")]
    NodeOutOfRange { value: u8 },
    #[error("NMT frame has unknown command specifier {value:#04x}")]
    UnknownNmtCommand { value: u8 },
    #[error("heartbeat {id:#05x} reports unknown NMT state {value:#04x}")]
    UnknownNmtState { id: u16, value: u8 },
    #[error("EMCY {id:#05x} has unknown error code {value:#06x}")]
    UnknownEmcyCode { id: u16, value: u16 },
    #[error("frame uses a 29-bit identifier; the protocol uses 11-bit identifiers only")]
    ExtendedId,
    #[error("remote (RTR) frame {id:#05x}: the protocol has no remote frames")]
    RemoteFrame { id: u32 },
}

impl DecodeError {
    /// Stable snake_case name, as in `test-vectors.json`.
    pub const fn kind(&self) -> &'static str {
        match self {
            DecodeError::UnknownId { .. } => "unknown_id",
            DecodeError::WrongLength { .. } => "wrong_length",
            DecodeError::ReservedBits { .. } => "reserved_bits",
            DecodeError::ChannelOutOfRange { .. } => "channel_out_of_range",
            DecodeError::DutyOutOfRange { .. } => "duty_out_of_range",
            DecodeError::NodeOutOfRange { .. } => "node_out_of_range",
            DecodeError::UnknownNmtCommand { .. } => "unknown_nmt_command",
            DecodeError::UnknownNmtState { .. } => "unknown_nmt_state",
            DecodeError::UnknownEmcyCode { .. } => "unknown_emcy_code",
            DecodeError::ExtendedId => "extended_id",
            DecodeError::RemoteFrame { .. } => "remote_frame",
        }
    }
}

impl Message {
    /// The node a message comes from or goes to (`None` for an NMT broadcast).
    pub fn node(&self) -> Option<NodeId> {
        match *self {
            Message::Nmt { node, .. } => node,
            Message::Heartbeat { node, .. } => Some(node),
            Message::Command(c) => Some(c.node),
            Message::Status(s) => Some(s.node),
            Message::Emcy(e) => Some(e.node),
        }
    }

    /// The frame for this message. Never fails: every typed message has an encoding.
    pub fn encode(&self) -> Frame {
        let mut data = [0u8; 8];
        let (id, len) = match *self {
            Message::Nmt { command, node } => {
                data[0] = command as u8;
                data[1] = node.map_or(0, NodeId::get);
                (FC_NMT, LEN_NMT)
            }
            Message::Heartbeat { node, state } => {
                data[0] = state as u8;
                (FC_HEARTBEAT + u16::from(node.0), LEN_HEARTBEAT)
            }
            Message::Command(c) => {
                data[0] = c.seq;
                for (i, d) in c.duty.iter().enumerate() {
                    data[1 + i] = d.0;
                }
                (FC_COMMAND + u16::from(c.node.0), LEN_COMMAND)
            }
            Message::Status(s) => {
                data[0] = s.channel.0;
                data[1] = s.seq_seen;
                data[2] = s.duty.0;
                data[3..5].copy_from_slice(&s.current_ma.to_le_bytes());
                data[5..7].copy_from_slice(&s.temperature_dc.to_le_bytes());
                data[7] = u8::from(s.activated) | (s.faults.0 << 1);
                (FC_STATUS + u16::from(s.node.0), LEN_STATUS)
            }
            Message::Emcy(e) => {
                data[0..2].copy_from_slice(&(e.code as u16).to_le_bytes());
                data[2] = e.register.0;
                data[3] = e.channel.map_or(0xFF, Channel::get);
                (FC_EMCY + u16::from(e.node.0), LEN_EMCY)
            }
        };
        Frame {
            id,
            len: len as u8,
            data,
        }
    }

    /// Decodes a frame. Total: never panics, whatever `frame` holds.
    pub fn decode(frame: &Frame) -> Result<Message, DecodeError> {
        if usize::from(frame.len) > 8 {
            return Err(match kind_of(u32::from(frame.id)) {
                Some((kind, _)) => DecodeError::WrongLength {
                    kind,
                    id: frame.id,
                    expected: expected_len(kind) as u8,
                    got: usize::from(frame.len),
                },
                None => DecodeError::UnknownId {
                    id: u32::from(frame.id),
                },
            });
        }
        decode(u32::from(frame.id), frame.payload())
    }
}

const fn expected_len(kind: FrameKind) -> usize {
    match kind {
        FrameKind::Nmt => LEN_NMT,
        FrameKind::Emcy => LEN_EMCY,
        FrameKind::Status => LEN_STATUS,
        FrameKind::Command => LEN_COMMAND,
        FrameKind::Heartbeat => LEN_HEARTBEAT,
    }
}

/// The frame kind and node an 11-bit identifier announces, if it is one of ours.
fn kind_of(id: u32) -> Option<(FrameKind, Option<NodeId>)> {
    if id > 0x7FF {
        return None;
    }
    if id == u32::from(FC_NMT) {
        return Some((FrameKind::Nmt, None));
    }
    // id <= 0x7FF, so both fit in u8/u16.
    let node = NodeId::new((id & 0x7F) as u8)?; // node 0 of other codes is SYNC etc.: not ours
    let kind = match (id & 0x780) as u16 {
        FC_EMCY => FrameKind::Emcy,
        FC_STATUS => FrameKind::Status,
        FC_COMMAND => FrameKind::Command,
        FC_HEARTBEAT => FrameKind::Heartbeat,
        _ => return None,
    };
    Some((kind, Some(node)))
}

/// Decodes an 11-bit identifier and up to 8 data bytes. Total: never panics.
pub fn decode(id: u32, data: &[u8]) -> Result<Message, DecodeError> {
    let Some((kind, node)) = kind_of(id) else {
        return Err(DecodeError::UnknownId { id });
    };
    let id16 = id as u16; // kind_of checked id <= 0x7FF
    let want = expected_len(kind);
    if data.len() != want {
        return Err(DecodeError::WrongLength {
            kind,
            id: id16,
            expected: want as u8,
            got: data.len(),
        });
    }
    let reserved = |byte: u8, bits: u8| DecodeError::ReservedBits {
        kind,
        id: id16,
        byte,
        bits,
    };
    match (kind, node) {
        (FrameKind::Nmt, _) => {
            let command = NmtCommand::from_byte(data[0])
                .ok_or(DecodeError::UnknownNmtCommand { value: data[0] })?;
            let node = match data[1] {
                0 => None,
                n => Some(NodeId::new(n).ok_or(DecodeError::NodeOutOfRange { value: n })?),
            };
            Ok(Message::Nmt { command, node })
        }
        (FrameKind::Heartbeat, Some(node)) => {
            if data[0] & 0x80 != 0 {
                // the node-guarding toggle bit: heartbeats never set it
                return Err(reserved(0, 0x80));
            }
            let state = NmtState::from_byte(data[0]).ok_or(DecodeError::UnknownNmtState {
                id: id16,
                value: data[0],
            })?;
            Ok(Message::Heartbeat { node, state })
        }
        (FrameKind::Command, Some(node)) => {
            let mut duty = [Duty::OFF; MAX_CHANNELS];
            for (i, d) in duty.iter_mut().enumerate() {
                let v = data[1 + i];
                *d = Duty::new(v).ok_or(DecodeError::DutyOutOfRange {
                    kind,
                    id: id16,
                    channel: i as u8,
                    value: v,
                })?;
            }
            Ok(Message::Command(Command {
                node,
                seq: data[0],
                duty,
            }))
        }
        (FrameKind::Status, Some(node)) => {
            let channel = Channel::new(data[0]).ok_or(DecodeError::ChannelOutOfRange {
                kind,
                id: id16,
                value: data[0],
            })?;
            let duty = Duty::new(data[2]).ok_or(DecodeError::DutyOutOfRange {
                kind,
                id: id16,
                channel: data[0],
                value: data[2],
            })?;
            let flags = data[7];
            let faults = Faults::from_bits(flags >> 1).ok_or(reserved(7, flags & 0xC0))?;
            Ok(Message::Status(Status {
                node,
                channel,
                seq_seen: data[1],
                duty,
                current_ma: u16::from_le_bytes([data[3], data[4]]),
                temperature_dc: i16::from_le_bytes([data[5], data[6]]),
                activated: flags & 1 != 0,
                faults,
            }))
        }
        (FrameKind::Emcy, Some(node)) => {
            let raw = u16::from_le_bytes([data[0], data[1]]);
            let code = EmcyCode::from_u16(raw).ok_or(DecodeError::UnknownEmcyCode {
                id: id16,
                value: raw,
            })?;
            let register = ErrorRegister::from_bits(data[2])
                .ok_or(reserved(2, data[2] & !ErrorRegister::DEFINED))?;
            let channel = match data[3] {
                0xFF => None,
                c => Some(Channel::new(c).ok_or(DecodeError::ChannelOutOfRange {
                    kind,
                    id: id16,
                    value: c,
                })?),
            };
            if let Some((i, &b)) = data[4..].iter().enumerate().find(|(_, b)| **b != 0) {
                return Err(reserved(4 + i as u8, b));
            }
            Ok(Message::Emcy(Emcy {
                node,
                code,
                register,
                channel,
            }))
        }
        // kind_of gives a node for every kind but NMT.
        (_, None) => Err(DecodeError::UnknownId { id }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn n(id: u8) -> NodeId {
        NodeId::new(id).unwrap()
    }

    #[test]
    fn every_message_kind_round_trips() {
        let msgs = [
            Message::Nmt {
                command: NmtCommand::Start,
                node: None,
            },
            Message::Nmt {
                command: NmtCommand::ResetNode,
                node: Some(n(3)),
            },
            Message::Heartbeat {
                node: n(127),
                state: NmtState::Operational,
            },
            Message::Command(Command {
                node: n(1),
                seq: 255,
                duty: [Duty::FULL, Duty::OFF, Duty::saturating(50), Duty::OFF],
            }),
            Message::Status(Status {
                node: n(2),
                channel: Channel::new(3).unwrap(),
                seq_seen: 9,
                duty: Duty::saturating(100),
                current_ma: 1234,
                temperature_dc: -55,
                activated: true,
                faults: Faults::OPEN_CIRCUIT.union(Faults::COMMAND_TIMEOUT),
            }),
            Message::Emcy(Emcy {
                node: n(5),
                code: EmcyCode::CommandTimeout,
                register: ErrorRegister::from_faults(Faults::COMMAND_TIMEOUT),
                channel: None,
            }),
        ];
        for m in msgs {
            let f = m.encode();
            assert_eq!(Message::decode(&f), Ok(m), "{f:?}");
        }
    }

    #[test]
    fn decode_is_total_on_every_id_and_length() {
        // Every 11-bit id with every length 0..=8 and a few payload patterns: no panic.
        for id in 0..=0x7FFu16 {
            for len in 0..=8u8 {
                for fill in [0x00u8, 0x7F, 0xFF] {
                    let f = Frame {
                        id,
                        len,
                        data: [fill; 8],
                    };
                    let _ = Message::decode(&f);
                }
            }
        }
        let over = Frame {
            id: 0x181,
            len: 15,
            data: [0; 8],
        };
        assert_eq!(
            Message::decode(&over).map_err(|e| e.kind()),
            Err("wrong_length")
        );
    }
}
