//! The control socket: a Unix stream socket (mode 0660) speaking newline-delimited JSON, one
//! request object per line, one reply object per line.
//!
//! Requests (`cmd` names the command):
//!
//! ```text
//! {"cmd":"status"}
//! {"cmd":"task","task":{"objective":"+x","eps_y":1,"eps_theta":[-5,5],"l_max":15}}
//! {"cmd":"fault","action":"set","limb":2}          (or "clear")
//! {"cmd":"rewards"}                                 the learned table as CSV
//! {"cmd":"gait"}                                    the walk and its strip
//! {"cmd":"graph"}                                   the live graph as SVG
//! ```
//!
//! Every reply has `"ok"`: true with the command's data, or false with `"error"`. A malformed
//! request gets an error reply and the connection (and the daemon) go on. The server is
//! non-blocking and is polled by the supervisor thread, never the real-time loop.

use crate::executor::GaitProgram;
use crate::slot::Offer;
use crate::supervisor::Supervisor;
use serde::Deserialize;
use serde_json::{Value, json};
use std::io::{ErrorKind, Read, Write};
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Longest request line accepted.
pub const MAX_REQUEST: usize = 64 * 1024;

/// A control request.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    Status,
    Task { task: crate::config::Task },
    Fault { action: FaultAction, limb: usize },
    Rewards,
    Gait,
    Graph,
}

/// The wire form: every field any command takes; [`Request::parse`] checks that each command
/// gets exactly its own.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Wire {
    cmd: String,
    task: Option<crate::config::Task>,
    action: Option<FaultAction>,
    limb: Option<usize>,
}

impl Request {
    /// Parses one request line; the error says what is wrong.
    pub fn parse(line: &str) -> Result<Request, String> {
        let w: Wire = serde_json::from_str(line).map_err(|e| e.to_string())?;
        let given = |name: &str, present: bool| {
            if present {
                Err(format!("`{}` takes no `{name}`", w.cmd))
            } else {
                Ok(())
            }
        };
        let none_of = |task: bool, action: bool, limb: bool| -> Result<(), String> {
            given("task", task && w.task.is_some())?;
            given("action", action && w.action.is_some())?;
            given("limb", limb && w.limb.is_some())
        };
        match w.cmd.as_str() {
            "status" | "rewards" | "gait" | "graph" => {
                none_of(true, true, true)?;
                Ok(match w.cmd.as_str() {
                    "status" => Request::Status,
                    "rewards" => Request::Rewards,
                    "gait" => Request::Gait,
                    _ => Request::Graph,
                })
            }
            "task" => {
                none_of(false, true, true)?;
                let task = w.task.ok_or("`task` needs a `task` object")?;
                Ok(Request::Task { task })
            }
            "fault" => {
                none_of(true, false, false)?;
                Ok(Request::Fault {
                    action: w.action.ok_or("`fault` needs `action`: set or clear")?,
                    limb: w.limb.ok_or("`fault` needs `limb` (1-based)")?,
                })
            }
            other => Err(format!(
                "unknown command `{other}` (status, task, fault, rewards, gait, graph)"
            )),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultAction {
    Set,
    Clear,
}

/// Extra status the supervisor does not own (loop statistics, vision freshness), merged into
/// the status reply under `"loop"`.
pub type LoopStatus = Value;

/// Answers one request line.
pub fn dispatch(
    line: &str,
    sup: &mut Supervisor,
    offer: &mut Offer<GaitProgram>,
    loop_status: &LoopStatus,
) -> Value {
    let req = match Request::parse(line) {
        Ok(r) => r,
        Err(e) => return json!({"ok": false, "error": format!("bad request: {e}")}),
    };
    match req {
        Request::Status => json!({"ok": true, "status": sup.status(), "loop": loop_status}),
        Request::Task { task } => match sup.set_task(task, offer) {
            Ok(()) => json!({"ok": true, "plan": sup.status().plan}),
            Err(e) => json!({"ok": false, "error": e}),
        },
        Request::Fault { action, limb } => {
            let m = sup.learner().model().limbs();
            if !(1..=m).contains(&limb) {
                return json!({"ok": false, "error": format!("limb {limb}: the robot has limbs 1..={m}")});
            }
            match action {
                FaultAction::Set => sup.set_fault(limb, offer),
                FaultAction::Clear => sup.clear_fault(limb, offer),
            }
            json!({"ok": true, "faulty_limbs": sup.status().faulty_limbs, "plan": sup.status().plan})
        }
        Request::Rewards => json!({"ok": true, "csv": sup.rewards_csv()}),
        Request::Gait => match (sup.status().plan.as_ref(), sup.gait_strip()) {
            (Some(p), Some(strip)) => json!({"ok": true, "walk": p.walk, "strip": strip}),
            _ => json!({"ok": false, "error": "no gait yet"}),
        },
        Request::Graph => match sup.graph_svg() {
            Some(svg) => json!({"ok": true, "svg": svg}),
            None => json!({"ok": false, "error": "no gait yet"}),
        },
    }
}

struct Client {
    stream: UnixStream,
    buf: Vec<u8>,
}

/// The listening socket and its connected clients.
pub struct ControlServer {
    listener: UnixListener,
    path: PathBuf,
    clients: Vec<Client>,
}

#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error("control socket {path}: {message}")]
    Io { path: String, message: String },
}

impl ControlServer {
    /// Binds `path` with mode 0660. A stale socket file left by a dead daemon is replaced; a
    /// live one (something accepts connections) or a non-socket file is an error.
    pub fn bind(path: &Path) -> Result<ControlServer, ControlError> {
        let err = |message: String| ControlError::Io {
            path: path.display().to_string(),
            message,
        };
        if let Ok(meta) = std::fs::symlink_metadata(path) {
            if !meta.file_type().is_socket() {
                return Err(err("exists and is not a socket".into()));
            }
            if UnixStream::connect(path).is_ok() {
                return Err(err("another daemon is listening on it".into()));
            }
            std::fs::remove_file(path).map_err(|e| err(format!("cannot remove stale: {e}")))?;
        }
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| err(e.to_string()))?;
        }
        let listener = UnixListener::bind(path).map_err(|e| err(e.to_string()))?;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o660))
            .map_err(|e| err(format!("chmod 0660: {e}")))?;
        listener
            .set_nonblocking(true)
            .map_err(|e| err(e.to_string()))?;
        Ok(ControlServer {
            listener,
            path: path.to_path_buf(),
            clients: Vec::new(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Accepts new clients and answers every complete request line with `handle`. Never
    /// blocks on reading; a reply write may wait up to 200 ms for a slow client.
    pub fn poll(&mut self, mut handle: impl FnMut(&str) -> Value) {
        loop {
            match self.listener.accept() {
                Ok((stream, _)) => {
                    if stream.set_nonblocking(true).is_ok() {
                        self.clients.push(Client {
                            stream,
                            buf: Vec::new(),
                        });
                    }
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(_) => break,
            }
        }
        self.clients.retain_mut(|c| serve(c, &mut handle));
    }
}

impl Drop for ControlServer {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Reads what the client sent and answers complete lines; false when the client is gone.
fn serve(c: &mut Client, handle: &mut impl FnMut(&str) -> Value) -> bool {
    let mut chunk = [0u8; 4096];
    let mut open = true;
    loop {
        match c.stream.read(&mut chunk) {
            Ok(0) => {
                open = false;
                break;
            }
            Ok(n) => c.buf.extend_from_slice(&chunk[..n]),
            Err(e) if e.kind() == ErrorKind::WouldBlock => break,
            Err(e) if e.kind() == ErrorKind::Interrupted => continue,
            Err(_) => return false,
        }
    }
    while let Some(i) = c.buf.iter().position(|&b| b == b'\n') {
        let line: Vec<u8> = c.buf.drain(..=i).collect();
        let reply = match std::str::from_utf8(&line[..line.len() - 1]) {
            Ok(text) if text.trim().is_empty() => continue,
            Ok(text) => handle(text.trim()),
            Err(_) => json!({"ok": false, "error": "bad request: not UTF-8"}),
        };
        if !reply_line(&mut c.stream, &reply) {
            return false;
        }
    }
    if c.buf.len() > MAX_REQUEST {
        let reply =
            json!({"ok": false, "error": format!("request longer than {MAX_REQUEST} bytes")});
        reply_line(&mut c.stream, &reply);
        return false;
    }
    open
}

fn reply_line(stream: &mut UnixStream, v: &Value) -> bool {
    let mut text = v.to_string();
    text.push('\n');
    // Replies are written blocking with a timeout: a client that does not read is dropped.
    if stream.set_nonblocking(false).is_err()
        || stream
            .set_write_timeout(Some(Duration::from_millis(200)))
            .is_err()
    {
        return false;
    }
    let ok = stream.write_all(text.as_bytes()).is_ok();
    ok && stream.set_nonblocking(true).is_ok()
}

#[cfg(test)]
mod tests {
    use super::*;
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
                    json!({"ok": true, "echo": v["x"]})
                } else {
                    json!({"ok": false, "error": "bad request"})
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
        let e = Request::parse(r#"{"cmd":"fly"}"#).unwrap_err();
        assert!(e.contains("unknown command `fly`"), "{e}");
        let e = Request::parse(r#"{"cmd":"status","limb":1}"#).unwrap_err();
        assert!(e.contains("takes no `limb`"), "{e}");
        let e = Request::parse(r#"{"cmd":"status","extra":1}"#).unwrap_err();
        assert!(e.contains("unknown field `extra`"), "{e}");
        let e = Request::parse(r#"{"cmd":"fault","action":"set"}"#).unwrap_err();
        assert!(e.contains("needs `limb`"), "{e}");
    }
}
