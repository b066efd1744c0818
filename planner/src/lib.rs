//! The paper's four steps (Vikas, Grover, Trimmer: "Model-free control framework for multi-limb
//! soft robots") as a pure library: no threads, no clocks, no I/O but parsing and rendering.
//!
//! - [`model`]: limbs, behaviours, states (digit strings, limb 1 leftmost), stuck limbs.
//! - [`graph`]: the allowed transitions (petgraph), removing states and arcs, pruning.
//! - [`rewards`]: each transition's reward [dx, dy, dtheta] with its statistics, CSV in and out.
//! - [`gait`]: circulation -> closed walk (Eulerian circuit), simple-cycle decomposition, transit.

pub mod gait;
pub mod graph;
pub mod model;
pub mod rewards;

pub use gait::{Circulation, CycleCount, Gait, GaitError, transit_path};
pub use graph::{Graph, GraphError, Transition};
pub use model::{MAX_STATES, Model, ModelError, State, StuckLimb};
pub use rewards::{ArcStats, Component, CsvError, Reward, Rewards, RewardsError, TransitionTimes};
