//! softgait daemon library (being written).

pub mod config;
pub mod executor;
pub mod learning;
pub mod pose;
pub mod ring;
pub mod rt;
pub mod slot;
