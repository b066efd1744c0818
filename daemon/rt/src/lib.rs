//! softgaitd's real-time core: everything the loop thread runs, and nothing else.
//!
//! After construction the loop calls only code that takes no locks, allocates nothing and
//! blocks only in `clock_nanosleep` (RTIC's discipline, applied to a Linux thread). This crate
//! depends on no serde, config, iceoryx2 or tracing: the daemon turns its config into
//! [`executor::ExecParams`] and [`run::RtSettings`], its iceoryx2 pose into [`hardware::Pose`],
//! and serialises the statistics for its status.
//!
//! | module | what |
//! |---|---|
//! | [`hardware`] | `Hardware`, `PoseSource`, `Commands`, `Feedback`, fault causes, `Pose` |
//! | [`program`] | `GaitProgram`: a gait ready for the loop, built off it |
//! | [`events`] | `LoopEvent` and what it carries, `EventSink` |
//! | [`executor`] | the gait state machine, `tick` |
//! | [`ring`], [`slot`] | the wait-free event ring and gait slot between the loop and the supervisor |
//! | [`latest`] | `PoseCell`: the latest accepted pose, a seqlock the supervisor reads |
//! | [`clock`] | `monotonic_ns`, `sleep_until_ns`, `period_ns` |
//! | [`run`] | `RtSettings`, `Ticker`, `LatencyHistogram`, `LiveHistogram`, `LoopStats`, `run_loop`, `bench_loop` |
//! | `sim` | `SimRobot` (feature `sim`, a test double) |

pub mod clock;
pub mod events;
pub mod executor;
pub mod hardware;
pub mod latest;
pub mod program;
pub mod ring;
pub mod run;
#[cfg(any(test, feature = "sim"))]
pub mod sim;
pub mod slot;
mod sync;

/// The most limbs the executor drives (the width of its per-limb arrays).
pub const MAX_LIMBS: usize = 8;
