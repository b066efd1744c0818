//! The paper's four steps (Vikas, Grover, Trimmer: "Model-free control framework for multi-limb
//! soft robots") as a pure library: no threads, no clocks, no I/O but parsing, rendering and the
//! bounded read of the text they parse.
//!
//! - [`model`]: limbs, behaviours, states (digit strings, limb 1 leftmost), stuck limbs.
//! - [`task`]: the task vocabulary: objective, bounds (`E`, `LO..HI`), l_max / t_max, one
//!   validation, text and (feature `serde`) table forms.
//! - [`graph`]: the allowed transitions (petgraph), removing states and arcs, pruning.
//! - [`rewards`]: each transition's reward [dx, dy, dtheta] with its statistics; [`rewards::csv`],
//!   the one codec of the project's reward tables (the learner's columns included).
//! - [`cycles`]: Johnson's enumeration of simple cycles, with optional length bounds.
//! - [`optimize`]: [`plan`]: the exact search over closed walks, the gait ILP (cycle and
//!   arc-flow formulations, connectivity branching) as its cross-check.
//! - [`gait`]: circulation -> closed walk (Eulerian circuit), simple-cycle decomposition, transit.
//! - [`motion`]: the exact SE(2) motion of a walk (every prefix and period), against J(L).
//! - [`route`]: routes to a goal on a table with obstacles, over gait periods (A*).
//! - [`render`]: DOT and SVG of the graph with a gait, gait strips.
//! - [`text`]: the bounded read of a table or config file (at most a limit, UTF-8).

pub mod cycles;
pub mod gait;
pub mod graph;
pub mod model;
pub mod motion;
pub mod optimize;
pub mod render;
pub mod rewards;
pub mod route;
pub mod task;
pub mod text;

pub use cycles::{CycleBounds, CycleError, count_cycles, simple_cycles};
pub use gait::{Circulation, CycleCount, Gait, GaitError, transit_path};
pub use graph::{Graph, GraphError, Transition};
pub use model::{MAX_STATES, Model, ModelError, State, StuckLimb};
pub use optimize::{
    Backend, Formulation, Plan, PlanError, PlanRequest, PlanStats, TimeBudget, plan,
};
#[cfg(feature = "csv")]
pub use rewards::csv::CsvError;
pub use rewards::{
    ArcStats, Component, MAX_DISPLACEMENT, MAX_ROTATION_DEG, Reward, Rewards, RewardsError,
    TransitionTimes,
};
pub use task::{
    Bound, BoundError, Bounds, MAX_L_MAX, MAX_T_MAX_S, Objective, ObjectiveError, Task, TaskError,
    TaskField, TaskProblem,
};
