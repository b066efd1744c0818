//! softgaitd's configuration: one TOML file.
//!
//! Parsing is done by serde (unknown keys are errors), then every value is checked for meaning
//! (limb wiring, duties, bounds, the task). Every error names the key and the line:column where it
//! is, found through toml's spans. Arrays of tables are named with 1-based indices, so the second
//! `[[limb]]` is `limb[2]`, matching the robot's limb numbering (limb 1 is the leftmost digit).
//!
//! Relative paths (`learning.prior`, `pose.iceoryx2_config`, `state.dir`, `control.socket`) are
//! resolved against the directory of the config file, so a config and its data can move together.

use serde::Deserialize;
use std::path::{Path, PathBuf};
use toml::Spanned;
use toml::de::{DeTable, DeValue};

/// Most limbs a config may have: states are bit patterns and the planner's arc-flow ILP has
/// n(n-1) arcs for n = 2^m states, so 8 limbs (256 states, 65,280 arcs) is already far past what
/// can be re-planned online.
pub const MAX_LIMBS: usize = 8;
/// Highest SMA channel index on a board: driver-can's protocol gives a board four channels
/// (one duty byte each in the command frame).
pub const MAX_CHANNEL: u8 = (driver_can::MAX_CHANNELS - 1) as u8;
/// Most transitions per gait period a task may ask for (`task.l_max`): the planner's own bound,
/// far beyond any useful gait and small enough that planning stays fast.
pub use planner::optimize::MAX_L_MAX;
/// Longest gait period a task may ask for (`task.t_max`), seconds: the planner's own bound.
pub use planner::optimize::MAX_T_MAX_S;
/// Largest config file read: a config is a few KiB, and `--check-config /dev/zero` must end.
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;
/// Largest CSV the daemon or the command line reads: a complete table with statistics for
/// [`MAX_LIMBS`] limbs (65,280 arcs, each row well under 256 bytes) fits.
/// The widest bound a transition's reward may have, whatever the config says: |dx|, |dy| in the
/// pose's length units (the planner's own limit, so a learned table always plans), |dtheta| in
/// degrees (a sample's heading change is wrapped to (-180, 180]).
pub const MAX_STEP_LIMIT: [f64; 3] = [
    planner::rewards::MAX_DISPLACEMENT,
    planner::rewards::MAX_DISPLACEMENT,
    180.0,
];

pub const MAX_CSV_BYTES: u64 = 16 << 20;
/// Longest control socket path in bytes: a Unix socket address holds 108 bytes including the
/// terminating NUL.
pub const MAX_SOCKET_PATH: usize = 107;

/// The whole configuration, validated.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub bus: Bus,
    /// The limbs in order: limb 1 is the leftmost digit of a state.
    #[serde(rename = "limb")]
    pub limbs: Vec<Limb>,
    #[serde(default, rename = "loop")]
    pub rt: Rt,
    #[serde(default)]
    pub transition: Transition,
    #[serde(default)]
    pub sma: Sma,
    /// The planner's task vocabulary, read as a table (objective, eps_*, l_max, t_max).
    pub task: planner::Task,
    #[serde(default)]
    pub learning: Learning,
    #[serde(default)]
    pub drift: Drift,
    #[serde(default)]
    pub pose: Pose,
    #[serde(default)]
    pub state: State,
    #[serde(default)]
    pub control: Control,
}

/// The CAN side.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bus {
    /// SocketCAN interface, e.g. `can0` or `vcan0`.
    pub interface: String,
    /// The daemon's own node id, used for its heartbeat (0x700 + node).
    #[serde(default = "default_daemon_node")]
    pub daemon_node: u8,
    /// Period of the daemon's heartbeat; the boards stop their outputs when it goes missing.
    #[serde(default = "default_heartbeat_ms")]
    pub heartbeat_ms: u32,
    /// A board whose status has not been seen for this long is declared silent (a limb fault).
    #[serde(default = "default_board_timeout_ms")]
    pub board_timeout_ms: u32,
    /// A board's command frame is refreshed this often (and sent at once when a duty changes).
    #[serde(default = "default_command_ms")]
    pub command_ms: u32,
}

/// One limb: which SMA channel of which board drives it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limb {
    pub name: String,
    /// CANopen node id of the driver board, 1..=127.
    pub node: u8,
    /// Channel on that board, 0..=MAX_CHANNEL.
    pub channel: u8,
}

/// The real-time loop.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Rt {
    pub rate_hz: u32,
    /// SCHED_FIFO priority 1..=99; absent: normal scheduling.
    pub priority: Option<u8>,
    /// CPU to pin the loop to; absent: no pinning.
    pub cpu: Option<usize>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE) before the loop starts.
    pub lock_memory: bool,
    /// Hold /dev/cpu_dma_latency at 0 (no deep CPU idle states) while the daemon runs.
    pub no_deep_idle: bool,
}

/// How long transitions take, and when they have failed.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Transition {
    /// Where per-arc times for t_max come from: the default and overrides, or learned online.
    pub timing: Timing,
    /// Expected time of one transition, seconds (used for t_max and as the learned prior).
    pub default_s: f64,
    /// A transition not finished (feedback != target) after this long is a transition fault.
    pub timeout_s: f64,
    /// After the feedback matches, wait this long before taking the end pose (the body settles).
    pub settle_s: f64,
    /// Per-arc expected times that override `default_s`.
    #[serde(rename = "arc")]
    pub arcs: Vec<ArcTime>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Timing {
    /// `default_s` with the `[[transition.arc]]` overrides.
    Fixed,
    /// Start from the fixed times, then use the measured duration of each arc.
    Learned,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArcTime {
    pub from: String,
    pub to: String,
    pub time_s: f64,
}

/// SMA drive levels.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Sma {
    /// Duty (percent) while heating a limb towards activation.
    pub activate_duty: u8,
    /// Duty (percent) that keeps an activated limb activated.
    pub hold_duty: u8,
    /// Longest a limb may be heated continuously at the activate duty (it should activate well
    /// before): past it the daemon cools everything and calls the limb faulty. Holding at the
    /// hold duty is the sustainable steady state and is not limited here (gaits such as the
    /// paper's +x keep a limb activated for the whole period).
    pub max_heat_s: f64,
    /// The boards' hold ceiling (driver-can PROTOCOL.md): above this duty a channel's continuous
    /// on-time is limited to `board_on_time_limit_s`; at or below it only the thermal model's
    /// overtemperature guards it. Holding must stay at or below it.
    pub hold_ceiling_duty: u8,
    /// The boards' on-time limit above the hold ceiling; the daemon's own heat limit
    /// (`max_heat_s`) must be shorter, so that the daemon, not the board, decides.
    pub board_on_time_limit_s: f64,
}

/// Online learning of the rewards.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Learning {
    /// Forgetting factor lambda in (0, 1]: each old sample's weight is multiplied by it when a new
    /// one arrives, so the estimate follows a changing surface. 1 = plain average.
    pub forgetting: f64,
    /// Reject a sample further than this many standard deviations from the mean (per component)...
    pub outlier_sigma: f64,
    /// ...once the arc has at least this many samples.
    pub min_samples: u32,
    /// Floors on the standard deviation used for outlier rejection and drift: [dx, dy, dtheta]
    /// (length units of the pose, degrees). Keeps a perfectly repeatable arc from rejecting all.
    pub min_sigma: [f64; 3],
    /// With no prior rewards, explore first: a closed walk over every allowed arc this many times.
    pub explore_repetitions: u32,
    /// A reward CSV (`from,to,dx,dy,dtheta`) that seeds the estimates when no learned state exists.
    pub prior: Option<PathBuf>,
    /// The most one transition can move the robot: [|dx|, |dy|, |dtheta|] (length units of the
    /// pose, degrees). A sample beyond it is not learned, a table holding more is refused.
    /// Absent: pose.max_speed x (transition.timeout_s + transition.settle_s) for dx and dy, and
    /// 180 degrees (see [`Config::max_step`]).
    pub max_step: Option<[f64; 3]>,
}

/// Drift detection: has the surface changed?
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Drift {
    /// CUSUM slack k, in standard deviations of a period's reward: changes smaller than this are
    /// tolerated.
    pub slack_sigma: f64,
    /// CUSUM decision threshold h, in standard deviations: drift when the cumulative sum passes it.
    pub threshold_sigma: f64,
    /// Periods to observe after a (re-)plan before the detector may fire.
    pub min_periods: u32,
}

/// Where poses come from.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Pose {
    /// iceoryx2 service name of the pose publisher.
    pub service: String,
    /// iceoryx2 config file, passed explicitly so both sides surely meet.
    pub iceoryx2_config: Option<PathBuf>,
    /// A pose older than this is stale: learning pauses, the gait goes on open-loop.
    pub stale_ms: u32,
    /// A pose implying a speed above this (pose length units per second) since the last accepted
    /// one is a teleport (a tracking outlier) and is rejected.
    pub max_speed: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct State {
    /// Where learned rewards are persisted.
    pub dir: PathBuf,
    /// The observation log (`observations.csv` in `dir`: every transition's poses, sample and
    /// outcome) rotates at this size, keeping one older file; 0 turns it off.
    pub observation_log_mib: u32,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Control {
    /// The control socket (mode 0660).
    pub socket: PathBuf,
}

/// driver-can's NodeId::DAEMON_DEFAULT.
fn default_daemon_node() -> u8 {
    driver_can::NodeId::DAEMON_DEFAULT.get()
}
fn default_command_ms() -> u32 {
    10
}
fn default_heartbeat_ms() -> u32 {
    20
}
fn default_board_timeout_ms() -> u32 {
    200
}

impl Default for Rt {
    fn default() -> Self {
        Rt {
            rate_hz: 1000,
            priority: None,
            cpu: None,
            lock_memory: true,
            no_deep_idle: true,
        }
    }
}

impl Default for Transition {
    fn default() -> Self {
        Transition {
            timing: Timing::Fixed,
            default_s: 3.0,
            timeout_s: 8.0,
            settle_s: 0.2,
            arcs: Vec::new(),
        }
    }
}

impl Default for Sma {
    fn default() -> Self {
        Sma {
            activate_duty: 100,
            hold_duty: 30,
            max_heat_s: 1.8,
            hold_ceiling_duty: driver_can::sim::DEFAULT_HOLD_CEILING_PCT,
            board_on_time_limit_s: 2.0,
        }
    }
}

impl Default for Learning {
    fn default() -> Self {
        Learning {
            forgetting: 0.9,
            outlier_sigma: 4.0,
            min_samples: 5,
            min_sigma: [0.1, 0.1, 1.0],
            explore_repetitions: 3,
            prior: None,
            max_step: None,
        }
    }
}

impl Default for Drift {
    fn default() -> Self {
        Drift {
            slack_sigma: 0.5,
            threshold_sigma: 5.0,
            min_periods: 3,
        }
    }
}

impl Default for Pose {
    fn default() -> Self {
        Pose {
            service: "softgait/pose".into(),
            iceoryx2_config: None,
            stale_ms: 200,
            max_speed: 1000.0,
        }
    }
}

impl Default for State {
    fn default() -> Self {
        State {
            dir: PathBuf::from("/var/lib/softgait"),
            observation_log_mib: 16,
        }
    }
}

impl Default for Control {
    fn default() -> Self {
        Control {
            socket: PathBuf::from("/run/softgait/control.sock"),
        }
    }
}

/// A config error: what is wrong, at which key, on which line.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{file}:{line}:{column}: {}{message}",
        if key.is_empty() { String::new() } else { format!("{key}: ") }
    )]
    Invalid {
        file: String,
        /// 1-based.
        line: usize,
        /// 1-based, in characters.
        column: usize,
        /// Dotted key, e.g. `loop.rate_hz` or `limb[2].node`; empty for a syntax error at top level.
        key: String,
        message: String,
    },
}

impl Config {
    /// Reads and validates a config file (at most [`MAX_CONFIG_BYTES`]).
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        Config::load_with(path, false)
    }

    /// As [`Config::load`], and also checks what the daemon needs from the file system before it
    /// can run: the prior table readable and valid, `state.dir` a directory (or creatable), the
    /// control socket's folder usable and no other file in its place, the iceoryx2 config
    /// readable. `softgaitd --check-config` and the daemon's start both use it, so a config that
    /// passes the check does not then stop the daemon.
    pub fn load_for_daemon(path: &Path) -> Result<Config, ConfigError> {
        Config::load_with(path, true)
    }

    fn load_with(path: &Path, environment: bool) -> Result<Config, ConfigError> {
        let text =
            read_text_bounded(path, MAX_CONFIG_BYTES).map_err(|source| ConfigError::Read {
                path: path.display().to_string(),
                source,
            })?;
        let base = path.parent().unwrap_or(Path::new("."));
        Config::parse_with(&text, &path.display().to_string(), base, environment)
    }

    /// Parses and validates config text. `file` names it in errors; `base` resolves relative paths.
    pub fn parse(text: &str, file: &str, base: &Path) -> Result<Config, ConfigError> {
        Config::parse_with(text, file, base, false)
    }

    fn parse_with(
        text: &str,
        file: &str,
        base: &Path,
        environment: bool,
    ) -> Result<Config, ConfigError> {
        let doc = match DeTable::parse(text) {
            Ok(d) => d,
            Err(e) => {
                let pos = e.span().map_or(0, |s| s.start);
                let (line, column) = line_col(text, pos);
                let message = e.message().trim().to_string();
                // toml names neither the key nor its table: say which.
                let key = if message.starts_with("duplicate key") {
                    duplicate_key_at(text, e.span().unwrap_or(0..0))
                } else {
                    String::new()
                };
                return Err(ConfigError::Invalid {
                    file: file.into(),
                    line,
                    column,
                    key,
                    message,
                });
            }
        };
        let mut cfg: Config = toml::from_str(text).map_err(|e| {
            let pos = e.span().map_or(0, |s| s.start);
            let mut key = key_at(doc.get_ref(), pos);
            // serde names the missing field only in its message; the span is the enclosing table.
            if let Some(field) = missing_field(e.message()) {
                if key.is_empty() {
                    key = field.to_string();
                } else {
                    key = format!("{key}.{field}");
                }
            }
            let (line, column) = line_col(text, pos);
            ConfigError::Invalid {
                file: file.into(),
                line,
                column,
                key: if key.is_empty() {
                    "(top level)".into()
                } else {
                    key
                },
                message: e.message().trim().to_string(),
            }
        })?;
        let v = Validator {
            text,
            file,
            doc: doc.get_ref(),
        };
        v.check(&cfg)?;
        cfg.resolve_paths(base);
        v.check_resolved(&cfg)?;
        if environment {
            v.check_environment(&cfg)?;
        }
        Ok(cfg)
    }

    fn resolve_paths(&mut self, base: &Path) {
        let fix = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        };
        if let Some(p) = self.learning.prior.as_mut() {
            fix(p);
        }
        if let Some(p) = self.pose.iceoryx2_config.as_mut() {
            fix(p);
        }
        fix(&mut self.state.dir);
        fix(&mut self.control.socket);
    }

    /// The most one transition can move the robot, [|dx|, |dy|, |dtheta|]: `learning.max_step`,
    /// else the farthest the teleport check lets a pose go in the longest a transition may take
    /// (pose.max_speed x (timeout_s + settle_s)), and a half turn; never past
    /// [`MAX_STEP_LIMIT`].
    pub fn max_step(&self) -> [f64; 3] {
        let limit = MAX_STEP_LIMIT;
        let m = self.learning.max_step.unwrap_or_else(|| {
            let d = self.pose.max_speed * (self.transition.timeout_s + self.transition.settle_s);
            [d, d, 180.0]
        });
        [0, 1, 2].map(|c| m[c].min(limit[c]))
    }

    /// Number of limbs m.
    pub fn limb_count(&self) -> usize {
        self.limbs.len()
    }

    /// Loop period in nanoseconds.
    pub fn period_ns(&self) -> u64 {
        softgait_rt::clock::period_ns(self.rt.rate_hz)
    }
}

/// Parses a state of the SMA robot with `limbs` limbs written as a digit string (limb 1
/// leftmost) into its index 0..2^m: the planner's [`planner::Model::parse_state`].
pub fn parse_state(s: &str, limbs: usize) -> Result<u32, planner::ModelError> {
    let model = planner::Model::sma(limbs)?;
    Ok(model.parse_state(s)?.index() as u32)
}

/// Writes state index `s` of the SMA robot with `limbs` limbs as a digit string: the planner's
/// [`planner::Model::format_state`] (an index or width the robot cannot have is written as
/// `state S`, never a panic).
pub fn state_string(s: u32, limbs: usize) -> String {
    planner::Model::sma(limbs)
        .and_then(|m| Ok(m.format_state(m.state(s as usize)?)))
        .unwrap_or_else(|_| format!("state {s}"))
}

/// Reads a text file of at most `limit` bytes: a device or a huge file is refused after
/// reading `limit + 1` bytes, never read until memory runs out. The planner's one bounded
/// reader; a refusal is an `InvalidData` error holding its [`planner::text::ReadError`].
pub fn read_text_bounded(path: &Path, limit: u64) -> std::io::Result<String> {
    planner::text::read_file_bounded(path, limit).map_err(std::io::Error::from)
}

/// The dotted key a `duplicate key` syntax error points at: the key written at `span`, under
/// the last `[table]` or `[[array]]` header before it.
fn duplicate_key_at(text: &str, span: std::ops::Range<usize>) -> String {
    let start = span.start.min(text.len());
    let end = span.end.clamp(start, text.len());
    let raw = text.get(start..end).unwrap_or("");
    let name = raw
        .split(['=', '\n'])
        .next()
        .unwrap_or("")
        .trim()
        .trim_matches(['[', ']'])
        .trim();
    let before = text.get(..start).unwrap_or("");
    // The key's own header line (a duplicated [table]) is not its parent.
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let header = text[..line_start]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('['))
        .map(|l| {
            l.trim_start_matches('[')
                .split(']')
                .next()
                .unwrap_or("")
                .trim()
                .to_string()
        });
    let in_header = text[line_start..].trim_start().starts_with('[');
    match header {
        Some(h) if !h.is_empty() && !in_header && !name.is_empty() => format!("{h}.{name}"),
        _ => name.to_string(),
    }
}

fn missing_field(msg: &str) -> Option<&str> {
    let rest = msg.strip_prefix("missing field `")?;
    rest.split('`').next()
}

/// 1-based line and column (in characters) of byte offset `pos`.
fn line_col(text: &str, pos: usize) -> (usize, usize) {
    let pos = pos.min(text.len());
    let before = text.get(..pos).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

/// The dotted key whose key or value contains byte offset `pos` (deepest match).
fn key_at(table: &DeTable<'_>, pos: usize) -> String {
    find_in_table(table, pos).unwrap_or_default()
}

fn find_in_table(table: &DeTable<'_>, pos: usize) -> Option<String> {
    for (k, v) in table.iter() {
        let name: &str = k.get_ref();
        let here = k.span().contains(&pos) || v.span().contains(&pos);
        // A `[table]` header's span does not cover the keys under it, so tables and arrays of
        // tables are searched even when their own span does not contain pos.
        match find_in_value(v.get_ref(), pos) {
            Some(rest) => return Some(format!("{name}{rest}")),
            None if here => return Some(name.to_string()),
            None => {}
        }
    }
    None
}

/// The key path inside `v` (starting with `.` or `[i]`) that contains pos.
fn find_in_value(v: &DeValue<'_>, pos: usize) -> Option<String> {
    match v {
        DeValue::Table(t) => find_in_table(t, pos).map(|p| format!(".{p}")),
        DeValue::Array(a) => {
            for (i, item) in a.iter().enumerate() {
                let inner = find_in_value(item.get_ref(), pos);
                if inner.is_some() || item.span().contains(&pos) {
                    return Some(format!("[{}]{}", i + 1, inner.unwrap_or_default()));
                }
            }
            None
        }
        _ => None,
    }
}

/// Semantic checks, with errors located through the parsed document's spans.
struct Validator<'a> {
    text: &'a str,
    file: &'a str,
    doc: &'a DeTable<'a>,
}

/// One step of a key path: a table key or a 1-based array index.
enum Seg<'a> {
    Key(&'a str),
    Index(usize),
}

impl Validator<'_> {
    fn err(&self, key: &str, message: impl Into<String>) -> ConfigError {
        let pos = self.span_of(key).map_or(0, |s| s.start);
        let (line, column) = line_col(self.text, pos);
        ConfigError::Invalid {
            file: self.file.into(),
            line,
            column,
            key: key.into(),
            message: message.into(),
        }
    }

    /// The span of the deepest existing prefix of `key` (so a defaulted key points at its table).
    fn span_of(&self, key: &str) -> Option<std::ops::Range<usize>> {
        let mut segs = Vec::new();
        for part in key.split('.') {
            match part.find('[') {
                Some(i) => {
                    segs.push(Seg::Key(&part[..i]));
                    for idx in part[i..].split('[').filter(|s| !s.is_empty()) {
                        let n: usize = idx.trim_end_matches(']').parse().ok()?;
                        segs.push(Seg::Index(n));
                    }
                }
                None => segs.push(Seg::Key(part)),
            }
        }
        let mut best: Option<std::ops::Range<usize>> = None;
        let mut cur: Option<&DeValue<'_>> = None;
        for seg in segs {
            let next: Option<&Spanned<DeValue<'_>>> = match (seg, cur) {
                (Seg::Key(k), None) => lookup(self.doc, k),
                (Seg::Key(k), Some(DeValue::Table(t))) => lookup(t, k),
                (Seg::Index(i), Some(DeValue::Array(a))) => a.get(i.wrapping_sub(1)),
                _ => None,
            };
            match next {
                Some(v) => {
                    best = Some(v.span());
                    cur = Some(v.get_ref());
                }
                None => break,
            }
        }
        best
    }

    fn check(&self, c: &Config) -> Result<(), ConfigError> {
        if c.bus.interface.is_empty() {
            return Err(self.err("bus.interface", "must name a CAN interface, e.g. can0"));
        }
        if !(1..=127).contains(&c.bus.daemon_node) {
            return Err(self.err("bus.daemon_node", "a CANopen node id is 1..=127"));
        }
        if c.bus.heartbeat_ms == 0 {
            return Err(self.err("bus.heartbeat_ms", "must be at least 1"));
        }
        if c.bus.board_timeout_ms <= c.bus.heartbeat_ms {
            return Err(self.err(
                "bus.board_timeout_ms",
                "must be longer than bus.heartbeat_ms",
            ));
        }

        let m = c.limbs.len();
        if m == 0 {
            return Err(self.err("limb", "at least one [[limb]] is needed"));
        }
        if m > MAX_LIMBS {
            return Err(self.err(
                "limb",
                format!("{m} limbs; at most {MAX_LIMBS} are supported"),
            ));
        }
        for (i, l) in c.limbs.iter().enumerate() {
            let k = i + 1;
            if l.name.trim().is_empty() {
                return Err(self.err(&format!("limb[{k}].name"), "must not be empty"));
            }
            if !(1..=127).contains(&l.node) {
                return Err(self.err(
                    &format!("limb[{k}].node"),
                    format!("node {} is not a CANopen node id (1..=127)", l.node),
                ));
            }
            if l.node == c.bus.daemon_node {
                return Err(self.err(
                    &format!("limb[{k}].node"),
                    format!("node {} is the daemon's own (bus.daemon_node)", l.node),
                ));
            }
            if l.channel > MAX_CHANNEL {
                return Err(self.err(
                    &format!("limb[{k}].channel"),
                    format!(
                        "channel {} is past the last channel {MAX_CHANNEL}",
                        l.channel
                    ),
                ));
            }
            for (j, o) in c.limbs[..i].iter().enumerate() {
                if o.name == l.name {
                    return Err(self.err(
                        &format!("limb[{k}].name"),
                        format!("name `{}` is also limb {}", l.name, j + 1),
                    ));
                }
                if o.node == l.node && o.channel == l.channel {
                    return Err(self.err(
                        &format!("limb[{k}].channel"),
                        format!(
                            "node {} channel {} already drives limb {}",
                            l.node,
                            l.channel,
                            j + 1
                        ),
                    ));
                }
            }
        }

        if !(1..=10_000).contains(&c.rt.rate_hz) {
            return Err(self.err("loop.rate_hz", "must be 1..=10000"));
        }
        if let Some(p) = c.rt.priority
            && !(1..=99).contains(&p)
        {
            return Err(self.err(
                "loop.priority",
                "SCHED_FIFO priority is 1..=99 (leave it out for normal scheduling)",
            ));
        }
        if let Some(cpu) = c.rt.cpu
            && cpu >= libc::CPU_SETSIZE as usize
        {
            return Err(self.err("loop.cpu", "past the largest CPU number"));
        }

        let t = &c.transition;
        positive(self, "transition.default_s", t.default_s)?;
        positive(self, "transition.timeout_s", t.timeout_s)?;
        if !(t.settle_s.is_finite() && t.settle_s >= 0.0) {
            return Err(self.err("transition.settle_s", "must be >= 0 seconds"));
        }
        if t.timeout_s <= t.settle_s {
            return Err(self.err(
                "transition.timeout_s",
                "must be longer than transition.settle_s",
            ));
        }
        for (i, a) in t.arcs.iter().enumerate() {
            let k = i + 1;
            let from = parse_state(&a.from, m)
                .map_err(|e| self.err(&format!("transition.arc[{k}].from"), e.to_string()))?;
            let to = parse_state(&a.to, m)
                .map_err(|e| self.err(&format!("transition.arc[{k}].to"), e.to_string()))?;
            if from == to {
                return Err(self.err(
                    &format!("transition.arc[{k}].to"),
                    "an arc joins two different states",
                ));
            }
            positive(self, &format!("transition.arc[{k}].time_s"), a.time_s)?;
            if t.arcs[..i].iter().any(|o| o.from == a.from && o.to == a.to) {
                return Err(self.err(
                    &format!("transition.arc[{k}]"),
                    format!("arc {} -> {} is given twice", a.from, a.to),
                ));
            }
        }

        let s = &c.sma;
        if !(1..=100).contains(&s.activate_duty) {
            return Err(self.err("sma.activate_duty", "a duty is 1..=100 percent"));
        }
        if s.hold_duty > s.activate_duty {
            return Err(self.err(
                "sma.hold_duty",
                "must not exceed sma.activate_duty (holding needs less heat than activating)",
            ));
        }
        positive(self, "sma.max_heat_s", s.max_heat_s)?;
        if s.hold_duty > s.hold_ceiling_duty {
            return Err(self.err(
                "sma.hold_duty",
                format!(
                    "{} % is above the boards' hold ceiling sma.hold_ceiling_duty = {} %: the \
                     boards would cut a held limb after their on-time limit",
                    s.hold_duty, s.hold_ceiling_duty
                ),
            ));
        }
        if s.hold_ceiling_duty > 100 {
            return Err(self.err("sma.hold_ceiling_duty", "a duty is 0..=100 percent"));
        }
        positive(self, "sma.board_on_time_limit_s", s.board_on_time_limit_s)?;
        if s.max_heat_s >= s.board_on_time_limit_s {
            return Err(self.err(
                "sma.max_heat_s",
                format!(
                    "{} s must be shorter than the boards' on-time limit \
                     sma.board_on_time_limit_s = {} s (the daemon must decide first)",
                    s.max_heat_s, s.board_on_time_limit_s
                ),
            ));
        }

        // The planner's one validation of a task; the key is `task.FIELD` (or `task`).
        if let Err(e) = c.task.validate() {
            let key = e
                .field()
                .map_or("task".to_string(), |f| format!("task.{f}"));
            return Err(self.err(&key, e.problem().to_string()));
        }

        let l = &c.learning;
        if !(l.forgetting > 0.0 && l.forgetting <= 1.0) {
            return Err(self.err("learning.forgetting", "must be in (0, 1]"));
        }
        positive(self, "learning.outlier_sigma", l.outlier_sigma)?;
        if l.min_samples < 2 {
            return Err(self.err(
                "learning.min_samples",
                "must be at least 2 (a variance needs two samples)",
            ));
        }
        for v in l.min_sigma {
            if !(v.is_finite() && v > 0.0) {
                return Err(self.err("learning.min_sigma", "each floor must be > 0"));
            }
        }
        if l.explore_repetitions == 0 {
            return Err(self.err("learning.explore_repetitions", "must be at least 1"));
        }
        if let Some(m) = l.max_step {
            let limit = MAX_STEP_LIMIT;
            for (c, (v, max)) in m.iter().zip(limit).enumerate() {
                if !(v.is_finite() && *v > 0.0 && *v <= max) {
                    return Err(self.err(
                        "learning.max_step",
                        format!(
                            "{} = {v} must be a positive number of at most {max}",
                            ["dx", "dy", "dtheta"][c]
                        ),
                    ));
                }
            }
        }

        let d = &c.drift;
        if !(d.slack_sigma.is_finite() && d.slack_sigma >= 0.0) {
            return Err(self.err("drift.slack_sigma", "must be >= 0"));
        }
        positive(self, "drift.threshold_sigma", d.threshold_sigma)?;

        if c.pose.service.trim().is_empty() {
            return Err(self.err("pose.service", "must name the iceoryx2 pose service"));
        }
        if c.pose.stale_ms == 0 {
            return Err(self.err("pose.stale_ms", "must be at least 1"));
        }
        positive(self, "pose.max_speed", c.pose.max_speed)?;
        if c.bus.command_ms == 0 {
            return Err(self.err("bus.command_ms", "must be at least 1"));
        }
        if c.state.dir.as_os_str().is_empty() {
            return Err(self.err("state.dir", "must not be empty"));
        }
        if c.state.observation_log_mib > 4096 {
            return Err(self.err(
                "state.observation_log_mib",
                format!("{} MiB is more than 4096", c.state.observation_log_mib),
            ));
        }
        if c.control.socket.as_os_str().is_empty() {
            return Err(self.err("control.socket", "must not be empty"));
        }
        Ok(())
    }

    /// Checks of the paths as the daemon will use them (resolved against the config's folder).
    fn check_resolved(&self, c: &Config) -> Result<(), ConfigError> {
        use std::os::unix::ffi::OsStrExt;
        let len = c.control.socket.as_os_str().as_bytes().len();
        if len > MAX_SOCKET_PATH {
            return Err(self.err(
                "control.socket",
                format!(
                    "{} is {len} bytes long; a Unix socket path has at most {MAX_SOCKET_PATH}",
                    c.control.socket.display()
                ),
            ));
        }
        Ok(())
    }

    /// What the daemon needs from the file system to start (see [`Config::load_for_daemon`]).
    fn check_environment(&self, c: &Config) -> Result<(), ConfigError> {
        if let Some(prior) = &c.learning.prior {
            let text = read_text_bounded(prior, MAX_CSV_BYTES)
                .map_err(|e| self.err("learning.prior", format!("{}: {e}", prior.display())))?;
            let model = planner::model::Model::sma(c.limbs.len())
                .map_err(|e| self.err("limb", e.to_string()))?;
            planner::rewards::Rewards::from_csv(&text, model)
                .map_err(|e| self.err("learning.prior", format!("{}: {e}", prior.display())))?;
        }
        if let Some(ice) = &c.pose.iceoryx2_config {
            read_text_bounded(ice, MAX_CONFIG_BYTES)
                .map_err(|e| self.err("pose.iceoryx2_config", format!("{}: {e}", ice.display())))?;
        }
        directory_usable(&c.state.dir).map_err(|e| self.err("state.dir", e))?;
        let sock = &c.control.socket;
        if let Some(dir) = sock.parent().filter(|d| !d.as_os_str().is_empty()) {
            directory_usable(dir).map_err(|e| self.err("control.socket", e))?;
        }
        if let Ok(meta) = std::fs::symlink_metadata(sock) {
            use std::os::unix::fs::FileTypeExt;
            if !meta.file_type().is_socket() {
                return Err(self.err(
                    "control.socket",
                    format!(
                        "{} exists and is not a socket (the daemon replaces only a stale socket)",
                        sock.display()
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// `dir` is a directory, or can be made one: its nearest existing ancestor is a directory.
fn directory_usable(dir: &Path) -> Result<(), String> {
    for p in dir.ancestors().filter(|p| !p.as_os_str().is_empty()) {
        match std::fs::metadata(p) {
            Ok(m) if m.is_dir() => return Ok(()),
            Ok(_) if p == dir => {
                return Err(format!("{} exists and is not a directory", dir.display()));
            }
            Ok(_) => {
                return Err(format!(
                    "{} cannot be created: {} is not a directory",
                    dir.display(),
                    p.display()
                ));
            }
            // Not there (or under a file: found as such further up).
            Err(e)
                if e.kind() == std::io::ErrorKind::NotFound
                    || e.raw_os_error() == Some(libc::ENOTDIR) => {}
            Err(e) => return Err(format!("{}: {e}", p.display())),
        }
    }
    Ok(())
}

fn lookup<'a, 'i>(t: &'a DeTable<'i>, key: &str) -> Option<&'a Spanned<DeValue<'i>>> {
    t.iter()
        .find(|(k, _)| k.get_ref().as_ref() == key)
        .map(|(_, v)| v)
}

fn positive(v: &Validator<'_>, key: &str, x: f64) -> Result<(), ConfigError> {
    if x.is_finite() && x > 0.0 {
        Ok(())
    } else {
        Err(v.err(key, format!("must be a positive number, not {x}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // The paper robot's wiring (the fixture the other tests share), then this test's settings.
    const GOOD: &str = concat!(
        include_str!(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/fixtures/paper-robot.toml"
        )),
        r#"
[loop]
rate_hz = 500
priority = 80

[transition]
timing = "learned"
[[transition.arc]]
from = "001"
to = "111"
time_s = 2.5

[task]
objective = "+x"
eps_y = 1
eps_theta = [-5, 2.5]
l_max = 15

[learning]
prior = "rewards.csv"
"#
    );

    /// 1-based line of the first occurrence of `needle`.
    fn line_of(text: &str, needle: &str) -> usize {
        let pos = text.find(needle).expect("needle in test text");
        text[..pos].matches('\n').count() + 1
    }

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::parse(text, "test.toml", Path::new("/etc/softgait"))
    }

    fn invalid(text: &str) -> (usize, String, String) {
        match parse(text) {
            Err(ConfigError::Invalid {
                line, key, message, ..
            }) => (line, key, message),
            other => panic!("expected an invalid-config error, got {other:?}"),
        }
    }

    #[test]
    fn good_config_parses_with_defaults_and_resolved_paths() {
        let c = parse(GOOD).unwrap();
        assert_eq!(c.limbs.len(), 3);
        assert_eq!(c.limbs[2].channel, 2);
        assert_eq!(c.rt.rate_hz, 500);
        assert_eq!(c.rt.priority, Some(80));
        assert_eq!(c.transition.timing, Timing::Learned);
        assert_eq!(c.task.objective.to_string(), "+x");
        assert_eq!(c.task.eps_y, Some(planner::Bound { lo: -1.0, hi: 1.0 }));
        assert_eq!(c.task.eps_theta, Some(planner::Bound { lo: -5.0, hi: 2.5 }));
        assert_eq!(c.task.eps_x, None);
        assert_eq!(c.sma.activate_duty, 100);
        assert_eq!(
            c.learning.prior.as_deref(),
            Some(Path::new("/etc/softgait/rewards.csv"))
        );
        assert_eq!(c.period_ns(), 2_000_000);
    }

    #[test]
    fn unknown_key_names_key_and_line() {
        let text = GOOD.replace("rate_hz = 500", "rate_hz = 500\nrate = 3");
        let (line, key, msg) = invalid(&text);
        assert_eq!(line, line_of(&text, "rate = 3"));
        assert_eq!(key, "loop.rate");
        assert!(msg.contains("unknown field `rate`"), "{msg}");
    }

    #[test]
    fn wrong_type_names_key_and_line() {
        let text = GOOD.replace("channel = 1", "channel = \"one\"");
        let (line, key, _) = invalid(&text);
        assert_eq!(line, line_of(&text, "channel = \"one\""));
        assert_eq!(key, "limb[2].channel");
    }

    #[test]
    fn missing_field_names_the_field() {
        let text = GOOD.replace("node = 1\nchannel = 2", "channel = 2");
        let (line, key, msg) = invalid(&text);
        assert_eq!(key, "limb[3].node", "{msg}");
        // serde reports a missing field at the start of its table.
        assert_eq!(line, line_of(&text, "name = \"right\"") - 1, "line {line}");
    }

    #[test]
    fn duplicate_channel_is_rejected_at_its_line() {
        let text = GOOD.replace("channel = 2", "channel = 1");
        let (line, key, msg) = invalid(&text);
        assert_eq!(key, "limb[3].channel");
        assert_eq!(line, line_of(&text, "channel = 1\n\n[loop]"));
        assert!(msg.contains("already drives limb 2"), "{msg}");
    }

    #[test]
    fn bad_objective_bound_and_state_are_named() {
        let (line, key, _) = invalid(&GOOD.replace("\"+x\"", "\"x\""));
        let obj = line_of(GOOD, "objective");
        assert_eq!((line, key.as_str()), (obj, "task.objective"));
        let (line, key, msg) = invalid(&GOOD.replace("[-5, 2.5]", "[5, 2.5]"));
        assert_eq!((line, key.as_str()), (obj + 2, "task.eps_theta"));
        assert!(msg.contains("above upper"), "{msg}");
        let (line, key, msg) = invalid(&GOOD.replace("to = \"111\"", "to = \"1121\""));
        let to = line_of(GOOD, "to = \"111\"");
        assert_eq!((line, key.as_str()), (to, "transition.arc[1].to"));
        assert!(msg.contains("4 digits"), "{msg}");
    }

    #[test]
    fn both_or_neither_length_limits_are_rejected() {
        let (_, key, _) = invalid(&GOOD.replace("l_max = 15", "l_max = 15\nt_max = 30.0"));
        assert_eq!(key, "task.t_max");
        let (line, key, _) = invalid(&GOOD.replace("l_max = 15", ""));
        assert_eq!(key, "task");
        assert_eq!(line, line_of(GOOD, "[task]"));
    }

    #[test]
    fn defaulted_key_points_at_its_table() {
        // hold_duty defaults to 30; activate 20 makes it invalid though not written.
        let text = format!("{GOOD}\n[sma]\nactivate_duty = 20\n");
        let (line, key, _) = invalid(&text);
        assert_eq!(key, "sma.hold_duty");
        assert_eq!(line, line_of(&text, "[sma]"));
    }

    #[test]
    fn an_oversized_observation_log_is_named() {
        let text = format!("{GOOD}\n[state]\nobservation_log_mib = 5000\n");
        let (line, key, msg) = invalid(&text);
        assert_eq!(key, "state.observation_log_mib");
        assert_eq!(line, line_of(&text, "observation_log_mib"));
        assert!(msg.contains("5000 MiB"), "{msg}");
    }

    #[test]
    fn syntax_error_has_a_line() {
        let (line, _, _) = invalid("[bus]\ninterface = \n");
        assert_eq!(line, 2);
    }

    #[test]
    fn the_example_config_is_valid() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-robot.toml");
        let c = Config::load(&path).unwrap();
        assert_eq!(c.limbs.len(), 3);
        assert_eq!(c.bus.interface, "vcan0");
        assert!(c.learning.prior.unwrap().ends_with("paper-rewards.csv"));
    }

    #[test]
    fn a_duplicate_key_is_named_with_its_table() {
        let text = GOOD.replace(
            "interface = \"vcan0\"",
            "interface = \"vcan0\"\ninterface = \"can0\"",
        );
        let e = parse(&text).unwrap_err().to_string();
        assert_eq!(
            e,
            format!(
                "test.toml:{}:1: bus.interface: duplicate key",
                line_of(&text, "interface = \"can0\"")
            )
        );
    }

    #[test]
    fn a_negative_tolerance_is_called_negative() {
        let text = GOOD.replace("eps_y = 1", "eps_y = -1");
        let (line, key, msg) = invalid(&text);
        assert_eq!(
            (line, key.as_str()),
            (line_of(&text, "eps_y"), "task.eps_y")
        );
        assert!(msg.contains("-1 is negative"), "{msg}");
        assert!(!msg.contains("above upper"), "{msg}");
    }

    #[test]
    fn huge_length_limits_are_refused_naming_the_key() {
        let (line, key, msg) = invalid(&GOOD.replace("l_max = 15", "l_max = 4294967295"));
        assert_eq!((line, key.as_str()), (line_of(GOOD, "l_max"), "task.l_max"));
        assert!(msg.contains("more than the 1000"), "{msg}");
        let (_, key, msg) = invalid(&GOOD.replace("l_max = 15", "t_max = 1e300"));
        assert_eq!(key, "task.t_max");
        assert!(msg.contains("more than the 3600 s"), "{msg}");
        // The limits themselves are allowed.
        parse(&GOOD.replace("l_max = 15", "l_max = 1000")).unwrap();
        parse(&GOOD.replace("l_max = 15", "t_max = 3600.0")).unwrap();
    }

    #[test]
    fn a_socket_path_too_long_for_a_unix_address_is_refused() {
        let long = format!("/run/{}.sock", "s".repeat(100));
        let text = format!("{GOOD}\n[control]\nsocket = \"{long}\"\n");
        let (line, key, msg) = invalid(&text);
        assert_eq!(
            (line, key.as_str()),
            (line_of(&text, "socket ="), "control.socket")
        );
        assert!(msg.contains("110 bytes long"), "{msg}");
        // Relative paths count as resolved: /etc/softgait/ + 95 bytes is over.
        let text = format!("{GOOD}\n[control]\nsocket = \"{}\"\n", "s".repeat(95));
        assert_eq!(invalid(&text).1, "control.socket");
    }

    #[test]
    fn reads_are_bounded() {
        let e = read_text_bounded(Path::new("/dev/zero"), 4096).unwrap_err();
        assert!(e.to_string().contains("larger than 4096 bytes"), "{e}");
        let e = Config::load(Path::new("/dev/zero"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("/dev/zero: cannot read: larger than"), "{e}");
    }

    #[test]
    fn a_read_error_keeps_the_io_error_as_its_cause() {
        let e = Config::load(Path::new("/nonexistent/robot.toml")).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("/nonexistent/robot.toml: cannot read: "),
            "{e}"
        );
        let io = std::error::Error::source(&e)
            .and_then(|s| s.downcast_ref::<std::io::Error>())
            .expect("the io::Error is the source");
        assert_eq!(io.kind(), std::io::ErrorKind::NotFound);
    }

    #[test]
    fn the_task_table_is_the_planners_task() {
        let c = parse(GOOD).unwrap();
        assert_eq!(
            c.task,
            "+x eps_y=1 eps_theta=-5..2.5 l_max=15"
                .parse::<planner::Task>()
                .unwrap()
        );
        // A bound that is not a number or pair names the key.
        let (line, key, msg) = invalid(&GOOD.replace("eps_y = 1", "eps_y = \"1\""));
        assert_eq!((line, key.as_str()), (line_of(GOOD, "eps_y"), "task.eps_y"));
        assert!(
            msg.contains("a number e (meaning [-e, e]) or a pair"),
            "{msg}"
        );
        let (_, key, msg) = invalid(&GOOD.replace("l_max = 15", "l_max = 0"));
        assert_eq!(
            (key.as_str(), msg.as_str()),
            ("task.l_max", "must be at least 1")
        );
    }

    /// A config in a fresh folder with the paper's prior, for the start-up checks.
    fn daemon_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("softgait-cfg-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::copy(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-rewards.csv"),
            dir.join("rewards.csv"),
        )
        .unwrap();
        dir
    }

    fn load_daemon(dir: &Path, extra: &str) -> Result<Config, ConfigError> {
        let path = dir.join("robot.toml");
        std::fs::write(&path, format!("{GOOD}\n{extra}")).unwrap();
        Config::load_for_daemon(&path)
    }

    #[test]
    fn the_daemon_checks_find_what_would_stop_it() {
        let dir = daemon_dir("env");
        let ok = "[state]\ndir = \"state\"\n[control]\nsocket = \"run/control.sock\"\n";
        load_daemon(&dir, ok).unwrap();
        // Parsing alone does not look at the file system.
        std::fs::remove_file(dir.join("rewards.csv")).unwrap();
        Config::load(&dir.join("robot.toml")).unwrap();
        let e = load_daemon(&dir, ok).unwrap_err().to_string();
        assert!(
            e.contains("learning.prior: ") && e.contains("rewards.csv: No such file"),
            "{e}"
        );
        std::fs::write(
            dir.join("rewards.csv"),
            "from,to,dx,dy,dtheta\n000,001,1,2,3\n",
        )
        .unwrap();
        let e = load_daemon(&dir, ok).unwrap_err().to_string();
        assert!(
            e.contains("learning.prior: ") && e.contains("missing"),
            "{e}"
        );
        std::fs::remove_file(dir.join("rewards.csv")).unwrap();
        let no_prior = GOOD.replace("prior = \"rewards.csv\"", "");
        std::fs::write(dir.join("robot.toml"), format!("{no_prior}\n{ok}")).unwrap();
        Config::load_for_daemon(&dir.join("robot.toml")).unwrap();
        // state.dir that is a file, or under one.
        std::fs::write(dir.join("state"), "").unwrap();
        let e = Config::load_for_daemon(&dir.join("robot.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("state.dir: ") && e.contains("is not a directory"),
            "{e}"
        );
        let text = format!("{no_prior}\n[state]\ndir = \"state/sub\"\n");
        std::fs::write(dir.join("robot.toml"), text).unwrap();
        let e = Config::load_for_daemon(&dir.join("robot.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("state.dir: ") && e.contains("cannot be created"),
            "{e}"
        );
        // A plain file where the socket goes.
        std::fs::remove_file(dir.join("state")).unwrap();
        std::fs::write(dir.join("plain"), "").unwrap();
        let text = format!("{no_prior}\n[state]\ndir = \"state\"\n[control]\nsocket = \"plain\"\n");
        std::fs::write(dir.join("robot.toml"), text).unwrap();
        let e = Config::load_for_daemon(&dir.join("robot.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("control.socket: ") && e.contains("not a socket"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn states_round_trip() {
        assert_eq!(parse_state("011", 3), Ok(3));
        assert_eq!(parse_state("100", 3), Ok(4));
        assert_eq!(state_string(4, 3), "100");
        assert_eq!(state_string(9, 3), "state 9");
        assert!(parse_state("012", 3).is_err());
    }
}
