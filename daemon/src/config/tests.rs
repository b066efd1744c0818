//! Every error names its key and line; the daemon's start-up checks; state strings.

use super::*;
use std::path::{Path, PathBuf};

// The paper robot's wiring (the fixture the other tests share), then this test's settings.
const GOOD: &str = concat!(
    include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/fixtures/paper-robot.toml"
    )),
    r#"
[loop]
rate_hz = 500
priority = 80

[transition]
timing = "learned"
[[transition.arc]]
from = "001"
to = "111"
time_s = 2.5

[task]
objective = "+x"
eps_y = 1
eps_theta = [-5, 2.5]
l_max = 15

[learning]
prior = "rewards.csv"
"#
);

/// 1-based line of the first occurrence of `needle`.
fn line_of(text: &str, needle: &str) -> usize {
    let pos = text.find(needle).expect("needle in test text");
    text[..pos].matches('\n').count() + 1
}

fn parse(text: &str) -> Result<Config, ConfigError> {
    Config::parse(text, "test.toml", Path::new("/etc/softgait"))
}

fn invalid(text: &str) -> (usize, String, String) {
    match parse(text) {
        Err(ConfigError::Invalid {
            line, key, message, ..
        }) => (line, key, message),
        other => panic!("expected an invalid-config error, got {other:?}"),
    }
}

#[test]
fn good_config_parses_with_defaults_and_resolved_paths() {
    let c = parse(GOOD).unwrap();
    assert_eq!(c.limbs.len(), 3);
    assert_eq!(c.limbs[2].channel, 2);
    assert_eq!(c.rt.rate_hz, 500);
    assert_eq!(c.rt.priority, Some(80));
    assert_eq!(c.transition.timing, Timing::Learned);
    assert_eq!(c.task.objective.to_string(), "+x");
    assert_eq!(c.task.eps_y, Some(planner::Bound { lo: -1.0, hi: 1.0 }));
    assert_eq!(c.task.eps_theta, Some(planner::Bound { lo: -5.0, hi: 2.5 }));
    assert_eq!(c.task.eps_x, None);
    assert_eq!(c.sma.activate_duty, 100);
    assert_eq!(
        c.learning.prior.as_deref(),
        Some(Path::new("/etc/softgait/rewards.csv"))
    );
    assert_eq!(c.period_ns(), 2_000_000);
}

#[test]
fn unknown_key_names_key_and_line() {
    let text = GOOD.replace("rate_hz = 500", "rate_hz = 500\nrate = 3");
    let (line, key, msg) = invalid(&text);
    assert_eq!(line, line_of(&text, "rate = 3"));
    assert_eq!(key, "loop.rate");
    assert!(msg.contains("unknown field `rate`"), "{msg}");
}

#[test]
fn wrong_type_names_key_and_line() {
    let text = GOOD.replace("channel = 1", "channel = \"one\"");
    let (line, key, _) = invalid(&text);
    assert_eq!(line, line_of(&text, "channel = \"one\""));
    assert_eq!(key, "limb[2].channel");
}

#[test]
fn missing_field_names_the_field() {
    let text = GOOD.replace("node = 1\nchannel = 2", "channel = 2");
    let (line, key, msg) = invalid(&text);
    assert_eq!(key, "limb[3].node", "{msg}");
    // serde reports a missing field at the start of its table.
    assert_eq!(line, line_of(&text, "name = \"right\"") - 1, "line {line}");
}

#[test]
fn duplicate_channel_is_rejected_at_its_line() {
    let text = GOOD.replace("channel = 2", "channel = 1");
    let (line, key, msg) = invalid(&text);
    assert_eq!(key, "limb[3].channel");
    assert_eq!(line, line_of(&text, "channel = 1\n\n[loop]"));
    assert!(msg.contains("already drives limb 2"), "{msg}");
}

#[test]
fn bad_objective_bound_and_state_are_named() {
    let (line, key, _) = invalid(&GOOD.replace("\"+x\"", "\"x\""));
    let obj = line_of(GOOD, "objective");
    assert_eq!((line, key.as_str()), (obj, "task.objective"));
    let (line, key, msg) = invalid(&GOOD.replace("[-5, 2.5]", "[5, 2.5]"));
    assert_eq!((line, key.as_str()), (obj + 2, "task.eps_theta"));
    assert!(msg.contains("above upper"), "{msg}");
    let (line, key, msg) = invalid(&GOOD.replace("to = \"111\"", "to = \"1121\""));
    let to = line_of(GOOD, "to = \"111\"");
    assert_eq!((line, key.as_str()), (to, "transition.arc[1].to"));
    assert!(msg.contains("4 digits"), "{msg}");
}

#[test]
fn both_or_neither_length_limits_are_rejected() {
    let (_, key, _) = invalid(&GOOD.replace("l_max = 15", "l_max = 15\nt_max = 30.0"));
    assert_eq!(key, "task.t_max");
    let (line, key, _) = invalid(&GOOD.replace("l_max = 15", ""));
    assert_eq!(key, "task");
    assert_eq!(line, line_of(GOOD, "[task]"));
}

#[test]
fn defaulted_key_points_at_its_table() {
    // hold_duty defaults to 30; activate 20 makes it invalid though not written.
    let text = format!("{GOOD}\n[sma]\nactivate_duty = 20\n");
    let (line, key, _) = invalid(&text);
    assert_eq!(key, "sma.hold_duty");
    assert_eq!(line, line_of(&text, "[sma]"));
}

#[test]
fn an_oversized_observation_log_is_named() {
    let text = format!("{GOOD}\n[state]\nobservation_log_mib = 5000\n");
    let (line, key, msg) = invalid(&text);
    assert_eq!(key, "state.observation_log_mib");
    assert_eq!(line, line_of(&text, "observation_log_mib"));
    assert!(msg.contains("5000 MiB"), "{msg}");
}

#[test]
fn syntax_error_has_a_line() {
    let (line, _, _) = invalid("[bus]\ninterface = \n");
    assert_eq!(line, 2);
}

#[test]
fn the_example_config_is_valid() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-robot.toml");
    let c = Config::load(&path).unwrap();
    assert_eq!(c.limbs.len(), 3);
    assert_eq!(c.bus.interface, "vcan0");
    assert!(c.learning.prior.unwrap().ends_with("paper-rewards.csv"));
}

#[test]
fn a_duplicate_key_is_named_with_its_table() {
    let text = GOOD.replace(
        "interface = \"vcan0\"",
        "interface = \"vcan0\"\ninterface = \"can0\"",
    );
    let e = parse(&text).unwrap_err().to_string();
    assert_eq!(
        e,
        format!(
            "test.toml:{}:1: bus.interface: duplicate key",
            line_of(&text, "interface = \"can0\"")
        )
    );
}

#[test]
fn a_negative_tolerance_is_called_negative() {
    let text = GOOD.replace("eps_y = 1", "eps_y = -1");
    let (line, key, msg) = invalid(&text);
    assert_eq!(
        (line, key.as_str()),
        (line_of(&text, "eps_y"), "task.eps_y")
    );
    assert!(msg.contains("-1 is negative"), "{msg}");
    assert!(!msg.contains("above upper"), "{msg}");
}

#[test]
fn huge_length_limits_are_refused_naming_the_key() {
    let (line, key, msg) = invalid(&GOOD.replace("l_max = 15", "l_max = 4294967295"));
    assert_eq!((line, key.as_str()), (line_of(GOOD, "l_max"), "task.l_max"));
    assert!(msg.contains("more than the 1000"), "{msg}");
    let (_, key, msg) = invalid(&GOOD.replace("l_max = 15", "t_max = 1e300"));
    assert_eq!(key, "task.t_max");
    assert!(msg.contains("more than the 3600 s"), "{msg}");
    // The limits themselves are allowed.
    parse(&GOOD.replace("l_max = 15", "l_max = 1000")).unwrap();
    parse(&GOOD.replace("l_max = 15", "t_max = 3600.0")).unwrap();
}

#[test]
fn a_socket_path_too_long_for_a_unix_address_is_refused() {
    let long = format!("/run/{}.sock", "s".repeat(100));
    let text = format!("{GOOD}\n[control]\nsocket = \"{long}\"\n");
    let (line, key, msg) = invalid(&text);
    assert_eq!(
        (line, key.as_str()),
        (line_of(&text, "socket ="), "control.socket")
    );
    assert!(msg.contains("110 bytes long"), "{msg}");
    // Relative paths count as resolved: /etc/softgait/ + 95 bytes is over.
    let text = format!("{GOOD}\n[control]\nsocket = \"{}\"\n", "s".repeat(95));
    assert_eq!(invalid(&text).1, "control.socket");
}

#[test]
fn reads_are_bounded() {
    let e = read_text_bounded(Path::new("/dev/zero"), 4096).unwrap_err();
    assert!(e.to_string().contains("larger than 4096 bytes"), "{e}");
    let e = Config::load(Path::new("/dev/zero"))
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("/dev/zero: cannot read: larger than"), "{e}");
}

#[test]
fn a_read_error_keeps_the_io_error_as_its_cause() {
    let e = Config::load(Path::new("/nonexistent/robot.toml")).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("/nonexistent/robot.toml: cannot read: "),
        "{e}"
    );
    let io = std::error::Error::source(&e)
        .and_then(|s| s.downcast_ref::<std::io::Error>())
        .expect("the io::Error is the source");
    assert_eq!(io.kind(), std::io::ErrorKind::NotFound);
}

#[test]
fn the_task_table_is_the_planners_task() {
    let c = parse(GOOD).unwrap();
    assert_eq!(
        c.task,
        "+x eps_y=1 eps_theta=-5..2.5 l_max=15"
            .parse::<planner::Task>()
            .unwrap()
    );
    // A bound that is not a number or pair names the key.
    let (line, key, msg) = invalid(&GOOD.replace("eps_y = 1", "eps_y = \"1\""));
    assert_eq!((line, key.as_str()), (line_of(GOOD, "eps_y"), "task.eps_y"));
    assert!(
        msg.contains("a number e (meaning [-e, e]) or a pair"),
        "{msg}"
    );
    let (_, key, msg) = invalid(&GOOD.replace("l_max = 15", "l_max = 0"));
    assert_eq!(
        (key.as_str(), msg.as_str()),
        ("task.l_max", "must be at least 1")
    );
}

/// A config in a fresh folder with the paper's prior, for the start-up checks.
fn daemon_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("softgait-cfg-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-rewards.csv"),
        dir.join("rewards.csv"),
    )
    .unwrap();
    dir
}

fn load_daemon(dir: &Path, extra: &str) -> Result<Config, ConfigError> {
    let path = dir.join("robot.toml");
    std::fs::write(&path, format!("{GOOD}\n{extra}")).unwrap();
    Config::load_for_daemon(&path)
}

#[test]
fn the_daemon_checks_find_what_would_stop_it() {
    let dir = daemon_dir("env");
    let ok = "[state]\ndir = \"state\"\n[control]\nsocket = \"run/control.sock\"\n";
    load_daemon(&dir, ok).unwrap();
    // Parsing alone does not look at the file system.
    std::fs::remove_file(dir.join("rewards.csv")).unwrap();
    Config::load(&dir.join("robot.toml")).unwrap();
    let e = load_daemon(&dir, ok).unwrap_err().to_string();
    assert!(
        e.contains("learning.prior: ") && e.contains("rewards.csv: No such file"),
        "{e}"
    );
    std::fs::write(
        dir.join("rewards.csv"),
        "from,to,dx,dy,dtheta\n000,001,1,2,3\n",
    )
    .unwrap();
    let e = load_daemon(&dir, ok).unwrap_err().to_string();
    assert!(
        e.contains("learning.prior: ") && e.contains("missing"),
        "{e}"
    );
    std::fs::remove_file(dir.join("rewards.csv")).unwrap();
    let no_prior = GOOD.replace("prior = \"rewards.csv\"", "");
    std::fs::write(dir.join("robot.toml"), format!("{no_prior}\n{ok}")).unwrap();
    Config::load_for_daemon(&dir.join("robot.toml")).unwrap();
    // state.dir that is a file, or under one.
    std::fs::write(dir.join("state"), "").unwrap();
    let e = Config::load_for_daemon(&dir.join("robot.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("state.dir: ") && e.contains("is not a directory"),
        "{e}"
    );
    let text = format!("{no_prior}\n[state]\ndir = \"state/sub\"\n");
    std::fs::write(dir.join("robot.toml"), text).unwrap();
    let e = Config::load_for_daemon(&dir.join("robot.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("state.dir: ") && e.contains("cannot be created"),
        "{e}"
    );
    // A plain file where the socket goes.
    std::fs::remove_file(dir.join("state")).unwrap();
    std::fs::write(dir.join("plain"), "").unwrap();
    let text = format!("{no_prior}\n[state]\ndir = \"state\"\n[control]\nsocket = \"plain\"\n");
    std::fs::write(dir.join("robot.toml"), text).unwrap();
    let e = Config::load_for_daemon(&dir.join("robot.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("control.socket: ") && e.contains("not a socket"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn states_round_trip() {
    assert_eq!(parse_state("011", 3), Ok(3));
    assert_eq!(parse_state("100", 3), Ok(4));
    assert_eq!(state_string(4, 3), "100");
    assert_eq!(state_string(9, 3), "state 9");
    assert!(parse_state("012", 3).is_err());
}

#[test]
fn a_switch_spread_limit_outside_1_to_60000_ms_is_refused_naming_the_key() {
    let with = |v: &str| {
        GOOD.replace(
            "prior = \"rewards.csv\"",
            &format!("prior = \"rewards.csv\"\nmax_switch_spread_ms = {v}"),
        )
    };
    for bad in ["0", "60001", "18446744073709551615"] {
        let text = with(bad);
        match parse(&text) {
            Err(ConfigError::Invalid {
                line, key, message, ..
            }) => {
                assert_eq!(key, "learning.max_switch_spread_ms", "{bad}: {message}");
                assert_eq!(line, line_of(&text, "max_switch_spread_ms"), "{bad}");
            }
            // Beyond the field's integer type: still an error naming the key, from the schema.
            Err(e) => assert!(e.to_string().contains("max_switch_spread_ms"), "{bad}: {e}"),
            Ok(_) => panic!("{bad} ms accepted"),
        }
    }
    // The bounds themselves, and the default (200) without the key.
    for good in ["1", "60000"] {
        let c = parse(&with(good)).unwrap();
        assert_eq!(c.learning.max_switch_spread_ms.to_string(), good);
    }
    assert_eq!(parse(GOOD).unwrap().learning.max_switch_spread_ms, 200);
}

#[test]
fn risk_settings_out_of_range_are_refused_naming_the_key() {
    let with = |k: &str, v: &str| {
        GOOD.replace(
            "prior = \"rewards.csv\"",
            &format!("prior = \"rewards.csv\"\n{k} = {v}"),
        )
    };
    for (k, bad) in [
        ("risk_z", "-0.5"),
        ("risk_z", "7.0"),
        ("risk_z", "nan"),
        ("risk_kappa", "-1.0"),
        ("risk_kappa", "inf"),
        ("decide_z", "-1.0"),
        ("decide_z", "nan"),
        ("decide_margin", "1.5"),
        ("decide_margin", "-0.1"),
        ("decide_rounds", "21"),
        ("decide_max_samples", "0"),
        ("decide_max_samples", "1001"),
    ] {
        let text = with(k, bad);
        let (line, key, msg) = invalid(&text);
        assert_eq!(key, format!("learning.{k}"), "{bad}: {msg}");
        assert_eq!(line, line_of(&text, &format!("{k} =")), "{bad}");
    }
    let c = parse(&with("risk_z", "1.645")).unwrap();
    assert_eq!(c.learning.risk_z, 1.645);
    assert_eq!(parse(GOOD).unwrap().learning.risk_kappa, 0.0);
    // Deciding samples are on by default; decide_z = 0 turns them off.
    assert_eq!(parse(GOOD).unwrap().learning.decide_z, 1.0);
    assert_eq!(
        parse(&with("decide_z", "0")).unwrap().learning.decide_z,
        0.0
    );
}
