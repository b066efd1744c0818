//! The supervisor: the normal-priority side of the daemon (ros2_control's controller manager).
//!
//! It takes the loop's events from the ring and decides what the robot does next:
//! observations -> learning -> (exploring: is every arc covered k times? then plan) or
//! (walking: one more period for the drift test; drift -> forget and re-explore); faults ->
//! the limb is stuck relaxed, re-plan on the reduced graph without re-learning; a cleared fault ->
//! re-plan on the full graph. Every plan becomes a [`GaitProgram`] (transit paths precomputed
//! here) handed to the loop through the wait-free slot; gaits the loop retired are freed here.
//! Learned rewards are saved atomically after exploration, on every re-plan, and at most every
//! `save_interval_ns` while they change.
//!
//! It has no clock and no thread of its own: [`Supervisor::poll`] is given the time, so tests
//! drive it with a simulated clock; the daemon calls it from its supervisor thread.

use self::drift::{GaitDriftTest, PeriodReport};
use self::journal::ObservationLog;
use self::learning::{Learner, Update, covering_gait};
use crate::config::{Config, Timing};
use planner::gait::Gait;
use planner::graph::{Graph, Transition};
use planner::model::Model;
use planner::optimize::plan;
use planner::optimize::risk::{Risk, plan_with_risk};
use planner::rewards::{Reward, Rewards, TransitionTimes};
use softgait_rt::events::{FaultEvent, FaultKind, LoopEvent, Observation};
use softgait_rt::hardware::limb_bit;
use softgait_rt::latest::PoseSample;
use softgait_rt::program::{GaitKind, GaitProgram};
use softgait_rt::ring::Consumer;
use softgait_rt::slot::Offer;
use std::path::PathBuf;
use tracing::{info, warn};

mod deciding;
pub mod drift;
pub mod journal;
pub mod learning;
mod limb_health;
pub mod navigation;
mod request;

pub use limb_health::{
    FLAP_HOLD_MAX_NS, FLAP_HOLD_NS, FLAP_WINDOW_NS, HeldOff, LimbHealth, Recovered, flap_hold_ns,
};
pub use navigation::{NavError, Navigator, Target};
pub use request::{SupervisorError, TaskChangeError};

/// Where the rewards learned before a drift are kept when re-exploring starts over.
pub const BEFORE_DRIFT_FILE: &str = "learned-rewards.before-drift.csv";

// The status types are the control protocol's (the status reply carries them as they are).
pub use crate::protocol::{Mode, PeriodSummary, PlanKind, PlanSummary, Status};

impl From<&PeriodReport> for PeriodSummary {
    fn from(r: &PeriodReport) -> Self {
        PeriodSummary {
            period: r.period,
            observed: r.observed,
            planned: r.planned,
            z: r.z,
            cusum_pos: r.s_pos,
            cusum_neg: r.s_neg,
            drift: r.drift.map(|d| d.to_string()),
        }
    }
}

/// The status's `last_error` while every limb is faulted.
const ALL_FAULTED: &str = "every limb is faulted: no gait can run until one recovers";

/// The supervisor. Build it before the loop starts (it may read the state directory and the
/// prior CSV), then call [`Supervisor::start`] and [`Supervisor::poll`].
pub struct Supervisor {
    cfg: Config,
    model: Model,
    learner: Learner,
    /// The drift test of the task gait the loop runs.
    drift: Option<GaitDriftTest>,
    /// Faulty limbs: the operator's and the loop's, flapping ones held off.
    health: LimbHealth,
    mode: Mode,
    next_generation: u64,
    /// The latest plan offered.
    plan: Option<PlanSummary>,
    /// The latest gait offered, and the graph it was planned on (for rendering).
    gait: Option<(Gait, Graph)>,
    running: Option<u64>,
    /// Last state the loop reached (where a new gait starts).
    last_state: u16,
    dirty: bool,
    last_save_ns: u64,
    pub save_interval_ns: u64,
    status: Status,
    state_dir: PathBuf,
    /// observations.csv; None when off in the config or after a write failed (said once).
    journal: Option<ObservationLog>,
    /// Implausible samples are warned about at most every few seconds (an attacker's poses
    /// must not flood the journal).
    implausible_warned: crate::rt::RateLimiter,
    passed_warned: crate::rt::RateLimiter,
    /// Why the supervisor last stopped (the status's `last_error` while it still says so).
    stopped_why: Option<String>,
    /// Going to a goal (see [`navigation`]).
    nav: Navigator,
    /// Standing by request, or after a goal: only a new task or goal moves the robot (a fault
    /// or a recovered limb re-plans nothing).
    held: bool,
    /// Set while [`Supervisor::set_task`] tries a new task: a plan that fails then is no stop,
    /// as the old task is planned again at once (offering the stop program first could let the
    /// loop take it in between, and relax every limb of a robot that walks on).
    trying_task: bool,
    /// Whether the loop held a fresh pose at the last [`Supervisor::sense`].
    poses_live: bool,
    /// Whether the last transition had poses at both ends (what the log's "open-loop" and
    /// "poses are back" lines follow).
    transition_fresh: bool,
    /// Deciding laps walked since exploring last completed (see [`deciding`]).
    decide_round: u32,
    /// The deciding lap under way.
    deciding_lap: Option<deciding::DecidingLap>,
}

impl Supervisor {
    /// Loads the learned rewards from the state directory, else seeds from the prior CSV if the
    /// config names one.
    pub fn new(cfg: Config) -> Result<Supervisor, SupervisorError> {
        let model = Model::sma(cfg.limbs.len()).map_err(SupervisorError::Model)?;
        cfg.task.validate().map_err(SupervisorError::Task)?;
        let mut learner = Learner::new(model, &cfg.learning).with_max_step(cfg.max_step());
        let state_dir = cfg.state.dir.clone();
        let mut start_warning = None;
        let loaded = match learner.load(&state_dir) {
            Ok(loaded) => loaded,
            // A table the daemon cannot use must not keep it from starting (under systemd that
            // is a crash loop), and it is data the user paid for: keep it aside, say so, go on
            // from the prior or by exploring.
            Err(e) => {
                let kept = keep_aside(&state_dir.join(self::learning::LEARNED_FILE))
                    .map_err(SupervisorError::Learn)?;
                let why = format!(
                    "learned rewards not used: {e}; the file is kept as {}",
                    kept.display()
                );
                warn!("{why}");
                start_warning = Some(why);
                false
            }
        };
        if loaded {
            info!(dir = %state_dir.display(), "learned rewards reloaded");
        } else if let Some(prior) = &cfg.learning.prior {
            let text = crate::config::read_text_bounded(prior, crate::config::MAX_CSV_BYTES)
                .map_err(|e| SupervisorError::Prior {
                    path: prior.display().to_string(),
                    source: e.into(),
                })?;
            let rewards = Rewards::from_csv(&text, model).map_err(|e| SupervisorError::Prior {
                path: prior.display().to_string(),
                source: e.into(),
            })?;
            learner
                .seed(&rewards, cfg.transition.default_s)
                .map_err(|e| SupervisorError::Prior {
                    path: prior.display().to_string(),
                    source: e.into(),
                })?;
            info!(prior = %prior.display(), "rewards seeded from the prior table");
        }
        let journal = match cfg.state.observation_log_mib {
            0 => None,
            mib => ObservationLog::open(&state_dir, u64::from(mib) << 20, cfg.limbs.len())
                .inspect_err(|e| warn!(error = %e, "no observation log"))
                .ok(),
        };
        let mut sup = Supervisor {
            journal,
            model,
            learner,
            drift: None,
            health: LimbHealth::new(cfg.limbs.len()),
            mode: Mode::Stopped,
            next_generation: 1,
            plan: None,
            gait: None,
            running: None,
            last_state: 0,
            dirty: false,
            last_save_ns: 0,
            save_interval_ns: 10_000_000_000,
            status: Status {
                last_error: start_warning,
                ..Status::new(Mode::Stopped)
            },
            implausible_warned: crate::rt::RateLimiter::new(5_000_000_000),
            passed_warned: crate::rt::RateLimiter::new(5_000_000_000),
            stopped_why: None,
            nav: Navigator::default(),
            held: false,
            trying_task: false,
            poses_live: false,
            transition_fresh: false,
            decide_round: 0,
            deciding_lap: None,
            state_dir,
            cfg,
        };
        // Right from the start (every observation updates it), not (0, 0) until the first.
        let k = u64::from(sup.cfg.learning.explore_repetitions);
        sup.status.coverage = sup.learner.coverage(&sup.graph(), k);
        Ok(sup)
    }

    pub fn learner(&self) -> &Learner {
        &self.learner
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn status(&self) -> &Status {
        &self.status
    }

    /// The graph of allowed transitions: complete, minus the states where a faulty limb differs
    /// from relaxed.
    pub fn graph(&self) -> Graph {
        let mut g = Graph::complete(self.model);
        let m = self.model.limbs();
        for k in 1..=m {
            if self.stuck() & limb_bit(m, k) != 0
                && let Ok(s) = self.model.stuck_limb(k, 0)
            {
                g.apply_stuck_limb(s);
            }
        }
        g
    }

    /// Chooses the first gait: the task's if every arc has an estimate, else exploration, which
    /// begins once the camera is live (the robot stands relaxed until then, and the status
    /// says `waiting_for_poses`).
    pub fn start(&mut self, offer: &mut Offer<GaitProgram>) {
        if self.learner.complete_on(&self.graph()) {
            self.replan(offer, "start: rewards known");
        } else {
            self.explore(offer, "start: no rewards yet");
        }
    }

    /// The loop's latest accepted pose, whether it is fresh now, and the limbs' feedback, read
    /// by the supervisor's thread from the loop's shared cells before each poll (a standing
    /// robot sends no observations, so this is how it learns the camera is live).
    pub fn sense(
        &mut self,
        now_ns: u64,
        pose: Option<PoseSample>,
        fresh: bool,
        activated: u32,
        known: u32,
    ) {
        self.poses_live = fresh;
        self.status.vision_fresh = fresh;
        self.nav_sense(now_ns, pose, activated, known);
    }

    /// Handles every pending loop event; frees retired gaits; saves rewards when due.
    pub fn poll<const N: usize>(
        &mut self,
        now_ns: u64,
        events: &mut Consumer<LoopEvent, N>,
        offer: &mut Offer<GaitProgram>,
    ) {
        offer.collect();
        while let Some(e) = events.pop() {
            self.handle(e, offer);
        }
        self.status.dropped_events = events.dropped();
        // Only while exploring is due and may run: not after the operator's stop, not while
        // every limb is faulted (the status says Stopped; a recovered limb explores then).
        if self.status.waiting_for_poses
            && self.poses_live
            && self.mode == Mode::Exploring
            && self.status.mode == Mode::Exploring
            && !self.held
        {
            self.explore(offer, "poses are live");
        }
        // Flapping limbs whose hold-off is over return.
        let due = self.health.due(now_ns);
        if due != 0 {
            self.hardware_back(due, "held-off limb returns", offer);
        }
        self.nav_tick(now_ns, offer);
        if self.dirty && now_ns.saturating_sub(self.last_save_ns) >= self.save_interval_ns {
            self.save(now_ns);
        }
    }

    /// Writes the learned rewards now.
    pub fn save(&mut self, now_ns: u64) {
        match self.learner.save(&self.state_dir) {
            Ok(_) => {
                self.dirty = false;
                self.last_save_ns = now_ns;
            }
            Err(e) => {
                warn!(error = %e, "cannot save learned rewards");
                self.status.last_error = Some(e.to_string());
            }
        }
    }

    /// The operator says limb `k` (1-based) works again: re-plan on the full graph.
    pub fn clear_fault(&mut self, k: usize, offer: &mut Offer<GaitProgram>) {
        let m = self.model.limbs();
        if (1..=m).contains(&k) {
            self.health.clear(k); // the operator's word ends a flapping limb's hold-off
            self.update_faulty();
            self.replan_or_explore(offer, "fault cleared");
        }
    }

    /// The operator marks limb `k` faulty: stuck relaxed, re-plan without it.
    pub fn set_fault(&mut self, k: usize, offer: &mut Offer<GaitProgram>) {
        let m = self.model.limbs();
        if (1..=m).contains(&k) {
            self.health.set(k);
            self.update_faulty();
            self.replan_or_explore(offer, "fault set by the operator");
        }
    }

    /// Changes the task (from the control socket): validated, planned, and swapped in the same
    /// way as any re-plan. While exploring, the new task is used when exploration completes.
    pub fn set_task(
        &mut self,
        task: planner::Task,
        offer: &mut Offer<GaitProgram>,
    ) -> Result<(), TaskChangeError> {
        task.validate().map_err(TaskChangeError::Invalid)?;
        let old = std::mem::replace(&mut self.cfg.task, task);
        if self.mode == Mode::Exploring {
            return Ok(());
        }
        self.held = false;
        if self.mode == Mode::Navigating {
            self.nav_cancel("a task replaced the goal");
        }
        self.trying_task = true;
        self.replan(offer, "task changed");
        self.trying_task = false;
        if self.mode == Mode::Stopped {
            // Keep walking the old task rather than standing still on a bad request.
            let why = self.status.last_error.clone().unwrap_or_default();
            self.cfg.task = old;
            self.replan(offer, "task change failed; back to the previous task");
            return Err(TaskChangeError::NotPlanned(why));
        }
        Ok(())
    }

    /// The loop's configured tick rate.
    pub fn rate_hz(&self) -> u32 {
        self.cfg.rt.rate_hz
    }

    /// The config the supervisor runs (for the process and the status).
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    pub fn task(&self) -> &planner::Task {
        &self.cfg.task
    }

    /// The learned rewards as CSV (`from,to,dx,dy,dtheta,count,var_dx,var_dy,var_dtheta`, the
    /// planner's format, readable by `softgait plan --rewards`), or why the codec refuses them.
    pub fn rewards_csv(&self) -> Result<String, planner::rewards::csv::CsvError> {
        self.learner.rewards().to_csv_with_stats()
    }

    /// The current gait as a text strip of states (like the paper's figures).
    pub fn gait_strip(&self) -> Option<String> {
        self.gait
            .as_ref()
            .map(|(g, _)| planner::render::strip_text(&self.model, g))
    }

    /// The graph with the current gait highlighted, as SVG.
    pub fn graph_svg(&self) -> Option<String> {
        let (gait, graph) = self.gait.as_ref()?;
        let rewards = self.learner.rewards();
        let m = self.model.limbs();
        let stuck = (1..=m)
            .find(|&k| self.stuck() & limb_bit(m, k) != 0)
            .and_then(|k| self.model.stuck_limb(k, 0).ok());
        let title = format!("softgait: {} ({:?})", self.cfg.task.objective, self.mode);
        Some(planner::render::svg(
            graph,
            Some(&rewards),
            gait,
            stuck,
            &title,
        ))
    }

    /// Faulty limbs, state layout.
    fn stuck(&self) -> u32 {
        self.health.stuck_mask()
    }

    fn update_faulty(&mut self) {
        self.status.faulty_limbs = self.health.stuck_limbs();
    }

    /// Learns one observation (a commanded transition, or a real arc of `part_of`, one that
    /// passed through a third state): the learner, the observation log, the status's counts and
    /// warnings.
    fn learn(&mut self, o: &Observation, part_of: Option<&Observation>) -> Update {
        let update = self.learner.observe(o);
        if let Some(log) = self.journal.as_mut()
            && let Err(e) = log.record_part(o, &update, part_of)
        {
            warn!(error = %e, "observation log stopped");
            self.status.last_error = Some(e.to_string());
            self.journal = None;
        }
        match update {
            Update::Accepted { .. } | Update::Restarted { .. } => {
                self.status.accepted += 1;
                self.dirty = true;
            }
            Update::Rejected { .. } => self.status.rejected += 1,
            Update::Implausible { sample, component } => {
                self.status.implausible += 1;
                let m = self.model.limbs();
                if self.implausible_warned.allow(o.ended_ns).is_some() {
                    warn!(
                        from = %crate::config::state_string(u32::from(o.from), m),
                        to = %crate::config::state_string(u32::from(o.to), m),
                        sample = ?sample,
                        limit = self.learner.max_step()[component],
                        "a transition's sample is more than one transition can do: not \
                         learned (a second pose publisher, or a pose from elsewhere)"
                    );
                }
            }
            Update::PassedThrough { .. } => {
                self.status.passed_through += 1;
                let m = self.model.limbs();
                if self.passed_warned.allow(o.ended_ns).is_some() {
                    warn!(
                        from = %crate::config::state_string(u32::from(o.from), m),
                        to = %crate::config::state_string(u32::from(o.to), m),
                        via = %crate::config::state_string(u32::from(o.passage.via), m),
                        spread_ms = o.switch_spread_ns() as f64 / 1e6,
                        "a transition's limbs switched further apart than \
                         learning.max_switch_spread_ms: the robot passed through another \
                         state, its sample is two arcs' sum and is not learned as the commanded \
                         arc (its two real arcs are, from the pose held between, if one was)"
                    );
                }
            }
            // A part is skipped when its arc is not allowed, not for want of a pose.
            Update::Skipped if part_of.is_none() => self.status.without_pose += 1,
            Update::Skipped => {}
        }
        if part_of.is_some() {
            self.status.separated += 1;
        }
        update
    }

    fn handle(&mut self, e: LoopEvent, offer: &mut Offer<GaitProgram>) {
        match e {
            LoopEvent::Transition(o) => {
                self.last_state = o.to;
                self.status.observations += 1;
                let fresh = o.start.is_some() && o.end.is_some();
                if fresh != self.transition_fresh {
                    if fresh {
                        info!("poses are back: learning resumes");
                    } else {
                        warn!("no fresh pose: walking open-loop, learning paused");
                    }
                    self.transition_fresh = fresh;
                }
                let update = self.learn(&o, None);
                // A transition through a third state: its two real arcs, each from its own
                // poses (the one held in between), where they can be separated.
                if let Some(parts) = self.learner.parts(&o) {
                    for part in &parts {
                        self.learn(part, Some(&o));
                    }
                }
                let graph = self.graph();
                let k = u64::from(self.cfg.learning.explore_repetitions);
                self.status.coverage = self.learner.coverage(&graph, k);
                match self.mode {
                    Mode::Exploring => {
                        let (done, all) = self.status.coverage;
                        let lap_ended = o.period_end
                            && self.plan.as_ref().is_some_and(|p| {
                                p.generation == o.generation && p.kind == PlanKind::Explore
                            });
                        if let Some(lap) = self.deciding_lap.as_mut() {
                            // A deciding lap is walked whole, then the task planned again.
                            if lap.walked(&o) {
                                self.save(o.ended_ns);
                                self.plan_task(offer, "deciding lap walked", true);
                            }
                        } else if done == all {
                            self.save(o.ended_ns);
                            self.plan_task(offer, "exploration complete", true);
                        } else if lap_ended {
                            // A lap ended with arcs still short (poses lost): walk to those
                            // only, not a whole lap again. From where the robot is heading
                            // now (the lap's second state), so that it enters without transit.
                            let next = self
                                .gait
                                .as_ref()
                                .and_then(|(g, _)| g.walk().get(1))
                                .map_or(o.to, |s| s.index() as u16);
                            self.explore_from(offer, "lap ended with arcs missing", next);
                        }
                    }
                    Mode::Walking => {
                        let Some(running) = self.running else { return };
                        if let Some(test) = self.drift.as_mut()
                            && test.generation() == running
                            && let Some(report) = test.observe(&o, &update)
                        {
                            self.status.last_period = Some(PeriodSummary::from(&report));
                            if let Some(d) = report.drift {
                                self.status.drifts += 1;
                                warn!(
                                    evidence = %d,
                                    cause = "drift",
                                    mode = self.mode.name(),
                                    gait = %self.gait_text(),
                                    "drift: the surface changed; re-exploring"
                                );
                                // The old surface's rewards are kept, not lost: saved aside.
                                if let Err(e) =
                                    self.learner.save_as(&self.state_dir, BEFORE_DRIFT_FILE)
                                {
                                    warn!(error = %e, "cannot keep the pre-drift rewards");
                                }
                                self.learner.forget();
                                self.dirty = true;
                                self.explore(offer, "drift");
                            }
                        }
                    }
                    Mode::Navigating => self.nav_transition(&o, offer),
                    Mode::Stopped => {}
                }
            }
            LoopEvent::Fault(f) => self.on_fault(f, offer),
            LoopEvent::Adopted {
                generation,
                state,
                t_ns,
                ..
            } => {
                self.status.adopted_ns = Some(t_ns);
                self.running = Some(generation);
                self.status.running_generation = Some(generation);
                self.last_state = state;
                // A task gait is tested from the estimates it starts with.
                self.drift = match (&self.plan, &self.gait) {
                    (Some(p), Some((gait, _)))
                        if p.generation == generation && p.kind == PlanKind::Task =>
                    {
                        Some(GaitDriftTest::new(
                            &self.cfg.drift,
                            generation,
                            gait.clone(),
                            &self.learner,
                        ))
                    }
                    _ => None,
                };
                self.nav_adopted(generation);
                info!(generation, "the loop adopted a new gait");
            }
            LoopEvent::HardwareRecovered { limbs, t_ns } => {
                let Recovered { back, held } = self.health.recovered(limbs, t_ns);
                for HeldOff {
                    limb: k,
                    faults,
                    hold_ns: hold,
                } in held
                {
                    let name = self.cfg.limbs.get(k - 1).map_or("?", |l| l.name.as_str());
                    warn!(
                        limb = k,
                        name,
                        faults,
                        hold_s = hold as f64 / 1e9,
                        "a flapping limb recovered: kept out of the gait for a while \
                         (faults this close together: overheating at sma.hold_duty? a loose \
                         connector?)"
                    );
                }
                if back != 0 {
                    self.hardware_back(back, "hardware recovered", offer);
                }
            }
            LoopEvent::Refused {
                generation, state, ..
            } if self.mode == Mode::Navigating => {
                self.last_state = state;
                self.nav_refused(generation, offer);
            }
            LoopEvent::Refused {
                generation, state, ..
            } => {
                warn!(
                    generation,
                    state = %crate::config::state_string(u32::from(state), self.model.limbs()),
                    "the loop could not enter the new gait; re-planning from its state"
                );
                self.last_state = state;
                self.replan(offer, "refused");
            }
        }
    }

    /// Limbs whose hardware recovered return to the graph: re-explore or re-plan.
    fn hardware_back(&mut self, back: u32, why: &str, offer: &mut Offer<GaitProgram>) {
        let back = self.health.returned(back);
        if back == 0 {
            return;
        }
        info!(
            limbs = back,
            why, "the hardware recovered: re-planning on the full graph"
        );
        if self.status.last_error.as_deref() == Some(ALL_FAULTED) {
            self.status.last_error = None;
        }
        self.update_faulty();
        self.replan_or_explore(offer, why);
    }

    fn on_fault(&mut self, f: FaultEvent, offer: &mut Offer<GaitProgram>) {
        let m = self.model.limbs();
        if f.kind == FaultKind::Hardware && f.limbs & !self.stuck() == 0 {
            // Limbs already out of the gait, reported again (a program that did not list them
            // as stuck): nothing new to plan around. Re-planning here would offer another
            // program, which could report them again: a storm at the poll rate.
            tracing::debug!(limbs = f.limbs, "hardware fault of limbs already faulty");
            return;
        }
        let limbs: Vec<usize> = (1..=m).filter(|&k| f.limbs & limb_bit(m, k) != 0).collect();
        let what = match f.kind {
            FaultKind::TransitionTimeout { from, to } => format!(
                "transition {}->{} timed out",
                crate::config::state_string(u32::from(from), m),
                crate::config::state_string(u32::from(to), m)
            ),
            FaultKind::OnTimeLimit => "on-time limit exceeded".to_string(),
            FaultKind::Hardware => {
                let why: Vec<String> = limbs
                    .iter()
                    .map(|&k| {
                        let name = self.cfg.limbs.get(k - 1).map_or("?", |l| l.name.as_str());
                        let bits = f.causes.get(k - 1).copied().unwrap_or(0);
                        format!(
                            "limb {k} ({name}): {}",
                            softgait_rt::hardware::cause::describe(bits)
                        )
                    })
                    .collect();
                format!("hardware fault: {}", why.join("; "))
            }
        };
        let text = match f.kind {
            FaultKind::Hardware => what,
            _ => format!("{what}: limbs {limbs:?}"),
        };
        // The journal's LIMB and CAUSE: `journalctl LIMB=2`, `journalctl -p warning`.
        let limb = limbs
            .iter()
            .map(|k| k.to_string())
            .collect::<Vec<_>>()
            .join(",");
        warn!(
            fault = %text,
            limb = %limb,
            cause = %fault_cause(&f, &limbs),
            "limb fault: re-planning without those limbs"
        );
        self.status.faults += 1;
        self.status.last_fault = Some(text);
        self.status.last_fault_ns = Some(f.t_ns);
        self.health
            .fault(f.limbs, f.kind == FaultKind::Hardware, f.t_ns);
        self.update_faulty();
        // The loop cools everything and waits; it enters the new gait from the relaxed state.
        self.last_state = 0;
        let all = (1u32 << m) - 1;
        if self.stuck() & all == all {
            // Nothing can move (every board unreachable, as on a CAN bus-off): no plan; the
            // mode to return to is kept for when a limb recovers.
            self.status.mode = Mode::Stopped;
            self.status.last_error = Some(ALL_FAULTED.into());
            self.end_deciding();
            warn!(mode = Mode::Stopped.name(), "{ALL_FAULTED}");
            return;
        }
        match self.mode {
            Mode::Exploring => self.explore(offer, "fault while exploring"),
            _ => self.replan(offer, "limb fault"),
        }
    }

    /// After the graph changed (a limb lost or back): while exploring, the arcs still short
    /// of samples are explored (no task plan on a half-learned table); else the task re-planned.
    fn replan_or_explore(&mut self, offer: &mut Offer<GaitProgram>, why: &str) {
        if self.mode == Mode::Exploring {
            self.explore(offer, why);
        } else {
            self.replan(offer, why);
        }
    }

    fn explore(&mut self, offer: &mut Offer<GaitProgram>, why: &str) {
        self.explore_from(offer, why, self.last_state);
    }

    /// Explores the arcs still short of their k samples (all of them from scratch) by the
    /// shortest closed walk through `from`.
    fn explore_from(&mut self, offer: &mut Offer<GaitProgram>, why: &str, from: u16) {
        let graph = self.graph();
        if graph.transition_count() == 0 {
            // Every limb faulted (by the operator, or the boards): nothing to walk or learn.
            // Exploring stays the mode to return to when a limb recovers; no task plan on a
            // table that was never learned.
            self.mode = Mode::Exploring;
            self.status.mode = Mode::Stopped;
            self.end_deciding();
            self.status.last_error = Some(ALL_FAULTED.into());
            warn!(mode = Mode::Stopped.name(), why, "{ALL_FAULTED}");
            return;
        }
        if self.status.last_error.as_deref() == Some(ALL_FAULTED) {
            self.status.last_error = None;
        }
        if !self.poses_live && self.gait.is_none() {
            // Not begun yet and the camera is not live: every transition would wait out
            // stale_ms and teach nothing. Stand (nothing was offered) until a pose is fresh.
            self.mode = Mode::Exploring;
            self.status.mode = Mode::Exploring;
            if !self.status.waiting_for_poses {
                self.status.waiting_for_poses = true;
                info!(
                    why,
                    "exploring waits for the first fresh pose: the robot stands"
                );
            }
            return;
        }
        self.status.waiting_for_poses = false;
        let missing = self
            .learner
            .missing(&graph, self.cfg.learning.explore_repetitions);
        if missing.is_empty() {
            // E.g. a limb failed while exploring and every arc left is learned already.
            return self.replan(offer, why);
        }
        // A new exploration: its end may be decided again.
        self.decide_round = 0;
        self.end_deciding();
        let start = self
            .model
            .state(from as usize)
            .ok()
            .filter(|s| graph.contains_state(*s))
            .map(|s| s.index());
        match covering_gait(&graph, &missing, start) {
            Ok(gait) => {
                self.mode = Mode::Exploring;
                self.offer_gait(offer, GaitKind::Explore, &gait, &graph, [0.0; 3], true, 0.0);
                info!(
                    why,
                    arcs = graph.transition_count(),
                    missing = missing.len(),
                    walk = gait.len(),
                    mode = self.mode.name(),
                    gait = %self.gait_text(),
                    "exploring"
                );
            }
            Err(e) => self.stop(offer, format!("cannot explore: {e}")),
        }
    }

    /// Plans the task on the current graph with the current estimates and offers the gait.
    fn replan(&mut self, offer: &mut Offer<GaitProgram>, why: &str) {
        self.plan_task(offer, why, false);
    }

    /// [`Self::replan`]; `may_decide`: planned as exploring ends (from scratch, after a drift,
    /// or after a deciding lap), so the plan may be decided first ([`deciding`]). A re-plan after
    /// a fault or a task change walks at once.
    fn plan_task(&mut self, offer: &mut Offer<GaitProgram>, why: &str, may_decide: bool) {
        if self.mode == Mode::Navigating {
            return self.nav_stop_and_replan(offer, why);
        }
        if self.held {
            return;
        }
        let may_decide = may_decide && self.mode == Mode::Exploring;
        let graph = self.graph();
        let rewards = self.learner.rewards();
        let req = match self.request(&graph) {
            Ok(r) => r,
            Err(e) => return self.stop(offer, format!("the task: {e}")),
        };
        let t0 = std::time::Instant::now();
        // The solver is a dependency: should it ever panic, this becomes a failed plan (the
        // robot stops cool, the status says why) instead of a dead supervisor thread.
        let risk = Risk {
            z: self.cfg.learning.risk_z,
            kappa: self.cfg.learning.risk_kappa,
        };
        let learner = &self.learner;
        let variance = |t: Transition| learner.mean_variance_of(t);
        let planned = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            if risk == Risk::NONE {
                plan(&graph, &rewards, &req)
                    .map(|p| (p, None, Reward::ZERO))
                    .map_err(|e| e.to_string())
            } else {
                // Bounds that hold in truth with probability Phi(z), not only on the means.
                plan_with_risk(&graph, &rewards, &variance, &req, risk)
                    .map(|r| (r.plan, Some(r.sigma), r.margins))
                    .map_err(|e| e.to_string())
            }
        }));
        let planned = match planned {
            Ok(r) => r,
            Err(panic) => {
                return self.stop(
                    offer,
                    format!(
                        "planning failed: the planner panicked: {}",
                        panic_message(panic.as_ref())
                    ),
                );
            }
        };
        match planned {
            Ok((p, risk_sigma, _)) if p.gait.is_empty() => {
                self.stop(
                    offer,
                    match risk_sigma {
                        None => "the best gait for the task is standing still".into(),
                        Some(_) => format!(
                            "no moving gait keeps the task's bounds with probability Phi({}) given \
                         the learned rewards' uncertainty (learning.risk_z): learn more samples \
                         per arc (learning.explore_repetitions) or lower risk_z",
                            risk.z
                        ),
                    },
                );
            }
            Ok((p, risk_sigma, margins)) => {
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                if may_decide {
                    // Like for like: the challenger keeps the bounds the plan kept (tightened
                    // by its risk margins), in what is left of the task's time limit.
                    let mut dreq = req.clone();
                    dreq.bounds =
                        planner::optimize::risk::tightened(&req, margins).unwrap_or(req.bounds);
                    dreq.time_limit_s = (req.time_limit_s - ms / 1e3).max(0.0);
                    if self.decide(offer, &graph, &rewards, &dreq, &p) {
                        return;
                    }
                }
                let planned = [p.objective.dx, p.objective.dy, p.objective.dtheta];
                self.mode = Mode::Walking;
                self.offer_gait(
                    offer,
                    GaitKind::Task,
                    &p.gait,
                    &graph,
                    planned,
                    p.optimal,
                    ms,
                );
                if self.mode == Mode::Walking {
                    self.status.replans += 1;
                    info!(
                        why,
                        solve_ms = ms,
                        objective = ?planned,
                        risk_sigma = ?risk_sigma.map(|s| [s.dx, s.dy, s.dtheta]),
                        mode = self.mode.name(),
                        gait = %self.gait_text(),
                        "re-planned"
                    );
                }
            }
            Err(e) => self.stop(offer, format!("planning failed: {e}")),
        }
    }

    fn times(&self) -> TransitionTimes {
        let tr = &self.cfg.transition;
        let mut times = match tr.timing {
            Timing::Learned => self.learner.times(tr.default_s),
            Timing::Fixed => TransitionTimes::uniform(self.model, tr.default_s),
        };
        for a in &tr.arcs {
            if let (Ok(f), Ok(t)) = (
                self.model.parse_state(&a.from),
                self.model.parse_state(&a.to),
            ) {
                times.set(Transition::new(f, t), a.time_s);
            }
        }
        times
    }

    #[allow(clippy::too_many_arguments)]
    fn offer_gait(
        &mut self,
        offer: &mut Offer<GaitProgram>,
        kind: GaitKind,
        gait: &Gait,
        graph: &Graph,
        planned: [f64; 3],
        optimal: bool,
        solve_ms: f64,
    ) {
        let generation = self.next_generation;
        self.next_generation += 1;
        let sigma = self
            .learner
            .predict_period(gait)
            .map_or([0.0; 3], |p| p.sigma);
        match GaitProgram::new(generation, kind, gait, graph, self.stuck(), planned) {
            Ok(program) => {
                offer.offer(Box::new(program));
                if kind != GaitKind::Explore {
                    // A task gait: nothing is being decided any more.
                    self.end_deciding();
                }
                self.gait = Some((gait.clone(), graph.clone()));
                let m = self.model.limbs();
                let summary = PlanSummary {
                    generation,
                    kind: match kind {
                        GaitKind::Explore => PlanKind::Explore,
                        GaitKind::Task => PlanKind::Task,
                        GaitKind::Route => PlanKind::Route,
                    },
                    walk: gait
                        .walk()
                        .iter()
                        .map(|s| self.model.format_state(*s))
                        .collect(),
                    planned,
                    sigma,
                    optimal,
                    solve_ms,
                    stuck_limbs: (1..=m)
                        .filter(|&k| self.stuck() & limb_bit(m, k) != 0)
                        .collect(),
                };
                self.plan = Some(summary.clone());
                self.status.plan = Some(summary);
                self.status.mode = self.mode;
                // Why the robot stood is over once a gait runs again (a limb that came back
                // after another: the first return planned standing still, the second a gait).
                if self.status.last_error.is_some() && self.status.last_error == self.stopped_why {
                    self.status.last_error = None;
                }
                self.stopped_why = None;
            }
            Err(e) => self.stop(offer, format!("the gait cannot be run: {e}")),
        }
    }

    /// The latest gait for the log's GAIT field: its generation and walk (`#3 000 011 000`).
    fn gait_text(&self) -> String {
        match &self.plan {
            Some(p) => format!("#{} {}", p.generation, p.walk.join(" ")),
            None => "none".into(),
        }
    }

    /// No gait to run: the loop gets the stop program (every limb relaxed at the next
    /// boundary), so a robot the status calls stopped does not walk its last gait on.
    fn stop(&mut self, offer: &mut Offer<GaitProgram>, why: String) {
        warn!(reason = %why, mode = Mode::Stopped.name(), "no gait to run");
        if !self.trying_task {
            self.offer_stop_program(offer);
        }
        self.status.waiting_for_poses = false;
        self.end_deciding();
        self.mode = Mode::Stopped;
        self.status.mode = Mode::Stopped;
        self.stopped_why = Some(why.clone());
        self.status.last_error = Some(why);
    }
}

/// A fault's cause for the log's CAUSE field: the kind, and for a hardware fault what each
/// limb's board reported.
fn fault_cause(f: &FaultEvent, limbs: &[usize]) -> String {
    match f.kind {
        FaultKind::TransitionTimeout { .. } => "transition timeout".into(),
        FaultKind::OnTimeLimit => "on-time limit".into(),
        FaultKind::Hardware => {
            let why: Vec<String> = limbs
                .iter()
                .map(|&k| {
                    softgait_rt::hardware::cause::describe(
                        f.causes.get(k - 1).copied().unwrap_or(0),
                    )
                })
                .collect();
            format!("hardware: {}", why.join("; "))
        }
    }
}

/// The text of a panic's payload (a `&str` or a `String`; anything else is unnamed).
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "(no message)".to_string()
    }
}

/// Moves an unusable state file aside as `NAME.rejected-K.csv` (K the first free number), so
/// nothing the robot learned is ever deleted; returns the new path.
fn keep_aside(path: &std::path::Path) -> Result<PathBuf, self::learning::LearnError> {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "state".into());
    let dir = path.parent().unwrap_or(std::path::Path::new("."));
    for k in 1..10_000u32 {
        let to = dir.join(format!("{stem}.rejected-{k}.csv"));
        if to.exists() {
            continue;
        }
        return std::fs::rename(path, &to).map(|()| to).map_err(|source| {
            self::learning::LearnError::File {
                path: path.display().to_string(),
                source,
            }
        });
    }
    Err(self::learning::LearnError::TooManyRejected {
        path: path.display().to_string(),
    })
}
