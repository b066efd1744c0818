//! `softgait`'s exit codes: a script or a supervisor tells these outcomes apart without reading
//! stderr. The table is the README's ("Exit codes"); every command follows it.

use std::process::ExitCode;

/// How a `softgait` command ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// Done.
    Ok,
    /// Anything else that failed: a file unreadable or malformed (a reward table, a map, a
    /// config), a write that failed.
    Failed,
    /// The command line is wrong: an unknown option or value, a bad number, options that do not
    /// make a task. clap's own errors exit 2 too.
    Usage,
    /// The request is well formed but has no solution: no gait meets the task's bounds (J, L,
    /// l_max, t_max), no route reaches the goal (blocked, enclosed, off the table, no gait
    /// moves the robot, or the search's budget ran out).
    Infeasible,
    /// No usable daemon on the socket: nothing listens, no complete reply within --timeout, or
    /// what answered is not a softgaitd of this protocol version.
    Unreachable,
    /// The daemon answered and refused the request (its reason on stderr).
    Refused,
    /// `goto`/`follow --wait`: the navigator gave up or was stopped before arriving.
    NotArrived,
}

impl Exit {
    /// Every outcome, in code order (for the README's table and its test).
    pub const ALL: [Exit; 7] = [
        Exit::Ok,
        Exit::Failed,
        Exit::Usage,
        Exit::Infeasible,
        Exit::Unreachable,
        Exit::Refused,
        Exit::NotArrived,
    ];

    pub fn code(self) -> u8 {
        match self {
            Exit::Ok => 0,
            Exit::Failed => 1,
            Exit::Usage => 2,
            Exit::Infeasible => 3,
            Exit::Unreachable => 4,
            Exit::Refused => 5,
            Exit::NotArrived => 6,
        }
    }
}

impl From<Exit> for ExitCode {
    fn from(e: Exit) -> ExitCode {
        ExitCode::from(e.code())
    }
}

/// An error of `softgait plan`/`route` with its exit code: the binary's anyhow errors carry one
/// of these where the outcome is not [`Exit::Failed`]; `main` finds it in the error's chain.
#[derive(Debug, thiserror::Error)]
#[error("{message}")]
pub struct Coded {
    pub exit: Exit,
    pub message: String,
}

impl Coded {
    pub fn usage(message: impl Into<String>) -> Coded {
        Coded {
            exit: Exit::Usage,
            message: message.into(),
        }
    }

    pub fn infeasible(message: impl Into<String>) -> Coded {
        Coded {
            exit: Exit::Infeasible,
            message: message.into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Exit;

    #[test]
    fn codes_are_distinct_in_order_and_clear_of_the_shells() {
        for (i, e) in Exit::ALL.iter().enumerate() {
            assert_eq!(usize::from(e.code()), i, "{e:?}");
        }
        // 126 and up are the shell's (not executable, not found, killed by a signal).
        assert!(Exit::ALL.iter().all(|e| e.code() < 126));
    }

    #[test]
    fn the_readme_lists_every_code() {
        let readme = include_str!("../README.md");
        let table = readme
            .split("### Exit codes")
            .nth(1)
            .expect("the README has an Exit codes section");
        for e in Exit::ALL {
            let row = format!("| {} |", e.code());
            assert!(table.contains(&row), "the README's table has no row {row}");
        }
    }
}
