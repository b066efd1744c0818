//! `softgait plan` as users and tools call it: the real binary, real files.

use softgait::cli_exit::Exit;
use std::path::PathBuf;
use std::process::{Command, Output};

fn paper() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-rewards.csv")
}

fn softgait(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_softgait"))
        .args(args)
        .output()
        .expect("softgait runs")
}

fn plan(extra: &[&str]) -> Output {
    let rewards = paper();
    let mut args = vec![
        "plan",
        "--rewards",
        rewards.to_str().unwrap(),
        "--l-max",
        "15",
        "--eps-y",
        "1",
        "--eps-theta",
        "5",
    ];
    args.extend_from_slice(extra);
    softgait(&args)
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn json(o: &Output) -> serde_json::Value {
    let (out, err) = text(o);
    assert!(o.status.success(), "stdout {out}\nstderr {err}");
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("not JSON ({e}): {out}"))
}

fn tmp(name: &str, contents: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("softgait-plan-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, contents).unwrap();
    p
}

#[test]
fn the_documented_form_works_with_json() {
    let v = json(&plan(&["--objective", "+x", "--json"]));
    assert_eq!(v["objective"]["x"], 34.5);
    assert!(v["objective"]["y"].as_f64().unwrap().abs() <= 1.0);
    assert!(v["objective"]["theta"].as_f64().unwrap().abs() <= 5.0);
    assert_eq!(v["length"], 15);
    assert_eq!(v["optimal"], true);
    assert!(v["solve_ms"].as_f64().unwrap() > 0.0);
    let walk: Vec<&str> = v["walk"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    assert_eq!(walk.len(), 16);
    assert_eq!(walk.first(), walk.last());
    let cycles = v["cycles"].as_array().unwrap();
    let covered: u64 = cycles
        .iter()
        .map(|c| c["count"].as_u64().unwrap() * (c["states"].as_array().unwrap().len() as u64 - 1))
        .sum();
    assert_eq!(covered, 15);
    for c in cycles {
        let s = c["states"].as_array().unwrap();
        assert_eq!(s.first(), s.last(), "a cycle's states close");
    }
}

#[test]
fn human_output_names_everything() {
    let o = plan(&["--objective", "-x"]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        out.contains("objective  x = -32  y = -1  theta = 4"),
        "{out}"
    );
    assert!(out.contains("length     15 transitions"), "{out}");
    assert!(out.contains("walk       "), "{out}");
    assert!(out.contains("6 x 100 -> 110 -> 100"), "{out}");
    assert!(out.contains("proven optimal"), "{out}");
}

#[test]
fn failed_limb_start_state_and_svg() {
    let svg = std::env::temp_dir().join(format!("softgait-test-{}.svg", std::process::id()));
    let v = json(&plan(&[
        "--objective",
        "+x",
        "--fail-limb",
        "2",
        "--from",
        "101",
        "--json",
        "--svg",
        svg.to_str().unwrap(),
    ]));
    assert_eq!(v["objective"]["x"], 5.0);
    let walk = v["walk"].as_array().unwrap();
    assert_eq!(walk[0], "101");
    for s in walk {
        assert_eq!(
            &s.as_str().unwrap()[1..2],
            "0",
            "limb 2 never activates: {s}"
        );
    }
    let picture = std::fs::read_to_string(&svg).unwrap();
    assert!(picture.starts_with("<svg"));
    assert_eq!(
        picture.matches("stroke-dasharray").count(),
        4,
        "4 removed states"
    );
    let _ = std::fs::remove_file(svg);
}

#[test]
fn cycle_lengths_imply_the_cycle_formulation() {
    let v = json(&plan(&[
        "--objective",
        "+x",
        "--cycle-len",
        "3..4",
        "--json",
    ]));
    assert_eq!(v["formulation"], "cycles");
    assert_eq!(v["objective"]["x"], 31.5);
    for c in v["cycles"].as_array().unwrap() {
        let n = c["states"].as_array().unwrap().len() - 1;
        assert!((3..=4).contains(&n), "cycle of {n}");
    }
    let o = plan(&[
        "--objective",
        "+x",
        "--cycle-len",
        "3..4",
        "--formulation",
        "flow",
    ]);
    assert!(!o.status.success());
    let o = plan(&["--objective", "+x", "--cycle-len", "4..3"]);
    assert!(text(&o).1.contains("--cycle-len"));
}

#[test]
fn time_budget_with_times_file() {
    let mut times = String::from("from,to,seconds\n");
    for a in 0..8 {
        for b in 0..8 {
            if a != b {
                // Activating limb 1 is slow.
                let slow = (b & 4) != 0 && (a & 4) == 0;
                times.push_str(&format!(
                    "{a:03b},{b:03b},{}\n",
                    if slow { 3.0 } else { 1.0 }
                ));
            }
        }
    }
    let times = tmp("times.csv", &times);
    let rewards = paper();
    let o = softgait(&[
        "plan",
        "--rewards",
        rewards.to_str().unwrap(),
        "--objective",
        "+x",
        "--eps-y",
        "1",
        "--eps-theta",
        "5",
        "--t-max",
        "12",
        "--times",
        times.to_str().unwrap(),
        "--json",
    ]);
    let v = json(&o);
    assert!(v["time_s"].as_f64().unwrap() <= 12.0 + 1e-9);
    assert!(v["objective"]["x"].as_f64().unwrap() > 0.0);
    // --t-max without --times is a usage error.
    let o = plan(&["--objective", "+x", "--t-max", "3"]);
    assert!(!o.status.success());
}

#[test]
fn bad_csv_names_line_and_field() {
    let good = std::fs::read_to_string(paper()).unwrap();
    let cases = [
        (
            "000,010,0,0,0",
            "000,010,zero,0,0",
            "line 3, field `dx`: `zero` is not a number",
        ),
        (
            "000,010,0,0,0",
            "000,010,0,NaN,0",
            "line 3, field `dy`: `NaN` is not a finite number",
        ),
        (
            "000,010,0,0,0",
            "000,0010,0,0,0",
            "line 3, field `to`: state `0010` has 4 digits",
        ),
        (
            "000,010,0,0,0",
            "000,012,0,0,0",
            "line 3, field `to`: state `012`: limb 3 has `2`",
        ),
        (
            "000,010,0,0,0",
            "000,001,0,0,0",
            "line 3: duplicate arc 000->001",
        ),
        ("000,010,0,0,0\n", "", "missing arc 000->010"),
    ];
    for (i, (from, to, want)) in cases.iter().enumerate() {
        let bad = good.replacen(from, to, 1);
        assert_ne!(bad, good);
        let f = tmp(&format!("bad{i}.csv"), &bad);
        let o = softgait(&[
            "plan",
            "--rewards",
            f.to_str().unwrap(),
            "--objective",
            "+x",
            "--l-max",
            "15",
        ]);
        let (out, err) = text(&o);
        assert_eq!(o.status.code(), Some(1), "{want}: {out} {err}");
        assert!(err.contains(want), "want `{want}` in `{err}`");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn infeasible_and_empty_are_reported() {
    let o = plan(&["--objective", "+x", "--eps-x=100..200"]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(Exit::Infeasible.code().into()));
    assert!(err.contains("infeasible"), "{err}");
    // Every transition moves +1 in x: nothing moves the robot in -x.
    let mut t = String::from("from,to,dx,dy,dtheta\n");
    for a in 0..4 {
        for b in 0..4 {
            if a != b {
                t.push_str(&format!("{a:02b},{b:02b},1,0,0\n"));
            }
        }
    }
    let f = tmp("forward.csv", &t);
    let args = [
        "plan",
        "--rewards",
        f.to_str().unwrap(),
        "--objective",
        "-x",
        "--l-max",
        "6",
    ];
    let o = softgait(&args);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(out.contains("empty gait: nothing moves"), "{out}");
    let mut with_json = args.to_vec();
    with_json.push("--json");
    let v = json(&softgait(&with_json));
    assert_eq!(v["empty"], true);
    assert_eq!(v["length"], 0);
    assert_eq!(v["walk"].as_array().unwrap().len(), 0);
}

#[test]
fn usage_errors_are_clear() {
    for (args, want) in [
        (
            vec!["--objective", "forward"],
            "invalid value 'forward' for '--objective",
        ),
        (
            vec!["--objective", "+x", "--fail-limb", "4"],
            "--fail-limb: limb 4 does not exist",
        ),
        (
            vec!["--objective", "+x", "--from", "0101"],
            "--from: state `0101` has 4 digits",
        ),
        (
            vec!["--objective", "+x", "--fail-limb", "2", "--from", "010"],
            "impossible",
        ),
        (vec!["--objective", "+x", "--eps-y=-1"], "--eps-y"),
        (
            vec!["--objective", "+x", "--formulation", "magic"],
            "[possible values: search, flow, cycles]",
        ),
    ] {
        let o = plan(&args);
        let (_, err) = text(&o);
        assert_eq!(
            o.status.code(),
            Some(Exit::Usage.code().into()),
            "{args:?}: {err}"
        );
        assert!(err.contains(want), "want `{want}` in `{err}`");
        assert!(!err.contains("panicked"), "{err}");
    }
    let o = softgait(&[
        "plan",
        "--rewards",
        "/nonexistent/r.csv",
        "--objective",
        "+x",
        "--l-max",
        "3",
    ]);
    assert_eq!(o.status.code(), Some(Exit::Failed.code().into()));
    assert!(
        text(&o)
            .1
            .contains("cannot read the reward table /nonexistent/r.csv")
    );
    let o = softgait(&[
        "plan",
        "--rewards",
        paper().to_str().unwrap(),
        "--objective",
        "+x",
    ]);
    assert!(text(&o).1.contains("--l-max"));
}

#[test]
fn solver_choice_good_lp_microlp() {
    let v = json(&plan(&[
        "--objective",
        "+x",
        "--solver",
        "good-lp-microlp",
        "--json",
    ]));
    assert_eq!(v["objective"]["x"], 34.5);
    assert_eq!(v["length"], 15);
    assert_eq!(v["optimal"], true);
    let o = plan(&["--objective", "+x", "--solver", "glpk"]);
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(
        err.contains("invalid value 'glpk' for '--solver")
            && err.contains("[possible values: microlp, good-lp-microlp, highs]"),
        "{err}"
    );
}

/// A table a careless prior or a poisoned learner could hold: one arc's reward far beyond any
/// transition. It used to make microlp panic (exit 101); now the reading rejects it by name.
#[test]
fn a_physically_impossible_reward_is_rejected_by_arc_and_component() {
    let good = std::fs::read_to_string(paper()).unwrap();
    for (row, want) in [
        (
            "000,010,1e308,0,0",
            "line 3: arc 000->010: dx = 1e308 is beyond what one transition can do (|dx| <= 1000000)",
        ),
        (
            "000,010,0,-2000000,0",
            "line 3: arc 000->010: dy = -2000000 is beyond what one transition can do",
        ),
        (
            "000,010,0,0,720",
            "line 3: arc 000->010: dtheta = 720 is beyond what one transition can do (|dtheta| <= 360)",
        ),
    ] {
        let bad = good.replacen("000,010,0,0,0", row, 1);
        assert_ne!(bad, good);
        let f = tmp("huge.csv", &bad);
        let o = softgait(&[
            "plan",
            "--rewards",
            f.to_str().unwrap(),
            "--objective",
            "+x",
            "--l-max",
            "15",
            "--eps-y",
            "1",
            "--eps-theta",
            "5",
        ]);
        let (out, err) = text(&o);
        assert_eq!(o.status.code(), Some(1), "{row}: {out} {err}");
        assert!(err.contains(want), "want `{want}` in `{err}`");
        assert!(!err.contains("panicked"), "{err}");
    }
}

/// Runs the command to its end; its output and its peak resident memory in KiB (wait4).
// The child is reaped by wait4, which also gives its peak memory.
#[allow(clippy::zombie_processes)]
fn run_measured(cmd: &mut std::process::Command) -> (Output, u64) {
    use std::io::Read;
    use std::process::Stdio;
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let o = std::thread::spawn(move || {
        let mut b = Vec::new();
        out.read_to_end(&mut b).map(|_| b).unwrap_or_default()
    });
    let e = std::thread::spawn(move || {
        let mut b = Vec::new();
        err.read_to_end(&mut b).map(|_| b).unwrap_or_default()
    });
    let mut status = 0;
    // SAFETY: plain wait4 on our own child with valid out-pointers.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let pid = unsafe { libc::wait4(child.id() as i32, &mut status, 0, &mut usage) };
    assert_eq!(pid, child.id() as i32);
    use std::os::unix::process::ExitStatusExt;
    let output = Output {
        status: std::process::ExitStatus::from_raw(status),
        stdout: o.join().unwrap(),
        stderr: e.join().unwrap(),
    };
    (output, usage.ru_maxrss as u64)
}

#[test]
fn a_ten_megabyte_table_is_rejected_at_its_bad_line_in_little_memory() {
    // The paper's table with line 17 broken, then 10 MB of further rows.
    let paper = std::fs::read_to_string(paper()).unwrap();
    let mut lines: Vec<String> = paper.lines().map(String::from).collect();
    lines[16] = "010,011,not-a-number,0,0".into();
    let mut csv = lines.join("\n") + "\n";
    while csv.len() < 10_000_000 {
        csv += "001,010,1.5,0.25,-3\n";
    }
    let path = tmp("ten-mb.csv", &csv);
    let (o, rss_kib) = run_measured(Command::new(env!("CARGO_BIN_EXE_softgait")).args([
        "plan",
        "--rewards",
        path.to_str().unwrap(),
        "--objective",
        "+x",
        "--l-max",
        "15",
    ]));
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("ten-mb.csv") && err.contains("17"), "{err}");
    assert!(err.contains("not-a-number"), "{err}");
    // The text itself is 10 MB; the old parser took 521 MB for it.
    assert!(rss_kib < 64 * 1024, "peak RSS {rss_kib} KiB");
    let _ = std::fs::remove_file(&path);
    // A valid table followed by more rows than a robot has transitions: said as such.
    let mut csv = paper.clone();
    for _ in 0..1000 {
        csv += "001,010,1.5,0.25,-3\n";
    }
    let path = tmp("too-many.csv", &csv);
    let o = softgait(&[
        "plan",
        "--rewards",
        path.to_str().unwrap(),
        "--objective",
        "+x",
        "--l-max",
        "15",
    ]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("line 58: more rows than the 56 transitions"),
        "{err}"
    );
    let _ = std::fs::remove_file(path);
}

/// Budgets past the agreed bounds (l_max <= 1000, t_max <= 3600 s) are refused with a clear
/// message, exit 2 (usage); they used to abort with an allocation failure. At the bounds a plan keeps
/// to its time limit.
#[test]
fn budgets_beyond_the_bounds_are_refused_and_the_bounds_plan_in_time() {
    let rewards = paper();
    let o = softgait(&[
        "plan",
        "--rewards",
        rewards.to_str().unwrap(),
        "--objective",
        "+x",
        "--l-max",
        "4294967295",
    ]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(Exit::Usage.code().into()), "{err}");
    assert!(
        err.contains("--l-max: 4294967295 transitions per period is more than the 1000"),
        "{err}"
    );
    let empty_times = tmp("empty-times.csv", "from,to,seconds\n");
    let o = softgait(&[
        "plan",
        "--rewards",
        rewards.to_str().unwrap(),
        "--objective",
        "+x",
        "--t-max",
        "1e300",
        "--times",
        empty_times.to_str().unwrap(),
    ]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(Exit::Usage.code().into()), "{err}");
    assert!(
        err.contains("--t-max: ") && err.contains("more than the 3600 s"),
        "{err}"
    );
    // /dev/zero as a table is refused after a bounded read.
    let o = softgait(&[
        "plan",
        "--rewards",
        "/dev/zero",
        "--objective",
        "+x",
        "--l-max",
        "15",
    ]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("larger than 16777216 bytes"), "{err}");
    let mut times = String::from("from,to,seconds\n");
    for a in 0..8 {
        for b in 0..8 {
            if a != b {
                times.push_str(&format!("{a:03b},{b:03b},1\n"));
            }
        }
    }
    let times = tmp("times-1s.csv", &times);
    let budget = |t_max: &str, extra: &[&str]| {
        let mut args = vec![
            "plan",
            "--rewards",
            rewards.to_str().unwrap(),
            "--objective",
            "+x",
            "--eps-y",
            "1",
            "--eps-theta",
            "5",
            "--t-max",
            t_max,
            "--times",
            times.to_str().unwrap(),
            "--json",
        ];
        args.extend_from_slice(extra);
        softgait(&args)
    };
    // At the bounds: a gait (proven or not) within the time limit plus the walk's building.
    for (t_max, extra) in [("3600", vec![]), ("10", vec!["--l-max", "1000"])] {
        let mut args = extra.clone();
        args.extend(["--time-limit", "2"]);
        let t0 = std::time::Instant::now();
        let v = json(&budget(t_max, &args));
        let took = t0.elapsed().as_secs_f64();
        assert!(took < 20.0, "t_max {t_max} {extra:?}: {took} s");
        assert!(v["objective"]["x"].as_f64().unwrap() > 0.0);
        assert!(v["length"].as_u64().unwrap() <= 1000);
    }
}

#[test]
fn task_is_the_old_name_of_objective() {
    let old = plan(&["--task", "-x", "--json"]);
    let new = plan(&["--objective", "-x", "--json"]);
    assert!(old.status.success(), "{}", text(&old).1);
    let (a, b) = (json(&old), json(&new));
    assert_eq!(a["walk"], b["walk"]);
    assert_eq!(a["objective"], b["objective"]);
}

/// `softgait plan ... | head -1`: a closed stdout ends it by SIGPIPE, as other tools end; it
/// used to panic ("failed printing to stdout") with a backtrace.
#[test]
fn a_closed_stdout_ends_it_quietly() {
    use std::os::unix::process::ExitStatusExt;
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let rewards = paper();
    let o = Command::new(env!("CARGO_BIN_EXE_softgait"))
        .args(["plan", "--rewards", rewards.to_str().unwrap()])
        .args(["--objective", "+x", "--l-max", "15"])
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.signal(),
        Some(libc::SIGPIPE),
        "{:?}: {err}",
        o.status
    );
    assert!(!err.contains("panicked"), "{err}");
}

/// Under --json a failure is one JSON object on stdout too, with its exit code.
#[test]
fn json_failures_are_json_with_their_exit_code() {
    for (extra, exit, want) in [
        (
            vec!["--objective", "forwrd"],
            Exit::Usage,
            "invalid value 'forwrd'",
        ),
        (
            vec!["--objective", "+x", "--eps-x=100..200"],
            Exit::Infeasible,
            "infeasible",
        ),
    ] {
        let mut args = extra.clone();
        args.push("--json");
        let o = plan(&args);
        assert_eq!(o.status.code(), Some(exit.code().into()), "{extra:?}");
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["ok"], false, "{v}");
        assert_eq!(v["exit"], exit.code(), "{v}");
        let error = v["error"].as_str().unwrap_or_default();
        assert!(error.contains(want), "{v}");
    }
}
