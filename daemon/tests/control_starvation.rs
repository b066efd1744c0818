//! The control socket under clients that misbehave, on the daemon's real threads: the real-time
//! loop (`rt::run_loop`, 1 kHz) and the supervisor (`supervisor::run_thread`) with its control
//! socket, the real ILP, simulated limbs and camera, driven over the real Unix socket. Every
//! bound is generous (a loaded machine, a CPU hog on one core): the old supervisor-polled socket
//! missed each by seconds.

mod support;
use serde_json::{Value, json};
use softgait::config::Config;
use softgait::pose::Pose;
use softgait::rt::LoopStats;
use softgait::service::control::ControlServer;
use softgait::service::threads::run_thread;
use softgait::supervisor::Supervisor;
use softgait_rt::executor::{ExecParams, Executor};
use softgait_rt::hardware::{Feedback, Hardware, PoseSource};
use softgait_rt::ring::ring;
use softgait_rt::run::{LoopParts, RtSettings, run_loop};
use softgait_rt::sim::SimRobot;
use softgait_rt::slot::slot;
use std::io::{BufRead, BufReader, ErrorKind, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use support::{PAPER_ROBOT_WIRING, paper_truth};

const MS: u64 = 1_000_000;
/// What "answered promptly" means here: the new server answers in milliseconds; the old one
/// took 6 s and more under these clients.
const PROMPT: Duration = Duration::from_secs(2);

/// These tests time replies, so they run one at a time: four daemons with their 1 kHz loops, a
/// flooding client and thirty more in parallel on a two-core machine with a CPU hog measured the
/// host's oversubscription (a fault's re-plan 6.3 s late in one clean-clone run), not the daemon.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// The simulated robot, with a hardware fault the test can set from outside the loop.
struct Robot {
    sim: SimRobot,
    fault: Arc<AtomicU32>,
}

impl Hardware for Robot {
    fn read(&mut self, now_ns: u64) -> Feedback {
        self.sim.faulted = self.fault.load(Ordering::Relaxed);
        self.sim.read(now_ns)
    }
    fn write(&mut self, now_ns: u64, commands: &softgait_rt::hardware::Commands) {
        self.sim.write(now_ns, commands)
    }
}

impl PoseSource for Robot {
    fn latest_pose(&mut self, now_ns: u64) -> Option<Pose> {
        self.sim.latest_pose(now_ns)
    }
}

struct Daemon {
    dir: PathBuf,
    sock: PathBuf,
    fault: Arc<AtomicU32>,
    stop_loop: Arc<AtomicBool>,
    stop_sup: Arc<AtomicBool>,
    rt: Option<JoinHandle<()>>,
    sv: Option<JoinHandle<Supervisor>>,
    /// Dropped last, after the threads have stopped.
    _one_at_a_time: MutexGuard<'static, ()>,
}

impl Daemon {
    fn start(name: &str) -> Daemon {
        // A test that failed holding the lock poisoned it; the next one may still run.
        let serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let dir = std::env::temp_dir().join(format!("softgait-ctl-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let text = format!(
            r#"{PAPER_ROBOT_WIRING}
[transition]
timeout_s = 2.0
settle_s = 0.02
[task]
objective = "+x"
eps_y = 1
eps_theta = 5
l_max = 15
[learning]
prior = "{}/../examples/paper-rewards.csv"
[state]
dir = "{}"
"#,
            env!("CARGO_MANIFEST_DIR"),
            dir.display()
        );
        let cfg = Config::parse(&text, "test.toml", Path::new("/")).unwrap();
        let mut sim = SimRobot::new(3, paper_truth());
        sim.heat_ns = 30 * MS;
        sim.cool_ns = 60 * MS;
        sim.frame_ns = 5 * MS;
        let fault = Arc::new(AtomicU32::new(0));
        let (offer, take) = slot();
        let (tx, rx) = ring::<_, 4096>();
        let parts = LoopParts {
            executor: Executor::new(ExecParams::from(&cfg)),
            io: Robot {
                sim,
                fault: Arc::clone(&fault),
            },
            gaits: take,
            events: tx,
        };
        let stats = Arc::new(LoopStats::default());
        let stop_loop = Arc::new(AtomicBool::new(false));
        let stop_sup = Arc::new(AtomicBool::new(false));
        let sock = dir.join("control.sock");
        let control = ControlServer::bind(&sock).unwrap();
        let sup = Supervisor::new(cfg).unwrap();
        let rt = {
            let (stats, stop) = (Arc::clone(&stats), Arc::clone(&stop_loop));
            std::thread::spawn(move || {
                run_loop(RtSettings::default(), MS, parts, &stats, &stop);
            })
        };
        let sv = {
            let (stats, stop) = (Arc::clone(&stats), Arc::clone(&stop_sup));
            std::thread::spawn(move || run_thread(sup, rx, offer, Some(control), stats, stop, 2))
        };
        let d = Daemon {
            dir,
            sock,
            fault,
            stop_loop,
            stop_sup,
            rt: Some(rt),
            sv: Some(sv),
            _one_at_a_time: serial,
        };
        d.wait_for("walking", Duration::from_secs(30), |st| {
            st["status"]["mode"] == json!("walking")
                && st["status"]["running_generation"].as_u64().is_some()
        });
        d
    }

    /// One request on a new connection (as `softgait` does); the reply and how long it took.
    fn ask(&self, req: &str) -> (Value, Duration) {
        let t0 = Instant::now();
        let mut s = UnixStream::connect(&self.sock).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        s.write_all(format!("{req}\n").as_bytes()).unwrap();
        let mut line = String::new();
        let r = BufReader::new(s).read_line(&mut line);
        let took = t0.elapsed();
        match r {
            Ok(n) if n > 0 => (serde_json::from_str(&line).unwrap(), took),
            other => panic!("no reply to {req} after {took:?}: {other:?}"),
        }
    }

    fn status(&self) -> Value {
        self.ask(r#"{"cmd":"status"}"#).0
    }

    /// Polls the status until `cond` holds, up to `limit`.
    fn wait_for(&self, what: &str, limit: Duration, cond: impl Fn(&Value) -> bool) -> Value {
        let t0 = Instant::now();
        loop {
            let st = self.status();
            if cond(&st) {
                return st;
            }
            assert!(t0.elapsed() < limit, "{what} not within {limit:?}: {st}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn generation(st: &Value) -> u64 {
        st["status"]["plan"]["generation"].as_u64().unwrap()
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        self.stop_loop.store(true, Ordering::Release);
        if let Some(rt) = self.rt.take() {
            let _ = rt.join();
        }
        self.stop_sup.store(true, Ordering::Release);
        if let Some(sv) = self.sv.take() {
            let _ = sv.join();
        }
        std::fs::remove_dir_all(&self.dir).ok();
    }
}

fn task_line(objective: &str, l_max: u32) -> String {
    format!(
        r#"{{"cmd":"task","task":{{"objective":"{objective}","eps_y":1,"eps_theta":5,"l_max":{l_max}}}}}"#
    )
}

#[test]
fn thirty_clients_that_send_graph_and_never_read_do_not_delay_status() {
    let d = Daemon::start("never-read");
    let before = d.status()["status"]["observations"].as_u64().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    // Each attacker keeps asking for the graph on its connection and never reads; when the
    // daemon drops it, it connects again.
    let attackers: Vec<_> = (0..30)
        .map(|_| {
            let (sock, stop) = (d.sock.clone(), Arc::clone(&stop));
            std::thread::spawn(move || {
                let req = r#"{"cmd":"graph"}"#.to_string() + "\n";
                let mut conn: Option<UnixStream> = None;
                while !stop.load(Ordering::Relaxed) {
                    let s = match conn.as_mut() {
                        Some(s) => s,
                        None => {
                            let Ok(s) = UnixStream::connect(&sock) else {
                                std::thread::sleep(Duration::from_millis(10));
                                continue;
                            };
                            s.set_nonblocking(true).unwrap();
                            conn.insert(s)
                        }
                    };
                    match s.write(req.as_bytes()) {
                        Ok(_) => {}
                        Err(e) if e.kind() == ErrorKind::WouldBlock => {
                            std::thread::sleep(Duration::from_millis(20))
                        }
                        Err(_) => conn = None,
                    }
                }
            })
        })
        .collect();
    // Let them fill the daemon's view, then ask as the operator would, again and again.
    std::thread::sleep(Duration::from_millis(500));
    let mut worst = Duration::ZERO;
    let t0 = Instant::now();
    let mut answered = 0;
    while t0.elapsed() < Duration::from_secs(4) {
        let (st, took) = d.ask(r#"{"cmd":"status"}"#);
        assert_eq!(st["ok"], json!(true), "{st}");
        worst = worst.max(took);
        answered += 1;
        let (g, took) = d.ask(r#"{"cmd":"graph"}"#);
        assert!(g["svg"].as_str().unwrap().starts_with("<svg"), "{g}");
        worst = worst.max(took);
    }
    // The command line itself, as an operator runs it.
    let mut cli = Duration::ZERO;
    for _ in 0..3 {
        let t0 = Instant::now();
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_softgait"))
            .args(["status", "--json", "--socket"])
            .arg(&d.sock)
            .output()
            .unwrap();
        cli = cli.max(t0.elapsed());
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    stop.store(true, Ordering::Relaxed);
    for a in attackers {
        a.join().unwrap();
    }
    eprintln!(
        "{answered} status requests under 30 never-reading clients; slowest reply {worst:?}; \
         softgait status {cli:?}"
    );
    assert!(cli < PROMPT, "softgait status took {cli:?}");
    assert!(worst < PROMPT, "a reply took {worst:?}");
    // The supervisor went on learning meanwhile.
    let after = d.status()["status"]["observations"].as_u64().unwrap();
    assert!(
        after > before,
        "no transition observed during the attack: {before} -> {after}"
    );
}

#[test]
fn two_hundred_pipelined_tasks_coalesce_into_a_couple_of_replans() {
    let d = Daemon::start("pipelined");
    let g0 = Daemon::generation(&d.status());
    // 200 task changes in one write, the last one -x; every reply in order.
    let mut batch = String::new();
    for i in 0..199 {
        batch += &task_line("+x", 2 + i % 14);
        batch.push('\n');
    }
    batch += &task_line("-x", 15);
    batch.push('\n');
    let mut s = UnixStream::connect(&d.sock).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    s.write_all(batch.as_bytes()).unwrap();
    // A status asked meanwhile on another connection is answered promptly.
    let (st, took) = d.ask(r#"{"cmd":"status"}"#);
    assert_eq!(st["ok"], json!(true));
    assert!(took < PROMPT, "status took {took:?} behind 200 tasks");
    let mut reader = BufReader::new(s);
    let mut replies = Vec::new();
    for _ in 0..200 {
        let mut line = String::new();
        reader.read_line(&mut line).unwrap();
        replies.push(serde_json::from_str::<Value>(&line).unwrap());
    }
    let applied: Vec<usize> = (0..200)
        .filter(|&i| replies[i]["applied"] == json!(true))
        .collect();
    let superseded = replies
        .iter()
        .filter(|r| r["superseded"] == json!(true))
        .count();
    eprintln!(
        "200 pipelined tasks: {} planned ({applied:?}), {superseded} superseded",
        applied.len()
    );
    assert!(
        replies.iter().all(|r| r["ok"] == json!(true)),
        "{replies:?}"
    );
    assert_eq!(applied.len() + superseded, 200);
    assert!(
        applied.len() <= 3,
        "{} re-plans for 200 pipelined tasks",
        applied.len()
    );
    // The last task counts, and its reply has its plan.
    assert_eq!(applied.last(), Some(&199));
    assert!(replies[199]["plan"]["planned"][0].as_f64().unwrap() < -10.0);
    let st = d.status();
    assert!(
        st["status"]["plan"]["planned"][0].as_f64().unwrap() < -10.0,
        "{st}"
    );
    let g1 = Daemon::generation(&st);
    assert!(g1 - g0 <= 4, "{} plans offered for 200 tasks", g1 - g0);

    // 200 more from a client that goes away at once: what it sent is not planned 200 times
    // after it has gone (requests it can no longer be answered are dropped with it).
    let mut batch = String::new();
    for i in 0..200 {
        batch += &task_line(if i % 2 == 0 { "+x" } else { "-x" }, 2 + i % 14);
        batch.push('\n');
    }
    let mut s = UnixStream::connect(&d.sock).unwrap();
    s.write_all(batch.as_bytes()).unwrap();
    drop(s);
    // Settled: the plan generation stays the same for a second.
    let t0 = Instant::now();
    let mut last = (Daemon::generation(&d.status()), Instant::now());
    while last.1.elapsed() < Duration::from_secs(1) {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "re-plans never stopped"
        );
        std::thread::sleep(Duration::from_millis(100));
        let g = Daemon::generation(&d.status());
        if g != last.0 {
            last = (g, Instant::now());
        }
    }
    assert!(
        last.0 - g1 <= 3,
        "{} plans for 200 tasks of a client that left",
        last.0 - g1
    );
}

#[test]
fn huge_l_max_and_t_max_are_refused_at_once_naming_the_field() {
    let d = Daemon::start("bounds");
    let (r, took) = d.ask(
        r#"{"cmd":"task","task":{"objective":"+x","eps_y":1,"eps_theta":5,"l_max":4294967295}}"#,
    );
    assert_eq!(r["ok"], json!(false), "{r}");
    let e = r["error"].as_str().unwrap();
    assert!(
        e.contains("task.l_max") && e.contains("more than the 1000"),
        "{e}"
    );
    assert!(took < PROMPT, "{took:?}");
    let (r, took) = d.ask(r#"{"cmd":"task","task":{"objective":"+x","t_max":1e300}}"#);
    let e = r["error"].as_str().unwrap();
    assert!(e.contains("task.t_max") && e.contains("3600"), "{e}");
    assert!(took < PROMPT, "{took:?}");
    let (r, _) = d.ask(r#"{"cmd":"task","task":{"objective":"+x","eps_y":-1,"l_max":15}}"#);
    let e = r["error"].as_str().unwrap();
    assert!(e.contains("-1 is negative"), "{e}");
    // The robot kept its task; the largest allowed l_max is planned.
    let (r, took) = d.ask(&task_line("+x", 1000));
    assert_eq!(r["applied"], json!(true), "{r}");
    eprintln!("task with l_max 1000 planned in {took:?}");
    assert!(took < Duration::from_secs(15), "{took:?}");
    let (r, took) =
        d.ask(r#"{"cmd":"task","task":{"objective":"+x","eps_y":1,"eps_theta":5,"t_max":3600}}"#);
    assert_eq!(r["applied"], json!(true), "{r}");
    eprintln!("task with t_max 3600 s planned in {took:?}");
    assert!(took < Duration::from_secs(15), "{took:?}");
}

#[test]
fn a_fault_is_replanned_ahead_of_queued_socket_work() {
    let d = Daemon::start("fault-first");
    // A client floods task changes (64 KiB at a time) and reads its replies in the background.
    let stop = Arc::new(AtomicBool::new(false));
    let flood = {
        let (sock, stop) = (d.sock.clone(), Arc::clone(&stop));
        std::thread::spawn(move || {
            let s = UnixStream::connect(&sock).unwrap();
            let mut reader = s.try_clone().unwrap();
            let drain = std::thread::spawn(move || {
                let mut buf = [0u8; 65536];
                while matches!(reader.read(&mut buf), Ok(n) if n > 0) {}
            });
            let mut s = s;
            let mut batch = String::new();
            let mut i = 0;
            while batch.len() < 64 * 1024 {
                batch += &task_line(if i % 2 == 0 { "+x" } else { "-x" }, 15);
                batch.push('\n');
                i += 1;
            }
            while !stop.load(Ordering::Relaxed) {
                if s.write_all(batch.as_bytes()).is_err() {
                    break;
                }
                // Over a thousand tasks a millisecond keep the mailbox full; spinning on the
                // write would only take a core from the daemon under test.
                std::thread::sleep(Duration::from_millis(1));
            }
            let _ = s.shutdown(std::net::Shutdown::Both);
            drain.join().unwrap();
        })
    };
    std::thread::sleep(Duration::from_millis(300));
    // Limb 2's coil opens: the re-plan without it must not wait for the flood.
    let t0 = Instant::now();
    d.fault.store(0b010, Ordering::Relaxed);
    let st = d.wait_for("a plan without limb 2", Duration::from_secs(60), |st| {
        st["status"]["plan"]["stuck_limbs"]
            .as_array()
            .is_some_and(|a| a.contains(&json!(2)))
    });
    let took = t0.elapsed();
    stop.store(true, Ordering::Relaxed);
    flood.join().unwrap();
    eprintln!("fault to its re-plan under a task flood: {took:?}");
    assert_eq!(st["status"]["faulty_limbs"], json!([2]), "{st}");
    assert!(took < PROMPT, "the fault's re-plan came {took:?} after it");
}
