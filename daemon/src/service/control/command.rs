//! One command carried out on the supervisor, and one request line answered at once.

use super::reply::{bad_request, gait_reply, graph_reply, limb_error, rewards_reply, route_reply};
use crate::protocol::{
    CommandReply, ErrorReply, FaultAction, GoalSpec, LoopStatus, NavReply, PathSpec, Request,
    StatusReply, ok_line,
};
use crate::supervisor::{Supervisor, Target};
use planner::route::Map;
use softgait_rt::program::GaitProgram;
use softgait_rt::slot::Offer;

/// A command the supervisor carries out: what the robot does (a task, a goal, a path, a
/// stop), a fault action, or the map.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    Task(planner::Task),
    Fault { action: FaultAction, limb: usize },
    Map(Box<Map>),
    Goto(GoalSpec),
    Follow(PathSpec),
    Stop,
}

impl Command {
    /// The command of a request that commands (None for reads).
    pub fn of(req: Request) -> Option<Command> {
        Some(match req {
            Request::Task { task } => Command::Task(task),
            Request::Fault { action, limb } => Command::Fault { action, limb },
            Request::Map { map } => Command::Map(Box::new(map)),
            Request::Goto { goal } => Command::Goto(goal),
            Request::Follow { path } => Command::Follow(path),
            Request::Stop => Command::Stop,
            Request::Status
            | Request::Rewards
            | Request::Gait
            | Request::Graph
            | Request::Route
            | Request::Watch => {
                return None;
            }
        })
    }
}

fn nav_reply(sup: &Supervisor, message: Option<String>) -> String {
    ok_line(&NavReply {
        mode: sup.mode(),
        navigation: sup.status().navigation.clone(),
        message,
    })
}

/// Carries out one command on the supervisor; the reply line for its client.
pub fn execute(cmd: Command, sup: &mut Supervisor, offer: &mut Offer<GaitProgram>) -> String {
    match cmd {
        Command::Task(task) => match sup.set_task(task, offer) {
            Ok(()) => ok_line(&CommandReply::task_applied(sup.status().plan.clone())),
            Err(e) => ErrorReply::new(e).line(),
        },
        Command::Fault { action, limb } => {
            let m = sup.learner().model().limbs();
            if !(1..=m).contains(&limb) {
                return limb_error(limb, m);
            }
            match action {
                FaultAction::Set => sup.set_fault(limb, offer),
                FaultAction::Clear => sup.clear_fault(limb, offer),
            }
            let st = sup.status();
            ok_line(&CommandReply::fault_applied(
                st.faulty_limbs.clone(),
                st.plan.clone(),
            ))
        }
        Command::Map(map) => match sup.set_map(*map, offer) {
            Ok(()) => nav_reply(sup, Some("map set".into())),
            Err(e) => ErrorReply::new(e).line(),
        },
        Command::Goto(goal) => match sup.navigate(Target::Goal(goal), offer) {
            Ok(()) => nav_reply(sup, None),
            Err(e) => ErrorReply::new(e).line(),
        },
        Command::Follow(path) => match sup.navigate(Target::Path(path), offer) {
            Ok(()) => nav_reply(sup, None),
            Err(e) => ErrorReply::new(e).line(),
        },
        Command::Stop => {
            sup.stop_walking(offer);
            nav_reply(sup, Some("stopping at the next transition boundary".into()))
        }
    }
}

/// Answers one request line at once on the supervisor (simulations on a simulated clock; the
/// daemon uses [`serve`](super::serve) and [`Mailbox`](super::Mailbox) instead, with the same
/// replies).
pub fn dispatch(
    line: &str,
    sup: &mut Supervisor,
    offer: &mut Offer<GaitProgram>,
    loop_status: &LoopStatus,
) -> String {
    let req = match Request::parse(line) {
        Ok(r) => r,
        Err(e) => return bad_request(e),
    };
    match req {
        // Here one reply a line: the watch stream's first (the socket thread sends the rest).
        Request::Status | Request::Watch => ok_line(&StatusReply {
            status: sup.status().clone(),
            rt: loop_status.clone(),
        }),
        Request::Rewards => rewards_reply(sup),
        Request::Gait => gait_reply(sup),
        Request::Graph => graph_reply(sup),
        Request::Route => route_reply(sup),
        other => match Command::of(other) {
            Some(cmd) => execute(cmd, sup, offer),
            None => bad_request("not a command"),
        },
    }
}
