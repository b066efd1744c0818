//! The `softgait` subcommands that talk to a running daemon over its control socket
//! (`status`, `task`, `fault`, `rewards`, `gait`, `graph`, `watch`, `metrics`, and navigation's
//! `map`, `goto`, `follow`, `stop`). The protocol is
//! [`crate::protocol`]'s types: one request line, one reply line, both with the version.

use crate::cli_exit::Exit;
use crate::protocol::{
    CommandReply, FaultAction, GaitReply, GoalSpec, GraphReply, Mode, NavPhase, NavReply,
    NavStatus, PathSpec, PlanSummary, ReplyError, Request, RewardsReply, RouteReply, StatusReply,
    parse_reply,
};
use planner::{Objective, Task, TaskError, TaskField};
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
    /// The reply: another protocol version, a refusal, or not the expected shape.
    #[error(transparent)]
    Reply(#[from] ReplyError),
    #[error("{0}")]
    Usage(String),
    /// `softgait task`'s options are not a task (the planner's validation), shown by the option
    /// at fault. The planner's error is this error, relabelled, not a cause under it: as a
    /// source it would print twice.
    #[error("{}", task_usage(.0))]
    Task(TaskError),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error("cannot write {path}")]
    File {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Map(#[from] crate::map::MapFileError),
    #[error("{path}: {what}")]
    PathFile { path: String, what: String },
    #[error(
        "the request is {bytes} bytes, more than the {max} the daemon takes in one request \
         (a map: fewer obstacles or polygon points)",
        max = crate::protocol::MAX_REQUEST
    )]
    TooLarge { bytes: usize },
    /// `goto --wait` / `follow --wait`: the navigator gave up or was stopped.
    #[error("navigation {phase}: {why}")]
    NotArrived { phase: &'static str, why: String },
    #[error("cannot read {path}")]
    Read {
        path: String,
        source: std::io::Error,
    },
}

impl ControlCommand {
    /// Whether `--json` was given: then a failure is printed as JSON on stdout too.
    pub fn json(&self) -> bool {
        match self {
            ControlCommand::Status { json, .. }
            | ControlCommand::Task { json, .. }
            | ControlCommand::Fault { json, .. }
            | ControlCommand::Gait { json, .. }
            | ControlCommand::Map { json, .. }
            | ControlCommand::Goto { json, .. }
            | ControlCommand::Follow { json, .. }
            | ControlCommand::Stop { json, .. } => *json,
            // Their output has its own format: CSV, SVG, a live view, OpenMetrics.
            ControlCommand::Rewards { .. }
            | ControlCommand::Graph { .. }
            | ControlCommand::Watch { .. }
            | ControlCommand::Metrics { .. } => false,
        }
    }
}

impl CliError {
    /// The exit code of this failure (the README's table, [`Exit`]).
    pub fn exit(&self) -> Exit {
        match self {
            CliError::Connect { .. } | CliError::Io { .. } => Exit::Unreachable,
            CliError::Reply(ReplyError::Refused(_)) => Exit::Refused,
            // Not a softgaitd of this protocol on the socket.
            CliError::Reply(_) => Exit::Unreachable,
            CliError::Usage(_) | CliError::Task(_) => Exit::Usage,
            CliError::NotArrived { .. } => Exit::NotArrived,
            CliError::Config(_)
            | CliError::File { .. }
            | CliError::Map(_)
            | CliError::PathFile { .. }
            | CliError::TooLarge { .. }
            | CliError::Read { .. } => Exit::Failed,
        }
    }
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
        /// The component of J to maximise (+) or minimise (-).
        #[arg(long, allow_hyphen_values = true, value_parser = objective_values())]
        objective: Objective,
        /// |J_x| <= E, or LO..HI.
        #[arg(long, value_name = "E|LO..HI", allow_hyphen_values = true)]
        eps_x: Option<String>,
        /// |J_y| <= E, or LO..HI.
        #[arg(long, value_name = "E|LO..HI", allow_hyphen_values = true)]
        eps_y: Option<String>,
        /// |J_theta| <= E, or LO..HI.
        #[arg(long, value_name = "E|LO..HI", allow_hyphen_values = true)]
        eps_theta: Option<String>,
        /// At most this many transitions per gait period.
        #[arg(long)]
        l_max: Option<u32>,
        /// At most this many seconds per gait period.
        #[arg(long)]
        t_max: Option<f64>,
        /// Print the daemon's reply (the new plan, or superseded) as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Mark a limb faulty (stuck relaxed; re-plan without it) or clear it (full graph).
    Fault {
        #[command(flatten)]
        at: SocketArgs,
        /// set (stuck relaxed) or clear.
        #[arg(value_enum)]
        action: FaultAction,
        /// The limb, 1-based.
        limb: usize,
        /// Print the daemon's reply (faulty limbs, the new plan) as one JSON object.
        #[arg(long)]
        json: bool,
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
        /// Print the reply (the walk and the strip) as one JSON object.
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
    /// Send the table to navigate on: TOML with [table] bounds and robot_radius, [[circle]],
    /// [[polygon]] (the format of `softgait route --map`).
    Map {
        #[command(flatten)]
        at: SocketArgs,
        /// The map file.
        file: PathBuf,
        /// Print the navigator's reply as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Go to a goal on the map, closed loop on the camera (the robot stops at its next
    /// transition boundary, plans at rest, walks the route, re-plans when it strays).
    Goto {
        #[command(flatten)]
        at: SocketArgs,
        /// Goal x, in the rewards' length unit.
        #[arg(allow_hyphen_values = true)]
        x: f64,
        /// Goal y.
        #[arg(allow_hyphen_values = true)]
        y: f64,
        /// Arrive with this heading, degrees.
        #[arg(long, value_name = "DEG", allow_hyphen_values = true)]
        theta: Option<f64>,
        /// How close counts as arrived (default: a quarter of the longest gait's stride).
        #[arg(long, value_name = "D")]
        tolerance: Option<f64>,
        /// How close to --theta counts, degrees (default 15).
        #[arg(long, value_name = "DEG")]
        heading_tolerance: Option<f64>,
        /// Wait until the robot arrives (exit 0) or the navigator gives up (exit 6), printing
        /// its progress.
        #[arg(long)]
        wait: bool,
        /// Print the navigator's status as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Follow a path: a CSV of waypoints `x,y` (a header line `x,y` and `#` comments allowed),
    /// the robot's center within --half-width of the polyline.
    Follow {
        #[command(flatten)]
        at: SocketArgs,
        /// The waypoints file.
        file: PathBuf,
        /// How far from the path the robot's center may stray.
        #[arg(long, value_name = "D")]
        half_width: f64,
        /// How close to the last waypoint counts as arrived.
        #[arg(long, value_name = "D")]
        tolerance: Option<f64>,
        /// Wait until the robot arrives (exit 0) or the navigator gives up (exit 6).
        #[arg(long)]
        wait: bool,
        /// Print the navigator's status as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Stop at the next transition boundary and stand relaxed (ends a goal or a task; `task`
    /// or `goto` moves the robot again).
    Stop {
        #[command(flatten)]
        at: SocketArgs,
        /// Print the reply as one JSON object.
        #[arg(long)]
        json: bool,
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
    /// The status as OpenMetrics text, for node_exporter's textfile collector: loop latency
    /// quantiles and overruns, bus and pose counters, coverage, re-plans, faults, drifts.
    Metrics {
        #[command(flatten)]
        at: SocketArgs,
        /// openmetrics, or prometheus: the older text format node_exporter's textfile
        /// collector and promtool read (counters typed by their _total name).
        #[arg(long, value_enum, default_value_t = crate::metrics::Format::Openmetrics)]
        format: crate::metrics::Format,
        /// Read a status reply (as `softgait status --json` prints it) from FILE instead of
        /// asking the daemon: for tests and for checking a saved status.
        #[arg(long, value_name = "FILE", hide = true)]
        from_status: Option<PathBuf>,
    },
}

impl SocketArgs {
    fn path(&self) -> Result<PathBuf, CliError> {
        if let Some(p) = &self.socket {
            return Ok(p.clone());
        }
        if let Some(c) = &self.config {
            let cfg = crate::config::Config::load(c)?;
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

/// `--objective`'s values, the planner's names (`+x` ... `-theta`): help lists them, and a bad
/// one exits 2 naming them, with the closest as a tip. The planner's parser makes the value.
pub fn objective_values() -> impl clap::builder::TypedValueParser<Value = Objective> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(Objective::ALL.map(Objective::name))
        .try_map(|s| s.parse::<Objective>())
}

/// A task error named by the option it came from (`--l-max: ...`).
fn task_usage(e: &TaskError) -> String {
    if *e.problem() == planner::TaskProblem::NoLength {
        return "give --l-max N (most transitions per period) or --t-max T (seconds per period)"
            .into();
    }
    match e.field() {
        Some(f) => format!("--{}: {}", f.key().replace('_', "-"), e.problem()),
        None => format!("task: {}", e.problem()),
    }
}

/// The task `softgait task` (and `softgait plan`) build from their options: each value parsed
/// by the planner's [`Task::set`], the whole by [`Task::validate`].
pub fn task_from_options(
    objective: Objective,
    bounds: [Option<&str>; 3],
    l_max: Option<u32>,
    t_max: Option<f64>,
) -> Result<Task, TaskError> {
    let mut task = Task {
        objective,
        eps_x: None,
        eps_y: None,
        eps_theta: None,
        l_max,
        t_max,
    };
    for (field, value) in [TaskField::EpsX, TaskField::EpsY, TaskField::EpsTheta]
        .into_iter()
        .zip(bounds)
    {
        if let Some(v) = value {
            task.set(field, v)?;
        }
    }
    task.validate()?;
    Ok(task)
}

/// Sends one request and reads its reply as `T` (an `"ok": false` reply is an error, and so is
/// a reply of another protocol version). The reply is read up to its newline, at most
/// [`MAX_REPLY`] bytes and within `timeout` in all.
pub fn request<T: serde::de::DeserializeOwned>(
    path: &std::path::Path,
    req: &Request,
    timeout: Duration,
) -> Result<T, CliError> {
    let line = request_line(path, &req.to_line(), timeout)?;
    Ok(parse_reply(&line)?)
}

/// Writes all of `bytes` with send(MSG_NOSIGNAL): a daemon that closed the connection is an
/// EPIPE error here, never SIGPIPE, which `softgait` leaves at its default so that a closed
/// stdout (`softgait status | head -1`) ends it quietly. The socket's write timeout applies.
fn send_all(s: &UnixStream, mut bytes: &[u8]) -> std::io::Result<()> {
    use std::os::fd::AsRawFd;
    while !bytes.is_empty() {
        // SAFETY: the pointer and length are those of a live slice; the fd is s's, open.
        let n = unsafe {
            libc::send(
                s.as_raw_fd(),
                bytes.as_ptr().cast(),
                bytes.len(),
                libc::MSG_NOSIGNAL,
            )
        };
        match n {
            n if n > 0 => bytes = &bytes[n as usize..],
            0 => return Err(ErrorKind::WriteZero.into()),
            _ => {
                let e = std::io::Error::last_os_error();
                if e.kind() != ErrorKind::Interrupted {
                    return Err(e);
                }
            }
        }
    }
    Ok(())
}

/// Sends `line` (a newline is added) and returns the reply line without its newline.
pub fn request_line(
    path: &std::path::Path,
    line: &str,
    timeout: Duration,
) -> Result<Vec<u8>, CliError> {
    if line.len() > crate::protocol::MAX_REQUEST {
        return Err(CliError::TooLarge { bytes: line.len() });
    }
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
    let mut line = line.to_string();
    line.push('\n');
    send_all(&s, line.as_bytes()).map_err(|e| match e.kind() {
        ErrorKind::BrokenPipe | ErrorKind::ConnectionReset => {
            io("the daemon closed the connection before taking the request".into())
        }
        _ => io(format!("sending: {e}")),
    })?;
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
            // A peer that closed with our request unread resets the connection.
            Err(e) if e.kind() == ErrorKind::ConnectionReset && reply.is_empty() => {
                return Err(io("the daemon closed the connection without a reply".into()));
            }
            Err(e) => return Err(io(format!("no reply: {e}"))),
        }
    }
    Ok(reply)
}

/// The daemon's watch stream on a connection of its own: the status reply now, then each time
/// the status changes (at least once a second), one line each.
pub struct Watch {
    stream: UnixStream,
    /// What was read past the last line.
    buf: Vec<u8>,
    /// How much of `buf` is known to hold no newline (each read is scanned once).
    scanned: usize,
    shown: String,
}

impl Watch {
    /// Connects and asks to watch.
    pub fn open(path: &std::path::Path, timeout: Duration) -> Result<Watch, CliError> {
        let shown = path.display().to_string();
        let stream = UnixStream::connect(path).map_err(|source| CliError::Connect {
            path: shown.clone(),
            source,
        })?;
        let io = |e: std::io::Error| CliError::Io {
            path: shown.clone(),
            what: format!("asking to watch: {e}"),
        };
        stream.set_write_timeout(Some(timeout)).map_err(io)?;
        let line = format!("{}\n", Request::Watch.to_line());
        send_all(&stream, line.as_bytes()).map_err(io)?;
        Ok(Watch {
            stream,
            buf: Vec::new(),
            scanned: 0,
            shown,
        })
    }

    /// The next line of the stream (without its newline), or None if none came within `wait`.
    pub fn next_line(&mut self, wait: Duration) -> Result<Option<Vec<u8>>, CliError> {
        let io = |what: String| CliError::Io {
            path: self.shown.clone(),
            what,
        };
        let deadline = Instant::now() + wait;
        let mut chunk = [0u8; 16 * 1024];
        loop {
            if let Some(i) = self.buf[self.scanned..].iter().position(|&b| b == b'\n') {
                let end = self.scanned + i;
                let line = self.buf[..end].to_vec();
                self.buf.drain(..=end);
                self.scanned = 0;
                return Ok(Some(line));
            }
            self.scanned = self.buf.len();
            if self.buf.len() > MAX_REPLY {
                return Err(io(format!(
                    "a watch line is longer than {} MiB: is this a softgaitd control socket?",
                    MAX_REPLY >> 20
                )));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            self.stream
                .set_read_timeout(Some(left))
                .map_err(|e| io(e.to_string()))?;
            match self.stream.read(&mut chunk) {
                Ok(0) => return Err(io("the daemon closed the watch stream".into())),
                Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    return Ok(None);
                }
                Err(e) => return Err(io(format!("watching: {e}"))),
            }
        }
    }
}

/// Runs one control subcommand; prints its result on stdout.
pub fn run(cmd: ControlCommand) -> Result<(), CliError> {
    match cmd {
        ControlCommand::Metrics {
            at,
            format,
            from_status,
        } => {
            let r: StatusReply = match from_status {
                Some(file) => {
                    let text = crate::config::read_text_bounded(&file, MAX_REPLY as u64).map_err(
                        |source| CliError::Read {
                            path: file.display().to_string(),
                            source,
                        },
                    )?;
                    // A file, not a daemon: what is wrong with it is the file's (exit 1).
                    parse_reply(text.trim_end().as_bytes()).map_err(|e| CliError::PathFile {
                        path: file.display().to_string(),
                        what: e.to_string(),
                    })?
                }
                None => request(&at.path()?, &Request::Status, at.timeout()?)?,
            };
            print!("{}", crate::metrics::render(&r, format));
        }
        ControlCommand::Status { at, json } => {
            let r: StatusReply = request(&at.path()?, &Request::Status, at.timeout()?)?;
            if json {
                println!("{}", crate::protocol::ok_line(&r).trim_end());
            } else {
                print!("{}", render_status(&r));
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
            json,
        } => {
            let task = task_from_options(
                objective,
                [eps_x.as_deref(), eps_y.as_deref(), eps_theta.as_deref()],
                l_max,
                t_max,
            )
            .map_err(CliError::Task)?;
            let r: CommandReply = request(&at.path()?, &Request::Task { task }, at.timeout()?)?;
            if json {
                println!("{}", crate::protocol::ok_line(&r).trim_end());
            } else if r.superseded {
                println!("task superseded: a later task request replaced it before it was planned");
            } else {
                println!("task accepted; {}", plan_line(r.plan.as_ref()));
            }
        }
        ControlCommand::Fault {
            at,
            action,
            limb,
            json,
        } => {
            let r: CommandReply =
                request(&at.path()?, &Request::Fault { action, limb }, at.timeout()?)?;
            if json {
                println!("{}", crate::protocol::ok_line(&r).trim_end());
                return Ok(());
            }
            if r.superseded {
                println!(
                    "fault {} superseded: a later action for limb {limb} replaced it",
                    action.name()
                );
                return Ok(());
            }
            println!(
                "faulty limbs: {}; {}",
                list(r.faulty_limbs.as_deref().unwrap_or_default()),
                plan_line(r.plan.as_ref())
            );
        }
        ControlCommand::Rewards { at, output } => {
            let r: RewardsReply = request(&at.path()?, &Request::Rewards, at.timeout()?)?;
            match output {
                Some(p) => std::fs::write(&p, &r.csv).map_err(|source| CliError::File {
                    path: p.display().to_string(),
                    source,
                })?,
                None => print!("{}", r.csv),
            }
        }
        ControlCommand::Gait { at, json } => {
            let r: GaitReply = request(&at.path()?, &Request::Gait, at.timeout()?)?;
            if json {
                println!("{}", crate::protocol::ok_line(&r).trim_end());
            } else {
                println!("walk: {}", r.walk.join(" -> "));
                println!("{}", r.strip);
            }
        }
        ControlCommand::Graph { at, svg } => {
            let r: GraphReply = request(&at.path()?, &Request::Graph, at.timeout()?)?;
            std::fs::write(&svg, &r.svg).map_err(|source| CliError::File {
                path: svg.display().to_string(),
                source,
            })?;
            println!("wrote {}", svg.display());
        }
        ControlCommand::Map { at, file, json } => {
            let map = crate::map::read_map(&file)?;
            let r: NavReply = request(&at.path()?, &Request::Map { map }, at.timeout()?)?;
            nav_reply_out(&r, json);
        }
        ControlCommand::Goto {
            at,
            x,
            y,
            theta,
            tolerance,
            heading_tolerance,
            wait,
            json,
        } => {
            let goal = GoalSpec {
                x,
                y,
                theta_deg: theta,
                tolerance,
                heading_tolerance_deg: heading_tolerance,
            };
            goal.check()
                .map_err(|e| CliError::Usage(format!("goto: {e}")))?;
            let r: NavReply = request(&at.path()?, &Request::Goto { goal }, at.timeout()?)?;
            nav_reply_out(&r, json);
            if wait {
                wait_for_arrival(&at, json)?;
            }
        }
        ControlCommand::Follow {
            at,
            file,
            half_width,
            tolerance,
            wait,
            json,
        } => {
            let path = PathSpec {
                points: read_path(&file)?,
                half_width,
                tolerance,
            };
            path.check()
                .map_err(|e| CliError::Usage(format!("follow: {e}")))?;
            let r: NavReply = request(&at.path()?, &Request::Follow { path }, at.timeout()?)?;
            nav_reply_out(&r, json);
            if wait {
                wait_for_arrival(&at, json)?;
            }
        }
        ControlCommand::Stop { at, json } => {
            let r: NavReply = request(&at.path()?, &Request::Stop, at.timeout()?)?;
            nav_reply_out(&r, json);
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
                let text = match request::<StatusReply>(&path, &Request::Status, timeout) {
                    Ok(r) => render_status(&r),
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

/// `softgait follow`'s file: `x,y` per line, at most [`crate::protocol::MAX_WAYPOINTS`].
pub fn read_path(path: &std::path::Path) -> Result<Vec<[f64; 2]>, CliError> {
    let shown = path.display().to_string();
    let bad = |what: String| CliError::PathFile {
        path: shown.clone(),
        what,
    };
    let text = crate::config::read_text_bounded(path, crate::map::MAX_MAP_BYTES)
        .map_err(|e| bad(e.to_string()))?;
    let mut points = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let l = line.trim().trim_start_matches('\u{feff}');
        if l.is_empty() || l.starts_with('#') || (i == 0 && l.replace(' ', "") == "x,y") {
            continue;
        }
        let v: Vec<&str> = l.split(',').map(str::trim).collect();
        let xy = match v.as_slice() {
            [x, y] => x.parse::<f64>().ok().zip(y.parse::<f64>().ok()),
            _ => None,
        };
        match xy {
            Some((x, y)) if x.is_finite() && y.is_finite() => points.push([x, y]),
            _ => {
                return Err(bad(format!(
                    "line {}: expected `x,y` numbers, got `{l}`",
                    i + 1
                )));
            }
        }
        if points.len() > crate::protocol::MAX_WAYPOINTS {
            return Err(bad(format!(
                "more than {} waypoints",
                crate::protocol::MAX_WAYPOINTS
            )));
        }
    }
    if points.is_empty() {
        return Err(bad("no waypoints".into()));
    }
    Ok(points)
}

/// After `goto`/`follow --wait`: polls the status until the navigator arrives or gives up.
fn wait_for_arrival(at: &SocketArgs, json: bool) -> Result<(), CliError> {
    let (path, timeout) = (at.path()?, at.timeout()?);
    let mut last = String::new();
    loop {
        let r: StatusReply = request(&path, &Request::Status, timeout)?;
        let Some(n) = r.status.navigation else {
            return Err(CliError::NotArrived {
                phase: "gone",
                why: "the daemon has no goal (restarted?)".into(),
            });
        };
        let text = if json {
            serde_json::to_string(&n).unwrap_or_default()
        } else {
            nav_line(&n)
        };
        if text != last {
            println!("{text}");
            last = text;
        }
        match n.phase {
            NavPhase::Arrived => return Ok(()),
            NavPhase::Failed | NavPhase::Cancelled => {
                return Err(CliError::NotArrived {
                    phase: n.phase.name(),
                    why: n.why.unwrap_or_default(),
                });
            }
            _ => std::thread::sleep(Duration::from_millis(250)),
        }
    }
}

fn nav_reply_out(r: &NavReply, json: bool) {
    if json {
        println!("{}", crate::protocol::ok_line(r).trim_end());
        return;
    }
    if let Some(m) = &r.message {
        println!("{m}");
    }
    match &r.navigation {
        Some(n) => println!("{}", nav_line(n)),
        None => println!("mode: {}", r.mode.name()),
    }
}

/// The navigator's status as one line.
pub fn nav_line(n: &NavStatus) -> String {
    let mut t = format!(
        "{} {}: goal ({:.1}, {:.1}){} within {:.2}",
        n.target,
        n.phase.name(),
        n.goal[0],
        n.goal[1],
        n.heading_deg
            .map(|h| format!(" heading {h:.0} deg"))
            .unwrap_or_default(),
        n.tolerance
    );
    if let (Some(p), Some(d)) = (n.pose, n.distance_left) {
        t.push_str(&format!(
            "; at ({:.1}, {:.1}, {:.0} deg), {d:.1} to go",
            p[0], p[1], p[2]
        ));
    }
    if n.phase == NavPhase::Walking {
        t.push_str(&format!(
            "; {} transitions left, ETA {:.1} s, gait {}",
            n.transitions_left,
            n.eta_s.unwrap_or(0.0),
            n.gait.as_deref().unwrap_or("-")
        ));
    }
    t.push_str(&format!("; {} re-plans", n.replans));
    if let Some(w) = &n.why {
        t.push_str(&format!(" ({w})"));
    }
    t
}

fn list(limbs: &[usize]) -> String {
    if limbs.is_empty() {
        return "none".into();
    }
    limbs
        .iter()
        .map(|x| x.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

fn triple(v: &[f64; 3]) -> String {
    format!("x {:+.2}, y {:+.2}, theta {:+.1} deg", v[0], v[1], v[2])
}

fn plan_line(p: Option<&PlanSummary>) -> String {
    let Some(p) = p else {
        return "no plan yet".into();
    };
    format!(
        "gait {} ({}): {} planned J = {}",
        p.generation,
        p.kind.name(),
        p.walk.join(" "),
        triple(&p.planned)
    )
}

fn or_dash<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "-".into(), |v| v.to_string())
}

/// The status reply as a few lines for people.
pub fn render_status(r: &StatusReply) -> String {
    let s = &r.status;
    let l = &r.rt;
    let mut out = String::new();
    let mut line = |t: String| {
        out.push_str(&t);
        out.push('\n');
    };
    line(format!(
        "mode:        {}{}",
        s.mode.name(),
        if s.waiting_for_poses && s.mode == Mode::Exploring {
            " (waiting for the camera's first fresh pose; the robot stands)"
        } else {
            ""
        }
    ));
    line(format!("plan:        {}", plan_line(s.plan.as_ref())));
    line(format!(
        "running:     gait {}",
        or_dash(s.running_generation)
    ));
    if let Some(p) = &s.last_period {
        line(format!(
            "last period: observed J = {}{}",
            triple(&p.observed),
            p.drift
                .as_ref()
                .map(|d| format!("; drift: {d}"))
                .unwrap_or_default()
        ));
    }
    line(format!(
        "learning:    {}/{} arcs covered; {} observations ({} accepted, {} rejected, {} through \
         another state, {} without pose); {} real arcs split off; {} drifts",
        s.coverage.0,
        s.coverage.1,
        s.observations,
        s.accepted,
        s.rejected,
        s.passed_through,
        s.without_pose,
        s.separated,
        s.drifts
    ));
    if let Some(d) = &s.deciding {
        line(format!(
            "deciding:    lap {}: walking {} arcs ({}): a gait at J = {} could beat the plan's {} \
             by {:.2}",
            d.round,
            d.arcs.len(),
            d.arcs.join(" "),
            triple(&d.challenger),
            triple(&d.planned),
            d.gain
        ));
    }
    line(format!(
        "faults:      limbs {}{}",
        list(&s.faulty_limbs),
        s.last_fault
            .as_ref()
            .map(|f| format!("; last: {f}"))
            .unwrap_or_default()
    ));
    let vis = &l.io.vision;
    line(format!(
        "vision:      {}; last pose {} ms ago; publishers alive {} dead {}",
        match (s.vision_fresh, s.mode) {
            (true, _) => "fresh",
            (false, Mode::Walking | Mode::Exploring) if !s.waiting_for_poses => {
                "NOT fresh (walking open-loop, learning paused)"
            }
            (false, _) => "NOT fresh",
        },
        vis.last_pose_age_ms
            .map(|a| format!("{a:.0}"))
            .unwrap_or_else(|| "-".into()),
        vis.publishers_alive,
        vis.publishers_dead
    ));
    line(format!(
        "loop:        {} Hz, {} ticks, {} overruns, max late {:.0} us",
        l.rate_hz, l.ticks, l.overruns, l.max_late_us
    ));
    let can = &l.io.can;
    line(format!(
        "can:         rx {} tx {} invalid {} dropped {} errors {} bus-off {}",
        can.rx_frames,
        can.tx_frames,
        can.invalid_frames,
        can.rx_dropped,
        can.error_frames,
        can.bus_off
    ));
    if let Some(n) = &s.navigation {
        line(format!("navigation:  {}", nav_line(n)));
        if !n.remaining.is_empty() {
            line(format!("route left:  {}", n.remaining.join(", ")));
        }
    }
    if let Some(e) = &s.last_error {
        line(format!("last error:  {e}"));
    }
    out
}

/// `softgait route --live --svg F`: the daemon's table, route and walked path.
pub fn live_route_svg(at: &SocketArgs, svg: &std::path::Path) -> Result<(), CliError> {
    let r: RouteReply = request(&at.path()?, &Request::Route, at.timeout()?)?;
    std::fs::write(svg, &r.svg).map_err(|source| CliError::File {
        path: svg.display().to_string(),
        source,
    })?;
    println!("wrote {}", svg.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::send_all;
    use std::io::ErrorKind;
    use std::os::unix::net::UnixStream;

    /// With SIGPIPE blocked on this thread a SIGPIPE stays pending (even while ignored, as the
    /// test harness has it), so one raised by the send would show here.
    #[test]
    fn sending_to_a_closed_peer_is_an_error_and_raises_no_sigpipe() {
        // SAFETY: signal-set and mask calls on this thread's own sets; the mask is restored.
        unsafe {
            let mut pipe: libc::sigset_t = std::mem::zeroed();
            libc::sigemptyset(&mut pipe);
            libc::sigaddset(&mut pipe, libc::SIGPIPE);
            let mut old: libc::sigset_t = std::mem::zeroed();
            libc::pthread_sigmask(libc::SIG_BLOCK, &pipe, &mut old);
            let (a, b) = UnixStream::pair().unwrap();
            drop(b);
            let sent = send_all(&a, b"{\"cmd\":\"status\"}\n");
            let mut pending: libc::sigset_t = std::mem::zeroed();
            libc::sigpending(&mut pending);
            let raised = libc::sigismember(&pending, libc::SIGPIPE) == 1;
            if raised {
                let zero = libc::timespec {
                    tv_sec: 0,
                    tv_nsec: 0,
                };
                libc::sigtimedwait(&pipe, std::ptr::null_mut(), &zero);
            }
            libc::pthread_sigmask(libc::SIG_SETMASK, &old, std::ptr::null_mut());
            assert_eq!(sent.unwrap_err().kind(), ErrorKind::BrokenPipe);
            assert!(!raised, "the send raised SIGPIPE");
        }
    }
}
