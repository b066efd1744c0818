//! `softgait record`'s command line: where each source is found (a softgaitd config, or each
//! named), then [`super::record`] until SIGINT or SIGTERM.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use super::{RecordError, RecordOptions, record};
use crate::cli_control::DEFAULT_SOCKET;
use crate::cli_exit::Exit;
use crate::pose::{DEFAULT_SERVICE, PoseServiceConfig};

/// Record the robot's run into an MCAP file (Foxglove opens it): poses, every CAN frame raw and
/// decoded, the daemon's events and status. Stops at SIGINT or SIGTERM (or --duration) and
/// completes the file; OUT appears only complete (it is written as OUT.part).
#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    /// The file to write, or a directory to write softgait-YYYYMMDDTHHMMSSZ.mcap in.
    #[arg(value_name = "OUT")]
    pub out: PathBuf,
    /// Take the pose service, the iceoryx2 config, the CAN interface and the control socket
    /// from this softgaitd config (each option below overrides its part).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The daemon's control socket (default: the config's, else /run/softgait/control.sock).
    #[arg(long, value_name = "PATH")]
    pub socket: Option<PathBuf>,
    /// The CAN interface to record (default: the config's bus.interface; none without one).
    #[arg(long, value_name = "IFACE")]
    pub can: Option<String>,
    /// The pose service (default: the config's pose.service, else softgait/pose).
    #[arg(long, value_name = "NAME")]
    pub pose_service: Option<String>,
    /// The iceoryx2 config file the camera and the daemon use (default: the config's).
    #[arg(long, value_name = "FILE")]
    pub iceoryx2_config: Option<PathBuf>,
    /// Do not record the CAN bus.
    #[arg(long)]
    pub no_can: bool,
    /// Do not record poses.
    #[arg(long)]
    pub no_poses: bool,
    /// Do not ask the daemon for its status (no events either).
    #[arg(long)]
    pub no_status: bool,
    /// Seconds between two statuses on /status (the events come from every status the daemon's
    /// watch stream sends).
    #[arg(long, value_name = "SECONDS", default_value_t = 0.5)]
    pub status_interval: f64,
    /// Stop after this many seconds.
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
}

/// Why `softgait record` did not record.
#[derive(Debug, thiserror::Error)]
pub enum RecordCliError {
    #[error("{0}")]
    Usage(String),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error("cannot handle signal {signal}")]
    Signal { signal: i32, source: std::io::Error },
    #[error(transparent)]
    Record(#[from] RecordError),
}

impl RecordCliError {
    /// Its exit code (the README's table).
    pub fn exit(&self) -> Exit {
        match self {
            RecordCliError::Usage(_) => Exit::Usage,
            _ => Exit::Failed,
        }
    }
}

fn seconds(what: &str, s: f64) -> Result<Duration, RecordCliError> {
    Duration::try_from_secs_f64(s)
        .ok()
        .filter(|d| !d.is_zero())
        .ok_or_else(|| {
            RecordCliError::Usage(format!("{what} must be a positive number of seconds"))
        })
}

impl RecordArgs {
    /// The sources, from the options and the config.
    pub fn options(&self) -> Result<RecordOptions, RecordCliError> {
        let cfg = match &self.config {
            Some(c) => Some(crate::config::Config::load(c)?),
            None => None,
        };
        let socket = (!self.no_status).then(|| {
            self.socket
                .clone()
                .or_else(|| cfg.as_ref().map(|c| c.control.socket.clone()))
                .unwrap_or_else(|| PathBuf::from(DEFAULT_SOCKET))
        });
        let can = if self.no_can {
            None
        } else {
            self.can
                .clone()
                .or_else(|| cfg.as_ref().map(|c| c.bus.interface.clone()))
        };
        let pose = (!self.no_poses).then(|| PoseServiceConfig {
            service: self
                .pose_service
                .clone()
                .or_else(|| cfg.as_ref().map(|c| c.pose.service.clone()))
                .unwrap_or_else(|| DEFAULT_SERVICE.to_string()),
            iceoryx2_config: self
                .iceoryx2_config
                .clone()
                .or_else(|| cfg.as_ref().and_then(|c| c.pose.iceoryx2_config.clone())),
            node_name: "softgait-record".into(),
        });
        Ok(RecordOptions {
            out: self.out.clone(),
            socket,
            can,
            pose,
            status_interval: seconds("--status-interval", self.status_interval)?,
            status_timeout: Duration::from_secs(5),
            duration: self
                .duration
                .map(|d| seconds("--duration", d))
                .transpose()?,
        })
    }
}

/// `softgait record`: records until SIGINT/SIGTERM or the duration, then says what it wrote.
pub fn run(args: &RecordArgs) -> Result<(), RecordCliError> {
    let opts = args.options()?;
    if opts.can.is_none() && !args.no_can {
        eprintln!("softgait record: no CAN interface (--can or --config): the bus is not recorded");
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).map_err(|source| {
            RecordCliError::Signal {
                signal: sig,
                source,
            }
        })?;
    }
    let s = record(&opts, &stop)?;
    let mut lost = String::new();
    if s.camera_frames_lost > 0 {
        lost += &format!(" ({} camera frames lost)", s.camera_frames_lost);
    }
    if s.can_frames_lost > 0 {
        lost += &format!(" ({} CAN frames lost)", s.can_frames_lost);
    }
    if s.dropped > 0 {
        lost += &format!(" ({} messages dropped: the disk fell behind)", s.dropped);
    }
    println!(
        "{}: {} poses, {} CAN frames, {} events, {} statuses{lost}",
        s.path.display(),
        s.poses,
        s.can_frames,
        s.events,
        s.statuses,
    );
    Ok(())
}
