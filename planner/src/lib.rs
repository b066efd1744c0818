//! softgait planner (being written).
