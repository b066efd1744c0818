//! The clock, from `softgait-clock` (its one home, shared with driver-can's bus).

pub use softgait_clock::{monotonic_ns, period_ns, sleep_until_ns};
