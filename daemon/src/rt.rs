//! The daemon's side of the real-time thread: the loop's settings and parameters from the
//! config, the loop's counters beside the io's for the status, and the bench report as JSON.
//! The loop itself, and everything it runs, is the `softgait-rt` crate.

use crate::config::Config;
use softgait_rt::executor::ExecParams;
use softgait_rt::run::{BenchReport, RtSettings};

// The control server and the CLI name these through `crate::rt`.
pub use softgait_rt::clock::monotonic_ns;
pub use softgait_rt::run::RateLimiter;

/// The loop's scheduling, from `[rt]`.
impl From<&Config> for RtSettings {
    fn from(c: &Config) -> RtSettings {
        RtSettings {
            priority: c.rt.priority,
            cpu: c.rt.cpu,
            lock_memory: c.rt.lock_memory,
            no_deep_idle: c.rt.no_deep_idle,
        }
    }
}

/// What the executor needs from the config, in nanoseconds.
impl From<&Config> for ExecParams {
    fn from(c: &Config) -> ExecParams {
        let ns = |s: f64| (s * 1e9) as u64;
        ExecParams {
            limbs: c.limbs.len(),
            activate_duty: c.sma.activate_duty,
            hold_duty: c.sma.hold_duty,
            timeout_ns: ns(c.transition.timeout_s),
            settle_ns: ns(c.transition.settle_s),
            stale_ns: u64::from(c.pose.stale_ms) * 1_000_000,
            max_heat_ns: ns(c.sma.max_heat_s),
        }
    }
}

/// The loop's counters and the io's, as the rest of the process reads them. The loop writes
/// `core` (through `run_loop`, which sees only that) and the io writes `io`; holding both here,
/// on the daemon's side, keeps the real-time core free of the io and the io free of this module.
#[derive(Debug, Default)]
pub struct LoopStats {
    pub core: softgait_rt::run::LoopStats,
    pub io: std::sync::Arc<crate::io::IoStats>,
}

impl std::ops::Deref for LoopStats {
    type Target = softgait_rt::run::LoopStats;
    fn deref(&self) -> &Self::Target {
        &self.core
    }
}

/// `softgaitd --bench-loop --json`'s object (the histogram goes to `--histfile` instead).
pub fn bench_report_json(r: &BenchReport) -> serde_json::Value {
    serde_json::json!({
        "p50_us": r.p50_us,
        "p99_us": r.p99_us,
        "p999_us": r.p999_us,
        "max_us": r.max_us,
        "overruns": r.overruns,
        "ticks": r.ticks,
        "rate_hz": r.rate_hz,
        "fifo": r.fifo,
        "pinned": r.pinned,
        "locked": r.locked,
        "no_deep_idle": r.no_deep_idle,
        "cpu_percent": r.cpu_percent,
        "rss_kib": r.rss_kib,
        "max_rss_kib": r.max_rss_kib,
        "warnings": r.warnings,
    })
}
