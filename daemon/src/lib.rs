//! softgait daemon library (being written).

pub mod cli_control;
pub mod config;
pub mod control;
pub mod drift;
pub mod executor;
pub mod io;
pub mod journal;
pub mod learning;
pub mod map;
pub mod notify;
pub mod pose;
pub mod protocol;
pub mod ring;
pub mod rt;
pub mod slot;
pub mod supervisor;
