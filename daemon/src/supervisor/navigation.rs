//! Navigation: take the robot to a goal, or along a path, on a table with obstacles, closed loop
//! on the camera. The supervisor's side (normal priority): the planner plans, the loop walks.
//!
//! - **Plan at rest.** A goal starts with a stop: the loop comes to rest (every limb relaxed)
//!   at its next transition boundary. Once the limbs are relaxed and a pose captured after they
//!   settled is fresh, the gait library is built from the current learned rewards and graph (stuck
//!   limbs removed) and a route planned from that pose (`planner::route`), ending relaxed. The
//!   loop walks it once as a route program and stands cool at its end.
//! - **Closed loop.** After each transition the measured pose is held against the route's
//!   prediction. When they part by more than the tolerance, the rest of the route is planned
//!   again from where the robot will be at the end of the transition under way (the measured
//!   pose and the learned arc); if the loop passed that boundary before the new route reached it
//!   (planning took longer than a transition), it stops and plans at rest. It stops first, and
//!   plans at rest, when the rest of the old route, walked from the measured pose, would touch
//!   something with the disc it was planned with: the loop walks on along it while the new one
//!   is planned.
//! - **Never blind.** A transition that ends without a fresh pose stops the robot at the next
//!   boundary; it plans again when poses are back.
//! - **Faults.** A limb fault, a recovered limb or an operator's fault action stops the robot
//!   (the loop already cools everything on a fault) and the route is planned again at rest on the
//!   new graph, from the rewards already learned: nothing is re-learned.
//! - **Arrival** is judged on the measured pose at the route's end, relaxed; off by more than
//!   the tolerance, it plans again, at most [`MAX_REPLANS`] times.
//!
//! Everything here runs on the supervisor's thread; the loop only ever sees route programs and
//! stops, adopted at transition boundaries as any gait.

use super::{Mode, Supervisor};
use crate::protocol::{GoalSpec, NavPhase, NavStatus, PathSpec};
use planner::graph::Transition;
use planner::motion::{Pose2, WalkMotion};
use planner::route::{
    Goal, Lattice, LibrarySpec, Map, Route, RouteError, RouteRequest, follow_path, gait_library,
    plan_route,
};
use softgait_rt::events::Observation;
use softgait_rt::latest::PoseSample;
use softgait_rt::program::GaitProgram;
use softgait_rt::slot::Offer;
use std::collections::VecDeque;
use tracing::{info, warn};

/// Re-plans of one goal before the navigator gives up (each is said in the log).
pub const MAX_REPLANS: u64 = 50;
/// The walked path kept for the picture: the last this many poses.
pub const MAX_WALKED: usize = 4096;
/// The route search's budget. Generous: on the host a route takes tens of ms, in an emulated
/// guest seconds; a budget hit is a failure the status names.
pub const ROUTE_TIME_LIMIT_S: f64 = 20.0;
pub const ROUTE_MAX_EXPANSIONS: usize = 300_000;
/// Default heading tolerance of a goal with a heading, degrees.
pub const HEADING_TOLERANCE_DEG: f64 = 15.0;

/// Why a navigation request is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NavError {
    #[error("no map: send the table first (softgait map FILE)")]
    NoMap,
    #[error(
        "the rewards are not learned yet ({done} of {all} arcs): navigation plans from them; \
         wait until exploring is done"
    )]
    NotLearned { done: usize, all: usize },
    #[error("every limb is faulted: nothing can move")]
    AllFaulted,
    #[error("no gait moves the robot on the learned rewards ({0})")]
    NoGait(String),
    #[error("{0}")]
    Route(#[from] RouteError),
}

/// Where the navigator goes.
#[derive(Debug, Clone, PartialEq)]
pub enum Target {
    Goal(GoalSpec),
    Path(PathSpec),
}

#[derive(Debug, Clone)]
struct Active {
    generation: u64,
    route: Route,
    /// Transitions of the route walked so far.
    done: usize,
    /// The robot's radius the route was planned with (grown by the tolerance, or bare where
    /// that left no room): the rest of it is held to the same when the robot strays.
    robot_radius: f64,
}

/// The navigator's state (owned by the supervisor).
#[derive(Debug, Default)]
pub struct Navigator {
    map: Option<Map>,
    target: Option<Target>,
    phase: Option<NavPhase>,
    why: Option<String>,
    active: Option<Active>,
    /// The stop offered, until the loop adopts it.
    stop_generation: Option<u64>,
    /// Since when the limbs have been seen relaxed while standing.
    relaxed_since: Option<u64>,
    /// The last pose the loop accepted (from the loop's pose cell), and the last one at a
    /// transition's end.
    sensed: Option<PoseSample>,
    pose: Option<Pose2>,
    deviation: Option<f64>,
    replans: u64,
    routes: u64,
    plan_ms: Option<f64>,
    optimal: bool,
    tolerance: f64,
    next_waypoint: usize,
    walked: VecDeque<Pose2>,
    last_route: Option<Route>,
}

fn pose2(p: &softgait_rt::hardware::Pose) -> Pose2 {
    Pose2::new(p.x, p.y, p.theta)
}

fn triple(p: Pose2) -> [f64; 3] {
    [p.x, p.y, p.heading_deg()]
}

impl Navigator {
    pub fn map(&self) -> Option<&Map> {
        self.map.as_ref()
    }

    fn goal(&self, tolerance: f64) -> Option<Goal> {
        Some(match self.target.as_ref()? {
            Target::Goal(g) => Goal {
                x: g.x,
                y: g.y,
                tolerance,
                heading: g.theta_deg.map(|t| {
                    (
                        t.to_radians(),
                        g.heading_tolerance_deg
                            .unwrap_or(HEADING_TOLERANCE_DEG)
                            .to_radians(),
                    )
                }),
            },
            Target::Path(p) => {
                let last = p.points[p.points.len() - 1];
                Goal {
                    x: last[0],
                    y: last[1],
                    tolerance,
                    heading: None,
                }
            }
        })
    }

    fn record_walked(&mut self, p: Pose2) {
        if self.walked.len() == MAX_WALKED {
            self.walked.pop_front();
        }
        self.walked.push_back(p);
    }

    /// The status's view (None before the first goal).
    pub fn status(&self) -> Option<NavStatus> {
        let phase = self.phase?;
        let goal = self.goal(self.tolerance)?;
        let (target, waypoints_left) = match self.target.as_ref()? {
            Target::Goal(_) => ("goto", 1),
            Target::Path(p) => ("follow", p.points.len().saturating_sub(self.next_waypoint)),
        };
        let walking = self.active.as_ref().filter(|_| phase == NavPhase::Walking);
        let (transitions_left, eta_s, gait, remaining) = match walking {
            Some(a) => {
                let left = a.route.transitions().saturating_sub(a.done);
                let eta = if a.route.transitions() > 0 {
                    a.route.time_s * left as f64 / a.route.transitions() as f64
                } else {
                    0.0
                };
                // The segment under way: the first whose end is past what was walked.
                let mut at = 0;
                let mut gait = None;
                let mut remaining = Vec::new();
                for s in &a.route.segments {
                    let n = s.walk.len().saturating_sub(1);
                    if at + n > a.done {
                        if gait.is_none() {
                            gait = Some(s.gait.clone());
                        }
                        remaining.push(if s.periods > 0 {
                            format!("{} x{}", s.gait, s.periods)
                        } else {
                            s.gait.clone()
                        });
                    }
                    at += n;
                }
                (left, Some(eta), gait, remaining)
            }
            None => (0, None, None, Vec::new()),
        };
        Some(NavStatus {
            phase,
            why: self.why.clone(),
            target: target.into(),
            goal: [goal.x, goal.y],
            heading_deg: goal.heading.map(|(h, _)| h.to_degrees()),
            tolerance: self.tolerance,
            waypoints_left,
            pose: self.pose.map(triple),
            distance_left: self.pose.map(|p| (p.x - goal.x).hypot(p.y - goal.y)),
            transitions_left,
            eta_s,
            gait,
            remaining,
            deviation: self.deviation,
            replans: self.replans,
            plan_ms: self.plan_ms,
            optimal: self.optimal,
            routes: self.routes,
        })
    }
}

impl Supervisor {
    /// What the navigator keeps of [`Supervisor::sense`]: the last pose, and since when the
    /// limbs are all relaxed.
    pub(super) fn nav_sense(
        &mut self,
        now_ns: u64,
        pose: Option<PoseSample>,
        activated: u32,
        known: u32,
    ) {
        let m = self.model.limbs();
        let all = ((1u64 << m) - 1) as u32;
        if let Some(p) = pose {
            self.nav.sensed = Some(p);
        }
        let relaxed = known & all == all && activated & all == 0;
        self.nav.relaxed_since = match (relaxed, self.nav.relaxed_since) {
            (false, _) => None,
            (true, Some(t)) => Some(t),
            (true, None) => Some(now_ns),
        };
    }

    /// The table to navigate on. A route under way is planned again on it.
    pub fn set_map(&mut self, map: Map, offer: &mut Offer<GaitProgram>) -> Result<(), NavError> {
        map.validate().map_err(RouteError::from)?;
        info!(
            circles = map.circles.len(),
            polygons = map.polygons.len(),
            "map set"
        );
        self.nav.map = Some(map);
        if self.mode == Mode::Navigating {
            self.nav_stop_and_replan(offer, "a new map");
        }
        Ok(())
    }

    pub fn navigator(&self) -> &Navigator {
        &self.nav
    }

    /// Goes to a goal or along a path. Refused at once when it cannot be: no map, rewards not
    /// learned, a goal off the table or inside an obstacle, no gait that moves. Otherwise the
    /// robot stops at its next boundary and the route is planned at rest (the status says
    /// how it goes).
    pub fn navigate(
        &mut self,
        target: Target,
        offer: &mut Offer<GaitProgram>,
    ) -> Result<(), NavError> {
        let map = self.nav.map.clone().ok_or(NavError::NoMap)?;
        let graph = self.graph();
        let m = self.model.limbs();
        if self.stuck() == ((1u64 << m) - 1) as u32 {
            return Err(NavError::AllFaulted);
        }
        if !self.learner.complete_on(&graph) {
            let (done, all) = self.learner.coverage(&graph, 1);
            return Err(NavError::NotLearned { done, all });
        }
        let lattice = self.nav_lattice()?;
        let previous = self.nav.target.replace(target.clone());
        self.nav.tolerance = match &target {
            Target::Goal(g) => g.tolerance,
            Target::Path(p) => p.tolerance,
        }
        .unwrap_or(lattice.default_tolerance());
        // The quick refusals: a goal off the table or covered by an obstacle; a path's
        // waypoints likewise.
        let goal = self.nav.goal(self.nav.tolerance).ok_or(NavError::NoMap)?;
        let mut checks = vec![goal];
        if let Target::Path(p) = &target {
            checks.extend(p.points.iter().map(|w| Goal {
                x: w[0],
                y: w[1],
                tolerance: p.half_width,
                heading: None,
            }));
        }
        for g in checks {
            if let Err(e) = planner::route::check_goal(&map, g) {
                self.nav.target = previous;
                return Err(e.into());
            }
        }
        self.held = false;
        self.nav.replans = 0;
        self.nav.next_waypoint = 0;
        self.nav.walked.clear();
        self.nav.last_route = None;
        self.nav.deviation = None;
        info!(goal = ?[goal.x, goal.y], tolerance = self.nav.tolerance, "navigating");
        self.mode = Mode::Navigating;
        self.status.mode = Mode::Navigating;
        self.end_deciding();
        self.drift = None;
        self.nav_offer_stop(
            offer,
            NavPhase::Stopping,
            "stopping to plan the route at rest",
        );
        Ok(())
    }

    /// Stops at the next transition boundary and stands relaxed; navigation ends.
    pub fn stop_walking(&mut self, offer: &mut Offer<GaitProgram>) {
        if self.mode == Mode::Navigating {
            self.nav_cancel("stopped by the operator");
        }
        self.held = true;
        self.offer_stop_program(offer);
        self.mode = Mode::Stopped;
        self.status.mode = Mode::Stopped;
        // A stop while exploring waits for the camera: the camera coming up moves nothing.
        self.status.waiting_for_poses = false;
        self.end_deciding();
        self.drift = None;
        info!("stopped by the operator: standing relaxed at the next boundary");
        self.update_nav_status();
    }

    /// The picture of the table, the last route planned and the path walked.
    pub fn route_svg(&self) -> Option<String> {
        let map = self.nav.map.as_ref()?;
        let route = self.nav.last_route.as_ref()?;
        let walked: Vec<Pose2> = self.nav.walked.iter().copied().collect();
        Some(planner::render::route_svg(
            map,
            route,
            Some(&walked),
            self.nav.goal(self.nav.tolerance),
        ))
    }

    /// Navigation ends (a task, or the operator's stop, replaced it).
    pub(super) fn nav_cancel(&mut self, why: &str) {
        info!(why, "navigation cancelled");
        self.nav.phase = Some(NavPhase::Cancelled);
        self.nav.why = Some(why.into());
        self.nav.active = None;
        self.update_nav_status();
    }

    fn nav_lattice(&self) -> Result<Lattice, NavError> {
        let (library, missing) = gait_library(
            &self.graph(),
            &self.learner.rewards(),
            &self.times(),
            &LibrarySpec::default(),
        );
        Lattice::of(&library).ok_or_else(|| {
            let why: Vec<String> = missing.iter().map(|(n, e)| format!("{n}: {e}")).collect();
            NavError::NoGait(why.join("; "))
        })
    }

    pub(super) fn offer_stop_program(&mut self, offer: &mut Offer<GaitProgram>) {
        let generation = self.next_generation;
        self.next_generation += 1;
        match GaitProgram::stop(generation, self.model.limbs(), self.stuck()) {
            Ok(p) => {
                offer.offer(Box::new(p));
                self.nav.stop_generation = Some(generation);
                self.nav.relaxed_since = None;
            }
            // Only a model wider than the loop could refuse; the config forbids it.
            Err(e) => warn!(error = %e, "cannot stop the loop"),
        }
    }

    fn nav_offer_stop(&mut self, offer: &mut Offer<GaitProgram>, phase: NavPhase, why: &str) {
        self.offer_stop_program(offer);
        self.nav.active = None;
        self.nav.phase = Some(phase);
        self.nav.why = Some(why.to_string());
        self.update_nav_status();
    }

    /// A fault, a recovered limb, a new map: stop, and plan again at rest on the new graph.
    pub(super) fn nav_stop_and_replan(&mut self, offer: &mut Offer<GaitProgram>, why: &str) {
        if matches!(
            self.nav.phase,
            Some(NavPhase::Arrived | NavPhase::Failed | NavPhase::Cancelled)
        ) {
            return;
        }
        self.nav.replans += 1;
        info!(why, "navigation: stopping to plan again at rest");
        self.nav_offer_stop(
            offer,
            NavPhase::Stopping,
            &format!("{why}: re-planning at rest"),
        );
    }

    fn update_nav_status(&mut self) {
        self.status.navigation = self.nav.status();
    }

    fn nav_fail(&mut self, why: String) {
        warn!(reason = %why, "navigation failed: standing");
        self.nav.phase = Some(NavPhase::Failed);
        self.nav.why = Some(why.clone());
        self.nav.active = None;
        self.held = true;
        self.mode = Mode::Stopped;
        self.status.mode = Mode::Stopped;
        self.status.last_error = Some(format!("navigation: {why}"));
        self.update_nav_status();
    }

    /// The loop adopted a gait: a stop means the robot now stands.
    pub(super) fn nav_adopted(&mut self, generation: u64) {
        if self.nav.stop_generation == Some(generation) {
            self.nav.stop_generation = None;
            self.last_state = 0;
            if self.nav.phase == Some(NavPhase::Stopping) {
                self.nav.phase = Some(NavPhase::Standing);
            }
            self.update_nav_status();
        }
    }

    /// The loop refused a route: it was past the route's first state when the route came.
    pub(super) fn nav_refused(&mut self, generation: u64, offer: &mut Offer<GaitProgram>) {
        if self.nav.active.as_ref().map(|a| a.generation) == Some(generation) {
            self.nav_stop_and_replan(
                offer,
                "the loop had passed the route's start (planning took longer than a transition)",
            );
        }
    }

    /// Between events: plan when standing at rest with a fresh pose.
    pub(super) fn nav_tick(&mut self, now_ns: u64, offer: &mut Offer<GaitProgram>) {
        if self.mode != Mode::Navigating || self.nav.phase != Some(NavPhase::Standing) {
            return;
        }
        let settle_ns = (self.cfg.transition.settle_s * 1e9) as u64;
        let stale_ns = u64::from(self.cfg.pose.stale_ms) * 1_000_000;
        let Some(relaxed) = self.nav.relaxed_since else {
            self.nav.why = Some("standing: waiting for the limbs to relax".into());
            return;
        };
        let rested = relaxed.saturating_add(settle_ns);
        let pose = self
            .nav
            .sensed
            .filter(|p| p.capture_ns >= rested && now_ns.saturating_sub(p.capture_ns) <= stale_ns);
        let Some(p) = pose else {
            let last = match self.nav.sensed {
                None => "none yet".to_string(),
                Some(p) if p.capture_ns < rested => format!(
                    "the last one is from before the limbs relaxed, {:.1} s ago",
                    now_ns.saturating_sub(p.capture_ns) as f64 / 1e9
                ),
                Some(p) => format!(
                    "the last one is {:.1} s old",
                    now_ns.saturating_sub(p.capture_ns) as f64 / 1e9
                ),
            };
            let why = format!(
                "standing: waiting for a fresh pose ({last}; the robot never walks a route blind)"
            );
            if self
                .nav
                .why
                .as_deref()
                .is_none_or(|w| !w.starts_with("standing: waiting for a fresh"))
            {
                info!("{why}");
            }
            self.nav.why = Some(why);
            self.update_nav_status();
            return;
        };
        let at = Pose2::new(p.x, p.y, p.theta);
        self.nav.pose = Some(at);
        self.nav_plan_from(at, 0, offer);
    }

    /// Plans from `(pose, state)`, where the loop will be at its next boundary, and offers the
    /// route; arrival when the robot is there already.
    fn nav_plan_from(&mut self, pose: Pose2, state: u16, offer: &mut Offer<GaitProgram>) {
        if self.nav.replans > MAX_REPLANS {
            return self.nav_fail(format!(
                "gave up after {MAX_REPLANS} re-plans without arriving"
            ));
        }
        let Some(map) = self.nav.map.clone() else {
            return self.nav_fail("no map".into());
        };
        let graph = self.graph();
        let rewards = self.learner.rewards();
        let times = self.times();
        let t0 = std::time::Instant::now();
        let (library, missing) = gait_library(&graph, &rewards, &times, &LibrarySpec::default());
        let Some(lattice) = Lattice::of(&library) else {
            let why: Vec<String> = missing.iter().map(|(n, e)| format!("{n}: {e}")).collect();
            return self.nav_fail(format!("no gait moves the robot ({})", why.join("; ")));
        };
        let Ok(start_state) = self.model.state(usize::from(state)) else {
            return self.nav_fail(format!("state {state} is not the robot's"));
        };
        let Ok(relaxed) = self.model.state(0) else {
            return self.nav_fail("no relaxed state".into());
        };
        let Some(goal) = self.nav.goal(self.nav.tolerance) else {
            return self.nav_fail("no goal".into());
        };
        let gaits: Vec<_> = library.iter().map(|p| p.gait.clone()).collect();
        // Planned with the robot's disc grown by the tolerance: between two checks the robot
        // may stray that far from the route, and it must not touch on the way. Where that
        // leaves no room (a narrow gap, a start already close), planned again on the bare disc.
        let mut grown = map.clone();
        grown.robot_radius += self.nav.tolerance;
        let mut planned = Err(RouteError::NoGait);
        let mut robot_radius = grown.robot_radius;
        for m in [&grown, &map] {
            robot_radius = m.robot_radius;
            let req = RouteRequest {
                map: m,
                graph: &graph,
                rewards: &rewards,
                times: &times,
                library: &gaits,
                start: pose,
                start_state,
                goal,
                cell: lattice.cell,
                cell_deg: lattice.cell_deg,
                max_expansions: ROUTE_MAX_EXPANSIONS,
                time_limit_s: Some(ROUTE_TIME_LIMIT_S),
                end_state: Some(relaxed),
            };
            planned = match self.nav.target.as_ref() {
                Some(Target::Path(p)) => {
                    let left = &p.points[self.nav.next_waypoint.min(p.points.len() - 1)..];
                    follow_path(&req, left, p.half_width)
                }
                _ => plan_route(&req),
            };
            let retry = matches!(
                planned,
                Err(RouteError::StartBlocked(_)
                    | RouteError::GoalBlocked { .. }
                    | RouteError::GoalOffTable { .. }
                    | RouteError::Unreachable { .. })
            );
            if !retry {
                break;
            }
        }
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        self.nav.plan_ms = Some(ms);
        let route = match planned {
            Ok(r) => r,
            Err(e) => return self.nav_fail(format!("no route from {:?}: {e}", triple(pose))),
        };
        self.nav.routes += 1;
        self.nav.optimal = route.optimal;
        if route.transitions() == 0 {
            return self.nav_arrived(pose);
        }
        let generation = self.next_generation;
        self.next_generation += 1;
        match GaitProgram::route(generation, &route.walk, &graph, self.stuck(), [0.0; 3]) {
            Ok(program) => {
                offer.offer(Box::new(program));
                info!(
                    generation,
                    transitions = route.transitions(),
                    time_s = route.time_s,
                    plan_ms = ms,
                    optimal = route.optimal,
                    "navigation: route planned"
                );
                self.nav.last_route = Some(route.clone());
                self.nav.active = Some(Active {
                    generation,
                    route,
                    done: 0,
                    robot_radius,
                });
                self.nav.phase = Some(NavPhase::Walking);
                self.nav.why = None;
                self.update_nav_status();
            }
            Err(e) => self.nav_fail(format!("the route cannot be run: {e}")),
        }
    }

    fn nav_arrived(&mut self, at: Pose2) {
        info!(pose = ?triple(at), "navigation: arrived");
        self.nav.phase = Some(NavPhase::Arrived);
        self.nav.why = None;
        self.nav.active = None;
        self.held = true;
        self.mode = Mode::Stopped;
        self.status.mode = Mode::Stopped;
        self.update_nav_status();
    }

    /// After each transition of a route: hold the measured pose against the prediction.
    pub(super) fn nav_transition(&mut self, o: &Observation, offer: &mut Offer<GaitProgram>) {
        let Some(active) = self.nav.active.as_mut() else {
            return;
        };
        if o.generation != active.generation || self.nav.phase != Some(NavPhase::Walking) {
            return;
        }
        active.done = o.walk_pos.map_or(active.done + 1, |p| usize::from(p) + 1);
        let done = active.done;
        let route_len = active.route.transitions();
        let predicted = active.route.poses[done.min(active.route.poses.len() - 1)];
        // The arc under way now, from the state just reached (None at the route's end).
        let under_way = active
            .route
            .walk
            .get(done + 1)
            .map(|&next| (active.route.walk[done], next));
        let Some(end) = o.end.as_ref().map(pose2) else {
            warn!(
                transition = done,
                "navigation: no pose at the end of a transition: stopping at the next boundary"
            );
            self.nav.deviation = None;
            if done >= route_len {
                // Already standing at the route's end.
                self.nav.active = None;
                self.nav.phase = Some(NavPhase::Standing);
                self.nav.why = Some("no pose at the route's end".into());
                self.update_nav_status();
            } else {
                self.nav_offer_stop(
                    offer,
                    NavPhase::Stopping,
                    "no pose: stopped so as not to walk the route blind",
                );
            }
            return;
        };
        self.nav.pose = Some(end);
        self.nav.record_walked(end);
        let deviation = end.distance(predicted);
        let heading_off = planner::motion::wrap_deg(end.heading_deg() - predicted.heading_deg());
        self.nav.deviation = Some(deviation);
        // A path's waypoints are passed in order.
        if let Some(Target::Path(p)) = self.nav.target.as_ref() {
            while self.nav.next_waypoint + 1 < p.points.len() {
                let w = p.points[self.nav.next_waypoint];
                if (end.x - w[0]).hypot(end.y - w[1]) <= p.half_width {
                    self.nav.next_waypoint += 1;
                } else {
                    break;
                }
            }
        }
        let tolerance = self.nav.tolerance;
        if done >= route_len {
            // The loop stands relaxed at the route's end: arrived, or plan again from here.
            let goal = self.nav.goal(tolerance);
            let last_waypoint = match self.nav.target.as_ref() {
                Some(Target::Path(p)) => self.nav.next_waypoint + 1 >= p.points.len(),
                _ => true,
            };
            if last_waypoint && goal.is_some_and(|g| reached(g, end)) {
                return self.nav_arrived(end);
            }
            self.nav.active = None;
            self.nav.replans += 1;
            self.last_state = 0;
            info!(
                off = goal.map(|g| (end.x - g.x).hypot(end.y - g.y)),
                "navigation: the route ended off the goal; planning again at rest"
            );
            self.nav.phase = Some(NavPhase::Standing);
            self.nav.why = Some("the route ended off the goal: re-planning".into());
            self.update_nav_status();
            return;
        }
        if deviation <= tolerance && heading_off.abs() <= HEADING_TOLERANCE_DEG {
            self.update_nav_status();
            return;
        }
        // Off the prediction: plan the rest from where the robot will be at the next boundary.
        let Some((here, next)) = under_way else {
            return self.nav_stop_and_replan(offer, "off the route");
        };
        let Some(r) = self.learner.rewards().mean(Transition::new(here, next)) else {
            return self.nav_stop_and_replan(offer, "off the route");
        };
        // The loop walks on along the old route while the new one is planned (in the guest,
        // seconds): only while that stays clear, walked from where the robot really is. A demo
        // robot whose arc split in two (limbs switching apart under load) turned 33 degrees off
        // and walked the old route into the post during a 4.4 s re-plan.
        if let Some(hit) = self.nav_rest_touches(end, done) {
            info!(
                deviation,
                heading_off,
                why = %hit,
                "navigation: off the route's prediction, and its rest from here is not clear"
            );
            return self.nav_stop_and_replan(offer, &format!("off the route, whose rest {hit}"));
        }
        self.nav.replans += 1;
        info!(
            deviation,
            heading_off, "navigation: off the route's prediction; re-planning"
        );
        self.nav_plan_from(end.then(r), next.index() as u16, offer);
    }

    /// Why the rest of the route being walked (from the state transition `done` reached), walked
    /// from `from` on the learned rewards (the planner's own re-simulation), is not clear with
    /// the disc it was planned with; None when it is.
    fn nav_rest_touches(&self, from: Pose2, done: usize) -> Option<String> {
        let active = self.nav.active.as_ref()?;
        let mut map = self.nav.map.clone()?;
        map.robot_radius = active.robot_radius;
        // An arc without a reward cannot be predicted: stop first.
        let rest =
            match WalkMotion::of_walk(active.route.walk.get(done..)?, &self.learner.rewards()) {
                Ok(m) => m,
                Err(e) => return Some(format!("cannot be predicted: {e}")),
            };
        let mut p = from;
        for q in rest.poses.iter().map(|&rel| from.compose(rel)) {
            if let Some(c) = map.contact_along([p.x, p.y], [q.x, q.y]) {
                return Some(format!("from here would touch {c:?}"));
            }
            p = q;
        }
        None
    }
}

fn reached(g: Goal, p: Pose2) -> bool {
    (p.x - g.x).hypot(p.y - g.y) <= g.tolerance
        && g.heading.is_none_or(|(h, tol)| {
            planner::motion::wrap_deg((p.theta - h).to_degrees()).abs() <= tol.to_degrees()
        })
}
