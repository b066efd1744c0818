//! The listening socket, its clients and their bounds: reading lines, keeping replies in request
//! order, writing without blocking, dropping clients that stop reading.

use super::reply::{bad_request, line_of};
use super::{MAX_CLIENTS, MAX_PENDING, MAX_REQUEST, MAX_UNSENT, SOFT_UNSENT, STALL};
use crate::protocol::ErrorReply;
use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tracing::warn;

/// What a request line became: a reply now (its JSON text, or an already rendered shared
/// line), or the ticket of a command whose reply comes later.
pub enum Reply {
    Now(String),
    Line(Arc<[u8]>),
    Later(u64),
    /// This line now, and the client watches: it gets each line [`ControlServer::broadcast`]
    /// sends from then on.
    Watch(String),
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
    /// The line being read was longer than [`MAX_REQUEST`] and is answered: its rest is
    /// read and dropped up to its newline, and the connection goes on with the next line.
    /// (Closing instead would fail the client's own write with EPIPE, losing the reply.)
    skipping: bool,
    /// Complete lines left for the next pass (the per-pass limit).
    more: bool,
    stall: Duration,
    /// Dropped: a reason to log, or None for a plain close.
    gone: Option<Option<String>>,
    /// It asked to watch: broadcast lines go to it too.
    watching: bool,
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
        self.drop_gone();
        // Lines already read wait for the next pass: no need to wait for the socket then.
        self.clients.iter().any(|c| c.more)
    }

    /// Removes the clients that are gone, logging why (rate-limited).
    fn drop_gone(&mut self) {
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
                        skipping: false,
                        more: false,
                        stall: STALL,
                        gone: None,
                        watching: false,
                    });
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                // WouldBlock: no one else; other errors (out of fds): try next time.
                Err(_) => break,
            }
        }
    }

    /// Sends `line` to every watching client that has room for it: one with
    /// [`SOFT_UNSENT`] bytes already waiting skips it (each line is a whole status, so the
    /// next one it takes is the newest, and what it missed is in the counters), and one that
    /// reads nothing is dropped after [`STALL`] like any client. Returns how many skipped it.
    pub fn broadcast(&mut self, line: &Arc<[u8]>) -> usize {
        let mut skipped = 0;
        for c in self
            .clients
            .iter_mut()
            .filter(|c| c.watching && c.gone.is_none())
        {
            if c.blocked() {
                skipped += 1;
                // A full buffer still counts toward the stall.
                flush(c);
                continue;
            }
            c.pending.push_back(Pending::Ready(Arc::clone(line)));
            flush(c);
        }
        self.drop_gone();
        skipped
    }

    /// How many clients watch.
    pub fn watchers(&self) -> usize {
        self.clients.iter().filter(|c| c.watching).count()
    }

    /// Waits up to `timeout` until a client or the listener is ready (poll(2)).
    /// Whether a client waits for a command's reply, which the supervisor gives through the
    /// mailbox (no descriptor to wake this thread, so it is looked for on a timer).
    pub fn awaits_reply(&self) -> bool {
        self.clients.iter().any(Client::waiting)
    }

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
                    let mut data = &chunk[..n];
                    if c.skipping {
                        match data.iter().position(|&b| b == b'\n') {
                            Some(i) => {
                                c.skipping = false;
                                data = &data[i + 1..];
                            }
                            None => data = &[],
                        }
                    }
                    c.inbuf.extend_from_slice(data);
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
        c.pending.push_back(Pending::Ready(too_long()));
        c.inbuf.clear();
        c.skipping = true;
    }
    flush(c);
    let done = c.eof && c.pending.is_empty() && c.unsent() == 0;
    if done && c.gone.is_none() {
        c.gone = Some(None);
    }
}

/// The reply to a request line longer than [`MAX_REQUEST`].
fn too_long() -> Arc<[u8]> {
    line_of(ErrorReply::new(format!("request longer than {MAX_REQUEST} bytes")).line())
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
            // Its newline came in the read that crossed the bound: refused all the same.
            _ if end - start > MAX_REQUEST => Some(Reply::Line(too_long())),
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
            Some(Reply::Watch(v)) => {
                c.pending.push_back(Pending::Ready(line_of(v)));
                c.watching = true;
            }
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
