//! The observation log: one CSV line per completed transition, with the poses the daemon took at
//! its ends and what learning made of them, appended to `observations.csv` in the state directory.
//!
//! It is what the daemon saw, as opposed to what the camera published: the first place to look
//! when a learned reward is off ("which samples made it, and were they rejected?"). The supervisor
//! writes it (never the real-time thread), one `write` per line, so a crash loses at most the line
//! in flight. At the size limit the file is renamed to `observations.1.csv` (replacing an older
//! one) and a new one begins, so the log never takes more than twice the limit.

use std::fmt::Write as _;
use std::fs::{File, OpenOptions};
use std::io::Read as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use super::learning::Update;
use crate::config::state_string;
use softgait_rt::events::Observation;

pub const OBSERVATIONS_FILE: &str = "observations.csv";
pub const ROTATED_FILE: &str = "observations.1.csv";

/// Times are CLOCK_MONOTONIC nanoseconds (the loop's and the poses' clock), angles in degrees,
/// displacements in the pose's units; the sample (dx, dy, dtheta) is in the robot's frame at the
/// start of the transition (what the arc's reward estimate learns from).
pub const HEADER: &str = "ended_ns,generation,from,to,walk_pos,seconds,\
start_capture_ns,start_x,start_y,start_theta_deg,end_capture_ns,end_x,end_y,end_theta_deg,\
dx,dy,dtheta_deg,outcome,sigmas,switch_spread_ms,via,via_ms,part_of\n";

#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    #[error("observation log {}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// What became of an observation, as the log's `outcome` column says it.
pub fn outcome(update: &Update) -> &'static str {
    match update {
        Update::Accepted { .. } => "learned",
        Update::Rejected { .. } => "rejected",
        Update::Restarted { .. } => "restarted",
        Update::Implausible { .. } => "implausible",
        Update::PassedThrough { .. } => "passed_through",
        Update::Skipped => "no_pose",
    }
}

pub struct ObservationLog {
    dir: PathBuf,
    file: File,
    written: u64,
    limit: u64,
    limbs: usize,
    line: String,
}

impl ObservationLog {
    /// Opens (appending) or creates the log in `dir`; `limit` bytes per file, at least one line.
    pub fn open(dir: &Path, limit: u64, limbs: usize) -> Result<ObservationLog, JournalError> {
        let path = dir.join(OBSERVATIONS_FILE);
        let io = |source| JournalError::Io {
            path: path.clone(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(io)?;
        let (file, written) = open_append(&path).map_err(io)?;
        Ok(ObservationLog {
            dir: dir.to_path_buf(),
            file,
            written,
            limit: limit.max(HEADER.len() as u64 * 4),
            limbs,
            line: String::with_capacity(256),
        })
    }

    pub fn path(&self) -> PathBuf {
        self.dir.join(OBSERVATIONS_FILE)
    }

    /// Appends one observation and its outcome.
    pub fn record(&mut self, o: &Observation, update: &Update) -> Result<(), JournalError> {
        self.record_part(o, update, None)
    }

    /// Appends one observation and its outcome; `part_of` is the commanded transition it was a
    /// real arc of (one that passed through a third state, [`super::learning::Learner::parts`]),
    /// said in the `part_of` column as `FROM>TO`.
    pub fn record_part(
        &mut self,
        o: &Observation,
        update: &Update,
        part_of: Option<&Observation>,
    ) -> Result<(), JournalError> {
        self.format(o, update, part_of);
        if self.written + self.line.len() as u64 > self.limit {
            self.rotate()?;
        }
        self.file
            .write_all(self.line.as_bytes())
            .map_err(|source| JournalError::Io {
                path: self.path(),
                source,
            })?;
        self.written += self.line.len() as u64;
        Ok(())
    }

    fn rotate(&mut self) -> Result<(), JournalError> {
        let path = self.path();
        let io = |source| JournalError::Io {
            path: path.clone(),
            source,
        };
        std::fs::rename(&path, self.dir.join(ROTATED_FILE)).map_err(io)?;
        let (file, written) = open_append(&path).map_err(io)?;
        self.file = file;
        self.written = written;
        Ok(())
    }

    fn format(&mut self, o: &Observation, update: &Update, part_of: Option<&Observation>) {
        let l = &mut self.line;
        l.clear();
        let m = self.limbs;
        let walk_pos = o.walk_pos.map(|p| p.to_string()).unwrap_or_default();
        let seconds = o.matched_ns.saturating_sub(o.started_ns) as f64 / 1e9;
        let _ = write!(
            l,
            "{},{},{},{},{walk_pos},{seconds:.3},",
            o.ended_ns,
            o.generation,
            state_string(u32::from(o.from), m),
            state_string(u32::from(o.to), m),
        );
        for pose in [&o.start, &o.end] {
            match pose {
                Some(p) => {
                    let _ = write!(
                        l,
                        "{},{:.6},{:.6},{:.4},",
                        p.capture_ns,
                        p.x,
                        p.y,
                        p.theta.to_degrees()
                    );
                }
                None => l.push_str(",,,,"),
            }
        }
        let (sample, sigmas) = match *update {
            Update::Accepted { sample } | Update::Restarted { sample } => (Some(sample), None),
            Update::Rejected { sample, sigmas } => (Some(sample), Some(sigmas)),
            Update::Implausible { sample, .. } | Update::PassedThrough { sample, .. } => {
                (Some(sample), None)
            }
            Update::Skipped => (None, None),
        };
        match sample {
            Some([dx, dy, dth]) => {
                // The sample's heading change is in degrees already (the reward table's unit).
                let _ = write!(l, "{dx:.6},{dy:.6},{dth:.4},");
            }
            None => l.push_str(",,,"),
        }
        l.push_str(outcome(update));
        l.push(',');
        if let Some(s) = sigmas {
            let _ = write!(l, "{s:.2}");
        }
        // The path the limbs' feedback took: the robot's real arcs, where it was not the commanded.
        let p = &o.passage;
        let _ = write!(l, ",{:.1},", o.switch_spread_ns() as f64 / 1e6);
        if p.via_ns > 0 {
            let _ = write!(
                l,
                "{},{:.1}",
                state_string(u32::from(p.via), m),
                p.via_ns as f64 / 1e6
            );
        } else {
            l.push(',');
        }
        l.push(',');
        if let Some(c) = part_of {
            let _ = write!(
                l,
                "{}>{}",
                state_string(u32::from(c.from), m),
                state_string(u32::from(c.to), m)
            );
        }
        l.push('\n');
    }
}

/// Opens for appending; a new or empty file gets the header. A log with another header (an older
/// version's columns) is moved to [`ROTATED_FILE`] first, so no file mixes two layouts. Returns the
/// file and its size.
fn open_append(path: &Path) -> std::io::Result<(File, u64)> {
    if let Ok(f) = File::open(path) {
        let mut first = Vec::with_capacity(HEADER.len());
        std::io::Read::take(f, HEADER.len() as u64).read_to_end(&mut first)?;
        if !first.is_empty() && first != HEADER.as_bytes() {
            std::fs::rename(path, path.with_file_name(ROTATED_FILE))?;
        }
    }
    let mut file = OpenOptions::new().create(true).append(true).open(path)?;
    let mut len = file.metadata()?.len();
    if len == 0 {
        file.write_all(HEADER.as_bytes())?;
        len = HEADER.len() as u64;
    }
    Ok((file, len))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::Pose;
    use softgait_rt::events::Passage;

    fn pose(capture_ns: u64, x: f64, theta_deg: f64) -> Pose {
        Pose {
            capture_ns,
            publish_ns: capture_ns,
            sequence: 0,
            x,
            y: 0.5,
            theta: theta_deg.to_radians(),
            quality: 1.0,
            flags: crate::pose::flags::VALID,
            source_id: 0,
            reserved: 0,
        }
    }

    fn observation(start: Option<Pose>, end: Option<Pose>) -> Observation {
        Observation {
            generation: 3,
            walk_pos: Some(1),
            period_end: false,
            from: 0b001,
            to: 0b101,
            started_ns: 1_000_000_000,
            matched_ns: 1_250_000_000,
            ended_ns: 1_600_000_000,
            start,
            end,
            passage: Default::default(),
        }
    }

    /// A fresh directory of its own per test (tests run in parallel).
    struct TempDir(PathBuf);
    impl TempDir {
        fn new(name: &str) -> TempDir {
            let d = std::env::temp_dir()
                .join(format!("softgait-journal-{name}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&d);
            std::fs::create_dir_all(&d).unwrap();
            TempDir(d)
        }
        fn path(&self) -> &Path {
            &self.0
        }
    }
    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn rows(dir: &Path, file: &str) -> Vec<Vec<String>> {
        std::fs::read_to_string(dir.join(file))
            .unwrap()
            .lines()
            .map(|l| l.split(',').map(str::to_owned).collect())
            .collect()
    }

    #[test]
    fn a_line_per_transition_with_its_poses_sample_and_outcome() {
        let dir = TempDir::new("lines");
        let mut log = ObservationLog::open(dir.path(), 1 << 20, 3).unwrap();
        let o = observation(Some(pose(900, 1.0, 0.0)), Some(pose(1_500, 3.0, 10.0)));
        log.record(
            &o,
            &Update::Accepted {
                sample: [2.0, 0.0, 10.0],
            },
        )
        .unwrap();
        log.record(
            &o,
            &Update::Rejected {
                sample: [9.0, 0.0, 0.0],
                sigmas: 6.5,
            },
        )
        .unwrap();
        log.record(
            &observation(None, Some(pose(1_500, 3.0, 0.0))),
            &Update::Skipped,
        )
        .unwrap();
        let r = rows(dir.path(), OBSERVATIONS_FILE);
        let header: Vec<&str> = HEADER.trim_end().split(',').collect();
        assert_eq!(r[0], header);
        assert_eq!(r.len(), 4);
        let col = |row: &Vec<String>, name: &str| {
            row[header.iter().position(|h| *h == name).unwrap()].clone()
        };
        assert_eq!(col(&r[1], "from"), "001");
        assert_eq!(col(&r[1], "to"), "101");
        assert_eq!(col(&r[1], "seconds"), "0.250");
        assert_eq!(col(&r[1], "end_theta_deg"), "10.0000");
        assert_eq!(col(&r[1], "dx"), "2.000000");
        assert_eq!(col(&r[1], "dtheta_deg"), "10.0000");
        assert_eq!(col(&r[1], "outcome"), "learned");
        assert_eq!(col(&r[2], "outcome"), "rejected");
        assert_eq!(col(&r[2], "sigmas"), "6.50");
        assert_eq!(col(&r[3], "outcome"), "no_pose");
        assert_eq!(col(&r[3], "start_x"), "");
        assert_eq!(col(&r[3], "dx"), "");
        assert!(r.iter().all(|row| row.len() == header.len()));
    }

    #[test]
    fn a_transition_through_another_state_logs_its_spread_and_the_state() {
        let dir = TempDir::new("passage");
        let mut log = ObservationLog::open(dir.path(), 1 << 20, 3).unwrap();
        let mut o = observation(Some(pose(900, 1.0, 0.0)), Some(pose(1_500, 3.0, 0.0)));
        o.passage = Passage {
            switched_ns: 1_020_000_000,
            via: 0b111,
            via_ns: 180_000_000,
            ..Passage::default()
        };
        let u = Update::PassedThrough {
            sample: [2.0, 0.0, 0.0],
        };
        log.record(&o, &u).unwrap();
        let r = rows(dir.path(), OBSERVATIONS_FILE);
        let header: Vec<&str> = HEADER.trim_end().split(',').collect();
        let col = |name: &str| r[1][header.iter().position(|h| *h == name).unwrap()].clone();
        assert_eq!(col("outcome"), "passed_through");
        assert_eq!(col("dx"), "2.000000");
        // Matched at 1.25 s, the first limb switched at 1.02 s.
        assert_eq!(col("switch_spread_ms"), "230.0");
        assert_eq!((col("via"), col("via_ms")), ("111".into(), "180.0".into()));
        assert_eq!(col("part_of"), "");
        assert_eq!(r[1].len(), header.len());
        // A real arc of it, learned from the pose held in 111, says whose part it is.
        let mut part = o;
        (part.from, part.to, part.passage) = (0b111, o.to, Passage::default());
        log.record_part(
            &part,
            &Update::Accepted {
                sample: [1.0, 0.0, 0.0],
            },
            Some(&o),
        )
        .unwrap();
        let r = rows(dir.path(), OBSERVATIONS_FILE);
        let col = |name: &str| r[2][header.iter().position(|h| *h == name).unwrap()].clone();
        assert_eq!(
            (col("from"), col("outcome")),
            ("111".into(), "learned".into())
        );
        assert_eq!(
            col("part_of"),
            format!(
                "{}>{}",
                state_string(u32::from(o.from), 3),
                state_string(u32::from(o.to), 3)
            )
        );
        assert_eq!(
            (col("via"), col("switch_spread_ms")),
            ("".into(), "0.0".into())
        );
    }

    #[test]
    fn a_log_with_an_older_header_is_moved_aside_not_mixed() {
        let dir = TempDir::new("oldheader");
        let old = "ended_ns,generation,from,to,outcome\n1,2,000,001,learned\n";
        std::fs::write(dir.path().join(OBSERVATIONS_FILE), old).unwrap();
        let o = observation(Some(pose(900, 1.0, 0.0)), Some(pose(1_500, 3.0, 0.0)));
        ObservationLog::open(dir.path(), 1 << 20, 3)
            .unwrap()
            .record(&o, &Update::Skipped)
            .unwrap();
        let now = std::fs::read_to_string(dir.path().join(OBSERVATIONS_FILE)).unwrap();
        assert!(now.starts_with(HEADER) && now.lines().count() == 2, "{now}");
        let kept = std::fs::read_to_string(dir.path().join(ROTATED_FILE)).unwrap();
        assert_eq!(kept, old, "the old log is kept whole");
    }

    #[test]
    fn reopening_appends_without_a_second_header_and_the_limit_rotates() {
        let dir = TempDir::new("rotate");
        let o = observation(Some(pose(900, 1.0, 0.0)), Some(pose(1_500, 3.0, 0.0)));
        let u = Update::Accepted {
            sample: [2.0, 0.0, 0.0],
        };
        ObservationLog::open(dir.path(), 1 << 20, 3)
            .unwrap()
            .record(&o, &u)
            .unwrap();
        let mut log = ObservationLog::open(dir.path(), 1 << 20, 3).unwrap();
        log.record(&o, &u).unwrap();
        assert_eq!(
            rows(dir.path(), OBSERVATIONS_FILE).len(),
            3,
            "header + 2 lines"
        );

        // A limit of ten lines: 2 + 15 lines make one rotation, 10 lines then 7.
        let line = std::fs::read_to_string(dir.path().join(OBSERVATIONS_FILE)).unwrap();
        let line_len = line.lines().nth(1).unwrap().len() as u64 + 1;
        let limit = HEADER.len() as u64 + 10 * line_len;
        let mut log = ObservationLog::open(dir.path(), limit, 3).unwrap();
        for _ in 0..15 {
            log.record(&o, &u).unwrap();
        }
        let now = rows(dir.path(), OBSERVATIONS_FILE);
        let old = rows(dir.path(), ROTATED_FILE);
        assert_eq!(now[0], old[0], "each file starts with the header");
        assert_eq!(
            (old.len() - 1, now.len() - 1),
            (10, 7),
            "no line lost in the rotation"
        );
        for f in [OBSERVATIONS_FILE, ROTATED_FILE] {
            let len = std::fs::metadata(dir.path().join(f)).unwrap().len();
            assert!(len <= limit, "{f} is {len} bytes, over the {limit} limit");
        }
    }

    #[test]
    fn an_unwritable_directory_is_an_error_naming_the_file() {
        let dir = TempDir::new("unwritable");
        let blocker = dir.path().join("not-a-dir");
        std::fs::write(&blocker, "").unwrap();
        let e = ObservationLog::open(&blocker, 1 << 20, 3).err().unwrap();
        assert!(e.to_string().contains("not-a-dir"), "{e}");
    }
}
