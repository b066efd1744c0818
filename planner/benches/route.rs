//! Routes to a goal among obstacles, as figures (not a timed test): softgait's route planner
//! against the IROS 2023 style baseline (Mahendran et al.: a lattice of waypoints found by
//! breadth-first search, then rotate in place toward the next waypoint and translate).
//!
//! `cargo bench -p planner --bench route` (SOFTGAIT_BENCH_MAPS=N, default 40; the lattice: CELL in
//! strides, default 0.5, CELL_DEG, default 20).
//! Each map: the paper's table of rewards with a camera's noise on every arc (seeded), a table
//! about 10 strides across (a stride: one period of the +x gait), 10 obstacles (circles and
//! squares), start on the left, goal on the right. Both planners use the same gait library and
//! are judged by the same exact re-simulation: every transition composed in SE(2) from the
//! rewards, the robot's disc checked along every segment. Reported: success, time to goal, the
//! ratio to a lower bound (straight-line distance over the fastest gait's average speed), and
//! planning time, each as median / p90 / max, and softgait's time over the baseline's, per map.

use planner::motion::Pose2;
use planner::route::{
    Circle, Goal, LibraryGait, LibrarySpec, Map, Polygon, RouteRequest, gait_library, plan_route,
};
use planner::{ArcStats, Graph, Reward, Rewards, State, Transition, TransitionTimes};
use std::collections::VecDeque;
use std::time::Instant;

const PAPER: &str = include_str!("../../examples/paper-rewards.csv");

/// xorshift64*: seeded, no dependency.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.next().max(1e-12), self.next());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

fn pct(mut v: Vec<f64>, p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn summary(v: &[f64]) -> String {
    format!(
        "{:8.2} {:8.2} {:8.2}",
        pct(v.to_vec(), 0.5),
        pct(v.to_vec(), 0.9),
        pct(v.to_vec(), 1.0)
    )
}

/// The exact re-simulation of a walk: (arrived, collided, time).
fn simulate(
    map: &Map,
    rw: &Rewards,
    times: &TransitionTimes,
    start: Pose2,
    walk: &[State],
    goal: Goal,
) -> (bool, bool, f64, Pose2) {
    let mut p = start;
    let mut t = 0.0;
    for w in walk.windows(2) {
        let tr = Transition::new(w[0], w[1]);
        let q = p.then(rw.mean(tr).unwrap_or_default());
        t += times.get(tr).unwrap_or(1.0);
        if map.contact_along([p.x, p.y], [q.x, q.y]).is_some() {
            return (false, true, t, q);
        }
        p = q;
    }
    (
        (p.x - goal.x).hypot(p.y - goal.y) <= goal.tolerance,
        false,
        t,
        p,
    )
}

/// The baseline: 8-connected lattice of waypoints one stride apart, shortest in hops by BFS;
/// then at each waypoint rotate in place (whole periods of the rotation gaits) until the heading
/// is within half a rotation period of the bearing to the next, and translate (+x periods) until
/// the next waypoint is within half a stride. Returns the walk, or None.
fn baseline(
    map: &Map,
    g: &Graph,
    rw: &Rewards,
    lib: &[(LibraryGait, Pose2)],
    start: Pose2,
    state: State,
    goal: Goal,
) -> Option<Vec<State>> {
    let stride = lib
        .iter()
        .find(|(l, _)| l.name == "translate +x")
        .map(|(_, p)| p.x.hypot(p.y))?;
    // The lattice keeps more clearance than the disc needs where it can (a period swings and
    // drifts sideways, and waypoints are reached only to within half a stride): the widest margin that still has a lattice path: half a stride, a quarter, a tenth, none.
    [0.5, 0.25, 0.1, 0.0].into_iter().find_map(|margin| {
        let mut inflated = map.clone();
        inflated.robot_radius += margin * stride;
        baseline_on(&inflated, map, g, rw, lib, start, state, goal)
    })
}

#[allow(clippy::too_many_arguments)]
fn baseline_on(
    inflated: &Map,
    map: &Map,
    g: &Graph,
    rw: &Rewards,
    lib: &[(LibraryGait, Pose2)],
    start: Pose2,
    state: State,
    goal: Goal,
) -> Option<Vec<State>> {
    let find = |name: &str| lib.iter().find(|(l, _)| l.name == name);
    let (fwd, fwd_p) = find("translate +x")?;
    let left = find("rotate +theta");
    let right = find("rotate -theta");
    let stride = fwd_p.x.hypot(fwd_p.y);
    let [x0, y0, x1, y1] = map.bounds;
    let nx = ((x1 - x0) / stride).floor() as i64;
    let ny = ((y1 - y0) / stride).floor() as i64;
    let center = |i: i64, j: i64| {
        [
            x0 + (i as f64 + 0.5) * stride,
            y0 + (j as f64 + 0.5) * stride,
        ]
    };
    let cell_of = |x: f64, y: f64| {
        (
            ((x - x0) / stride).floor() as i64,
            ((y - y0) / stride).floor() as i64,
        )
    };
    let (si, sj) = cell_of(start.x, start.y);
    let (gi, gj) = cell_of(goal.x, goal.y);
    let idx = |i: i64, j: i64| (i * ny + j) as usize;
    let mut prev = vec![None; (nx * ny).max(0) as usize];
    let mut q = VecDeque::from([(si, sj)]);
    prev[idx(si, sj)] = Some((si, sj));
    while let Some((i, j)) = q.pop_front() {
        if (i, j) == (gi, gj) {
            break;
        }
        for (di, dj) in [
            (1, 0),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (1, -1),
            (-1, 1),
            (-1, -1),
        ] {
            let (a, b) = (i + di, j + dj);
            if a < 0 || b < 0 || a >= nx || b >= ny || prev[idx(a, b)].is_some() {
                continue;
            }
            if inflated.contact_along(center(i, j), center(a, b)).is_some() {
                continue;
            }
            prev[idx(a, b)] = Some((i, j));
            q.push_back((a, b));
        }
    }
    prev[idx(gi, gj)]?;
    let mut cells = vec![(gi, gj)];
    while *cells.last()? != (si, sj) {
        let (i, j) = *cells.last()?;
        cells.push(prev[idx(i, j)]?);
    }
    cells.reverse();
    let mut waypoints: Vec<[f64; 2]> = cells[1..].iter().map(|&(i, j)| center(i, j)).collect();
    if let Some(last) = waypoints.last_mut() {
        *last = [goal.x, goal.y];
    }
    // Execute, simulating exactly so that each decision sees where the robot really is.
    let mut walk = vec![state];
    let mut p = start;
    // Walks a gait from where the robot is (a transit first if it is off the gait's walk),
    // transition by transition, until `stop` says so after a transition or the period ends.
    let run = |gait: &LibraryGait,
               walk: &mut Vec<State>,
               p: &mut Pose2,
               stop: &dyn Fn(Pose2) -> bool|
     -> Option<()> {
        let cur = *walk.last()?;
        let (transit, period) = match gait.gait.starting_at(cur) {
            Some(gg) => (0, gg.walk().to_vec()),
            None => {
                let mut t = planner::transit_path(g, cur, gait.gait.start()?)?;
                let n = t.len() - 1;
                t.extend_from_slice(&gait.gait.walk()[1..]);
                (n, t)
            }
        };
        for (k, w) in period.windows(2).enumerate() {
            *p = p.then(rw.mean(Transition::new(w[0], w[1]))?);
            walk.push(w[1]);
            if k >= transit && stop(*p) {
                break;
            }
        }
        Some(())
    };
    let heading_err = |w: [f64; 2], p: Pose2| {
        planner::motion::wrap_deg(((w[1] - p.y).atan2(w[0] - p.x) - p.theta).to_degrees())
    };
    for w in &waypoints {
        // Rotate in place toward the waypoint: transition by transition, stopping once within
        // 10 degrees or past the bearing.
        for _ in 0..50 {
            let err = heading_err(*w, p);
            if err.abs() <= 10.0 {
                break;
            }
            let gait = if err > 0.0 { left } else { right };
            let sign = err.signum();
            run(&gait?.0, &mut walk, &mut p, &|q| {
                let e = heading_err(*w, q);
                e.abs() <= 10.0 || e.signum() != sign
            })?;
        }
        // Translate: whole +x periods until the waypoint is within half a stride.
        for _ in 0..50 {
            let d = (w[0] - p.x).hypot(w[1] - p.y);
            if d <= stride / 2.0 || (waypoints.last() == Some(w) && d <= goal.tolerance) {
                break;
            }
            run(fwd, &mut walk, &mut p, &|_| false)?;
            if heading_err(*w, p).abs() > 60.0 {
                break; // passed it: turn again toward the next waypoint
            }
        }
    }
    Some(walk)
}

/// Whether the disc can get from start to goal at all, moving freely (a grid of a tenth of a
/// stride): maps that fail this are drawn again, so every map has a route for some robot.
fn reachable(map: &Map, start: Pose2, goal: Goal, step: f64) -> bool {
    let [x0, y0, x1, y1] = map.bounds;
    let (nx, ny) = (((x1 - x0) / step) as i64, ((y1 - y0) / step) as i64);
    let at = |i: i64, j: i64| [x0 + (i as f64 + 0.5) * step, y0 + (j as f64 + 0.5) * step];
    let mut seen = vec![false; (nx * ny) as usize];
    let s = (
        ((start.x - x0) / step) as i64,
        ((start.y - y0) / step) as i64,
    );
    let mut q = VecDeque::from([s]);
    seen[(s.0 * ny + s.1) as usize] = true;
    while let Some((i, j)) = q.pop_front() {
        let p = at(i, j);
        if (p[0] - goal.x).hypot(p[1] - goal.y) <= goal.tolerance {
            return true;
        }
        for (a, b) in [(i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)] {
            if a < 0 || b < 0 || a >= nx || b >= ny || seen[(a * ny + b) as usize] {
                continue;
            }
            if map.contact_along(p, at(a, b)).is_none() {
                seen[(a * ny + b) as usize] = true;
                q.push_back((a, b));
            }
        }
    }
    false
}

fn random_map(rng: &mut Rng, stride: f64, radius: f64) -> (Map, Pose2, Goal) {
    loop {
        let (map, start, goal) = draw_map(rng, stride, radius);
        if reachable(&map, start, goal, stride / 10.0) {
            return (map, start, goal);
        }
    }
}

fn draw_map(rng: &mut Rng, stride: f64, radius: f64) -> (Map, Pose2, Goal) {
    let w = 10.0 * stride;
    let h = 7.0 * stride;
    let start = Pose2::new(1.0 * stride, rng.range(1.5, 5.5) * stride, 0.0);
    let goal = Goal {
        x: 9.0 * stride,
        y: rng.range(1.5, 5.5) * stride,
        tolerance: 0.5 * stride,
        heading: None,
    };
    let mut map = Map::table([0.0, 0.0, w, h], radius);
    while map.circles.len() + map.polygons.len() < 10 {
        let (cx, cy) = (rng.range(2.0, 8.0) * stride, rng.range(0.5, 6.5) * stride);
        let r = rng.range(0.2, 0.6) * stride;
        let clear = |x: f64, y: f64, extra: f64| (x - cx).hypot(y - cy) > r * 1.5 + radius + extra;
        if !clear(start.x, start.y, 0.0) || !clear(goal.x, goal.y, goal.tolerance) {
            continue;
        }
        if rng.next() < 0.5 {
            map.circles.push(Circle {
                center: [cx, cy],
                radius: r,
            });
        } else {
            let a = rng.range(0.0, std::f64::consts::FRAC_PI_2);
            let points = (0..4)
                .map(|k| {
                    let t = a + f64::from(k) * std::f64::consts::FRAC_PI_2;
                    [cx + r * t.cos(), cy + r * t.sin()]
                })
                .collect();
            map.polygons.push(Polygon { points });
        }
    }
    (map, start, goal)
}

fn main() {
    let maps: usize = std::env::var("SOFTGAIT_BENCH_MAPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(40);
    let truth = Rewards::from_csv_inferred(PAPER, 2).expect("the paper's table");
    let model = truth.model();
    let g = Graph::complete(model);
    let times = TransitionTimes::uniform(model, 1.0);
    let start_state = model.state(0).expect("state 000");
    let mut rows = Vec::new();
    let (mut sg_ok, mut bl_ok, mut sg_hit, mut bl_hit) = (0, 0, 0, 0);
    for seed in 0..maps as u64 {
        let mut rng = Rng(0x9E37_79B9_7F4A_7C15 ^ (seed + 1).wrapping_mul(0xD1B5_4A32_D192_ED03));
        // The paper's rewards as a camera learns them: each arc with noise (sigma 0.3 in x and
        // y, 1 degree), so no two maps see the same table.
        let mut rw = Rewards::new(model);
        for (t, a) in truth.iter() {
            let m = a.mean();
            let noisy = Reward::new(
                m.dx + 0.3 * rng.normal(),
                m.dy + 0.3 * rng.normal(),
                m.dtheta + rng.normal(),
            );
            rw.set(t, ArcStats::from_mean(noisy, 5)).expect("finite");
        }
        let (lib, _missing) = gait_library(&g, &rw, &times, &LibrarySpec::default());
        let Some(fwd) = lib.iter().find(|p| p.gait.name == "translate +x") else {
            continue;
        };
        let stride = fwd.period.x.hypot(fwd.period.y);
        let v_fast = lib
            .iter()
            .map(|p| p.period.x.hypot(p.period.y) / p.seconds)
            .fold(0.0, f64::max);
        let (map, start, goal) = random_map(&mut rng, stride, 0.4 * stride);
        let gaits: Vec<LibraryGait> = lib.iter().map(|p| p.gait.clone()).collect();
        let req = RouteRequest {
            map: &map,
            graph: &g,
            rewards: &rw,
            times: &times,
            library: &gaits,
            start,
            start_state,
            goal,
            cell: stride
                * std::env::var("CELL")
                    .ok()
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(0.5),
            cell_deg: std::env::var("CELL_DEG")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(20.0),
            max_expansions: 200_000,
            time_limit_s: Some(2.0),
            end_state: None,
        };
        let t0 = Instant::now();
        let route = plan_route(&req);
        let sg_ms = t0.elapsed().as_secs_f64() * 1e3;
        let lower = (((goal.x - start.x).hypot(goal.y - start.y)) - goal.tolerance) / v_fast;
        let sg = route
            .as_ref()
            .ok()
            .map(|r| simulate(&map, &rw, &times, start, &r.walk, goal));
        let with_p: Vec<(LibraryGait, Pose2)> =
            lib.iter().map(|p| (p.gait.clone(), p.period)).collect();
        let t1 = Instant::now();
        let bl_walk = baseline(&map, &g, &rw, &with_p, start, start_state, goal);
        let bl_ms = t1.elapsed().as_secs_f64() * 1e3;
        let bl = bl_walk
            .as_ref()
            .map(|w| simulate(&map, &rw, &times, start, w, goal));
        if let Some((true, false, ..)) = sg {
            sg_ok += 1;
        }
        if let Some((_, true, ..)) = sg {
            sg_hit += 1;
        }
        if let Some((true, false, ..)) = bl {
            bl_ok += 1;
        }
        if let Some((_, true, ..)) = bl {
            bl_hit += 1;
        }
        rows.push((
            seed,
            sg.map(|s| (s.0 && !s.1, s.2)),
            bl.map(|s| (s.0 && !s.1, s.2)),
            sg_ms,
            bl_ms,
            lower,
            route.err().map(|e| e.to_string()),
        ));
    }
    println!(
        "route benchmark: {} maps, 10 obstacles each, table 10 x 7 strides",
        rows.len()
    );
    println!(
        "success: softgait {sg_ok}/{n}, baseline {bl_ok}/{n}; collisions in re-simulation: softgait {sg_hit}, baseline {bl_hit}",
        n = rows.len()
    );
    let both: Vec<_> = rows
        .iter()
        .filter_map(|r| match (r.1, r.2) {
            (Some((true, a)), Some((true, b))) => Some((a, b, r.5)),
            _ => None,
        })
        .collect();
    let sg_t: Vec<f64> = rows
        .iter()
        .filter_map(|r| r.1.filter(|x| x.0).map(|x| x.1))
        .collect();
    let bl_t: Vec<f64> = rows
        .iter()
        .filter_map(|r| r.2.filter(|x| x.0).map(|x| x.1))
        .collect();
    println!("                                 median      p90      max");
    println!("time to goal, softgait (s)     {}", summary(&sg_t));
    println!("time to goal, baseline (s)     {}", summary(&bl_t));
    println!(
        "softgait / baseline (both ok)  {}",
        summary(&both.iter().map(|b| b.0 / b.1).collect::<Vec<_>>())
    );
    println!(
        "softgait / lower bound         {}",
        summary(
            &rows
                .iter()
                .filter_map(|r| r.1.filter(|x| x.0).map(|x| x.1 / r.5))
                .collect::<Vec<_>>()
        )
    );
    println!(
        "baseline / lower bound         {}",
        summary(
            &rows
                .iter()
                .filter_map(|r| r.2.filter(|x| x.0).map(|x| x.1 / r.5))
                .collect::<Vec<_>>()
        )
    );
    println!(
        "planning, softgait (ms)        {}",
        summary(&rows.iter().map(|r| r.3).collect::<Vec<_>>())
    );
    println!(
        "planning, baseline (ms)        {}",
        summary(&rows.iter().map(|r| r.4).collect::<Vec<_>>())
    );
    // The goal is 200 ms: which maps miss it, and by how much.
    let slow: Vec<String> = rows
        .iter()
        .filter(|r| r.3 > 200.0)
        .map(|r| format!("map {} {:.0} ms", r.0, r.3))
        .collect();
    println!(
        "softgait planning over 200 ms: {}/{} ({})",
        slow.len(),
        rows.len(),
        slow.join(", ")
    );
    for r in rows.iter().filter(|r| r.6.is_some()) {
        println!("map {}: softgait: {}", r.0, r.6.as_deref().unwrap_or(""));
    }
}
