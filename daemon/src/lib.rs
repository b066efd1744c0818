//! softgait daemon library (being written).
