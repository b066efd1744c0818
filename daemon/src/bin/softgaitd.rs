//! softgaitd: the gait daemon.
//!
//! `--config FILE` runs the robot: the real-time loop thread (CAN boards + iceoryx2 poses ->
//! executor), the supervisor thread (learning, drift, re-planning, control socket), and this main
//! thread (signals, sd_notify and the watchdog, the pose publishers' liveness). `--check-config`
//! validates a config, `--bench-loop` measures the bare loop.

use clap::Parser;
use softgait::config::Config;
use softgait::rt::bench_report_json;
use softgait::service::notify::{WatchdogDecision, WatchdogGate};
use softgait_rt::run::{RtSettings, bench_loop};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(name = "softgaitd", version, about = "The softgait gait daemon")]
struct Args {
    /// Validate a config file and exit (0 when valid; errors name key and line), with the
    /// daemon's own start-up checks of the files it names (prior, state dir, socket path).
    #[arg(long, value_name = "FILE", conflicts_with_all = ["bench_loop", "config"])]
    check_config: Option<PathBuf>,

    /// Run the bare real-time loop for SECONDS and print its wake-up latency.
    #[arg(long, value_name = "SECONDS", conflicts_with = "config")]
    bench_loop: Option<f64>,

    /// Loop rate for --bench-loop.
    #[arg(
        long,
        value_name = "HZ",
        default_value_t = 1000,
        requires = "bench_loop"
    )]
    rate: u32,

    /// SCHED_FIFO priority for --bench-loop (1..=99).
    #[arg(long, value_name = "P", requires = "bench_loop", value_parser = clap::value_parser!(u8).range(1..=99))]
    priority: Option<u8>,

    /// Pin the --bench-loop thread to this CPU.
    #[arg(long, value_name = "C", requires = "bench_loop")]
    cpu: Option<usize>,

    /// Let CPUs enter deep idle states during --bench-loop (by default /dev/cpu_dma_latency is
    /// held at 0, as cyclictest does).
    #[arg(long, requires = "bench_loop")]
    deep_idle: bool,

    /// Also write the --bench-loop latency histogram here, in cyclictest's --histfile format.
    #[arg(long, value_name = "PATH", requires = "bench_loop")]
    histfile: Option<PathBuf>,

    /// Print --bench-loop figures as one JSON object.
    #[arg(long, requires = "bench_loop")]
    json: bool,

    /// Run the daemon with this config.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    if let Some(path) = args.check_config {
        return match Config::load_for_daemon(&path) {
            Ok(c) => {
                println!(
                    "{}: ok ({} limbs on {}, {} Hz, task {})",
                    path.display(),
                    c.limbs.len(),
                    c.bus.interface,
                    c.rt.rate_hz,
                    c.task.objective
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("softgaitd: {e}");
                ExitCode::from(1)
            }
        };
    }
    if let Some(seconds) = args.bench_loop {
        if !(seconds.is_finite() && seconds > 0.0) {
            eprintln!("softgaitd: --bench-loop SECONDS must be a positive number");
            return ExitCode::from(2);
        }
        if !(1..=100_000).contains(&args.rate) {
            eprintln!("softgaitd: --rate must be 1..=100000 Hz");
            return ExitCode::from(2);
        }
        let settings = RtSettings {
            priority: args.priority,
            cpu: args.cpu,
            lock_memory: true,
            no_deep_idle: !args.deep_idle,
        };
        let r = bench_loop(seconds, args.rate, settings);
        for w in &r.warnings {
            eprintln!("softgaitd: warning: {w}");
        }
        if let Some(path) = &args.histfile
            && let Err(e) = std::fs::write(path, &r.histogram)
        {
            eprintln!("softgaitd: {}: {e}", path.display());
            return ExitCode::from(1);
        }
        if args.json {
            match serde_json::to_string(&bench_report_json(&r)) {
                Ok(s) => println!("{s}"),
                Err(e) => {
                    eprintln!("softgaitd: {e}");
                    return ExitCode::from(1);
                }
            }
        } else {
            println!(
                "{} ticks at {} Hz: wake-up latency p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us, \
                 max {:.1} us; {} overruns; CPU {:.2} %, RSS {} KiB",
                r.ticks,
                r.rate_hz,
                r.p50_us,
                r.p99_us,
                r.p999_us,
                r.max_us,
                r.overruns,
                r.cpu_percent,
                r.rss_kib
            );
        }
        return ExitCode::SUCCESS;
    }
    if let Some(path) = &args.config {
        init_tracing();
        return match run(path) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                tracing::error!("{e:#}");
                ExitCode::from(1)
            }
        };
    }
    eprintln!("softgaitd: give --config FILE, --check-config FILE or --bench-loop SECONDS");
    ExitCode::from(2)
}

/// tracing to stderr; under journald (`$JOURNAL_STREAM`) without timestamps or colours, which
/// journald adds or does not want; colours only on a terminal (a log file gets plain text). The
/// ILP solver's per-solve chatter is filtered out.
fn init_tracing() {
    use std::io::IsTerminal;
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_env("SOFTGAIT_LOG")
        .unwrap_or_else(|_| EnvFilter::new("info"))
        .add_directive("microlp=warn".parse().expect("static directive"))
        .add_directive("good_lp=warn".parse().expect("static directive"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal());
    if std::env::var_os("JOURNAL_STREAM").is_some() {
        builder.without_time().with_ansi(false).init();
    } else {
        builder.init();
    }
    // A panic on any thread is logged like every other error, with the thread and the place
    // (the default hook's line would bypass the log's format and filters). The main thread
    // then sees the thread gone, stops the loop (every channel to zero) and exits non-zero.
    std::panic::set_hook(Box::new(|info| {
        let thread = std::thread::current();
        tracing::error!(
            thread = thread.name().unwrap_or("unnamed"),
            at = %info.location().map_or_else(|| "?".to_string(), |l| l.to_string()),
            "panic: {}",
            softgait::supervisor::panic_message(info.payload())
        );
    }));
}

/// The daemon: see the module docs.
fn run(path: &std::path::Path) -> anyhow::Result<()> {
    use anyhow::Context;
    use softgait::io::{CanHardware, RobotIo, VisionSource};
    use softgait::pose::{PoseMonitor, PoseServiceConfig, PoseSubscriber, PoseValidation};
    use softgait::rt::LoopStats;
    use softgait::service::control::ControlServer;
    use softgait::service::threads::run_thread;
    use softgait::service::watch::{
        BusWatch, PublisherChange, PublisherWatch, pose_cfg_for_monitor,
    };
    use softgait::supervisor::Supervisor;
    use softgait_rt::executor::Executor;
    use softgait_rt::ring::ring;
    use softgait_rt::run::{LoopParts, RtSettings, run_loop};
    use softgait_rt::slot::slot;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::time::{Duration, Instant};
    use tracing::{info, warn};

    // The same checks as --check-config, so that a config it passes does start.
    let cfg = Config::load_for_daemon(path).map_err(|e| anyhow::anyhow!("{e}"))?;
    // SIGTERM/SIGINT set the loop's own stop flag: the loop sees it on its next tick and writes
    // the safe state, so every channel is at zero within one tick of the signal.
    let stop_loop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop_loop))
            .context("installing the signal handlers")?;
    }
    let notifier = softgait::service::notify::Notifier::from_env()?;
    let watchdog = softgait::service::notify::watchdog_interval();

    let sup = Supervisor::new(cfg.clone()).context("starting the supervisor")?;
    // The error names the socket.
    let control = ControlServer::bind(&cfg.control.socket)?;
    let stats = Arc::new(LoopStats::default());
    let (offer, take) = slot();
    let (tx, rx) = ring::<_, 4096>();
    let pose_cfg = PoseServiceConfig {
        service: cfg.pose.service.clone(),
        iceoryx2_config: cfg.pose.iceoryx2_config.clone(),
        node_name: "softgaitd".into(),
    };
    let validation = PoseValidation {
        max_age: Duration::from_millis(u64::from(cfg.pose.stale_ms)),
        max_speed: Some(cfg.pose.max_speed),
        ..PoseValidation::default()
    };
    let period_ns = softgait_rt::clock::period_ns(cfg.rt.rate_hz);

    // The loop thread builds its IO itself: iceoryx2 ports are not Send.
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<Vec<String>, String>>();
    let rt = {
        let (cfg, stats, stop) = (cfg.clone(), Arc::clone(&stats), Arc::clone(&stop_loop));
        std::thread::Builder::new()
            .name("softgait-rt".into())
            .spawn(move || {
                let made = (|| -> Result<RobotIo, String> {
                    let can = CanHardware::open(&cfg, Arc::clone(&stats.io))
                        .map_err(|e| format!("CAN bus {}: {e}", cfg.bus.interface))?;
                    let sub = PoseSubscriber::new(&pose_cfg, validation)
                        .map_err(|e| format!("pose service {}: {e}", cfg.pose.service))?;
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
                let outcome = RtSettings::from(&cfg).apply();
                let _ = ready_tx.send(Ok(outcome.warnings));
                let (mut parts, _, hist) =
                    run_loop(RtSettings::default(), period_ns, parts, &stats, &stop);
                // The loop wrote the safe state; say it once more and stop the boards.
                parts.io.can.shut_down();
                Some(hist)
            })
            .context("starting the real-time thread")?
    };
    match ready_rx.recv() {
        Ok(Ok(warnings)) => {
            for w in warnings {
                warn!("{w}");
            }
        }
        Ok(Err(e)) => {
            let _ = rt.join();
            anyhow::bail!(e);
        }
        Err(_) => anyhow::bail!("the real-time thread died while starting"),
    }

    let stop_sup = Arc::new(AtomicBool::new(false));
    let sv = {
        let (stats, stop) = (Arc::clone(&stats), Arc::clone(&stop_sup));
        std::thread::Builder::new()
            .name("softgait-supervisor".into())
            .spawn(move || run_thread(sup, rx, offer, Some(control), stats, stop, 5))
            .context("starting the supervisor thread")?
    };
    info!(
        config = %path.display(),
        interface = %cfg.bus.interface,
        limbs = cfg.limbs.len(),
        rate_hz = cfg.rt.rate_hz,
        socket = %cfg.control.socket.display(),
        "softgaitd running"
    );

    // The pose publishers' liveness: iceoryx2 reports no dead publisher, so look (off the loop).
    let monitor = match PoseMonitor::new(&pose_cfg_for_monitor(&cfg)) {
        Ok(m) => Some(m),
        Err(e) => {
            warn!("pose publisher monitor unavailable: {e}");
            None
        }
    };
    if let Err(e) = notifier.notify("READY=1") {
        warn!("{e}");
    }
    let now_ns = softgait::rt::monotonic_ns;
    let mut gate = watchdog
        .map(|w| WatchdogGate::new(w, period_ns, now_ns(), stats.ticks.load(Ordering::Relaxed)));
    let mut last_check = Instant::now() - Duration::from_secs(10);
    let mut publishers = PublisherWatch::default();
    let mut bus = BusWatch::default();
    let mut check_failing = false;
    let mut notify_failing = false;
    while !stop_loop.load(Ordering::Acquire) {
        std::thread::sleep(Duration::from_millis(20));
        if rt.is_finished() || sv.is_finished() {
            let which = if rt.is_finished() {
                "the real-time"
            } else {
                "the supervisor"
            };
            tracing::error!("{which} thread ended unexpectedly: every channel to zero, stopping");
            stop_loop.store(true, Ordering::Release);
            break;
        }
        // Ping only while the loop makes progress: a stuck loop lets systemd act.
        if let Some(g) = gate.as_mut() {
            match g.poll(now_ns(), stats.ticks.load(Ordering::Relaxed)) {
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
                        Err(e) if !notify_failing => {
                            warn!("{e}");
                            notify_failing = true;
                        }
                        Err(_) => {}
                        Ok(()) => notify_failing = false,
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
        bus.check(&stats.io, &cfg.bus.interface);
        if let Some(m) = &monitor
            && last_check.elapsed() >= Duration::from_secs(1)
        {
            last_check = Instant::now();
            let mut nodes = Vec::new();
            match m.check_publisher_nodes(|n| nodes.push(n)) {
                Ok(h) => {
                    stats
                        .io
                        .pose_publishers_alive
                        .store(h.alive_publishers as u64, Ordering::Relaxed);
                    stats
                        .io
                        .pose_publishers_dead
                        .store(h.dead_publishers as u64, Ordering::Relaxed);
                    for change in publishers.update(&nodes) {
                        match change {
                            PublisherChange::Gone { name, id, died } => {
                                let how = if died { "died" } else { "left" };
                                let id = format!("{id:x}");
                                let alive = h.alive_publishers;
                                if alive == 0 {
                                    warn!(
                                        node = %name, id, how, alive_publishers = alive,
                                        "a pose publisher died or left; walking open-loop until \
                                         poses return"
                                    );
                                } else {
                                    warn!(
                                        node = %name, id, how, alive_publishers = alive,
                                        "a pose publisher died or left; others still publish"
                                    );
                                }
                            }
                            PublisherChange::Live { name, id } => info!(
                                node = %name,
                                id = %format_args!("{id:x}"),
                                alive_publishers = h.alive_publishers,
                                "a pose publisher is live"
                            ),
                        }
                    }
                }
                Err(e) => {
                    // Once until a check succeeds again, not every second.
                    if !check_failing {
                        warn!("checking the pose publishers: {e}");
                    }
                    check_failing = true;
                    continue;
                }
            }
            check_failing = false;
        }
    }
    info!("stopping: every channel to zero, boards stopped, rewards saved");
    let _ = notifier.notify("STOPPING=1");
    stop_loop.store(true, Ordering::Release);
    let loop_result = rt.join();
    stop_sup.store(true, Ordering::Release);
    let sup = sv.join().map_err(|p| {
        anyhow::anyhow!(
            "the supervisor thread panicked: {}",
            softgait::supervisor::panic_message(p.as_ref())
        )
    })?;
    let hist = loop_result
        .map_err(|p| {
            anyhow::anyhow!(
                "the real-time thread panicked: {}",
                softgait::supervisor::panic_message(p.as_ref())
            )
        })?
        .context("the real-time thread did not start")?;
    info!(
        ticks = hist.count(),
        p99_us = hist.quantile_us(0.99),
        max_us = hist.max_ns() as f64 / 1e3,
        overruns = stats.overruns.load(Ordering::Relaxed),
        observations = sup.status().observations,
        "softgaitd stopped"
    );
    Ok(())
}
