//! softgait daemon library (being written).

pub mod config;
pub mod pose;
pub mod rt;
