//! softgaitd's configuration: one TOML file.
//!
//! Parsing is done by serde (unknown keys are errors), then every value is checked for meaning
//! (limb wiring, duties, bounds, the task). Every error names the key and the line:column where it
//! is, found through toml's spans. Arrays of tables are named with 1-based indices, so the second
//! `[[limb]]` is `limb[2]`, matching the robot's limb numbering (limb 1 is the leftmost digit).
//!
//! Relative paths (`learning.prior`, `pose.iceoryx2_config`, `state.dir`, `control.socket`) are
//! resolved against the directory of the config file, so a config and its data can move together.
//!
//! The parts: `schema` (the types serde reads, their defaults), `error`, `parse` (reading and
//! parsing, with `span` finding keys and lines in the document), `validate` (the checks of
//! meaning, one function per section), `state` (state strings).

use std::path::Path;

mod error;
mod parse;
mod schema;
mod span;
mod state;
mod validate;

pub use error::ConfigError;
pub use schema::{
    ArcTime, Bus, Config, Control, Drift, Learning, Limb, Pose, Rt, Sma, State, Timing, Transition,
};
pub use state::{parse_state, state_string};

/// Most limbs a config may have: states are bit patterns and the planner's arc-flow ILP has
/// n(n-1) arcs for n = 2^m states, so 8 limbs (256 states, 65,280 arcs) is already far past what
/// can be re-planned online.
pub const MAX_LIMBS: usize = 8;
/// Highest SMA channel index on a board: driver-can's protocol gives a board four channels
/// (one duty byte each in the command frame).
pub const MAX_CHANNEL: u8 = (driver_can::MAX_CHANNELS - 1) as u8;
/// Most transitions per gait period a task may ask for (`task.l_max`): the planner's own bound,
/// far beyond any useful gait and small enough that planning stays fast.
pub use planner::optimize::MAX_L_MAX;
/// Longest gait period a task may ask for (`task.t_max`), seconds: the planner's own bound.
pub use planner::optimize::MAX_T_MAX_S;
/// Largest config file read: a config is a few KiB, and `--check-config /dev/zero` must end.
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;
/// The widest bound a transition's reward may have, whatever the config says: |dx|, |dy| in the
/// pose's length units (the planner's own limit, so a learned table always plans), |dtheta| in
/// degrees (a sample's heading change is wrapped to (-180, 180]).
pub const MAX_STEP_LIMIT: [f64; 3] = [
    planner::rewards::MAX_DISPLACEMENT,
    planner::rewards::MAX_DISPLACEMENT,
    180.0,
];

/// Largest CSV the daemon or the command line reads: a complete table with statistics for
/// [`MAX_LIMBS`] limbs (65,280 arcs, each row well under 256 bytes) fits.
pub const MAX_CSV_BYTES: u64 = 16 << 20;
/// Longest control socket path in bytes: a Unix socket address holds 108 bytes including the
/// terminating NUL.
pub const MAX_SOCKET_PATH: usize = 107;

/// Reads a text file of at most `limit` bytes: a device or a huge file is refused after
/// reading `limit + 1` bytes, never read until memory runs out. The planner's one bounded
/// reader; a refusal is an `InvalidData` error holding its [`planner::text::ReadError`].
pub fn read_text_bounded(path: &Path, limit: u64) -> std::io::Result<String> {
    planner::text::read_file_bounded(path, limit).map_err(std::io::Error::from)
}

#[cfg(test)]
mod tests;
