//! systemd's notification protocol (sd_notify) without a crate: one datagram to the Unix socket
//! named by `$NOTIFY_SOCKET` (a path, or an abstract name starting with `@`).

use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::time::Duration;

/// The notification socket cannot be used, or a notification was not sent.
#[derive(Debug, thiserror::Error)]
pub enum NotifyError {
    #[error("NOTIFY_SOCKET {path:?}: {source}")]
    Socket {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("sd_notify {state:?}: {source}")]
    Send {
        state: String,
        #[source]
        source: std::io::Error,
    },
}

/// Where notifications go; `None` when not started by systemd (then every call is a no-op).
pub struct Notifier {
    sock: Option<(UnixDatagram, SocketAddr)>,
}

impl Notifier {
    /// From `$NOTIFY_SOCKET`; a socket that cannot be used is reported once and ignored.
    pub fn from_env() -> Result<Notifier, NotifyError> {
        let Some(path) = std::env::var_os("NOTIFY_SOCKET") else {
            return Ok(Notifier { sock: None });
        };
        Notifier::to_address(&path.to_string_lossy())
    }

    /// A notifier that sends nothing (not started by systemd).
    pub fn disabled() -> Notifier {
        Notifier { sock: None }
    }

    /// To the socket `path` (a path, or an abstract name starting with `@`), as
    /// `$NOTIFY_SOCKET` names it.
    pub fn to_address(path: &str) -> Result<Notifier, NotifyError> {
        let path = path.to_string();
        let socket = |source| NotifyError::Socket {
            path: path.clone(),
            source,
        };
        let addr = if let Some(name) = path.strip_prefix('@') {
            SocketAddr::from_abstract_name(name.as_bytes())
        } else {
            SocketAddr::from_pathname(&path)
        }
        .map_err(socket)?;
        let sock = UnixDatagram::unbound().map_err(socket)?;
        // Never block the daemon on a reader that is slow or gone: a full queue drops the ping.
        sock.set_nonblocking(true).map_err(socket)?;
        Ok(Notifier {
            sock: Some((sock, addr)),
        })
    }

    pub fn is_enabled(&self) -> bool {
        self.sock.is_some()
    }

    /// Sends one state line set ("READY=1", "WATCHDOG=1", "STOPPING=1", "STATUS=...").
    pub fn notify(&self, state: &str) -> Result<(), NotifyError> {
        if let Some((sock, addr)) = &self.sock {
            sock.send_to_addr(state.as_bytes(), addr)
                .map_err(|source| NotifyError::Send {
                    state: state.into(),
                    source,
                })?;
        }
        Ok(())
    }
}

/// The watchdog interval systemd asks for (`$WATCHDOG_USEC`, for this process when
/// `$WATCHDOG_PID` says so or is absent).
pub fn watchdog_interval() -> Option<Duration> {
    let usec: u64 = std::env::var("WATCHDOG_USEC").ok()?.parse().ok()?;
    if let Ok(pid) = std::env::var("WATCHDOG_PID")
        && pid.parse::<u32>().ok() != Some(std::process::id())
    {
        return None;
    }
    (usec > 0).then(|| Duration::from_micros(usec))
}

/// What the watchdog does on one look at the loop (see [`WatchdogGate::poll`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchdogDecision {
    /// Not time to ping yet.
    Wait,
    /// Send `WATCHDOG=1`: the loop ticked within the last ping period.
    Ping,
    /// Send `WATCHDOG=1`; the loop ticks again after a stall of `stalled_ns` (say so once).
    PingResumed { stalled_ns: u64 },
    /// Withhold the ping: the loop has not ticked for `since_ns` (`first`: the first withheld
    /// ping of this stall, the one to log).
    Withhold {
        since_ns: u64,
        ticks: u64,
        first: bool,
    },
}

/// The gate between systemd's watchdog and the real-time loop: a ping goes out every third of
/// the watchdog interval, but only if the loop's tick counter moved within the last such
/// period (or two loop periods, for a loop slower than that). A loop that stalls (starved,
/// deadlocked, stuck in a driver) therefore stops the pings, and systemd acts within one
/// interval; when it ticks again the pings resume.
///
/// Fed the counter and a monotonic clock in nanoseconds, so it is tested with a simulated one.
#[derive(Debug, Clone)]
pub struct WatchdogGate {
    period_ns: u64,
    /// No tick for this long is a stall.
    stall_ns: u64,
    last_ticks: u64,
    last_progress_ns: u64,
    last_ping_ns: u64,
    stalled_since_ns: Option<u64>,
    /// The first progress seen after a stall began.
    resumed_ns: Option<u64>,
}

impl WatchdogGate {
    /// `interval`: systemd's WATCHDOG_USEC; `loop_period_ns`: the loop's tick period. The first
    /// ping is due one ping period after `now_ns`.
    pub fn new(interval: Duration, loop_period_ns: u64, now_ns: u64, ticks: u64) -> WatchdogGate {
        let period_ns = u64::try_from(interval.as_nanos() / 3)
            .unwrap_or(u64::MAX)
            .max(1);
        WatchdogGate {
            period_ns,
            stall_ns: period_ns.max(loop_period_ns.saturating_mul(2)),
            last_ticks: ticks,
            last_progress_ns: now_ns,
            last_ping_ns: now_ns,
            stalled_since_ns: None,
            resumed_ns: None,
        }
    }

    /// The ping period: a third of the watchdog interval.
    pub fn period(&self) -> Duration {
        Duration::from_nanos(self.period_ns)
    }

    /// Looks at the loop's tick counter at `now_ns`; call it often (every few tens of ms).
    pub fn poll(&mut self, now_ns: u64, ticks: u64) -> WatchdogDecision {
        if ticks != self.last_ticks {
            self.last_ticks = ticks;
            self.last_progress_ns = now_ns;
            if self.stalled_since_ns.is_some() && self.resumed_ns.is_none() {
                self.resumed_ns = Some(now_ns);
            }
        }
        if now_ns.saturating_sub(self.last_ping_ns) < self.period_ns {
            return WatchdogDecision::Wait;
        }
        let idle_ns = now_ns.saturating_sub(self.last_progress_ns);
        if idle_ns < self.stall_ns {
            self.last_ping_ns = now_ns;
            return match self.stalled_since_ns.take() {
                Some(since) => WatchdogDecision::PingResumed {
                    stalled_ns: self
                        .resumed_ns
                        .take()
                        .unwrap_or(self.last_progress_ns)
                        .saturating_sub(since),
                },
                None => WatchdogDecision::Ping,
            };
        }
        // Look again one period later: one decision per period, as with the pings.
        self.last_ping_ns = now_ns;
        let first = self.stalled_since_ns.is_none();
        // A tick or two that did not last a period is not a resume.
        self.resumed_ns = None;
        let since = *self.stalled_since_ns.get_or_insert(self.last_progress_ns);
        WatchdogDecision::Withhold {
            since_ns: now_ns.saturating_sub(since),
            ticks,
            first,
        }
    }
}

/// The main thread's side of the watchdog: pings through the [`WatchdogGate`] and logs what it
/// decides (a stall and its end once each; a failing ping once until one goes through again).
#[derive(Debug)]
pub struct WatchdogPinger {
    /// None: no watchdog asked for (`$WATCHDOG_USEC` unset).
    gate: Option<WatchdogGate>,
    failing: bool,
}

impl WatchdogPinger {
    /// `interval`: [`watchdog_interval`]; the other arguments as for [`WatchdogGate::new`].
    pub fn new(interval: Option<Duration>, loop_period_ns: u64, now_ns: u64, ticks: u64) -> Self {
        WatchdogPinger {
            gate: interval.map(|w| WatchdogGate::new(w, loop_period_ns, now_ns, ticks)),
            failing: false,
        }
    }

    /// One look at the loop's tick counter: pings only while the loop makes progress, so a
    /// stuck loop lets systemd act.
    pub fn poll(&mut self, notifier: &Notifier, now_ns: u64, ticks: u64) {
        use tracing::{info, warn};
        let Some(g) = self.gate.as_mut() else {
            return;
        };
        match g.poll(now_ns, ticks) {
            WatchdogDecision::Wait => {}
            d @ (WatchdogDecision::Ping | WatchdogDecision::PingResumed { .. }) => {
                if let WatchdogDecision::PingResumed { stalled_ns } = d {
                    info!(
                        stalled_s = stalled_ns as f64 / 1e9,
                        "the real-time loop makes progress again: watchdog pinged"
                    );
                }
                match notifier.notify("WATCHDOG=1") {
                    // Once until a ping goes through again (a full queue drops pings).
                    Err(e) if !self.failing => {
                        warn!("{e}");
                        self.failing = true;
                    }
                    Err(_) => {}
                    Ok(()) => self.failing = false,
                }
            }
            WatchdogDecision::Withhold {
                since_ns,
                ticks,
                first: true,
            } => warn!(
                ticks,
                stalled_s = since_ns as f64 / 1e9,
                "the real-time loop made no progress: watchdog not pinged"
            ),
            WatchdogDecision::Withhold { .. } => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// Runs the gate as the daemon does (a look every 20 ms) over `[from, to)` ms of simulated
    /// time, the loop ticking at 1 kHz except in `stall` (ms); returns (ms, decision) of every
    /// look that was not `Wait`.
    fn run(
        gate: &mut WatchdogGate,
        from: u64,
        to: u64,
        stall: std::ops::Range<u64>,
        ticks: &mut u64,
    ) -> Vec<(u64, WatchdogDecision)> {
        let mut out = Vec::new();
        for t in (from..to).step_by(20) {
            // Ticks made during the 20 ms before this look, outside the stall.
            *ticks += (t.saturating_sub(20)..t)
                .filter(|ms| !stall.contains(ms))
                .count() as u64;
            let d = gate.poll(t * MS, *ticks);
            if d != WatchdogDecision::Wait {
                out.push((t, d));
            }
        }
        out
    }

    #[test]
    fn pings_every_third_of_the_interval_while_the_loop_ticks() {
        let mut ticks = 0;
        let mut g = WatchdogGate::new(Duration::from_secs(3), MS, 0, ticks);
        assert_eq!(g.period(), Duration::from_secs(1));
        let got = run(&mut g, 20, 10_000, 0..0, &mut ticks);
        let times: Vec<u64> = got.iter().map(|(t, _)| *t).collect();
        assert_eq!(times, (1..10).map(|s| s * 1000).collect::<Vec<_>>());
        assert!(got.iter().all(|(_, d)| *d == WatchdogDecision::Ping));
    }

    #[test]
    fn a_stalled_loop_gets_no_ping_and_pings_resume_when_it_ticks_again() {
        let mut ticks = 0;
        let mut g = WatchdogGate::new(Duration::from_secs(3), MS, 0, ticks);
        // The loop stops at 2.5 s and runs again from 8.3 s.
        let got = run(&mut g, 20, 12_000, 2_500..8_300, &mut ticks);
        let pings: Vec<u64> = got
            .iter()
            .filter(|(_, d)| !matches!(d, WatchdogDecision::Withhold { .. }))
            .map(|(t, _)| *t)
            .collect();
        // The ping at 3 s still sees the ticks of 2.0-2.5 s; none after it until the loop runs.
        assert_eq!(pings, [1000, 2000, 3000, 9000, 10_000, 11_000]);
        let withheld: Vec<_> = got
            .iter()
            .filter_map(|(t, d)| match d {
                WatchdogDecision::Withhold {
                    first, since_ns, ..
                } => Some((*t, *first, *since_ns)),
                _ => None,
            })
            .collect();
        assert_eq!(withheld.len(), 5, "{withheld:?}"); // 4, 5, 6, 7 and 8 s
        assert_eq!(withheld[0], (4000, true, 1_500 * MS));
        assert!(withheld[1..].iter().all(|(_, first, _)| !first));
        // The longest silence systemd sees: 3 s -> 9 s with no ping, longer than the 3 s
        // interval, so it would have acted; the first ping after is marked as the resume.
        assert_eq!(
            got.iter().find(|(t, _)| *t == 9000),
            Some(&(
                9000,
                WatchdogDecision::PingResumed {
                    stalled_ns: 5_820 * MS
                }
            ))
        );
    }

    #[test]
    fn a_short_hiccup_does_not_withhold_a_ping() {
        let mut ticks = 0;
        let mut g = WatchdogGate::new(Duration::from_secs(3), MS, 0, ticks);
        // 600 ms without a tick, less than a ping period.
        let got = run(&mut g, 20, 5_000, 1_200..1_800, &mut ticks);
        assert!(
            got.iter().all(|(_, d)| *d == WatchdogDecision::Ping),
            "{got:?}"
        );
        assert_eq!(got.len(), 4);
    }

    #[test]
    fn a_slow_loop_is_not_a_stalled_one() {
        // 1 Hz, the slowest config: a tick every second, a ping period of a second.
        let mut g = WatchdogGate::new(Duration::from_secs(3), 1_000 * MS, 0, 0);
        let mut ticks = 0;
        for t in (20..20_000).step_by(20) {
            if t % 1000 == 500 {
                ticks += 1;
            }
            let d = g.poll(t * MS, ticks);
            assert!(
                matches!(d, WatchdogDecision::Wait | WatchdogDecision::Ping),
                "{t} ms: {d:?}"
            );
        }
        // Stopped for good: withheld once two loop periods pass without a tick.
        let mut withheld = None;
        for t in (20_000..25_000).step_by(20) {
            if let WatchdogDecision::Withhold { first: true, .. } = g.poll(t * MS, ticks) {
                withheld = Some(t);
            }
        }
        assert_eq!(withheld, Some(22_000));
    }

    #[test]
    fn a_loop_that_never_ticks_never_gets_a_ping() {
        let mut g = WatchdogGate::new(Duration::from_secs(3), MS, 0, 7);
        for t in (20..10_000).step_by(20) {
            let d = g.poll(t * MS, 7);
            assert!(
                matches!(
                    d,
                    WatchdogDecision::Wait | WatchdogDecision::Withhold { .. }
                ),
                "{t} ms: {d:?}"
            );
        }
    }
}
