//! Deciding samples (`optimize::decide`): which arcs the choice of gait depends on, given the
//! learned uncertainty. Judged on the paper's table, where the optimum with limb 2 failed sits on
//! the theta bound, and on random tables (property).

use planner::optimize::decide::{self, challenge};
use planner::optimize::risk::circulation_sigma;
use planner::*;
use proptest::prelude::*;

fn paper() -> Rewards {
    Rewards::from_csv_inferred(include_str!("../../examples/paper-rewards.csv"), 2).unwrap()
}

#[test]
fn with_no_uncertainty_nothing_challenges_the_plan() {
    let r = paper();
    let g = Graph::complete(r.model());
    let none = |_t: Transition| Reward::ZERO;
    for objective in Objective::ALL {
        let req = PlanRequest::paper(objective);
        let p = plan(&g, &r, &req).unwrap();
        let c = challenge(&g, &r, &none, &req, &p.circulation, 1.0).unwrap();
        assert!(c.is_none(), "{}: {c:?}", objective.name());
    }
}

#[test]
fn a_gait_the_means_put_just_past_a_bound_challenges_the_plan_until_its_arcs_are_known() {
    // Limb 2 failed: the true +x optimum, 000 -> 001 -> 101 -> 000 five times, makes J_x 5 at
    // J_theta -5.0, on the bound |J_theta| <= 5. Learned 0.02 degrees too far per arc, it is
    // -5.3 and the means' plan is the same cycle four times (J_x 4).
    let truth = paper();
    let m = truth.model();
    let g = Graph::complete(m).with_stuck_limb(m.stuck_limb(2, 0).unwrap());
    let req = PlanRequest::paper(Objective::PlusX);
    let s = |t: &str| m.parse_state(t).unwrap();
    let cycle = [
        Transition::new(s("000"), s("001")),
        Transition::new(s("001"), s("101")),
        Transition::new(s("101"), s("000")),
    ];
    let mut learned = truth.clone();
    for t in cycle {
        let mut mu = truth.mean(t).unwrap();
        mu.dtheta -= 0.02;
        learned.set(t, ArcStats::from_mean(mu, 3)).unwrap();
    }
    let p = plan(&g, &learned, &req).unwrap();
    assert!((p.objective.dx - 4.0).abs() < 1e-9, "{:?}", p.objective);
    // Three samples of 1 degree noise: sd 0.58 degrees per arc mean.
    let var = |_t: Transition| Reward::new(0.01 / 3.0, 0.01 / 3.0, 1.0 / 3.0);
    let c = challenge(&g, &learned, &var, &req, &p.circulation, 1.0)
        .unwrap()
        .expect("the 5.0 gait is within the uncertainty");
    assert!(c.plan.objective.dx > 4.5, "{:?}", c.plan.objective);
    // One more lap of the cycle: 1.0 on the means, plus one spread (0.058) of each of its three
    // arcs in its favour.
    assert!(
        (c.gain - (1.0 + 3.0 * (0.01f64 / 3.0).sqrt())).abs() < 1e-6,
        "{}",
        c.gain
    );
    // The arcs that decide: those the two gaits use a different number of times.
    for t in &c.arcs {
        assert_ne!(c.plan.circulation.uses(*t), p.circulation.uses(*t));
    }
    assert!(cycle.iter().all(|t| c.arcs.contains(t)), "{:?}", c.arcs);
    // Known well (sd 0.001 and 0.01 degrees), the learned -5.3 is out of reach: decided. What
    // is left to gain is the table's ties (gaits as good with other arcs), by the spreads alone.
    let known = |_t: Transition| Reward::new(1e-6, 1e-6, 1e-4);
    let gain = |c: Option<decide::Challenge>| c.map_or(0.0, |c| c.gain);
    let c = challenge(&g, &learned, &known, &req, &p.circulation, 1.0).unwrap();
    assert!(gain(c.clone()) < 0.05, "{c:?}");
    // And with the true table the plan is the 5.0 gait, which nothing challenges by more.
    let p = plan(&g, &truth, &req).unwrap();
    assert!((p.objective.dx - 5.0).abs() < 1e-9);
    assert!(gain(challenge(&g, &truth, &known, &req, &p.circulation, 1.0).unwrap()) < 0.05);
}

#[test]
fn a_bad_confidence_or_variance_is_refused() {
    let r = paper();
    let g = Graph::complete(r.model());
    let req = PlanRequest::paper(Objective::PlusX);
    let p = plan(&g, &r, &req).unwrap();
    let var = |_t: Transition| Reward::new(0.01, 0.01, 1.0);
    for z in [f64::NAN, -1.0, f64::INFINITY] {
        assert!(challenge(&g, &r, &var, &req, &p.circulation, z).is_err());
    }
    let bad = |_t: Transition| Reward::new(f64::NAN, 0.0, 0.0);
    let e = challenge(&g, &r, &bad, &req, &p.circulation, 1.0).unwrap_err();
    assert!(e.to_string().contains("transition"), "{e}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]

    /// Whatever the table and the uncertainties: a challenger gains over the plan, uses each
    /// arc it names a different number of times than the plan, and keeps the bounds within its
    /// own z sigma_J; with z = 0 the plan on the means is never challenged.
    #[test]
    fn a_challenger_differs_gains_and_is_plausible(
        values in prop::collection::vec((-6i8..=6, -4i8..=4, -8i8..=8), 56),
        sds in prop::collection::vec((0u8..=10, 0u8..=10, 0u8..=10), 56),
        z in prop::sample::select(vec![0.5, 1.0, 2.0]),
        eps_y in 1u8..=6,
        l_max in 2u32..=12,
    ) {
        let m = Model::sma(3).unwrap();
        let g = Graph::complete(m);
        let mut r = Rewards::new(m);
        let mut var = std::collections::HashMap::new();
        for (k, t) in g.transitions().into_iter().enumerate() {
            let (x, y, th) = values[k];
            r.set(t, ArcStats::from_mean(Reward::new(x as f64 / 2.0, y as f64 / 2.0, th as f64), 3)).unwrap();
            let (a, b, c) = sds[k];
            let s = Reward::new(a as f64 / 20.0, b as f64 / 20.0, c as f64 / 5.0);
            var.insert(t, Reward::new(s.dx * s.dx, s.dy * s.dy, s.dtheta * s.dtheta));
        }
        let v = |t: Transition| var[&t];
        let mut req = PlanRequest::new(Objective::PlusX, l_max);
        req.bounds.y = Bound::symmetric(eps_y as f64 / 2.0);
        req.bounds.theta = Bound::symmetric(5.0);
        let p = plan(&g, &r, &req).unwrap();
        prop_assert!(challenge(&g, &r, &v, &req, &p.circulation, 0.0).unwrap().is_none());
        if let Some(c) = challenge(&g, &r, &v, &req, &p.circulation, z).unwrap() {
            prop_assert!(c.gain > 0.0);
            prop_assert!(!c.arcs.is_empty());
            for t in &c.arcs {
                prop_assert_ne!(c.plan.circulation.uses(*t), p.circulation.uses(*t));
            }
            let s = circulation_sigma(&c.plan.circulation, &v);
            for comp in [Component::Y, Component::Theta] {
                let b = req.bounds.get(comp);
                let j = c.plan.objective.get(comp);
                prop_assert!(j >= b.lo - z * s.get(comp) - 1e-6 && j <= b.hi + z * s.get(comp) + 1e-6,
                    "{:?}: J {} sigma {} bound {:?}", comp, j, s.get(comp), b);
            }
            prop_assert!(c.plan.gait.walk().first() == c.plan.gait.walk().last());
        }
    }
}
