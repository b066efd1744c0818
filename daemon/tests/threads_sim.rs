//! The daemon's two threads on the real clock: the real-time loop (`rt::run_loop`, 1 kHz) and
//! the supervisor (`supervisor::run_thread`) with its control socket, around simulated limbs and
//! camera (fast coils, so a second of wall time is many transitions). Talks to the daemon over
//! the real Unix socket; stops it and checks the safe state and the saved rewards.

mod support;
use serde_json::{Value, json};
use softgait::config::Config;
use softgait::rt::LoopStats;
use softgait::service::control::ControlServer;
use softgait::service::threads::run_thread;
use softgait::supervisor::Supervisor;
use softgait::supervisor::learning::LEARNED_FILE;
use softgait_rt::executor::{ExecParams, Executor};
use softgait_rt::ring::ring;
use softgait_rt::run::{LoopParts, RtSettings, run_loop};
use softgait_rt::sim::SimRobot;
use softgait_rt::slot::slot;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use support::{PAPER_ROBOT_WIRING, paper_truth};

const MS: u64 = 1_000_000;

fn config(state_dir: &Path) -> Config {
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
# SimRobot moves the body by the commanded arc once all limbs arrive, whatever order they switch
# in (its 1 s heating and 2 s cooling put them a second apart): no sample is two arcs' sum here.
max_switch_spread_ms = 60000
prior = "{}/../examples/paper-rewards.csv"
[state]
dir = "{}"
"#,
        env!("CARGO_MANIFEST_DIR"),
        state_dir.display()
    );
    Config::parse(&text, "test.toml", Path::new("/")).unwrap()
}

fn ask(path: &Path, req: &str) -> Value {
    let mut s = UnixStream::connect(path).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    s.write_all(req.as_bytes()).unwrap();
    s.write_all(b"\n").unwrap();
    let mut line = String::new();
    BufReader::new(s).read_line(&mut line).unwrap();
    serde_json::from_str(&line).unwrap()
}

#[test]
fn two_threads_walk_take_a_fault_over_the_socket_and_stop_safe() {
    let dir = std::env::temp_dir().join(format!("softgait-threads-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = config(&dir);
    // The surface is the paper's (as the prior says), so no drift interferes.
    let mut robot = SimRobot::new(3, paper_truth());
    robot.heat_ns = 30 * MS;
    robot.cool_ns = 60 * MS;
    robot.frame_ns = 5 * MS;
    let (offer, take) = slot();
    let (tx, rx) = ring::<_, 4096>();
    let parts = LoopParts {
        executor: Executor::new(ExecParams::from(&cfg)),
        io: robot,
        gaits: take,
        events: tx,
    };
    let stats = Arc::new(LoopStats::default());
    // What the vision io (io::vision) writes each tick in the daemon: SimRobot's camera is on
    // throughout, and SimRobot is not that io, so the cell is set here.
    stats.io.pose_fresh.store(true, Ordering::Relaxed);
    let stop_loop = Arc::new(AtomicBool::new(false));
    let stop_sup = Arc::new(AtomicBool::new(false));
    let sock = dir.join("control.sock");
    let control = ControlServer::bind(&sock).unwrap();
    let sup = Supervisor::new(cfg.clone()).unwrap();
    // systemd's notify socket, as a datagram socket here: the supervisor thread sends STATUS=.
    let notify_path = dir.join("notify.sock");
    let notify = std::os::unix::net::UnixDatagram::bind(&notify_path).unwrap();
    notify.set_nonblocking(true).unwrap();
    // SAFETY: the only test of this binary, and no other thread runs yet.
    unsafe { std::env::set_var("NOTIFY_SOCKET", &notify_path) };

    let rt = {
        let (stats, stop) = (Arc::clone(&stats), Arc::clone(&stop_loop));
        std::thread::spawn(move || run_loop(RtSettings::default(), MS, parts, &stats, &stop))
    };
    let sv = {
        let (stats, stop) = (Arc::clone(&stats), Arc::clone(&stop_sup));
        std::thread::spawn(move || run_thread(sup, rx, offer, Some(control), stats, stop, 2))
    };

    // Waits (up to 20 s, for a loaded machine) until the status satisfies `cond`.
    let wait_for = |what: &str, cond: &dyn Fn(&Value) -> bool| -> Value {
        let mut st = json!(null);
        for _ in 0..200 {
            st = ask(&sock, r#"{"cmd":"status"}"#);
            if cond(&st) {
                return st;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        panic!("{what}: {st}");
    };
    let st = wait_for("walking", &|st| {
        st["status"]["mode"] == json!("walking")
            && st["loop"]["ticks"].as_u64().unwrap_or(0) > 1000
            && st["status"]["observations"].as_u64().unwrap_or(0) > 5
    });
    let first = st["status"]["observations"].as_u64().unwrap();
    // The loop's latency histogram, live: every tick so far, quantiles in order.
    let lat = &st["loop"]["latency"];
    let count = lat["count"].as_u64().unwrap();
    assert!(
        count + 50 >= st["loop"]["ticks"].as_u64().unwrap() && count > 1000,
        "{st}"
    );
    let q = |k: &str| lat[k].as_f64().unwrap();
    assert!(
        q("p50_us") <= q("p99_us") && q("p99_us") <= q("max_us"),
        "{lat}"
    );

    let r = ask(&sock, r#"{"cmd":"fault","action":"set","limb":2}"#);
    assert_eq!(r["faulty_limbs"], json!([2]), "{r}");
    let generation = r["plan"]["generation"].as_u64().unwrap();
    // The loop adopts the re-plan at a transition boundary and walks on without limb 2.
    wait_for("the loop adopted the re-plan", &|st| {
        st["status"]["running_generation"].as_u64() == Some(generation)
            && st["status"]["observations"].as_u64().unwrap_or(0) > first + 5
    });

    // Stop: the loop writes the safe state, the supervisor saves.
    // What systemctl status showed: walking the task's gait, then the same without limb 2.
    std::thread::sleep(Duration::from_millis(300)); // one STATUS= interval
    let mut lines = Vec::new();
    let mut buf = [0u8; 1024];
    while let Ok(n) = notify.recv(&mut buf) {
        lines.push(String::from_utf8_lossy(&buf[..n]).into_owned());
    }
    let walking = lines
        .iter()
        .position(|l| l.starts_with("STATUS=walking +x, J = (") && l.contains(" transitions"));
    let faulty = lines
        .iter()
        .rposition(|l| l.starts_with("STATUS=walking +x, J = (") && l.ends_with(", limb 2 faulty"));
    assert!(walking.is_some() && walking < faulty, "{lines:?}");
    assert_eq!(
        lines.iter().filter(|l| l.starts_with("STATUS=")).count(),
        lines.len(),
        "{lines:?}"
    );

    stop_loop.store(true, Ordering::Release);
    let (parts, _outcome, hist) = rt.join().unwrap();
    stop_sup.store(true, Ordering::Release);
    let sup = sv.join().unwrap();
    assert!(parts.io.last_commands.is_safe());
    assert!(hist.count() > 1000);
    assert_eq!(sup.status().faulty_limbs, vec![2]);
    assert_eq!(sup.status().drifts, 0);
    assert!(dir.join(LEARNED_FILE).exists());
    assert!(!sock.exists(), "the socket is removed on exit");
    std::fs::remove_dir_all(&dir).ok();
}
