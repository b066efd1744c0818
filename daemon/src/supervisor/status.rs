//! The supervisor's view for `softgait status`: the types the control socket serialises.

use crate::drift::PeriodReport;

/// What the robot is doing, for the status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Walking every allowed arc to learn the rewards.
    Exploring,
    /// Walking the task's optimal gait.
    Walking,
    /// No gait can be run (planning failed, or nothing moves); everything is cool.
    Stopped,
}

/// A plan the supervisor made, for the status and the log.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PlanSummary {
    pub generation: u64,
    pub kind: &'static str,
    /// The walk as digit strings, first = last.
    pub walk: Vec<String>,
    /// Planned J(L) of one period: [x, y, theta].
    pub planned: [f64; 3],
    /// Standard deviation of a period's reward about `planned` from the learned variances and
    /// the uncertainty of the means, at plan time (the drift test's use it as they learn on).
    pub sigma: [f64; 3],
    pub optimal: bool,
    pub solve_ms: f64,
    /// Limbs (1-based) treated as stuck relaxed.
    pub stuck_limbs: Vec<usize>,
}

/// The supervisor's view, for `softgait status`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Status {
    pub mode: Mode,
    pub plan: Option<PlanSummary>,
    /// The generation the loop runs (None until it adopted one).
    pub running_generation: Option<u64>,
    /// Arcs with at least k own samples, of all allowed arcs.
    pub coverage: (usize, usize),
    pub observations: u64,
    pub accepted: u64,
    pub rejected: u64,
    /// Samples beyond what one transition can do (learning.max_step): never learned.
    pub implausible: u64,
    pub without_pose: u64,
    pub last_period: Option<PeriodSummary>,
    pub drifts: u64,
    pub faulty_limbs: Vec<usize>,
    pub last_fault: Option<String>,
    /// Whether the last transition had poses at both ends (false: walking open-loop, learning
    /// paused).
    pub vision_fresh: bool,
    /// When the loop saw the last fault, and when it adopted the running gait (CLOCK_MONOTONIC
    /// ns, stamped by the loop): their difference is the fault-to-new-gait latency.
    pub last_fault_ns: Option<u64>,
    pub adopted_ns: Option<u64>,
    pub last_error: Option<String>,
    /// Events the loop had to drop because the ring was full.
    pub dropped_events: u64,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PeriodSummary {
    pub period: u32,
    pub observed: [f64; 3],
    pub planned: [f64; 3],
    pub z: [f64; 3],
    pub cusum_pos: [f64; 3],
    pub cusum_neg: [f64; 3],
    pub drift: Option<String>,
}

impl From<&PeriodReport> for PeriodSummary {
    fn from(r: &PeriodReport) -> Self {
        PeriodSummary {
            period: r.period,
            observed: r.observed,
            planned: r.planned,
            z: r.z,
            cusum_pos: r.s_pos,
            cusum_neg: r.s_neg,
            drift: r.drift.map(|d| d.to_string()),
        }
    }
}
