//! The softgait daemon library: what `softgaitd` and `softgait` are built from. The real-time core
//! is the `softgait-rt` crate (`daemon/rt/`); this crate holds the io beside the loop (`io`,
//! `pose`), the supervisor side (`supervisor`, `learning`, `drift`, `journal`), the service side
//! (`service`: control socket, sd_notify, watchers, threads) and the command line's pieces.

pub mod cli_control;
pub mod config;
pub mod drift;
pub mod io;
pub mod journal;
pub mod learning;
pub mod map;
pub mod pose;
pub mod protocol;
pub mod rt;
pub mod service;
pub mod supervisor;

// `crate::control` and `crate::notify` as before the folders: the task-protocol rewrite
// names them so.
pub use service::{control, notify};
