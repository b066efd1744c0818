//! softgait driver-can (being written).
