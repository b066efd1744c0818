//! The control protocol, as types: what `softgait` sends and what `softgaitd` answers, one JSON
//! object per line each way. Both sides use these types, so a renamed field is a compile error,
//! not a `null` on the other side.
//!
//! Every request and reply carries `"version"` ([`VERSION`]). A request without one is taken as
//! the current version (raw clients such as `{"cmd":"status"}` keep working); a request of
//! another version is refused with both numbers, and a client that gets a reply of another
//! version says so (`softgait 0.1.0 speaks control protocol 1, softgaitd speaks 2`).
//!
//! ```text
//! {"version":1,"cmd":"status"}
//! {"version":1,"cmd":"task","task":{"objective":"+x","eps_y":1,"eps_theta":[-5,5],"l_max":15}}
//! {"version":1,"cmd":"fault","action":"set","limb":2}          (or "clear")
//! {"version":1,"cmd":"rewards"} {"version":1,"cmd":"gait"} {"version":1,"cmd":"graph"}
//! {"version":1,"cmd":"map","map":{"bounds":[0,0,300,200],"robot_radius":15,"circles":[{"center":[150,100],"radius":40}]}}
//! {"version":1,"cmd":"goto","goal":{"x":250,"y":100,"theta_deg":90,"tolerance":5}}
//! {"version":1,"cmd":"follow","path":{"points":[[100,50],[200,150]],"half_width":20}}
//! {"version":1,"cmd":"stop"} {"version":1,"cmd":"route"}
//! ```
//!
//! Replies: `{"ok":true,"version":1,...}` with the command's data ([`StatusReply`],
//! [`CommandReply`], [`RewardsReply`], [`GaitReply`], [`GraphReply`]), or
//! `{"ok":false,"version":1,"error":"..."}` ([`ErrorReply`]). This module depends on the
//! planner's task vocabulary and serde only.

use planner::route::{Map, MapError};
use planner::{Task, TaskError};
use serde::{Deserialize, Serialize};

/// The protocol version this build speaks.
pub const VERSION: u32 = 1;

/// A control request.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    Status,
    /// Re-plan for this task (checked by [`Task::validate`] when parsed).
    Task {
        task: Task,
    },
    Fault {
        action: FaultAction,
        limb: usize,
    },
    Rewards,
    Gait,
    Graph,
    /// The table to navigate on (checked by [`Map::validate`] when parsed).
    Map {
        map: Map,
    },
    /// Go to a goal (navigation mode).
    Goto {
        goal: GoalSpec,
    },
    /// Follow a path of waypoints (navigation mode).
    Follow {
        path: PathSpec,
    },
    /// Stop at the next transition boundary and stand, relaxed.
    Stop,
    /// The table, the planned route and the walked path, as SVG.
    Route,
    /// The status now, and again on the same connection each time it changes (the watch
    /// stream: every line a status reply, as `status` gives).
    Watch,
}

/// Where `goto` goes. Lengths in the rewards' unit, angles in degrees.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalSpec {
    pub x: f64,
    pub y: f64,
    /// Arrive with this heading.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta_deg: Option<f64>,
    /// How close counts as arrived (default: a quarter of the longest gait period's stride).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tolerance: Option<f64>,
    /// How close to `theta_deg` counts (default 15).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading_tolerance_deg: Option<f64>,
}

/// What `follow` follows: waypoints in order, the robot's center within `half_width` of the
/// polyline from where it is through them, the last one within `tolerance`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathSpec {
    pub points: Vec<[f64; 2]>,
    pub half_width: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tolerance: Option<f64>,
}

/// Most waypoints of a path (the planner's limit).
pub const MAX_WAYPOINTS: usize = 1024;

/// Longest request line the daemon takes, newline excluded: a longer one gets an error reply
/// and is dropped. `softgait` refuses to send one (a map with too many obstacles).
pub const MAX_REQUEST: usize = 64 * 1024;

impl GoalSpec {
    /// Finite numbers, tolerances > 0 (a heading tolerance may be 0).
    pub fn check(&self) -> Result<(), &'static str> {
        if !(self.x.is_finite() && self.y.is_finite()) {
            return Err("x and y must be finite numbers");
        }
        if self.theta_deg.is_some_and(|t| !t.is_finite()) {
            return Err("theta_deg must be a finite number of degrees");
        }
        if self.tolerance.is_some_and(|t| !(t.is_finite() && t > 0.0)) {
            return Err("tolerance must be a positive number");
        }
        if self
            .heading_tolerance_deg
            .is_some_and(|t| !(t.is_finite() && (0.0..=180.0).contains(&t)))
        {
            return Err("heading_tolerance_deg must be 0 to 180 degrees");
        }
        Ok(())
    }
}

impl PathSpec {
    pub fn check(&self) -> Result<(), &'static str> {
        if self.points.is_empty() || self.points.len() > MAX_WAYPOINTS {
            return Err("points: 1 to 1024 waypoints");
        }
        if self.points.iter().flatten().any(|v| !v.is_finite()) {
            return Err("points: every coordinate must be a finite number");
        }
        if !(self.half_width.is_finite() && self.half_width > 0.0) {
            return Err("half_width must be a positive number");
        }
        if self.tolerance.is_some_and(|t| !(t.is_finite() && t > 0.0)) {
            return Err("tolerance must be a positive number");
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum FaultAction {
    Set,
    Clear,
}

impl FaultAction {
    pub fn name(self) -> &'static str {
        match self {
            FaultAction::Set => "set",
            FaultAction::Clear => "clear",
        }
    }
}

/// What is wrong with a request line.
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    /// Not JSON, or not a request object (unknown field, wrong type).
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    #[error("the request speaks control protocol {client}, softgaitd speaks {VERSION}")]
    Version { client: u32 },
    #[error(
        "unknown command `{0}` (status, task, fault, rewards, gait, graph, map, goto, follow, \
         stop, route, watch)"
    )]
    UnknownCommand(String),
    #[error("`{cmd}` takes no `{field}`")]
    Unexpected { cmd: String, field: &'static str },
    #[error("`{cmd}` needs {what}")]
    Missing { cmd: String, what: &'static str },
    /// The task is refused by the planner's validation (the same as the config's `[task]`).
    #[error(
        "task{}: {}",
        .0.field().map(|f| format!(".{f}")).unwrap_or_default(),
        .0.problem()
    )]
    Task(#[source] TaskError),
    #[error("map: {0}")]
    Map(#[source] MapError),
    #[error("goal: {0}")]
    Goal(&'static str),
    #[error("path: {0}")]
    Path(&'static str),
}

/// The wire form: every field any command takes; [`Request::parse`] checks that each command
/// gets exactly its own.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Wire {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    version: Option<u32>,
    cmd: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    task: Option<Task>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    action: Option<FaultAction>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    limb: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    map: Option<Map>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    goal: Option<GoalSpec>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    path: Option<PathSpec>,
}

/// Only the version, read before the rest: a request of another version is refused as such,
/// not as an unknown command or field of this one.
#[derive(Deserialize)]
struct VersionOnly {
    #[serde(default)]
    version: Option<u32>,
}

impl Request {
    /// Parses one request line: the version (absent: [`VERSION`]), the command and exactly its
    /// fields, and a task's validity.
    pub fn parse(line: &str) -> Result<Request, RequestError> {
        if let Ok(VersionOnly {
            version: Some(client),
        }) = serde_json::from_str(line)
            && client != VERSION
        {
            return Err(RequestError::Version { client });
        }
        let w: Wire = serde_json::from_str(line)?;
        let cmd = w.cmd.as_str();
        let unexpected = |field, present: bool| {
            if present {
                Err(RequestError::Unexpected {
                    cmd: cmd.to_string(),
                    field,
                })
            } else {
                Ok(())
            }
        };
        let missing = |what| RequestError::Missing {
            cmd: cmd.to_string(),
            what,
        };
        // Each command takes exactly its own fields.
        let own: &[&str] = match cmd {
            "task" => &["task"],
            "fault" => &["action", "limb"],
            "map" => &["map"],
            "goto" => &["goal"],
            "follow" => &["path"],
            _ => &[],
        };
        for (field, present) in [
            ("task", w.task.is_some()),
            ("action", w.action.is_some()),
            ("limb", w.limb.is_some()),
            ("map", w.map.is_some()),
            ("goal", w.goal.is_some()),
            ("path", w.path.is_some()),
        ] {
            unexpected(field, present && !own.contains(&field))?;
        }
        match cmd {
            "status" => Ok(Request::Status),
            "rewards" => Ok(Request::Rewards),
            "gait" => Ok(Request::Gait),
            "graph" => Ok(Request::Graph),
            "stop" => Ok(Request::Stop),
            "route" => Ok(Request::Route),
            "watch" => Ok(Request::Watch),
            "task" => {
                let task = w.task.ok_or_else(|| missing("a `task` object"))?;
                // Checked before the supervisor ever sees the task.
                task.validate().map_err(RequestError::Task)?;
                Ok(Request::Task { task })
            }
            "fault" => Ok(Request::Fault {
                action: w.action.ok_or_else(|| missing("`action`: set or clear"))?,
                limb: w.limb.ok_or_else(|| missing("`limb` (1-based)"))?,
            }),
            "map" => {
                let map = w.map.ok_or_else(|| missing("a `map` object"))?;
                map.validate().map_err(RequestError::Map)?;
                Ok(Request::Map { map })
            }
            "goto" => {
                let goal = w.goal.ok_or_else(|| missing("a `goal` object"))?;
                goal.check().map_err(RequestError::Goal)?;
                Ok(Request::Goto { goal })
            }
            "follow" => {
                let path = w.path.ok_or_else(|| missing("a `path` object"))?;
                path.check().map_err(RequestError::Path)?;
                Ok(Request::Follow { path })
            }
            other => Err(RequestError::UnknownCommand(other.to_string())),
        }
    }

    /// The request as one line (no newline), with [`VERSION`].
    pub fn to_line(&self) -> String {
        let mut w = Wire {
            version: Some(VERSION),
            cmd: String::new(),
            task: None,
            action: None,
            limb: None,
            map: None,
            goal: None,
            path: None,
        };
        w.cmd = match self {
            Request::Status => "status",
            Request::Task { task } => {
                w.task = Some(task.clone());
                "task"
            }
            Request::Fault { action, limb } => {
                w.action = Some(*action);
                w.limb = Some(*limb);
                "fault"
            }
            Request::Rewards => "rewards",
            Request::Gait => "gait",
            Request::Graph => "graph",
            Request::Map { map } => {
                w.map = Some(map.clone());
                "map"
            }
            Request::Goto { goal } => {
                w.goal = Some(goal.clone());
                "goto"
            }
            Request::Follow { path } => {
                w.path = Some(path.clone());
                "follow"
            }
            Request::Stop => "stop",
            Request::Route => "route",
            Request::Watch => "watch",
        }
        .to_string();
        // A struct of strings, numbers and a task: serialising it cannot fail.
        serde_json::to_string(&w).unwrap_or_default()
    }

    /// Whether it only reads (answered from the snapshot) rather than commands the supervisor.
    pub fn is_read(&self) -> bool {
        matches!(
            self,
            Request::Status
                | Request::Rewards
                | Request::Gait
                | Request::Graph
                | Request::Route
                | Request::Watch
        )
    }
}

/// What every reply starts with: whether the request was carried out, the daemon's protocol
/// version (absent in a reply: the version before versions were sent, 1), and the error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplyHead {
    pub ok: bool,
    #[serde(default = "first_version")]
    pub version: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

fn first_version() -> u32 {
    1
}

/// A reply body with its head, as sent: `{"ok":..,"version":..,<body's fields>}`.
#[derive(Debug, Serialize)]
struct Sent<'a, T: Serialize> {
    ok: bool,
    version: u32,
    #[serde(flatten)]
    body: &'a T,
}

/// A successful reply as one line (newline included).
pub fn ok_line<T: Serialize>(body: &T) -> String {
    line(true, body)
}

fn line<T: Serialize>(ok: bool, body: &T) -> String {
    let sent = Sent {
        ok,
        version: VERSION,
        body,
    };
    // Replies are structs of numbers, strings and lists: serialising cannot fail; should it,
    // the client still gets a reply that says so.
    let mut text = serde_json::to_string(&sent).unwrap_or_else(|e| {
        format!(
            r#"{{"ok":false,"version":{VERSION},"error":{}}}"#,
            serde_json::Value::String(format!("reply not serialisable: {e}"))
        )
    });
    text.push('\n');
    text
}

/// `{"ok":false,"error":...}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorReply {
    pub error: String,
}

impl ErrorReply {
    pub fn new(error: impl std::fmt::Display) -> ErrorReply {
        ErrorReply {
            error: error.to_string(),
        }
    }

    /// The reply line (newline included).
    pub fn line(&self) -> String {
        line(false, self)
    }
}

/// The reply to `status`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusReply {
    pub status: Status,
    #[serde(rename = "loop")]
    pub rt: LoopStatus,
}

/// The reply to `task` and `fault`: carried out (`applied`, with the plan and for a fault the
/// faulty limbs), or replaced by a later one before it was (`superseded`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommandReply {
    pub applied: bool,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub superseded: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub message: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub faulty_limbs: Option<Vec<usize>>,
    #[serde(default)]
    pub plan: Option<PlanSummary>,
}

impl CommandReply {
    pub fn task_applied(plan: Option<PlanSummary>) -> CommandReply {
        CommandReply {
            applied: true,
            superseded: false,
            message: None,
            faulty_limbs: None,
            plan,
        }
    }

    pub fn fault_applied(faulty_limbs: Vec<usize>, plan: Option<PlanSummary>) -> CommandReply {
        CommandReply {
            faulty_limbs: Some(faulty_limbs),
            ..CommandReply::task_applied(plan)
        }
    }

    /// `what` ("task request", "fault action for this limb") was replaced by a later one.
    pub fn superseded(what: &str) -> CommandReply {
        CommandReply {
            applied: false,
            superseded: true,
            message: Some(format!(
                "a later {what} replaced this one before it was carried out: only the latest counts"
            )),
            faulty_limbs: None,
            plan: None,
        }
    }
}

/// The reply to `rewards`: the learned table as the planner's CSV.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RewardsReply {
    pub csv: String,
}

/// The reply to `gait`: the walk (digit strings, first = last) and its strip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GaitReply {
    pub walk: Vec<String>,
    pub strip: String,
}

/// The reply to `map`, `goto`, `follow` and `stop`: what the navigator does now.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NavReply {
    pub mode: Mode,
    pub navigation: Option<NavStatus>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub message: Option<String>,
}

/// The reply to `route`: the table, the route planned and the path walked, as SVG.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RouteReply {
    pub svg: String,
}

/// The reply to `graph`: the live graph as SVG.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraphReply {
    pub svg: String,
}

/// What the robot is doing, for the status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Walking every allowed arc to learn the rewards.
    Exploring,
    /// Walking the task's optimal gait.
    Walking,
    /// No gait can be run (planning failed, or nothing moves); everything is cool.
    Stopped,
    /// Going to a goal or along a path, closed loop on the camera.
    Navigating,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Exploring => "exploring",
            Mode::Walking => "walking",
            Mode::Stopped => "stopped",
            Mode::Navigating => "navigating",
        }
    }
}

/// Which kind of gait a plan is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanKind {
    /// The exploration walk (every allowed arc k times).
    Explore,
    /// The task's optimal gait.
    Task,
    /// A navigator's route (walked once).
    Route,
}

impl PlanKind {
    pub fn name(self) -> &'static str {
        match self {
            PlanKind::Explore => "explore",
            PlanKind::Task => "task",
            PlanKind::Route => "route",
        }
    }
}

/// A plan the supervisor made, for the status and the log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanSummary {
    pub generation: u64,
    pub kind: PlanKind,
    /// The walk as digit strings, first = last.
    pub walk: Vec<String>,
    /// Planned J(L) of one period: [x, y, theta].
    pub planned: [f64; 3],
    /// Standard deviation of a period's reward about `planned` from the learned variances and
    /// the uncertainty of the means, at plan time (the drift test's use it as they learn on).
    pub sigma: [f64; 3],
    pub optimal: bool,
    pub solve_ms: f64,
    /// Limbs (1-based) treated as stuck relaxed.
    pub stuck_limbs: Vec<usize>,
}

/// The supervisor's view, for `softgait status`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Status {
    pub mode: Mode,
    pub plan: Option<PlanSummary>,
    /// The generation the loop runs (None until it adopted one).
    pub running_generation: Option<u64>,
    /// Arcs with at least k own samples, of all allowed arcs.
    pub coverage: (usize, usize),
    pub observations: u64,
    /// Samples learned: of the observed transitions, and of the real arcs split off
    /// (`separated`).
    pub accepted: u64,
    pub rejected: u64,
    /// Samples beyond what one transition can do (learning.max_step): never learned.
    pub implausible: u64,
    /// Samples of transitions whose limbs switched too far apart (through a third state,
    /// learning.max_switch_spread_ms): not learned as the commanded arc.
    #[serde(default)]
    pub passed_through: u64,
    /// Real arcs learned from the pose held in the third state such a transition passed
    /// through (two per transition: from -> via, via -> to), whatever each sample's outcome.
    #[serde(default)]
    pub separated: u64,
    pub without_pose: u64,
    pub last_period: Option<PeriodSummary>,
    pub drifts: u64,
    pub faulty_limbs: Vec<usize>,
    pub last_fault: Option<String>,
    /// Whether the loop holds a fresh pose now (the camera's latest accepted pose is younger
    /// than `pose.stale_ms`); false: a moving robot walks open-loop and learning pauses.
    pub vision_fresh: bool,
    /// Exploring is due but no pose has been fresh yet: the robot stands relaxed until the
    /// camera is live (a transition walked blind teaches nothing).
    #[serde(default)]
    pub waiting_for_poses: bool,
    /// When the loop saw the last fault, and when it adopted the running gait (CLOCK_MONOTONIC
    /// ns, stamped by the loop): their difference is the fault-to-new-gait latency.
    pub last_fault_ns: Option<u64>,
    pub adopted_ns: Option<u64>,
    pub last_error: Option<String>,
    /// Events the loop had to drop because the ring was full.
    pub dropped_events: u64,
    /// Faults the loop reported since the start (events, each of one or more limbs).
    #[serde(default)]
    pub faults: u64,
    /// Task plans made since the start (every re-plan, the first one included).
    #[serde(default)]
    pub replans: u64,
    /// The navigator's view while it has a goal (and after: arrived, or why not).
    #[serde(default)]
    pub navigation: Option<NavStatus>,
    /// While exploring walks the arcs the task's choice of gait depends on
    /// (learning.decide_z): what it decides between.
    #[serde(default)]
    pub deciding: Option<DecidingStatus>,
    /// Deciding laps walked since the start.
    #[serde(default)]
    pub deciding_laps: u64,
}

/// A deciding lap: another gait could beat the plan if the arcs the two use differently were
/// off by decide_z standard deviations in its favour; those arcs are being sampled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DecidingStatus {
    /// 1 for the first lap after an exploration.
    pub round: u32,
    /// The arcs walked to decide, as "FROM>TO".
    pub arcs: Vec<String>,
    /// The plan's J(L) on the learned means, [x, y, theta]...
    pub planned: [f64; 3],
    /// ...the challenger's...
    pub challenger: [f64; 3],
    /// ...and how much more than the plan it could make (the objective's direction).
    pub gain: f64,
}

impl Status {
    /// A supervisor that has seen nothing yet, in `mode`: no plan, no samples, no faults.
    pub fn new(mode: Mode) -> Status {
        Status {
            mode,
            plan: None,
            running_generation: None,
            coverage: (0, 0),
            observations: 0,
            accepted: 0,
            rejected: 0,
            implausible: 0,
            passed_through: 0,
            separated: 0,
            without_pose: 0,
            last_period: None,
            drifts: 0,
            faulty_limbs: Vec::new(),
            last_fault: None,
            vision_fresh: false,
            waiting_for_poses: false,
            last_fault_ns: None,
            adopted_ns: None,
            last_error: None,
            dropped_events: 0,
            faults: 0,
            replans: 0,
            navigation: None,
            deciding: None,
            deciding_laps: 0,
        }
    }
}

/// Where the navigator is in going to its goal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NavPhase {
    /// Walking a route.
    Walking,
    /// Told the loop to stop at its next transition boundary.
    Stopping,
    /// Standing relaxed, until it can plan (the limbs relaxed, a fresh pose).
    Standing,
    Arrived,
    /// No route (said in `why`): the robot stands.
    Failed,
    /// Stopped by the operator.
    Cancelled,
}

impl NavPhase {
    pub fn name(self) -> &'static str {
        match self {
            NavPhase::Walking => "walking",
            NavPhase::Stopping => "stopping",
            NavPhase::Standing => "standing",
            NavPhase::Arrived => "arrived",
            NavPhase::Failed => "failed",
            NavPhase::Cancelled => "cancelled",
        }
    }
}

/// The navigator's status. Poses are `[x, y, theta_deg]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NavStatus {
    pub phase: NavPhase,
    /// Why it stands, stopped or failed.
    pub why: Option<String>,
    /// `goto` or `follow`.
    pub target: String,
    pub goal: [f64; 2],
    pub heading_deg: Option<f64>,
    pub tolerance: f64,
    /// Waypoints of a path not yet passed (the last one included).
    pub waypoints_left: usize,
    /// The last measured pose.
    pub pose: Option<[f64; 3]>,
    /// Straight-line distance from `pose` to the goal.
    pub distance_left: Option<f64>,
    /// Of the route being walked: transitions left, their time, the gait walked now.
    pub transitions_left: usize,
    pub eta_s: Option<f64>,
    pub gait: Option<String>,
    /// The segments left: each gait with its periods.
    pub remaining: Vec<String>,
    /// How far the last measured pose was from the route's prediction.
    pub deviation: Option<f64>,
    pub replans: u64,
    /// Of the last route planned.
    pub plan_ms: Option<f64>,
    pub optimal: bool,
    pub routes: u64,
}

/// The drift test's view of the last gait period.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PeriodSummary {
    pub period: u32,
    pub observed: [f64; 3],
    pub planned: [f64; 3],
    pub z: [f64; 3],
    pub cusum_pos: [f64; 3],
    pub cusum_neg: [f64; 3],
    pub drift: Option<String>,
}

/// The loop's counters, read at the request (the status reply's `"loop"`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LoopStatus {
    pub ticks: u64,
    pub overruns: u64,
    pub last_late_us: f64,
    pub max_late_us: f64,
    pub rate_hz: u32,
    pub io: IoStatus,
    /// The wake-up latency of every tick since the start, from the loop's live histogram
    /// (absent from a daemon that does not share it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latency: Option<LatencyStatus>,
}

/// Quantiles of the loop's wake-up latency (microseconds; a bucket's upper edge, capped at the
/// maximum), with the count and sum of every tick's latency.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LatencyStatus {
    pub count: u64,
    pub sum_us: f64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
}

/// The bus and the pose subscriber.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct IoStatus {
    pub can: CanStatus,
    pub vision: VisionStatus,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CanStatus {
    pub rx_frames: u64,
    pub tx_frames: u64,
    pub tx_dropped: u64,
    /// Frames the kernel dropped before the loop read them (its receive buffer was full).
    #[serde(default)]
    pub rx_dropped: u64,
    pub invalid_frames: u64,
    pub error_frames: u64,
    pub bus_off: bool,
    pub bus_offs: u64,
    /// `error-active`, `error-warning`, `error-passive` or `bus-off`.
    pub state: String,
    pub error_passives: u64,
    pub controller_errors: u64,
    pub downs: u64,
    /// Limbs (state layout) the hardware reports faulted, and those whose feedback is current.
    pub faulted_mask: u64,
    pub known_mask: u64,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct VisionStatus {
    pub fresh: bool,
    /// None until a pose was accepted.
    pub last_pose_age_ms: Option<f64>,
    pub received: u64,
    pub accepted: u64,
    pub rejected_malformed: u64,
    pub rejected_not_detected: u64,
    pub rejected_out_of_order: u64,
    pub rejected_stale: u64,
    pub rejected_teleport: u64,
    pub rejected_other_source: u64,
    pub reanchors: u64,
    pub frames_lost: u64,
    pub publishers_alive: u64,
    pub publishers_dead: u64,
}

/// Why a reply line is not the reply a client expected.
#[derive(Debug, thiserror::Error)]
pub enum ReplyError {
    #[error("reply is not JSON ({source}): {shown:?}")]
    NotJson {
        shown: String,
        #[source]
        source: serde_json::Error,
    },
    /// The daemon speaks another version: said before anything else is read.
    #[error(
        "softgait {cli} speaks control protocol {VERSION}, softgaitd speaks {daemon}: use the \
         softgait of the daemon's release"
    )]
    Version { cli: &'static str, daemon: u32 },
    #[error("the daemon refused: {0}")]
    Refused(String),
    #[error("the reply is not the expected one ({source}): {shown:?}")]
    Shape {
        shown: String,
        #[source]
        source: serde_json::Error,
    },
}

/// Reads a reply line as `T`: the version first, then `ok` (an `"ok": false` reply is
/// [`ReplyError::Refused`] with its error), then the body.
pub fn parse_reply<T: serde::de::DeserializeOwned>(line: &[u8]) -> Result<T, ReplyError> {
    let shown = || String::from_utf8_lossy(line).chars().take(200).collect();
    let head: ReplyHead = serde_json::from_slice(line).map_err(|source| ReplyError::NotJson {
        shown: shown(),
        source,
    })?;
    if head.version != VERSION {
        return Err(ReplyError::Version {
            cli: env!("CARGO_PKG_VERSION"),
            daemon: head.version,
        });
    }
    if !head.ok {
        return Err(ReplyError::Refused(
            head.error.unwrap_or_else(|| "no reason given".into()),
        ));
    }
    serde_json::from_slice(line).map_err(|source| ReplyError::Shape {
        shown: shown(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use planner::{Bound, Objective};

    fn status() -> Status {
        Status {
            mode: Mode::Walking,
            plan: Some(plan()),
            running_generation: Some(3),
            coverage: (40, 56),
            observations: 120,
            accepted: 118,
            rejected: 1,
            implausible: 0,
            passed_through: 0,
            separated: 0,
            without_pose: 1,
            last_period: Some(PeriodSummary {
                period: 4,
                observed: [30.5, 0.5, -1.0],
                planned: [34.5, 0.0, -2.0],
                z: [0.1, 0.2, 0.3],
                cusum_pos: [0.0; 3],
                cusum_neg: [0.5, 0.0, 0.0],
                drift: None,
            }),
            drifts: 1,
            faulty_limbs: vec![2],
            last_fault: Some("hardware fault: limb 2 (left): open circuit".into()),
            vision_fresh: true,
            waiting_for_poses: false,
            last_fault_ns: Some(1),
            adopted_ns: None,
            last_error: None,
            dropped_events: 0,
            navigation: Some(NavStatus {
                phase: NavPhase::Walking,
                why: None,
                target: "goto".into(),
                goal: [90.0, 0.0],
                heading_deg: Some(45.0),
                tolerance: 4.0,
                waypoints_left: 1,
                pose: Some([10.0, 2.0, 5.0]),
                distance_left: Some(80.0),
                transitions_left: 40,
                eta_s: Some(20.0),
                gait: Some("translate +x".into()),
                remaining: vec!["translate +x x8".into(), "settle".into()],
                deviation: Some(0.5),
                replans: 1,
                plan_ms: Some(30.0),
                optimal: true,
                routes: 2,
            }),
            faults: 2,
            replans: 3,
            deciding: Some(DecidingStatus {
                round: 1,
                arcs: vec!["000>001".into()],
                planned: [4.0, 0.0, -4.0],
                challenger: [5.0, 0.0, -5.1],
                gain: 1.4,
            }),
            deciding_laps: 1,
        }
    }

    fn plan() -> PlanSummary {
        PlanSummary {
            generation: 3,
            kind: PlanKind::Task,
            walk: vec!["000".into(), "001".into(), "000".into()],
            planned: [34.5, 0.0, -2.0],
            sigma: [0.5, 0.25, 1.0],
            optimal: true,
            solve_ms: 1.5,
            stuck_limbs: vec![2],
        }
    }

    fn loop_status() -> LoopStatus {
        LoopStatus {
            ticks: 1000,
            overruns: 2,
            last_late_us: 12.5,
            max_late_us: 80.0,
            rate_hz: 1000,
            io: IoStatus {
                can: CanStatus {
                    rx_frames: 1,
                    tx_frames: 2,
                    tx_dropped: 0,
                    rx_dropped: 4,
                    invalid_frames: 3,
                    error_frames: 0,
                    bus_off: false,
                    bus_offs: 0,
                    state: "error-active".into(),
                    error_passives: 0,
                    controller_errors: 0,
                    downs: 0,
                    faulted_mask: 2,
                    known_mask: 7,
                },
                vision: VisionStatus {
                    fresh: true,
                    last_pose_age_ms: Some(20.0),
                    received: 10,
                    accepted: 9,
                    rejected_malformed: 1,
                    rejected_not_detected: 0,
                    rejected_out_of_order: 0,
                    rejected_stale: 0,
                    rejected_teleport: 0,
                    rejected_other_source: 0,
                    reanchors: 0,
                    frames_lost: 0,
                    publishers_alive: 1,
                    publishers_dead: 0,
                },
            },
            latency: Some(LatencyStatus {
                count: 1000,
                sum_us: 15_000.0,
                p50_us: 12.0,
                p90_us: 20.0,
                p99_us: 41.0,
                p999_us: 70.0,
                max_us: 80.0,
            }),
        }
    }

    fn round_trip<T: Serialize + serde::de::DeserializeOwned + PartialEq + std::fmt::Debug>(
        body: T,
    ) {
        let line = ok_line(&body);
        assert!(line.ends_with('\n') && !line[..line.len() - 1].contains('\n'));
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(
            (v["ok"].clone(), v["version"].clone()),
            (true.into(), VERSION.into())
        );
        assert_eq!(parse_reply::<T>(line.as_bytes()).unwrap(), body, "{line}");
    }

    #[test]
    fn every_reply_type_round_trips_through_json() {
        round_trip(StatusReply {
            status: status(),
            rt: loop_status(),
        });
        let mut stopped = status();
        stopped.mode = Mode::Stopped;
        stopped.plan = None;
        stopped.last_period = None;
        stopped.last_error = Some("planning failed: infeasible".into());
        round_trip(StatusReply {
            status: stopped,
            rt: loop_status(),
        });
        round_trip(CommandReply::task_applied(Some(plan())));
        round_trip(CommandReply::task_applied(None));
        round_trip(CommandReply::fault_applied(vec![1, 3], Some(plan())));
        round_trip(CommandReply::superseded("task request"));
        round_trip(RewardsReply {
            csv: "from,to,dx,dy,dtheta\n000,001,1,2,3\n".into(),
        });
        round_trip(GaitReply {
            walk: vec!["000".into(), "001".into(), "000".into()],
            strip: "000 001 000".into(),
        });
        round_trip(GraphReply {
            svg: "<svg/>".into(),
        });
        let e = ErrorReply::new("bad request: unknown command `fly`").line();
        match parse_reply::<StatusReply>(e.as_bytes()) {
            Err(ReplyError::Refused(m)) => assert_eq!(m, "bad request: unknown command `fly`"),
            other => panic!("{other:?}"),
        }
    }

    /// The fields the Python tests and raw clients read keep their names.
    #[test]
    fn the_wire_names_raw_clients_read_are_kept() {
        let v: serde_json::Value = serde_json::from_str(&ok_line(&StatusReply {
            status: status(),
            rt: loop_status(),
        }))
        .unwrap();
        assert_eq!(v["status"]["mode"], "walking");
        assert_eq!(v["status"]["plan"]["kind"], "task");
        assert_eq!(v["status"]["coverage"][1], 56);
        assert_eq!(v["loop"]["io"]["can"]["invalid_frames"], 3);
        assert_eq!(v["loop"]["io"]["can"]["rx_dropped"], 4);
        assert_eq!(v["loop"]["io"]["vision"]["rejected_malformed"], 1);
        let v: serde_json::Value =
            serde_json::from_str(&ok_line(&CommandReply::superseded("task request"))).unwrap();
        assert_eq!(
            (v["applied"].clone(), v["superseded"].clone()),
            (false.into(), true.into())
        );
        let v: serde_json::Value =
            serde_json::from_str(&ok_line(&CommandReply::task_applied(None))).unwrap();
        assert_eq!(v["applied"], true);
        assert!(v.get("superseded").is_none(), "{v}");
    }

    /// A status from a daemon before the fault and re-plan counts and the live latency (a
    /// saved `status --json`, `softgait metrics --from-status`) still reads, with those absent.
    #[test]
    fn a_status_without_the_newer_fields_still_reads() {
        let mut v: serde_json::Value = serde_json::from_str(&ok_line(&StatusReply {
            status: status(),
            rt: loop_status(),
        }))
        .unwrap();
        for (obj, key) in [
            ("status", "faults"),
            ("status", "replans"),
            ("loop", "latency"),
        ] {
            assert!(
                v[obj].as_object_mut().unwrap().remove(key).is_some(),
                "{key}"
            );
        }
        let can = v["loop"]["io"]["can"].as_object_mut().unwrap();
        assert!(can.remove("rx_dropped").is_some());
        let r: StatusReply = parse_reply(v.to_string().as_bytes()).unwrap();
        assert_eq!(r.rt.io.can.rx_dropped, 0);
        assert_eq!((r.status.faults, r.status.replans), (0, 0));
        assert_eq!(r.rt.latency, None);
        assert_eq!(r.status.drifts, 1);
    }

    #[test]
    fn an_old_client_against_a_newer_daemon_is_told_both_versions() {
        let newer = format!(r#"{{"ok":true,"version":{},"csv":""}}"#, VERSION + 1);
        let e = parse_reply::<RewardsReply>(newer.as_bytes()).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!(
                "softgait {} speaks control protocol {VERSION}, softgaitd speaks {}: use the \
                 softgait of the daemon's release",
                env!("CARGO_PKG_VERSION"),
                VERSION + 1
            )
        );
        // Also when the newer daemon refuses the request: the versions, not its words.
        let refused = format!(r#"{{"ok":false,"version":{},"error":"?"}}"#, VERSION + 1);
        assert!(matches!(
            parse_reply::<RewardsReply>(refused.as_bytes()),
            Err(ReplyError::Version { .. })
        ));
        // And a daemon refuses a request of another version by both numbers, whatever else
        // the request holds.
        let line = format!(
            r#"{{"version":{},"cmd":"teleport","to":"mars"}}"#,
            VERSION + 1
        );
        let e = Request::parse(&line).unwrap_err();
        assert!(matches!(e, RequestError::Version { client } if client == VERSION + 1));
        assert_eq!(
            e.to_string(),
            format!(
                "the request speaks control protocol {}, softgaitd speaks {VERSION}",
                VERSION + 1
            )
        );
    }

    #[test]
    fn a_request_without_a_version_is_the_current_one() {
        assert_eq!(
            Request::parse(r#"{"cmd":"status"}"#).unwrap(),
            Request::Status
        );
        let r = Request::parse(r#"{"cmd":"task","task":{"objective":"+x","l_max":15}}"#).unwrap();
        assert_eq!(
            r,
            Request::Task {
                task: Task::new(Objective::PlusX, 15)
            }
        );
        let line = format!(r#"{{"version":{VERSION},"cmd":"gait"}}"#);
        assert_eq!(Request::parse(&line).unwrap(), Request::Gait);
    }

    #[test]
    fn every_request_round_trips_through_its_line() {
        let mut task = Task::paper(Objective::MinusTheta);
        task.eps_x = Some(Bound { lo: -0.5, hi: 2.0 });
        for r in [
            Request::Status,
            Request::Task { task },
            Request::Fault {
                action: FaultAction::Clear,
                limb: 3,
            },
            Request::Rewards,
            Request::Gait,
            Request::Graph,
            Request::Map {
                map: Map {
                    bounds: [0.0, 0.0, 100.0, 50.0],
                    robot_radius: 3.0,
                    circles: vec![planner::route::Circle {
                        center: [40.0, 20.0],
                        radius: 5.0,
                    }],
                    polygons: vec![planner::route::Polygon {
                        points: vec![[60.0, 0.0], [70.0, 0.0], [65.0, 10.0]],
                    }],
                    corridor: None,
                },
            },
            Request::Goto {
                goal: GoalSpec {
                    x: 90.0,
                    y: -1.5,
                    theta_deg: Some(-90.0),
                    tolerance: Some(2.0),
                    heading_tolerance_deg: None,
                },
            },
            Request::Follow {
                path: PathSpec {
                    points: vec![[1.0, 2.0], [3.0, 4.0]],
                    half_width: 5.0,
                    tolerance: None,
                },
            },
            Request::Stop,
            Request::Route,
        ] {
            let line = r.to_line();
            assert!(
                line.starts_with(&format!(r#"{{"version":{VERSION},"cmd":"#)),
                "{line}"
            );
            assert_eq!(Request::parse(&line).unwrap(), r, "{line}");
        }
    }

    #[test]
    fn bad_requests_are_named() {
        let err = |line: &str| Request::parse(line).unwrap_err().to_string();
        assert!(err(r#"{"cmd":"fly"}"#).contains("unknown command `fly`"));
        assert!(err(r#"{"cmd":"status","limb":1}"#).contains("`status` takes no `limb`"));
        assert!(err(r#"{"cmd":"status","extra":1}"#).contains("unknown field `extra`"));
        assert!(err(r#"{"cmd":"fault","action":"set"}"#).contains("needs `limb`"));
        assert!(err(r#"{"cmd":"task"}"#).contains("`task` needs a `task` object"));
        assert!(err("this is not json").contains("expected"));
        let e = Request::parse(r#"{"cmd":"task","task":{"objective":"+x","l_max":4294967295}}"#)
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "task.l_max: 4294967295 transitions per period is more than the 1000 allowed"
        );
        // The planner's error is kept as the cause.
        let cause = std::error::Error::source(&e)
            .and_then(|s| s.downcast_ref::<TaskError>())
            .unwrap();
        assert_eq!(cause.field(), Some(planner::TaskField::LMax));
        let e = err(r#"{"cmd":"task","task":{"objective":"+x"}}"#);
        assert_eq!(e, "task: give l_max or t_max");
    }

    #[test]
    fn bad_navigation_requests_are_named() {
        let err = |line: &str| Request::parse(line).unwrap_err().to_string();
        assert!(err(r#"{"cmd":"goto"}"#).contains("`goto` needs a `goal` object"));
        assert!(err(r#"{"cmd":"stop","goal":{"x":1,"y":2}}"#).contains("`stop` takes no `goal`"));
        assert!(err(r#"{"cmd":"goto","goal":{"x":1,"y":2},"limb":1}"#).contains("takes no `limb`"));
        assert!(err(r#"{"cmd":"goto","goal":{"x":1}}"#).contains("missing field `y`"));
        assert!(
            err(r#"{"cmd":"goto","goal":{"x":1,"y":2,"tolerance":-1}}"#)
                .contains("goal: tolerance must be a positive number")
        );
        let e = err(r#"{"cmd":"goto","goal":{"x":1e999,"y":2}}"#);
        assert!(e.contains("number out of range"), "{e}");
        assert!(
            err(r#"{"cmd":"goto","goal":{"x":1,"y":2,"heading_tolerance_deg":400}}"#)
                .contains("0 to 180")
        );
        assert!(
            err(r#"{"cmd":"follow","path":{"points":[],"half_width":1}}"#)
                .contains("path: points: 1 to 1024 waypoints")
        );
        assert!(
            err(r#"{"cmd":"follow","path":{"points":[[1,2]],"half_width":0}}"#)
                .contains("half_width must be a positive number")
        );
        let e = err(r#"{"cmd":"map","map":{"bounds":[0,0,-1,1],"robot_radius":1}}"#);
        assert!(e.starts_with("map: table bounds"), "{e}");
        let e = err(
            r#"{"cmd":"map","map":{"bounds":[0,0,10,10],"robot_radius":1,"circles":[{"center":[1,1],"radius":-2}]}}"#,
        );
        assert!(e.starts_with("map: circle 0"), "{e}");
        assert!(
            err(r#"{"cmd":"map","map":{"bounds":[0,0,1,1],"robot_radius":1,"trees":[]}}"#)
                .contains("unknown field `trees`")
        );
    }
}
