//! `softgaitd --check-config` as an installer runs it: the real binary on real files. It must
//! refuse what would then stop the daemon, end on a device, and say what is wrong.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const EXAMPLE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/paper-robot.toml");

/// A folder with the paper's prior and the example config, its state and socket inside it.
fn bench(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("softgaitd-check-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(
        concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/paper-rewards.csv"),
        dir.join("paper-rewards.csv"),
    )
    .unwrap();
    dir
}

/// The example config with `dir`, `socket` and `prior` replaced.
fn config(dir: &Path, state: &str, socket: &str, prior: &str) -> PathBuf {
    let text: String = std::fs::read_to_string(EXAMPLE)
        .unwrap()
        .lines()
        .map(|l| {
            if l.starts_with("dir = ") {
                format!("dir = \"{state}\"")
            } else if l.starts_with("socket = ") {
                format!("socket = \"{socket}\"")
            } else if l.starts_with("prior = ") {
                format!("prior = \"{prior}\"")
            } else {
                l.to_string()
            }
        })
        .map(|l| l + "\n")
        .collect();
    let path = dir.join("robot.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// Runs `softgaitd --check-config path`, killed after 60 s (a loaded machine).
fn check(path: &Path) -> (Output, Duration) {
    let t0 = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_softgaitd"))
        .arg("--check-config")
        .arg(path)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > Duration::from_secs(60) {
            child.kill().unwrap();
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    (child.wait_with_output().unwrap(), t0.elapsed())
}

fn refused(path: &Path) -> String {
    let (out, _) = check(path);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(1), "stderr {err}");
    err
}

#[test]
fn a_config_the_daemon_could_run_passes() {
    let dir = bench("ok");
    let path = config(&dir, "state", "run/control.sock", "paper-rewards.csv");
    let (out, _) = check(&path);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_missing_prior_is_refused_naming_key_and_file() {
    let dir = bench("prior");
    let err = refused(&config(&dir, "state", "control.sock", "missing.csv"));
    assert!(err.contains(":68:9: learning.prior: "), "{err}");
    assert!(err.contains("missing.csv: No such file"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_state_dir_that_is_a_file_is_refused() {
    let dir = bench("state");
    std::fs::write(dir.join("state"), "a file").unwrap();
    let err = refused(&config(&dir, "state", "control.sock", "paper-rewards.csv"));
    assert!(
        err.contains("state.dir: ") && err.contains("state exists and is not a directory"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_socket_path_over_a_unix_address_is_refused() {
    let dir = bench("socket");
    let socket = format!("/tmp/{}.sock", "s".repeat(110));
    let err = refused(&config(&dir, "state", &socket, "paper-rewards.csv"));
    assert!(
        err.contains("control.socket: ") && err.contains("120 bytes long"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn dev_zero_is_refused_quickly_without_reading_it_all() {
    let (out, took) = check(Path::new("/dev/zero"));
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("/dev/zero: cannot read: larger than 1048576 bytes"),
        "{err}"
    );
    // Reading 1 MiB takes milliseconds; the old unbounded read never ended.
    assert!(took < Duration::from_secs(30), "{took:?}");
}

#[test]
fn duplicate_keys_and_negative_tolerances_say_what_is_wrong() {
    let dir = bench("messages");
    let path = config(&dir, "state", "control.sock", "paper-rewards.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(
        &path,
        text.replace("rate_hz = 1000", "rate_hz = 1000\nrate_hz = 500"),
    )
    .unwrap();
    let err = refused(&path);
    assert!(err.contains(": loop.rate_hz: duplicate key"), "{err}");
    std::fs::write(&path, text.replace("eps_y = 1 ", "eps_y = -1 ")).unwrap();
    let err = refused(&path);
    assert!(err.contains(": task.eps_y: -1 is negative"), "{err}");
    assert!(!err.contains("above upper bound"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
