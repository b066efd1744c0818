//! The bounded mailbox of commands from the socket thread to the supervisor.

use super::command::Command;
use super::reply::superseded_reply;
use crate::protocol::FaultAction;
use std::sync::Mutex;
use std::sync::atomic::Ordering;

/// The commands waiting for the supervisor, and the replies waiting for their clients. Every
/// part is bounded: one intent (a task, a goal, a path or a stop: what the robot should do; a
/// newer one replaces it), one map, one action per limb, and the replies of those.
#[derive(Debug, Default)]
struct MailState {
    intent: Option<(Command, u64)>,
    map: Option<(Command, u64)>,
    faults: Vec<(usize, FaultAction, u64)>,
    done: Vec<(u64, String)>,
}

/// The bounded mailbox from the socket thread to the supervisor (see the module docs).
#[derive(Debug, Default)]
pub struct Mailbox {
    state: Mutex<MailState>,
    /// Tasks replaced before they were planned (for the status and tests).
    pub(super) superseded: std::sync::atomic::AtomicU64,
}

impl Mailbox {
    fn lock(&self) -> std::sync::MutexGuard<'_, MailState> {
        // A panic while holding this lock leaves plain data behind: keep using it.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Queues a command under `ticket`; a pending one it replaces is answered as superseded.
    pub fn submit(&self, cmd: Command, ticket: u64) {
        let mut st = self.lock();
        match cmd {
            Command::Map(_) => {
                if let Some((_, old)) = st.map.replace((cmd, ticket)) {
                    st.done.push((old, superseded_reply("map")));
                }
            }
            Command::Task(_) | Command::Goto(_) | Command::Follow(_) | Command::Stop => {
                let what = match &cmd {
                    Command::Task(_) => "task request",
                    _ => "request of what the robot should do",
                };
                if let Some((_, old)) = st.intent.replace((cmd, ticket)) {
                    st.done.push((old, superseded_reply(what)));
                    self.superseded.fetch_add(1, Ordering::Relaxed);
                }
            }
            Command::Fault { action, limb } => {
                if let Some(i) = st.faults.iter().position(|f| f.0 == limb) {
                    let old = std::mem::replace(&mut st.faults[i], (limb, action, ticket)).2;
                    st.done
                        .push((old, superseded_reply("fault action for this limb")));
                } else {
                    st.faults.push((limb, action, ticket));
                }
            }
        }
    }

    /// The next command for the supervisor: fault actions first (in the order given), then
    /// the map (a goal sent after it is planned on it), then the latest intent.
    pub fn take(&self) -> Option<(Command, u64)> {
        let mut st = self.lock();
        if !st.faults.is_empty() {
            let (limb, action, t) = st.faults.remove(0);
            return Some((Command::Fault { action, limb }, t));
        }
        st.map.take().or_else(|| st.intent.take())
    }

    /// The supervisor's reply to the command of `ticket`.
    pub fn reply(&self, ticket: u64, line: String) {
        self.lock().done.push((ticket, line));
    }

    pub(super) fn take_replies(&self, out: &mut Vec<(u64, String)>) {
        out.append(&mut self.lock().done);
    }

    /// How many tasks were replaced by newer ones before they were planned.
    pub fn superseded(&self) -> u64 {
        self.superseded.load(Ordering::Relaxed)
    }
}
