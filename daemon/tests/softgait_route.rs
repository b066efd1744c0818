//! `softgait route` as users and tools call it: the real binary, the paper's table, map files.
//! Every route is re-simulated here from the rewards, transition by transition in SE(2), and
//! checked against the map itself (not the planner's own collision test).

use softgait::cli_exit::Exit;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn paper() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-rewards.csv")
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("softgait-route-test-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn route(map: &Path, args: &[&str]) -> Output {
    let rewards = paper();
    Command::new(env!("CARGO_BIN_EXE_softgait"))
        .args(["route", "--rewards", rewards.to_str().unwrap(), "--map"])
        .arg(map)
        .args(args)
        .output()
        .expect("softgait runs")
}

/// The paper's table: (from, to) -> (dx, dy, dtheta).
fn table() -> std::collections::HashMap<(String, String), [f64; 3]> {
    let text = std::fs::read_to_string(paper()).unwrap();
    text.lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let n = |i: usize| f[i].trim().parse::<f64>().unwrap();
            ((f[0].into(), f[1].into()), [n(2), n(3), n(4)])
        })
        .collect()
}

const MAP: &str = "[table]\nbounds = [0, 0, 300, 200]\nrobot_radius = 15\n\
    [[circle]]\ncenter = [150, 100]\nradius = 40\n";

#[test]
fn a_goal_behind_an_obstacle_is_reached_clear_of_it() {
    let d = dir("behind");
    let map = d.join("map.toml");
    std::fs::write(&map, MAP).unwrap();
    let svg = d.join("route.svg");
    let svg_arg = svg.to_str().unwrap();
    let out = route(
        &map,
        &[
            "--start", "40,100,0", "--state", "000", "--goal", "260,100", "--json", "--svg",
            svg_arg,
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let picture = std::fs::read_to_string(&svg).unwrap();
    assert!(picture.starts_with("<svg") && picture.contains("<circle"));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["reached"], true);
    let walk: Vec<String> = serde_json::from_value(v["walk"].clone()).unwrap();
    let poses: Vec<[f64; 3]> = serde_json::from_value(v["poses"].clone()).unwrap();
    assert_eq!(poses.len(), walk.len());
    assert_eq!(v["transitions"].as_u64().unwrap() as usize, walk.len() - 1);
    // Re-simulate: every transition's pose from the table, the disc clear of the circle and the
    // table's edge at every transition end and between them.
    let t = table();
    let (mut x, mut y, mut th) = (40.0f64, 100.0f64, 0.0f64);
    for (k, w) in walk.windows(2).enumerate() {
        let [dx, dy, dth] = t[&(w[0].clone(), w[1].clone())];
        let (s, c) = th.to_radians().sin_cos();
        let (nx, ny) = (x + c * dx - s * dy, y + s * dx + c * dy);
        for i in 0..=10 {
            let f = f64::from(i) / 10.0;
            let (px, py) = (x + f * (nx - x), y + f * (ny - y));
            assert!(
                (px - 150.0).hypot(py - 100.0) >= 55.0 - 1e-9,
                "transition {k} hits the circle"
            );
            assert!(
                (15.0..=285.0).contains(&px) && (15.0..=185.0).contains(&py),
                "off the table at {k}"
            );
        }
        (x, y, th) = (nx, ny, th + dth);
        let p = poses[k + 1];
        assert!(
            (p[0] - x).abs() < 1e-6 && (p[1] - y).abs() < 1e-6,
            "pose {k}: {p:?} vs ({x}, {y})"
        );
    }
    let tol = v["tolerance"].as_f64().unwrap();
    assert!(
        (x - 260.0).hypot(y - 100.0) <= tol + 1e-9,
        "ends at ({x}, {y})"
    );
    assert!(v["time_s"].as_f64().unwrap() > 0.0 && v["optimal"] == true);
    let segments = v["segments"].as_array().unwrap();
    assert!(!segments.is_empty() && segments.iter().all(|s| s["gait"].is_string()));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn an_enclosed_goal_and_a_goal_off_the_table_are_refused_with_the_reason() {
    let d = dir("refused");
    let map = d.join("map.toml");
    // A square wall around (250, 100): four thin polygons.
    let wall = "[[polygon]]\npoints = [[220, 70], [280, 70], [280, 74], [220, 74]]\n\
        [[polygon]]\npoints = [[220, 126], [280, 126], [280, 130], [220, 130]]\n\
        [[polygon]]\npoints = [[220, 70], [224, 70], [224, 130], [220, 130]]\n\
        [[polygon]]\npoints = [[276, 70], [280, 70], [280, 130], [276, 130]]\n";
    std::fs::write(&map, format!("{MAP}{wall}")).unwrap();
    let out = route(
        &map,
        &[
            "--start",
            "40,100,0",
            "--state",
            "000",
            "--goal",
            "250,100",
            "--tolerance",
            "5",
            // The search must run out of places, not of time: bounded by its moves only (the
            // default 5 s limit made this depend on the host's load; a loaded clean-clone run
            // hit it after 9,062 moves).
            "--time-limit",
            "3600",
        ],
    );
    assert_eq!(out.status.code(), Some(Exit::Infeasible.code().into()));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no route") && err.contains("enclosed"),
        "{err}"
    );
    let out = route(
        &map,
        &["--start", "40,100,0", "--state", "000", "--goal", "400,100"],
    );
    assert_eq!(out.status.code(), Some(Exit::Infeasible.code().into()));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("outside the table"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_bad_map_or_argument_is_named() {
    let d = dir("bad");
    let map = d.join("map.toml");
    std::fs::write(&map, MAP.replace("radius = 40", "radius = -4")).unwrap();
    let out = route(
        &map,
        &["--start", "40,100,0", "--state", "000", "--goal", "260,100"],
    );
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("map.toml") && err.contains("circle 0"),
        "{err}"
    );
    std::fs::write(&map, MAP).unwrap();
    let out = route(
        &map,
        &["--start", "40,100", "--state", "000", "--goal", "260,100"],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(Exit::Usage.code().into()), "{err}");
    assert!(err.contains("--start"), "{err}");
    let out = route(
        &map,
        &[
            "--start", "40,100,0", "--state", "0000", "--goal", "260,100",
        ],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(Exit::Usage.code().into()), "{err}");
    assert!(err.contains("--state"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}
