//! pose_probe: the Rust end of the cross-language pose tests and the latency benchmark.
//!
//! `pose_probe layout` prints Pose's type name, size, alignment and field offsets as JSON;
//! `pose_probe receive` subscribes and prints one JSON line per sample, then statistics;
//! `pose_probe publish` publishes poses for a Python subscriber; `pose_probe health` prints
//! what `PoseSubscriber::check_publishers` finds. The Python tests in vision-bridge/tests run it.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use serde_json::json;
use softgait::pose::{
    POSE_TYPE_NAME, Pose, PoseMonitor, PosePublisher, PoseServiceConfig, PoseSubscriber,
    PoseValidation, ServiceSettings, flags, monotonic_now_ns, pose_layout,
};

#[derive(Parser)]
#[command(about = "Rust end of the softgait pose service, for tests and benchmarks")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args)]
struct ServiceArgs {
    /// iceoryx2 service name.
    #[arg(long, default_value = softgait::pose::DEFAULT_SERVICE)]
    service: String,
    /// iceoryx2 config file.
    #[arg(long)]
    iceoryx2_config: Option<PathBuf>,
}

impl ServiceArgs {
    fn config(&self, node_name: &str) -> PoseServiceConfig {
        PoseServiceConfig {
            service: self.service.clone(),
            iceoryx2_config: self.iceoryx2_config.clone(),
            node_name: node_name.to_string(),
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// Print the Pose layout as JSON.
    Layout,
    /// Receive poses and print them as JSON lines.
    Receive {
        #[command(flatten)]
        service: ServiceArgs,
        /// Stop after this many samples.
        #[arg(long, default_value_t = 1)]
        count: u64,
        /// Give up after this long without reaching --count.
        #[arg(long, default_value_t = 10_000)]
        timeout_ms: u64,
        /// Busy-poll instead of sleeping on the event service.
        #[arg(long)]
        spin: bool,
        /// Print only the final statistics, not every sample.
        #[arg(long)]
        quiet: bool,
        /// Poses older than this are stale.
        #[arg(long, default_value_t = 500)]
        max_age_ms: u64,
    },
    /// Publish poses (x = i, y = 2i, theta = 0.01 i).
    Publish {
        #[command(flatten)]
        service: ServiceArgs,
        #[arg(long, default_value_t = 10)]
        count: u64,
        #[arg(long, default_value_t = 100.0)]
        rate_hz: f64,
        /// Wait this long for a subscriber before publishing.
        #[arg(long, default_value_t = 10_000)]
        wait_subscriber_ms: u64,
    },
    /// Print the publishers' health (and clean up dead nodes).
    Health {
        #[command(flatten)]
        service: ServiceArgs,
    },
    /// Stay subscribed like the daemon: drain poses, check the publishers every interval and
    /// print a JSON line whenever the health changes.
    Watch {
        #[command(flatten)]
        service: ServiceArgs,
        #[arg(long, default_value_t = 10_000)]
        duration_ms: u64,
        #[arg(long, default_value_t = 100)]
        interval_ms: u64,
    },
}

fn pose_json(p: &Pose) -> serde_json::Value {
    json!({
        "capture_ns": p.capture_ns, "publish_ns": p.publish_ns, "sequence": p.sequence,
        "x": p.x, "y": p.y, "theta": p.theta, "quality": p.quality, "flags": p.flags,
        "source_id": p.source_id, "reserved": p.reserved,
    })
}

fn percentile(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let rank = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted[rank.min(sorted.len() - 1)]
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    // "No config file was loaded" and the like would drown the JSON; IOX2_LOG_LEVEL overrides.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    match cli.command {
        Command::Layout => {
            let fields: Vec<_> = pose_layout()
                .iter()
                .map(|(name, offset, size)| json!({"name": name, "offset": offset, "size": size}))
                .collect();
            let s = ServiceSettings::DEFAULT;
            println!(
                "{}",
                json!({
                    "type_name": POSE_TYPE_NAME,
                    "size": core::mem::size_of::<Pose>(),
                    "alignment": core::mem::align_of::<Pose>(),
                    "fields": fields,
                    "flags": {"VALID": flags::VALID, "SIMULATED": flags::SIMULATED},
                    "settings": {
                        "subscriber_max_buffer_size": s.subscriber_max_buffer_size,
                        "history_size": s.history_size,
                        "max_publishers": s.max_publishers,
                        "max_subscribers": s.max_subscribers,
                        "max_nodes": s.max_nodes,
                        "max_notifiers": s.max_notifiers,
                        "max_listeners": s.max_listeners,
                    },
                })
            );
        }
        Command::Receive {
            service,
            count,
            timeout_ms,
            spin,
            quiet,
            max_age_ms,
        } => {
            let validation = PoseValidation {
                max_age: Duration::from_millis(max_age_ms),
                ..PoseValidation::default()
            };
            let mut subscriber = PoseSubscriber::new(&service.config("pose-probe"), validation)
                .context("cannot subscribe")?;
            println!("{}", json!({"ready": true}));
            let deadline = Instant::now() + Duration::from_millis(timeout_ms);
            let mut latencies = Vec::with_capacity(count as usize);
            let mut seen = 0u64;
            // Lost frames (sequence gaps) count too: the publisher sent `count` in all.
            while seen + subscriber.stats().frames_lost < count && Instant::now() < deadline {
                if !spin {
                    subscriber
                        .wait(Duration::from_millis(50))
                        .context("cannot wait")?;
                }
                let now = monotonic_now_ns();
                subscriber
                    .drain(now, |verdict| {
                        seen += 1;
                        match verdict {
                            Ok(p) => {
                                latencies.push(now.saturating_sub(p.publish_ns));
                                if !quiet {
                                    println!(
                                        "{}",
                                        json!({"ok": true, "receive_ns": now, "pose": pose_json(&p)})
                                    );
                                }
                            }
                            Err(e) => {
                                if !quiet {
                                    println!(
                                        "{}",
                                        json!({"ok": false, "rejection": format!("{e:?}"), "message": e.to_string()})
                                    );
                                }
                            }
                        }
                    })
                    .context("cannot drain")?;
            }
            latencies.sort_unstable();
            let st = subscriber.stats();
            println!(
                "{}",
                json!({
                    "stats": {
                        "received": st.received, "accepted": st.accepted,
                        "malformed": st.malformed, "not_detected": st.not_detected,
                        "non_monotonic": st.non_monotonic, "stale": st.stale,
                        "frames_lost": st.frames_lost, "publisher_restarts": st.publisher_restarts,
                    },
                    "latency_ns": {
                        "count": latencies.len(),
                        "median": percentile(&latencies, 0.5),
                        "p99": percentile(&latencies, 0.99),
                        "p999": percentile(&latencies, 0.999),
                        "max": latencies.last().copied().unwrap_or(0),
                    },
                })
            );
            if seen + subscriber.stats().frames_lost < count {
                bail!("received {seen} of {count} samples within {timeout_ms} ms");
            }
        }
        Command::Publish {
            service,
            count,
            rate_hz,
            wait_subscriber_ms,
        } => {
            if !(rate_hz > 0.0 && rate_hz.is_finite()) {
                bail!("--rate-hz must be a positive number, got {rate_hz}");
            }
            let mut publisher =
                PosePublisher::new(&service.config("pose-probe")).context("cannot publish")?;
            let deadline = Instant::now() + Duration::from_millis(wait_subscriber_ms);
            while publisher.subscriber_count() == 0 {
                if Instant::now() > deadline {
                    bail!("no subscriber within {wait_subscriber_ms} ms");
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            let period = Duration::from_secs_f64(1.0 / rate_hz);
            let start = Instant::now();
            for i in 0..count {
                let f = i as f64;
                let pose = publisher
                    .publish(
                        monotonic_now_ns(),
                        f,
                        2.0 * f,
                        0.01 * f,
                        0.5,
                        flags::VALID,
                        42,
                    )
                    .context("cannot publish")?;
                println!("{}", json!({"published": pose_json(&pose)}));
                let next = start + period.mul_f64((i + 1) as f64);
                if let Some(wait) = next.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
        }
        Command::Watch {
            service,
            duration_ms,
            interval_ms,
        } => {
            let mut subscriber =
                PoseSubscriber::new(&service.config("pose-probe"), PoseValidation::default())
                    .context("cannot subscribe")?;
            // As in the daemon: the subscriber drains, a separate monitor checks the publishers.
            let monitor =
                PoseMonitor::new(&service.config("pose-monitor")).context("cannot monitor")?;
            println!("{}", json!({"ready": true}));
            let start = Instant::now();
            let end = start + Duration::from_millis(duration_ms);
            let mut last = None;
            let mut removed = 0;
            while Instant::now() < end {
                subscriber.wait(Duration::from_millis(interval_ms))?;
                subscriber.drain(monotonic_now_ns(), |_| {})?;
                let h = monitor.check_publishers()?;
                removed += h.dead_nodes_removed;
                let receiving = subscriber.stats().received > 0;
                let view = (h.alive_publishers, h.dead_publishers, removed, receiving);
                if last != Some(view) {
                    last = Some(view);
                    println!(
                        "{}",
                        json!({
                            "t_ms": start.elapsed().as_millis() as u64,
                            "alive_publishers": h.alive_publishers,
                            "dead_publishers": h.dead_publishers,
                            "dead_nodes_removed": removed,
                            "publishers": subscriber.publisher_count(),
                            "received": subscriber.stats().received,
                        })
                    );
                }
            }
        }
        Command::Health { service } => {
            let monitor = PoseMonitor::new(&service.config("pose-probe"))
                .context("cannot open the service")?;
            let before = monitor.publisher_count();
            let h = monitor
                .check_publishers()
                .context("cannot check publishers")?;
            println!(
                "{}",
                json!({
                    "publishers_before": before,
                    "alive_publishers": h.alive_publishers,
                    "dead_publishers": h.dead_publishers,
                    "dead_nodes_removed": h.dead_nodes_removed,
                    "failed_cleanups": h.failed_cleanups,
                    "publishers_after": monitor.publisher_count(),
                })
            );
        }
    }
    Ok(())
}
