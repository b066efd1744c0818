//! softgait daemon library (being written).

pub mod cli_control;
pub mod config;
pub mod drift;
pub mod io;
pub mod journal;
pub mod learning;
pub mod pose;
pub mod rt;
pub mod service;
pub mod supervisor;

// `crate::control` and `crate::notify` as before the folders: the task-protocol rewrite
// names them so.
pub use service::{control, notify};
