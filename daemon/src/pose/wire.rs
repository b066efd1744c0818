//! The pose on the wire: the iceoryx2 type [`WirePose`] (the contract with Python), its
//! conversion to the loop's [`Pose`], and the service's settings.

use iceoryx2::prelude::*;

/// The publish-subscribe (and event) service the vision process publishes on by default.
pub const DEFAULT_SERVICE: &str = "softgait/pose";

/// The iceoryx2 type name of [`Pose`]; bump the version whenever the layout changes so that an
/// old publisher and a new subscriber refuse to connect instead of misreading each other.
pub const POSE_TYPE_NAME: &str = "softgait::PoseV1";

/// The pose as the loop sees it and its [`flags`] bits, from the real-time core; the wire type
/// [`WirePose`] converts to and from it field by field.
pub use softgait_rt::hardware::{Pose, flags};

/// One planar pose of the robot on the table, as seen by one camera frame.
///
/// Units: x and y in the table's length unit, the same unit as the reward table's dx, dy
/// (the camera's calibration decides it); theta in radians, counter-clockwise, in (-pi, pi].
/// Times are CLOCK_MONOTONIC nanoseconds (Python's `time.monotonic_ns()`), one clock for the
/// whole system, so ages and latencies are plain differences.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("softgait::PoseV1")]
pub struct WirePose {
    /// When the frame was captured (CLOCK_MONOTONIC ns).
    pub capture_ns: u64,
    /// When the publisher sent the sample (CLOCK_MONOTONIC ns); publish - capture is the
    /// vision pipeline's own latency, receive - publish the transport's.
    pub publish_ns: u64,
    /// Per-publisher frame counter, +1 per published frame; a gap means frames were lost, a
    /// decrease means the publisher restarted.
    pub sequence: u64,
    /// Position on the table.
    pub x: f64,
    /// Position on the table.
    pub y: f64,
    /// Heading in radians.
    pub theta: f64,
    /// Confidence in [0, 1]; 0 when the robot was not found.
    pub quality: f32,
    /// [`flags`] bits.
    pub flags: u32,
    /// Which camera or tracker produced the pose (a user-chosen number).
    pub source_id: u32,
    /// Zero; keeps the size a multiple of 8 with no implicit padding.
    pub reserved: u32,
}

impl From<WirePose> for Pose {
    fn from(w: WirePose) -> Pose {
        let WirePose {
            capture_ns,
            publish_ns,
            sequence,
            x,
            y,
            theta,
            quality,
            flags,
            source_id,
            reserved,
        } = w;
        Pose {
            capture_ns,
            publish_ns,
            sequence,
            x,
            y,
            theta,
            quality,
            flags,
            source_id,
            reserved,
        }
    }
}

impl From<Pose> for WirePose {
    fn from(p: Pose) -> WirePose {
        let Pose {
            capture_ns,
            publish_ns,
            sequence,
            x,
            y,
            theta,
            quality,
            flags,
            source_id,
            reserved,
        } = p;
        WirePose {
            capture_ns,
            publish_ns,
            sequence,
            x,
            y,
            theta,
            quality,
            flags,
            source_id,
            reserved,
        }
    }
}

/// Byte offsets and sizes of [`WirePose`], for the cross-language layout test.
pub fn pose_layout() -> [(&'static str, usize, usize); 10] {
    use core::mem::{offset_of, size_of};
    [
        (
            "capture_ns",
            offset_of!(WirePose, capture_ns),
            size_of::<u64>(),
        ),
        (
            "publish_ns",
            offset_of!(WirePose, publish_ns),
            size_of::<u64>(),
        ),
        ("sequence", offset_of!(WirePose, sequence), size_of::<u64>()),
        ("x", offset_of!(WirePose, x), size_of::<f64>()),
        ("y", offset_of!(WirePose, y), size_of::<f64>()),
        ("theta", offset_of!(WirePose, theta), size_of::<f64>()),
        ("quality", offset_of!(WirePose, quality), size_of::<f32>()),
        ("flags", offset_of!(WirePose, flags), size_of::<u32>()),
        (
            "source_id",
            offset_of!(WirePose, source_id),
            size_of::<u32>(),
        ),
        ("reserved", offset_of!(WirePose, reserved), size_of::<u32>()),
    ]
}

/// The service's settings; Python uses the same numbers (`softgait_vision.pose.SERVICE_SETTINGS`).
/// iceoryx2's defaults (2 publishers, a buffer of 2) are too small: a restarted camera needs a
/// second publisher slot until the dead one is cleaned up, and a 16-sample buffer rides out a
/// daemon tick of up to 16 camera frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceSettings {
    /// Samples a subscriber can hold before the oldest is overwritten.
    pub subscriber_max_buffer_size: usize,
    /// Samples a late subscriber receives on connecting.
    pub history_size: usize,
    /// Publishers at once (a camera, a restarted camera, a second camera).
    pub max_publishers: usize,
    /// Subscribers at once (the daemon, `softgait-vision echo`, tests).
    pub max_subscribers: usize,
    /// Nodes on the service.
    pub max_nodes: usize,
    /// Notifiers on the event service (one per publisher).
    pub max_notifiers: usize,
    /// Listeners on the event service (one per subscriber).
    pub max_listeners: usize,
}

impl ServiceSettings {
    /// The settings both sides use.
    pub const DEFAULT: Self = Self {
        subscriber_max_buffer_size: 16,
        history_size: 1,
        max_publishers: 4,
        max_subscribers: 8,
        max_nodes: 16,
        max_notifiers: 4,
        max_listeners: 8,
    };
}
