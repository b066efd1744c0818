//! The gait state machine that the real-time loop steps once per tick.
//!
//! Split as in ros2_control: a [`Hardware`] interface (read feedback, write commands; the CAN
//! boards in the daemon, a simulation in tests), the controller ([`Executor`], pure logic over a
//! clock value it is given), and the loop that calls `read -> step -> write` ([`tick`]). Nothing
//! here reads a clock, allocates, locks or blocks after construction, so it can be tested with a
//! simulated clock and run on the real-time thread.
//!
//! A gait is run as a [`GaitProgram`]: the closed walk of the planner's gait plus, for every
//! state, the shortest allowed transit path onto the walk, precomputed off the real-time thread.
//! Per transition, each limb whose target behaviour is activated is heated (activate duty) until
//! its feedback says activated, then held (hold duty); every other limb is cooled (duty 0). The
//! transition is done when the feedback matches the target state; then the body settles, and
//! the freshest valid pose captured after settling ends the transition's observation (and
//! starts the next one's).

use crate::MAX_LIMBS;
use crate::events::{EventSink, FaultEvent, FaultKind, LoopEvent, Observation, Passage};
use crate::hardware::{Commands, Drive, Feedback, Hardware, LimbCommand, Pose, limb_bit};
use crate::program::GaitProgram;
use crate::slot::Take;

/// Everything the executor needs to know, in nanoseconds (the daemon fills it from its config).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExecParams {
    pub limbs: usize,
    pub activate_duty: u8,
    pub hold_duty: u8,
    /// A transition whose feedback does not match its target after this long is a fault.
    pub timeout_ns: u64,
    /// Wait after the feedback matches before the end pose may be captured.
    pub settle_ns: u64,
    /// A pose older than this is stale; also how long to wait for a pose after settling.
    pub stale_ns: u64,
    /// Longest a limb may be heated at the activate duty continuously (holding is not limited).
    pub max_heat_ns: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// No gait yet: everything cool.
    Idle,
    Moving {
        from: u16,
        to: u16,
        started_ns: u64,
    },
    Settling {
        from: u16,
        to: u16,
        started_ns: u64,
        matched_ns: u64,
    },
    /// After a fault: everything cool until a new gait arrives.
    Faulted,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Cursor {
    /// At walk[pos].
    Walk { pos: usize },
    /// Next target is transit_from(origin)[i].
    Transit { origin: u16, i: usize },
}

/// Counters for status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ExecStats {
    pub transitions: u64,
    pub periods: u64,
    pub faults: u64,
    pub adopted: u64,
    pub refused: u64,
    pub observations_without_pose: u64,
}

/// The gait state machine. Construct it (and everything it holds) before the loop starts.
pub struct Executor {
    p: ExecParams,
    all_limbs: u32,
    gait: Option<Box<GaitProgram>>,
    /// A replaced gait the slot could not take back yet (kept, never freed here).
    limbo: Option<Box<GaitProgram>>,
    phase: Phase,
    cursor: Cursor,
    /// The last state reached (or the physical state at adoption).
    state: u16,
    start_pose: Option<Pose>,
    /// The feedback's path in the transition under way (see [`Passage`]).
    passage: Passage,
    /// The feedback state seen last in it, and since when.
    seen: (u16, u64),
    /// The last valid pose captured in that state, the settle time after it was entered.
    seen_pose: Option<Pose>,
    on_since: [u64; MAX_LIMBS],
    /// Hardware fault bits of the previous tick, to see them clear.
    last_hw_faults: u32,
    commands: Commands,
    pub stats: ExecStats,
}

impl Executor {
    pub fn new(mut p: ExecParams) -> Executor {
        // The config allows at most MAX_LIMBS; a larger count here would index past the arrays.
        p.limbs = p.limbs.min(MAX_LIMBS);
        let limbs = p.limbs;
        Executor {
            p,
            all_limbs: ((1u64 << limbs) - 1) as u32,
            gait: None,
            limbo: None,
            phase: Phase::Idle,
            cursor: Cursor::Walk { pos: 0 },
            state: 0,
            start_pose: None,
            passage: Passage::default(),
            seen: (0, 0),
            seen_pose: None,
            on_since: [0; MAX_LIMBS],
            last_hw_faults: 0,
            commands: Commands::all_cool(limbs),
            stats: ExecStats::default(),
        }
    }

    /// The generation of the running gait.
    pub fn generation(&self) -> Option<u64> {
        self.gait.as_ref().map(|g| g.generation)
    }

    /// The last state reached.
    pub fn state(&self) -> u16 {
        self.state
    }

    /// The transition under way, if any.
    pub fn current_transition(&self) -> Option<(u16, u16)> {
        match self.phase {
            Phase::Moving { from, to, .. } | Phase::Settling { from, to, .. } => Some((from, to)),
            _ => None,
        }
    }

    pub fn is_faulted(&self) -> bool {
        self.phase == Phase::Faulted
    }

    /// Stops everything: all channels to zero duty (the safe state) from now on.
    pub fn stop(&mut self) -> &Commands {
        self.phase = Phase::Idle;
        self.commands = Commands::all_cool(self.p.limbs);
        self.on_since = [0; MAX_LIMBS];
        &self.commands
    }

    /// One tick: returns the commands to send.
    pub fn step<S: EventSink>(
        &mut self,
        now_ns: u64,
        fb: Feedback,
        latest_pose: Option<&Pose>,
        slot: &mut Take<GaitProgram>,
        events: &mut S,
    ) -> &Commands {
        self.release_limbo(slot);
        let stuck = self.gait.as_ref().map_or(0, |g| g.stuck_mask);
        let reported = fb.faulted & self.all_limbs;
        // A limb the hardware faulted stays faulted while its board is quiet: it has recovered
        // when it is reported again, healthy.
        let still = reported | (self.last_hw_faults & fb.quiet);
        let recovered = self.last_hw_faults & !still;
        if recovered != 0 {
            events.emit(LoopEvent::HardwareRecovered {
                t_ns: now_ns,
                limbs: recovered,
            });
        }
        self.last_hw_faults = still;
        let hw_faults = reported & !stuck;
        if hw_faults != 0 && self.phase != Phase::Faulted {
            self.fault_with(now_ns, FaultKind::Hardware, hw_faults, fb.causes, events);
        }
        match self.phase {
            Phase::Idle | Phase::Faulted => {
                self.commands = Commands::all_cool(self.p.limbs);
                if slot.ready() {
                    // Enter from the physical state; unknown limbs count as relaxed.
                    self.state = (fb.activated & fb.known & self.all_limbs) as u16;
                    self.start_pose = self.fresh(now_ns, latest_pose);
                    if self.adopt(now_ns, slot, events) {
                        self.begin_next(now_ns);
                        if let Some(to) = self.target() {
                            self.drive_towards(to, fb);
                        }
                    }
                }
            }
            Phase::Moving {
                from,
                to,
                started_ns,
            } => {
                self.drive_towards(to, fb);
                let matched = fb.known & self.all_limbs == self.all_limbs
                    && fb.activated & self.all_limbs == u32::from(to);
                if fb.known & self.all_limbs == self.all_limbs {
                    let state = (fb.activated & self.all_limbs) as u16;
                    self.track_passage(now_ns, from, to, state, latest_pose);
                }
                if matched {
                    self.phase = Phase::Settling {
                        from,
                        to,
                        started_ns,
                        matched_ns: now_ns,
                    };
                } else if now_ns.saturating_sub(started_ns) > self.p.timeout_ns {
                    let wrong = ((fb.activated ^ u32::from(to)) | !fb.known) & self.all_limbs;
                    // As for the heat limit: a limb whose board is quiet could not report.
                    let link = wrong & fb.quiet;
                    if link != 0 {
                        self.fault_with(now_ns, FaultKind::Hardware, link, fb.causes, events);
                        self.last_hw_faults |= link;
                    }
                    if wrong & !link != 0 {
                        self.fault(
                            now_ns,
                            FaultKind::TransitionTimeout { from, to },
                            wrong & !link,
                            events,
                        );
                    }
                }
            }
            Phase::Settling {
                from,
                to,
                started_ns,
                matched_ns,
            } => {
                self.drive_towards(to, fb);
                let settled_at = matched_ns + self.p.settle_ns;
                if now_ns >= settled_at {
                    let end = latest_pose
                        .filter(|p| p.is_valid() && p.capture_ns >= settled_at)
                        .copied();
                    if end.is_some() || now_ns >= settled_at + self.p.stale_ns {
                        self.complete(now_ns, from, to, started_ns, matched_ns, end, events);
                        // A transition boundary: the place to adopt a new gait.
                        if slot.ready() {
                            self.adopt(now_ns, slot, events);
                        }
                        self.begin_next(now_ns);
                        self.drive_towards(self.target().unwrap_or(to), fb);
                    }
                }
            }
        }
        self.check_on_time(now_ns, fb, events);
        &self.commands
    }

    /// Newest valid pose that is not stale.
    fn fresh(&self, now_ns: u64, p: Option<&Pose>) -> Option<Pose> {
        p.filter(|p| p.is_valid() && now_ns.saturating_sub(p.capture_ns) <= self.p.stale_ns)
            .copied()
    }

    fn release_limbo(&mut self, slot: &mut Take<GaitProgram>) {
        if let Some(g) = self.limbo.take()
            && let Err(g) = slot.retire(g)
        {
            self.limbo = Some(g);
        }
    }

    /// Takes the offered gait and sets the cursor from the current state; false if refused.
    fn adopt<S: EventSink>(
        &mut self,
        now_ns: u64,
        slot: &mut Take<GaitProgram>,
        events: &mut S,
    ) -> bool {
        let Some(new) = slot.take() else {
            return false;
        };
        // Stuck limbs are cooled by the new gait whatever they do now, so the entry point is
        // looked up with them relaxed.
        let entry = self.state & !(new.stuck_mask as u16);
        let cursor = if new.open {
            // A route was planned from one state and pose: entered anywhere else it would walk
            // somewhere else. A stop (no state) is entered anywhere.
            (new.walk.first().is_none_or(|&s| s == entry)).then_some((Cursor::Walk { pos: 0 }, 0))
        } else if let Some(pos) = new.pos_on_walk(entry) {
            Some((Cursor::Walk { pos }, 0))
        } else {
            let path = new.transit_from(entry);
            (!path.is_empty()).then_some((
                Cursor::Transit {
                    origin: entry,
                    i: 0,
                },
                path.len() as u16,
            ))
        };
        let generation = new.generation;
        match cursor {
            Some((c, transit_len)) => {
                self.cursor = c;
                if let Some(old) = self.gait.replace(new) {
                    // take() succeeded, so the retired slot is free; else keep it for later.
                    if let Err(old) = slot.retire(old) {
                        self.limbo = Some(old);
                    }
                }
                self.stats.adopted += 1;
                events.emit(LoopEvent::Adopted {
                    generation,
                    t_ns: now_ns,
                    state: self.state,
                    transit_len,
                });
                true
            }
            None => {
                if let Err(new) = slot.retire(new) {
                    self.limbo = Some(new);
                }
                self.stats.refused += 1;
                events.emit(LoopEvent::Refused {
                    generation,
                    t_ns: now_ns,
                    state: self.state,
                });
                false
            }
        }
    }

    /// The next state the cursor leads to.
    fn target(&self) -> Option<u16> {
        let g = self.gait.as_ref()?;
        match self.cursor {
            Cursor::Walk { pos } => g.walk.get(pos + 1).copied(),
            Cursor::Transit { origin, i } => g.transit_from(origin).get(i).copied(),
        }
    }

    /// Follows the feedback's state through a transition: when it first leaves `from`, and the
    /// other state it dwells in longest (closed when the feedback moves on or reaches `to`), with
    /// the last pose captured there after settling.
    fn track_passage(
        &mut self,
        now_ns: u64,
        from: u16,
        to: u16,
        state: u16,
        latest_pose: Option<&Pose>,
    ) {
        let (last, since) = self.seen;
        if state == last {
            if last != from
                && last != to
                && let Some(p) = latest_pose.filter(|p| {
                    p.is_valid()
                        && p.capture_ns >= since.saturating_add(self.p.settle_ns)
                        && p.capture_ns <= now_ns
                })
            {
                self.seen_pose = Some(*p);
            }
            return;
        }
        if last != from && last != to {
            let dwell = now_ns.saturating_sub(since);
            if dwell > self.passage.via_ns {
                self.passage.via = last;
                self.passage.via_ns = dwell;
                self.passage.via_since_ns = since;
                self.passage.via_pose = self.seen_pose;
            }
        }
        if self.passage.switched_ns == 0 && state != from {
            self.passage.switched_ns = now_ns.max(1);
        }
        self.seen = (state, now_ns);
        self.seen_pose = None;
    }

    fn begin_next(&mut self, now_ns: u64) {
        self.passage = Passage::default();
        self.seen = (self.state, now_ns);
        self.seen_pose = None;
        match self.target() {
            Some(to) => {
                self.phase = Phase::Moving {
                    from: self.state,
                    to,
                    started_ns: now_ns,
                };
            }
            None => {
                self.phase = Phase::Idle;
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn complete<S: EventSink>(
        &mut self,
        now_ns: u64,
        from: u16,
        to: u16,
        started_ns: u64,
        matched_ns: u64,
        end: Option<Pose>,
        events: &mut S,
    ) {
        let Some(g) = self.gait.as_ref() else {
            return;
        };
        let (walk_pos, period_end, cursor) = match self.cursor {
            Cursor::Walk { pos } => {
                let last = g.walk.len().saturating_sub(2);
                // A route's walk does not wrap: past its end there is no target, and the loop
                // stands.
                let next = if pos >= last && !g.open { 0 } else { pos + 1 };
                (Some(pos as u16), pos >= last, Cursor::Walk { pos: next })
            }
            Cursor::Transit { origin, i } => {
                let path = g.transit_from(origin);
                let c = if i + 1 >= path.len() {
                    Cursor::Walk {
                        pos: g.pos_on_walk(to).unwrap_or(0),
                    }
                } else {
                    Cursor::Transit { origin, i: i + 1 }
                };
                (None, false, c)
            }
        };
        let obs = Observation {
            generation: g.generation,
            walk_pos,
            period_end,
            from,
            to,
            started_ns,
            matched_ns,
            ended_ns: now_ns,
            start: self.start_pose,
            end,
            passage: self.passage,
        };
        self.cursor = cursor;
        self.state = to;
        self.start_pose = end;
        self.stats.transitions += 1;
        if period_end {
            self.stats.periods += 1;
        }
        if obs.start.is_none() || obs.end.is_none() {
            self.stats.observations_without_pose += 1;
        }
        events.emit(LoopEvent::Transition(obs));
    }

    /// Heat limbs that must activate, hold those that are activated, cool the rest.
    fn drive_towards(&mut self, to: u16, fb: Feedback) {
        let m = self.p.limbs;
        let stuck = self.gait.as_ref().map_or(0, |g| g.stuck_mask);
        for k in 1..=m {
            let bit = limb_bit(m, k);
            let cmd = if u32::from(to) & bit == 0 || stuck & bit != 0 {
                LimbCommand {
                    drive: Drive::Cool,
                    duty: 0,
                }
            } else if fb.activated & fb.known & bit != 0 {
                LimbCommand {
                    drive: Drive::Hold,
                    duty: self.p.hold_duty,
                }
            } else {
                LimbCommand {
                    drive: Drive::Heat,
                    duty: self.p.activate_duty,
                }
            };
            self.commands.limbs[k - 1] = cmd;
        }
    }

    fn check_on_time<S: EventSink>(&mut self, now_ns: u64, fb: Feedback, events: &mut S) {
        let m = self.p.limbs;
        let mut over = 0u32;
        for k in 1..=m {
            if self.commands.limbs[k - 1].drive != Drive::Heat {
                self.on_since[k - 1] = 0;
            } else if self.on_since[k - 1] == 0 {
                self.on_since[k - 1] = now_ns.max(1);
            } else if now_ns.saturating_sub(self.on_since[k - 1]) > self.p.max_heat_ns {
                over |= limb_bit(m, k);
            }
        }
        if over != 0 {
            // A limb whose board went quiet while it heated never had the chance to report its
            // activation: the cause is the board (it returns when the board reports again).
            let link = over & fb.quiet & self.all_limbs;
            if link != 0 {
                self.fault_with(now_ns, FaultKind::Hardware, link, fb.causes, events);
                self.last_hw_faults |= link;
            }
            if over & !link != 0 {
                self.fault(now_ns, FaultKind::OnTimeLimit, over & !link, events);
            }
            self.on_since = [0; MAX_LIMBS];
        }
    }

    fn fault<S: EventSink>(&mut self, now_ns: u64, kind: FaultKind, limbs: u32, events: &mut S) {
        self.fault_with(now_ns, kind, limbs, [0; MAX_LIMBS], events);
    }

    fn fault_with<S: EventSink>(
        &mut self,
        now_ns: u64,
        kind: FaultKind,
        limbs: u32,
        causes: [u8; MAX_LIMBS],
        events: &mut S,
    ) {
        self.phase = Phase::Faulted;
        self.commands = Commands::all_cool(self.p.limbs);
        self.stats.faults += 1;
        events.emit(LoopEvent::Fault(FaultEvent {
            t_ns: now_ns,
            kind,
            limbs,
            causes,
        }));
    }
}

/// One loop tick: read the hardware, step the executor, write its commands.
#[inline]
pub fn tick<H: Hardware, S: EventSink>(
    ex: &mut Executor,
    hw: &mut H,
    now_ns: u64,
    latest_pose: Option<&Pose>,
    slot: &mut Take<GaitProgram>,
    events: &mut S,
) {
    let fb = hw.read(now_ns);
    let cmds = ex.step(now_ns, fb, latest_pose, slot, events);
    hw.write(now_ns, cmds);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::cause;
    use crate::program::GaitKind;
    use crate::ring::{Consumer, Producer, ring};
    use crate::sim::SimRobot;
    use crate::slot::{Offer, slot};
    use planner::gait::Gait;
    use planner::graph::Graph;
    use planner::model::Model;

    const MS: u64 = 1_000_000;

    fn params() -> ExecParams {
        ExecParams {
            limbs: 3,
            activate_duty: 100,
            hold_duty: 30,
            timeout_ns: 5_000 * MS,
            settle_ns: 100 * MS,
            stale_ns: 200 * MS,
            // Past the 5 s timeout, so that a limb that never activates is a timeout here.
            max_heat_ns: 6_000 * MS,
        }
    }

    fn graph() -> Graph {
        Graph::complete(Model::sma(3).unwrap())
    }

    fn program(generation: u64, walk: &[&str], graph: &Graph, stuck: u32) -> Box<GaitProgram> {
        let m = graph.model();
        let states = walk.iter().map(|s| m.parse_state(s).unwrap()).collect();
        let gait = Gait::from_walk(states, graph).unwrap();
        Box::new(
            GaitProgram::new(generation, GaitKind::Task, &gait, graph, stuck, [0.0; 3]).unwrap(),
        )
    }

    fn st(s: &str) -> u16 {
        u16::from_str_radix(s, 2).unwrap()
    }

    struct Bench {
        ex: Executor,
        robot: SimRobot,
        offer: Offer<GaitProgram>,
        take: Take<GaitProgram>,
        tx: Producer<LoopEvent, 256>,
        rx: Consumer<LoopEvent, 256>,
        now: u64,
    }

    impl Bench {
        fn new() -> Bench {
            // Arc 000->011 moves +1 x, everything else nothing (enough to see poses flow).
            let mut rewards = vec![[0.0; 3]; 64];
            rewards[st("011") as usize] = [1.0, 0.0, 0.0];
            let (offer, take) = slot();
            let (tx, rx) = ring();
            Bench {
                ex: Executor::new(params()),
                robot: SimRobot::new(3, rewards),
                offer,
                take,
                tx,
                rx,
                now: 0,
            }
        }

        /// Runs `ms` ticks of 1 ms, collecting the events.
        fn run(&mut self, ms: u64) -> Vec<LoopEvent> {
            let mut out = Vec::new();
            for _ in 0..ms {
                self.now += MS;
                let pose = self.robot.camera;
                tick(
                    &mut self.ex,
                    &mut self.robot,
                    self.now,
                    pose.as_ref(),
                    &mut self.take,
                    &mut self.tx,
                );
                while let Some(e) = self.rx.pop() {
                    out.push(e);
                }
                self.offer.collect();
            }
            out
        }
    }

    fn transitions(ev: &[LoopEvent]) -> Vec<Observation> {
        ev.iter()
            .filter_map(|e| match e {
                LoopEvent::Transition(o) => Some(*o),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_transition_whose_limbs_switch_apart_records_the_state_it_passed_through() {
        // The simulated limbs activate in 1 s and relax in 2 s: on 011 -> 101 limb 1 is activated
        // a second before limb 2 has relaxed, so the robot stands in 111 for that second. On
        // 000 -> 011 and 101 -> 000 the limbs switch together.
        let mut b = Bench::new();
        let g = graph();
        b.offer
            .offer(program(1, &["000", "011", "101", "000"], &g, 0));
        let obs = transitions(&b.run(2 * 5_500));
        assert!(obs.len() >= 5, "{} transitions", obs.len());
        for o in &obs {
            let spread_ms = o.switch_spread_ns() / MS;
            if (o.from, o.to) == (st("011"), st("101")) {
                assert_eq!(o.passage.via, st("111"), "{o:?}");
                assert!(o.passage.via_ns.abs_diff(1_000 * MS) <= 2 * MS, "{o:?}");
                assert!(spread_ms.abs_diff(1_000) <= 2, "{spread_ms} ms");
                assert!(
                    o.passage.switched_ns > o.started_ns && o.passage.switched_ns < o.matched_ns
                );
                // The pose the robot held in 111, captured after it settled there: the two real
                // arcs, 011 -> 111 and 111 -> 101, have their own poses.
                let p = &o.passage;
                assert_eq!(p.via_since_ns, p.switched_ns, "{o:?}");
                let pose = p.via_pose.expect("a pose held in the state passed through");
                assert!(
                    pose.capture_ns >= p.via_since_ns + params().settle_ns
                        && pose.capture_ns <= p.via_since_ns + p.via_ns,
                    "{pose:?} not captured while settled in 111: {p:?}"
                );
            } else {
                assert_eq!((o.passage.via_ns, spread_ms), (0, 0), "{o:?}");
                assert_eq!(o.passage.via_pose, None, "{o:?}");
            }
        }
    }

    #[test]
    fn walks_the_gait_over_and_over_with_heat_hold_cool() {
        let mut b = Bench::new();
        let g = graph();
        b.offer
            .offer(program(1, &["000", "011", "111", "000"], &g, 0));
        let ev = b.run(1);
        assert!(matches!(
            ev[0],
            LoopEvent::Adopted {
                generation: 1,
                state: 0,
                transit_len: 0,
                ..
            }
        ));
        // 000 -> 011: limb 1 cool, limbs 2 and 3 heat at the activate duty.
        let c = b.robot.last_commands;
        assert_eq!(c.limbs[0].drive, Drive::Cool);
        assert_eq!((c.limbs[1].drive, c.limbs[1].duty), (Drive::Heat, 100));
        assert_eq!((c.limbs[2].drive, c.limbs[2].duty), (Drive::Heat, 100));
        // Activation takes 1 s; then they hold, and 011 -> 111 heats limb 1 only.
        b.run(1_200);
        let c = b.robot.last_commands;
        assert_eq!((c.limbs[1].drive, c.limbs[1].duty), (Drive::Hold, 30));
        assert_eq!(c.limbs[0].drive, Drive::Heat);
        // Three periods: 000->011 (1 s), 011->111 (1 s), 111->000 (2 s cooling), plus settling.
        let ev = b.run(3 * 4_400);
        let obs = transitions(&ev);
        assert!(obs.len() >= 8, "{} transitions", obs.len());
        let arcs: Vec<(u16, u16)> = obs.iter().map(|o| (o.from, o.to)).collect();
        let walk = [(st("011"), st("111")), (st("111"), 0), (0, st("011"))];
        for (i, a) in arcs.iter().enumerate() {
            assert_eq!(*a, walk[i % 3], "transition {i}");
        }
        for o in &obs {
            assert_eq!(
                o.walk_pos,
                Some(((o.from != 0) as u16 + (o.from == st("111")) as u16) % 3)
            );
            assert_eq!(o.period_end, o.to == 0);
            // Feedback matched at the thermal delay; the end pose was captured after settling.
            let move_ms = (o.matched_ns - o.started_ns) / MS;
            let expect = if o.to == 0 { 2_000 } else { 1_000 };
            assert!(
                move_ms.abs_diff(expect) <= 2,
                "{move_ms} ms for {:?}",
                (o.from, o.to)
            );
            let end = o.end.expect("camera runs");
            assert!(end.capture_ns >= o.matched_ns + 100 * MS);
            assert!(o.ended_ns - o.matched_ns <= 100 * MS + 34 * MS);
        }
        // The pose moved +1 in x exactly on the 000 -> 011 arcs.
        for o in &obs {
            let dx = o.end.unwrap().x - o.start.unwrap().x;
            let want = if (o.from, o.to) == (0, st("011")) {
                1.0
            } else {
                0.0
            };
            assert!((dx - want).abs() < 1e-9, "{:?}: dx {dx}", (o.from, o.to));
        }
        assert_eq!(b.ex.stats.faults, 0);
    }

    #[test]
    fn a_limb_that_never_activates_is_a_transition_fault_and_everything_cools() {
        let mut b = Bench::new();
        b.robot.open_coil = limb_bit(3, 2);
        b.offer
            .offer(program(1, &["000", "011", "000"], &graph(), 0));
        let ev = b.run(5_100);
        let faults: Vec<FaultEvent> = ev
            .iter()
            .filter_map(|e| match e {
                LoopEvent::Fault(f) => Some(*f),
                _ => None,
            })
            .collect();
        assert_eq!(faults.len(), 1);
        assert_eq!(
            faults[0].kind,
            FaultKind::TransitionTimeout {
                from: 0,
                to: st("011")
            }
        );
        assert_eq!(faults[0].limbs, limb_bit(3, 2), "only limb 2 failed");
        assert!(b.ex.is_faulted());
        assert!(b.robot.last_commands.is_safe());
        // It stays safe until a new gait comes.
        b.run(1_000);
        assert!(b.robot.last_commands.is_safe());
    }

    fn route(generation: u64, walk: &[&str], graph: &Graph) -> Box<GaitProgram> {
        let m = graph.model();
        let states: Vec<_> = walk.iter().map(|s| m.parse_state(s).unwrap()).collect();
        Box::new(GaitProgram::route(generation, &states, graph, 0, [0.0; 3]).unwrap())
    }

    #[test]
    fn a_route_is_walked_once_then_the_robot_stands_cool() {
        let mut b = Bench::new();
        let g = graph();
        b.offer
            .offer(route(1, &["000", "011", "111", "001", "000"], &g));
        let ev = b.run(20_000);
        let walked: Vec<_> = transitions(&ev).iter().map(|o| (o.from, o.to)).collect();
        assert_eq!(
            walked,
            [
                (0, st("011")),
                (st("011"), st("111")),
                (st("111"), st("001")),
                (st("001"), 0)
            ]
        );
        let obs = transitions(&ev);
        assert!(obs[3].period_end && obs[..3].iter().all(|o| !o.period_end));
        assert_eq!(b.ex.current_transition(), None);
        assert!(b.ex.commands.is_safe(), "stands cool");
        assert_eq!(b.ex.stats.faults, 0);
    }

    #[test]
    fn a_route_is_entered_only_where_it_starts_and_a_stop_at_the_next_boundary() {
        let mut b = Bench::new();
        let g = graph();
        b.offer
            .offer(program(1, &["000", "011", "111", "000"], &g, 0));
        b.run(500); // mid-way through 000 -> 011
        // Planned from 111, but the loop reaches 011 first: refused, gait 1 walks on.
        b.offer.offer(route(2, &["111", "000"], &g));
        let ev = b.run(700);
        assert!(ev.iter().any(|e| matches!(
            e,
            LoopEvent::Refused { generation: 2, state, .. } if *state == st("011")
        )));
        assert_eq!(b.ex.generation(), Some(1));
        assert_eq!(b.ex.current_transition(), Some((st("011"), st("111"))));
        // A stop: adopted wherever the loop is at its next boundary (111), where it stands.
        b.offer.offer(Box::new(GaitProgram::stop(3, 3, 0).unwrap()));
        let ev = b.run(5_000);
        assert!(ev.iter().any(|e| matches!(
            e,
            LoopEvent::Adopted { generation: 3, state, .. } if *state == st("111")
        )));
        let after: Vec<_> = transitions(&ev)
            .into_iter()
            .filter(|o| o.generation == 3)
            .collect();
        assert!(after.is_empty(), "{after:?}");
        assert_eq!(b.ex.current_transition(), None);
        assert!(b.ex.commands.is_safe());
    }

    #[test]
    fn hot_swap_at_a_boundary_from_the_current_state_or_by_transit() {
        let mut b = Bench::new();
        let g = graph();
        b.offer
            .offer(program(1, &["000", "011", "111", "000"], &g, 0));
        b.run(500); // mid-way through 000 -> 011
        // Gait 2 contains 011: adopted at the end of 000 -> 011, entered at 011.
        b.offer
            .offer(program(2, &["001", "011", "101", "001"], &g, 0));
        let ev = b.run(700);
        let adopted: Vec<_> = ev
            .iter()
            .filter(|e| matches!(e, LoopEvent::Adopted { .. }))
            .collect();
        assert_eq!(adopted.len(), 1);
        assert!(matches!(
            adopted[0],
            LoopEvent::Adopted { generation: 2, state, transit_len: 0, .. } if *state == st("011")
        ));
        // The transition in flight was finished under gait 1, then gait 2 runs from 011.
        let obs = transitions(&ev);
        assert_eq!(
            (obs[0].generation, obs[0].from, obs[0].to),
            (1, 0, st("011"))
        );
        assert_eq!(b.ex.current_transition(), Some((st("011"), st("101"))));
        // Gait 3 avoids 101 and 011: it needs a transit onto its walk 110 -> 100 -> 110.
        b.offer.offer(program(3, &["110", "100", "110"], &g, 0));
        let ev = b.run(6_000);
        assert!(ev.iter().any(|e| matches!(
            e,
            LoopEvent::Adopted { generation: 3, state, transit_len: 1, .. } if *state == st("101")
        )));
        let obs: Vec<_> = transitions(&ev)
            .into_iter()
            .filter(|o| o.generation == 3)
            .collect();
        assert_eq!(obs[0].walk_pos, None, "the transit comes first");
        assert!(obs[0].to == st("110") || obs[0].to == st("100"));
        assert!(obs[1..].iter().all(|o| o.walk_pos.is_some()));
        assert_eq!(b.ex.stats.faults, 0);
    }

    #[test]
    fn a_hardware_fault_then_a_gait_without_that_limb() {
        let mut b = Bench::new();
        let g = graph();
        b.offer.offer(program(1, &["000", "111", "000"], &g, 0));
        b.run(500);
        b.robot.faulted = limb_bit(3, 1);
        let ev = b.run(1);
        assert!(matches!(
            ev[0],
            LoopEvent::Fault(FaultEvent {
                kind: FaultKind::Hardware,
                limbs: 4,
                causes: [cause::OPEN_CIRCUIT, 0, 0, ..],
                ..
            })
        ));
        assert!(b.robot.last_commands.is_safe());
        b.run(3_000); // everything relaxes
        // The re-plan keeps limb 1 relaxed (its states removed from the graph).
        let model = g.model();
        let stuck = model.stuck_limb(1, 0).unwrap();
        let g2 = graph().with_stuck_limb(stuck);
        b.offer
            .offer(program(2, &["000", "011", "000"], &g2, limb_bit(3, 1)));
        let ev = b.run(3_000);
        assert!(matches!(
            ev[0],
            LoopEvent::Adopted {
                generation: 2,
                state: 0,
                ..
            }
        ));
        let obs = transitions(&ev);
        assert!(!obs.is_empty());
        assert!(obs.iter().all(|o| o.to & 4 == 0 && o.from & 4 == 0));
        assert_eq!(
            b.robot.last_commands.limbs[0].duty, 0,
            "limb 1 never heated"
        );
        assert_eq!(
            b.ex.stats.faults, 1,
            "the stuck limb's fault is not raised again"
        );
        // A stop that knows the limb is stuck (as the navigator's, before it plans again at
        // rest): adopted without raising the fault again.
        b.offer
            .offer(Box::new(GaitProgram::stop(3, 3, limb_bit(3, 1)).unwrap()));
        let ev = b.run(2_000);
        assert!(
            ev.iter()
                .any(|e| matches!(e, LoopEvent::Adopted { generation: 3, .. })),
            "{ev:?}"
        );
        assert!(
            !ev.iter().any(|e| matches!(e, LoopEvent::Fault(_))),
            "a stop re-raised the stuck limb's fault: {ev:?}"
        );
        assert_eq!(b.ex.stats.faults, 1);
        // The board recovers: the loop says so (once).
        b.robot.faulted = 0;
        let ev = b.run(10);
        let rec: Vec<_> = ev
            .iter()
            .filter(|e| matches!(e, LoopEvent::HardwareRecovered { limbs: 4, .. }))
            .collect();
        assert_eq!(rec.len(), 1);
    }

    #[test]
    fn on_time_limit_cools_and_faults() {
        let mut b = Bench::new();
        b.ex = Executor::new(ExecParams {
            max_heat_ns: 1_500 * MS,
            ..params()
        });
        // Limb 3's coil is too weak to activate it: heated at full duty past the limit, long
        // before the 5 s transition timeout.
        b.robot.open_coil = limb_bit(3, 3);
        b.offer
            .offer(program(1, &["001", "011", "001"], &graph(), 0));
        let ev = b.run(2_000);
        assert!(ev.iter().any(|e| matches!(
            e,
            LoopEvent::Fault(FaultEvent {
                kind: FaultKind::OnTimeLimit,
                limbs: 1,
                ..
            })
        )));
        assert!(b.robot.last_commands.is_safe());
    }

    /// A limb heated past the limit while its board was quiet (killed while the limb heated:
    /// its status stopped, so no activation could be seen) is the board's fault, not an on-time
    /// limit: a hardware fault naming the board, which recovers once the board reports again.
    #[test]
    fn heat_past_the_limit_while_the_board_is_quiet_is_a_hardware_fault_that_recovers() {
        let mut b = Bench::new();
        b.ex = Executor::new(ExecParams {
            max_heat_ns: 1_500 * MS,
            ..params()
        });
        b.robot.open_coil = limb_bit(3, 3);
        b.offer
            .offer(program(1, &["001", "011", "001"], &graph(), 0));
        b.run(500);
        b.robot.quiet = limb_bit(3, 3);
        let ev = b.run(1_500);
        let faults: Vec<_> = ev
            .iter()
            .filter_map(|e| match e {
                LoopEvent::Fault(f) => Some(*f),
                _ => None,
            })
            .collect();
        assert_eq!(faults.len(), 1, "{faults:?}");
        assert_eq!(
            (faults[0].kind, faults[0].limbs, faults[0].causes[2]),
            (FaultKind::Hardware, limb_bit(3, 3), cause::BOARD_SILENT),
            "{faults:?}"
        );
        assert!(b.robot.last_commands.is_safe());
        // Still quiet: not back. Reporting again: recovered, once.
        let recovered = |ev: &[LoopEvent]| {
            ev.iter()
                .filter(|e| matches!(e, LoopEvent::HardwareRecovered { limbs: 1, .. }))
                .count()
        };
        assert_eq!(recovered(&b.run(1_000)), 0);
        b.robot.quiet = 0;
        assert_eq!(recovered(&b.run(100)), 1);

        // The same for a transition that times out while the board is quiet (here every limb
        // unknown): a hardware fault, not a timeout that would keep the limbs out for good.
        let mut b = Bench::new();
        b.offer
            .offer(program(1, &["000", "001", "000"], &graph(), 0));
        b.run(100);
        b.robot.quiet = 0b111;
        b.robot.open_coil = limb_bit(3, 3);
        let ev = b.run(6_000);
        let kinds: Vec<_> = ev
            .iter()
            .filter_map(|e| match e {
                LoopEvent::Fault(f) => Some((f.kind, f.limbs)),
                _ => None,
            })
            .collect();
        assert_eq!(kinds, [(FaultKind::Hardware, limb_bit(3, 3))], "{kinds:?}");
    }

    #[test]
    fn without_poses_observations_say_so() {
        let mut b = Bench::new();
        b.robot.frame_ns = u64::MAX / 4; // camera effectively dead
        b.offer
            .offer(program(1, &["000", "011", "000"], &graph(), 0));
        let obs = transitions(&b.run(4_000));
        assert!(!obs.is_empty());
        assert!(obs.iter().all(|o| o.end.is_none()));
        // Gave up waiting for a pose after the stale limit, so the gait went on open-loop.
        for o in &obs {
            assert_eq!((o.ended_ns - o.matched_ns) / MS, 300);
        }
    }

    #[test]
    fn transit_paths_are_shortest_onto_the_walk() {
        let g = graph();
        let p = program(1, &["110", "100", "110"], &g, 0);
        for s in 0..8u16 {
            let path = p.transit_from(s);
            if s == st("110") || s == st("100") {
                assert!(path.is_empty());
            } else {
                assert_eq!(path.len(), 1, "complete graph: one step from {s:03b}");
            }
        }
        assert_eq!(p.period_len(), 2);
    }
}
