//! softgaitd: the gait daemon.
//!
//! `--config FILE` runs the robot: the real-time loop thread (CAN boards + iceoryx2 poses ->
//! executor), the supervisor thread (learning, drift, re-planning, control socket), and this main
//! thread (signals, sd_notify and the watchdog, the pose publishers' liveness): the steps are
//! `softgait::service::daemon`'s. `--check-config` validates a config, `--bench-loop` measures the
//! bare loop.

use clap::Parser;
use softgait::config::Config;
use softgait::rt::bench_report_json;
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

    /// Print this man page, softgaitd(8), as roff and exit (the README's install steps).
    #[arg(long, conflicts_with_all = ["check_config", "bench_loop", "config"])]
    man: bool,
}

/// softgaitd(8): section 8, a system daemon.
fn man_page() -> std::io::Result<Vec<u8>> {
    use clap::CommandFactory;
    let mut page = Vec::new();
    clap_mangen::Man::new(Args::command())
        .section("8")
        .render(&mut page)?;
    Ok(page)
}

fn main() -> ExitCode {
    let args = Args::parse();
    if args.man {
        use std::io::Write;
        // Rendered first, then written: a failed write (a closed stdout) is an error, said.
        let written = man_page().and_then(|page| std::io::stdout().write_all(&page));
        return match written {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("softgaitd: --man: {e}");
                ExitCode::from(1)
            }
        };
    }
    if let Some(path) = &args.check_config {
        return check_config(path);
    }
    if let Some(seconds) = args.bench_loop {
        return bench(seconds, &args);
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
    eprintln!("softgaitd: give --config FILE, --check-config FILE, --bench-loop SECONDS or --man");
    ExitCode::from(2)
}

/// `--check-config FILE`: 0 when the daemon would start with it.
fn check_config(path: &std::path::Path) -> ExitCode {
    match Config::load_for_daemon(path) {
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
    }
}

/// `--bench-loop SECONDS`: the bare loop's figures.
fn bench(seconds: f64, args: &Args) -> ExitCode {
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
    ExitCode::SUCCESS
}

/// tracing to journald with priorities and fields when stderr is the journal, else to stderr
/// (softgait::service::log). The ILP solver's per-solve chatter is filtered out.
fn init_tracing() {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_env("SOFTGAIT_LOG")
        .unwrap_or_else(|_| EnvFilter::new("info"))
        .add_directive("microlp=warn".parse().expect("static directive"))
        .add_directive("good_lp=warn".parse().expect("static directive"));
    if let (_, Some(e)) = softgait::service::log::init(filter) {
        tracing::warn!(
            error = %e,
            "journald's socket cannot be reached: logging as text to the journal's stream"
        );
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

/// The daemon: see the module docs. Each step's error is logged as the process's last line.
fn run(path: &std::path::Path) -> anyhow::Result<()> {
    use softgait::service::daemon::{Daemon, StartError, stop_on_signals};
    use softgait::service::notify::{Notifier, watchdog_interval};

    // The same checks as --check-config, so that a config it passes does start.
    let cfg = Config::load_for_daemon(path).map_err(|e| anyhow::anyhow!("{e}"))?;
    let stop_loop = stop_on_signals()?;
    let notifier = Notifier::from_env()?;
    let watchdog = watchdog_interval();
    let daemon = match Daemon::start(cfg.clone(), stop_loop) {
        Ok(d) => d,
        // What the real-time thread could not open is one line (its cause is in the text).
        Err(e @ (StartError::Can { .. } | StartError::Pose { .. } | StartError::RtDied)) => {
            anyhow::bail!("{e}")
        }
        Err(e) => return Err(e.into()),
    };
    tracing::info!(
        config = %path.display(),
        interface = %cfg.bus.interface,
        limbs = cfg.limbs.len(),
        rate_hz = cfg.rt.rate_hz,
        socket = %cfg.control.socket.display(),
        "softgaitd running"
    );
    daemon.watch(&notifier, watchdog);
    daemon.stop(&notifier)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    #[test]
    fn every_option_has_help() {
        let cmd = super::Args::command();
        cmd.clone().debug_assert();
        let bare: Vec<_> = cmd
            .get_arguments()
            .filter(|a| !a.is_hide_set() && a.get_help().is_none())
            .map(|a| a.get_id().to_string())
            .collect();
        assert_eq!(bare, Vec::<String>::new());
    }

    #[test]
    fn the_man_page_is_section_8_and_names_every_option() {
        let page = String::from_utf8(super::man_page().unwrap()).unwrap();
        assert!(
            page.starts_with(".ie") || page.contains(".TH softgaitd 8"),
            "{page}"
        );
        assert!(page.contains(".TH softgaitd 8"), "{}", &page[..200]);
        for option in ["config", "check\\-config", "bench\\-loop", "man"] {
            assert!(
                page.contains(&format!("\\-\\-{option}")),
                "--{option} missing"
            );
        }
    }
}
