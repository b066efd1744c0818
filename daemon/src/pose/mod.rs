//! Robot poses from the vision process, over iceoryx2 shared memory.
//!
//! The vision process (`softgait-vision`, Python) measures the robot's planar pose on the table
//! and publishes one [`Pose`] per camera frame on a publish-subscribe service (default
//! [`DEFAULT_SERVICE`]), then notifies an event service of the same name so a sleeping subscriber
//! can wake. The daemon's real-time loop calls [`PoseSubscriber::drain`] once per tick: it takes
//! every pending sample without blocking or allocating, validates it (NaN, out-of-order, stale,
//! teleporting) and hands each one to a callback. iceoryx2 does not report a publisher that died,
//! so [`PoseMonitor::check_publishers`] (on a normal-priority thread: it lists files) finds dead
//! nodes on the service and removes their stale resources; a restarted publisher then reconnects
//! by itself.
//!
//! The layout of [`Pose`] is the contract with Python (`vision-bridge/src/softgait_vision/pose.py`
//! mirrors it as a `ctypes.Structure`); iceoryx2 refuses to connect the two sides when the type
//! name, size or alignment differ, and the cross-language tests check every field offset.
//! The service settings ([`ServiceSettings::DEFAULT`]) are the other half of the contract:
//! whoever creates the service first fixes them, and an opener asking for more fails.
//!
//! | file | thread | what |
//! |---|---|---|
//! | `wire.rs` | both | `WirePose` (iceoryx2, `#[repr(C)]`), its layout, `ServiceSettings` |
//! | `service.rs` | start-up | `PoseServiceConfig`, `PoseError`, opening the node and services |
//! | `subscriber.rs` | real-time | `PoseSubscriber`: drain and validate, no allocation |
//! | `monitor.rs` | main | `PoseMonitor`: publisher nodes alive or dead, cleaned |
//! | `publisher.rs` | tests | `PosePublisher` (feature `test-kit`) |

mod monitor;
#[cfg(any(test, feature = "test-kit"))]
mod publisher;
mod service;
mod subscriber;
mod wire;

pub use monitor::PoseMonitor;
#[cfg(any(test, feature = "test-kit"))]
pub use publisher::PosePublisher;
pub use service::{PoseError, PoseServiceConfig};
pub use service::{PublisherHealth, PublisherNode};
pub use subscriber::{
    DrainSummary, MAX_ABS_POSITION, PoseRejection, PoseStats, PoseSubscriber, PoseValidation,
};
pub use wire::{
    DEFAULT_SERVICE, POSE_TYPE_NAME, Pose, ServiceSettings, WirePose, flags, pose_layout,
};

/// The clock of [`Pose::capture_ns`]: softgait's one clock (softgait-rt's `clock`).
pub use softgait_rt::clock::monotonic_ns as monotonic_now_ns;

#[cfg(test)]
mod tests;
