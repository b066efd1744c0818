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
//! - Each client has a bounded input buffer ([`MAX_REQUEST`]) and its replies wait in its own
//!   output buffer, written without blocking. A client's further requests wait while it has
//!   [`SOFT_UNSENT`] bytes unsent; one whose unsent output passes [`MAX_UNSENT`] or makes no
//!   progress for [`STALL`] is dropped with a log line. At [`MAX_CLIENTS`] the longest idle
//!   client makes room for a new one.
//! - Replies come in request order; a read pipelined behind a command waits for its reply, so
//!   it shows the command's effect.

use crate::protocol::{
    CanStatus, CommandReply, ErrorReply, GaitReply, GraphReply, IoStatus, LoopStatus, RewardsReply,
    Status, StatusReply, VisionStatus, ok_line,
};
use crate::supervisor::Supervisor;
use softgait_rt::program::GaitProgram;
use softgait_rt::slot::Offer;
use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// Longest request line accepted.
pub const MAX_REQUEST: usize = 64 * 1024;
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

fn bad_request(e: impl std::fmt::Display) -> String {
    ErrorReply::new(format!("bad request: {e}")).line()
}

fn limb_error(limb: usize, m: usize) -> String {
    ErrorReply::new(format!("limb {limb}: the robot has limbs 1..={m}")).line()
}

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

fn rewards_reply(sup: &Supervisor) -> String {
    match sup.rewards_csv() {
        Ok(csv) => ok_line(&RewardsReply { csv }),
        Err(e) => ErrorReply::new(format!("the learned rewards: {e}")).line(),
    }
}

fn gait_reply(sup: &Supervisor) -> String {
    match (sup.status().plan.as_ref(), sup.gait_strip()) {
        (Some(p), Some(strip)) => ok_line(&GaitReply {
            walk: p.walk.clone(),
            strip,
        }),
        _ => ErrorReply::new("no gait yet").line(),
    }
}

fn graph_reply(sup: &Supervisor) -> String {
    match sup.graph_svg() {
        Some(svg) => ok_line(&GraphReply { svg }),
        None => ErrorReply::new("no gait yet").line(),
    }
}

/// Answers one request line at once on the supervisor (simulations on a simulated clock; the
/// daemon uses [`serve`] and [`Mailbox`] instead, with the same replies).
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

/// What the socket thread answers reads from: published by the supervisor thread.
#[derive(Debug, Clone)]
pub struct Snapshot {
    pub status: Status,
    pub rate_hz: u32,
    pub limbs: usize,
    /// Whole reply lines (newline included), shared by every client that asks.
    pub rewards: Arc<[u8]>,
    pub gait: Arc<[u8]>,
    pub graph: Arc<[u8]>,
}

/// A reply line as shared bytes (newline included).
fn line_of(text: String) -> Arc<[u8]> {
    let mut text = text;
    if !text.ends_with('\n') {
        text.push('\n');
    }
    Arc::from(text.into_bytes())
}

/// The commands waiting for the supervisor, and the replies waiting for their clients. Every
/// part is bounded: one task, one action per limb, and the replies of those.
#[derive(Debug, Default)]
struct MailState {
    task: Option<(planner::Task, u64)>,
    faults: Vec<(usize, FaultAction, u64)>,
    done: Vec<(u64, String)>,
}

/// The bounded mailbox from the socket thread to the supervisor (see the module docs).
#[derive(Debug, Default)]
pub struct Mailbox {
    state: Mutex<MailState>,
    /// Tasks replaced before they were planned (for the status and tests).
    superseded: std::sync::atomic::AtomicU64,
}

/// The reply of a task (or fault action) replaced by a newer one before the supervisor took it.
fn superseded_reply(what: &str) -> String {
    ok_line(&CommandReply::superseded(what))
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
            Command::Task(task) => {
                if let Some((_, old)) = st.task.replace((task, ticket)) {
                    st.done.push((old, superseded_reply("task request")));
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
    /// the latest task.
    pub fn take(&self) -> Option<(Command, u64)> {
        let mut st = self.lock();
        if !st.faults.is_empty() {
            let (limb, action, t) = st.faults.remove(0);
            return Some((Command::Fault { action, limb }, t));
        }
        st.task.take().map(|(task, t)| (Command::Task(task), t))
    }

    /// The supervisor's reply to the command of `ticket`.
    pub fn reply(&self, ticket: u64, line: String) {
        self.lock().done.push((ticket, line));
    }

    fn take_replies(&self, out: &mut Vec<(u64, String)>) {
        out.append(&mut self.lock().done);
    }

    /// How many tasks were replaced by newer ones before they were planned.
    pub fn superseded(&self) -> u64 {
        self.superseded.load(Ordering::Relaxed)
    }
}

/// What the supervisor thread and the socket thread share.
#[derive(Debug)]
pub struct Shared {
    snapshot: Mutex<Arc<Snapshot>>,
    pub mailbox: Mailbox,
}

impl Shared {
    pub fn new(sup: &Supervisor) -> Shared {
        Shared {
            snapshot: Mutex::new(Arc::new(Snapshot {
                status: sup.status().clone(),
                rate_hz: sup.rate_hz(),
                limbs: sup.learner().model().limbs(),
                rewards: line_of(rewards_reply(sup)),
                gait: line_of(gait_reply(sup)),
                graph: line_of(graph_reply(sup)),
            })),
            mailbox: Mailbox::default(),
        }
    }

    fn snapshot(&self) -> Arc<Snapshot> {
        Arc::clone(&self.snapshot.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

/// The supervisor side of the snapshot: the status after every poll, the rendered parts
/// (rewards, strip, SVG) when the plan, the faults or the mode change, and at most every
/// [`Publisher::HEAVY_EVERY`] while only learning changes them.
#[derive(Debug, Default)]
pub struct Publisher {
    major: Option<(Option<u64>, Vec<usize>, String, String)>,
    observations: u64,
    last_heavy: Option<Instant>,
    last_status: Option<Instant>,
    status_key: Option<[u64; 14]>,
}

impl Publisher {
    pub const HEAVY_EVERY: Duration = Duration::from_millis(250);
    /// The status alone is published at most this often (the supervisor polls every few ms;
    /// serialising it each time costs the emulated guest's one CPU more than it is worth).
    pub const STATUS_EVERY: Duration = Duration::from_millis(20);

    /// Publishes what changed, the status at most every [`Publisher::STATUS_EVERY`].
    pub fn publish(&mut self, sup: &Supervisor, shared: &Shared) {
        self.publish_with(sup, shared, false);
    }

    /// Publishes now (after a command, before its reply goes out).
    pub fn publish_now(&mut self, sup: &Supervisor, shared: &Shared) {
        self.publish_with(sup, shared, true);
    }

    fn publish_with(&mut self, sup: &Supervisor, shared: &Shared, now: bool) {
        let st = sup.status();
        let major = (
            st.plan.as_ref().map(|p| p.generation),
            st.faulty_limbs.clone(),
            format!("{:?}", st.mode),
            sup.task().objective.to_string(),
        );
        let old = shared.snapshot();
        let heavy = self.major.as_ref() != Some(&major)
            || (st.observations != self.observations
                && self
                    .last_heavy
                    .is_none_or(|t| t.elapsed() >= Self::HEAVY_EVERY));
        // What the status shows changes only with these (and the error text with its
        // length); it is serialised only then, or once a second, never on every idle poll.
        let key = [
            st.observations,
            st.accepted,
            st.rejected,
            st.without_pose,
            st.drifts,
            st.dropped_events,
            st.running_generation.unwrap_or(0),
            st.adopted_ns.unwrap_or(0),
            st.last_fault_ns.unwrap_or(0),
            st.coverage.0 as u64,
            st.coverage.1 as u64,
            u64::from(st.vision_fresh),
            st.last_error.as_ref().map_or(0, |e| e.len() as u64 + 1),
            st.last_period
                .as_ref()
                .map_or(0, |p| u64::from(p.period) + 1),
        ];
        let due = self
            .last_status
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(1));
        if !heavy
            && !due
            && (self.status_key == Some(key)
                || self
                    .last_status
                    .is_some_and(|t| t.elapsed() < Self::STATUS_EVERY))
            && !(now && self.status_key != Some(key))
        {
            return;
        }
        self.status_key = Some(key);
        self.last_status = Some(Instant::now());
        let next = if heavy {
            self.major = Some(major);
            self.observations = st.observations;
            self.last_heavy = Some(Instant::now());
            Snapshot {
                status: sup.status().clone(),
                rate_hz: sup.rate_hz(),
                limbs: old.limbs,
                rewards: line_of(rewards_reply(sup)),
                gait: line_of(gait_reply(sup)),
                graph: line_of(graph_reply(sup)),
            }
        } else {
            Snapshot {
                status: sup.status().clone(),
                ..(*old).clone()
            }
        };
        *shared.snapshot.lock().unwrap_or_else(|p| p.into_inner()) = Arc::new(next);
    }
}

/// What a request line became: a reply now (its JSON text, or an already rendered shared
/// line), or the ticket of a command whose reply comes later.
pub enum Reply {
    Now(String),
    Line(Arc<[u8]>),
    Later(u64),
}

enum Pending {
    Ready(Arc<[u8]>),
    Waiting(u64),
}

struct Client {
    stream: UnixStream,
    inbuf: Vec<u8>,
    /// Replies in request order; the ready ones at the front move to `out`.
    pending: VecDeque<Pending>,
    out: Vec<u8>,
    /// Bytes of `out` already written.
    sent: usize,
    /// When `out` last made progress (or became non-empty), and when the client last did
    /// anything.
    progress: Instant,
    active: Instant,
    eof: bool,
    /// Complete lines left for the next pass (the per-pass limit).
    more: bool,
    stall: Duration,
    /// Dropped: a reason to log, or None for a plain close.
    gone: Option<Option<String>>,
}

impl Client {
    fn unsent(&self) -> usize {
        self.out.len() - self.sent
    }

    fn waiting(&self) -> bool {
        self.pending
            .iter()
            .any(|p| matches!(p, Pending::Waiting(_)))
    }

    /// Further lines wait while replies are backed up: their bytes (unsent, or answered behind
    /// a command still being carried out), or too many commands outstanding.
    fn blocked(&self) -> bool {
        let (mut queued, mut waiting) = (0, 0);
        for p in &self.pending {
            match p {
                Pending::Ready(b) => queued += b.len(),
                Pending::Waiting(_) => waiting += 1,
            }
        }
        self.unsent() + queued >= SOFT_UNSENT || waiting >= MAX_PENDING
    }
}

/// The listening socket and its connected clients.
pub struct ControlServer {
    listener: UnixListener,
    path: PathBuf,
    clients: Vec<Client>,
    /// How long unsent replies may make no progress ([`STALL`]).
    stall: Duration,
    /// Drops are logged at most every 5 s (with how many were not), so an attacker's
    /// connections cannot flood the journal.
    drop_log: crate::rt::RateLimiter,
}

/// Why the control socket cannot be bound.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// Something else is at the path.
    #[error("control socket {path}: {what}")]
    Occupied { path: String, what: &'static str },
    /// A step of binding failed (the step named, the system's error kept).
    #[error("control socket {path}: {step}: {source}")]
    Io {
        path: String,
        step: &'static str,
        #[source]
        source: std::io::Error,
    },
}

impl ControlServer {
    /// Binds `path` with mode 0660. A stale socket file left by a dead daemon is replaced; a
    /// live one (something accepts connections) or a non-socket file is an error.
    pub fn bind(path: &Path) -> Result<ControlServer, ControlError> {
        let name = || path.display().to_string();
        let occupied = |what| ControlError::Occupied { path: name(), what };
        let err = |step| {
            move |source| ControlError::Io {
                path: name(),
                step,
                source,
            }
        };
        if let Ok(meta) = std::fs::symlink_metadata(path) {
            if !meta.file_type().is_socket() {
                return Err(occupied("exists and is not a socket"));
            }
            if UnixStream::connect(path).is_ok() {
                return Err(occupied("another daemon is listening on it"));
            }
            std::fs::remove_file(path).map_err(err("cannot remove the stale socket"))?;
        }
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(err("cannot create its folder"))?;
        }
        let listener = UnixListener::bind(path).map_err(err("cannot bind"))?;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o660))
            .map_err(err("chmod 0660"))?;
        listener
            .set_nonblocking(true)
            .map_err(err("cannot make it non-blocking"))?;
        Ok(ControlServer {
            listener,
            path: path.to_path_buf(),
            clients: Vec::new(),
            drop_log: crate::rt::RateLimiter::new(5_000_000_000),
            stall: STALL,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Sets how long a client's unsent replies may make no progress before it is dropped.
    pub fn set_stall(&mut self, stall: Duration) {
        self.stall = stall;
    }

    /// Connected clients (for tests and the log).
    pub fn client_count(&self) -> usize {
        self.clients.len()
    }

    /// One non-blocking pass, answering every request line at once with `handle` (simulations
    /// that drive the supervisor on their own clock).
    pub fn poll(&mut self, mut handle: impl FnMut(&str) -> String) {
        while self.pump(|line, _, _| Some(Reply::Now(handle(line))), &mut |_| {}) {}
    }

    /// One non-blocking pass: accepts clients, delivers the replies of commands (by ticket,
    /// from `replies`, which is asked again after every command so that a superseded one is
    /// answered at once), reads, hands complete lines to `handle` (which gets whether the client
    /// still waits for an earlier command and the client's next complete line if it sent one
    /// already, and may return None to keep the line for later), and writes what it can.
    pub fn pump(
        &mut self,
        mut handle: impl FnMut(&str, bool, Option<&str>) -> Option<Reply>,
        replies: &mut impl FnMut(&mut Vec<(u64, String)>),
    ) -> bool {
        self.accept();
        let mut done = Vec::new();
        replies(&mut done);
        for c in &mut self.clients {
            deliver(c, &mut done);
        }
        let stall = self.stall;
        for c in &mut self.clients {
            c.stall = stall;
            serve_client(c, &mut handle, &mut |c: &mut Client| {
                replies(&mut done);
                deliver(c, &mut done);
            });
        }
        // Replies for other clients (or the gone), made while serving.
        for c in &mut self.clients {
            deliver(c, &mut done);
            flush(c);
        }
        let log = &mut self.drop_log;
        self.clients.retain(|c| match &c.gone {
            None => true,
            Some(Some(why)) => {
                if let Some(suppressed) = log.allow(crate::rt::monotonic_ns()) {
                    warn!(reason = %why, suppressed, "control client dropped");
                }
                false
            }
            Some(None) => false,
        });
        // Lines already read wait for the next pass: no need to wait for the socket then.
        self.clients.iter().any(|c| c.more)
    }

    fn accept(&mut self) {
        loop {
            match self.listener.accept() {
                Ok((stream, _)) => {
                    if stream.set_nonblocking(true).is_err() {
                        continue;
                    }
                    if self.clients.len() >= MAX_CLIENTS
                        && let Some((i, _)) = self
                            .clients
                            .iter()
                            .enumerate()
                            .min_by_key(|(_, c)| c.active)
                    {
                        if let Some(suppressed) = self.drop_log.allow(crate::rt::monotonic_ns()) {
                            warn!(
                                clients = self.clients.len(),
                                suppressed,
                                "control socket: too many clients; dropping the longest idle"
                            );
                        }
                        self.clients.swap_remove(i);
                    }
                    let now = Instant::now();
                    self.clients.push(Client {
                        stream,
                        inbuf: Vec::new(),
                        pending: VecDeque::new(),
                        out: Vec::new(),
                        sent: 0,
                        progress: now,
                        active: now,
                        eof: false,
                        more: false,
                        stall: STALL,
                        gone: None,
                    });
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                // WouldBlock: no one else; other errors (out of fds): try next time.
                Err(_) => break,
            }
        }
    }

    /// Waits up to `timeout` until a client or the listener is ready (poll(2)).
    pub fn wait(&self, timeout: Duration) {
        let mut fds = Vec::with_capacity(self.clients.len() + 1);
        fds.push(libc::pollfd {
            fd: self.listener.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        });
        for c in &self.clients {
            let mut events = 0;
            if !c.blocked() && !c.eof && c.inbuf.len() <= MAX_REQUEST {
                events |= libc::POLLIN;
            }
            if c.unsent() > 0 {
                events |= libc::POLLOUT;
            }
            fds.push(libc::pollfd {
                // Nothing wanted: ignored, or a hung-up client waiting for its command's reply
                // would wake this thread (POLLHUP) at once, over and over.
                fd: if events == 0 {
                    -1
                } else {
                    c.stream.as_raw_fd()
                },
                events,
                revents: 0,
            });
        }
        let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
        // SAFETY: fds is a valid array of pollfd of the given length for the call's duration.
        unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, ms) };
    }
}

impl Drop for ControlServer {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Fills in the replies in `done` that belong to `c`, removing them.
fn deliver(c: &mut Client, done: &mut Vec<(u64, String)>) {
    if done.is_empty() {
        return;
    }
    for p in c.pending.iter_mut() {
        if let Pending::Waiting(t) = *p
            && let Some(i) = done.iter().position(|(d, _)| *d == t)
        {
            *p = Pending::Ready(line_of(done.swap_remove(i).1));
        }
    }
}

/// Reads what the client sent (within its input bound), answers complete lines, moves ready
/// replies to its output and writes what the socket takes, all without blocking.
fn serve_client(
    c: &mut Client,
    handle: &mut impl FnMut(&str, bool, Option<&str>) -> Option<Reply>,
    after_command: &mut impl FnMut(&mut Client),
) {
    let mut chunk = [0u8; 4096];
    // At most MAX_REQUEST read per pass: a client that never stops writing gets its turn like
    // the others, not the whole thread.
    let mut budget = MAX_REQUEST / chunk.len();
    loop {
        // What the client has sent (within the budget and the input bound) first, then the
        // lines: a pipelined batch is seen whole, so its tasks coalesce.
        let mut got = false;
        while !c.eof && !c.blocked() && c.inbuf.len() <= MAX_REQUEST && budget > 0 {
            match c.stream.read(&mut chunk) {
                Ok(0) => c.eof = true,
                Ok(n) => {
                    c.inbuf.extend_from_slice(&chunk[..n]);
                    c.active = Instant::now();
                    budget -= 1;
                    got = true;
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(_) => {
                    c.gone = Some(None);
                    return;
                }
            }
        }
        process_lines(c, handle, after_command);
        if c.gone.is_some() {
            return;
        }
        if !got || c.more || c.eof || c.blocked() || c.inbuf.len() > MAX_REQUEST || budget == 0 {
            break;
        }
    }
    if c.inbuf.len() > MAX_REQUEST && !c.inbuf.contains(&b'\n') {
        let reply = ErrorReply::new(format!("request longer than {MAX_REQUEST} bytes")).line();
        c.pending.push_back(Pending::Ready(line_of(reply)));
        c.inbuf.clear();
        c.eof = true; // answered, then closed
    }
    flush(c);
    let done = c.eof && c.pending.is_empty() && c.unsent() == 0;
    if done && c.gone.is_none() {
        c.gone = Some(None);
    }
}

/// Most lines of one client answered per pass: the others get their turn between its batches.
const LINES_PER_PASS: usize = 32;

/// Answers complete lines while the client is not blocked, at most [`LINES_PER_PASS`]; sets
/// `c.more` when lines are left for the next pass because of that limit.
fn process_lines(
    c: &mut Client,
    handle: &mut impl FnMut(&str, bool, Option<&str>) -> Option<Reply>,
    after_command: &mut impl FnMut(&mut Client),
) {
    let mut start = 0;
    let mut lines = 0;
    c.more = false;
    while !c.blocked() {
        let Some(i) = c.inbuf[start..].iter().position(|&b| b == b'\n') else {
            break;
        };
        if lines == LINES_PER_PASS {
            c.more = true;
            break;
        }
        lines += 1;
        let end = start + i;
        // The complete line after this one, if the client sent it already.
        let rest = &c.inbuf[end + 1..];
        let next = rest
            .iter()
            .position(|&b| b == b'\n')
            .and_then(|j| std::str::from_utf8(&rest[..j]).ok());
        let reply = match std::str::from_utf8(&c.inbuf[start..end]) {
            Ok(text) if text.trim().is_empty() => None,
            Ok(text) => match handle(text.trim(), c.waiting(), next) {
                Some(r) => Some(r),
                None => break, // keep the line until the earlier command is answered
            },
            Err(_) => Some(Reply::Now(bad_request("not UTF-8"))),
        };
        start = end + 1;
        match reply {
            Some(Reply::Now(v)) => c.pending.push_back(Pending::Ready(line_of(v))),
            Some(Reply::Line(bytes)) => c.pending.push_back(Pending::Ready(bytes)),
            Some(Reply::Later(t)) => {
                c.pending.push_back(Pending::Waiting(t));
                after_command(c);
            }
            None => {}
        }
    }
    c.inbuf.drain(..start);
    flush(c);
}

/// Moves ready replies to the output and writes what the socket takes now.
fn flush(c: &mut Client) {
    while let Some(Pending::Ready(_)) = c.pending.front() {
        if let Some(Pending::Ready(bytes)) = c.pending.pop_front() {
            if c.unsent() == 0 {
                c.out.clear();
                c.sent = 0;
                c.progress = Instant::now();
            }
            c.out.extend_from_slice(&bytes);
        }
    }
    while c.unsent() > 0 {
        match c.stream.write(&c.out[c.sent..]) {
            Ok(0) => break,
            Ok(n) => {
                c.sent += n;
                c.progress = Instant::now();
                c.active = c.progress;
            }
            Err(e) if e.kind() == ErrorKind::Interrupted => continue,
            Err(e) if e.kind() == ErrorKind::WouldBlock => break,
            Err(_) => {
                c.gone = Some(None);
                return;
            }
        }
    }
    if c.unsent() == 0 {
        c.out.clear();
        c.sent = 0;
    } else if c.sent > SOFT_UNSENT {
        c.out.drain(..c.sent);
        c.sent = 0;
    }
    if c.unsent() > MAX_UNSENT {
        c.gone = Some(Some(format!(
            "{} bytes of replies unsent (more than {MAX_UNSENT})",
            c.unsent()
        )));
    } else if c.unsent() > 0 && c.progress.elapsed() >= c.stall {
        c.gone = Some(Some(format!(
            "it read none of {} bytes of replies for {:.1} s",
            c.unsent(),
            c.stall.as_secs_f64()
        )));
    }
}

/// The status reply: the supervisor's snapshot and the loop's counters read now.
fn status_reply(snap: &Snapshot, stats: &crate::rt::LoopStats) -> String {
    let now = crate::rt::monotonic_ns();
    let r = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
    ok_line(&StatusReply {
        status: snap.status.clone(),
        rt: LoopStatus {
            ticks: r(&stats.ticks),
            overruns: r(&stats.overruns),
            last_late_us: r(&stats.last_late_ns) as f64 / 1e3,
            max_late_us: r(&stats.max_late_ns) as f64 / 1e3,
            rate_hz: snap.rate_hz,
            io: io_status(&stats.io, now),
        },
    })
}

/// The bus and pose counters as the status reply's `loop.io`.
pub fn io_status(io: &crate::io::IoStats, now_ns: u64) -> IoStatus {
    let r = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
    let last = r(&io.pose_last_capture_ns);
    IoStatus {
        can: CanStatus {
            rx_frames: r(&io.can_rx_frames),
            tx_frames: r(&io.can_tx_frames),
            tx_dropped: r(&io.can_tx_dropped),
            invalid_frames: r(&io.can_invalid_frames),
            error_frames: r(&io.can_error_frames),
            bus_off: io.can_bus_off.load(Ordering::Relaxed),
            bus_offs: r(&io.can_bus_offs),
            state: crate::io::BusState::from_u8(io.can_state.load(Ordering::Relaxed))
                .name()
                .to_string(),
            error_passives: r(&io.can_error_passives),
            controller_errors: r(&io.can_controller_errors),
            downs: r(&io.can_downs),
            faulted_mask: r(&io.hw_faulted),
            known_mask: r(&io.hw_known),
        },
        vision: VisionStatus {
            fresh: io.pose_fresh.load(Ordering::Relaxed),
            last_pose_age_ms: (last != 0).then(|| now_ns.saturating_sub(last) as f64 / 1e6),
            received: r(&io.pose_received),
            accepted: r(&io.pose_accepted),
            rejected_malformed: r(&io.pose_malformed),
            rejected_not_detected: r(&io.pose_not_detected),
            rejected_out_of_order: r(&io.pose_out_of_order),
            rejected_stale: r(&io.pose_stale),
            rejected_teleport: r(&io.pose_teleports),
            rejected_other_source: r(&io.pose_other_source),
            reanchors: r(&io.pose_reanchors),
            frames_lost: r(&io.pose_frames_lost),
            publishers_alive: r(&io.pose_publishers_alive),
            publishers_dead: r(&io.pose_publishers_dead),
        },
    }
}

/// The socket thread's body: serves `server` until `stop`, answering reads from the shared
/// snapshot and passing commands through the mailbox.
pub fn serve(
    mut server: ControlServer,
    shared: &Shared,
    stats: &crate::rt::LoopStats,
    stop: &AtomicBool,
) {
    let mut next_ticket = 1u64;
    info!(socket = %server.path().display(), "control socket served");
    while !stop.load(Ordering::Acquire) {
        let snap = shared.snapshot();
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
                    Request::Status => Reply::Now(status_reply(&snap, stats)),
                    Request::Rewards => Reply::Line(Arc::clone(&snap.rewards)),
                    Request::Gait => Reply::Line(Arc::clone(&snap.gait)),
                    Request::Graph => Reply::Line(Arc::clone(&snap.graph)),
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
                    Request::Task { task } => {
                        next_ticket += 1;
                        shared.mailbox.submit(Command::Task(task), next_ticket);
                        Reply::Later(next_ticket)
                    }
                    Request::Fault { action, limb } => {
                        next_ticket += 1;
                        shared
                            .mailbox
                            .submit(Command::Fault { action, limb }, next_ticket);
                        Reply::Later(next_ticket)
                    }
                })
            },
            &mut |out: &mut Vec<(u64, String)>| shared.mailbox.take_replies(out),
        );
        // Woken by a client; the supervisor's replies are looked for at least every 5 ms.
        if !more {
            server.wait(Duration::from_millis(5));
        }
    }
}
#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::{Value, json};
    use std::io::{BufRead, BufReader};

    fn sock(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("softgait-ctl-{name}-{}.sock", std::process::id()))
    }

    /// Sends lines and reads one reply per line while polling the server on this thread.
    fn exchange(server: &mut ControlServer, lines: &[&str]) -> Vec<Value> {
        let mut client = UnixStream::connect(server.path()).unwrap();
        for l in lines {
            client.write_all(l.as_bytes()).unwrap();
            client.write_all(b"\n").unwrap();
        }
        client
            .set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        let mut reader = BufReader::new(client);
        let mut out = Vec::new();
        for _ in 0..500 {
            server.poll(|line| {
                let v: Value = serde_json::from_str(line).unwrap_or(json!(null));
                if v.get("cmd") == Some(&json!("echo")) {
                    json!({"ok": true, "echo": v["x"]}).to_string()
                } else {
                    json!({"ok": false, "error": "bad request"}).to_string()
                }
            });
            let mut s = String::new();
            if reader.read_line(&mut s).is_ok() && !s.is_empty() {
                out.push(serde_json::from_str(&s).unwrap());
                if out.len() == lines.len() {
                    break;
                }
            }
        }
        out
    }

    #[test]
    fn socket_is_0660_answers_lines_and_survives_garbage() {
        let path = sock("basic");
        let mut server = ControlServer::bind(&path).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o660);
        let replies = exchange(
            &mut server,
            &[
                r#"{"cmd":"echo","x":1}"#,
                "this is not json",
                r#"{"cmd":"echo","x":2}"#,
            ],
        );
        assert_eq!(replies.len(), 3);
        assert_eq!(replies[0]["echo"], json!(1));
        assert_eq!(replies[1]["ok"], json!(false));
        assert_eq!(replies[2]["echo"], json!(2));
        // A second server on the same live socket is refused; after drop, it is free again.
        assert!(ControlServer::bind(&path).is_err());
        drop(server);
        assert!(!path.exists());
    }

    #[test]
    fn stale_socket_is_replaced_but_a_plain_file_is_not() {
        let path = sock("stale");
        {
            let _l = UnixListener::bind(&path).unwrap();
        } // closed, file left behind: stale
        assert!(path.exists());
        let server = ControlServer::bind(&path).unwrap();
        drop(server);
        std::fs::write(&path, "not a socket").unwrap();
        let e = ControlServer::bind(&path).err().unwrap().to_string();
        assert!(e.contains("not a socket"), "{e}");
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn the_mailbox_coalesces_tasks_and_a_limbs_actions_and_gives_faults_first() {
        let mb = Mailbox::default();
        let task = |l: u32| match Request::parse(&format!(
            r#"{{"cmd":"task","task":{{"objective":"+x","l_max":{l}}}}}"#
        )) {
            Ok(Request::Task { task }) => task,
            other => panic!("{other:?}"),
        };
        mb.submit(Command::Task(task(3)), 1);
        mb.submit(Command::Task(task(4)), 2);
        mb.submit(
            Command::Fault {
                action: FaultAction::Set,
                limb: 2,
            },
            3,
        );
        mb.submit(
            Command::Fault {
                action: FaultAction::Clear,
                limb: 2,
            },
            4,
        );
        mb.submit(
            Command::Fault {
                action: FaultAction::Set,
                limb: 1,
            },
            5,
        );
        let mut done = Vec::new();
        mb.take_replies(&mut done);
        let tickets: Vec<u64> = done.iter().map(|d| d.0).collect();
        assert_eq!(tickets, [1, 3], "the replaced ones are answered at once");
        assert!(done.iter().all(|d| {
            serde_json::from_str::<Value>(&d.1).unwrap()["superseded"] == json!(true)
        }));
        assert_eq!(mb.superseded(), 1);
        let taken: Vec<(Command, u64)> = std::iter::from_fn(|| mb.take()).collect();
        assert_eq!(
            taken,
            [
                (
                    Command::Fault {
                        action: FaultAction::Clear,
                        limb: 2
                    },
                    4
                ),
                (
                    Command::Fault {
                        action: FaultAction::Set,
                        limb: 1
                    },
                    5
                ),
                (Command::Task(task(4)), 2),
            ]
        );
    }

    #[test]
    fn a_read_behind_a_command_waits_for_it_and_replies_keep_their_order() {
        let path = sock("order");
        let mut server = ControlServer::bind(&path).unwrap();
        let mut client = UnixStream::connect(server.path()).unwrap();
        client
            .write_all(b"{\"cmd\":\"task\"}\n{\"cmd\":\"status\"}\n")
            .unwrap();
        client
            .set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        let mut reader = BufReader::new(client);
        // The command is answered on the 50th pass; the status line must not be answered before.
        let mut asked = Vec::new();
        let mut out = Vec::new();
        for pass in 0..200 {
            let done = pass == 50;
            server.pump(
                |line, waiting, _| {
                    if line.contains("task") {
                        asked.push("task");
                        Some(Reply::Later(7))
                    } else if waiting {
                        None
                    } else {
                        asked.push("status");
                        Some(Reply::Now(
                            json!({"ok": true, "what": "status"}).to_string(),
                        ))
                    }
                },
                &mut |d: &mut Vec<(u64, String)>| {
                    if done {
                        d.push((7, json!({"ok": true, "what": "task"}).to_string()));
                    }
                },
            );
            let mut s = String::new();
            if reader.read_line(&mut s).is_ok() && !s.is_empty() {
                out.push(serde_json::from_str::<Value>(&s).unwrap()["what"].clone());
                if out.len() == 2 {
                    break;
                }
            }
            if pass < 50 {
                assert_eq!(asked, ["task"], "the status was answered before the task");
            }
        }
        assert_eq!(out, [json!("task"), json!("status")]);
    }

    #[test]
    fn a_client_that_stops_reading_is_dropped_and_others_are_served() {
        let path = sock("stall");
        let mut server = ControlServer::bind(&path).unwrap();
        server.set_stall(Duration::from_millis(300));
        let big = json!({"ok": true, "svg": "x".repeat(100_000)}).to_string();
        // Never reads; asks for big replies.
        let mut hog = UnixStream::connect(server.path()).unwrap();
        hog.set_nonblocking(true).unwrap();
        let t0 = std::time::Instant::now();
        let mut polite_answered = 0;
        while t0.elapsed() < Duration::from_secs(30) {
            let _ = hog.write(b"{\"cmd\":\"graph\"}\n");
            server.poll(|_| big.clone());
            if server.client_count() == 0 {
                break;
            }
            // Meanwhile another client is answered at once.
            if polite_answered < 3 {
                let replies = exchange(&mut server, &[r#"{"cmd":"echo","x":1}"#]);
                assert_eq!(replies.len(), 1);
                polite_answered += 1;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(
            server.client_count(),
            0,
            "the client that stopped reading is still there"
        );
        assert_eq!(polite_answered, 3);
    }

    #[test]
    fn requests_parse_and_bad_ones_are_named() {
        let r = Request::parse(r#"{"cmd":"fault","action":"set","limb":2}"#).unwrap();
        assert_eq!(
            r,
            Request::Fault {
                action: FaultAction::Set,
                limb: 2
            }
        );
        let r =
            Request::parse(r#"{"cmd":"task","task":{"objective":"-x","l_max":10,"eps_y":[-1,2]}}"#)
                .unwrap();
        match r {
            Request::Task { task } => {
                assert_eq!(task.objective.to_string(), "-x");
                assert_eq!(task.eps_y.unwrap().hi, 2.0);
            }
            other => panic!("{other:?}"),
        }
        let e = Request::parse(r#"{"cmd":"fly"}"#).unwrap_err().to_string();
        assert!(e.contains("unknown command `fly`"), "{e}");
        let e = Request::parse(r#"{"cmd":"status","limb":1}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("takes no `limb`"), "{e}");
        let e = Request::parse(r#"{"cmd":"status","extra":1}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field `extra`"), "{e}");
        let e = Request::parse(r#"{"cmd":"fault","action":"set"}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("needs `limb`"), "{e}");
    }
}
