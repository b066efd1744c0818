//! Risk-aware planning (`optimize::risk`): the bounds a gait keeps by its own margins, the means'
//! plan when no risk is asked for, and the winner's curse it guards against, measured on the
//! paper's table with seeded estimation errors.

use planner::optimize::risk::{Risk, RiskError, circulation_sigma, plan_with_risk};
use planner::*;
use proptest::prelude::*;

fn paper() -> Rewards {
    Rewards::from_csv_inferred(include_str!("../../examples/paper-rewards.csv"), 2).unwrap()
}

/// xorshift64* and Box-Muller: seeded normal draws without a dependency.
struct Normal(u64);
impl Normal {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn draw(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

fn true_j(truth: &Rewards, c: &Circulation) -> Reward {
    let mut j = Reward::ZERO;
    for (t, u) in c.iter() {
        j += truth.mean(t).unwrap() * f64::from(u);
    }
    j
}

#[test]
fn no_risk_is_the_plan_on_the_means() {
    let r = paper();
    let g = Graph::complete(r.model());
    let req = PlanRequest::paper(Objective::PlusX);
    let means = plan(&g, &r, &req).unwrap();
    let var = |_t: Transition| Reward::new(0.04, 0.04, 1.0);
    let p = plan_with_risk(&g, &r, &var, &req, Risk::NONE).unwrap();
    assert_eq!(p.rounds, 1);
    assert_eq!(p.plan.objective, means.objective);
    assert_eq!(p.margins, Reward::ZERO);
}

#[test]
fn bad_risk_and_bad_variances_are_refused_by_name() {
    let r = paper();
    let g = Graph::complete(r.model());
    let req = PlanRequest::paper(Objective::PlusX);
    let var = |_t: Transition| Reward::new(0.04, 0.04, 1.0);
    let bad = Risk {
        z: f64::NAN,
        kappa: 0.0,
    };
    assert!(matches!(
        plan_with_risk(&g, &r, &var, &req, bad),
        Err(RiskError::BadRisk { .. })
    ));
    let neg = |_t: Transition| Reward::new(-1.0, 0.0, 0.0);
    let e = plan_with_risk(&g, &r, &neg, &req, Risk { z: 1.0, kappa: 0.0 }).unwrap_err();
    assert!(e.to_string().contains("000->001"), "{e}");
    // So uncertain that only standing still keeps |J_y| <= 1 at 97.7 %: that is the answer.
    let huge = |_t: Transition| Reward::new(0.0, 100.0, 0.0);
    let p = plan_with_risk(&g, &r, &huge, &req, Risk { z: 2.0, kappa: 0.0 }).unwrap();
    assert!(p.plan.gait.is_empty(), "{:?}", p.plan.gait.walk());
    // With a bound that excludes 0 nothing can: said, with the component.
    let mut away = req.clone();
    away.bounds.y = Bound { lo: 0.5, hi: 1.0 };
    let e = plan_with_risk(&g, &r, &huge, &away, Risk { z: 2.0, kappa: 0.0 }).unwrap_err();
    assert!(
        matches!(e, RiskError::TooUncertain { component: "y", .. }),
        "{e}"
    );
}

/// The winner's curse on the paper's table: each arc's learned mean is off its truth by a
/// normal error (standard deviation 0.02-0.2 in dx and dy, 0.1-0.6 degrees, drawn per arc), 40
/// seeds. On the means, the planned J_y sits on its bound and the true one breaks it in many
/// seeds; at z = 1.645 (95 % per bound) the true bounds hold in nearly all, at some cost in J_x.
#[test]
fn a_plan_at_95_percent_keeps_its_true_bounds_where_the_means_plan_does_not() {
    let truth = paper();
    let m = truth.model();
    let g = Graph::complete(m);
    let req = PlanRequest::paper(Objective::PlusX);
    let (mut broke_means, mut broke_risk, mut failed) = (0, 0, 0);
    let (mut jx_means, mut jx_risk) = (0.0, 0.0);
    let seeds = 40;
    for seed in 1..=seeds {
        let mut n = Normal(0x9e37_79b9_7f4a_7c15 ^ seed);
        let mut learned = Rewards::new(m);
        let mut sd = std::collections::HashMap::new();
        for t in g.transitions() {
            let s = Reward::new(
                0.02 + 0.18 * n.uniform(),
                0.02 + 0.18 * n.uniform(),
                0.1 + 0.5 * n.uniform(),
            );
            let mu = truth.mean(t).unwrap();
            let est = Reward::new(
                mu.dx + s.dx * n.draw(),
                mu.dy + s.dy * n.draw(),
                mu.dtheta + s.dtheta * n.draw(),
            );
            learned.set(t, ArcStats::from_mean(est, 5)).unwrap();
            sd.insert(t, s);
        }
        let var = |t: Transition| {
            let s = sd[&t];
            Reward::new(s.dx * s.dx, s.dy * s.dy, s.dtheta * s.dtheta)
        };
        let breaks = |j: Reward| !req.bounds.contain(j);
        let means = plan(&g, &learned, &req).unwrap();
        let jm = true_j(&truth, &means.circulation);
        broke_means += usize::from(breaks(jm));
        jx_means += jm.dx;
        match plan_with_risk(
            &g,
            &learned,
            &var,
            &req,
            Risk {
                z: 1.645,
                kappa: 0.0,
            },
        ) {
            Ok(p) => {
                // Its own promise: the learned J within the bounds by z sigma_J.
                let s = circulation_sigma(&p.plan.circulation, &var);
                for c in [Component::Y, Component::Theta] {
                    let b = req.bounds.get(c);
                    let j = p.plan.objective.get(c);
                    assert!(
                        j >= b.lo + 1.645 * s.get(c) - 1e-6 && j <= b.hi - 1.645 * s.get(c) + 1e-6,
                        "seed {seed}: {c:?} {j} sigma {}",
                        s.get(c)
                    );
                }
                let jr = true_j(&truth, &p.plan.circulation);
                broke_risk += usize::from(breaks(jr));
                jx_risk += jr.dx;
            }
            Err(e) => {
                eprintln!("seed {seed}: {e}");
                failed += 1
            }
        }
    }
    let ok = seeds as usize - failed;
    eprintln!(
        "{seeds} seeds: true bounds broken by the means' plan in {broke_means}, by the 95 % plan \
         in {broke_risk} of {ok} (no plan in {failed}); mean true J_x {:.2} against {:.2}",
        jx_means / seeds as f64,
        jx_risk / ok.max(1) as f64
    );
    assert!(failed <= 2, "{failed} seeds without a risk-aware plan");
    assert!(
        broke_means >= 10,
        "the means' plan broke its true bounds in only {broke_means}"
    );
    // Two bounds at 95 % each: at most about 10 % expected; 5 of 40 allows for the draw.
    assert!(
        broke_risk <= 5,
        "the 95 % plan broke its true bounds in {broke_risk} of {ok}"
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]

    /// Whatever the table and the uncertainties: a risk-aware gait keeps every bound by z sigma_J
    /// of its own, and never beats the means' optimum (kappa = 0: only the bounds are tighter).
    #[test]
    fn a_risk_plan_keeps_its_bounds_by_its_own_margins(
        values in prop::collection::vec((-6i8..=6, -4i8..=4, -8i8..=8), 56),
        sds in prop::collection::vec((0u8..=10, 0u8..=10, 0u8..=10), 56),
        z in prop::sample::select(vec![0.5, 1.0, 1.645, 2.5]),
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
        let means = plan(&g, &r, &req).unwrap();
        match plan_with_risk(&g, &r, &v, &req, Risk { z, kappa: 0.0 }) {
            Ok(p) => {
                let s = circulation_sigma(&p.plan.circulation, &v);
                prop_assert_eq!(s, p.sigma);
                for c in [Component::Y, Component::Theta] {
                    let b = req.bounds.get(c);
                    let j = p.plan.objective.get(c);
                    prop_assert!(j >= b.lo + z * s.get(c) - 1e-6 && j <= b.hi - z * s.get(c) + 1e-6,
                        "{:?}: J {} sigma {} bound {:?}", c, j, s.get(c), b);
                }
                prop_assert!(p.plan.objective.dx <= means.objective.dx + 1e-9);
                prop_assert!(p.plan.gait.walk().first() == p.plan.gait.walk().last());
            }
            Err(RiskError::TooUncertain { .. }) => {}
            Err(e) => prop_assert!(false, "{}", e),
        }
    }
}
