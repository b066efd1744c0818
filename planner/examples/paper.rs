//! The paper's experiment on its reward table: `cargo run -p planner --release --example paper`.
use planner::*;
use std::time::Instant;

fn main() {
    let text = include_str!("../../examples/paper-rewards.csv");
    let rewards = Rewards::from_csv_inferred(text, 2).expect("the paper's table parses");
    let m = rewards.model();
    for fail in [false, true] {
        let mut g = Graph::complete(m);
        if fail {
            g.apply_stuck_limb(m.stuck_limb(2, 0).expect("limb 2 exists"));
        }
        for task in [Objective::PlusX, Objective::MinusX] {
            for (form, cb) in [
                (Formulation::Flow, CycleBounds::default()),
                (Formulation::Cycles, CycleBounds::default()),
                (Formulation::Cycles, CycleBounds::between(3, 4)),
            ] {
                let mut req = PlanRequest::paper(task);
                req.formulation = form;
                req.cycle_bounds = cb;
                let t0 = Instant::now();
                let p = plan(&g, &rewards, &req);
                let dt = t0.elapsed();
                match p {
                    Ok(p) => {
                        let walk: Vec<String> =
                            p.gait.walk().iter().map(|&s| m.format_state(s)).collect();
                        let cyc: Vec<String> = p
                            .cycles
                            .iter()
                            .map(|c| {
                                format!(
                                    "{}x[{}]",
                                    c.count,
                                    c.states
                                        .iter()
                                        .map(|&s| m.format_state(s))
                                        .collect::<Vec<_>>()
                                        .join(" ")
                                )
                            })
                            .collect();
                        println!(
                            "fail={fail} {} {:?} {:?}: J=({}, {}, {}) len {} optimal {} solves {} cuts {} {:?}\n   walk {}\n   cycles {}",
                            task.name(),
                            form,
                            cb.max_len,
                            p.objective.dx,
                            p.objective.dy,
                            p.objective.dtheta,
                            p.length,
                            p.optimal,
                            p.stats.solves,
                            p.stats.cuts,
                            dt,
                            walk.join(" "),
                            cyc.join(", ")
                        );
                    }
                    Err(e) => println!("fail={fail} {} {:?}: error {e}", task.name(), form),
                }
            }
        }
    }
}
