//! The control socket: a Unix stream socket (mode 0660) speaking newline-delimited JSON, one
//! request object per line, one reply object per line, in order. The requests and replies are
//! the types of [`crate::protocol`] (shared with `softgait`), with their version.
//!
//! A malformed request gets an error reply and the connection (and the daemon) go on.
//!
//! In the daemon the socket is served by its own thread ([`serve`]), never by the supervisor
//! (which plans) nor the real-time loop, so that no client can delay planning or another client:
//! - Reads (`status`, `rewards`, `gait`, `graph`) are answered from a [`Snapshot`] the
//!   supervisor publishes (the status when it changes, at most every 20 ms except after a
//!   command, and once a second; the heavy parts when the plan, faults or mode change, else at
//!   most every 0.25 s while only learning changes them).
//! - Commands (`task`, `fault`) go to the supervisor through a bounded [`Mailbox`]: one pending
//!   task and one pending action per limb. A newer task replaces a pending one, whose reply says
//!   `"superseded": true` (so 200 pipelined tasks make one or two re-plans, not 200); likewise a
//!   limb's newer fault action. The supervisor drains the loop's events (faults) before each
//!   command.
//! - Each client has a bounded input buffer ([`MAX_REQUEST`]; a longer line gets an error
//!   reply and its rest is dropped up to its newline) and its replies wait in its own
//!   output buffer, written without blocking. A client's further requests wait while it has
//!   [`SOFT_UNSENT`] bytes unsent; one whose unsent output passes [`MAX_UNSENT`] or makes no
//!   progress for [`STALL`] is dropped with a log line. At [`MAX_CLIENTS`] the longest idle
//!   client makes room for a new one.
//! - Replies come in request order; a read pipelined behind a command waits for its reply, so
//!   it shows the command's effect.
//! - `watch` makes the client a watcher: the status reply now, then each time the published
//!   status changes, and at least every [`WATCH_EVERY`] (rendered once for all
//!   watchers). A watcher with [`SOFT_UNSENT`] bytes unsent skips a line (each is a whole
//!   status); one that reads nothing for [`STALL`] is dropped like any client.
//!
//! The parts, each using only those above it: `reply` (the reply lines), `command` (one command
//! carried out on the supervisor: [`execute`]), `mailbox`, `snapshot` (what the supervisor
//! publishes for the socket thread), `server` (the socket, its clients and their bounds) and
//! `serve` (the socket thread's body).

use std::time::Duration;

mod command;
mod mailbox;
mod reply;
mod serve;
mod server;
mod snapshot;

pub use command::{Command, dispatch, execute};
pub use mailbox::Mailbox;
pub use reply::io_status;
pub use serve::{WATCH_EVERY, serve};
pub use server::{ControlError, ControlServer, Reply};
pub use snapshot::{Publisher, Shared, Snapshot};

pub use crate::protocol::MAX_REQUEST;
/// A client's further requests wait while this much of its output is unsent.
pub const SOFT_UNSENT: usize = 64 * 1024;
/// A client with more unsent output than this is dropped (only a single huge reply gets there).
pub const MAX_UNSENT: usize = 16 << 20;
/// A client whose unsent output makes no progress for this long is dropped: it stopped reading.
pub const STALL: Duration = Duration::from_secs(10);
/// Most connected clients; a new one beyond it replaces the longest idle.
pub const MAX_CLIENTS: usize = 256;
/// Most commands one client may have waiting for the supervisor before its further requests
/// wait.
pub const MAX_PENDING: usize = 32;

pub use crate::protocol::{FaultAction, Request, RequestError};

#[cfg(test)]
mod tests;
