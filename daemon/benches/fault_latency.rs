//! Figures, not a test: the latency from a limb fault reaching the loop to the first command of
//! the re-planned gait, through the daemon's real path (loop thread at 1 kHz -> ring ->
//! supervisor thread -> the planner's ILP -> slot -> loop), on simulated limbs. The CAN frames'
//! own latency (EMCY on the bus, the command frame out) is not in it: that needs the bus wiring.
//!
//!   cargo bench -p softgait --bench fault_latency [-- REPETITIONS] [--limbs 6]
//!
//! `--limbs 6`: six limbs on two boards with a learned-like prior (continuous, correlated
//! rewards on every transition, seeded); by default the paper's robot and table.
//!
//! Runs at SCHED_FIFO 80 on CPU 1 when permitted (it says which), normal priority otherwise.

use serde_json::Value;
use softgait::config::Config;
use softgait::pose::Pose;
use softgait::rt::LoopStats;
use softgait::service::control::ControlServer;
use softgait::service::threads::run_thread;
use softgait::supervisor::Supervisor;
use softgait_rt::clock::monotonic_ns;
use softgait_rt::executor::{ExecParams, Executor};
use softgait_rt::hardware::{Commands, Feedback, Hardware, PoseSource};
use softgait_rt::ring::ring;
use softgait_rt::run::{LoopParts, RtSettings, run_loop};
use softgait_rt::sim::SimRobot;
use softgait_rt::slot::slot;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::time::Duration;

const MS: u64 = 1_000_000;

/// The simulated robot plus a fault injector (the hardware fault bit a board's EMCY sets).
struct Probe {
    robot: SimRobot,
    inject: Arc<AtomicU32>,
}

impl Hardware for Probe {
    fn read(&mut self, now_ns: u64) -> Feedback {
        self.robot.faulted = self.inject.load(Ordering::Relaxed);
        self.robot.read(now_ns)
    }

    fn write(&mut self, now_ns: u64, commands: &Commands) {
        self.robot.write(now_ns, commands);
    }
}

impl PoseSource for Probe {
    fn latest_pose(&mut self, now_ns: u64) -> Option<Pose> {
        self.robot.latest_pose(now_ns)
    }
}

fn ask(path: &Path, req: &str) -> Value {
    let mut s = UnixStream::connect(path).expect("control socket");
    s.set_read_timeout(Some(Duration::from_secs(10))).ok();
    s.write_all(format!("{req}\n").as_bytes()).ok();
    let mut line = String::new();
    BufReader::new(s).read_line(&mut line).ok();
    serde_json::from_str(&line).unwrap_or(Value::Null)
}

/// A learned-like prior for `limbs` limbs: every transition moves, continuous values, slip and
/// turn correlated with dx (as planner's benchmark's "learned" family), seeded.
fn learned_prior(limbs: usize, seed: u64) -> String {
    let mut x = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    let mut unit = move || {
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        ((x.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    let mut normal = move || {
        let (u, v) = (unit(), unit());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    };
    let n = 1usize << limbs;
    let mut out = String::from("from,to,dx,dy,dtheta\n");
    for a in 0..n {
        for b in 0..n {
            if a != b {
                let dx = 1.5 * normal();
                let (dy, dt) = (0.25 * dx + 0.4 * normal(), 3.0 * dx + 3.0 * normal());
                out.push_str(&format!(
                    "{a:0w$b},{b:0w$b},{dx:.4},{dy:.4},{dt:.4}\n",
                    w = limbs
                ));
            }
        }
    }
    out
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let reps: usize = args.iter().find_map(|a| a.parse().ok()).unwrap_or(20);
    // --limbs 6: six limbs on two boards with a learned-like prior; default the paper's robot.
    let limbs: usize = args
        .iter()
        .position(|a| a == "--limbs")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let dir = std::env::temp_dir().join(format!("softgait-fault-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::create_dir_all(&dir);
    let names = [
        "front", "left", "right", "back", "fifth", "sixth", "seventh", "eighth",
    ];
    let mut limb_text = String::new();
    for (k, name) in names.iter().enumerate().take(limbs.clamp(1, 8)) {
        limb_text.push_str(&format!(
            "[[limb]]\nname = \"{}\"\nnode = {}\nchannel = {}\n",
            name,
            1 + k / 4,
            k % 4
        ));
    }
    let prior = if limbs == 3 {
        format!(
            "{}/../examples/paper-rewards.csv",
            env!("CARGO_MANIFEST_DIR")
        )
    } else {
        let p = dir.join("learned-prior.csv");
        if let Err(e) = std::fs::write(&p, learned_prior(limbs, 1)) {
            eprintln!("cannot write the prior: {e}");
            std::process::exit(1);
        }
        p.display().to_string()
    };
    let text = format!(
        "[bus]\ninterface = \"vcan0\"\n\
         {limb_text}\
         [transition]\ntimeout_s = 2.0\nsettle_s = 0.02\n\
         [task]\nobjective = \"+x\"\neps_y = 1\neps_theta = 5\nl_max = 15\n\
         [learning]\nprior = \"{prior}\"\n\
         [drift]\nthreshold_sigma = 1e9\n\
         [state]\ndir = \"{}\"\n",
        dir.join("state").display()
    );
    let cfg = match Config::parse(&text, "bench.toml", Path::new("/")) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let n = 1usize << limbs;
    let mut robot = SimRobot::new(limbs, vec![[0.5, 0.0, 0.0]; n * n]);
    robot.heat_ns = 30 * MS;
    robot.cool_ns = 60 * MS;
    robot.frame_ns = 5 * MS;
    let inject = Arc::new(AtomicU32::new(0));
    let probe = Probe {
        robot,
        inject: Arc::clone(&inject),
    };
    let (offer, take) = slot();
    let (tx, rx) = ring::<_, 4096>();
    let parts = LoopParts {
        executor: Executor::new(ExecParams::from(&cfg)),
        io: probe,
        gaits: take,
        events: tx,
    };
    let stats = Arc::new(LoopStats::default());
    let stop_loop = Arc::new(AtomicBool::new(false));
    let stop_sup = Arc::new(AtomicBool::new(false));
    let sock = dir.join("control.sock");
    let control = ControlServer::bind(&sock).expect("bind the control socket");
    let sup = Supervisor::new(cfg).expect("supervisor");
    let settings = RtSettings {
        priority: Some(80),
        cpu: Some(1),
        lock_memory: true,
        no_deep_idle: true,
    };
    let rt = {
        let (stats, stop) = (Arc::clone(&stats), Arc::clone(&stop_loop));
        std::thread::spawn(move || run_loop(settings, MS, parts, &stats, &stop))
    };
    // As the daemon does: the supervisor and the socket off the loop's CPU (the loop's thread
    // pins itself to it whatever this thread's set).
    // Said, so that figures taken with the supervisor still on CPU 1 are known for what they are.
    eprintln!(
        "supervisor and socket: {:?}",
        softgait::rt::keep_off_the_loop_cpu(1)
    );
    let sv = {
        let (stats, stop) = (Arc::clone(&stats), Arc::clone(&stop_sup));
        std::thread::spawn(move || run_thread(sup, rx, offer, Some(control), stats, stop, 1))
    };
    std::thread::sleep(Duration::from_millis(500));

    let mut lat_ms = Vec::new();
    let mut solve_ms = Vec::new();
    let wait_status = |cond: &dyn Fn(&Value) -> bool| -> Option<Value> {
        let t0 = monotonic_ns();
        while monotonic_ns() - t0 < 5_000 * MS {
            let st = ask(&sock, r#"{"cmd":"status"}"#);
            if cond(&st["status"]) {
                return Some(st);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        None
    };
    for _ in 0..reps {
        inject.store(1 << (limbs - 2), Ordering::Relaxed); // limb 2: e.g. an EMCY open circuit
        // The loop stamps the fault and the adoption of the re-planned gait: the adoption tick
        // is the one that writes the new gait's first commands.
        let Some(st) = wait_status(&|s| {
            s["faulty_limbs"] == serde_json::json!([2])
                && s["running_generation"] == s["plan"]["generation"]
        }) else {
            eprintln!("no new gait within 5 s");
            break;
        };
        let st = &st["status"];
        if let (Some(f), Some(a)) = (st["last_fault_ns"].as_u64(), st["adopted_ns"].as_u64()) {
            lat_ms.push(a.saturating_sub(f) as f64 / 1e6);
        }
        if let Some(ms) = st["plan"]["solve_ms"].as_f64() {
            solve_ms.push(ms);
        }
        // Repair and return to the full graph; wait until the loop runs that gait.
        inject.store(0, Ordering::Relaxed);
        ask(&sock, r#"{"cmd":"fault","action":"clear","limb":2}"#);
        if wait_status(&|s| {
            s["faulty_limbs"] == serde_json::json!([])
                && s["running_generation"] == s["plan"]["generation"]
        })
        .is_none()
        {
            eprintln!("the repaired gait was not adopted within 5 s");
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    stop_loop.store(true, Ordering::Release);
    let (_, outcome, hist) = rt.join().expect("loop thread");
    stop_sup.store(true, Ordering::Release);
    let _ = sv.join();
    let _ = std::fs::remove_dir_all(&dir);

    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        if v.is_empty() {
            f64::NAN
        } else {
            v[v.len() / 2]
        }
    };
    let max = lat_ms.iter().copied().fold(f64::NAN, f64::max);
    let (ml, ms) = (med(&mut lat_ms), med(&mut solve_ms));
    println!(
        "{limbs} limbs: fault -> first command of the new gait ({} repetitions, 1 kHz loop, fifo={}): \
         median {ml:.2} ms, max {max:.2} ms; plan (ILP + walk) median {ms:.2} ms; \
         target 2 ticks + plan = {:.2} ms; loop wake-up p99 {:.0} us",
        lat_ms.len(),
        outcome.fifo,
        2.0 + ms,
        hist.quantile_us(0.99)
    );
    println!("all latencies, ms: {lat_ms:.2?}");
    println!(
        "{}",
        serde_json::json!({
            "repetitions": lat_ms.len(), "median_ms": ml, "max_ms": max,
            "plan_median_ms": ms, "fifo": outcome.fifo,
        })
    );
}
