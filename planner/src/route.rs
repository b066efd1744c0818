//! Routes: from a start pose to a goal on a table with obstacles, over whole gait periods, with a
//! walk prefix for the final approach. Pure: data in, route out; the only clock is the caller's
//! time budget.
//!
//! The robot is a disc of `robot_radius` on a rectangular table with circular and polygonal
//! obstacles. Its motion is composed exactly in SE(2) ([`crate::motion`]) from each transition's
//! learned body-frame reward; between two transitions' end poses it is taken to move in a straight
//! line, and the disc swept along that segment must stay clear of every obstacle and on the table.
//!
//! The search is A* over moves: from the robot's pose and behaviour state, each gait of the
//! library contributes one move, a transit walk to the gait (none when the robot is on its walk)
//! then one whole period entered where the robot is. Cost is time (each transition's learned or
//! configured duration). Every transition's end is also a candidate arrival, so a route ends with
//! a prefix of a period when that reaches the goal sooner. The heuristic (the straight-line
//! distance left, less what a final prefix can gain, over the fastest move's average speed) never
//! overestimates, so the first arrival taken from the queue is the fastest
//! route of moves whose period boundaries fall in distinct lattice cells (`cell` in x and y,
//! `cell_deg` in heading, per behaviour state): `optimal` says the search ended that way, not on
//! its budget.

use crate::gait::{Gait, transit_path};
use crate::graph::{Graph, Transition};
use crate::model::State;
use crate::motion::Pose2;
use crate::rewards::{Rewards, TransitionTimes};
use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap};
use thiserror::Error;

/// A circular obstacle.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct Circle {
    pub center: [f64; 2],
    pub radius: f64,
}

/// A polygonal obstacle: its corners in order (either direction), at least three.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct Polygon {
    pub points: Vec<[f64; 2]>,
}

/// The table and what is on it, in the rewards' length unit.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct Map {
    /// [x0, y0, x1, y1]: the table's edges.
    pub bounds: [f64; 4],
    pub robot_radius: f64,
    #[cfg_attr(feature = "serde", serde(default))]
    pub circles: Vec<Circle>,
    #[cfg_attr(feature = "serde", serde(default))]
    pub polygons: Vec<Polygon>,
    /// When following a path: the robot's center stays within `half_width` of the polyline.
    #[cfg_attr(
        feature = "serde",
        serde(default, skip_serializing_if = "Option::is_none")
    )]
    pub corridor: Option<Corridor>,
}

/// A path to follow: waypoints in order, and how far from the polyline the center may stray.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct Corridor {
    pub points: Vec<[f64; 2]>,
    pub half_width: f64,
}

impl Corridor {
    /// Distance from `p` to the polyline.
    pub fn distance(&self, p: [f64; 2]) -> f64 {
        match self.points.as_slice() {
            [] => f64::INFINITY,
            [a] => (p[0] - a[0]).hypot(p[1] - a[1]),
            pts => pts
                .windows(2)
                .map(|w| point_segment_distance(p, w[0], w[1]))
                .fold(f64::INFINITY, f64::min),
        }
    }
}

/// What is wrong with a map.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum MapError {
    #[error("table bounds {0:?}: expected finite [x0, y0, x1, y1] with x0 < x1 and y0 < y1")]
    Bounds([f64; 4]),
    #[error("robot_radius {0}: expected a finite number >= 0")]
    RobotRadius(f64),
    #[error("circle {index}: {what}")]
    Circle { index: usize, what: &'static str },
    #[error("polygon {index}: {what}")]
    Polygon { index: usize, what: &'static str },
    #[error("path: 1 to 1024 finite waypoints and a corridor half-width > 0")]
    Corridor,
}

/// What the robot's disc touches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Contact {
    /// The table's edge.
    Edge,
    /// Circle number i (from 0, in the map's order).
    Circle(usize),
    /// Polygon number i.
    Polygon(usize),
    /// Outside the corridor of the path being followed.
    Corridor,
}

/// Most corners of one polygon, and most obstacles: a map is a description, not a data set.
pub const MAX_POLYGON_POINTS: usize = 1024;
pub const MAX_OBSTACLES: usize = 10_000;

impl Map {
    /// An empty table.
    pub fn table(bounds: [f64; 4], robot_radius: f64) -> Map {
        Map {
            bounds,
            robot_radius,
            circles: Vec::new(),
            polygons: Vec::new(),
            corridor: None,
        }
    }

    pub fn validate(&self) -> Result<(), MapError> {
        let [x0, y0, x1, y1] = self.bounds;
        if !self.bounds.iter().all(|v| v.is_finite()) || x0 >= x1 || y0 >= y1 {
            return Err(MapError::Bounds(self.bounds));
        }
        if !(self.robot_radius.is_finite() && self.robot_radius >= 0.0) {
            return Err(MapError::RobotRadius(self.robot_radius));
        }
        if self.robot_radius * 2.0 >= (x1 - x0).min(y1 - y0) {
            return Err(MapError::RobotRadius(self.robot_radius));
        }
        if self.circles.len() + self.polygons.len() > MAX_OBSTACLES {
            return Err(MapError::Polygon {
                index: self.polygons.len(),
                what: "more than 10000 obstacles",
            });
        }
        for (index, c) in self.circles.iter().enumerate() {
            if !(c.center.iter().all(|v| v.is_finite()) && c.radius.is_finite() && c.radius > 0.0) {
                return Err(MapError::Circle {
                    index,
                    what: "center and radius must be finite, radius > 0",
                });
            }
        }
        if let Some(c) = &self.corridor
            && (c.points.is_empty()
                || c.points.len() > MAX_POLYGON_POINTS
                || !c.points.iter().flatten().all(|v| v.is_finite())
                || !(c.half_width.is_finite() && c.half_width > 0.0))
        {
            return Err(MapError::Corridor);
        }
        for (index, p) in self.polygons.iter().enumerate() {
            if p.points.len() < 3 || p.points.len() > MAX_POLYGON_POINTS {
                return Err(MapError::Polygon {
                    index,
                    what: "needs 3 to 1024 points",
                });
            }
            if !p.points.iter().flatten().all(|v| v.is_finite()) {
                return Err(MapError::Polygon {
                    index,
                    what: "every point must be finite",
                });
            }
        }
        Ok(())
    }

    /// The first thing the disc at `p` touches, if any.
    pub fn contact_at(&self, p: [f64; 2]) -> Option<Contact> {
        self.contact_along(p, p)
    }

    /// The first thing the disc touches while its center moves straight from `a` to `b`.
    pub fn contact_along(&self, a: [f64; 2], b: [f64; 2]) -> Option<Contact> {
        self.contact_among(None, a, b)
    }

    /// What the disc could touch while its center stays within `reach` of `p`, into `near`:
    /// everything farther cannot be touched by any segment in that disc (the route search asks
    /// once per expansion, then tests each move's segments against these alone).
    fn near(&self, p: [f64; 2], reach: f64, near: &mut Near) {
        let r = self.robot_radius;
        let [x0, y0, x1, y1] = self.bounds;
        let edge_gap = (p[0] - x0).min(x1 - p[0]).min(p[1] - y0).min(y1 - p[1]) - r;
        // With a margin for rounding: an obstacle left out is one no point within `reach` can
        // come within the robot's radius of (the map and the poses are finite: checked before).
        let reach = reach * (1.0 + 1e-9) + 1e-9;
        near.edge = edge_gap <= reach;
        near.corridor = self
            .corridor
            .as_ref()
            .is_some_and(|c| c.half_width - c.distance(p) <= reach);
        near.circles.clear();
        near.polygons.clear();
        for (i, c) in self.circles.iter().enumerate() {
            let gap = norm(sub(p, c.center)) - c.radius - r;
            if gap <= reach {
                near.circles.push(i);
            }
        }
        for (i, poly) in self.polygons.iter().enumerate() {
            if polygon_segment_distance(&poly.points, p, p) - r <= reach {
                near.polygons.push(i);
            }
        }
    }

    /// [`Map::contact_along`] among the obstacles in `near` only (all without).
    fn contact_among(&self, near: Option<&Near>, a: [f64; 2], b: [f64; 2]) -> Option<Contact> {
        let r = self.robot_radius;
        let [x0, y0, x1, y1] = self.bounds;
        // The free region for the center is the table shrunk by r: convex, so a segment is in it
        // when both ends are.
        let inside =
            |p: [f64; 2]| p[0] - r >= x0 && p[0] + r <= x1 && p[1] - r >= y0 && p[1] + r <= y1;
        if near.is_none_or(|n| n.edge) && !(inside(a) && inside(b)) {
            return Some(Contact::Edge);
        }
        if let Some(c) = &self.corridor
            && near.is_none_or(|n| n.corridor)
        {
            // Sampled at a quarter of the half-width: the polyline's corners are the only places
            // a segment with both ends inside can leave it, by less than that.
            let len = (b[0] - a[0]).hypot(b[1] - a[1]);
            let n = (len / (c.half_width / 4.0)).ceil().clamp(1.0, 1e4) as usize;
            for k in 0..=n {
                let t = k as f64 / n as f64;
                let p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
                if c.distance(p) > c.half_width {
                    return Some(Contact::Corridor);
                }
            }
        }
        let circle_hit = |i: usize| {
            let c = &self.circles[i];
            point_segment_distance(c.center, a, b) < c.radius + r
        };
        let polygon_hit = |i: usize| {
            let poly = &self.polygons[i];
            polygon_segment_distance(&poly.points, a, b) < r || (r == 0.0 && touches(poly, a, b))
        };
        match near {
            None => (0..self.circles.len())
                .find(|&i| circle_hit(i))
                .map(Contact::Circle)
                .or_else(|| {
                    (0..self.polygons.len())
                        .find(|&i| polygon_hit(i))
                        .map(Contact::Polygon)
                }),
            Some(n) => n
                .circles
                .iter()
                .copied()
                .find(|&i| circle_hit(i))
                .map(Contact::Circle)
                .or_else(|| {
                    n.polygons
                        .iter()
                        .copied()
                        .find(|&i| polygon_hit(i))
                        .map(Contact::Polygon)
                }),
        }
    }
}

/// The obstacles near one point of the search ([`Map::near`]), by index into the map's lists.
#[derive(Debug, Default)]
struct Near {
    edge: bool,
    corridor: bool,
    circles: Vec<usize>,
    polygons: Vec<usize>,
}

fn touches(poly: &Polygon, a: [f64; 2], b: [f64; 2]) -> bool {
    polygon_segment_distance(&poly.points, a, b) == 0.0
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

fn cross(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

/// Distance from `p` to the segment a-b.
pub fn point_segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    norm(sub(p, closest_on_segment(p, a, b)))
}

/// Its square, for comparisons among distances (infinite beyond f64's squares).
fn point_segment_distance2(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let d = sub(p, closest_on_segment(p, a, b));
    dot(d, d)
}

fn closest_on_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    let ab = sub(b, a);
    let len2 = dot(ab, ab);
    let t = if !len2.is_finite() {
        // The squares overflow: the same projection on the segment scaled to length ~1.
        let k = ab[0].abs().max(ab[1].abs());
        let (u, w) = (sub(b, a), sub(p, a));
        let (u, w) = ([u[0] / k, u[1] / k], [w[0] / k, w[1] / k]);
        (dot(w, u) / dot(u, u)).clamp(0.0, 1.0)
    } else if len2 > 0.0 {
        (dot(sub(p, a), ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    [a[0] + t * ab[0], a[1] + t * ab[1]]
}

/// A vector's length. The square root of the squares: the search's collision tests take most of
/// its time, and libm's `hypot` was half of it; `hypot` only where the squares overflow
/// (coordinates beyond 1e154, which a map may hold).
fn norm(d: [f64; 2]) -> f64 {
    let n2 = dot(d, d);
    if n2.is_finite() {
        n2.sqrt()
    } else {
        d[0].hypot(d[1])
    }
}

fn segments_cross(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> bool {
    let d1 = cross(sub(b, a), sub(c, a));
    let d2 = cross(sub(b, a), sub(d, a));
    let d3 = cross(sub(d, c), sub(a, c));
    let d4 = cross(sub(d, c), sub(b, c));
    ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
}

fn point_in_polygon(p: [f64; 2], pts: &[[f64; 2]]) -> bool {
    let mut inside = false;
    let n = pts.len();
    for i in 0..n {
        let (a, b) = (pts[i], pts[(i + 1) % n]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if p[0] < x {
                inside = !inside;
            }
        }
    }
    inside
}

/// Distance from the segment a-b to a polygon (0 when they overlap).
pub fn polygon_segment_distance(pts: &[[f64; 2]], a: [f64; 2], b: [f64; 2]) -> f64 {
    if point_in_polygon(a, pts) || point_in_polygon(b, pts) {
        return 0.0;
    }
    let n = pts.len();
    let mut best2 = f64::INFINITY;
    for i in 0..n {
        let (c, d) = (pts[i], pts[(i + 1) % n]);
        if segments_cross(a, b, c, d) {
            return 0.0;
        }
        best2 = best2
            .min(point_segment_distance2(c, a, b))
            .min(point_segment_distance2(d, a, b))
            .min(point_segment_distance2(a, c, d))
            .min(point_segment_distance2(b, c, d));
    }
    if best2.is_finite() {
        return best2.sqrt();
    }
    // Squares beyond f64's: the lengths themselves.
    (0..n)
        .map(|i| {
            let (c, d) = (pts[i], pts[(i + 1) % n]);
            point_segment_distance(c, a, b)
                .min(point_segment_distance(d, a, b))
                .min(point_segment_distance(a, c, d))
                .min(point_segment_distance(b, c, d))
        })
        .fold(f64::INFINITY, f64::min)
}

/// A gait a route may use: a name for people, and its closed walk.
#[derive(Debug, Clone, PartialEq)]
pub struct LibraryGait {
    pub name: String,
    pub gait: Gait,
}

/// What the library of gaits is planned with: each gait is the planner's optimum for its task
/// under these bounds, on the current rewards and graph (stuck limbs already removed from it).
#[derive(Debug, Clone, PartialEq)]
pub struct LibrarySpec {
    /// len(L) <= l_max for every gait.
    pub l_max: u32,
    /// Translations: |J| of the two other components at most this (length unit; degrees).
    pub eps_xy: f64,
    pub eps_theta: f64,
    /// Turning gaits: forward (+x) with J_theta held within 1 degree of each of these.
    pub turns_deg: Vec<f64>,
    /// Each plan's time limit, seconds.
    pub time_limit_s: f64,
}

impl Default for LibrarySpec {
    fn default() -> Self {
        LibrarySpec {
            l_max: 8,
            eps_xy: 0.5,
            eps_theta: 3.0,
            turns_deg: vec![-20.0, -10.0, 10.0, 20.0],
            time_limit_s: 2.0,
        }
    }
}

/// One gait of a library, with what a navigator needs of it.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedGait {
    pub gait: LibraryGait,
    /// One period's exact motion, from its first state.
    pub period: Pose2,
    /// One period's time, seconds.
    pub seconds: f64,
    /// The spread of one period's J(L): the square root of the summed variances of its arcs
    /// (samples taken as independent); None while an arc has fewer than two samples.
    pub sigma: Option<crate::rewards::Reward>,
}

/// The gaits a navigator composes, from the current rewards: translations along +x, -x, +y, -y,
/// rotations either way in place, and forward gaits that turn by given amounts per period. A task
/// with no gait under the bounds (a stuck limb can take away turning, say) is left out and named
/// in the second list, with the planner's reason. Gaits found twice are kept once.
pub fn gait_library(
    graph: &Graph,
    rewards: &Rewards,
    times: &TransitionTimes,
    spec: &LibrarySpec,
) -> (Vec<PlannedGait>, Vec<(String, crate::optimize::PlanError)>) {
    use crate::optimize::{PlanRequest, plan};
    use crate::task::{Bound, Objective};
    let mut asks: Vec<(String, PlanRequest)> = Vec::new();
    for objective in [
        Objective::PlusX,
        Objective::MinusX,
        Objective::PlusY,
        Objective::MinusY,
    ] {
        let mut r = PlanRequest::new(objective, spec.l_max);
        match objective {
            Objective::PlusX | Objective::MinusX => r.bounds.y = Bound::symmetric(spec.eps_xy),
            _ => r.bounds.x = Bound::symmetric(spec.eps_xy),
        }
        r.bounds.theta = Bound::symmetric(spec.eps_theta);
        asks.push((format!("translate {}", objective.name()), r));
    }
    for objective in [Objective::PlusTheta, Objective::MinusTheta] {
        let mut r = PlanRequest::new(objective, spec.l_max);
        r.bounds.x = Bound::symmetric(spec.eps_xy);
        r.bounds.y = Bound::symmetric(spec.eps_xy);
        asks.push((format!("rotate {}", objective.name()), r));
    }
    for &turn in &spec.turns_deg {
        let mut r = PlanRequest::new(Objective::PlusX, spec.l_max);
        r.bounds.theta = Bound {
            lo: turn - 1.0,
            hi: turn + 1.0,
        };
        asks.push((format!("turn {turn:+} deg"), r));
    }
    let mut out: Vec<PlannedGait> = Vec::new();
    let mut missing = Vec::new();
    for (name, mut req) in asks {
        req.time_limit_s = spec.time_limit_s;
        let gait = match plan(graph, rewards, &req) {
            Ok(p) if !p.gait.is_empty() => p.gait,
            Ok(_) => {
                missing.push((name, crate::optimize::PlanError::Infeasible));
                continue;
            }
            Err(e) => {
                missing.push((name, e));
                continue;
            }
        };
        if out.iter().any(|g| same_cycle(&g.gait.gait, &gait)) {
            continue;
        }
        let Ok(motion) = crate::motion::WalkMotion::of_gait(&gait, rewards) else {
            continue;
        };
        let mut seconds = 0.0;
        let mut var = Some(crate::rewards::Reward::ZERO);
        for t in gait.transitions() {
            seconds += times.get(t).unwrap_or(f64::NAN);
            var = match (var, rewards.get(t).and_then(|a| a.variance())) {
                (Some(v), Some(a)) => Some(v + a),
                _ => None,
            };
        }
        if !(seconds.is_finite() && seconds > 0.0) {
            continue;
        }
        out.push(PlannedGait {
            gait: LibraryGait { name, gait },
            period: motion.end(),
            seconds,
            sigma: var
                .map(|v| crate::rewards::Reward::new(v.dx.sqrt(), v.dy.sqrt(), v.dtheta.sqrt())),
        });
    }
    (out, missing)
}

/// The search lattice and the default arrival tolerance for a library, by one rule for every
/// caller (the command line, the daemon's navigator): cells half the longest period's stride
/// and 20 degrees, a tolerance a quarter of that stride.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lattice {
    pub cell: f64,
    pub cell_deg: f64,
    /// The longest period's straight-line stride.
    pub stride: f64,
}

impl Lattice {
    /// None when no gait of the library moves the robot.
    pub fn of(library: &[PlannedGait]) -> Option<Lattice> {
        let stride = library
            .iter()
            .map(|p| p.period.x.hypot(p.period.y))
            .filter(|d| d.is_finite())
            .fold(0.0, f64::max);
        (stride > 0.0).then_some(Lattice {
            cell: stride / 2.0,
            cell_deg: 20.0,
            stride,
        })
    }

    pub fn default_tolerance(&self) -> f64 {
        self.stride / 4.0
    }
}

/// Whether two closed walks are the same cycle entered at different states.
fn same_cycle(a: &Gait, b: &Gait) -> bool {
    a.len() == b.len()
        && b.start()
            .and_then(|s| a.starting_at(s))
            .is_some_and(|r| r.walk() == b.walk())
}

/// Where to go: a position within `tolerance`, and optionally a heading (radians) within
/// `heading_tolerance` (radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Goal {
    pub x: f64,
    pub y: f64,
    pub tolerance: f64,
    pub heading: Option<(f64, f64)>,
}

impl Goal {
    fn reached(&self, p: Pose2) -> bool {
        let close = norm([p.x - self.x, p.y - self.y]) <= self.tolerance;
        close
            && self.heading.is_none_or(|(h, tol)| {
                crate::motion::wrap_deg((p.theta - h).to_degrees()).abs() <= tol.to_degrees()
            })
    }
}

/// Everything that defines one route search.
#[derive(Debug, Clone)]
pub struct RouteRequest<'a> {
    pub map: &'a Map,
    pub graph: &'a Graph,
    pub rewards: &'a Rewards,
    pub times: &'a TransitionTimes,
    pub library: &'a [LibraryGait],
    pub start: Pose2,
    pub start_state: State,
    pub goal: Goal,
    /// The lattice: period boundaries closer than this (x and y) and `cell_deg` in heading, in
    /// the same behaviour state, count as one.
    pub cell: f64,
    pub cell_deg: f64,
    /// At most this many moves are expanded (memory and time stay bounded).
    pub max_expansions: usize,
    /// And at most this long, in seconds (None: no limit but `max_expansions`).
    pub time_limit_s: Option<f64>,
    /// The state the route must end in, by one more transition from wherever it arrives (a
    /// robot that stops relaxes: its limbs cannot be held on, so the daemon ends routes in the
    /// relaxed state and counts that last arc's motion); None: it may end in any state.
    pub end_state: Option<State>,
}

/// One piece of a route: a transit to a gait, periods of it, or the final prefix.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// The gait's name, or "transit".
    pub gait: String,
    /// The states walked, the first being where the segment starts.
    pub walk: Vec<State>,
    /// Whole periods of the gait (0 for a transit; a final prefix counts as 0 whole periods).
    pub periods: u32,
}

/// A planned route.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// Every state from the start state on, one per transition.
    pub walk: Vec<State>,
    /// The pose at the start and after each transition (`walk.len()` poses).
    pub poses: Vec<Pose2>,
    pub segments: Vec<Segment>,
    pub time_s: f64,
    /// The search ended by taking this route from its queue (fastest on its lattice), not on its
    /// budget.
    pub optimal: bool,
    pub expansions: usize,
}

impl Route {
    pub fn transitions(&self) -> usize {
        self.walk.len().saturating_sub(1)
    }
}

/// Why no route.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum RouteError {
    #[error("bad map: {0}")]
    Map(#[from] MapError),
    #[error("the goal ({x}, {y}) is outside the table (the robot's disc cannot be there)")]
    GoalOffTable { x: f64, y: f64 },
    #[error(
        "the goal ({x}, {y}) is inside obstacle {contact:?}: no pose within the tolerance is clear"
    )]
    GoalBlocked { x: f64, y: f64, contact: Contact },
    #[error("the start pose touches {0:?}")]
    StartBlocked(Contact),
    #[error("the start state is not on the graph of allowed transitions")]
    StartState,
    #[error("the start or goal is not finite, or the tolerance is not > 0")]
    NotFinite,
    #[error("the lattice cells must be finite and > 0")]
    Cell,
    #[error("no gait in the library moves the robot (every gait is empty or has no rewards)")]
    NoGait,
    #[error(
        "no route: every pose reachable from the start ({expansions} moves) was searched and none \
         is within the tolerance of the goal (enclosed by obstacles, or no gait reaches it)"
    )]
    Unreachable { expansions: usize },
    #[error("no route found within the budget ({expansions} moves searched)")]
    Budget { expansions: usize },
}

/// A precomputed move: from a behaviour state, transit (if needed) then one period of a gait.
#[derive(Debug, Clone)]
struct Move {
    gait: usize,
    /// States from the move's first to its last (transit then period).
    states: Vec<State>,
    /// How many of the transitions are the transit.
    transit: usize,
    /// Pose after each transition, relative to the move's start.
    rel: Vec<Pose2>,
    /// Time after each transition.
    cum_t: Vec<f64>,
    /// How far from its start the move's center ever gets: the farthest of `rel` (each segment
    /// lies between two of them, so within this disc too).
    reach: f64,
}

#[derive(Debug, Clone, Copy)]
struct Node {
    pose: Pose2,
    state: State,
    g: f64,
    parent: Option<usize>,
    /// The move that led here, and how many of its transitions (all, or a prefix for an arrival).
    step: Option<(usize, usize)>,
    /// An arrival that ends with one more transition into [`RouteRequest::end_state`].
    settle: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Queued {
    f: f64,
    g: f64,
    node: usize,
    arrival: bool,
}

impl Eq for Queued {}

impl Ord for Queued {
    fn cmp(&self, o: &Self) -> Ordering {
        // Min-heap on f; among equals, arrivals first, then the deeper (larger g) node.
        o.f.total_cmp(&self.f)
            .then(self.arrival.cmp(&o.arrival))
            .then(self.g.total_cmp(&o.g))
    }
}

impl PartialOrd for Queued {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

fn moves_from(req: &RouteRequest<'_>, s: State) -> Vec<Move> {
    let mut out = Vec::new();
    for (gi, lg) in req.library.iter().enumerate() {
        if lg.gait.is_empty() {
            continue;
        }
        let (transit, period) = match lg.gait.starting_at(s) {
            Some(g) => (vec![s], g),
            None => {
                let Some(start) = lg.gait.start() else {
                    continue;
                };
                let Some(path) = transit_path(req.graph, s, start) else {
                    continue;
                };
                (path, lg.gait.clone())
            }
        };
        let mut states = transit.clone();
        states.extend_from_slice(&period.walk()[1..]);
        let mut rel = Vec::with_capacity(states.len());
        let mut cum_t = Vec::with_capacity(states.len());
        let (mut pose, mut t) = (Pose2::ORIGIN, 0.0);
        let mut ok = true;
        for w in states.windows(2) {
            let tr = Transition::new(w[0], w[1]);
            match (req.rewards.mean(tr), req.times.get(tr)) {
                (Some(r), Some(dt)) if r.is_finite() && dt.is_finite() && dt > 0.0 => {
                    pose = pose.then(r);
                    t += dt;
                    rel.push(pose);
                    cum_t.push(t);
                }
                _ => {
                    ok = false;
                    break;
                }
            }
        }
        if ok && !rel.is_empty() {
            let reach = rel
                .iter()
                .map(|p| p.distance(Pose2::ORIGIN))
                .fold(0.0, f64::max);
            out.push(Move {
                gait: gi,
                transit: transit.len() - 1,
                states,
                rel,
                cum_t,
                reach,
            });
        }
    }
    out
}

/// The fastest route from `req.start` to `req.goal` (see the module's documentation).
pub fn plan_route(req: &RouteRequest<'_>) -> Result<Route, RouteError> {
    req.map.validate()?;
    let (start, goal) = (req.start, req.goal);
    let finite_goal = goal.x.is_finite()
        && goal.y.is_finite()
        && goal.tolerance.is_finite()
        && goal.tolerance > 0.0
        && goal
            .heading
            .is_none_or(|(h, t)| h.is_finite() && t.is_finite() && t >= 0.0);
    if !(start.is_finite() && finite_goal) {
        return Err(RouteError::NotFinite);
    }
    let cells_ok = req.cell.is_finite() && req.cell > 0.0;
    if !(cells_ok && req.cell_deg.is_finite() && req.cell_deg > 0.0) {
        return Err(RouteError::Cell);
    }
    if !req.graph.contains_state(req.start_state) {
        return Err(RouteError::StartState);
    }
    if let Some(c) = req.map.contact_at([start.x, start.y]) {
        return Err(RouteError::StartBlocked(c));
    }
    check_goal(req.map, goal)?;

    // Moves from each behaviour state, computed when first needed.
    let mut moves: HashMap<State, Vec<Move>> = HashMap::new();
    // The heuristic. A route is whole moves, then at most one prefix of a move. A whole move
    // covers at most v_move per second; a prefix at most v_move * t + reach. So a route of time T
    // covers at most v_move * T + reach, and T >= (distance - tolerance - reach) / v_move never
    // overestimates (much tighter than the fastest single transition's speed: on the paper's
    // table a period averages well under its best arc).
    for s in req.graph.states() {
        let ms = moves_from(req, s);
        moves.insert(s, ms);
    }
    let mut v_move: f64 = 0.0;
    for m in moves.values().flatten() {
        if let (Some(p), Some(&t)) = (m.rel.last(), m.cum_t.last()) {
            v_move = v_move.max(p.distance(Pose2::ORIGIN) / t);
        }
    }
    if v_move <= 0.0 || !v_move.is_finite() {
        return Err(RouteError::NoGait);
    }
    let mut reach: f64 = 0.0;
    let mut settle_reach: f64 = 0.0;
    for m in moves.values().flatten() {
        for (p, &t) in m.rel.iter().zip(&m.cum_t) {
            reach = reach.max(p.distance(Pose2::ORIGIN) - v_move * t);
        }
    }
    // The last transition into the end state moves the robot too: at most its longest arc.
    if let Some(r) = req.end_state {
        for s in req.graph.states().into_iter().filter(|&s| s != r) {
            if let Some(m) = req.rewards.mean(Transition::new(s, r))
                && m.is_finite()
            {
                settle_reach = settle_reach.max(m.dx.hypot(m.dy));
            }
        }
    }
    let reach = reach + settle_reach;
    let h = |p: Pose2| {
        let (dx, dy) = (p.x - goal.x, p.y - goal.y);
        ((dx * dx + dy * dy).sqrt() - goal.tolerance - reach).max(0.0) / v_move
    };
    // Where a route that stops at pose p in state s ends: there, or (with an end state) one
    // transition further; None when that transition is not allowed, unknown, or hits something.
    let settle_of = |p: Pose2, s: State| -> Option<(Pose2, f64, State, bool)> {
        match req.end_state {
            Some(r) if r != s => {
                let tr = Transition::new(s, r);
                if !req.graph.contains(tr) {
                    return None;
                }
                let (rw, dt) = (req.rewards.mean(tr)?, req.times.get(tr)?);
                if !(rw.is_finite() && dt.is_finite() && dt > 0.0) {
                    return None;
                }
                let q = p.then(rw);
                req.map
                    .contact_along([p.x, p.y], [q.x, q.y])
                    .is_none()
                    .then_some((q, dt, r, true))
            }
            _ => Some((p, 0.0, s, false)),
        }
    };

    let clock = std::time::Instant::now();
    let mut nodes = vec![Node {
        pose: start,
        state: req.start_state,
        g: 0.0,
        parent: None,
        step: None,
        settle: false,
    }];
    let mut heap = BinaryHeap::new();
    let mut closed: HashMap<(i64, i64, i64, State), ()> = HashMap::new();
    if let Some((q, dt, state, settle)) = settle_of(start, req.start_state)
        && goal.reached(q)
    {
        if settle {
            nodes.push(Node {
                pose: q,
                state,
                g: dt,
                parent: Some(0),
                step: None,
                settle,
            });
        }
        return Ok(build(req, &nodes, &moves, nodes.len() - 1, true, 0));
    }
    heap.push(Queued {
        f: h(start),
        g: 0.0,
        node: 0,
        arrival: false,
    });
    let mut expansions = 0usize;
    let mut budget_hit = false;
    let mut near = Near::default();
    while let Some(q) = heap.pop() {
        if q.arrival {
            return Ok(build(req, &nodes, &moves, q.node, !budget_hit, expansions));
        }
        if budget_hit {
            continue; // only arrivals already queued are taken now
        }
        let n = nodes[q.node];
        let key = cell_key(n.pose, n.state, req.cell, req.cell_deg);
        if closed.insert(key, ()).is_some() {
            continue;
        }
        expansions += 1;
        if expansions >= req.max_expansions
            || req
                .time_limit_s
                .is_some_and(|lim| clock.elapsed().as_secs_f64() > lim)
        {
            budget_hit = true;
        }
        let Some(ms) = moves.get(&n.state) else {
            continue;
        };
        // What these moves could touch, once: each segment is then tested against it alone.
        let reach = ms.iter().map(|m| m.reach).fold(0.0, f64::max);
        req.map.near([n.pose.x, n.pose.y], reach, &mut near);
        for (mi, m) in ms.iter().enumerate() {
            let mut prev = [n.pose.x, n.pose.y];
            // A prefix that arrives ends the move: whatever follows from its end arrives later.
            let (mut blocked, mut arrived) = (false, false);
            for (k, rel) in m.rel.iter().enumerate() {
                let p = n.pose.compose(*rel);
                if req
                    .map
                    .contact_among(Some(&near), prev, [p.x, p.y])
                    .is_some()
                {
                    blocked = true;
                    break;
                }
                prev = [p.x, p.y];
                if let Some((p, dt, state, settle)) = settle_of(p, m.states[k + 1])
                    && goal.reached(p)
                {
                    let g = n.g + m.cum_t[k] + dt;
                    nodes.push(Node {
                        pose: p,
                        state,
                        g,
                        parent: Some(q.node),
                        step: Some((mi, k + 1)),
                        settle,
                    });
                    heap.push(Queued {
                        f: g,
                        g,
                        node: nodes.len() - 1,
                        arrival: true,
                    });
                    arrived = true;
                    break;
                }
            }
            if blocked || arrived {
                continue;
            }
            let end = n.pose.compose(m.rel[m.rel.len() - 1]);
            let state = m.states[m.states.len() - 1];
            if closed.contains_key(&cell_key(end, state, req.cell, req.cell_deg)) {
                continue;
            }
            let g = n.g + m.cum_t[m.cum_t.len() - 1];
            nodes.push(Node {
                pose: end,
                state,
                g,
                parent: Some(q.node),
                step: Some((mi, m.rel.len())),
                settle: false,
            });
            heap.push(Queued {
                f: g + h(end),
                g,
                node: nodes.len() - 1,
                arrival: false,
            });
        }
    }
    if budget_hit {
        Err(RouteError::Budget { expansions })
    } else {
        Err(RouteError::Unreachable { expansions })
    }
}

/// Follows a path: leg by leg through `path`'s waypoints, the robot's center within
/// `half_width` of the polyline throughout, each intermediate waypoint passed within
/// `half_width`, the last reached within `req.goal.tolerance` (and heading, when given). Each leg
/// is the fastest on its lattice; the whole is the legs joined (`optimal` when every leg is).
pub fn follow_path(
    req: &RouteRequest<'_>,
    path: &[[f64; 2]],
    half_width: f64,
) -> Result<Route, RouteError> {
    let mut map = req.map.clone();
    let mut points = vec![[req.start.x, req.start.y]];
    points.extend_from_slice(path);
    map.corridor = Some(Corridor { points, half_width });
    map.validate()?;
    let mut whole: Option<Route> = None;
    let (mut pose, mut state) = (req.start, req.start_state);
    for (k, w) in path.iter().enumerate() {
        let last = k + 1 == path.len();
        let goal = if last {
            Goal {
                x: w[0],
                y: w[1],
                ..req.goal
            }
        } else {
            Goal {
                x: w[0],
                y: w[1],
                tolerance: half_width,
                heading: None,
            }
        };
        let leg_req = RouteRequest {
            map: &map,
            start: pose,
            start_state: state,
            goal,
            // Only the last leg stops; the others flow into the next.
            end_state: if last { req.end_state } else { None },
            ..req.clone()
        };
        let leg = plan_route(&leg_req)?;
        pose = leg.poses[leg.poses.len() - 1];
        state = leg.walk[leg.walk.len() - 1];
        whole = Some(match whole {
            None => leg,
            Some(mut r) => {
                r.walk.extend_from_slice(&leg.walk[1..]);
                r.poses.extend_from_slice(&leg.poses[1..]);
                r.segments.extend(leg.segments);
                r.time_s += leg.time_s;
                r.optimal &= leg.optimal;
                r.expansions += leg.expansions;
                r
            }
        });
    }
    whole.ok_or(RouteError::Map(MapError::Corridor))
}

/// Refuses a goal the robot's disc cannot be at: off the table by more than the tolerance, or
/// with its whole tolerance disc inside obstacles (what [`plan_route`] checks before searching).
pub fn check_goal(map: &Map, goal: Goal) -> Result<(), RouteError> {
    let [x0, y0, x1, y1] = map.bounds;
    let r = map.robot_radius;
    // The nearest place on the table the disc's center may be.
    let nearest = [goal.x.clamp(x0 + r, x1 - r), goal.y.clamp(y0 + r, y1 - r)];
    if (nearest[0] - goal.x).hypot(nearest[1] - goal.y) > goal.tolerance {
        return Err(RouteError::GoalOffTable {
            x: goal.x,
            y: goal.y,
        });
    }
    // Blocked when the goal's whole tolerance disc is covered: sampled on rings (a refusal here
    // only saves the search; a goal that passes may still be unreachable).
    let mut clear = map.contact_at(nearest).is_none();
    let rings = 4;
    for i in 1..=rings {
        if clear {
            break;
        }
        let rad = goal.tolerance * f64::from(i) / f64::from(rings);
        for k in 0..16 {
            let a = f64::from(k) * std::f64::consts::TAU / 16.0;
            if map
                .contact_at([goal.x + rad * a.cos(), goal.y + rad * a.sin()])
                .is_none()
            {
                clear = true;
                break;
            }
        }
    }
    match map.contact_at([goal.x, goal.y]) {
        Some(contact) if !clear => Err(RouteError::GoalBlocked {
            x: goal.x,
            y: goal.y,
            contact,
        }),
        _ => Ok(()),
    }
}

fn cell_key(p: Pose2, s: State, cell: f64, cell_deg: f64) -> (i64, i64, i64, State) {
    // Saturating float-to-int casts: poses are on the (finite) table.
    let th = crate::motion::wrap_deg(p.theta.to_degrees());
    (
        (p.x / cell).floor() as i64,
        (p.y / cell).floor() as i64,
        ((th + 180.0) / cell_deg).floor() as i64,
        s,
    )
}

fn build(
    req: &RouteRequest<'_>,
    nodes: &[Node],
    moves: &HashMap<State, Vec<Move>>,
    last: usize,
    optimal: bool,
    expansions: usize,
) -> Route {
    let mut chain = Vec::new();
    let mut at = Some(last);
    while let Some(i) = at {
        chain.push(i);
        at = nodes[i].parent;
    }
    chain.reverse();
    let mut walk = vec![req.start_state];
    let mut poses = vec![req.start];
    let mut segments: Vec<Segment> = Vec::new();
    for w in chain.windows(2) {
        let (from, to) = (nodes[w[0]], nodes[w[1]]);
        if let Some((mi, k)) = to.step
            && let Some(m) = moves.get(&from.state).and_then(|ms| ms.get(mi))
        {
            add_move(req, m, from.pose, k, &mut walk, &mut poses, &mut segments);
        }
        if to.settle {
            let from_state = walk[walk.len() - 1];
            walk.push(to.state);
            poses.push(to.pose);
            segments.push(Segment {
                gait: "settle".into(),
                walk: vec![from_state, to.state],
                periods: 0,
            });
        }
    }
    Route {
        walk,
        poses,
        segments,
        time_s: nodes[last].g,
        optimal,
        expansions,
    }
}

/// Appends the first `k` transitions of move `m`, started at `at`, to a route being built.
fn add_move(
    req: &RouteRequest<'_>,
    m: &Move,
    at: Pose2,
    k: usize,
    walk: &mut Vec<State>,
    poses: &mut Vec<Pose2>,
    segments: &mut Vec<Segment>,
) {
    for j in 0..k {
        walk.push(m.states[j + 1]);
        poses.push(at.compose(m.rel[j]));
    }
    if m.transit > 0 {
        segments.push(Segment {
            gait: "transit".into(),
            walk: m.states[..=m.transit.min(k)].to_vec(),
            periods: 0,
        });
    }
    if k > m.transit {
        let name = req.library[m.gait].name.clone();
        let whole = k == m.states.len() - 1;
        let part = m.states[m.transit..=k].to_vec();
        match segments.last_mut() {
            Some(seg) if seg.gait == name && whole && seg.periods > 0 => {
                seg.periods += 1;
                seg.walk.extend_from_slice(&part[1..]);
            }
            _ => segments.push(Segment {
                gait: name,
                walk: part,
                periods: u32::from(whole),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Model;
    use crate::rewards::{ArcStats, Reward};
    use proptest::prelude::*;

    /// Two limbs: from 00, "forward" (00 10 00) steps `fwd` ahead, "left" (00 01 00) and
    /// "right" (00 11 00) turn by `turn` degrees either way; every other arc moves a little
    /// (rewards as learned: continuous, never exactly zero).
    fn robot(fwd: f64, turn: f64) -> (Graph, Rewards, TransitionTimes, Vec<LibraryGait>) {
        let m = Model::sma(2).unwrap();
        let g = Graph::complete(m);
        let s = |t: &str| m.parse_state(t).unwrap();
        let mut rw = Rewards::new(m);
        for t in g.transitions() {
            let k = (t.from.index() * 4 + t.to.index()) as f64;
            rw.set(
                t,
                ArcStats::from_mean(Reward::new(0.01 * k, -0.005 * k, 0.3 * k), 1),
            )
            .unwrap();
        }
        let mut arc = |a: &str, b: &str, r: Reward| {
            rw.set(Transition::new(s(a), s(b)), ArcStats::from_mean(r, 1))
                .unwrap();
        };
        arc("00", "10", Reward::new(fwd, 0.02, 0.5));
        arc("10", "00", Reward::new(0.05, -0.01, -0.4));
        arc("00", "01", Reward::new(0.03, 0.01, turn));
        arc("01", "00", Reward::new(0.0, 0.02, 1.0));
        arc("00", "11", Reward::new(0.02, -0.02, -turn));
        arc("11", "00", Reward::new(-0.01, 0.0, -1.0));
        let times = TransitionTimes::uniform(m, 1.0);
        let gait = |name: &str, w: [&str; 3]| LibraryGait {
            name: name.into(),
            gait: Gait::from_walk(w.iter().map(|x| s(x)).collect(), &g).unwrap(),
        };
        let lib = vec![
            gait("forward", ["00", "10", "00"]),
            gait("left", ["00", "01", "00"]),
            gait("right", ["00", "11", "00"]),
        ];
        (g, rw, times, lib)
    }

    fn request<'a>(
        map: &'a Map,
        g: &'a Graph,
        rw: &'a Rewards,
        times: &'a TransitionTimes,
        lib: &'a [LibraryGait],
        goal: (f64, f64),
    ) -> RouteRequest<'a> {
        RouteRequest {
            map,
            graph: g,
            rewards: rw,
            times,
            library: lib,
            start: Pose2::new(1.0, 1.0, 0.0),
            start_state: g.model().state(0).unwrap(),
            goal: Goal {
                x: goal.0,
                y: goal.1,
                tolerance: 0.3,
                heading: None,
            },
            cell: 0.25,
            cell_deg: 10.0,
            max_expansions: 200_000,
            time_limit_s: None,
            end_state: None,
        }
    }

    #[test]
    fn straight_ahead_takes_whole_periods_then_a_prefix() {
        let (g, rw, times, lib) = robot(1.0, 30.0);
        let map = Map::table([0.0, 0.0, 10.0, 3.0], 0.2);
        let r = plan_route(&request(&map, &g, &rw, &times, &lib, (4.0, 1.0))).unwrap();
        // Two forward periods (1.05 ahead each, 2 transitions), then a step that is a prefix of
        // a third: its own segment, with no whole period.
        let kinds: Vec<_> = r
            .segments
            .iter()
            .map(|s| (s.gait.as_str(), s.periods))
            .collect();
        assert_eq!(kinds, [("forward", 2), ("forward", 0)], "{:?}", r.segments);
        assert_eq!(r.transitions(), 5, "{:?}", r.walk);
        assert!((r.time_s - 5.0).abs() < 1e-9);
        let end = r.poses[r.poses.len() - 1];
        assert!((end.x - 4.0).hypot(end.y - 1.0) <= 0.3, "{end:?}");
        assert!(r.optimal);
        assert_eq!(r.poses.len(), r.walk.len());
    }

    #[test]
    fn a_route_with_an_end_state_ends_there_and_counts_the_last_arc() {
        let (g, rw, times, lib) = robot(1.0, 30.0);
        let map = Map::table([0.0, 0.0, 10.0, 3.0], 0.2);
        let relaxed = g.model().state(0).unwrap();
        let mut req = request(&map, &g, &rw, &times, &lib, (4.0, 1.0));
        let free = plan_route(&req).unwrap();
        assert_ne!(free.walk.last(), Some(&relaxed), "{:?}", free.walk);
        req.end_state = Some(relaxed);
        let r = plan_route(&req).unwrap();
        assert_eq!(r.walk.last(), Some(&relaxed), "{:?}", r.walk);
        // The poses are the exact composition of every arc, the settling one included.
        let mut p = req.start;
        for (w, pose) in r.walk.windows(2).zip(&r.poses[1..]) {
            p = p.then(rw.mean(Transition::new(w[0], w[1])).unwrap());
            assert!(p.distance(*pose) < 1e-9);
        }
        assert!((p.x - 4.0).hypot(p.y - 1.0) <= 0.3, "{p:?}");
        assert!(r.time_s >= free.time_s);
        // Already at the goal but not relaxed: one settling transition.
        req.start_state = g.model().parse_state("10").unwrap();
        req.goal.x = 1.05;
        let settle = plan_route(&req).unwrap();
        assert_eq!(settle.walk, vec![req.start_state, relaxed]);
        assert_eq!(settle.segments[0].gait, "settle");
    }

    #[test]
    fn a_wall_across_the_table_leaves_the_goal_unreachable() {
        let (g, rw, times, lib) = robot(0.5, 30.0);
        let mut map = Map::table([0.0, 0.0, 10.0, 4.0], 0.2);
        map.polygons.push(Polygon {
            points: vec![[5.0, -1.0], [5.5, -1.0], [5.5, 5.0], [5.0, 5.0]],
        });
        let e = plan_route(&request(&map, &g, &rw, &times, &lib, (8.0, 2.0))).unwrap_err();
        assert!(matches!(e, RouteError::Unreachable { .. }), "{e}");
    }

    #[test]
    fn goals_off_the_table_or_inside_an_obstacle_are_refused_before_searching() {
        let (g, rw, times, lib) = robot(0.5, 30.0);
        let mut map = Map::table([0.0, 0.0, 10.0, 4.0], 0.2);
        map.circles.push(Circle {
            center: [7.0, 2.0],
            radius: 1.0,
        });
        let off = plan_route(&request(&map, &g, &rw, &times, &lib, (12.0, 2.0))).unwrap_err();
        assert!(matches!(off, RouteError::GoalOffTable { .. }), "{off}");
        let inside = plan_route(&request(&map, &g, &rw, &times, &lib, (7.0, 2.0))).unwrap_err();
        assert!(matches!(inside, RouteError::GoalBlocked { .. }), "{inside}");
    }

    #[test]
    fn contacts_hold_for_coordinates_whose_squares_overflow() {
        // 1e199 squared is beyond f64: the tests fall back to the lengths themselves.
        let mut map = Map::table([-1e201, -1e201, 1e201, 1e201], 1.0);
        map.circles.push(Circle {
            center: [1e199, 0.0],
            radius: 1e200,
        });
        assert_eq!(map.contact_at([0.0, 0.0]), Some(Contact::Circle(0)));
        assert_eq!(map.contact_at([0.0, 5e200]), None);
        map.circles.clear();
        map.polygons.push(Polygon {
            points: vec![[-1e200, 1e199], [1e200, 1e199], [0.0, 1e200]],
        });
        assert_eq!(map.contact_at([0.0, 0.0]), None, "1e199 below the polygon");
        assert_eq!(map.contact_at([0.0, 3e199]), Some(Contact::Polygon(0)));
        let mut near = Near::default();
        map.near([0.0, 0.0], 1e199, &mut near);
        assert_eq!(near.polygons, [0], "within reach of the polygon");
    }

    #[test]
    fn bad_maps_are_named() {
        let mut map = Map::table([0.0, 0.0, -1.0, 4.0], 0.2);
        assert!(matches!(map.validate(), Err(MapError::Bounds(_))));
        map.bounds = [0.0, 0.0, 1.0, 1.0];
        map.polygons.push(Polygon {
            points: vec![[0.0, 0.0], [1.0, f64::NAN], [1.0, 1.0]],
        });
        assert_eq!(
            map.validate().unwrap_err().to_string(),
            "polygon 0: every point must be finite"
        );
    }

    #[test]
    fn the_paper_tables_library_has_every_motion_and_its_exact_periods() {
        let text = include_str!("../../examples/paper-rewards.csv");
        let rw = Rewards::from_csv_inferred(text, 2).unwrap();
        let g = Graph::complete(rw.model());
        let times = TransitionTimes::uniform(rw.model(), 1.0);
        let (lib, missing) = gait_library(&g, &rw, &times, &LibrarySpec::default());
        let names: Vec<_> = lib.iter().map(|p| p.gait.name.as_str()).collect();
        for want in [
            "translate +x",
            "translate -x",
            "rotate +theta",
            "rotate -theta",
        ] {
            assert!(names.contains(&want), "{names:?}, missing {missing:?}");
        }
        for p in &lib {
            // The exact period against J(L): the same when the gait does not turn much.
            let j = p.gait.gait.reward(&rw).unwrap();
            assert!(
                (p.period.theta.to_degrees() - j.dtheta).abs() < 1e-9,
                "{}",
                p.gait.name
            );
            assert!((p.seconds - p.gait.gait.len() as f64).abs() < 1e-9);
            if p.gait.name == "translate +x" {
                assert!(p.period.x > 0.0 && j.dx > 0.0);
            }
        }
    }

    #[test]
    fn an_s_shaped_path_is_followed_within_its_corridor() {
        let (g, rw, times, lib) = robot(0.6, 30.0);
        let map = Map::table([0.0, 0.0, 12.0, 8.0], 0.2);
        let path = [[4.0, 1.0], [4.0, 4.0], [8.0, 4.0], [8.0, 7.0], [11.0, 7.0]];
        let req = request(&map, &g, &rw, &times, &lib, (11.0, 7.0));
        let r = follow_path(&req, &path, 0.8).unwrap();
        let corridor = Corridor {
            points: [[1.0, 1.0]].into_iter().chain(path).collect(),
            half_width: 0.8,
        };
        for p in &r.poses {
            assert!(
                corridor.distance([p.x, p.y]) <= 0.8 + 1e-9,
                "{p:?} left the corridor"
            );
        }
        for w in &path[..path.len() - 1] {
            let near = r
                .poses
                .iter()
                .map(|p| (p.x - w[0]).hypot(p.y - w[1]))
                .fold(f64::INFINITY, f64::min);
            assert!(near <= 0.8 + 1e-9, "waypoint {w:?} missed by {near}");
        }
        let end = r.poses[r.poses.len() - 1];
        assert!((end.x - 11.0).hypot(end.y - 7.0) <= 0.3 + 1e-9);
        assert!(resimulated_clear(&map, &rw, &r).is_ok());
    }

    #[test]
    fn the_picture_shows_the_obstacles_and_each_segment_with_its_gait() {
        let (g, rw, times, lib) = robot(0.6, 30.0);
        let mut map = Map::table([0.0, 0.0, 10.0, 6.0], 0.2);
        map.circles.push(Circle {
            center: [5.0, 1.5],
            radius: 0.8,
        });
        let req = request(&map, &g, &rw, &times, &lib, (8.0, 1.5));
        let r = plan_route(&req).unwrap();
        let svg = crate::render::route_svg(&map, &r, Some(&r.poses), Some(req.goal));
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(
            svg.matches("<circle").count(),
            3,
            "the obstacle, the start and the goal"
        );
        // One polyline per segment, and the walked path.
        assert_eq!(svg.matches("<polyline").count(), r.segments.len() + 1);
        for seg in &r.segments {
            assert!(svg.contains(&seg.gait), "{} not in the legend", seg.gait);
        }
    }

    fn resimulated_clear(map: &Map, rw: &Rewards, r: &Route) -> Result<(), String> {
        let mut p = r.poses[0];
        for (k, w) in r.walk.windows(2).enumerate() {
            let q = p.then(rw.mean(Transition::new(w[0], w[1])).ok_or("no reward")?);
            let planned = r.poses[k + 1];
            if q.distance(planned) > 1e-6 {
                return Err(format!("pose {k} differs from the re-simulation"));
            }
            if let Some(c) = map.contact_along([p.x, p.y], [q.x, q.y]) {
                return Err(format!("transition {k} touches {c:?}"));
            }
            p = q;
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// Every route, re-simulated exactly from the rewards transition by transition, stays
        /// clear of every obstacle and the table's edge and ends within the tolerance.
        #[test]
        fn routes_are_clear_and_arrive(
            obstacles in prop::collection::vec((1.0f64..9.0, 0.5f64..5.5, 0.2f64..0.9), 0..6),
            goal in (0.5f64..9.5, 0.5f64..5.5),
            turn in 15.0f64..60.0,
            fwd in 0.3f64..0.9,
            end_relaxed in any::<bool>(),
        ) {
            let (g, rw, times, lib) = robot(fwd, turn);
            let mut map = Map::table([0.0, 0.0, 10.0, 6.0], 0.2);
            for (x, y, r) in obstacles {
                if (x - 1.0).hypot(y - 1.0) > r + 0.5 {
                    map.circles.push(Circle { center: [x, y], radius: r });
                }
            }
            let mut req = request(&map, &g, &rw, &times, &lib, goal);
            req.max_expansions = 20_000;
            if end_relaxed {
                req.end_state = Some(g.model().state(0).unwrap());
            }
            match plan_route(&req) {
                Ok(r) => {
                    if let Some(s) = req.end_state {
                        prop_assert_eq!(r.walk.last(), Some(&s));
                    }
                    prop_assert!(resimulated_clear(&map, &rw, &r).is_ok(), "{:?}", resimulated_clear(&map, &rw, &r));
                    let end = r.poses[r.poses.len() - 1];
                    prop_assert!((end.x - goal.0).hypot(end.y - goal.1) <= 0.3 + 1e-9);
                    let t: f64 = r.walk.windows(2)
                        .map(|w| times.get(Transition::new(w[0], w[1])).unwrap())
                        .sum();
                    prop_assert!((t - r.time_s).abs() < 1e-9);
                }
                Err(RouteError::Unreachable { .. } | RouteError::Budget { .. }
                    | RouteError::GoalBlocked { .. }) => {}
                Err(e) => prop_assert!(false, "unexpected error {e}"),
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(1024))]
        /// The search's culling loses nothing: a segment within `reach` of a point touches the
        /// same as against the whole map when tested against only what `near` kept.
        #[test]
        fn the_obstacles_near_a_point_are_all_a_segment_within_reach_can_touch(
            circles in prop::collection::vec((0.0f64..10.0, 0.0f64..6.0, 0.1f64..1.5), 0..8),
            squares in prop::collection::vec((0.0f64..10.0, 0.0f64..6.0, 0.1f64..1.0), 0..4),
            ells in prop::collection::vec((0.0f64..10.0, 0.0f64..6.0, 0.1f64..1.0), 0..3),
            corridor in any::<bool>(),
            p in (0.0f64..10.0, 0.0f64..6.0),
            reach in 0.0f64..4.0,
            ends in prop::collection::vec((0.6f64..=1.0, 0.0f64..std::f64::consts::TAU), 2..24),
            // A point robot (radius 0) as often as a disc.
            radius in prop_oneof![Just(0.0), 0.0f64..0.6],
        ) {
            let mut map = Map::table([0.0, 0.0, 10.0, 6.0], radius);
            map.circles = circles.iter()
                .map(|&(x, y, r)| Circle { center: [x, y], radius: r })
                .collect();
            map.polygons = squares.iter()
                .map(|&(x, y, h)| Polygon { points: vec![[x - h, y - h], [x + h, y - h], [x + h, y + h], [x - h, y + h]] })
                // And L-shapes: not convex, a reflex corner at (x, y).
                .chain(ells.iter().map(|&(x, y, h)| Polygon {
                    points: vec![[x - h, y - h], [x + h, y - h], [x + h, y], [x, y], [x, y + h], [x - h, y + h]],
                }))
                .collect();
            if corridor {
                map.corridor = Some(Corridor { points: vec![[1.0, 1.0], [9.0, 5.0]], half_width: 1.5 });
            }
            let p = [p.0, p.1];
            let mut near = Near::default();
            map.near(p, reach, &mut near);
            // Points within reach of p (the edge of the disc included), joined in order.
            let pts: Vec<[f64; 2]> = ends.iter()
                .map(|&(f, a)| [p[0] + f * reach * a.cos(), p[1] + f * reach * a.sin()])
                .collect();
            for w in pts.windows(2) {
                prop_assert_eq!(
                    map.contact_among(Some(&near), w[0], w[1]).is_some(),
                    map.contact_along(w[0], w[1]).is_some(),
                    "segment {:?} -> {:?}", w[0], w[1]
                );
            }
        }
    }
}
