//! What the loop drives and reads: the [`Hardware`] interface (ros2_control's hardware
//! component), the [`PoseSource`], one tick's [`Commands`] and [`Feedback`], and the robot's
//! [`Pose`] as the loop sees it (the iceoryx2 wire type converts to it in the daemon's io).

use crate::MAX_LIMBS;

/// Bits of [`Pose::flags`] (the same bits as the wire type's).
pub mod flags {
    /// The robot was found in this frame; x, y, theta are meaningful. A camera that sees the
    /// table but not the robot still publishes (with this bit clear) so that "camera alive,
    /// robot lost" differs from "camera dead".
    pub const VALID: u32 = 1 << 0;
    /// The pose comes from a simulator (`softgait-vision sim`), not a real camera.
    pub const SIMULATED: u32 = 1 << 1;
}

/// One planar pose of the robot on the table, as seen by one camera frame.
///
/// Units: x and y in the table's length unit, the same unit as the reward table's dx, dy
/// (the camera's calibration decides it); theta in radians, counter-clockwise, in (-pi, pi].
/// Times are CLOCK_MONOTONIC nanoseconds (Python's `time.monotonic_ns()`), one clock for the
/// whole system, so ages and latencies are plain differences.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose {
    /// When the frame was captured (CLOCK_MONOTONIC ns).
    pub capture_ns: u64,
    /// When the publisher sent the sample (CLOCK_MONOTONIC ns).
    pub publish_ns: u64,
    /// Per-publisher frame counter, +1 per published frame.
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
    /// Zero.
    pub reserved: u32,
}

impl Pose {
    /// Whether [`flags::VALID`] is set.
    pub fn is_valid(&self) -> bool {
        self.flags & flags::VALID != 0
    }

    /// theta in degrees, the unit of the reward table's dtheta.
    pub fn theta_degrees(&self) -> f64 {
        self.theta.to_degrees()
    }
}

/// What one limb's SMA channel is told.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Drive {
    /// Duty 0: the coil cools and the limb relaxes.
    #[default]
    Cool,
    /// Activate duty: heating towards activation.
    Heat,
    /// Hold duty: keeps an activated limb activated with less heat.
    Hold,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LimbCommand {
    pub drive: Drive,
    /// Percent, 0..=100.
    pub duty: u8,
}

/// The commands of one tick, limb 1 first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Commands {
    pub limbs: [LimbCommand; MAX_LIMBS],
    pub count: usize,
}

impl Commands {
    pub fn all_cool(count: usize) -> Commands {
        Commands {
            limbs: [LimbCommand::default(); MAX_LIMBS],
            count: count.min(MAX_LIMBS),
        }
    }

    pub fn as_slice(&self) -> &[LimbCommand] {
        &self.limbs[..self.count]
    }

    /// Whether every channel is at zero duty (the safe state).
    pub fn is_safe(&self) -> bool {
        self.as_slice().iter().all(|c| c.duty == 0)
    }
}

/// What the hardware reports on one tick, as bit masks in state layout: limb k (1-based) of m is
/// bit m - k, so `activated` reads like a state (limb 1 leftmost).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Feedback {
    /// Limbs whose activation feedback says activated.
    pub activated: u32,
    /// Limbs whose feedback is current (a status frame was received recently).
    pub known: u32,
    /// Limbs with a hardware fault: EMCY, a silent board, an open or shorted coil.
    pub faulted: u32,
    /// Limbs whose board has not reported them for a while (well before `known` lapses): their
    /// activation feedback cannot be trusted, so heating them past the limit is the link's
    /// fault, not the limb's; their cause bits say why (board silent, no status).
    pub quiet: u32,
    /// Why each faulted limb is (index limb - 1): [`cause`] bits, so the operator reads "open
    /// circuit" rather than "hardware fault".
    pub causes: [u8; MAX_LIMBS],
}

/// Why the hardware faults a limb: bits of [`Feedback::causes`] and [`FaultEvent::causes`].
pub mod cause {
    pub const OPEN_CIRCUIT: u8 = 1 << 0;
    pub const OVERCURRENT: u8 = 1 << 1;
    pub const OVERTEMPERATURE: u8 = 1 << 2;
    pub const ON_TIME_LIMIT: u8 = 1 << 3;
    /// The limb's board stopped sending (heartbeat and status).
    pub const BOARD_SILENT: u8 = 1 << 4;
    /// The CAN controller is bus-off: no board can be heard or commanded.
    pub const BUS_OFF: u8 = 1 << 5;
    /// The board heartbeats but sends no status for the limb (not operational: rebooted, or
    /// not started).
    pub const NO_STATUS: u8 = 1 << 6;
    /// The CAN interface is gone or down (`ip link`, an unplugged USB adapter).
    pub const BUS_DOWN: u8 = 1 << 7;

    pub const NAMES: [(u8, &str); 8] = [
        (OPEN_CIRCUIT, "open circuit"),
        (OVERCURRENT, "overcurrent"),
        (OVERTEMPERATURE, "overtemperature"),
        (ON_TIME_LIMIT, "on-time limit"),
        (BOARD_SILENT, "board silent"),
        (BUS_OFF, "CAN bus-off"),
        (NO_STATUS, "no status from its board"),
        (BUS_DOWN, "CAN interface down"),
    ];

    /// "open circuit, overtemperature"; "unknown" when no bit is set.
    pub fn describe(bits: u8) -> String {
        let names: Vec<&str> = NAMES
            .iter()
            .filter(|(b, _)| bits & b != 0)
            .map(|(_, n)| *n)
            .collect();
        if names.is_empty() {
            "unknown".into()
        } else {
            names.join(", ")
        }
    }
}

/// The hardware interface the loop drives (ros2_control's hardware component).
pub trait Hardware {
    /// Takes in everything received since the last tick.
    fn read(&mut self, now_ns: u64) -> Feedback;
    /// Sends this tick's commands.
    fn write(&mut self, now_ns: u64, commands: &Commands);
}

/// Bit of limb `k` (1-based) among `limbs` in a state.
pub fn limb_bit(limbs: usize, k: usize) -> u32 {
    1 << (limbs - k)
}

/// Where the loop gets poses: the freshest valid sample received so far (drained each tick).
/// The daemon's implementation drains the iceoryx2 subscriber; it must not block or allocate.
pub trait PoseSource {
    fn latest_pose(&mut self, now_ns: u64) -> Option<Pose>;
}
