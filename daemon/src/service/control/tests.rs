//! The socket, the mailbox and the request parser, driven on this thread.

use super::mailbox::Mailbox;
use super::{Command, ControlServer, FaultAction, Reply, Request};
use serde_json::{Value, json};
use std::io::Write;
use std::io::{BufRead, BufReader};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::time::Duration;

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
    assert!(
        done.iter()
            .all(|d| { serde_json::from_str::<Value>(&d.1).unwrap()["superseded"] == json!(true) })
    );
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
fn an_oversized_line_is_answered_skipped_and_the_connection_goes_on() {
    let path = sock("oversized");
    let mut server = ControlServer::bind(&path).unwrap();
    let client = UnixStream::connect(server.path()).unwrap();
    let mut writer = client.try_clone().unwrap();
    // 1 MB: more than the socket's buffer, so the write blocks until the server has read past
    // MAX_REQUEST (the old server closed there, and this write failed with EPIPE).
    let sent = std::thread::spawn(move || {
        let mut bytes = vec![b'['; 1 << 20];
        bytes.extend_from_slice(b"\n{\"cmd\":\"echo\",\"x\":2}\n");
        // Just over the bound, its newline in the read that crosses it.
        bytes.extend(std::iter::repeat_n(b'[', super::MAX_REQUEST + 64));
        bytes.extend_from_slice(b"\n{\"cmd\":\"echo\",\"x\":3}\n");
        writer.write_all(&bytes)
    });
    client
        .set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let mut reader = BufReader::new(client);
    let mut replies: Vec<Value> = Vec::new();
    let t0 = std::time::Instant::now();
    while replies.len() < 4 && t0.elapsed() < Duration::from_secs(30) {
        server.poll(|line| {
            let v: Value = serde_json::from_str(line).unwrap_or(json!(null));
            json!({"ok": true, "echo": v["x"]}).to_string()
        });
        let mut s = String::new();
        if reader.read_line(&mut s).is_ok() && !s.is_empty() {
            replies.push(serde_json::from_str(&s).unwrap());
        }
    }
    let written = sent.join().unwrap();
    assert!(written.is_ok(), "the client's write failed: {written:?}");
    assert_eq!(replies.len(), 4, "replies: {replies:?}");
    for refused in [&replies[0], &replies[2]] {
        assert_eq!(refused["ok"], json!(false));
        let error = refused["error"].as_str().unwrap_or_default();
        assert!(error.contains("longer than 65536 bytes"), "{error}");
    }
    assert_eq!(replies[1]["echo"], json!(2), "the next line is answered");
    assert_eq!(replies[3]["echo"], json!(3));
    assert_eq!(server.client_count(), 1, "the connection goes on");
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

/// Serves one pass: `watch` lines become watchers (their first line `{"n":0}`), others echo.
fn pump_watch(server: &mut ControlServer) {
    server.pump(
        |line, _, _| {
            Some(if line.contains("watch") {
                Reply::Watch(json!({"ok": true, "n": 0}).to_string())
            } else {
                Reply::Now(json!({"ok": true, "echo": line}).to_string())
            })
        },
        &mut |_| {},
    );
}

#[test]
fn a_watcher_gets_each_status_and_one_that_never_reads_is_dropped() {
    let path = sock("watch");
    let mut server = ControlServer::bind(&path).unwrap();
    // Long enough that the deaf watcher is skipped (its buffers full) before it is dropped,
    // however this thread is descheduled on a loaded machine.
    server.set_stall(Duration::from_secs(2));
    let mut watcher = UnixStream::connect(server.path()).unwrap();
    watcher.write_all(b"{\"cmd\":\"watch\"}\n").unwrap();
    // Watches, and never reads.
    let mut deaf = UnixStream::connect(server.path()).unwrap();
    deaf.write_all(b"{\"cmd\":\"watch\"}\n").unwrap();
    for _ in 0..200 {
        pump_watch(&mut server);
        if server.watchers() == 2 {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(server.watchers(), 2);
    watcher
        .set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let mut reader = BufReader::new(watcher.try_clone().unwrap());
    let mut got: Vec<Value> = Vec::new();
    let mut read = |got: &mut Vec<Value>| {
        let mut s = String::new();
        while reader.read_line(&mut s).is_ok() && s.ends_with('\n') {
            got.push(serde_json::from_str(&s).unwrap());
            s.clear();
        }
    };
    // Statuses of 20 kB, sent while the deaf one's buffers fill: the watcher gets each in
    // order; the deaf one skips what does not fit and is dropped once it has read nothing for
    // the stall time.
    let filler = "x".repeat(20_000);
    let (mut skipped, mut n) = (0, 0);
    let t0 = std::time::Instant::now();
    while server.watchers() == 2 && t0.elapsed() < Duration::from_secs(30) {
        n += 1;
        let line = super::reply::line_of(json!({"ok": true, "n": n, "pad": filler}).to_string());
        skipped += server.broadcast(&line);
        pump_watch(&mut server);
        read(&mut got);
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(
        server.watchers(),
        1,
        "the watcher that never reads is still there"
    );
    assert!(
        skipped > 0,
        "the deaf watcher was never skipped: its buffer grew"
    );
    // The one that reads has had every line, and goes on getting them; a request on its
    // connection is still answered.
    watcher.write_all(b"{\"cmd\":\"echo\"}\n").unwrap();
    server.broadcast(&super::reply::line_of(
        json!({"ok": true, "n": n + 1}).to_string(),
    ));
    for _ in 0..200 {
        pump_watch(&mut server);
        read(&mut got);
        if got.iter().any(|v| v.get("echo").is_some()) && got.iter().any(|v| v["n"] == json!(n + 1))
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let ns: Vec<i64> = got.iter().filter_map(|v| v["n"].as_i64()).collect();
    assert_eq!(ns, (0..=n + 1).collect::<Vec<_>>());
    assert!(
        got.iter().any(|v| v.get("echo").is_some()),
        "{:?}",
        got.len()
    );
    // Closing ends the watch.
    drop(reader);
    drop(watcher);
    for _ in 0..200 {
        pump_watch(&mut server);
        server.broadcast(&super::reply::line_of("{\"ok\":true}".into()));
        if server.watchers() == 0 {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(server.watchers(), 0);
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
    let r = Request::parse(r#"{"cmd":"task","task":{"objective":"-x","l_max":10,"eps_y":[-1,2]}}"#)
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
