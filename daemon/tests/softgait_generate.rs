//! `softgait generate`: the man pages and shell completions the README installs, from the real
//! binary.

use softgait::cli_exit::Exit;
use std::process::{Command, Output};

fn softgait(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_softgait"))
        .args(args)
        .output()
        .expect("softgait runs")
}

const SUBCOMMANDS: [&str; 15] = [
    "plan", "route", "status", "task", "fault", "rewards", "gait", "graph", "map", "goto",
    "follow", "stop", "watch", "metrics", "generate",
];

#[test]
fn the_man_page_names_every_subcommand_and_a_page_each_is_written() {
    let o = softgait(&["generate", "man"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let page = String::from_utf8(o.stdout).unwrap();
    assert!(page.contains(".TH softgait 1"), "{page}");
    for sub in SUBCOMMANDS {
        let entry = format!("softgait\\-{sub}(1)");
        assert!(page.contains(&entry), "no {entry} in the page");
    }
    let dir = std::env::temp_dir().join(format!("softgait-man-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let o = softgait(&["generate", "man", "--out", dir.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for sub in SUBCOMMANDS {
        let file = dir.join(format!("softgait-{sub}.1"));
        let text = std::fs::read_to_string(&file).unwrap_or_default();
        assert!(
            text.contains(&format!(".TH softgait-{sub} 1")),
            "{}",
            file.display()
        );
    }
    // The plan page documents its options with their values.
    let plan = std::fs::read_to_string(dir.join("softgait-plan.1")).unwrap();
    assert!(
        plan.contains("\\-\\-objective") && plan.contains("+theta"),
        "{plan}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bash_completions_parse_and_complete_values() {
    let o = softgait(&["generate", "complete-bash"]);
    assert!(o.status.success());
    let script = String::from_utf8(o.stdout).unwrap();
    assert!(
        script.contains("+x -x +y -y +theta -theta"),
        "no --objective values"
    );
    assert!(script.contains("--half-width"), "no follow options");
    // bash itself reads it (syntax only).
    let path = std::env::temp_dir().join(format!("softgait-{}.bash", std::process::id()));
    std::fs::write(&path, &script).unwrap();
    let checked = Command::new("bash").arg("-n").arg(&path).output().unwrap();
    assert!(
        checked.status.success(),
        "{}",
        String::from_utf8_lossy(&checked.stderr)
    );
    std::fs::remove_file(&path).ok();
    for shell in ["complete-zsh", "complete-fish"] {
        let o = softgait(&["generate", shell]);
        assert!(o.status.success() && o.stdout.len() > 1000, "{shell}");
    }
}

#[test]
fn completions_have_no_out_dir_and_a_bad_dir_is_an_error() {
    let o = softgait(&["generate", "complete-bash", "--out", "/tmp"]);
    assert_eq!(o.status.code(), Some(Exit::Usage.code().into()));
    let o = softgait(&["generate", "man", "--out", "/nonexistent/softgait-man"]);
    assert_eq!(o.status.code(), Some(Exit::Failed.code().into()));
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot write the man pages"));
}
