//! The `softgait` subcommands that talk to a running daemon over its control socket
//! (`status`, `task`, `fault`, `rewards`, `gait`, `graph`, `watch`). The protocol is
//! [`crate::control`]'s: one JSON request line, one JSON reply line.

use serde_json::{Value, json};
use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Where the socket is when neither `--socket` nor `--config` says.
pub const DEFAULT_SOCKET: &str = "/run/softgait/control.sock";
/// Longest reply read: far above any real one (the graph's SVG, the rewards CSV of the largest
/// robot), so that something streaming without a newline is refused, not collected forever.
pub const MAX_REPLY: usize = 32 << 20;
/// How long a whole reply may take by default (a task change waits for its re-plan).
pub const DEFAULT_TIMEOUT_S: f64 = 30.0;

#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(
        "control socket {path}: cannot connect (is softgaitd running? --socket PATH names another)"
    )]
    Connect {
        path: String,
        source: std::io::Error,
    },
    #[error("control socket {path}: {what}")]
    Io { path: String, what: String },
    #[error("the daemon refused: {0}")]
    Refused(String),
    #[error("{0}")]
    Usage(String),
    #[error("cannot write {path}")]
    File {
        path: String,
        source: std::io::Error,
    },
}

/// Where to find the daemon.
#[derive(Debug, Clone, clap::Args)]
pub struct SocketArgs {
    /// The daemon's control socket (default: the config's control.socket, else
    /// /run/softgait/control.sock).
    #[arg(long, value_name = "PATH", global = true)]
    pub socket: Option<PathBuf>,
    /// Take the control socket from this softgaitd config.
    #[arg(long, value_name = "FILE", global = true)]
    pub config: Option<PathBuf>,
    /// Give up when the daemon's whole reply has not come within this many seconds.
    #[arg(long, value_name = "SECONDS", global = true, default_value_t = DEFAULT_TIMEOUT_S)]
    pub timeout: f64,
}

#[derive(Debug, Clone, clap::Subcommand)]
pub enum ControlCommand {
    /// The daemon's state: mode, gait, objective planned vs observed, learning progress, loop
    /// statistics, faults, vision freshness, bus counters.
    Status {
        #[command(flatten)]
        at: SocketArgs,
        /// The whole status as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Change the task (the ILP's objective and bounds); the daemon re-plans and hot-swaps.
    Task {
        #[command(flatten)]
        at: SocketArgs,
        /// +x, -x, +y, -y, +theta, -theta.
        #[arg(long, allow_hyphen_values = true)]
        objective: String,
        /// |J_x| <= E, or LO..HI.
        #[arg(long, value_name = "E|LO..HI", allow_hyphen_values = true)]
        eps_x: Option<String>,
        #[arg(long, value_name = "E|LO..HI", allow_hyphen_values = true)]
        eps_y: Option<String>,
        #[arg(long, value_name = "E|LO..HI", allow_hyphen_values = true)]
        eps_theta: Option<String>,
        /// At most this many transitions per gait period.
        #[arg(long)]
        l_max: Option<u32>,
        /// At most this many seconds per gait period.
        #[arg(long)]
        t_max: Option<f64>,
    },
    /// Mark a limb faulty (stuck relaxed; re-plan without it) or clear it (full graph).
    Fault {
        #[command(flatten)]
        at: SocketArgs,
        /// set or clear.
        action: String,
        /// The limb, 1-based.
        limb: usize,
    },
    /// The learned reward table as CSV (from,to,dx,dy,dtheta).
    Rewards {
        #[command(flatten)]
        at: SocketArgs,
        /// Write it here instead of stdout.
        #[arg(long, short, value_name = "FILE")]
        output: Option<PathBuf>,
    },
    /// The running gait: its walk and strip.
    Gait {
        #[command(flatten)]
        at: SocketArgs,
        #[arg(long)]
        json: bool,
    },
    /// The live graph (allowed arcs, the gait, faulty limbs) as SVG.
    Graph {
        #[command(flatten)]
        at: SocketArgs,
        /// Where to write the SVG.
        #[arg(long, value_name = "FILE")]
        svg: PathBuf,
    },
    /// A live view: the status, refreshed.
    Watch {
        #[command(flatten)]
        at: SocketArgs,
        /// Seconds between refreshes.
        #[arg(long, default_value_t = 1.0)]
        interval: f64,
        /// Stop after this many refreshes (default: until interrupted).
        #[arg(long)]
        count: Option<u64>,
    },
}

impl SocketArgs {
    fn path(&self) -> Result<PathBuf, CliError> {
        if let Some(p) = &self.socket {
            return Ok(p.clone());
        }
        if let Some(c) = &self.config {
            let cfg = crate::config::Config::load(c).map_err(|e| CliError::Usage(e.to_string()))?;
            return Ok(cfg.control.socket);
        }
        Ok(PathBuf::from(DEFAULT_SOCKET))
    }
}

impl SocketArgs {
    fn timeout(&self) -> Result<Duration, CliError> {
        Duration::try_from_secs_f64(self.timeout)
            .ok()
            .filter(|d| !d.is_zero())
            .ok_or_else(|| CliError::Usage("--timeout must be a positive number of seconds".into()))
    }
}

/// Sends one request, returns the reply (an `"ok": false` reply is an error). The reply is
/// read up to its newline, at most [`MAX_REPLY`] bytes and within `timeout` in all.
pub fn request(path: &std::path::Path, req: &Value) -> Result<Value, CliError> {
    request_within(path, req, Duration::from_secs_f64(DEFAULT_TIMEOUT_S))
}

/// [`request`] with its own time limit for the whole reply.
pub fn request_within(
    path: &std::path::Path,
    req: &Value,
    timeout: Duration,
) -> Result<Value, CliError> {
    let shown = path.display().to_string();
    let io = |what: String| CliError::Io {
        path: shown.clone(),
        what,
    };
    let mut s = UnixStream::connect(path).map_err(|source| CliError::Connect {
        path: shown.clone(),
        source,
    })?;
    let deadline = Instant::now() + timeout;
    s.set_write_timeout(Some(timeout))
        .map_err(|e| io(e.to_string()))?;
    let mut line = req.to_string();
    line.push('\n');
    s.write_all(line.as_bytes())
        .map_err(|e| io(format!("sending: {e}")))?;
    let late = || {
        io(format!(
            "no complete reply within {} s",
            timeout.as_secs_f64()
        ))
    };
    let mut reply = Vec::new();
    let mut chunk = vec![0u8; 64 * 1024];
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(late());
        }
        s.set_read_timeout(Some(left))
            .map_err(|e| io(e.to_string()))?;
        match s.read(&mut chunk) {
            Ok(0) if reply.is_empty() => {
                return Err(io("the daemon closed the connection without a reply".into()));
            }
            Ok(0) => return Err(io("the reply ended without a newline".into())),
            Ok(n) => {
                let end = chunk[..n].iter().position(|&b| b == b'\n');
                reply.extend_from_slice(&chunk[..end.unwrap_or(n)]);
                if reply.len() > MAX_REPLY {
                    return Err(io(format!(
                        "the reply is longer than {} MiB without a newline: is this a \
                         softgaitd control socket?",
                        MAX_REPLY >> 20
                    )));
                }
                if end.is_some() {
                    break;
                }
            }
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                return Err(late());
            }
            Err(e) => return Err(io(format!("no reply: {e}"))),
        }
    }
    let v: Value = serde_json::from_slice(&reply).map_err(|e| {
        let shown: String = String::from_utf8_lossy(&reply).chars().take(200).collect();
        io(format!("reply is not JSON ({e}): {shown:?}"))
    })?;
    if v["ok"] == json!(true) {
        Ok(v)
    } else {
        Err(CliError::Refused(
            v["error"].as_str().unwrap_or("no reason given").to_string(),
        ))
    }
}

/// `E` -> E (symmetric), `LO..HI` -> [LO, HI].
fn bound(name: &str, text: &str) -> Result<Value, CliError> {
    let num = |s: &str| {
        s.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| CliError::Usage(format!("--{name}: `{s}` is not a number")))
    };
    Ok(match text.split_once("..") {
        Some((lo, hi)) => json!([num(lo)?, num(hi)?]),
        None => json!(num(text)?),
    })
}

/// Runs one control subcommand; prints its result on stdout.
pub fn run(cmd: ControlCommand) -> Result<(), CliError> {
    match cmd {
        ControlCommand::Status { at, json } => {
            let v = request_within(&at.path()?, &json!({"cmd": "status"}), at.timeout()?)?;
            if json {
                println!("{v}");
            } else {
                print!("{}", render_status(&v));
            }
        }
        ControlCommand::Task {
            at,
            objective,
            eps_x,
            eps_y,
            eps_theta,
            l_max,
            t_max,
        } => {
            let mut task = json!({"objective": objective});
            for (key, val) in [("eps_x", eps_x), ("eps_y", eps_y), ("eps_theta", eps_theta)] {
                if let Some(t) = val {
                    task[key] = bound(key, &t)?;
                }
            }
            if let Some(l) = l_max {
                task["l_max"] = json!(l);
            }
            if let Some(t) = t_max {
                task["t_max"] = json!(t);
            }
            let v = request_within(
                &at.path()?,
                &json!({"cmd": "task", "task": task}),
                at.timeout()?,
            )?;
            if v["superseded"] == json!(true) {
                println!("task superseded: a later task request replaced it before it was planned");
            } else {
                println!("task accepted; {}", plan_line(&v["plan"]));
            }
        }
        ControlCommand::Fault { at, action, limb } => {
            if action != "set" && action != "clear" {
                return Err(CliError::Usage(format!(
                    "fault: `{action}` is not an action: set or clear"
                )));
            }
            let v = request_within(
                &at.path()?,
                &json!({"cmd": "fault", "action": action, "limb": limb}),
                at.timeout()?,
            )?;
            if v["superseded"] == json!(true) {
                println!("fault {action} superseded: a later action for limb {limb} replaced it");
                return Ok(());
            }
            println!(
                "faulty limbs: {}; {}",
                list(&v["faulty_limbs"]),
                plan_line(&v["plan"])
            );
        }
        ControlCommand::Rewards { at, output } => {
            let v = request_within(&at.path()?, &json!({"cmd": "rewards"}), at.timeout()?)?;
            let csv = v["csv"].as_str().unwrap_or_default();
            match output {
                Some(p) => std::fs::write(&p, csv).map_err(|source| CliError::File {
                    path: p.display().to_string(),
                    source,
                })?,
                None => print!("{csv}"),
            }
        }
        ControlCommand::Gait { at, json } => {
            let v = request_within(&at.path()?, &json!({"cmd": "gait"}), at.timeout()?)?;
            if json {
                println!("{v}");
            } else {
                let walk: Vec<&str> = v["walk"]
                    .as_array()
                    .map(|a| a.iter().filter_map(Value::as_str).collect())
                    .unwrap_or_default();
                println!("walk: {}", walk.join(" -> "));
                println!("{}", v["strip"].as_str().unwrap_or_default());
            }
        }
        ControlCommand::Graph { at, svg } => {
            let v = request_within(&at.path()?, &json!({"cmd": "graph"}), at.timeout()?)?;
            std::fs::write(&svg, v["svg"].as_str().unwrap_or_default()).map_err(|source| {
                CliError::File {
                    path: svg.display().to_string(),
                    source,
                }
            })?;
            println!("wrote {}", svg.display());
        }
        ControlCommand::Watch {
            at,
            interval,
            count,
        } => {
            if !(interval.is_finite() && interval > 0.0) {
                return Err(CliError::Usage(
                    "--interval must be a positive number of seconds".into(),
                ));
            }
            let (path, timeout) = (at.path()?, at.timeout()?);
            let mut n = 0u64;
            loop {
                let text = match request_within(&path, &json!({"cmd": "status"}), timeout) {
                    Ok(v) => render_status(&v),
                    Err(e) => format!("{e}\n"),
                };
                // Clear the screen and home the cursor: a live view.
                print!("\x1b[2J\x1b[H{text}");
                let _ = std::io::stdout().flush();
                n += 1;
                if count.is_some_and(|c| n >= c) {
                    break;
                }
                std::thread::sleep(Duration::from_secs_f64(interval));
            }
        }
    }
    Ok(())
}

fn list(v: &Value) -> String {
    match v.as_array() {
        Some(a) if !a.is_empty() => a
            .iter()
            .map(|x| x.to_string())
            .collect::<Vec<_>>()
            .join(", "),
        _ => "none".into(),
    }
}

fn triple(v: &Value) -> String {
    match v.as_array() {
        Some(a) if a.len() == 3 => format!(
            "x {:+.2}, y {:+.2}, theta {:+.1} deg",
            a[0].as_f64().unwrap_or(f64::NAN),
            a[1].as_f64().unwrap_or(f64::NAN),
            a[2].as_f64().unwrap_or(f64::NAN)
        ),
        _ => "-".into(),
    }
}

fn plan_line(p: &Value) -> String {
    if p.is_null() {
        return "no plan yet".into();
    }
    let walk: Vec<&str> = p["walk"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    format!(
        "gait {} ({}): {} planned J = {}",
        p["generation"],
        p["kind"].as_str().unwrap_or("?"),
        walk.join(" "),
        triple(&p["planned"])
    )
}

/// The status reply as a few lines for people.
pub fn render_status(v: &Value) -> String {
    let s = &v["status"];
    let l = &v["loop"];
    let io = &l["io"];
    let mut out = String::new();
    let mut line = |t: String| {
        out.push_str(&t);
        out.push('\n');
    };
    line(format!(
        "mode:        {}",
        s["mode"].as_str().unwrap_or("?")
    ));
    line(format!("plan:        {}", plan_line(&s["plan"])));
    line(format!("running:     gait {}", s["running_generation"]));
    if let Some(p) = s.get("last_period").filter(|p| !p.is_null()) {
        line(format!(
            "last period: observed J = {}{}",
            triple(&p["observed"]),
            p["drift"]
                .as_str()
                .map(|d| format!("; drift: {d}"))
                .unwrap_or_default()
        ));
    }
    let cov = &s["coverage"];
    line(format!(
        "learning:    {}/{} arcs covered; {} observations ({} accepted, {} rejected, {} without pose); {} drifts",
        cov[0],
        cov[1],
        s["observations"],
        s["accepted"],
        s["rejected"],
        s["without_pose"],
        s["drifts"]
    ));
    line(format!(
        "faults:      limbs {}{}",
        list(&s["faulty_limbs"]),
        s["last_fault"]
            .as_str()
            .map(|f| format!("; last: {f}"))
            .unwrap_or_default()
    ));
    let vis = &io["vision"];
    line(format!(
        "vision:      {}; last pose {} ms ago; publishers alive {} dead {}",
        if s["vision_fresh"] == json!(true) {
            "fresh"
        } else {
            "NOT fresh (walking open-loop, learning paused)"
        },
        vis["last_pose_age_ms"]
            .as_f64()
            .map(|a| format!("{a:.0}"))
            .unwrap_or_else(|| "-".into()),
        vis["publishers_alive"],
        vis["publishers_dead"]
    ));
    line(format!(
        "loop:        {} Hz, {} ticks, {} overruns, max late {:.0} us",
        l["rate_hz"],
        l["ticks"],
        l["overruns"],
        l["max_late_us"].as_f64().unwrap_or(f64::NAN)
    ));
    let can = &io["can"];
    line(format!(
        "can:         rx {} tx {} invalid {} errors {} bus-off {}",
        can["rx_frames"],
        can["tx_frames"],
        can["invalid_frames"],
        can["error_frames"],
        can["bus_off"]
    ));
    if let Some(e) = s["last_error"].as_str() {
        line(format!("last error:  {e}"));
    }
    out
}
