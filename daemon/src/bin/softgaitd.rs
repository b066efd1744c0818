//! softgaitd: the gait daemon.
//!
//! What works so far: `--check-config FILE` and `--bench-loop`. Running the robot (`--config`)
//! needs the CAN and pose wiring, which is not done yet; it says so and exits non-zero.

use clap::Parser;
use softgait::config::Config;
use softgait::rt::{RtSettings, bench_loop};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(name = "softgaitd", version, about = "The softgait gait daemon")]
struct Args {
    /// Validate a config file and exit (0 when valid; errors name key and line).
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
        return match Config::load(&path) {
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
            match serde_json::to_string(&r) {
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
    if args.config.is_some() {
        eprintln!(
            "softgaitd: running the robot is not wired yet (CAN bus, pose subscriber and control \
             socket come with a later part of issue 5); use --check-config or --bench-loop"
        );
        return ExitCode::from(2);
    }
    eprintln!("softgaitd: give --config FILE, --check-config FILE or --bench-loop SECONDS");
    ExitCode::from(2)
}
