//! softgait daemon library (being written).

pub mod pose;
