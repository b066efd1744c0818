//! Navigation with the supervisor and the loop together, on simulated limbs and a simulated
//! camera with a simulated clock, planning with the real planner: a goal behind an obstacle, a
//! limb that fails mid-route, a camera that dies mid-route, a path, and the refusals. Judged
//! from outside: the simulator's true pose, checked every tick against the obstacles.

mod support;
use planner::route::{Circle, Map, Polygon};
use softgait::config::Config;
use softgait::protocol::{GoalSpec, NavPhase, PathSpec};
use softgait::supervisor::{Mode, NavError, Supervisor, Target};
use softgait_rt::events::LoopEvent;
use softgait_rt::executor::{ExecParams, Executor, tick};
use softgait_rt::latest::PoseSample;
use softgait_rt::program::GaitProgram;
use softgait_rt::ring::{Consumer, Producer, ring};
use softgait_rt::sim::SimRobot;
use softgait_rt::slot::{Offer, Take, slot};
use std::path::{Path, PathBuf};
use support::{PAPER_ROBOT_WIRING, paper_truth};

const MS: u64 = 1_000_000;
/// The loop's stale_ns here: a pose older is not fresh.
const STALE_NS: u64 = 100 * MS;

fn config(state_dir: &Path) -> Config {
    let text = format!(
        r#"{PAPER_ROBOT_WIRING}
[transition]
timeout_s = 2.0
settle_s = 0.05
[sma]
max_heat_s = 2.5
board_on_time_limit_s = 3.0
[task]
objective = "+x"
eps_y = 1
eps_theta = 5
l_max = 15
[learning]
# SimRobot moves the body by the commanded arc once all limbs arrive, whatever order they switch
# in (its 1 s heating and 2 s cooling put them a second apart): no sample is two arcs' sum here.
max_switch_spread_ms = 60000
prior = "{}/../examples/paper-rewards.csv"
[pose]
stale_ms = 100
[state]
dir = "{}"
"#,
        env!("CARGO_MANIFEST_DIR"),
        state_dir.display()
    );
    Config::parse(&text, "test.toml", Path::new("/")).unwrap()
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("softgait-nav-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// The paper's table: 140 x 80 with the robot (radius 3) at the origin facing +x.
fn table() -> Map {
    Map::table([-20.0, -40.0, 120.0, 40.0], 3.0)
}

/// The table with a post of radius 10 at (45, 0), straight in the way of the +x gait.
fn table_with_post() -> Map {
    let mut map = table();
    map.circles.push(Circle {
        center: [45.0, 0.0],
        radius: 10.0,
    });
    map
}

struct World {
    sup: Supervisor,
    ex: Executor,
    robot: SimRobot,
    offer: Offer<GaitProgram>,
    take: Take<GaitProgram>,
    tx: Producer<LoopEvent, 4096>,
    rx: Consumer<LoopEvent, 4096>,
    now: u64,
    map: Map,
    /// Ticks at which the robot's true disc touched an obstacle or the edge.
    contacts: Vec<(u64, [f64; 3])>,
    /// The true pose every 10 ms.
    trace: Vec<[f64; 3]>,
}

impl World {
    fn new(dir: &Path, map: Map) -> World {
        let cfg = config(dir);
        let mut params = ExecParams::from(&cfg);
        params.stale_ns = STALE_NS;
        let mut robot = SimRobot::new(3, paper_truth());
        robot.heat_ns = 200 * MS;
        robot.cool_ns = 400 * MS;
        robot.frame_ns = 10 * MS;
        let (offer, take) = slot();
        let (tx, rx) = ring();
        let mut w = World {
            sup: Supervisor::new(cfg).unwrap(),
            ex: Executor::new(params),
            robot,
            offer,
            take,
            tx,
            rx,
            now: 0,
            map,
            contacts: Vec::new(),
            trace: Vec::new(),
        };
        w.sup.start(&mut w.offer);
        w.sup.set_map(w.map.clone(), &mut w.offer).unwrap();
        w
    }

    /// The loop at 1 kHz, the supervisor every 10 ms (handed the camera's latest pose and the
    /// limbs' state as the daemon's supervisor thread is), for `seconds` or until `until`.
    fn run_until(&mut self, seconds: f64, mut until: impl FnMut(&Supervisor) -> bool) -> bool {
        let ticks = (seconds * 1000.0) as u64;
        for i in 0..ticks {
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
            let [x, y, _] = self.robot.world;
            if self.map.contact_at([x, y]).is_some()
                && self.contacts.last().is_none_or(|c| c.0 + 1 != i)
            {
                self.contacts.push((i, self.robot.world));
            }
            if i % 10 == 0 {
                self.trace.push(self.robot.world);
                let sample = self.robot.camera.map(|p| PoseSample {
                    capture_ns: p.capture_ns,
                    x: p.x,
                    y: p.y,
                    theta: p.theta,
                });
                // Fresh: younger than the loop's stale_ns (100 ms here).
                let fresh =
                    sample.is_some_and(|p| self.now.saturating_sub(p.capture_ns) <= STALE_NS);
                self.sup
                    .sense(self.now, sample, fresh, self.robot.activated(), 0b111);
                self.sup.poll(self.now, &mut self.rx, &mut self.offer);
                if until(&self.sup) {
                    return true;
                }
            }
        }
        false
    }

    fn phase(&self) -> Option<NavPhase> {
        self.sup.status().navigation.as_ref().map(|n| n.phase)
    }

    fn arrived(&mut self, seconds: f64) -> bool {
        self.run_until(seconds, |s| {
            s.status()
                .navigation
                .as_ref()
                .is_some_and(|n| matches!(n.phase, NavPhase::Arrived | NavPhase::Failed))
        }) && self.phase() == Some(NavPhase::Arrived)
    }

    fn distance_to(&self, x: f64, y: f64) -> f64 {
        (self.robot.world[0] - x).hypot(self.robot.world[1] - y)
    }
}

fn goto(x: f64, y: f64) -> Target {
    Target::Goal(GoalSpec {
        x,
        y,
        theta_deg: None,
        tolerance: Some(4.0),
        heading_tolerance_deg: None,
    })
}

#[test]
fn goes_around_an_obstacle_to_the_goal_without_touching_it() {
    let dir = temp_dir("around");
    let mut w = World::new(&dir, table_with_post());
    assert_eq!(
        w.sup.mode(),
        Mode::Walking,
        "the prior table: walking at once"
    );
    w.run_until(2.0, |_| false);
    w.sup.navigate(goto(90.0, 0.0), &mut w.offer).unwrap();
    assert_eq!(w.sup.mode(), Mode::Navigating);
    assert!(w.arrived(600.0), "{:?}", w.sup.status().navigation);
    let d = w.distance_to(90.0, 0.0);
    assert!(
        d <= 4.0,
        "the robot is {d} from the goal: {:?}",
        w.robot.world
    );
    assert!(w.contacts.is_empty(), "touched: {:?}", w.contacts);
    // It went around: somewhere beside the post, never through it.
    let beside = w
        .trace
        .iter()
        .filter(|p| (35.0..55.0).contains(&p[0]))
        .map(|p| p[1].abs())
        .fold(f64::INFINITY, f64::min);
    assert!(beside >= 13.0, "passed the post {beside} from its axis");
    assert_eq!(w.sup.mode(), Mode::Stopped, "arrived: standing");
    let nav = w.sup.status().navigation.clone().unwrap();
    assert!(
        nav.routes >= 1 && nav.distance_left.unwrap() <= 4.0,
        "{nav:?}"
    );
    // Standing stays standing: the loop runs no transitions after arrival.
    let t = w.ex.stats.transitions;
    w.run_until(10.0, |_| false);
    assert_eq!(w.ex.stats.transitions, t);
    assert!(w.sup.route_svg().unwrap().contains("<svg"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_robot_turned_toward_the_post_mid_route_stops_before_it_plans_again() {
    // The loop walks on along the old route while a new one is planned (seconds in the guest):
    // from a pose turned toward the post that walks into it. So it stops first.
    let dir = temp_dir("knock");
    let mut w = World::new(&dir, table_with_post());
    w.sup.navigate(goto(90.0, 0.0), &mut w.offer).unwrap();
    for _ in 0..3000 {
        if w.robot.world[0] >= 22.0 && w.phase() == Some(NavPhase::Walking) {
            break;
        }
        w.run_until(0.1, |_| false);
    }
    let [x, y, _] = w.robot.world;
    assert!(x >= 22.0, "never came near the post: {:?}", w.robot.world);
    // Knocked (or an arc split in two by limbs switching apart): turned 35 degrees toward the
    // post's side of its path.
    w.robot.world[2] -= y.signum() * 35f64.to_radians();
    let mut why = String::new();
    w.run_until(30.0, |s| {
        let n = s.status().navigation.clone().unwrap();
        why = n.why.unwrap_or_default();
        why.contains("would touch")
    });
    assert!(
        why.contains("off the route, whose rest from here would touch Circle(0)"),
        "{why:?} at {:?}",
        w.robot.world
    );
    assert!(w.arrived(600.0), "{:?}", w.sup.status().navigation);
    assert!(w.distance_to(90.0, 0.0) <= 4.0, "{:?}", w.robot.world);
    assert!(w.contacts.is_empty(), "touched: {:?}", w.contacts);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_surface_unlike_the_learned_one_is_corrected_closed_loop() {
    let dir = temp_dir("slip");
    let mut w = World::new(&dir, table_with_post());
    // The table is slipperier than the prior says, and turns the robot a little: the route's
    // predictions are off from the first transitions on.
    for r in w.robot.rewards.iter_mut() {
        r[0] *= 0.8;
        r[1] *= 0.8;
        r[2] += 1.0;
    }
    w.sup.navigate(goto(90.0, 0.0), &mut w.offer).unwrap();
    assert!(w.arrived(900.0), "{:?}", w.sup.status().navigation);
    assert!(w.distance_to(90.0, 0.0) <= 4.0, "{:?}", w.robot.world);
    assert!(w.contacts.is_empty(), "touched: {:?}", w.contacts);
    let nav = w.sup.status().navigation.clone().unwrap();
    eprintln!(
        "FIG slip: replans {} routes {} final {:?}",
        nav.replans, nav.routes, w.robot.world
    );
    assert!(nav.replans >= 1 && nav.routes >= 2, "{nav:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_limb_failing_mid_route_is_planned_around_and_the_robot_still_arrives() {
    let dir = temp_dir("limb");
    let mut w = World::new(&dir, table());
    w.sup.navigate(goto(80.0, 10.0), &mut w.offer).unwrap();
    assert!(w.run_until(60.0, |s| {
        s.status()
            .navigation
            .as_ref()
            .is_some_and(|n| n.phase == NavPhase::Walking)
    }));
    w.run_until(5.0, |_| false);
    // Limb 2's coil opens.
    w.robot.open_coil = 0b010;
    assert!(w.run_until(30.0, |s| !s.status().faulty_limbs.is_empty()));
    assert_eq!(w.sup.status().faulty_limbs, vec![2]);
    assert!(w.arrived(900.0), "{:?}", w.sup.status().navigation);
    assert!(w.distance_to(80.0, 10.0) <= 4.0, "{:?}", w.robot.world);
    assert!(w.contacts.is_empty(), "{:?}", w.contacts);
    let nav = w.sup.status().navigation.clone().unwrap();
    assert!(nav.replans >= 1, "{nav:?}");
    // Nothing was re-learned: no exploration.
    assert_ne!(w.sup.mode(), Mode::Exploring);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_camera_that_dies_mid_route_stops_the_robot_until_it_returns() {
    let dir = temp_dir("camera");
    let mut w = World::new(&dir, table());
    w.sup.navigate(goto(90.0, -10.0), &mut w.offer).unwrap();
    assert!(w.run_until(60.0, |s| {
        s.status()
            .navigation
            .as_ref()
            .is_some_and(|n| n.phase == NavPhase::Walking && n.transitions_left > 10)
    }));
    // The camera stops publishing.
    w.robot.frame_ns = 1_000_000 * 1_000_000 * MS;
    let t0 = w.ex.stats.transitions;
    w.run_until(20.0, |_| false);
    let blind = w.ex.stats.transitions - t0;
    // At most the transition under way and the one after it before the stop is adopted.
    assert!(blind <= 2, "{blind} transitions walked blind");
    assert!(matches!(
        w.phase(),
        Some(NavPhase::Standing | NavPhase::Stopping)
    ));
    let t1 = w.ex.stats.transitions;
    w.run_until(10.0, |_| false);
    assert_eq!(
        w.ex.stats.transitions, t1,
        "it stands while the camera is out"
    );
    // The camera returns: the robot plans from where it is and arrives.
    w.robot.frame_ns = 10 * MS;
    assert!(w.arrived(600.0), "{:?}", w.sup.status().navigation);
    assert!(w.distance_to(90.0, -10.0) <= 4.0, "{:?}", w.robot.world);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_path_is_followed_within_its_corridor() {
    let dir = temp_dir("path");
    let mut w = World::new(&dir, table());
    let points = vec![[30.0, 15.0], [60.0, -15.0], [90.0, 0.0]];
    let path = PathSpec {
        points: points.clone(),
        half_width: 10.0,
        tolerance: Some(4.0),
    };
    w.sup.navigate(Target::Path(path), &mut w.offer).unwrap();
    let start = w.trace.len();
    let ok = w.run_until(900.0, |s| {
        s.status()
            .navigation
            .as_ref()
            .is_some_and(|n| matches!(n.phase, NavPhase::Arrived | NavPhase::Failed))
    });
    assert!(
        ok && w.phase() == Some(NavPhase::Arrived),
        "{:?}",
        w.sup.status().navigation
    );
    // Every true pose from the start on stays within the corridor (the polyline from where the
    // robot stood through the waypoints, half-width 10; the measured arcs are steps, so a
    // little slack for the straight-line model between transition ends), and every waypoint
    // was passed within the half-width.
    let mut line = vec![[0.0, 0.0]];
    line.extend_from_slice(&points);
    let corridor = planner::route::Corridor {
        points: line,
        half_width: 10.0,
    };
    let walked = &w.trace[start..];
    let worst = walked
        .iter()
        .map(|p| corridor.distance([p[0], p[1]]))
        .fold(0.0, f64::max);
    assert!(worst <= 10.0 + 1.0, "strayed {worst} from the path");
    for wp in &points {
        let nearest = walked
            .iter()
            .map(|p| (p[0] - wp[0]).hypot(p[1] - wp[1]))
            .fold(f64::INFINITY, f64::min);
        assert!(nearest <= 10.0, "waypoint {wp:?} missed by {nearest}");
    }
    assert!(w.distance_to(90.0, 0.0) <= 4.0);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn refusals_name_what_is_wrong_and_change_nothing() {
    let dir = temp_dir("refuse");
    let mut map = table();
    // A box around (80, 20).
    map.polygons.push(Polygon {
        points: vec![[70.0, 10.0], [90.0, 10.0], [90.0, 30.0], [70.0, 30.0]],
    });
    let mut w = World::new(&dir, map);
    let off = w.sup.navigate(goto(500.0, 0.0), &mut w.offer).unwrap_err();
    assert!(off.to_string().contains("outside the table"), "{off}");
    let inside = w.sup.navigate(goto(80.0, 20.0), &mut w.offer).unwrap_err();
    assert!(inside.to_string().contains("inside obstacle"), "{inside}");
    assert_eq!(w.sup.mode(), Mode::Walking, "still walking its task");
    // An enclosed goal: a ring of walls around (30, -20), clear inside.
    let mut ring = table();
    for (a, b) in [
        ([15.0, -35.0], [45.0, -33.0]),
        ([15.0, -7.0], [45.0, -5.0]),
        ([15.0, -35.0], [17.0, -5.0]),
        ([43.0, -35.0], [45.0, -5.0]),
    ] {
        ring.polygons.push(Polygon {
            points: vec![a, [b[0], a[1]], b, [a[0], b[1]]],
        });
    }
    w.sup.set_map(ring, &mut w.offer).unwrap();
    w.sup.navigate(goto(30.0, -20.0), &mut w.offer).unwrap();
    assert!(w.run_until(300.0, |s| {
        s.status()
            .navigation
            .as_ref()
            .is_some_and(|n| n.phase == NavPhase::Failed)
    }));
    let why = w.sup.status().navigation.clone().unwrap().why.unwrap();
    assert!(why.contains("no route"), "{why}");
    assert_eq!(w.sup.mode(), Mode::Stopped);
    std::fs::remove_dir_all(&dir).ok();

    // No map yet.
    let dir = temp_dir("nomap");
    let cfg = config(&dir);
    let mut sup = Supervisor::new(cfg).unwrap();
    let (mut offer, _take) = slot::<GaitProgram>();
    sup.start(&mut offer);
    assert_eq!(
        sup.navigate(goto(1.0, 1.0), &mut offer).unwrap_err(),
        NavError::NoMap
    );
    std::fs::remove_dir_all(&dir).ok();
}
