//! The config's types as serde reads them (unknown keys are errors), their defaults, and what is
//! derived from them.

use super::MAX_STEP_LIMIT;
use serde::Deserialize;
use std::path::PathBuf;

/// The whole configuration, validated.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub bus: Bus,
    /// The limbs in order: limb 1 is the leftmost digit of a state.
    #[serde(rename = "limb")]
    pub limbs: Vec<Limb>,
    #[serde(default, rename = "loop")]
    pub rt: Rt,
    #[serde(default)]
    pub transition: Transition,
    #[serde(default)]
    pub sma: Sma,
    /// The planner's task vocabulary, read as a table (objective, eps_*, l_max, t_max).
    pub task: planner::Task,
    #[serde(default)]
    pub learning: Learning,
    #[serde(default)]
    pub drift: Drift,
    #[serde(default)]
    pub pose: Pose,
    #[serde(default)]
    pub state: State,
    #[serde(default)]
    pub control: Control,
}

/// The CAN side.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bus {
    /// SocketCAN interface, e.g. `can0` or `vcan0`.
    pub interface: String,
    /// The daemon's own node id, used for its heartbeat (0x700 + node).
    #[serde(default = "default_daemon_node")]
    pub daemon_node: u8,
    /// Period of the daemon's heartbeat; the boards stop their outputs when it goes missing.
    #[serde(default = "default_heartbeat_ms")]
    pub heartbeat_ms: u32,
    /// A board whose status has not been seen for this long is declared silent (a limb fault).
    #[serde(default = "default_board_timeout_ms")]
    pub board_timeout_ms: u32,
    /// A board's command frame is refreshed this often (and sent at once when a duty changes).
    #[serde(default = "default_command_ms")]
    pub command_ms: u32,
}

/// One limb: which SMA channel of which board drives it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limb {
    pub name: String,
    /// CANopen node id of the driver board, 1..=127.
    pub node: u8,
    /// Channel on that board, 0..=MAX_CHANNEL.
    pub channel: u8,
}

/// The real-time loop.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Rt {
    pub rate_hz: u32,
    /// SCHED_FIFO priority 1..=99; absent: normal scheduling.
    pub priority: Option<u8>,
    /// CPU to pin the loop to (the daemon's other threads then run on the others); absent: no
    /// pinning.
    pub cpu: Option<usize>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE) before the loop starts.
    pub lock_memory: bool,
    /// Hold /dev/cpu_dma_latency at 0 (no deep CPU idle states) while the daemon runs.
    pub no_deep_idle: bool,
}

/// How long transitions take, and when they have failed.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Transition {
    /// Where per-arc times for t_max come from: the default and overrides, or learned online.
    pub timing: Timing,
    /// Expected time of one transition, seconds (used for t_max and as the learned prior).
    pub default_s: f64,
    /// A transition not finished (feedback != target) after this long is a transition fault.
    pub timeout_s: f64,
    /// After the feedback matches, wait this long before taking the end pose (the body settles).
    pub settle_s: f64,
    /// Per-arc expected times that override `default_s`.
    #[serde(rename = "arc")]
    pub arcs: Vec<ArcTime>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Timing {
    /// `default_s` with the `[[transition.arc]]` overrides.
    Fixed,
    /// Start from the fixed times, then use the measured duration of each arc.
    Learned,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArcTime {
    pub from: String,
    pub to: String,
    pub time_s: f64,
}

/// SMA drive levels.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Sma {
    /// Duty (percent) while heating a limb towards activation.
    pub activate_duty: u8,
    /// Duty (percent) that keeps an activated limb activated.
    pub hold_duty: u8,
    /// Longest a limb may be heated continuously at the activate duty (it should activate well
    /// before): past it the daemon cools everything and calls the limb faulty. Holding at the
    /// hold duty is the sustainable steady state and is not limited here (gaits such as the
    /// paper's +x keep a limb activated for the whole period).
    pub max_heat_s: f64,
    /// The boards' hold ceiling (driver-can PROTOCOL.md): above this duty a channel's continuous
    /// on-time is limited to `board_on_time_limit_s`; at or below it only the thermal model's
    /// overtemperature guards it. Holding must stay at or below it.
    pub hold_ceiling_duty: u8,
    /// The boards' on-time limit above the hold ceiling; the daemon's own heat limit
    /// (`max_heat_s`) must be shorter, so that the daemon, not the board, decides.
    pub board_on_time_limit_s: f64,
}

/// Online learning of the rewards.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Learning {
    /// Forgetting factor lambda in (0, 1]: each old sample's weight is multiplied by it when a new
    /// one arrives, so the estimate follows a changing surface. 1 = plain average.
    pub forgetting: f64,
    /// Reject a sample further than this many standard deviations from the mean (per component)...
    pub outlier_sigma: f64,
    /// ...once the arc has at least this many samples.
    pub min_samples: u32,
    /// Floors on the standard deviation used for outlier rejection and drift: [dx, dy, dtheta]
    /// (length units of the pose, degrees). Keeps a perfectly repeatable arc from rejecting all.
    pub min_sigma: [f64; 3],
    /// With no prior rewards, explore first: a closed walk over every allowed arc this many times.
    pub explore_repetitions: u32,
    /// A reward CSV (`from,to,dx,dy,dtheta`) that seeds the estimates when no learned state exists.
    pub prior: Option<PathBuf>,
    /// The most one transition can move the robot: [|dx|, |dy|, |dtheta|] (length units of the
    /// pose, degrees). A sample beyond it is not learned, a table holding more is refused.
    /// Absent: pose.max_speed x (transition.timeout_s + transition.settle_s) for dx and dy, and
    /// 180 degrees (see [`Config::max_step`]).
    pub max_step: Option<[f64; 3]>,
    /// Limbs of one transition whose feedback switched further apart than this (first switch to
    /// last, ms) took the robot through a third state: its sample is the sum of two arcs, so it is
    /// not learned as the commanded one (counted as passed_through). If an arc does that
    /// min_samples times in a row, that is what commanding it does on this robot, and it is learned.
    /// With a synthetic camera, keep it below the camera's coincidence window.
    pub max_switch_spread_ms: u32,
    /// Risk-aware planning (planner::optimize::risk): each task bound holds in truth with
    /// probability Phi(risk_z) given the uncertainty of the learned means (0: plan on the means;
    /// 1.645: 95 %).
    pub risk_z: f64,
    /// ...and the objective is the mean less this many standard deviations of the arcs' means
    /// (0: the mean alone), preferring arcs the robot knows well.
    pub risk_kappa: f64,
    /// Deciding samples (planner::optimize::decide): when exploring ends, the task's gait is put
    /// against the best challenger the learned uncertainty allows at decide_z standard
    /// deviations; while it could beat the gait by more than decide_margin of |J| (and more than
    /// min_sigma), the arcs the two use differently are walked explore_repetitions more times.
    /// 0: plan right after exploring.
    pub decide_z: f64,
    /// ...the least gain worth walking for, as a fraction of the gait's |J|...
    pub decide_margin: f64,
    /// ...at most this many rounds of it after each exploration...
    pub decide_rounds: u32,
    /// ...and no arc sampled past this many samples by it.
    pub decide_max_samples: u32,
}

/// Drift detection: has the surface changed?
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Drift {
    /// CUSUM slack k, in standard deviations of a period's reward: changes smaller than this are
    /// tolerated.
    pub slack_sigma: f64,
    /// CUSUM decision threshold h, in standard deviations: drift when the cumulative sum passes it.
    pub threshold_sigma: f64,
    /// Periods to observe after a (re-)plan before the detector may fire.
    pub min_periods: u32,
}

/// Where poses come from.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Pose {
    /// iceoryx2 service name of the pose publisher.
    pub service: String,
    /// iceoryx2 config file, passed explicitly so both sides surely meet.
    pub iceoryx2_config: Option<PathBuf>,
    /// A pose older than this is stale: learning pauses, the gait goes on open-loop.
    pub stale_ms: u32,
    /// A pose implying a speed above this (pose length units per second) since the last accepted
    /// one is a teleport (a tracking outlier) and is rejected.
    pub max_speed: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct State {
    /// Where learned rewards are persisted.
    pub dir: PathBuf,
    /// The observation log (`observations.csv` in `dir`: every transition's poses, sample and
    /// outcome) rotates at this size, keeping one older file; 0 turns it off.
    pub observation_log_mib: u32,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Control {
    /// The control socket (mode 0660).
    pub socket: PathBuf,
}

/// driver-can's NodeId::DAEMON_DEFAULT.
fn default_daemon_node() -> u8 {
    driver_can::NodeId::DAEMON_DEFAULT.get()
}
fn default_command_ms() -> u32 {
    10
}
fn default_heartbeat_ms() -> u32 {
    20
}
fn default_board_timeout_ms() -> u32 {
    200
}

impl Default for Rt {
    fn default() -> Self {
        Rt {
            rate_hz: 1000,
            priority: None,
            cpu: None,
            lock_memory: true,
            no_deep_idle: true,
        }
    }
}

impl Default for Transition {
    fn default() -> Self {
        Transition {
            timing: Timing::Fixed,
            default_s: 3.0,
            timeout_s: 8.0,
            settle_s: 0.2,
            arcs: Vec::new(),
        }
    }
}

impl Default for Sma {
    fn default() -> Self {
        Sma {
            activate_duty: 100,
            hold_duty: 30,
            max_heat_s: 1.8,
            hold_ceiling_duty: driver_can::sim::DEFAULT_HOLD_CEILING_PCT,
            board_on_time_limit_s: 2.0,
        }
    }
}

impl Default for Learning {
    fn default() -> Self {
        Learning {
            forgetting: 0.9,
            outlier_sigma: 4.0,
            min_samples: 5,
            min_sigma: [0.1, 0.1, 1.0],
            explore_repetitions: 3,
            prior: None,
            max_step: None,
            max_switch_spread_ms: 200,
            risk_z: 0.0,
            risk_kappa: 0.0,
            decide_z: 1.0,
            decide_margin: 0.03,
            decide_rounds: 3,
            decide_max_samples: 9,
        }
    }
}

impl Default for Drift {
    fn default() -> Self {
        Drift {
            slack_sigma: 0.5,
            threshold_sigma: 5.0,
            min_periods: 3,
        }
    }
}

impl Default for Pose {
    fn default() -> Self {
        Pose {
            service: "softgait/pose".into(),
            iceoryx2_config: None,
            stale_ms: 200,
            max_speed: 1000.0,
        }
    }
}

impl Default for State {
    fn default() -> Self {
        State {
            dir: PathBuf::from("/var/lib/softgait"),
            observation_log_mib: 16,
        }
    }
}

impl Default for Control {
    fn default() -> Self {
        Control {
            socket: PathBuf::from("/run/softgait/control.sock"),
        }
    }
}

impl Config {
    /// The most one transition can move the robot, [|dx|, |dy|, |dtheta|]: `learning.max_step`,
    /// else the farthest the teleport check lets a pose go in the longest a transition may take
    /// (pose.max_speed x (timeout_s + settle_s)), and a half turn; never past
    /// [`MAX_STEP_LIMIT`].
    pub fn max_step(&self) -> [f64; 3] {
        let limit = MAX_STEP_LIMIT;
        let m = self.learning.max_step.unwrap_or_else(|| {
            let d = self.pose.max_speed * (self.transition.timeout_s + self.transition.settle_s);
            [d, d, 180.0]
        });
        [0, 1, 2].map(|c| m[c].min(limit[c]))
    }

    /// Number of limbs m.
    pub fn limb_count(&self) -> usize {
        self.limbs.len()
    }

    /// Loop period in nanoseconds.
    pub fn period_ns(&self) -> u64 {
        softgait_rt::clock::period_ns(self.rt.rate_hz)
    }
}
