//! One command carried out on the supervisor, and one request line answered at once.

use super::reply::{bad_request, gait_reply, graph_reply, limb_error, rewards_reply};
use crate::protocol::{
    CommandReply, ErrorReply, FaultAction, LoopStatus, Request, StatusReply, ok_line,
};
use crate::supervisor::Supervisor;
use softgait_rt::program::GaitProgram;
use softgait_rt::slot::Offer;

/// A command the supervisor carries out (a task change or a fault action).
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    Task(planner::Task),
    Fault { action: FaultAction, limb: usize },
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
        Request::Status => ok_line(&StatusReply {
            status: sup.status().clone(),
            rt: loop_status.clone(),
        }),
        Request::Task { task } => execute(Command::Task(task), sup, offer),
        Request::Fault { action, limb } => execute(Command::Fault { action, limb }, sup, offer),
        Request::Rewards => rewards_reply(sup),
        Request::Gait => gait_reply(sup),
        Request::Graph => graph_reply(sup),
    }
}
