//! The real-time loop: scheduling, memory locking, the fixed-rate ticker, the loop
//! ([`run_loop`]) and its statistics.
//!
//! What may run on the real-time thread (RTIC's discipline, applied to a Linux thread): after
//! [`RtSettings::apply`] and construction of everything the loop uses, the loop calls only
//! functions that take no locks, allocate nothing and block only in `clock_nanosleep`. Logging is
//! not one of them: the loop counts, and a normal-priority thread reads [`LoopStats`] and warns,
//! rate-limited by [`RateLimiter`], so a struggling loop cannot flood the log.

use crate::clock::{monotonic_ns, sleep_until_ns};
use std::sync::atomic::{AtomicU64, Ordering};

/// Scheduling of the real-time thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RtSettings {
    /// SCHED_FIFO priority 1..=99; None: leave the thread at normal priority.
    pub priority: Option<u8>,
    /// Pin the thread to this CPU.
    pub cpu: Option<usize>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE) and pre-fault the stack.
    pub lock_memory: bool,
    /// Hold /dev/cpu_dma_latency at 0 for the life of the process, keeping CPUs out of deep
    /// idle states whose exit latency would delay the wake-up (as cyclictest does by default).
    pub no_deep_idle: bool,
}

/// The open /dev/cpu_dma_latency request; the kernel drops it when the file is closed.
static DMA_LATENCY: std::sync::OnceLock<std::fs::File> = std::sync::OnceLock::new();

fn hold_cpu_dma_latency_zero() -> Result<(), String> {
    use std::io::Write;
    if DMA_LATENCY.get().is_some() {
        return Ok(());
    }
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .map_err(|e| format!("cannot open /dev/cpu_dma_latency ({e})"))?;
    f.write_all(&0i32.to_ne_bytes())
        .map_err(|e| format!("cannot write /dev/cpu_dma_latency ({e})"))?;
    let _ = DMA_LATENCY.set(f);
    Ok(())
}

/// What [`RtSettings::apply`] achieved. Each failure is a warning, not an error: a robot on a
/// laptop without RT permission still walks, only with more jitter.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtOutcome {
    pub fifo: bool,
    pub pinned: bool,
    pub locked: bool,
    pub no_deep_idle: bool,
    /// One line per thing that could not be done, to be logged once.
    pub warnings: Vec<String>,
}

impl RtSettings {
    /// Applies the settings to the calling thread. Call it on the real-time thread before the loop.
    pub fn apply(&self) -> RtOutcome {
        let mut out = RtOutcome::default();
        if self.no_deep_idle {
            match hold_cpu_dma_latency_zero() {
                Ok(()) => out.no_deep_idle = true,
                Err(e) => out
                    .warnings
                    .push(format!("{e}: deep CPU idle states may delay wake-ups")),
            }
        }
        if self.lock_memory {
            // SAFETY: plain syscall.
            let r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
            if r == 0 {
                out.locked = true;
                prefault_stack();
            } else {
                out.warnings.push(format!(
                    "mlockall failed ({}): page faults may delay the loop",
                    std::io::Error::last_os_error()
                ));
            }
        }
        if let Some(cpu) = self.cpu {
            if cpu >= libc::CPU_SETSIZE as usize {
                out.warnings
                    .push(format!("CPU {cpu} is past CPU_SETSIZE; not pinned"));
            } else {
                // SAFETY: set is a valid cpu_set_t; pid 0 is the calling thread.
                let r = unsafe {
                    let mut set: libc::cpu_set_t = std::mem::zeroed();
                    libc::CPU_SET(cpu, &mut set);
                    libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
                };
                if r == 0 {
                    out.pinned = true;
                } else {
                    out.warnings.push(format!(
                        "cannot pin the loop to CPU {cpu} ({}); running unpinned",
                        std::io::Error::last_os_error()
                    ));
                }
            }
        }
        if let Some(p) = self.priority {
            let param = libc::sched_param {
                sched_priority: i32::from(p),
            };
            // SAFETY: param is valid; pid 0 is the calling thread.
            let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
            if r == 0 {
                out.fifo = true;
            } else {
                out.warnings.push(format!(
                    "no real-time permission for SCHED_FIFO {p} ({}); running at normal \
                     priority (grant CAP_SYS_NICE or an rtprio limit)",
                    std::io::Error::last_os_error()
                ));
            }
        }
        out
    }
}

/// Touches stack pages so the loop's first deep call does not page-fault (with MCL_FUTURE they
/// then stay resident).
#[inline(never)]
fn prefault_stack() {
    let mut buf = [0u8; 128 * 1024];
    // black_box keeps the writes.
    std::hint::black_box(&mut buf);
    for i in (0..buf.len()).step_by(4096) {
        buf[i] = 1;
    }
    std::hint::black_box(&buf);
}

/// Fixed-bucket histogram of wake-up latency: 1 us buckets to 20 ms (as cyclictest -h 20000),
/// 1 ms buckets to 1 s, then one overflow bucket. No allocation after construction; 168 KiB,
/// so keep it boxed.
#[derive(Clone)]
pub struct LatencyHistogram {
    buckets: [u64; Self::BUCKETS],
    count: u64,
    max_ns: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    const FINE: usize = 20_000;
    const COARSE_STEP: usize = 1000;
    const COARSE: usize = 980;
    const BUCKETS: usize = Self::FINE + Self::COARSE + 1;

    pub const fn new() -> Self {
        LatencyHistogram {
            buckets: [0; Self::BUCKETS],
            count: 0,
            max_ns: 0,
        }
    }

    /// The bucket of a latency of `ns`.
    #[inline]
    fn bucket(ns: u64) -> usize {
        let us = usize::try_from(ns / 1000).unwrap_or(usize::MAX);
        if us < Self::FINE {
            us
        } else {
            (Self::FINE + (us - Self::FINE) / Self::COARSE_STEP).min(Self::BUCKETS - 1)
        }
    }

    #[inline]
    pub fn record(&mut self, ns: u64) {
        let i = Self::bucket(ns);
        self.buckets[i] += 1;
        self.count += 1;
        if ns > self.max_ns {
            self.max_ns = ns;
        }
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    /// The q-quantile (0..=1) in microseconds: the upper edge of the bucket that holds it, capped
    /// at the exact maximum. 0 when empty.
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (i, &c) in self.buckets.iter().enumerate() {
            seen += c;
            if seen >= rank {
                let upper_us = if i < Self::FINE {
                    (i + 1) as f64
                } else if i < Self::BUCKETS - 1 {
                    (Self::FINE + (i - Self::FINE + 1) * Self::COARSE_STEP) as f64
                } else {
                    f64::INFINITY
                };
                return upper_us.min(self.max_ns as f64 / 1000.0);
            }
        }
        self.max_ns as f64 / 1000.0
    }

    /// The histogram in cyclictest's `--histfile` format: one `USEC COUNT` line per non-empty
    /// bucket (a coarse bucket at its lower edge), then `# Max Latencies` and
    /// `# Histogram Overflows`, so both tools' runs can be merged and summarised alike.
    pub fn to_cyclictest_text(&self) -> String {
        use std::fmt::Write;
        let mut out = String::new();
        for (i, &c) in self.buckets.iter().enumerate().take(Self::BUCKETS - 1) {
            if c > 0 {
                let us = if i < Self::FINE {
                    i
                } else {
                    Self::FINE + (i - Self::FINE) * Self::COARSE_STEP
                };
                let _ = writeln!(out, "{us:06} {c:06}");
            }
        }
        let _ = writeln!(out, "# Max Latencies: {:05}", self.max_ns / 1000);
        let _ = writeln!(
            out,
            "# Histogram Overflows: {:05}",
            self.buckets[Self::BUCKETS - 1]
        );
        out
    }
}

/// The live twin of [`LatencyHistogram`]: the same buckets as relaxed atomics, so the loop
/// records into it wait-free (one `fetch_add` per tick, no lock, no allocation) while another
/// thread reads it for the status. A reader may see a tick's bucket before its sum: each figure
/// is off by at most the ticks recorded during the read, which is fine for monitoring.
pub struct LiveHistogram {
    /// Allocated once, at construction (168 KiB: kept off the stack).
    buckets: Box<[AtomicU64]>,
    sum_ns: AtomicU64,
    max_ns: AtomicU64,
}

impl Default for LiveHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for LiveHistogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveHistogram")
            .field("sum_ns", &self.sum_ns)
            .field("max_ns", &self.max_ns)
            .finish_non_exhaustive()
    }
}

impl LiveHistogram {
    pub fn new() -> Self {
        LiveHistogram {
            buckets: (0..LatencyHistogram::BUCKETS)
                .map(|_| AtomicU64::new(0))
                .collect(),
            sum_ns: AtomicU64::new(0),
            max_ns: AtomicU64::new(0),
        }
    }

    /// Called by the loop: wait-free, allocation-free.
    #[inline]
    pub fn record(&self, ns: u64) {
        if let Some(b) = self.buckets.get(LatencyHistogram::bucket(ns)) {
            b.fetch_add(1, Ordering::Relaxed);
        }
        // Wrapping: a sum of u64 nanoseconds overflows after 584 years of latency.
        self.sum_ns.fetch_add(ns, Ordering::Relaxed);
        self.max_ns.fetch_max(ns, Ordering::Relaxed);
    }

    /// A copy for quantiles (allocates: for the reader's thread, never the loop's).
    pub fn snapshot(&self) -> Box<LatencyHistogram> {
        let mut h = Box::new(LatencyHistogram::new());
        let mut count = 0u64;
        for (dst, src) in h.buckets.iter_mut().zip(self.buckets.iter()) {
            *dst = src.load(Ordering::Relaxed);
            count = count.saturating_add(*dst);
        }
        h.count = count;
        h.max_ns = self.max_ns.load(Ordering::Relaxed);
        h
    }

    /// The sum of every latency recorded, in nanoseconds (for a summary's `_sum`).
    pub fn sum_ns(&self) -> u64 {
        self.sum_ns.load(Ordering::Relaxed)
    }
}

/// Counters the loop publishes for the rest of the process (status, watchdog, warnings).
/// Relaxed atomics: each value is meaningful on its own.
#[derive(Debug, Default)]
pub struct LoopStats {
    pub ticks: AtomicU64,
    pub overruns: AtomicU64,
    pub last_late_ns: AtomicU64,
    pub max_late_ns: AtomicU64,
    /// Every tick's wake-up latency, live (the exit histogram is the loop's own copy).
    pub latency: LiveHistogram,
}

impl LoopStats {
    #[inline]
    pub fn publish(&self, t: &Ticker, late_ns: u64) {
        self.ticks.store(t.ticks, Ordering::Relaxed);
        self.overruns.store(t.overruns, Ordering::Relaxed);
        self.last_late_ns.store(late_ns, Ordering::Relaxed);
        self.max_late_ns.fetch_max(late_ns, Ordering::Relaxed);
        self.latency.record(late_ns);
    }
}

/// One wake-up of the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wake {
    /// The deadline this tick was scheduled for.
    pub deadline_ns: u64,
    /// When the thread actually ran.
    pub now_ns: u64,
    /// now - deadline.
    pub late_ns: u64,
}

/// A fixed-rate clock at absolute deadlines. If the loop falls behind (the work or the wake-up
/// took past the next deadline) the missed deadlines are counted as overruns and skipped: the
/// loop never runs a burst of catch-up ticks, which would send a burst of stale commands.
#[derive(Debug, Clone)]
pub struct Ticker {
    period_ns: u64,
    next_ns: u64,
    pub ticks: u64,
    pub overruns: u64,
}

impl Ticker {
    /// First deadline one period after `start_ns`.
    pub fn new(period_ns: u64, start_ns: u64) -> Self {
        let period_ns = period_ns.max(1);
        Ticker {
            period_ns,
            next_ns: start_ns + period_ns,
            ticks: 0,
            overruns: 0,
        }
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Skips deadlines already past at `now_ns`, counting them; returns the next deadline.
    pub fn schedule(&mut self, now_ns: u64) -> u64 {
        if now_ns > self.next_ns {
            let missed = (now_ns - self.next_ns).div_ceil(self.period_ns);
            self.overruns += missed;
            self.next_ns += missed * self.period_ns;
        }
        self.next_ns
    }

    /// Marks the tick at `deadline_ns` as run at `now_ns`.
    pub fn complete(&mut self, deadline_ns: u64, now_ns: u64) -> Wake {
        self.ticks += 1;
        self.next_ns = deadline_ns + self.period_ns;
        Wake {
            deadline_ns,
            now_ns,
            late_ns: now_ns.saturating_sub(deadline_ns),
        }
    }

    /// Sleeps until the next deadline on CLOCK_MONOTONIC (skipping missed ones) and returns it.
    pub fn wait(&mut self) -> Wake {
        let deadline = self.schedule(monotonic_ns());
        sleep_until_ns(deadline);
        self.complete(deadline, monotonic_ns())
    }
}

/// Allows one message per interval and counts what it suppressed (for the non-RT side).
#[derive(Debug, Clone)]
pub struct RateLimiter {
    interval_ns: u64,
    last_ns: Option<u64>,
    suppressed: u64,
}

impl RateLimiter {
    pub fn new(interval_ns: u64) -> Self {
        RateLimiter {
            interval_ns,
            last_ns: None,
            suppressed: 0,
        }
    }

    /// Some(number suppressed since the last allowed one) if a message may go out now.
    pub fn allow(&mut self, now_ns: u64) -> Option<u64> {
        match self.last_ns {
            Some(t) if now_ns.saturating_sub(t) < self.interval_ns => {
                self.suppressed += 1;
                None
            }
            _ => {
                self.last_ns = Some(now_ns);
                Some(std::mem::take(&mut self.suppressed))
            }
        }
    }
}

/// What the real-time loop owns; everything is built before the loop starts.
pub struct LoopParts<IO, const N: usize> {
    pub executor: crate::executor::Executor,
    /// The hardware and pose side (CAN bus + pose subscriber in the daemon, a simulator in tests).
    pub io: IO,
    pub gaits: crate::slot::Take<crate::program::GaitProgram>,
    pub events: crate::ring::Producer<crate::events::LoopEvent, N>,
}

/// The real-time loop of the daemon: at every absolute deadline, read the hardware, take the
/// freshest pose, step the executor (which adopts offered gaits at transition boundaries), write
/// the commands, publish the statistics. Runs until `stop` is set, then writes the safe state
/// (every channel at zero duty) once and returns the parts. Nothing in the loop allocates, locks
/// or blocks except the sleep to the next deadline.
pub fn run_loop<IO, const N: usize>(
    settings: RtSettings,
    period_ns: u64,
    mut parts: LoopParts<IO, N>,
    stats: &LoopStats,
    stop: &std::sync::atomic::AtomicBool,
) -> (LoopParts<IO, N>, RtOutcome, Box<LatencyHistogram>)
where
    IO: crate::hardware::Hardware + crate::hardware::PoseSource,
{
    let outcome = settings.apply();
    let mut hist = Box::new(LatencyHistogram::new());
    let mut ticker = Ticker::new(period_ns, monotonic_ns());
    while !stop.load(Ordering::Acquire) {
        let w = ticker.wait();
        let pose = parts.io.latest_pose(w.now_ns);
        crate::executor::tick(
            &mut parts.executor,
            &mut parts.io,
            w.now_ns,
            pose.as_ref(),
            &mut parts.gaits,
            &mut parts.events,
        );
        hist.record(w.late_ns);
        stats.publish(&ticker, w.late_ns);
    }
    let now = monotonic_ns();
    let safe = *parts.executor.stop();
    parts.io.write(now, &safe);
    (parts, outcome, hist)
}

/// The bare loop's figures, as printed by `softgaitd --bench-loop --json`.
#[derive(Debug, Clone)]
pub struct BenchReport {
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    pub overruns: u64,
    pub ticks: u64,
    pub rate_hz: u32,
    pub fifo: bool,
    pub pinned: bool,
    pub locked: bool,
    pub no_deep_idle: bool,
    /// Process CPU time (user + system) over wall time, percent of one CPU.
    pub cpu_percent: f64,
    /// Resident set size at the end, KiB.
    pub rss_kib: u64,
    /// Peak resident set size, KiB.
    pub max_rss_kib: u64,
    pub warnings: Vec<String>,
    /// The whole histogram in cyclictest's format (not in the JSON; see --histfile).
    pub histogram: String,
}

/// Runs the bare loop (sleep to the deadline, measure, count) for `seconds` at `rate_hz` on a
/// thread with `settings`, while the calling thread reports overruns rate-limited to stderr.
pub fn bench_loop(seconds: f64, rate_hz: u32, settings: RtSettings) -> BenchReport {
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;
    let period = crate::clock::period_ns(rate_hz);
    let total_ticks = (seconds * f64::from(rate_hz)).round().max(1.0) as u64;
    let stats = Arc::new(LoopStats::default());
    let done = Arc::new(AtomicBool::new(false));
    let usage0 = rusage();
    let wall0 = monotonic_ns();
    let handle = {
        let stats = Arc::clone(&stats);
        let done = Arc::clone(&done);
        std::thread::Builder::new()
            .name("softgaitd-rt".into())
            .spawn(move || {
                let outcome = settings.apply();
                let mut hist = Box::new(LatencyHistogram::new());
                let mut ticker = Ticker::new(period, monotonic_ns());
                while ticker.ticks < total_ticks {
                    let w = ticker.wait();
                    hist.record(w.late_ns);
                    stats.publish(&ticker, w.late_ns);
                }
                done.store(true, Ordering::Release);
                (outcome, hist, ticker)
            })
    };
    let mut limiter = RateLimiter::new(1_000_000_000);
    let mut reported = 0u64;
    while !done.load(Ordering::Acquire) {
        std::thread::sleep(std::time::Duration::from_millis(50));
        let o = stats.overruns.load(Ordering::Relaxed);
        if o > reported
            && let Some(suppressed) = limiter.allow(monotonic_ns())
        {
            eprintln!(
                "softgaitd: loop overran: {o} deadlines missed so far ({suppressed} warnings suppressed)"
            );
            reported = o;
        }
    }
    let (outcome, hist, ticker) = match handle.map(|h| h.join()) {
        Ok(Ok(r)) => r,
        _ => {
            return BenchReport {
                p50_us: 0.0,
                p99_us: 0.0,
                p999_us: 0.0,
                max_us: 0.0,
                overruns: 0,
                ticks: 0,
                rate_hz,
                fifo: false,
                pinned: false,
                locked: false,
                no_deep_idle: false,
                cpu_percent: 0.0,
                rss_kib: 0,
                max_rss_kib: 0,
                warnings: vec!["the loop thread could not run".into()],
                histogram: String::new(),
            };
        }
    };
    let wall = (monotonic_ns() - wall0) as f64 / 1e9;
    let usage1 = rusage();
    let cpu_s = (usage1.0 - usage0.0) as f64 / 1e6;
    BenchReport {
        p50_us: hist.quantile_us(0.50),
        p99_us: hist.quantile_us(0.99),
        p999_us: hist.quantile_us(0.999),
        max_us: hist.max_ns() as f64 / 1000.0,
        overruns: ticker.overruns,
        ticks: ticker.ticks,
        rate_hz,
        fifo: outcome.fifo,
        pinned: outcome.pinned,
        locked: outcome.locked,
        no_deep_idle: outcome.no_deep_idle,
        cpu_percent: if wall > 0.0 {
            100.0 * cpu_s / wall
        } else {
            0.0
        },
        rss_kib: current_rss_kib(),
        max_rss_kib: usage1.1,
        warnings: outcome.warnings,
        histogram: hist.to_cyclictest_text(),
    }
}

/// (user + system CPU microseconds, max RSS KiB) of the process.
fn rusage() -> (u64, u64) {
    // SAFETY: ru is a valid out-pointer.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let us = |t: libc::timeval| t.tv_sec as u64 * 1_000_000 + t.tv_usec as u64;
    (us(ru.ru_utime) + us(ru.ru_stime), ru.ru_maxrss as u64)
}

fn current_rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse().ok())
        })
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_quantiles() {
        let mut h = LatencyHistogram::new();
        for us in 1..=1000u64 {
            h.record(us * 1000 - 500);
        }
        assert_eq!(h.count(), 1000);
        assert_eq!(h.quantile_us(0.5), 500.0);
        assert_eq!(h.quantile_us(0.99), 990.0);
        assert_eq!(h.quantile_us(0.999), 999.0);
        h.record(50_000_000); // 50 ms lands in a coarse bucket
        assert_eq!(h.max_ns(), 50_000_000);
        assert_eq!(h.quantile_us(1.0), 50_000.0);
        let text = h.to_cyclictest_text();
        assert!(text.starts_with("000000 000001\n000001 000001\n"), "{text}");
        assert!(
            text.contains("\n050000 000001\n# Max Latencies: 50000\n"),
            "{text}"
        );
        h.record(10_000_000_000); // 10 s: overflow, quantile capped at the exact max
        assert_eq!(h.quantile_us(1.0), 10_000_000.0);
    }

    #[test]
    fn the_live_histogram_gives_the_quantiles_of_the_exit_one() {
        let live = LiveHistogram::new();
        let mut exit = LatencyHistogram::new();
        for us in 1..=1000u64 {
            live.record(us * 1000 - 500);
            exit.record(us * 1000 - 500);
        }
        live.record(50_000_000);
        exit.record(50_000_000);
        let snap = live.snapshot();
        assert_eq!(snap.count(), 1001);
        assert_eq!(snap.max_ns(), 50_000_000);
        for q in [0.5, 0.9, 0.99, 0.999, 1.0] {
            assert_eq!(snap.quantile_us(q), exit.quantile_us(q), "q = {q}");
        }
        assert_eq!(snap.quantile_us(0.5), 501.0); // rank 501 of 1001
        assert_eq!(
            live.sum_ns(),
            (1..=1000u64).map(|us| us * 1000 - 500).sum::<u64>() + 50_000_000
        );
        // Published through LoopStats as the loop does.
        let stats = LoopStats::default();
        let t = Ticker::new(1000, 0);
        stats.publish(&t, 7_000);
        assert_eq!(stats.latency.snapshot().quantile_us(1.0), 7.0);
    }

    #[test]
    fn missed_deadlines_are_counted_and_skipped_not_caught_up() {
        let mut t = Ticker::new(1_000_000, 0);
        // On time.
        let d = t.schedule(500_000);
        assert_eq!(d, 1_000_000);
        t.complete(d, 1_000_010);
        // The work then took 3.5 periods: deadlines at 2, 3 and 4 ms are gone.
        let d = t.schedule(4_500_000);
        assert_eq!(t.overruns, 3);
        assert_eq!(d, 5_000_000);
        let w = t.complete(d, 5_000_020);
        assert_eq!(w.late_ns, 20);
        // Back on the grid: the next deadline is one period later, no burst.
        assert_eq!(t.schedule(5_100_000), 6_000_000);
        assert_eq!(t.overruns, 3);
        assert_eq!(t.ticks, 2);
    }

    #[test]
    fn rate_limiter_counts_what_it_suppresses() {
        let mut r = RateLimiter::new(1000);
        assert_eq!(r.allow(0), Some(0));
        assert_eq!(r.allow(10), None);
        assert_eq!(r.allow(999), None);
        assert_eq!(r.allow(1000), Some(2));
    }

    #[test]
    fn real_clock_loop_runs_at_rate() {
        let r = bench_loop(0.2, 500, RtSettings::default());
        assert_eq!(r.ticks, 100);
        assert!(r.p50_us > 0.0 && r.p50_us <= r.p99_us && r.p99_us <= r.max_us + 1.0);
    }
}
