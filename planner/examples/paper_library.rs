//! The gait library on the paper's table, each gait's J(L) against its exact SE(2) period, and
//! one route around an obstacle: `cargo run -p planner --release --example paper_library`.

use planner::route::{Circle, Goal, LibrarySpec, Map, RouteRequest, gait_library, plan_route};
use planner::{Graph, Rewards, TransitionTimes, motion::Pose2};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../examples/paper-rewards.csv"
    ))?;
    let rw = Rewards::from_csv_inferred(&text, 2)?;
    let g = Graph::complete(rw.model());
    let times = TransitionTimes::uniform(rw.model(), 1.0);
    // The paper's gaits (its bounds: |J_y| <= 1, |J_theta| <= 5 degrees, l_max = 15).
    println!("the paper's gaits: J(L) against the exact SE(2) period");
    for task in planner::Objective::ALL {
        let mut req = planner::PlanRequest::paper(task);
        if matches!(task, planner::Objective::PlusY | planner::Objective::MinusY) {
            req.bounds.y = planner::Bound::FREE;
            req.bounds.x = planner::Bound::symmetric(1.0);
        } else if matches!(
            task,
            planner::Objective::PlusTheta | planner::Objective::MinusTheta
        ) {
            req.bounds.theta = planner::Bound::FREE;
            req.bounds.x = planner::Bound::symmetric(1.0);
        }
        let p = planner::plan(&g, &rw, &req)?;
        let m = planner::motion::WalkMotion::of_gait(&p.gait, &rw)?;
        let e = m.end();
        println!(
            "  {:7} len {:2}  J ({:6.2}, {:6.2}, {:7.2})  exact ({:6.2}, {:6.2}, {:7.2})  off by {:.2}",
            task.name(),
            p.gait.len(),
            m.linear.dx,
            m.linear.dy,
            m.linear.dtheta,
            e.x,
            e.y,
            e.heading_deg(),
            m.linear_error()
        );
    }
    let t0 = std::time::Instant::now();
    let (lib, missing) = gait_library(&g, &rw, &times, &LibrarySpec::default());
    println!(
        "library: {} gaits in {:.1} ms",
        lib.len(),
        t0.elapsed().as_secs_f64() * 1e3
    );
    println!(
        "{:16} {:>3}  {:>22}  {:>22}  {:>6}",
        "gait", "len", "J(L) dx, dy, dth", "exact x, y, th", "|err|"
    );
    for p in &lib {
        let j = p.gait.gait.reward(&rw).ok_or("no reward")?;
        let m = planner::motion::WalkMotion::of_gait(&p.gait.gait, &rw)?;
        println!(
            "{:16} {:>3}  {:6.2} {:6.2} {:7.2}  {:6.2} {:6.2} {:7.2}  {:6.2}",
            p.gait.name,
            p.gait.gait.len(),
            j.dx,
            j.dy,
            j.dtheta,
            p.period.x,
            p.period.y,
            p.period.heading_deg(),
            m.linear_error()
        );
    }
    for (name, why) in &missing {
        println!("{name}: none ({why})");
    }
    let mut map = Map::table([0.0, 0.0, 300.0, 200.0], 15.0);
    map.circles.push(Circle {
        center: [150.0, 100.0],
        radius: 40.0,
    });
    let gaits: Vec<_> = lib.iter().map(|p| p.gait.clone()).collect();
    let req = RouteRequest {
        map: &map,
        graph: &g,
        rewards: &rw,
        times: &times,
        library: &gaits,
        start: Pose2::new(40.0, 100.0, 0.0),
        start_state: rw.model().state(0)?,
        goal: Goal {
            x: 260.0,
            y: 100.0,
            tolerance: 10.0,
            heading: None,
        },
        cell: 5.0,
        cell_deg: 10.0,
        max_expansions: 500_000,
        time_limit_s: Some(5.0),
        end_state: None,
    };
    let t0 = std::time::Instant::now();
    let r = plan_route(&req)?;
    println!(
        "route: {} transitions, {:.0} s, {} segments, optimal {}, {} moves, {:.1} ms",
        r.transitions(),
        r.time_s,
        r.segments.len(),
        r.optimal,
        r.expansions,
        t0.elapsed().as_secs_f64() * 1e3
    );
    let out = std::env::temp_dir().join("paper-route.svg");
    std::fs::write(
        &out,
        planner::render::route_svg(&map, &r, None, Some(req.goal)),
    )?;
    println!("picture: {}", out.display());
    for s in &r.segments {
        println!(
            "  {} x{} ({} transitions)",
            s.gait,
            s.periods,
            s.walk.len() - 1
        );
    }
    Ok(())
}
