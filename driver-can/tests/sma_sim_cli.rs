//! sma-sim's argument errors name what is wrong (these run anywhere: they fail before any socket).

use std::process::Command;

fn run(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_sma-sim"))
        .args(args)
        .output()
        .expect("sma-sim runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_arguments_are_named() {
    for (args, says) in [
        (&["--board", "0:2"][..], "node 0 outside 1..=127"),
        (&["--board", "3:5"], "5 channels, a board has 1..=4"),
        (&["--board", "x"], "node \"x\" is not a number"),
        (&["--board", "1", "--board", "1:2"], "node 1 given twice"),
        (
            &["--daemon-node", "200"],
            "--daemon-node 200 outside 1..=127",
        ),
        (
            &["--iface", "nosuchcan0"],
            "no CAN interface \"nosuchcan0\"",
        ),
    ] {
        let (ok, err) = run(args);
        assert!(!ok, "{args:?} succeeded");
        assert!(
            err.contains(says),
            "{args:?}: stderr {err:?} does not say {says:?}"
        );
    }
}

#[test]
fn bad_faults_are_named() {
    for (args, says) in [
        (
            &["--fault", "soon:1:open-circuit"][..],
            "time \"soon\" is not a number of seconds",
        ),
        (&["--fault", "1:9:open-circuit"], "no board 9"),
        (&["--fault", "1:1:melt"], "unknown kind \"melt\""),
        (
            &["--board", "1:2", "--fault", "1:1.3:overcurrent"],
            "board 1 has no channel 3 (it has 2)",
        ),
        (
            &["--fault", "1:1.x:silent"],
            "channel \"x\" is not a number",
        ),
        (&["--fault", "2"], "expected SECONDS:NODE[.CHANNEL]:KIND"),
        (&["--slow", "1.2"], "expected NODE.CHANNEL:FACTOR"),
        (&["--slow", "1:3"], "expected NODE.CHANNEL:FACTOR"),
        (&["--slow", "9.0:2"], "no board 9"),
        (&["--slow", "1.7:2"], "board 1 has no channel 7 (it has 4)"),
        (&["--slow", "1.0:fast"], "factor \"fast\" is not a number"),
        (
            &["--slow", "1.0:0"],
            "a channel's slowness must be a finite factor in 0.1..=20, got 0",
        ),
        (&["--slow", "1.0:inf"], "got inf"),
    ] {
        let (ok, err) = run(args);
        assert!(!ok, "{args:?} succeeded");
        assert!(
            err.contains(says),
            "{args:?}: stderr {err:?} does not say {says:?}"
        );
    }
}
