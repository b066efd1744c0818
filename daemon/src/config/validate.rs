//! The checks of meaning, with errors located through the parsed document's spans.

use super::error::ConfigError;
use super::schema::Config;
use super::span::{line_col, lookup};
use super::state::parse_state;
use super::{
    MAX_CHANNEL, MAX_CONFIG_BYTES, MAX_CSV_BYTES, MAX_LIMBS, MAX_SOCKET_PATH, MAX_STEP_LIMIT,
    read_text_bounded,
};
use std::path::Path;
use toml::Spanned;
use toml::de::{DeTable, DeValue};

/// Semantic checks, with errors located through the parsed document's spans.
pub(super) struct Validator<'a> {
    pub(super) text: &'a str,
    pub(super) file: &'a str,
    pub(super) doc: &'a DeTable<'a>,
}

/// One step of a key path: a table key or a 1-based array index.
enum Seg<'a> {
    Key(&'a str),
    Index(usize),
}

impl Validator<'_> {
    fn err(&self, key: &str, message: impl Into<String>) -> ConfigError {
        let pos = self.span_of(key).map_or(0, |s| s.start);
        let (line, column) = line_col(self.text, pos);
        ConfigError::Invalid {
            file: self.file.into(),
            line,
            column,
            key: key.into(),
            message: message.into(),
        }
    }

    /// The span of the deepest existing prefix of `key` (so a defaulted key points at its table).
    fn span_of(&self, key: &str) -> Option<std::ops::Range<usize>> {
        let mut segs = Vec::new();
        for part in key.split('.') {
            match part.find('[') {
                Some(i) => {
                    segs.push(Seg::Key(&part[..i]));
                    for idx in part[i..].split('[').filter(|s| !s.is_empty()) {
                        let n: usize = idx.trim_end_matches(']').parse().ok()?;
                        segs.push(Seg::Index(n));
                    }
                }
                None => segs.push(Seg::Key(part)),
            }
        }
        let mut best: Option<std::ops::Range<usize>> = None;
        let mut cur: Option<&DeValue<'_>> = None;
        for seg in segs {
            let next: Option<&Spanned<DeValue<'_>>> = match (seg, cur) {
                (Seg::Key(k), None) => lookup(self.doc, k),
                (Seg::Key(k), Some(DeValue::Table(t))) => lookup(t, k),
                (Seg::Index(i), Some(DeValue::Array(a))) => a.get(i.wrapping_sub(1)),
                _ => None,
            };
            match next {
                Some(v) => {
                    best = Some(v.span());
                    cur = Some(v.get_ref());
                }
                None => break,
            }
        }
        best
    }

    /// The checks of meaning, section by section, in the order they have always run (of two
    /// errors, the same one is reported).
    pub(super) fn check(&self, c: &Config) -> Result<(), ConfigError> {
        self.check_bus(c)?;
        self.check_limbs(c)?;
        self.check_loop(c)?;
        self.check_transition(c)?;
        self.check_sma(c)?;
        self.check_task(c)?;
        self.check_learning(c)?;
        self.check_drift(c)?;
        self.check_pose(c)?;
        // Checked after the pose, where it has always been (the order of the errors).
        if c.bus.command_ms == 0 {
            return Err(self.err("bus.command_ms", "must be at least 1"));
        }
        self.check_state(c)?;
        self.check_control(c)
    }

    /// `[bus]`: the interface, the daemon's node and its heartbeat.
    fn check_bus(&self, c: &Config) -> Result<(), ConfigError> {
        if c.bus.interface.is_empty() {
            return Err(self.err("bus.interface", "must name a CAN interface, e.g. can0"));
        }
        if !(1..=127).contains(&c.bus.daemon_node) {
            return Err(self.err("bus.daemon_node", "a CANopen node id is 1..=127"));
        }
        if c.bus.heartbeat_ms == 0 {
            return Err(self.err("bus.heartbeat_ms", "must be at least 1"));
        }
        if c.bus.board_timeout_ms <= c.bus.heartbeat_ms {
            return Err(self.err(
                "bus.board_timeout_ms",
                "must be longer than bus.heartbeat_ms",
            ));
        }
        Ok(())
    }

    /// `[[limb]]`: how many, and each one's wiring (no two on one channel).
    fn check_limbs(&self, c: &Config) -> Result<(), ConfigError> {
        let m = c.limbs.len();
        if m == 0 {
            return Err(self.err("limb", "at least one [[limb]] is needed"));
        }
        if m > MAX_LIMBS {
            return Err(self.err(
                "limb",
                format!("{m} limbs; at most {MAX_LIMBS} are supported"),
            ));
        }
        for (i, l) in c.limbs.iter().enumerate() {
            let k = i + 1;
            if l.name.trim().is_empty() {
                return Err(self.err(&format!("limb[{k}].name"), "must not be empty"));
            }
            if !(1..=127).contains(&l.node) {
                return Err(self.err(
                    &format!("limb[{k}].node"),
                    format!("node {} is not a CANopen node id (1..=127)", l.node),
                ));
            }
            if l.node == c.bus.daemon_node {
                return Err(self.err(
                    &format!("limb[{k}].node"),
                    format!("node {} is the daemon's own (bus.daemon_node)", l.node),
                ));
            }
            if l.channel > MAX_CHANNEL {
                return Err(self.err(
                    &format!("limb[{k}].channel"),
                    format!(
                        "channel {} is past the last channel {MAX_CHANNEL}",
                        l.channel
                    ),
                ));
            }
            for (j, o) in c.limbs[..i].iter().enumerate() {
                if o.name == l.name {
                    return Err(self.err(
                        &format!("limb[{k}].name"),
                        format!("name `{}` is also limb {}", l.name, j + 1),
                    ));
                }
                if o.node == l.node && o.channel == l.channel {
                    return Err(self.err(
                        &format!("limb[{k}].channel"),
                        format!(
                            "node {} channel {} already drives limb {}",
                            l.node,
                            l.channel,
                            j + 1
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// `[loop]`: rate, priority, CPU.
    fn check_loop(&self, c: &Config) -> Result<(), ConfigError> {
        if !(1..=10_000).contains(&c.rt.rate_hz) {
            return Err(self.err("loop.rate_hz", "must be 1..=10000"));
        }
        if let Some(p) = c.rt.priority
            && !(1..=99).contains(&p)
        {
            return Err(self.err(
                "loop.priority",
                "SCHED_FIFO priority is 1..=99 (leave it out for normal scheduling)",
            ));
        }
        if let Some(cpu) = c.rt.cpu
            && cpu >= libc::CPU_SETSIZE as usize
        {
            return Err(self.err("loop.cpu", "past the largest CPU number"));
        }
        Ok(())
    }

    /// `[transition]`: times, and the per-arc overrides as states of this robot.
    fn check_transition(&self, c: &Config) -> Result<(), ConfigError> {
        let m = c.limbs.len();
        let t = &c.transition;
        positive(self, "transition.default_s", t.default_s)?;
        positive(self, "transition.timeout_s", t.timeout_s)?;
        if !(t.settle_s.is_finite() && t.settle_s >= 0.0) {
            return Err(self.err("transition.settle_s", "must be >= 0 seconds"));
        }
        if t.timeout_s <= t.settle_s {
            return Err(self.err(
                "transition.timeout_s",
                "must be longer than transition.settle_s",
            ));
        }
        for (i, a) in t.arcs.iter().enumerate() {
            let k = i + 1;
            let from = parse_state(&a.from, m)
                .map_err(|e| self.err(&format!("transition.arc[{k}].from"), e.to_string()))?;
            let to = parse_state(&a.to, m)
                .map_err(|e| self.err(&format!("transition.arc[{k}].to"), e.to_string()))?;
            if from == to {
                return Err(self.err(
                    &format!("transition.arc[{k}].to"),
                    "an arc joins two different states",
                ));
            }
            positive(self, &format!("transition.arc[{k}].time_s"), a.time_s)?;
            if t.arcs[..i].iter().any(|o| o.from == a.from && o.to == a.to) {
                return Err(self.err(
                    &format!("transition.arc[{k}]"),
                    format!("arc {} -> {} is given twice", a.from, a.to),
                ));
            }
        }
        Ok(())
    }

    /// `[sma]`: the duties against each other and the boards' own limits.
    fn check_sma(&self, c: &Config) -> Result<(), ConfigError> {
        let s = &c.sma;
        if !(1..=100).contains(&s.activate_duty) {
            return Err(self.err("sma.activate_duty", "a duty is 1..=100 percent"));
        }
        if s.hold_duty > s.activate_duty {
            return Err(self.err(
                "sma.hold_duty",
                "must not exceed sma.activate_duty (holding needs less heat than activating)",
            ));
        }
        positive(self, "sma.max_heat_s", s.max_heat_s)?;
        if s.hold_duty > s.hold_ceiling_duty {
            return Err(self.err(
                "sma.hold_duty",
                format!(
                    "{} % is above the boards' hold ceiling sma.hold_ceiling_duty = {} %: the \
                     boards would cut a held limb after their on-time limit",
                    s.hold_duty, s.hold_ceiling_duty
                ),
            ));
        }
        if s.hold_ceiling_duty > 100 {
            return Err(self.err("sma.hold_ceiling_duty", "a duty is 0..=100 percent"));
        }
        positive(self, "sma.board_on_time_limit_s", s.board_on_time_limit_s)?;
        if s.max_heat_s >= s.board_on_time_limit_s {
            return Err(self.err(
                "sma.max_heat_s",
                format!(
                    "{} s must be shorter than the boards' on-time limit \
                     sma.board_on_time_limit_s = {} s (the daemon must decide first)",
                    s.max_heat_s, s.board_on_time_limit_s
                ),
            ));
        }
        Ok(())
    }

    /// `[task]`: the planner's one validation of a task; the key is `task.FIELD` (or `task`).
    fn check_task(&self, c: &Config) -> Result<(), ConfigError> {
        if let Err(e) = c.task.validate() {
            let key = e
                .field()
                .map_or("task".to_string(), |f| format!("task.{f}"));
            return Err(self.err(&key, e.problem().to_string()));
        }
        Ok(())
    }

    /// `[learning]`.
    fn check_learning(&self, c: &Config) -> Result<(), ConfigError> {
        let l = &c.learning;
        if !(l.forgetting > 0.0 && l.forgetting <= 1.0) {
            return Err(self.err("learning.forgetting", "must be in (0, 1]"));
        }
        positive(self, "learning.outlier_sigma", l.outlier_sigma)?;
        if l.min_samples < 2 {
            return Err(self.err(
                "learning.min_samples",
                "must be at least 2 (a variance needs two samples)",
            ));
        }
        for v in l.min_sigma {
            if !(v.is_finite() && v > 0.0) {
                return Err(self.err("learning.min_sigma", "each floor must be > 0"));
            }
        }
        if l.explore_repetitions == 0 {
            return Err(self.err("learning.explore_repetitions", "must be at least 1"));
        }
        if !(l.risk_z.is_finite() && (0.0..=6.0).contains(&l.risk_z)) {
            return Err(self.err(
                "learning.risk_z",
                "must be 0 to 6 (standard deviations; 1.645 is 95 %)",
            ));
        }
        if !(l.risk_kappa.is_finite() && (0.0..=10.0).contains(&l.risk_kappa)) {
            return Err(self.err("learning.risk_kappa", "must be 0 to 10"));
        }
        if !(l.decide_z.is_finite() && (0.0..=6.0).contains(&l.decide_z)) {
            return Err(self.err(
                "learning.decide_z",
                "must be 0 to 6 (standard deviations; 0 turns deciding samples off)",
            ));
        }
        if !(l.decide_margin.is_finite() && (0.0..=1.0).contains(&l.decide_margin)) {
            return Err(self.err(
                "learning.decide_margin",
                "must be 0 to 1 (a fraction of the gait's |J|)",
            ));
        }
        if l.decide_rounds > 20 {
            return Err(self.err("learning.decide_rounds", "must be 0 to 20"));
        }
        if !(1..=1000).contains(&l.decide_max_samples) {
            return Err(self.err("learning.decide_max_samples", "must be 1 to 1000"));
        }
        if !(1..=60_000).contains(&l.max_switch_spread_ms) {
            return Err(self.err(
                "learning.max_switch_spread_ms",
                "must be 1 to 60000 ms (a transition's limbs switch within that)",
            ));
        }
        if let Some(m) = l.max_step {
            let limit = MAX_STEP_LIMIT;
            for (c, (v, max)) in m.iter().zip(limit).enumerate() {
                if !(v.is_finite() && *v > 0.0 && *v <= max) {
                    return Err(self.err(
                        "learning.max_step",
                        format!(
                            "{} = {v} must be a positive number of at most {max}",
                            ["dx", "dy", "dtheta"][c]
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// `[drift]`.
    fn check_drift(&self, c: &Config) -> Result<(), ConfigError> {
        let d = &c.drift;
        if !(d.slack_sigma.is_finite() && d.slack_sigma >= 0.0) {
            return Err(self.err("drift.slack_sigma", "must be >= 0"));
        }
        positive(self, "drift.threshold_sigma", d.threshold_sigma)?;
        Ok(())
    }

    /// `[pose]`.
    fn check_pose(&self, c: &Config) -> Result<(), ConfigError> {
        if c.pose.service.trim().is_empty() {
            return Err(self.err("pose.service", "must name the iceoryx2 pose service"));
        }
        if c.pose.stale_ms == 0 {
            return Err(self.err("pose.stale_ms", "must be at least 1"));
        }
        positive(self, "pose.max_speed", c.pose.max_speed)?;
        Ok(())
    }

    /// `[state]`.
    fn check_state(&self, c: &Config) -> Result<(), ConfigError> {
        if c.state.dir.as_os_str().is_empty() {
            return Err(self.err("state.dir", "must not be empty"));
        }
        if c.state.observation_log_mib > 4096 {
            return Err(self.err(
                "state.observation_log_mib",
                format!("{} MiB is more than 4096", c.state.observation_log_mib),
            ));
        }
        Ok(())
    }

    /// `[control]`: the socket path (its length is checked once resolved).
    fn check_control(&self, c: &Config) -> Result<(), ConfigError> {
        if c.control.socket.as_os_str().is_empty() {
            return Err(self.err("control.socket", "must not be empty"));
        }
        Ok(())
    }

    /// Checks of the paths as the daemon will use them (resolved against the config's folder).
    pub(super) fn check_resolved(&self, c: &Config) -> Result<(), ConfigError> {
        use std::os::unix::ffi::OsStrExt;
        let len = c.control.socket.as_os_str().as_bytes().len();
        if len > MAX_SOCKET_PATH {
            return Err(self.err(
                "control.socket",
                format!(
                    "{} is {len} bytes long; a Unix socket path has at most {MAX_SOCKET_PATH}",
                    c.control.socket.display()
                ),
            ));
        }
        Ok(())
    }

    /// What the daemon needs from the file system to start (see [`Config::load_for_daemon`]).
    pub(super) fn check_environment(&self, c: &Config) -> Result<(), ConfigError> {
        if let Some(prior) = &c.learning.prior {
            let text = read_text_bounded(prior, MAX_CSV_BYTES)
                .map_err(|e| self.err("learning.prior", format!("{}: {e}", prior.display())))?;
            let model = planner::model::Model::sma(c.limbs.len())
                .map_err(|e| self.err("limb", e.to_string()))?;
            planner::rewards::Rewards::from_csv(&text, model)
                .map_err(|e| self.err("learning.prior", format!("{}: {e}", prior.display())))?;
        }
        if let Some(ice) = &c.pose.iceoryx2_config {
            read_text_bounded(ice, MAX_CONFIG_BYTES)
                .map_err(|e| self.err("pose.iceoryx2_config", format!("{}: {e}", ice.display())))?;
        }
        directory_usable(&c.state.dir).map_err(|e| self.err("state.dir", e))?;
        let sock = &c.control.socket;
        if let Some(dir) = sock.parent().filter(|d| !d.as_os_str().is_empty()) {
            directory_usable(dir).map_err(|e| self.err("control.socket", e))?;
        }
        if let Ok(meta) = std::fs::symlink_metadata(sock) {
            use std::os::unix::fs::FileTypeExt;
            if !meta.file_type().is_socket() {
                return Err(self.err(
                    "control.socket",
                    format!(
                        "{} exists and is not a socket (the daemon replaces only a stale socket)",
                        sock.display()
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// `dir` is a directory, or can be made one: its nearest existing ancestor is a directory.
fn directory_usable(dir: &Path) -> Result<(), String> {
    for p in dir.ancestors().filter(|p| !p.as_os_str().is_empty()) {
        match std::fs::metadata(p) {
            Ok(m) if m.is_dir() => return Ok(()),
            Ok(_) if p == dir => {
                return Err(format!("{} exists and is not a directory", dir.display()));
            }
            Ok(_) => {
                return Err(format!(
                    "{} cannot be created: {} is not a directory",
                    dir.display(),
                    p.display()
                ));
            }
            // Not there (or under a file: found as such further up).
            Err(e)
                if e.kind() == std::io::ErrorKind::NotFound
                    || e.raw_os_error() == Some(libc::ENOTDIR) => {}
            Err(e) => return Err(format!("{}: {e}", p.display())),
        }
    }
    Ok(())
}

fn positive(v: &Validator<'_>, key: &str, x: f64) -> Result<(), ConfigError> {
    if x.is_finite() && x > 0.0 {
        Ok(())
    } else {
        Err(v.err(key, format!("must be a positive number, not {x}")))
    }
}
