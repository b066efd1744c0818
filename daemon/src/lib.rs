//! softgait daemon library (being written).

pub mod cli_control;
pub mod config;
pub mod control;
pub mod drift;
pub mod io;
pub mod journal;
pub mod learning;
pub mod notify;
pub mod pose;
pub mod rt;
pub mod supervisor;
