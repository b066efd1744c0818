//! The unit's status line (`systemctl status softgaitd` shows it as `Status:`): what the robot
//! does, sent as sd_notify's `STATUS=` whenever it changes, at most every
//! [`StatusNotifier::MIN_INTERVAL_NS`], never blocking.

use super::notify::Notifier;
use crate::protocol::{Mode, Status};

/// Longest line sent: `systemctl status` shows one line, and a long error must not make every
/// datagram large.
pub const MAX_STATUS_CHARS: usize = 200;

/// What the robot does, in one line: `walking +x, J = (34.5, -1.0, 3.0), 15 transitions`,
/// `exploring: 12/56 arcs learned`, `stopped: <why>`; faulty limbs and walking without poses
/// are added. `objective` is the task's (`+x`).
pub fn status_text(status: &Status, objective: &str) -> String {
    let mut text = match status.mode {
        Mode::Walking => match &status.plan {
            Some(p) => format!(
                "walking {objective}, J = ({}, {}, {}), {} transitions",
                one_decimal(p.planned[0]),
                one_decimal(p.planned[1]),
                one_decimal(p.planned[2]),
                p.walk.len().saturating_sub(1)
            ),
            None => format!("walking {objective}"),
        },
        Mode::Exploring if status.waiting_for_poses => format!(
            "exploring: waiting for the first fresh pose, {}/{} arcs learned",
            status.coverage.0, status.coverage.1
        ),
        Mode::Exploring => format!(
            "exploring: {}/{} arcs learned",
            status.coverage.0, status.coverage.1
        ),
        Mode::Navigating => match &status.navigation {
            Some(n) => {
                let mut t = format!(
                    "navigating to ({}, {}): {}",
                    one_decimal(n.goal[0]),
                    one_decimal(n.goal[1]),
                    n.phase.name()
                );
                if let Some(d) = n.distance_left {
                    t.push_str(&format!(", {} to go", one_decimal(d)));
                }
                if n.transitions_left > 0 {
                    t.push_str(&format!(", {} transitions left", n.transitions_left));
                }
                t
            }
            None => "navigating".into(),
        },
        Mode::Stopped => match &status.navigation {
            Some(n) if n.phase.name() == "arrived" => format!(
                "stopped: arrived at ({}, {})",
                one_decimal(n.goal[0]),
                one_decimal(n.goal[1])
            ),
            _ => format!(
                "stopped: {}",
                status.last_error.as_deref().unwrap_or("no gait to run")
            ),
        },
    };
    match status.faulty_limbs.as_slice() {
        [] => {}
        [k] => text.push_str(&format!(", limb {k} faulty")),
        ks => {
            let ks: Vec<String> = ks.iter().map(|k| k.to_string()).collect();
            text.push_str(&format!(", limbs {} faulty", ks.join(", ")));
        }
    }
    if status.mode != Mode::Stopped && status.observations > 0 && !status.vision_fresh {
        text.push_str(", open-loop (no fresh pose)");
    }
    // One sd_notify assignment per line: a newline in an error would start another.
    let text: String = text
        .chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect();
    if text.chars().count() > MAX_STATUS_CHARS {
        let mut cut: String = text.chars().take(MAX_STATUS_CHARS - 3).collect();
        cut.push_str("...");
        return cut;
    }
    text
}

/// `-1.0`, `34.5`, `0.0` (never `-0.0`).
fn one_decimal(v: f64) -> String {
    let s = format!("{v:.1}");
    if s == "-0.0" { "0.0".into() } else { s }
}

/// Sends `STATUS=` lines: a text that differs from the last one sent goes out, unless one went
/// out less than [`Self::MIN_INTERVAL_NS`] ago; then it waits for a later call (the caller calls
/// with the current text every round, so the last state always arrives). The socket is
/// non-blocking: a full queue drops the line, which is sent again a round later.
pub struct StatusNotifier {
    notifier: Notifier,
    sent: Option<String>,
    last_ns: Option<u64>,
    failing: bool,
}

impl StatusNotifier {
    /// At most four lines a second.
    pub const MIN_INTERVAL_NS: u64 = 250_000_000;

    pub fn new(notifier: Notifier) -> StatusNotifier {
        StatusNotifier {
            notifier,
            sent: None,
            last_ns: None,
            failing: false,
        }
    }

    /// Whether anything is sent at all (started by systemd with `Type=notify`).
    pub fn is_enabled(&self) -> bool {
        self.notifier.is_enabled()
    }

    /// Offers the current text at `now_ns`; true if a line was sent.
    pub fn update(&mut self, now_ns: u64, text: &str) -> bool {
        if !self.notifier.is_enabled() || self.sent.as_deref() == Some(text) {
            return false;
        }
        if let Some(t) = self.last_ns
            && now_ns.saturating_sub(t) < Self::MIN_INTERVAL_NS
        {
            return false;
        }
        self.last_ns = Some(now_ns);
        match self.notifier.notify(&format!("STATUS={text}")) {
            Ok(()) => {
                self.sent = Some(text.to_string());
                self.failing = false;
                true
            }
            Err(e) => {
                // Said once until a line goes through again.
                if !self.failing {
                    tracing::warn!("{e}");
                    self.failing = true;
                }
                false
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::{PlanKind, PlanSummary};
    use std::os::unix::net::UnixDatagram;

    fn status(mode: Mode) -> Status {
        Status {
            coverage: (12, 56),
            ..Status::new(mode)
        }
    }

    fn walking(planned: [f64; 3], transitions: usize) -> Status {
        let mut s = status(Mode::Walking);
        s.plan = Some(PlanSummary {
            generation: 4,
            kind: PlanKind::Task,
            walk: (0..=transitions).map(|i| format!("{i:03}")).collect(),
            planned,
            sigma: [0.0; 3],
            optimal: true,
            solve_ms: 1.0,
            stuck_limbs: Vec::new(),
        });
        s.observations = 10;
        s.vision_fresh = true;
        s
    }

    #[test]
    fn navigating_says_where_to_and_how_far() {
        let mut s = status(Mode::Navigating);
        s.navigation = Some(crate::protocol::NavStatus {
            phase: crate::protocol::NavPhase::Walking,
            why: None,
            target: "goto".into(),
            goal: [100.0, -0.04],
            heading_deg: None,
            tolerance: 4.0,
            waypoints_left: 1,
            pose: Some([20.0, 0.0, 0.0]),
            distance_left: Some(80.04),
            transitions_left: 31,
            eta_s: Some(30.0),
            gait: Some("translate +x".into()),
            remaining: Vec::new(),
            deviation: None,
            replans: 0,
            plan_ms: None,
            optimal: true,
            routes: 1,
        });
        assert_eq!(
            status_text(&s, "+x"),
            "navigating to (100.0, 0.0): walking, 80.0 to go, 31 transitions left"
        );
        s.mode = Mode::Stopped;
        if let Some(n) = s.navigation.as_mut() {
            n.phase = crate::protocol::NavPhase::Arrived;
        }
        assert_eq!(status_text(&s, "+x"), "stopped: arrived at (100.0, 0.0)");
    }

    #[test]
    fn the_line_says_what_the_robot_does() {
        assert_eq!(
            status_text(&walking([34.5, -1.0, 3.0], 15), "+x"),
            "walking +x, J = (34.5, -1.0, 3.0), 15 transitions"
        );
        // Rounded to a decimal, never a negative zero.
        assert_eq!(
            status_text(&walking([-0.04, 2.26, -7.0], 4), "-theta"),
            "walking -theta, J = (0.0, 2.3, -7.0), 4 transitions"
        );
        assert_eq!(
            status_text(&status(Mode::Exploring), "+x"),
            "exploring: 12/56 arcs learned"
        );
        let mut stopped = status(Mode::Stopped);
        assert_eq!(status_text(&stopped, "+x"), "stopped: no gait to run");
        stopped.last_error = Some("planning failed: infeasible".into());
        assert_eq!(
            status_text(&stopped, "+x"),
            "stopped: planning failed: infeasible"
        );
    }

    #[test]
    fn faulty_limbs_and_missing_poses_are_added() {
        let mut s = walking([30.0, 0.0, 1.0], 8);
        s.faulty_limbs = vec![2];
        assert_eq!(
            status_text(&s, "+x"),
            "walking +x, J = (30.0, 0.0, 1.0), 8 transitions, limb 2 faulty"
        );
        s.faulty_limbs = vec![1, 3];
        s.vision_fresh = false;
        assert_eq!(
            status_text(&s, "+x"),
            "walking +x, J = (30.0, 0.0, 1.0), 8 transitions, limbs 1, 3 faulty, open-loop \
             (no fresh pose)"
        );
        // Before the first transition there is no pose to miss.
        assert_eq!(
            status_text(&status(Mode::Exploring), "+x"),
            "exploring: 12/56 arcs learned"
        );
    }

    #[test]
    fn the_line_is_one_bounded_line() {
        let mut s = status(Mode::Stopped);
        s.last_error = Some(format!("first\nsecond {}", "é".repeat(500)));
        let t = status_text(&s, "+x");
        assert!(!t.contains('\n'), "{t}");
        assert!(t.starts_with("stopped: first second é"), "{t}");
        assert_eq!(t.chars().count(), MAX_STATUS_CHARS);
        assert!(t.ends_with("..."));
    }

    fn socket(name: &str) -> (UnixDatagram, std::path::PathBuf) {
        let dir = std::env::temp_dir().join(format!(
            "softgait-unit-status-{name}-{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let rx = UnixDatagram::bind(&path).unwrap();
        rx.set_nonblocking(true).unwrap();
        (rx, path)
    }

    fn received(rx: &UnixDatagram) -> Vec<String> {
        let mut out = Vec::new();
        let mut buf = [0u8; 4096];
        while let Ok(n) = rx.recv(&mut buf) {
            out.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        }
        out
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn a_change_is_sent_once_and_changes_are_rate_limited() {
        let (rx, path) = socket("rate");
        let mut n = StatusNotifier::new(Notifier::to_address(path.to_str().unwrap()).unwrap());
        assert!(n.is_enabled());
        let explore = status_text(&status(Mode::Exploring), "+x");
        let walk = status_text(&walking([34.5, -1.0, 3.0], 15), "+x");
        // Every 20 ms, as the supervisor thread polls: exploring, then walking from 100 ms.
        for t in (0..1000).step_by(20) {
            n.update(t * MS, if t < 100 { &explore } else { &walk });
        }
        assert_eq!(
            received(&rx),
            [
                "STATUS=exploring: 12/56 arcs learned",
                // Held back until 250 ms after the first, then sent once.
                "STATUS=walking +x, J = (34.5, -1.0, 3.0), 15 transitions",
            ]
        );
        // Two changes within the interval: only the latest goes out, once it is over.
        let a = status_text(&walking([1.0, 0.0, 0.0], 3), "+x");
        let b = status_text(&walking([2.0, 0.0, 0.0], 3), "+x");
        assert!(n.update(2000 * MS, &a));
        assert!(!n.update(2100 * MS, &b));
        assert!(!n.update(2200 * MS, &b));
        assert!(n.update(2250 * MS, &b));
        let got = received(&rx);
        assert_eq!(got.len(), 2, "{got:?}");
        assert!(got[1].contains("J = (2.0,"), "{got:?}");
        std::fs::remove_dir_all(path.parent().unwrap()).ok();
    }

    #[test]
    fn a_reader_that_does_not_read_never_blocks_the_sender() {
        let (rx, path) = socket("full");
        let mut n = StatusNotifier::new(Notifier::to_address(path.to_str().unwrap()).unwrap());
        // Far more lines than a datagram queue holds (net.unix.max_dgram_qlen: 10 by default);
        // a blocking send would hang here.
        let mut sent = 0;
        for i in 0..2000u64 {
            if n.update(
                i * StatusNotifier::MIN_INTERVAL_NS,
                &format!("exploring: {i}/56"),
            ) {
                sent += 1;
            }
        }
        assert!(sent < 2000, "the queue never filled: {sent}");
        // Once the reader drains the queue, the current line goes through.
        let queued = received(&rx);
        assert_eq!(queued.len(), sent);
        assert!(n.update(3000 * StatusNotifier::MIN_INTERVAL_NS, "exploring: 1999/56"));
        assert_eq!(received(&rx), ["STATUS=exploring: 1999/56"]);
        std::fs::remove_dir_all(path.parent().unwrap()).ok();
    }

    #[test]
    fn without_systemd_nothing_is_sent() {
        let mut n = StatusNotifier::new(Notifier::disabled());
        assert!(!n.is_enabled());
        assert!(!n.update(0, "walking +x"));
    }
}
