//! The planner end to end: properties of every returned gait, agreement of the two
//! formulations, brute-force optimality on small robots, stuck limbs, connectivity.

use planner::*;
use proptest::prelude::*;

/// Rewards in halves (exact in binary floating point), like the paper's table.
fn rewards_from(model: Model, values: &[(i8, i8, i8)]) -> Rewards {
    let mut r = Rewards::new(model);
    let mut k = 0;
    for a in model.states() {
        for b in model.states() {
            if a != b {
                let (x, y, t) = values[k % values.len()];
                k += 1;
                let mean = Reward::new(x as f64 / 2.0, y as f64 / 2.0, t as f64);
                r.set(Transition::new(a, b), ArcStats::from_mean(mean, 1))
                    .unwrap();
            }
        }
    }
    r
}

/// A graph with some transitions removed (`keep[k]` false removes the k-th transition).
fn graph_from(model: Model, keep: &[bool]) -> Graph {
    let mut g = Graph::complete(model);
    for (k, t) in g.transitions().into_iter().enumerate() {
        if !keep[k % keep.len()] {
            g.remove_transition(t);
        }
    }
    g
}

#[derive(Debug, Clone)]
struct Case {
    limbs: usize,
    values: Vec<(i8, i8, i8)>,
    keep: Vec<bool>,
    task: Objective,
    eps_y: (u8, u8),
    eps_theta: (u8, u8),
    l_max: u32,
    start: usize,
}

fn case(limbs: std::ops::RangeInclusive<usize>, keep_p: f64) -> impl Strategy<Value = Case> {
    (
        limbs,
        prop::collection::vec((-6i8..=6, -4i8..=4, -8i8..=8), 56),
        prop::collection::vec(prop::bool::weighted(keep_p), 56),
        prop::sample::select(Objective::ALL.to_vec()),
        (0u8..=4, 0u8..=4),
        (0u8..=10, 0u8..=10),
        2u32..=12,
        0usize..64,
    )
        .prop_map(
            |(limbs, values, keep, task, eps_y, eps_theta, l_max, start)| Case {
                limbs,
                values,
                keep,
                task,
                eps_y,
                eps_theta,
                l_max,
                start,
            },
        )
}

fn request(c: &Case, model: Model) -> PlanRequest {
    let mut req = PlanRequest::new(c.task, c.l_max);
    req.bounds.y = Bound::asymmetric(c.eps_y.0 as f64 / 2.0, c.eps_y.1 as f64 / 2.0);
    req.bounds.theta = Bound::asymmetric(c.eps_theta.0 as f64, c.eps_theta.1 as f64);
    req.start = Some(model.state(c.start % model.state_count()).unwrap());
    req
}

/// Every property a returned plan must have.
fn check_plan(p: &Plan, g: &Graph, r: &Rewards, req: &PlanRequest) -> Result<(), TestCaseError> {
    let walk = p.gait.walk();
    if p.gait.is_empty() {
        prop_assert!(walk.is_empty());
        prop_assert_eq!(p.length, 0);
        prop_assert_eq!(p.objective, Reward::ZERO);
        return Ok(());
    }
    prop_assert_eq!(walk.first(), walk.last(), "the walk is closed");
    for t in p.gait.transitions() {
        prop_assert!(g.contains(t), "only allowed transitions");
    }
    prop_assert_eq!(&p.gait.circulation(), &p.circulation, "multiplicities");
    prop_assert_eq!(p.length, p.gait.len());
    prop_assert!(p.length <= req.l_max.unwrap() as usize, "len(L) <= l_max");
    let j = p.gait.reward(r).unwrap();
    for c in Component::ALL {
        prop_assert!((j.get(c) - p.objective.get(c)).abs() < 1e-9, "sums to J");
    }
    prop_assert!(req.bounds.contain(p.objective), "bounds {:?}", p.objective);
    let cycle_len: u32 = p
        .cycles
        .iter()
        .map(|c| c.count * c.states.len() as u32)
        .sum();
    prop_assert_eq!(cycle_len as usize, p.length, "cycles cover the gait");
    // Entered at the start state, or reached from it by allowed transitions.
    let start = req.start.unwrap();
    if p.transit.is_empty() {
        prop_assert_eq!(p.gait.start(), Some(start));
    } else {
        prop_assert_eq!(p.transit.first(), Some(&start));
        prop_assert_eq!(p.transit.last().copied(), p.gait.start());
        for w in p.transit.windows(2) {
            prop_assert!(g.contains(Transition::new(w[0], w[1])));
        }
    }
    Ok(())
}

/// The best value over every closed walk of at most l_max transitions (every connected
/// circulation is one) and the fewest transitions that reach it, by exhaustive search;
/// standing still (value 0, length 0) counts, as every bound here contains 0.
fn brute_force(g: &Graph, r: &Rewards, req: &PlanRequest) -> (f64, u32) {
    let c = req.objective.component();
    let sign = if req.objective.maximise() { 1.0 } else { -1.0 };
    let mut best = (0.0f64, 0u32); // standing still
    #[allow(clippy::too_many_arguments)]
    fn go(
        g: &Graph,
        r: &Rewards,
        req: &PlanRequest,
        start: State,
        at: State,
        len: u32,
        sum: Reward,
        best: &mut (f64, u32),
        c: Component,
        sign: f64,
    ) {
        if len > 0 && at == start && req.bounds.contain(sum) {
            let v = sign * sum.get(c);
            if v > best.0 + 1e-9 || ((v - best.0).abs() <= 1e-9 && len < best.1) {
                *best = (v, len);
            }
        }
        if len == req.l_max.unwrap() {
            return;
        }
        for next in g.successors(at) {
            let t = Transition::new(at, next);
            let s = sum + r.mean(t).unwrap();
            go(g, r, req, start, next, len + 1, s, best, c, sign);
        }
    }
    for s in g.states() {
        go(g, r, req, s, s, 0, Reward::ZERO, &mut best, c, sign);
    }
    (sign * best.0, best.1)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn every_plan_is_a_valid_gait(c in case(2..=3, 0.8)) {
        let m = Model::sma(c.limbs).unwrap();
        let g = graph_from(m, &c.keep);
        let r = rewards_from(m, &c.values);
        let req = request(&c, m);
        match plan(&g, &r, &req) {
            Ok(p) => {
                prop_assert!(p.optimal);
                check_plan(&p, &g, &r, &req)?;
            }
            // Standing still satisfies every bound that contains 0, and these all do.
            Err(e) => prop_assert!(false, "no plan: {e}"),
        }
    }

    #[test]
    fn flow_is_optimal_among_walkable_gaits(c in case(2..=2, 0.7)) {
        let m = Model::sma(2).unwrap();
        let g = graph_from(m, &c.keep);
        let r = rewards_from(m, &c.values);
        let mut req = request(&c, m);
        req.l_max = Some(c.l_max.min(7));
        req.start = None; // the brute force searches from every state
        let p = plan(&g, &r, &req).unwrap();
        let (best, shortest) = brute_force(&g, &r, &req);
        prop_assert!((p.value(req.objective) - best).abs() < 1e-9,
            "planned {} brute force {}", p.value(req.objective), best);
        // Ties go to the fewest transitions (standing still when nothing beats it).
        prop_assert_eq!(p.length, shortest as usize, "shortest among equal optima");
    }

    /// Ties on grid rewards: the search's bounds on the completions that keep a walk shorter
    /// than the incumbent, against exhaustive search, at three limbs too.
    #[test]
    fn search_is_shortest_among_ties_by_brute_force(c in case(2..=3, 0.7)) {
        let m = Model::sma(c.limbs).unwrap();
        let g = graph_from(m, &c.keep);
        let r = rewards_from(m, &c.values);
        let mut req = request(&c, m);
        req.l_max = Some(c.l_max.min(if c.limbs == 3 { 5 } else { 7 }));
        req.start = None;
        let p = plan(&g, &r, &req).unwrap();
        prop_assert!(p.optimal);
        let (best, shortest) = brute_force(&g, &r, &req);
        prop_assert!((p.value(req.objective) - best).abs() < 1e-9,
            "planned {} brute force {}", p.value(req.objective), best);
        prop_assert_eq!(p.length, shortest as usize, "shortest among equal optima");
    }

    /// The walk search's pruning (starts bounded at another start's multipliers, passes with
    /// a floor under the start's bound) against exhaustive search, on continuous correlated
    /// rewards where no common step helps.
    #[test]
    fn search_equals_brute_force_on_learned_like_rewards(
        limbs in 2usize..=3,
        values in prop::collection::vec((-3.0f64..3.0, -0.5f64..0.5, -4.0f64..4.0), 56),
        keep in prop::collection::vec(prop::bool::weighted(0.8), 56),
        task in prop::sample::select(Objective::ALL.to_vec()),
        eps_y in 0.2f64..2.0,
        eps_theta in 1.0f64..8.0,
        l_max in 2u32..=7,
    ) {
        let m = Model::sma(limbs).unwrap();
        let g = graph_from(m, &keep);
        let r = learned_like(m, &values);
        let mut req = PlanRequest::new(task, l_max.min(if limbs == 3 { 5 } else { 7 }));
        req.bounds.y = Bound::symmetric(eps_y);
        req.bounds.theta = Bound::symmetric(eps_theta);
        let p = plan(&g, &r, &req).unwrap();
        prop_assert!(p.optimal);
        let (best, _) = brute_force(&g, &r, &req);
        prop_assert!((p.value(req.objective) - best).abs() <= 1e-9 * best.abs().max(1.0),
            "planned {} brute force {}", p.value(req.objective), best);
        prop_assert!(req.bounds.contain(p.objective) && p.length <= req.l_max.unwrap() as usize);
    }

    #[test]
    fn formulations_agree(c in case(2..=3, 0.35)) {
        let m = Model::sma(c.limbs).unwrap();
        let g = graph_from(m, &c.keep);
        let r = rewards_from(m, &c.values);
        let mut req = request(&c, m);
        let flow = plan(&g, &r, &req).unwrap();
        req.formulation = Formulation::Cycles;
        req.warm_start = false; // an independent solve, not seeded by the flow's answer
        let cyc = plan(&g, &r, &req).unwrap();
        prop_assert!(flow.optimal && cyc.optimal);
        prop_assert!((flow.value(req.objective) - cyc.value(req.objective)).abs() < 1e-9,
            "flow {} cycles {}", flow.value(req.objective), cyc.value(req.objective));
        check_plan(&cyc, &g, &r, &req)?;
    }

    #[test]
    fn stuck_limb_never_visits_a_removed_state(c in case(3..=3, 1.0), limb in 1usize..=3) {
        let m = Model::sma(3).unwrap();
        let stuck = m.stuck_limb(limb, 0).unwrap();
        let g = Graph::complete(m).with_stuck_limb(stuck);
        let r = rewards_from(m, &c.values);
        let mut req = request(&c, m);
        req.start = Some(m.state(0).unwrap()); // all relaxed: always possible
        let p = plan(&g, &r, &req).unwrap();
        for &s in p.gait.walk().iter().chain(&p.transit) {
            prop_assert!(stuck.allows(&m, s), "visited {}", m.format_state(s));
        }
        check_plan(&p, &g, &r, &req)?;
    }
}

fn st(m: &Model, s: &str) -> State {
    m.parse_state(s).unwrap()
}

/// Two loops, 00<->01 and 10<->11, each worth 2 in x; their y cancel only together. The best
/// circulation takes both (x = 4) but they share no state; the best walk is 2.
#[test]
fn connectivity_is_enforced() {
    let m = Model::sma(2).unwrap();
    let mut g = Graph::without_transitions(m);
    let mut r = Rewards::new(m);
    for (a, b, dx, dy) in [
        ("00", "01", 1.0, 1.0),
        ("01", "00", 1.0, 0.0),
        ("10", "11", 1.0, -1.0),
        ("11", "10", 1.0, 0.0),
        ("01", "10", 0.0, 0.0),
        ("11", "00", 0.0, 0.0),
    ] {
        let t = Transition::new(st(&m, a), st(&m, b));
        g.add_transition(t).unwrap();
        r.set(t, ArcStats::from_mean(Reward::new(dx, dy, 0.0), 1))
            .unwrap();
    }
    let mut req = PlanRequest::new(Objective::PlusX, 4);
    req.bounds.y = Bound::symmetric(0.0);
    for formulation in [Formulation::Flow, Formulation::Cycles] {
        req.formulation = formulation;
        let p = plan(&g, &r, &req).unwrap();
        assert!(p.stats.cuts > 0, "the first optimum was disconnected");
        assert!(p.stats.solves >= 2, "a round of cuts");
        assert_eq!(p.objective, Reward::new(2.0, 0.0, 0.0));
        assert_eq!(p.circulation.components().len(), 1);
        let names: Vec<String> = p.gait.walk().iter().map(|&s| m.format_state(s)).collect();
        assert_eq!(names, ["00", "01", "10", "11", "00"]);
        assert!(p.optimal);
    }
}

#[test]
fn infeasible_and_empty_are_told_apart() {
    let m = Model::sma(2).unwrap();
    let g = Graph::complete(m);
    let r = rewards_from(m, &[(2, 0, 0)]);
    // Every transition moves +1 in x: nothing moves the robot in -x.
    let p = plan(&g, &r, &PlanRequest::new(Objective::MinusX, 10)).unwrap();
    assert!(p.gait.is_empty() && p.optimal && p.length == 0);
    // x must be at least 100: no gait of 10 transitions gets there.
    let mut req = PlanRequest::new(Objective::PlusX, 10);
    req.bounds.x = Bound {
        lo: 100.0,
        hi: f64::INFINITY,
    };
    assert_eq!(plan(&g, &r, &req), Err(PlanError::Infeasible));
    let p = plan(&g, &r, &PlanRequest::new(Objective::PlusX, 10)).unwrap();
    assert_eq!(p.objective.dx, 10.0);
}

#[test]
fn missing_reward_and_bad_requests_are_errors() {
    let m = Model::sma(2).unwrap();
    let g = Graph::complete(m);
    let mut r = rewards_from(m, &[(1, 0, 0)]);
    r.clear(Transition::new(st(&m, "00"), st(&m, "11")));
    assert_eq!(
        plan(&g, &r, &PlanRequest::new(Objective::PlusX, 4))
            .unwrap_err()
            .to_string(),
        "transition 00->11 has no reward: measure it or remove it from the graph"
    );
    let r = rewards_from(m, &[(1, 0, 0)]);
    let mut req = PlanRequest::new(Objective::PlusX, 4);
    req.l_max = None;
    assert!(matches!(plan(&g, &r, &req), Err(PlanError::BadRequest(_))));
    let g2 = Graph::complete(m).with_stuck_limb(m.stuck_limb(1, 0).unwrap());
    let mut req = PlanRequest::new(Objective::PlusX, 4);
    req.start = Some(st(&m, "11"));
    assert!(matches!(
        plan(&g2, &r, &req),
        Err(PlanError::StartNotInGraph(_))
    ));
}

#[test]
fn time_budget_limits_the_gait() {
    let m = Model::sma(2).unwrap();
    let g = Graph::complete(m);
    let r = rewards_from(m, &[(2, 0, 0)]);
    let mut times = TransitionTimes::uniform(m, 1.0);
    // Make leaving 00 slow.
    for b in ["01", "10", "11"] {
        times.set(Transition::new(st(&m, "00"), st(&m, b)), 4.0);
    }
    let mut req = PlanRequest::new(Objective::PlusX, 100);
    req.l_max = None;
    req.time_budget = Some(TimeBudget { t_max: 9.5, times });
    let p = plan(&g, &r, &req).unwrap();
    // 9 transitions of 1 s avoiding 00.
    assert_eq!(p.length, 9);
    assert_eq!(p.time, Some(9.0));
    assert!(p.gait.walk().iter().all(|&s| s != st(&m, "00")));
}

#[test]
fn the_papers_robot() {
    let r =
        Rewards::from_csv_inferred(include_str!("../../examples/paper-rewards.csv"), 2).unwrap();
    let m = r.model();
    let g = Graph::complete(m);
    let p = plan(&g, &r, &PlanRequest::paper(Objective::PlusX)).unwrap();
    assert!(p.optimal);
    assert_eq!(p.objective.dx, 34.5);
    let p = plan(&g, &r, &PlanRequest::paper(Objective::MinusX)).unwrap();
    assert_eq!(p.objective.dx, -32.0);
    // Limb 2 fails: the paper's loss-of-limb experiment.
    let g = g.with_stuck_limb(m.stuck_limb(2, 0).unwrap());
    let p = plan(&g, &r, &PlanRequest::paper(Objective::PlusX)).unwrap();
    assert_eq!(p.objective.dx, 5.0);
    let p = plan(&g, &r, &PlanRequest::paper(Objective::MinusX)).unwrap();
    assert_eq!(p.objective.dx, -6.0);
    // Restricted to cycles of 3-4 transitions, as the paper's figures show.
    let g = Graph::complete(m);
    let mut req = PlanRequest::paper(Objective::PlusX);
    req.formulation = Formulation::Cycles;
    req.cycle_bounds = CycleBounds::between(3, 4);
    let p = plan(&g, &r, &req).unwrap();
    assert_eq!(p.objective.dx, 31.5);
    assert!(p.cycles.iter().all(|c| (3..=4).contains(&c.states.len())));
}

/// Standing still is the answer when no gait beats it: -x with x kept >= 0 on the paper's
/// robot has optimum 0, and many walks of up to 15 transitions also reach x = 0 (each of
/// them would wear the actuators for nothing).
#[test]
fn nothing_beats_standing_still() {
    let r =
        Rewards::from_csv_inferred(include_str!("../../examples/paper-rewards.csv"), 2).unwrap();
    let g = Graph::complete(r.model());
    let mut req = PlanRequest::paper(Objective::MinusX);
    req.bounds.x = Bound {
        lo: 0.0,
        hi: f64::INFINITY,
    };
    let p = plan(&g, &r, &req).unwrap();
    assert!(p.optimal);
    assert_eq!(p.objective.dx, 0.0);
    assert!(p.gait.is_empty(), "walk {:?}", p.gait.walk());
    assert_eq!(p.length, 0);
    // Without the tie-break a moving gait worth x = 0 is as good an answer to the solver
    // (microlp 0.6 returns a 2-transition one here).
    req.shortest_among_ties = false;
    let p = plan(&g, &r, &req).unwrap();
    assert_eq!(p.objective.dx, 0.0);
}

/// One transition 00->01 is worth x = 1, every other nothing; 01 can return directly or by a
/// detour. l_max 15 fits 7 uses (14 transitions); a 15th transition (a detour) adds nothing,
/// so the gait is the 14-transition one.
#[test]
fn ties_go_to_the_shorter_gait() {
    let m = Model::sma(2).unwrap();
    let g = Graph::complete(m);
    let mut r = rewards_from(m, &[(0, 0, 0)]);
    let t = Transition::new(st(&m, "00"), st(&m, "01"));
    r.set(t, ArcStats::from_mean(Reward::new(1.0, 0.0, 0.0), 1))
        .unwrap();
    for formulation in [Formulation::Flow, Formulation::Cycles] {
        let mut req = PlanRequest::new(Objective::PlusX, 15);
        req.formulation = formulation;
        let p = plan(&g, &r, &req).unwrap();
        assert!(p.optimal);
        assert_eq!(p.objective.dx, 7.0);
        assert_eq!(p.length, 14, "{formulation:?}: {:?}", p.gait.walk());
        assert_eq!(p.gait.circulation().uses(t), 7);
    }
}

/// xorshift64*, for reproducible random rewards.
fn random_rewards(m: Model, seed: u64) -> Rewards {
    let mut x = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    let mut next = move |lo: i64, hi: i64| {
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        lo + (x.wrapping_mul(0x2545_f491_4f6c_dd1d) % (hi - lo + 1) as u64) as i64
    };
    let mut r = Rewards::new(m);
    for a in m.states() {
        for b in m.states() {
            if a != b {
                let mean = if next(0, 2) == 0 {
                    Reward::ZERO
                } else {
                    Reward::new(
                        next(-8, 8) as f64 / 2.0,
                        next(-3, 3) as f64 / 2.0,
                        next(-15, 15) as f64,
                    )
                };
                r.set(Transition::new(a, b), ArcStats::from_mean(mean, 1))
                    .unwrap();
            }
        }
    }
    r
}

/// The time limit holds for the whole plan, rounds of connectivity cuts included: a 5-limb
/// robot (992 transitions) cannot be solved to optimality in 0.2 s here, and the plan still
/// comes back in about that time with a walkable gait and its gap.
#[test]
fn the_time_limit_holds_for_the_whole_plan() {
    let m = Model::sma(5).unwrap();
    let g = Graph::complete(m);
    for seed in 1..=4 {
        let r = random_rewards(m, seed);
        let mut req = PlanRequest::paper(Objective::PlusX);
        req.time_limit_s = 0.2;
        let t0 = std::time::Instant::now();
        let p = plan(&g, &r, &req).unwrap();
        let took = t0.elapsed().as_secs_f64();
        // Slack for building the model and the walk on a loaded machine (debug build).
        // Slack for a preempted thread on a loaded machine (a CPU hog on one core).
        assert!(took < 0.2 + 1.0, "seed {seed}: {took:.3} s");
        assert_eq!(p.circulation.components().len(), 1, "walkable");
        assert!(req.bounds.contain(p.objective));
        // A bound comes with the gap once the root relaxation is solved; a thread slowed by a
        // loaded machine may not get that far in 0.2 s (then neither is given).
        assert_eq!(p.gap.is_some(), p.optimal || p.bound.is_some());
        if let (false, Some(gap), Some(bound)) = (p.optimal, p.gap, p.bound) {
            assert!(gap >= 0.0 && gap.is_finite());
            assert!(
                bound >= p.objective.dx - 1e-9,
                "bound {bound} below the gait"
            );
        }
    }
}

/// microlp through good_lp reaches the same optimum as microlp driven directly (which prunes
/// by the rewards' common step): the same value and, after the tie-break, the same length, on
/// the paper's table (+x, -x, limb 2 failed) and on seeded random 3-limb robots, in the flow
/// formulation and the cycle formulation with 3-4-transition cycles.
#[test]
fn good_lp_microlp_reaches_the_same_optimum() {
    let paper =
        Rewards::from_csv_inferred(include_str!("../../examples/paper-rewards.csv"), 2).unwrap();
    let m = paper.model();
    let full = Graph::complete(m);
    let failed = full.clone().with_stuck_limb(m.stuck_limb(2, 0).unwrap());
    let mut cases: Vec<(String, Graph, Rewards, Objective)> = Vec::new();
    for task in [Objective::PlusX, Objective::MinusX] {
        cases.push((
            format!("paper {}", task.name()),
            full.clone(),
            paper.clone(),
            task,
        ));
        cases.push((
            format!("paper, limb 2 failed, {}", task.name()),
            failed.clone(),
            paper.clone(),
            task,
        ));
    }
    let m3 = Model::sma(3).unwrap();
    for seed in 11..=15 {
        let task = if seed % 2 == 0 {
            Objective::MinusX
        } else {
            Objective::PlusX
        };
        cases.push((
            format!("random seed {seed} {}", task.name()),
            Graph::complete(m3),
            random_rewards(m3, seed),
            task,
        ));
    }
    for (name, g, r, task) in &cases {
        for formulation in [Formulation::Flow, Formulation::Cycles] {
            let mut req = PlanRequest::paper(*task);
            req.formulation = formulation;
            req.cycle_bounds = CycleBounds::between(3, 4);
            req.time_limit_s = 60.0;
            req.start = g.states().first().copied();
            let direct = plan(g, r, &req).unwrap();
            req.backend = Backend::GoodLpMicroLp;
            let via = plan(g, r, &req).unwrap();
            let what = format!("{name}, {formulation:?}");
            assert!(direct.optimal && via.optimal, "{what}: not proven optimal");
            assert_eq!(via.value(*task), direct.value(*task), "{what}: value");
            assert_eq!(via.length, direct.length, "{what}: length");
            check_plan(&via, g, r, &req)
                .map_err(|e| format!("{what}: {e}"))
                .unwrap();
        }
    }
}

/// good_lp's microlp honours the plan's time limit and says when the gait is not proven
/// optimal, with microlp's bound (read through good_lp's `into_inner`).
#[test]
fn good_lp_microlp_reports_a_time_limited_plan() {
    let m = Model::sma(5).unwrap();
    let g = Graph::complete(m);
    let mut not_proven = 0;
    for seed in 1..=3 {
        let r = random_rewards(m, seed);
        let mut req = PlanRequest::paper(Objective::PlusX);
        req.backend = Backend::GoodLpMicroLp;
        req.formulation = Formulation::Flow;
        req.time_limit_s = 0.2;
        let t0 = std::time::Instant::now();
        let p = plan(&g, &r, &req).unwrap();
        let took = t0.elapsed().as_secs_f64();
        // Slack for a preempted thread on a loaded machine (a CPU hog on one core).
        assert!(took < 0.2 + 1.0, "seed {seed}: {took:.3} s");
        assert_eq!(p.circulation.components().len(), 1, "walkable");
        assert!(req.bounds.contain(p.objective));
        if !p.optimal {
            not_proven += 1;
            // The bound, read through good_lp's into_inner, once the root relaxation is solved
            // (a thread slowed by a loaded machine may not get that far in 0.2 s).
            assert_eq!(p.gap.is_some(), p.bound.is_some(), "seed {seed}");
            if let (Some(gap), Some(bound)) = (p.gap, p.bound) {
                assert!(gap > 0.0 && gap.is_finite(), "seed {seed}: gap {gap}");
                assert!(bound >= p.objective.dx - 1e-9);
            }
        }
    }
    // The direct backend cannot prove these in 0.2 s; through good_lp it is slower still.
    assert!(not_proven > 0, "every 5-limb plan proven optimal in 0.2 s");
}

/// Continuous rewards with correlated components, as a camera learns them: every arc moves,
/// slip (dy) and turn (dtheta) follow dx.
fn learned_like(model: Model, values: &[(f64, f64, f64)]) -> Rewards {
    let mut r = Rewards::new(model);
    let mut k = 0;
    for a in model.states() {
        for b in model.states() {
            if a != b {
                let (x, ey, et) = values[k % values.len()];
                k += 1;
                let mean = Reward::new(x, 0.3 * x + ey, 2.0 * x + et);
                r.set(Transition::new(a, b), ArcStats::from_mean(mean, 1))
                    .unwrap();
            }
        }
    }
    r
}

/// Transition times in tenths of a second, 0.5-2 s.
fn times_from(model: Model, tenths: &[u8]) -> TransitionTimes {
    let mut t = TransitionTimes::uniform(model, 1.0);
    let mut k = 0;
    for a in model.states() {
        for b in model.states() {
            if a != b {
                t.set(
                    Transition::new(a, b),
                    tenths[k % tenths.len()] as f64 / 10.0,
                );
                k += 1;
            }
        }
    }
    t
}

/// The walk search and the flow ILP (with its connectivity branching) on the same request:
/// the same optimum, and with ties to the shorter gait, the same length.
fn search_equals_ilp(
    g: &Graph,
    r: &Rewards,
    req: &PlanRequest,
    grid: bool,
) -> Result<(), TestCaseError> {
    let mut req = req.clone();
    req.formulation = Formulation::Search;
    let search = plan(g, r, &req);
    let mut ilp_req = req.clone();
    ilp_req.formulation = Formulation::Flow;
    ilp_req.time_limit_s = 3.0;
    let ilp = plan(g, r, &ilp_req);
    match (search, ilp) {
        (Ok(s), Ok(i)) => {
            prop_assert!(s.optimal, "the search proves its optimum");
            let sign = if req.objective.maximise() { 1.0 } else { -1.0 };
            let (vs, vi) = (sign * s.value(req.objective), sign * i.value(req.objective));
            let tol = 1e-6 * vi.abs().max(1.0);
            if i.optimal {
                prop_assert!((vs - vi).abs() <= tol, "search {} ilp {}", vs, vi);
                if grid && s.length != i.length {
                    // The ILP's tie-break (its second solve) may be cut short by its limit on
                    // a loaded machine, leaving its first optimum, no shorter than the
                    // shortest: then it gets a longer limit, once.
                    prop_assert!(s.length < i.length, "shortest among equal optima");
                    ilp_req.time_limit_s = 60.0;
                    let again = plan(g, r, &ilp_req).unwrap();
                    prop_assert_eq!(s.length, again.length, "shortest among equal optima");
                }
            } else {
                // The ILP ran out of time (continuous rewards, no step to prune by): the
                // search is at least as good as its gait and within its proven bound.
                prop_assert!(vs >= vi - tol, "search {} below the ilp's gait {}", vs, vi);
                if let Some(b) = i.bound {
                    prop_assert!(
                        vs <= sign * b + tol,
                        "search {} above the ilp's bound {}",
                        vs,
                        b
                    );
                }
            }
            check_plan(&s, g, r, &req)?;
            if let Some(tb) = &req.time_budget {
                prop_assert!(s.time.unwrap() <= tb.t_max + 1e-6);
            }
        }
        (Err(PlanError::Infeasible), Err(PlanError::Infeasible)) => {}
        // microlp failing on the ILP ("Singular matrix", seen once in 500 learned-like cases):
        // no cross-check for this case, the search's gait is still checked.
        (Ok(s), Err(PlanError::Solver(_))) => {
            prop_assert!(s.optimal, "the search proves its optimum");
            check_plan(&s, g, r, &req)?;
        }
        (s, i) => prop_assert!(
            false,
            "search {:?} ilp {:?}",
            s.map(|p| p.objective),
            i.map(|p| p.objective)
        ),
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 40, ..ProptestConfig::default() })]

    #[test]
    fn search_equals_ilp_on_grid_rewards(c in case(2..=4, 0.6), with_time in prop::bool::weighted(0.3),
                                         tenths in prop::collection::vec(5u8..=20, 16), t_max in 2u8..=12) {
        let m = Model::sma(c.limbs).unwrap();
        let g = graph_from(m, &c.keep);
        let r = rewards_from(m, &c.values);
        let mut req = request(&c, m);
        req.l_max = Some(c.l_max.min(if c.limbs == 4 { 8 } else { 12 }));
        if with_time {
            req.time_budget = Some(TimeBudget { t_max: t_max as f64, times: times_from(m, &tenths) });
        }
        search_equals_ilp(&g, &r, &req, true)?;
    }

    #[test]
    fn search_equals_ilp_on_learned_like_rewards(
        limbs in 2usize..=3,
        values in prop::collection::vec((-3.0f64..3.0, -0.5f64..0.5, -4.0f64..4.0), 56),
        keep in prop::collection::vec(prop::bool::weighted(0.8), 56),
        task in prop::sample::select(Objective::ALL.to_vec()),
        eps_y in 0.2f64..2.0,
        eps_theta in 1.0f64..8.0,
        l_max in 2u32..=9,
        start in 0usize..64,
    ) {
        let m = Model::sma(limbs).unwrap();
        let g = graph_from(m, &keep);
        let r = learned_like(m, &values);
        let mut req = PlanRequest::new(task, l_max);
        // Ties are not compared on continuous rewards; the ILP's tie-break solve is its
        // slowest there.
        req.shortest_among_ties = false;
        req.bounds.y = Bound::symmetric(eps_y);
        req.bounds.theta = Bound::symmetric(eps_theta);
        req.start = Some(m.state(start % m.state_count()).unwrap());
        search_equals_ilp(&g, &r, &req, false)?;
    }
}

#[test]
fn rewards_beyond_one_transition_and_budgets_beyond_the_bounds_are_typed_errors() {
    let m = Model::sma(2).unwrap();
    let g = Graph::complete(m);
    // Built in memory, as the daemon does: the CSV reader's check is not on this path.
    let mut r = rewards_from(m, &[(1, 0, 0)]);
    let t = Transition::new(st(&m, "00"), st(&m, "01"));
    for (mean, component, value) in [
        (Reward::new(1e308, 0.0, 0.0), Component::X, 1e308),
        (Reward::new(0.0, -1e7, 0.0), Component::Y, -1e7),
        (Reward::new(0.0, 0.0, 400.0), Component::Theta, 400.0),
    ] {
        r.set(t, ArcStats::from_mean(mean, 1)).unwrap();
        for f in [Formulation::Search, Formulation::Flow] {
            let mut req = PlanRequest::paper(Objective::PlusX);
            req.formulation = f;
            let e = plan(&g, &r, &req).unwrap_err();
            assert_eq!(
                e,
                PlanError::RewardOutOfRange {
                    arc: "00->01".into(),
                    component,
                    value
                }
            );
            assert!(e.to_string().starts_with("transition 00->01: d"), "{e}");
        }
    }
    let r = rewards_from(m, &[(1, 0, 0)]);
    let req = PlanRequest::new(Objective::PlusX, MAX_L_MAX + 1);
    assert_eq!(
        plan(&g, &r, &req).unwrap_err(),
        PlanError::LMaxTooLarge(MAX_L_MAX + 1)
    );
    for t_max in [
        MAX_T_MAX_S * 1.01,
        1e300,
        0.0,
        -1.0,
        f64::NAN,
        f64::INFINITY,
    ] {
        let mut req = PlanRequest::new(Objective::PlusX, 4);
        req.l_max = None;
        req.time_budget = Some(TimeBudget {
            t_max,
            times: TransitionTimes::uniform(m, 1.0),
        });
        assert!(
            matches!(plan(&g, &r, &req), Err(PlanError::TMaxOutOfRange(_))),
            "{t_max}"
        );
    }
    // Bounds beyond anything a gait can reach are no bounds (no huge rows for the solvers).
    let mut req = PlanRequest::new(Objective::PlusX, 4);
    req.bounds.y = Bound::symmetric(1e300);
    assert_eq!(
        plan(&g, &r, &req).unwrap().value(Objective::PlusX),
        4.0 / 2.0
    );
    req.bounds.y = Bound {
        lo: 1e300,
        hi: f64::INFINITY,
    };
    assert_eq!(plan(&g, &r, &req).unwrap_err(), PlanError::Infeasible);
}

#[test]
fn the_csv_reader_names_an_impossible_reward() {
    let text = include_str!("../../examples/paper-rewards.csv").replacen(
        "000,010,0,0,0",
        "000,010,1e308,0,0",
        1,
    );
    let e = Rewards::from_csv_inferred(&text, 2).unwrap_err();
    assert_eq!(
        e.to_string(),
        "line 3: arc 000->010: dx = 1e308 is beyond what one transition can do (|dx| <= 1000000)"
    );
}

/// At the request's bounds a plan still keeps to its time limit: the longest gait when only
/// t_max bounds it is MAX_L_MAX transitions, and l_max = MAX_L_MAX goes to the flow ILP.
#[test]
fn requests_at_the_bounds_keep_to_the_time_limit() {
    let m = Model::sma(3).unwrap();
    let g = Graph::complete(m);
    let r = random_rewards(m, 7);
    let mut reqs = Vec::new();
    let mut req = PlanRequest::paper(Objective::PlusX);
    req.l_max = Some(MAX_L_MAX);
    reqs.push(req.clone());
    req.l_max = None;
    req.time_budget = Some(TimeBudget {
        t_max: MAX_T_MAX_S,
        times: TransitionTimes::uniform(m, 0.01),
    });
    reqs.push(req);
    for mut req in reqs {
        req.time_limit_s = 0.5;
        let t0 = std::time::Instant::now();
        let p = plan(&g, &r, &req).unwrap();
        // The limit plus building the walk, with a loaded machine's margin.
        assert!(t0.elapsed().as_secs_f64() < 5.0, "{:?}", t0.elapsed());
        assert!(p.length <= MAX_L_MAX as usize);
    }
}
