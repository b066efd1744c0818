//! A simulator of SMA limbs and a camera, for tests and benchmarks with a simulated clock (the
//! real-process simulator of the boards is driver-can's `sma-sim`). A test double: built only
//! with the `sim` feature, never into the daemon.
use crate::MAX_LIMBS;
use crate::hardware::{Commands, Feedback, Hardware, Pose, PoseSource, cause, flags, limb_bit};

/// Limbs that heat at full duty to activation in `heat_ns`, hold at the hold duty, relax in
/// `cool_ns` at zero duty; and a body that moves by the arc's true reward (robot frame) when
/// the limbs reach the commanded state, seen by a camera every `frame_ns`.
pub struct SimRobot {
    pub limbs: usize,
    pub heat_ns: u64,
    pub cool_ns: u64,
    pub hold_duty: u8,
    /// Activation level 0..=1 per limb.
    level: [f64; MAX_LIMBS],
    activated: u32,
    /// The commanded state (duty > 0) and the last state the body reached.
    commanded: u32,
    settled: u32,
    last_ns: u64,
    /// Limbs whose coil is open: they never heat.
    pub open_coil: u32,
    /// Limbs reported faulted by the (simulated) board, as an open circuit.
    pub faulted: u32,
    /// True reward of each arc, indexed [from * n + to]: [dx, dy, dtheta degrees].
    pub rewards: Vec<[f64; 3]>,
    /// World pose: x, y, heading (radians).
    pub world: [f64; 3],
    pub frame_ns: u64,
    last_frame_ns: u64,
    sequence: u64,
    /// Latest camera frame.
    pub camera: Option<Pose>,
    /// Limbs whose board is quiet (reported as board silent).
    pub quiet: u32,
    /// Commands last written.
    pub last_commands: Commands,
    /// How often the commanded duty of any limb changed.
    pub writes: u64,
}

impl SimRobot {
    pub fn new(limbs: usize, rewards: Vec<[f64; 3]>) -> SimRobot {
        SimRobot {
            limbs,
            heat_ns: 1_000_000_000,
            cool_ns: 2_000_000_000,
            hold_duty: 30,
            level: [0.0; MAX_LIMBS],
            activated: 0,
            commanded: 0,
            settled: 0,
            last_ns: 0,
            open_coil: 0,
            faulted: 0,
            rewards,
            world: [0.0; 3],
            frame_ns: 33_000_000,
            last_frame_ns: 0,
            sequence: 0,
            camera: None,
            quiet: 0,
            last_commands: Commands::all_cool(limbs),
            writes: 0,
        }
    }

    pub fn activated(&self) -> u32 {
        self.activated
    }

    fn advance(&mut self, now_ns: u64) {
        let dt = now_ns.saturating_sub(self.last_ns) as f64;
        self.last_ns = now_ns;
        let m = self.limbs;
        for k in 1..=m {
            let bit = limb_bit(m, k);
            let duty = self.last_commands.limbs[k - 1].duty;
            let l = &mut self.level[k - 1];
            if duty == 0 {
                *l = (*l - dt / self.cool_ns as f64).max(0.0);
            } else if duty > self.hold_duty && self.open_coil & bit == 0 {
                *l = (*l + dt / self.heat_ns as f64 * f64::from(duty) / 100.0).min(1.0);
            }
            if *l >= 1.0 {
                self.activated |= bit;
            } else if *l <= 0.0 {
                self.activated &= !bit;
            }
        }
        if self.activated == self.commanded && self.commanded != self.settled {
            let n = 1usize << m;
            let r = self.rewards[self.settled as usize * n + self.commanded as usize];
            let (s, c) = self.world[2].sin_cos();
            self.world[0] += c * r[0] - s * r[1];
            self.world[1] += s * r[0] + c * r[1];
            self.world[2] += r[2].to_radians();
            self.settled = self.commanded;
        }
        if now_ns >= self.last_frame_ns + self.frame_ns {
            self.last_frame_ns = now_ns;
            self.sequence += 1;
            self.camera = Some(Pose {
                capture_ns: now_ns,
                publish_ns: now_ns,
                sequence: self.sequence,
                x: self.world[0],
                y: self.world[1],
                theta: self.world[2],
                quality: 1.0,
                flags: flags::VALID | flags::SIMULATED,
                source_id: 0,
                reserved: 0,
            });
        }
    }
}

impl PoseSource for SimRobot {
    fn latest_pose(&mut self, _now_ns: u64) -> Option<Pose> {
        self.camera
    }
}

impl Hardware for SimRobot {
    fn read(&mut self, now_ns: u64) -> Feedback {
        self.advance(now_ns);
        let all = ((1u64 << self.limbs) - 1) as u32;
        let mut causes = [0; MAX_LIMBS];
        for (k, c) in causes.iter_mut().enumerate().take(self.limbs) {
            if self.faulted & limb_bit(self.limbs, k + 1) != 0 {
                *c = cause::OPEN_CIRCUIT;
            }
            if self.quiet & limb_bit(self.limbs, k + 1) != 0 {
                *c |= cause::BOARD_SILENT;
            }
        }
        Feedback {
            activated: self.activated,
            known: all,
            faulted: self.faulted,
            quiet: self.quiet,
            causes,
        }
    }

    fn write(&mut self, _now_ns: u64, commands: &Commands) {
        if commands.as_slice() != self.last_commands.as_slice() {
            self.writes += 1;
        }
        self.last_commands = *commands;
        let m = self.limbs;
        self.commanded = 0;
        for k in 1..=m {
            if commands.limbs[k - 1].duty > 0 {
                self.commanded |= limb_bit(m, k);
            }
        }
    }
}
