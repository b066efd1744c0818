//! The socket thread's body: reads answered from the snapshot, commands through the mailbox.

use super::command::Command;
use super::reply::{bad_request, limb_error, line_of, status_reply, superseded_reply};
use super::server::{ControlServer, Reply};
use super::snapshot::Shared;
use crate::protocol::Request;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use tracing::info;

/// How often a command's reply is looked for while a client awaits one.
const REPLY_POLL: Duration = Duration::from_millis(5);
/// How long the thread sleeps with no reply awaited, unless a client wakes it: also how soon it
/// sees `stop`, and a watcher a changed status.
const IDLE_POLL: Duration = Duration::from_millis(50);

/// The watch stream's status goes out when it changed, and at least this often: the watcher
/// knows the daemon is alive, and sees the loop's counters move.
pub const WATCH_EVERY: Duration = Duration::from_secs(1);

/// The socket thread's body: serves `server` until `stop`, answering reads from the shared
/// snapshot, passing commands through the mailbox and streaming the status to watchers.
pub fn serve(
    mut server: ControlServer,
    shared: &Shared,
    stats: &crate::rt::LoopStats,
    stop: &AtomicBool,
) {
    let mut next_ticket = 1u64;
    // The status the watchers were last sent, and when.
    let mut watched: Option<(crate::protocol::Status, Instant)> = None;
    info!(socket = %server.path().display(), "control socket served");
    while !stop.load(Ordering::Acquire) {
        let snap = shared.snapshot();
        if server.watchers() == 0 {
            watched = None;
        } else if let Some((st, at)) = &watched
            && (*st != snap.status || at.elapsed() >= WATCH_EVERY)
        {
            // Rendered once for every watcher.
            let line = line_of(status_reply(&snap.status, snap.rate_hz, stats));
            server.broadcast(&line);
            watched = Some((snap.status.clone(), Instant::now()));
        }
        let more = server.pump(
            |line, waiting, next| {
                let req = match Request::parse(line) {
                    Ok(r) => r,
                    Err(e) => return Some(Reply::Now(bad_request(e))),
                };
                // A read behind a command waits for it, so that it shows its effect.
                if waiting && req.is_read() {
                    return None;
                }
                Some(match req {
                    Request::Status => Reply::Now(status_reply(&snap.status, snap.rate_hz, stats)),
                    // Its first line; the loop above sends the others.
                    Request::Watch => {
                        // What the watchers have now: the next goes out when it changes.
                        watched.get_or_insert_with(|| (snap.status.clone(), Instant::now()));
                        Reply::Watch(status_reply(&snap.status, snap.rate_hz, stats))
                    }
                    Request::Rewards => Reply::Line(Arc::clone(&snap.rewards)),
                    Request::Gait => Reply::Line(Arc::clone(&snap.gait)),
                    Request::Graph => Reply::Line(Arc::clone(&snap.graph)),
                    Request::Route => Reply::Line(Arc::clone(&snap.route)),
                    Request::Fault { limb, .. } if !(1..=snap.limbs).contains(&limb) => {
                        Reply::Now(limb_error(limb, snap.limbs))
                    }
                    // Followed by another task in what the client sent: replaced at once, so
                    // that only the last of a pipelined batch is planned, however slowly this
                    // thread gets through the batch.
                    Request::Task { .. }
                        if next.is_some_and(|n| {
                            matches!(Request::parse(n.trim()), Ok(Request::Task { .. }))
                        }) =>
                    {
                        shared.mailbox.superseded.fetch_add(1, Ordering::Relaxed);
                        Reply::Now(superseded_reply("task request"))
                    }
                    other => match Command::of(other) {
                        Some(cmd) => {
                            next_ticket += 1;
                            shared.mailbox.submit(cmd, next_ticket);
                            Reply::Later(next_ticket)
                        }
                        // Every read is answered above.
                        None => Reply::Now(bad_request("not a command")),
                    },
                })
            },
            &mut |out: &mut Vec<(u64, String)>| shared.mailbox.take_replies(out),
        );
        // Woken by a client. The supervisor's replies are looked for every 5 ms while one is
        // awaited, else the thread sleeps longer: every wake-up costs the machine the loop runs
        // on (in the emulated test guest, this thread's 200 a second were a share of the vCPU).
        if !more {
            server.wait(if server.awaits_reply() {
                REPLY_POLL
            } else {
                IDLE_POLL
            });
        }
    }
}
