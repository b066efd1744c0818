//! The daemon's run, step by step, for `softgaitd --config`: start (supervisor, control socket,
//! the real-time thread with its hardware, the supervisor's thread), watch from the main thread
//! until a signal or a dead thread, stop (the safe state, the boards stopped, the rewards saved).

use super::control::ControlServer;
use super::notify::{Notifier, WatchdogPinger};
use super::threads::run_thread;
use super::watch::{BusWatch, PoseWatch};
use crate::config::Config;
use crate::io::{CanError, CanHardware, RobotIo, VisionSource};
use crate::pose::{PoseError, PoseServiceConfig, PoseSubscriber, PoseValidation};
use crate::rt::{Housekeeping, LoopStats};
use crate::supervisor::{Supervisor, SupervisorError, panic_message};
use softgait_rt::events::LoopEvent;
use softgait_rt::executor::Executor;
use softgait_rt::ring::{Producer, ring};
use softgait_rt::run::{LatencyHistogram, LoopParts, RtOutcome, RtSettings, run_loop};
use softgait_rt::slot::{Take, slot};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;
use tracing::{info, warn};

/// The real-time thread: it returns the loop's latency histogram, or None when it did not start.
type RtHandle = JoinHandle<Option<Box<LatencyHistogram>>>;

/// The ring of loop events to the supervisor.
const EVENTS: usize = 4096;

/// Why the daemon did not start. The texts are the log's.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("installing the signal handlers")]
    Signals(#[source] std::io::Error),
    #[error("starting the supervisor")]
    Supervisor(#[source] SupervisorError),
    /// The error names the socket.
    #[error(transparent)]
    Control(#[from] super::control::ControlError),
    #[error("starting the {thread} thread")]
    Spawn {
        thread: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// The real-time thread could not open the bus (the loop never ran).
    #[error("CAN bus {interface}: {source}")]
    Can {
        interface: String,
        #[source]
        source: CanError,
    },
    /// The real-time thread could not open the pose service (the loop never ran).
    #[error("pose service {service}: {source}")]
    Pose {
        service: String,
        #[source]
        source: PoseError,
    },
    #[error("the real-time thread died while starting")]
    RtDied,
}

/// Why the daemon's stop was not clean.
#[derive(Debug, thiserror::Error)]
pub enum StopError {
    #[error("the supervisor thread panicked: {0}")]
    SupervisorPanicked(String),
    #[error("the real-time thread panicked: {0}")]
    RtPanicked(String),
    #[error("the real-time thread did not start")]
    RtNotStarted,
}

/// SIGTERM/SIGINT set the returned flag, the loop's own stop flag: the loop sees it on its next
/// tick and writes the safe state, so every channel is at zero within one tick of the signal.
pub fn stop_on_signals() -> Result<Arc<AtomicBool>, StartError> {
    let stop_loop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop_loop)).map_err(StartError::Signals)?;
    }
    Ok(stop_loop)
}

/// The running daemon: its two threads and what the main thread watches.
pub struct Daemon {
    cfg: Config,
    stats: Arc<LoopStats>,
    stop_loop: Arc<AtomicBool>,
    stop_sup: Arc<AtomicBool>,
    rt: RtHandle,
    sv: JoinHandle<Supervisor>,
}

impl Daemon {
    /// Builds the supervisor, binds the control socket, starts the real-time thread (which opens
    /// the hardware) and waits until its loop runs, then starts the supervisor's thread.
    /// `stop_loop` is [`stop_on_signals`]'s flag.
    pub fn start(cfg: Config, stop_loop: Arc<AtomicBool>) -> Result<Daemon, StartError> {
        let sup = Supervisor::new(cfg.clone()).map_err(StartError::Supervisor)?;
        let control = ControlServer::bind(&cfg.control.socket)?;
        let stats = Arc::new(LoopStats::default());
        let (offer, take) = slot();
        let (tx, rx) = ring::<_, EVENTS>();
        let (rt, outcome) = spawn_rt(&cfg, &stats, &stop_loop, take, tx)?;
        // The loop's CPU is the loop's: once the loop is pinned there, this thread, and the
        // supervisor's and the socket's that start from here on, run on the others.
        if let Some(cpu) = cfg.rt.cpu.filter(|_| outcome.pinned) {
            match crate::rt::keep_off_the_loop_cpu(cpu) {
                Housekeeping::Moved(cpus) => {
                    info!(
                        ?cpus,
                        "the daemon's other threads run off the loop's CPU {cpu}"
                    )
                }
                Housekeeping::OnlyCpu => {
                    info!("CPU {cpu} is the only one allowed: the loop shares it")
                }
                Housekeeping::AlreadyOff => {}
                Housekeeping::Failed(e) => {
                    warn!("the daemon's other threads share the loop's CPU {cpu}: {e}")
                }
            }
        }
        let stop_sup = Arc::new(AtomicBool::new(false));
        let sv = {
            let (stats, stop) = (Arc::clone(&stats), Arc::clone(&stop_sup));
            std::thread::Builder::new()
                .name("softgait-supervisor".into())
                .spawn(move || run_thread(sup, rx, offer, Some(control), stats, stop, 5))
                .map_err(|source| StartError::Spawn {
                    thread: "supervisor",
                    source,
                })?
        };
        Ok(Daemon {
            cfg,
            stats,
            stop_loop,
            stop_sup,
            rt,
            sv,
        })
    }

    /// The main thread's work until a signal sets the stop flag or a thread ends: says
    /// `READY=1`, pings the watchdog while the loop makes progress, logs the CAN controller's
    /// state and the pose publishers' comings and goings. A thread that ended stops the loop.
    pub fn watch(&self, notifier: &Notifier, watchdog: Option<Duration>) {
        let (cfg, stats) = (&self.cfg, &self.stats);
        let mut poses = PoseWatch::new(cfg);
        if let Err(e) = notifier.notify("READY=1") {
            warn!("{e}");
        }
        let now_ns = crate::rt::monotonic_ns;
        let mut pinger = WatchdogPinger::new(
            watchdog,
            cfg.period_ns(),
            now_ns(),
            stats.ticks.load(Ordering::Relaxed),
        );
        let mut bus = BusWatch::default();
        while !self.stop_loop.load(Ordering::Acquire) {
            std::thread::sleep(Duration::from_millis(20));
            if self.rt.is_finished() || self.sv.is_finished() {
                let which = if self.rt.is_finished() {
                    "the real-time"
                } else {
                    "the supervisor"
                };
                tracing::error!(
                    "{which} thread ended unexpectedly: every channel to zero, stopping"
                );
                self.stop_loop.store(true, Ordering::Release);
                break;
            }
            pinger.poll(notifier, now_ns(), stats.ticks.load(Ordering::Relaxed));
            bus.check(&stats.io, &cfg.bus.interface);
            poses.check(&stats.io);
        }
    }

    /// Stops the loop (every channel to zero, the boards stopped), then the supervisor (the
    /// rewards saved), and logs the loop's figures.
    pub fn stop(self, notifier: &Notifier) -> Result<(), StopError> {
        info!("stopping: every channel to zero, boards stopped, rewards saved");
        let _ = notifier.notify("STOPPING=1");
        self.stop_loop.store(true, Ordering::Release);
        let loop_result = self.rt.join();
        self.stop_sup.store(true, Ordering::Release);
        let sup = self
            .sv
            .join()
            .map_err(|p| StopError::SupervisorPanicked(panic_message(p.as_ref())))?;
        let hist = loop_result
            .map_err(|p| StopError::RtPanicked(panic_message(p.as_ref())))?
            .ok_or(StopError::RtNotStarted)?;
        info!(
            ticks = hist.count(),
            p99_us = hist.quantile_us(0.99),
            max_us = hist.max_ns() as f64 / 1e3,
            overruns = self.stats.overruns.load(Ordering::Relaxed),
            observations = sup.status().observations,
            "softgaitd stopped"
        );
        Ok(())
    }
}

/// Starts the real-time thread and waits until its loop runs (its scheduling refusals logged)
/// or it could not open the hardware. The thread builds its IO itself: iceoryx2 ports are not
/// Send. It returns the loop's latency histogram, or None when it did not start; beside its
/// handle, what of its scheduling the thread got.
fn spawn_rt(
    cfg: &Config,
    stats: &Arc<LoopStats>,
    stop_loop: &Arc<AtomicBool>,
    take: Take<softgait_rt::program::GaitProgram>,
    tx: Producer<LoopEvent, EVENTS>,
) -> Result<(RtHandle, RtOutcome), StartError> {
    let pose_cfg = PoseServiceConfig {
        service: cfg.pose.service.clone(),
        iceoryx2_config: cfg.pose.iceoryx2_config.clone(),
        node_name: "softgaitd".into(),
    };
    let max_age = Duration::from_millis(u64::from(cfg.pose.stale_ms));
    let validation = PoseValidation {
        max_age,
        max_speed: Some(cfg.pose.max_speed),
        // Ten stale times: a camera stalled by a loaded machine keeps the robot (an attacker's
        // plausible poses took it in the guest when the claim was one stale time).
        source_claim: max_age * 10,
        ..PoseValidation::default()
    };
    let period_ns = cfg.period_ns();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<RtOutcome, StartError>>();
    let rt = {
        let (cfg, stats, stop) = (cfg.clone(), Arc::clone(stats), Arc::clone(stop_loop));
        std::thread::Builder::new()
            .name("softgait-rt".into())
            .spawn(move || {
                let made = (|| -> Result<RobotIo, StartError> {
                    let can = CanHardware::open(&cfg, Arc::clone(&stats.io)).map_err(|source| {
                        StartError::Can {
                            interface: cfg.bus.interface.clone(),
                            source,
                        }
                    })?;
                    let sub = PoseSubscriber::new(&pose_cfg, validation).map_err(|source| {
                        StartError::Pose {
                            service: cfg.pose.service.clone(),
                            source,
                        }
                    })?;
                    Ok(RobotIo {
                        can,
                        vision: VisionSource::new(sub, Arc::clone(&stats.io)),
                    })
                })();
                let io = match made {
                    Ok(io) => io,
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return None;
                    }
                };
                let parts = LoopParts {
                    executor: Executor::new((&cfg).into()),
                    io,
                    gaits: take,
                    events: tx,
                };
                // Priority, affinity and locked memory now, so that refusals are logged at once.
                let _ = ready_tx.send(Ok(RtSettings::from(&cfg).apply()));
                let (mut parts, _, hist) =
                    run_loop(RtSettings::default(), period_ns, parts, &stats, &stop);
                // The loop wrote the safe state; say it once more and stop the boards.
                parts.io.can.shut_down();
                Some(hist)
            })
            .map_err(|source| StartError::Spawn {
                thread: "real-time",
                source,
            })?
    };
    match ready_rx.recv() {
        Ok(Ok(outcome)) => {
            for w in &outcome.warnings {
                warn!("{w}");
            }
            Ok((rt, outcome))
        }
        Ok(Err(e)) => {
            let _ = rt.join();
            Err(e)
        }
        Err(_) => Err(StartError::RtDied),
    }
}
