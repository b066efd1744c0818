//! The io's counters: plain relaxed atomics that the loop's io writes and the rest of the
//! process reads (each value stands alone). Their status object is built by
//! `service::control::reply::io_status`.

use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64};

/// Counters of the bus and the pose subscriber, for the status (relaxed: each value stands alone).
#[derive(Debug, Default)]
pub struct IoStats {
    pub can_rx_frames: AtomicU64,
    pub can_tx_frames: AtomicU64,
    pub can_tx_dropped: AtomicU64,
    /// Dropped by the kernel before the loop read them (the socket's receive buffer was full).
    pub can_rx_dropped: AtomicU64,
    pub can_invalid_frames: AtomicU64,
    pub can_error_frames: AtomicU64,
    pub can_bus_off: AtomicBool,
    pub can_bus_offs: AtomicU64,
    /// The controller's [`BusState`] (as `u8`).
    pub can_state: AtomicU8,
    /// Entries into error-passive, and controller error frames of any kind.
    pub can_error_passives: AtomicU64,
    pub can_controller_errors: AtomicU64,
    pub can_downs: AtomicU64,
    /// Limbs (state layout) the hardware reports faulted right now.
    pub hw_faulted: AtomicU64,
    /// Limbs whose feedback is current.
    pub hw_known: AtomicU64,
    /// Limbs the feedback reports activated (state layout).
    pub hw_activated: AtomicU64,
    pub pose_received: AtomicU64,
    pub pose_accepted: AtomicU64,
    /// Rejected as NaN/infinite/bad quality.
    pub pose_malformed: AtomicU64,
    pub pose_not_detected: AtomicU64,
    /// Rejected as out of order (not after the previous capture) or from the future.
    pub pose_out_of_order: AtomicU64,
    pub pose_stale: AtomicU64,
    pub pose_teleports: AtomicU64,
    /// From a second publisher while the camera being taken is live.
    pub pose_other_source: AtomicU64,
    /// Teleport runs that became a new anchor (the robot carried, the camera moved).
    pub pose_reanchors: AtomicU64,
    pub pose_frames_lost: AtomicU64,
    /// Capture time of the newest accepted pose (0: none yet).
    pub pose_last_capture_ns: AtomicU64,
    /// Whether the loop had a fresh pose on its last tick.
    pub pose_fresh: AtomicBool,
    /// The newest accepted pose itself (the navigator reads where the robot stands).
    pub pose_latest: softgait_rt::latest::PoseCell,
    /// Publishers alive / dead on the pose service (from the process's monitor thread).
    pub pose_publishers_alive: AtomicU64,
    pub pose_publishers_dead: AtomicU64,
}

/// The CAN controller's error state, as its error frames tell it (ISO 11898: error-active,
/// warning at 96 errors, passive at 128, bus-off at 256 transmit errors).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum BusState {
    #[default]
    ErrorActive = 0,
    ErrorWarning = 1,
    /// Still sends and receives, but errors are piling up (wiring, termination, a bad node).
    ErrorPassive = 2,
    /// The controller left the bus: nothing goes out or comes in until it restarts.
    BusOff = 3,
}

impl BusState {
    pub fn from_u8(v: u8) -> BusState {
        match v {
            1 => BusState::ErrorWarning,
            2 => BusState::ErrorPassive,
            3 => BusState::BusOff,
            _ => BusState::ErrorActive,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            BusState::ErrorActive => "error-active",
            BusState::ErrorWarning => "error-warning",
            BusState::ErrorPassive => "error-passive",
            BusState::BusOff => "bus-off",
        }
    }
}
