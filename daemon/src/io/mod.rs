//! The daemon's real hardware and pose side of the loop: the SMA driver boards over driver-can's
//! SocketCAN `Bus` (an implementation of [`Hardware`]) and the iceoryx2 pose subscriber (an
//! implementation of [`PoseSource`]), together as [`RobotIo`], the `IO` of `softgait_rt::run::run_loop`.
//!
//! Everything is built before the loop starts; `read`, `write` and `latest_pose` do not allocate
//! or block (driver-can's drain/send and the subscriber's drain are allocation-free). What the
//! rest of the process wants to see (bus and vision counters) is published in [`IoStats`], plain
//! relaxed atomics; their JSON (`status`) is apart from the loop's read and write.
//!
//! | file | thread | what |
//! |---|---|---|
//! | `can.rs` | real-time | `CanHardware`: the boards over driver-can's bus (`BusHealth`, limb feedback, NMT) |
//! | `vision.rs` | real-time | `VisionSource`: the pose subscriber's freshest pose, counters published |
//! | `stats.rs` | both | `IoStats`, `BusState`: atomics written by the loop |

pub mod can;
pub mod stats;
pub mod vision;

pub use can::{BusHealth, CanError, CanHardware};
pub use stats::{BusState, IoStats};
pub use vision::VisionSource;

use softgait_rt::hardware::{Commands, Feedback, Hardware, Pose, PoseSource};

/// The loop's `IO`: the boards and the camera.
pub struct RobotIo {
    pub can: CanHardware,
    pub vision: VisionSource,
}

impl Hardware for RobotIo {
    #[inline]
    fn read(&mut self, now_ns: u64) -> Feedback {
        self.can.read(now_ns)
    }
    #[inline]
    fn write(&mut self, now_ns: u64, commands: &Commands) {
        self.can.write(now_ns, commands)
    }
}

impl PoseSource for RobotIo {
    #[inline]
    fn latest_pose(&mut self, now_ns: u64) -> Option<Pose> {
        self.vision.latest_pose(now_ns)
    }
}
