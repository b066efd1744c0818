//! What the loop tells the supervisor through the ring: transitions, faults, adoptions.

use crate::MAX_LIMBS;
use crate::hardware::Pose;
use crate::ring::Producer;

/// One completed transition with the poses at its start and end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// The gait it belonged to.
    pub generation: u64,
    /// Its arc's index in the gait's walk, or None during a transit onto the walk.
    pub walk_pos: Option<u16>,
    /// The last arc of a period of the walk.
    pub period_end: bool,
    pub from: u16,
    pub to: u16,
    pub started_ns: u64,
    /// When the feedback matched the target.
    pub matched_ns: u64,
    pub ended_ns: u64,
    /// Freshest valid pose at the start, and the first captured after settling at the end;
    /// None where vision had nothing fresh (learning skips the observation).
    pub start: Option<Pose>,
    pub end: Option<Pose>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// Feedback did not match the target in time; `limbs` are the ones that did not.
    TransitionTimeout { from: u16, to: u16 },
    /// A limb was heated at the activate duty past the limit without activating.
    OnTimeLimit,
    /// The hardware reported a fault (EMCY, silent board).
    Hardware,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FaultEvent {
    pub t_ns: u64,
    pub kind: FaultKind,
    /// The limbs at fault, in state layout.
    pub limbs: u32,
    /// For a hardware fault, why each limb is faulted ([`cause`] bits, index limb - 1).
    pub causes: [u8; MAX_LIMBS],
}

/// What the loop tells the supervisor, through the observation ring.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LoopEvent {
    Transition(Observation),
    Fault(FaultEvent),
    /// A new gait is running, entered at `state` with a transit of `transit_len` transitions.
    Adopted {
        generation: u64,
        t_ns: u64,
        state: u16,
        transit_len: u16,
    },
    /// A new gait could not be entered from `state` (no allowed path); the old one goes on.
    Refused {
        generation: u64,
        t_ns: u64,
        state: u16,
    },
    /// The hardware stopped reporting a fault on `limbs` (the board recovered).
    HardwareRecovered {
        t_ns: u64,
        limbs: u32,
    },
}

/// Where the executor puts its events (the ring in the daemon).
pub trait EventSink {
    fn emit(&mut self, e: LoopEvent);
}

impl<const N: usize> EventSink for Producer<LoopEvent, N> {
    #[inline]
    fn emit(&mut self, e: LoopEvent) {
        // A full ring drops the event and counts it; the loop never waits.
        self.push(e);
    }
}
