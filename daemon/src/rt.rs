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

/// Where the daemon's other threads run, after [`keep_off_the_loop_cpu`].
#[derive(Debug)]
pub enum Housekeeping {
    /// Moved off the loop's CPU onto these.
    Moved(Vec<usize>),
    /// The loop's CPU is the only one the calling thread may use: they share it.
    OnlyCpu,
    /// The calling thread may not run on the loop's CPU already (systemd's `CPUAffinity=`,
    /// taskset): nothing to do.
    AlreadyOff,
    /// The kernel refused: unchanged.
    Failed(std::io::Error),
}

/// Moves the calling thread, and so every thread it starts after, off `loop_cpu` when another
/// CPU is left. A SCHED_OTHER thread that shares the loop's CPU runs only when the loop (or
/// anything real-time beside it) lets it: the control socket, the supervisor and the watchdog's
/// pinger would stall with the loop they watch. Called on the main thread once the loop's thread
/// has pinned itself, before the supervisor's thread starts.
pub fn keep_off_the_loop_cpu(loop_cpu: usize) -> Housekeeping {
    if loop_cpu >= libc::CPU_SETSIZE as usize {
        return Housekeeping::AlreadyOff;
    }
    let size = std::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: set is a valid cpu_set_t of `size` bytes; pid 0 is the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, size, &mut set) != 0 {
            return Housekeeping::Failed(std::io::Error::last_os_error());
        }
        if !libc::CPU_ISSET(loop_cpu, &set) {
            return Housekeeping::AlreadyOff;
        }
        libc::CPU_CLR(loop_cpu, &mut set);
        let rest = cpus_in(&set);
        if rest.is_empty() {
            return Housekeeping::OnlyCpu;
        }
        if libc::sched_setaffinity(0, size, &set) != 0 {
            return Housekeeping::Failed(std::io::Error::last_os_error());
        }
        Housekeeping::Moved(rest)
    }
}

/// The CPUs the calling thread may run on.
pub fn allowed_cpus() -> std::io::Result<Vec<usize>> {
    // SAFETY: set is a valid cpu_set_t of the given size; pid 0 is the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(cpus_in(&set))
    }
}

/// The CPUs in `set`, in order.
fn cpus_in(set: &libc::cpu_set_t) -> Vec<usize> {
    // SAFETY: CPU_ISSET reads the set within CPU_SETSIZE.
    (0..libc::CPU_SETSIZE as usize)
        .filter(|&c| unsafe { libc::CPU_ISSET(c, set) })
        .collect()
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

#[cfg(test)]
mod tests {
    use super::*;

    fn allowed() -> Vec<usize> {
        allowed_cpus().unwrap()
    }

    // Each case on a thread of its own: affinity is per thread, and the test harness's stays.
    #[test]
    fn the_other_threads_leave_the_loop_cpu_when_another_is_left() {
        std::thread::spawn(|| {
            let before = allowed();
            let cpu = before[0];
            match keep_off_the_loop_cpu(cpu) {
                Housekeeping::Moved(rest) => {
                    assert!(before.len() > 1);
                    assert_eq!(rest, before[1..]);
                    assert_eq!(allowed(), before[1..], "the thread itself moved");
                    // A thread started after inherits it.
                    let child = std::thread::spawn(allowed).join().unwrap();
                    assert_eq!(child, before[1..]);
                }
                Housekeeping::OnlyCpu => assert_eq!(before.len(), 1),
                other => panic!("{other:?}"),
            }
        })
        .join()
        .unwrap();
    }

    #[test]
    fn a_thread_already_off_the_cpu_is_left_as_it_is() {
        std::thread::spawn(|| {
            let before = allowed();
            let absent = (0..libc::CPU_SETSIZE as usize)
                .find(|c| !before.contains(c))
                .unwrap();
            assert!(matches!(
                keep_off_the_loop_cpu(absent),
                Housekeeping::AlreadyOff
            ));
            assert!(matches!(
                keep_off_the_loop_cpu(usize::MAX),
                Housekeeping::AlreadyOff
            ));
            assert_eq!(allowed(), before);
        })
        .join()
        .unwrap();
    }
}
