//! `softgait status` against sockets that are not a healthy softgaitd: the real binary, a real
//! Unix socket. Its memory and its wait are bounded, and it says what went wrong.

use softgait::cli_exit::Exit;
use std::io::{Read, Write};
use std::os::unix::net::UnixListener;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Command, Output, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

fn socket(name: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("softgait-cli-{name}-{}.sock", std::process::id()));
    let _ = std::fs::remove_file(&p);
    p
}

/// Runs softgait with `args`, its address space capped at 2 GiB (so an unbounded read fails
/// fast instead of filling a shared machine) and killed after 60 s; its output, peak RSS in
/// KiB, and how long it ran.
// The child is reaped by wait4, which also gives its peak memory.
#[allow(clippy::zombie_processes)]
fn run(args: &[&str]) -> (Output, u64, Duration) {
    let t0 = Instant::now();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_softgait"));
    cmd.args(args).stdout(Stdio::piped()).stderr(Stdio::piped());
    // SAFETY: setrlimit only, between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            let lim = libc::rlimit {
                rlim_cur: 2 << 30,
                rlim_max: 2 << 30,
            };
            libc::setrlimit(libc::RLIMIT_AS, &lim);
            Ok(())
        });
    }
    let mut child = cmd.spawn().unwrap();
    let pid = child.id() as i32;
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let o = std::thread::spawn(move || {
        let mut b = Vec::new();
        let _ = out.read_to_end(&mut b);
        b
    });
    let e = std::thread::spawn(move || {
        let mut b = Vec::new();
        let _ = err.read_to_end(&mut b);
        b
    });
    let killer = {
        let done = Arc::new(AtomicBool::new(false));
        let d = Arc::clone(&done);
        std::thread::spawn(move || {
            let t0 = Instant::now();
            while !d.load(Ordering::Relaxed) {
                if t0.elapsed() > Duration::from_secs(60) {
                    // SAFETY: signalling our own child, not yet reaped.
                    unsafe { libc::kill(pid, libc::SIGKILL) };
                    break;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
        });
        done
    };
    let mut status = 0;
    // SAFETY: wait4 on our own child with valid out-pointers.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    assert_eq!(unsafe { libc::wait4(pid, &mut status, 0, &mut usage) }, pid);
    killer.store(true, Ordering::Relaxed);
    use std::os::unix::process::ExitStatusExt;
    let output = Output {
        status: std::process::ExitStatus::from_raw(status),
        stdout: o.join().unwrap(),
        stderr: e.join().unwrap(),
    };
    (output, usage.ru_maxrss as u64, t0.elapsed())
}

/// A server that accepts one client, reads its request and then does `then` with it.
fn server(path: &PathBuf, then: impl FnOnce(std::os::unix::net::UnixStream) + Send + 'static) {
    let l = UnixListener::bind(path).unwrap();
    std::thread::spawn(move || {
        if let Ok((mut s, _)) = l.accept() {
            let mut b = [0u8; 256];
            let _ = s.read(&mut b);
            then(s);
        }
    });
}

#[test]
fn a_reply_streaming_without_a_newline_is_refused_in_bounded_memory() {
    let path = socket("stream");
    server(&path, |mut s| {
        let junk = vec![b'x'; 1 << 16];
        while s.write_all(&junk).is_ok() {}
    });
    let (o, rss_kib, took) = run(&["status", "--socket", path.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(Exit::Unreachable.code().into()),
        "{err} after {took:?}"
    );
    assert!(
        err.contains("longer than 32 MiB without a newline"),
        "{err}"
    );
    // 32 MiB of reply at most, and the program around it.
    assert!(rss_kib < 128 * 1024, "peak RSS {rss_kib} KiB");
    std::fs::remove_file(&path).ok();
}

#[test]
fn a_daemon_that_hangs_up_is_an_error_not_a_signal() {
    // Accepts and closes at once, without reading: each run's request either meets a closed
    // peer (EPIPE: SIGPIPE would kill a CLI that wrote without MSG_NOSIGNAL, since SIGPIPE is
    // at its default there) or is dropped unread (the read sees the hang-up). Which one is the
    // scheduler's; both must be exit 4 with the reason.
    let path = socket("hangup");
    let l = UnixListener::bind(&path).unwrap();
    std::thread::spawn(move || {
        while let Ok((s, _)) = l.accept() {
            drop(s);
        }
    });
    for _ in 0..20 {
        let (o, _, _) = run(&["status", "--socket", path.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(
            o.status.code(),
            Some(Exit::Unreachable.code().into()),
            "{:?}: {err}",
            o.status
        );
        assert!(err.contains("the daemon closed the connection"), "{err}");
    }
    std::fs::remove_file(&path).ok();
}

#[test]
fn a_request_longer_than_the_daemon_takes_is_refused_before_connecting() {
    let dir = std::env::temp_dir().join(format!("softgait-cli-map-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let map = dir.join("crowded.toml");
    let mut text = String::from("[table]\nbounds = [-10, -50, 120, 50]\nrobot_radius = 3\n");
    for i in 0..3000 {
        let (x, y) = (f64::from(i % 100) * 1.1, f64::from(i / 100) * 3.0 - 45.0);
        text.push_str(&format!(
            "[[circle]]\ncenter = [{x:.1}, {y:.1}]\nradius = 0.5\n"
        ));
    }
    std::fs::write(&map, text).unwrap();
    let nowhere = socket("never-bound");
    let (o, _, _) = run(&[
        "map",
        map.to_str().unwrap(),
        "--socket",
        nowhere.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(Exit::Failed.code().into()), "{err}");
    assert!(
        err.contains("more than the 65536 the daemon takes in one request"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn under_json_an_unreachable_daemon_is_a_json_object_too() {
    let nowhere = socket("json-nowhere");
    let (o, _, _) = run(&["status", "--json", "--socket", nowhere.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(Exit::Unreachable.code().into()));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["ok"], false);
    assert_eq!(v["exit"], Exit::Unreachable.code());
    assert!(
        v["error"].as_str().unwrap().contains("cannot connect"),
        "{v}"
    );
}

#[test]
fn a_silent_socket_times_out_with_a_clear_error() {
    let path = socket("silent");
    server(&path, |s| {
        std::thread::sleep(Duration::from_secs(20));
        drop(s);
    });
    let (o, _, took) = run(&[
        "status",
        "--socket",
        path.to_str().unwrap(),
        "--timeout",
        "1",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(Exit::Unreachable.code().into()),
        "{err}"
    );
    assert!(err.contains("no complete reply within 1 s"), "{err}");
    assert!(took < Duration::from_secs(15), "{took:?}");
    // A reply that trickles in a byte at a time is held to the same whole-reply limit.
    let path2 = socket("trickle");
    server(&path2, |mut s| {
        for _ in 0..100 {
            if s.write_all(b"{").is_err() {
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    });
    let (o, _, took) = run(&[
        "status",
        "--socket",
        path2.to_str().unwrap(),
        "--timeout",
        "1",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(Exit::Unreachable.code().into()),
        "{err}"
    );
    assert!(err.contains("no complete reply within 1 s"), "{err}");
    assert!(took < Duration::from_secs(8), "{took:?}");
    std::fs::remove_file(&path).ok();
    std::fs::remove_file(&path2).ok();
}

/// A server that answers one request with `reply` and hands back the request line it read.
fn answering(path: &PathBuf, reply: &'static str) -> std::sync::mpsc::Receiver<String> {
    let (tx, rx) = std::sync::mpsc::channel();
    let l = UnixListener::bind(path).unwrap();
    std::thread::spawn(move || {
        if let Ok((mut s, _)) = l.accept() {
            let mut got = Vec::new();
            let mut b = [0u8; 4096];
            while !got.contains(&b'\n') {
                match s.read(&mut b) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => got.extend_from_slice(&b[..n]),
                }
            }
            let _ = s.write_all(reply.as_bytes());
            let _ = tx.send(String::from_utf8_lossy(&got).into_owned());
        }
    });
    rx
}

#[test]
fn a_daemon_of_another_protocol_version_is_named_with_both_versions() {
    let path = socket("version");
    let asked = answering(
        &path,
        "{\"ok\":true,\"version\":2,\"status\":{\"renamed\":1}}\n",
    );
    let (o, _, _) = run(&["status", "--socket", path.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(Exit::Unreachable.code().into()),
        "{err}"
    );
    assert!(
        err.contains(&format!(
            "softgait {} speaks control protocol 1, softgaitd speaks 2",
            env!("CARGO_PKG_VERSION")
        )),
        "{err}"
    );
    let line = asked.recv_timeout(Duration::from_secs(30)).unwrap();
    let req: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
    assert_eq!(req, serde_json::json!({"version": 1, "cmd": "status"}));
    std::fs::remove_file(&path).ok();
}

#[test]
fn softgait_task_refuses_a_bad_task_before_asking_the_daemon_and_names_the_option() {
    // Nothing listens there: a task that got as far as connecting would say so instead.
    let path = socket("no-daemon");
    for (args, want) in [
        (vec!["--l-max", "0"], "--l-max: must be at least 1"),
        (
            vec!["--l-max", "15", "--eps-y=-1"],
            "--eps-y: -1 is negative",
        ),
        (
            vec!["--l-max", "15", "--eps-theta", "5..2"],
            "--eps-theta: lower bound 5 is above upper bound 2",
        ),
        (
            vec!["--t-max", "1e300"],
            "--t-max: 1e300 s per period is more than the 3600 s",
        ),
        (
            vec!["--l-max", "3", "--t-max", "3"],
            "--t-max: give l_max or t_max, not both",
        ),
        (vec![], "give --l-max N"),
    ] {
        let mut all = vec![
            "task",
            "--socket",
            path.to_str().unwrap(),
            "--objective",
            "+x",
        ];
        all.extend(args.iter().copied());
        let (o, _, _) = run(&all);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(
            o.status.code(),
            Some(Exit::Usage.code().into()),
            "{args:?}: {err}"
        );
        assert!(err.contains(want), "{args:?}: want `{want}` in {err}");
        assert!(!err.contains("cannot connect"), "{err}");
    }
    let (o, _, _) = run(&[
        "task",
        "--socket",
        path.to_str().unwrap(),
        "--objective",
        "x",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(Exit::Usage.code().into()), "{err}");
    assert!(
        err.contains("invalid value 'x' for '--objective")
            && err.contains("[possible values: +x, -x, +y, -y, +theta, -theta]"),
        "{err}"
    );
}

#[test]
fn softgait_task_sends_the_planners_task_with_the_version() {
    let path = socket("task");
    let asked = answering(
        &path,
        "{\"ok\":true,\"version\":1,\"applied\":false,\"superseded\":true,\"message\":\"m\"}\n",
    );
    let (o, _, _) = run(&[
        "task",
        "--socket",
        path.to_str().unwrap(),
        "--objective",
        "-theta",
        "--eps-x=-0.5..2",
        "--eps-y",
        "1",
        "--t-max",
        "30.25",
    ]);
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(o.status.success(), "{err}");
    assert!(out.contains("task superseded"), "{out}");
    let line = asked.recv_timeout(Duration::from_secs(30)).unwrap();
    let req: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
    assert_eq!(
        req,
        serde_json::json!({"version": 1, "cmd": "task", "task": {
            "objective": "-theta", "eps_x": [-0.5, 2.0], "eps_y": 1.0, "t_max": 30.25}})
    );
    std::fs::remove_file(&path).ok();
}
