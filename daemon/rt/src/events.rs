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
    /// The states the limbs' feedback actually went through on the way.
    pub passage: Passage,
}

/// How the limbs' feedback got from `from` to `to` within one commanded transition. Limbs that
/// switch far apart (one activates while another is still relaxing) take the robot through a third
/// state: what it moved is then the sum of two arcs, not the commanded one's reward.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Passage {
    /// When the feedback first left `from` (the first limb switched); 0 if it never did before
    /// matching (a transition from a state to itself, or feedback that jumped in one tick).
    pub switched_ns: u64,
    /// The other state the feedback held longest, and for how long (0: none).
    pub via: u16,
    pub via_ns: u64,
    /// When the feedback entered `via`.
    pub via_since_ns: u64,
    /// The last valid pose captured while the feedback held `via`, at least the settle time
    /// after it entered (None: it was not held that long, or vision had nothing then). With it
    /// the two real arcs, from -> via and via -> to, each have their own poses.
    pub via_pose: Option<Pose>,
}

impl Observation {
    /// From the first limb's switch to the last one's (0 when they switched in one tick): limbs
    /// further apart than a camera's coincidence window are two arcs to it.
    pub fn switch_spread_ns(&self) -> u64 {
        if self.passage.switched_ns == 0 {
            0
        } else {
            self.matched_ns.saturating_sub(self.passage.switched_ns)
        }
    }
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
// By value, not boxed: the ring is preallocated, and the loop never allocates.
#[allow(clippy::large_enum_variant)]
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
