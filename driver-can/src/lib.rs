//! softgait driver-can: the SMA driver-board protocol over SocketCAN.
//!
//! - [`protocol`]: typed messages <-> CAN frames (the spec is `PROTOCOL.md` and `sma.dbc`).
//! - `bus`: a non-blocking SocketCAN bus for a real-time loop (no allocation in drain/send).
//! - `sim`: simulated SMA driver boards, run by the `sma-sim` binary.

pub mod bus;
pub mod monitor;
pub mod protocol;
pub mod sim;

pub use protocol::{
    Channel, Command, DecodeError, Duty, Emcy, EmcyCode, ErrorRegister, Faults, Frame, FrameKind,
    MAX_CHANNELS, Message, NmtCommand, NmtState, NodeId, Status,
};
