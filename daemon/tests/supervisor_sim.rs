//! The supervisor and the loop together, on simulated limbs and a simulated camera with a
//! simulated clock (1 ms ticks), planning with the real ILP (the planner crate, microlp):
//! learn the paper's table from scratch and walk +x; notice a changed surface and re-learn;
//! lose a limb and walk without it; come back up from the state directory.

mod support;
use softgait::config::Config;
use softgait::supervisor::learning::LEARNED_FILE;
use softgait::supervisor::{BEFORE_DRIFT_FILE, Mode, Supervisor};
use softgait_rt::events::LoopEvent;
use softgait_rt::executor::{ExecParams, Executor, tick};
use softgait_rt::latest::PoseSample;
use softgait_rt::program::GaitProgram;
use softgait_rt::ring::{Consumer, Producer, ring};
use softgait_rt::sim::SimRobot;
use softgait_rt::slot::{Offer, Take, slot};
use std::path::{Path, PathBuf};
use support::{PAPER_ROBOT_WIRING, paper_csv, paper_truth};

const MS: u64 = 1_000_000;
/// The loop's stale_ns here: a pose older is not fresh.
const STALE_NS: u64 = 100 * MS;

fn config(state_dir: &Path, prior: bool) -> Config {
    let prior_line = if prior {
        format!(
            "prior = \"{}/../examples/paper-rewards.csv\"",
            env!("CARGO_MANIFEST_DIR")
        )
    } else {
        String::new()
    };
    let text = format!(
        r#"{PAPER_ROBOT_WIRING}
[transition]
timeout_s = 2.0
settle_s = 0.05
[sma]
# Longer than the transition timeout, so that an open coil is a transition timeout.
max_heat_s = 2.5
board_on_time_limit_s = 3.0
[task]
objective = "+x"
eps_y = 1
eps_theta = 5
l_max = 15
[learning]
forgetting = 0.9
# SimRobot moves the body by the commanded arc once all limbs arrive, whatever order they switch
# in (its 1 s heating and 2 s cooling put them a second apart): no sample is two arcs' sum here.
max_switch_spread_ms = 60000
explore_repetitions = 1
{prior_line}
[drift]
slack_sigma = 0.5
threshold_sigma = 5.0
min_periods = 2
[state]
dir = "{}"
"#,
        state_dir.display()
    );
    Config::parse(&text, "test.toml", Path::new("/")).unwrap()
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("softgait-sup-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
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
}

impl World {
    fn new(cfg: Config) -> World {
        let mut params = ExecParams::from(&cfg);
        params.stale_ns = STALE_NS;
        let mut robot = SimRobot::new(3, paper_truth());
        // Fast coils so that a test walks for minutes of robot time in a second.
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
        };
        w.sup.start(&mut w.offer);
        w
    }

    /// One supervisor poll as its thread does it: first what the loop's cells hold (the pose
    /// the loop was given, and whether it is fresh: younger than its stale_ns, 100 ms here).
    fn poll(&mut self, pose: Option<softgait_rt::hardware::Pose>) {
        let sample = pose.map(|p| PoseSample {
            capture_ns: p.capture_ns,
            x: p.x,
            y: p.y,
            theta: p.theta,
        });
        let fresh = sample.is_some_and(|p| self.now.saturating_sub(p.capture_ns) <= STALE_NS);
        self.sup
            .sense(self.now, sample, fresh, self.robot.activated(), 0b111);
        self.sup.poll(self.now, &mut self.rx, &mut self.offer);
    }

    /// Runs the loop at 1 kHz and the supervisor every 10 ms for `seconds` of robot time, or
    /// until `until` holds.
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
            if i % 10 == 0 {
                self.poll(pose);
                if until(&self.sup) {
                    return true;
                }
            }
        }
        false
    }
}

fn mean_x(sup: &Supervisor, from: usize, to: usize) -> f64 {
    sup.learner().get(from, to).unwrap().mean[0]
}

#[test]
fn learns_the_paper_table_from_scratch_then_walks_plus_x() {
    let dir = temp_dir("learn");
    let mut w = World::new(config(&dir, false));
    assert_eq!(w.sup.mode(), Mode::Exploring);
    // Before the first observation: none of the 56 arcs learned (it said [0, 0]).
    assert_eq!(w.sup.status().coverage, (0, 56));
    // 56 arcs once each, about 0.5 s per transition.
    assert!(
        w.run_until(120.0, |s| s.mode() == Mode::Walking),
        "exploration did not finish: {:?}",
        w.sup.status()
    );
    let st = w.sup.status().clone();
    assert_eq!(st.coverage, (56, 56));
    // Every arc learned its true reward (noise-free camera): e.g. 011 -> 100 is [4, 0.5, 15].
    let truth = paper_truth();
    for from in 0..8 {
        for to in 0..8 {
            if from != to {
                let e = w.sup.learner().get(from, to).unwrap();
                for c in 0..3 {
                    assert!(
                        (e.mean[c] - truth[from * 8 + to][c]).abs() < 1e-6,
                        "{from:03b}->{to:03b}: {:?} vs {:?}",
                        e.mean,
                        truth[from * 8 + to]
                    );
                }
            }
        }
    }
    // The plan is the paper table's +x optimum, as `softgait plan` computes it.
    let plan = st.plan.clone().unwrap();
    let model = planner::model::Model::sma(3).unwrap();
    let rewards = planner::rewards::Rewards::from_csv(&paper_csv(), model).unwrap();
    let graph = planner::graph::Graph::complete(model);
    let mut req = planner::optimize::PlanRequest::paper(planner::Objective::PlusX);
    req.start = model.state(w.ex.state() as usize).ok();
    let want = planner::optimize::plan(&graph, &rewards, &req).unwrap();
    assert!(
        (plan.planned[0] - want.objective.dx).abs() < 1e-6,
        "{plan:?}"
    );
    assert!(plan.planned[0] > 10.0);
    assert!(plan.planned[1].abs() <= 1.0 + 1e-9 && plan.planned[2].abs() <= 5.0 + 1e-9);
    // Learned rewards were saved atomically.
    assert!(dir.join(LEARNED_FILE).exists());

    // Walk: the robot moves +x by about the planned amount per period; no drift.
    let (x0, y0) = (w.robot.world[0], w.robot.world[1]);
    let periods0 = w.ex.stats.periods;
    w.run_until(60.0, |_| false);
    let periods = (w.ex.stats.periods - periods0) as f64;
    assert!(periods >= 3.0, "{periods} periods");
    let st = w.sup.status();
    assert_eq!(st.drifts, 0);
    let p = st.last_period.clone().unwrap();
    assert!((p.observed[0] - p.planned[0]).abs() < 1e-6, "{p:?}");
    // And the body really went that far on the table (heading drifts by <= 5 deg a period).
    let moved = (w.robot.world[0] - x0).hypot(w.robot.world[1] - y0);
    assert!(
        moved > 0.5 * periods * plan.planned[0],
        "moved {moved} in {periods} periods"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn exploring_waits_standing_for_the_camera_then_walks_no_arc_blind() {
    let dir = temp_dir("waitcam");
    let mut w = World::new(config(&dir, false));
    // The camera is not up yet (in the guest its first pose came 27-59 s after the daemon's).
    w.robot.frame_ns = u64::MAX / 4;
    w.run_until(20.0, |_| false);
    let st = w.sup.status().clone();
    assert_eq!(st.mode, Mode::Exploring, "{st:?}");
    assert!(st.waiting_for_poses, "{st:?}");
    assert!(!st.vision_fresh, "{st:?}");
    assert_eq!(w.ex.stats.transitions, 0, "it walked blind: {st:?}");
    assert_eq!(w.robot.activated(), 0, "the limbs stand relaxed");
    assert_eq!(st.observations, 0);
    // The operator marks limb 3 faulty and clears it while it waits: still nothing walks, and
    // no task gait is planned on the empty table.
    w.sup.set_fault(3, &mut w.offer);
    w.run_until(2.0, |_| false);
    w.sup.clear_fault(3, &mut w.offer);
    w.run_until(2.0, |_| false);
    let st = w.sup.status().clone();
    assert!(st.waiting_for_poses && st.plan.is_none(), "{st:?}");
    assert_eq!(w.ex.stats.transitions, 0, "it walked blind: {st:?}");
    // The camera comes up: exploring begins and no transition lacks its poses.
    w.robot.frame_ns = 10 * MS;
    assert!(
        w.run_until(2.0, |s| !s.status().waiting_for_poses),
        "{:?}",
        w.sup.status()
    );
    assert!(
        w.run_until(120.0, |s| s.mode() == Mode::Walking),
        "exploration did not finish: {:?}",
        w.sup.status()
    );
    let st = w.sup.status();
    assert_eq!(st.coverage, (56, 56), "{st:?}");
    assert_eq!(st.without_pose, 0, "{st:?}");
    assert!(st.vision_fresh);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_stop_while_waiting_for_the_camera_holds_when_the_camera_comes() {
    let dir = temp_dir("waitstop");
    let mut w = World::new(config(&dir, false));
    w.robot.frame_ns = u64::MAX / 4;
    w.run_until(2.0, |_| false);
    assert!(w.sup.status().waiting_for_poses);
    w.sup.stop_walking(&mut w.offer);
    w.robot.frame_ns = 10 * MS;
    w.run_until(10.0, |_| false);
    let st = w.sup.status();
    assert_eq!(st.mode, Mode::Stopped, "{st:?}");
    assert!(!st.waiting_for_poses, "{st:?}");
    assert_eq!(w.ex.stats.transitions, 0, "it moved after the stop: {st:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn every_limb_faulted_while_waiting_explores_once_they_recover() {
    let dir = temp_dir("waitfault");
    let mut w = World::new(config(&dir, false));
    w.robot.frame_ns = u64::MAX / 4;
    w.run_until(2.0, |_| false);
    for k in 1..=3 {
        w.sup.set_fault(k, &mut w.offer);
    }
    // The camera comes up while nothing can move: no plan on the unlearned table.
    w.robot.frame_ns = 10 * MS;
    w.run_until(3.0, |_| false);
    let st = w.sup.status().clone();
    assert_eq!(st.mode, Mode::Stopped, "{st:?}");
    assert!(
        st.last_error
            .as_deref()
            .unwrap_or("")
            .contains("every limb is faulted"),
        "{st:?}"
    );
    assert!(st.plan.is_none(), "{st:?}");
    assert_eq!(w.ex.stats.transitions, 0);
    for k in 1..=3 {
        w.sup.clear_fault(k, &mut w.offer);
    }
    assert!(
        w.run_until(120.0, |s| s.mode() == Mode::Walking),
        "exploring did not resume: {:?}",
        w.sup.status()
    );
    let st = w.sup.status();
    assert_eq!(st.coverage, (56, 56), "{st:?}");
    assert_eq!(st.last_error, None, "{st:?}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Samples learned of every arc, and of all arcs together.
fn samples(sup: &Supervisor) -> u64 {
    (0..8)
        .flat_map(|f| (0..8).map(move |t| (f, t)))
        .filter_map(|(f, t)| sup.learner().get(f, t).map(|e| e.count))
        .sum()
}

#[test]
fn exploring_ends_by_sampling_the_arcs_the_choice_of_gait_depends_on() {
    // One sample an arc: each mean is uncertain by min_sigma (0.1), and the paper's table has
    // gaits within that of its +x optimum (34.5 at l_max 15), so the choice depends on the
    // arcs they use differently. Any gain above min_sigma is asked for (decide_margin 0; the
    // default 3 % of 34.5 is more than these near-twins can gain, and none is walked).
    let dir = temp_dir("decide");
    let mut cfg = config(&dir, false);
    cfg.learning.decide_margin = 0.0;
    let mut w = World::new(cfg);
    assert!(
        w.run_until(120.0, |s| s.status().deciding.is_some()),
        "no deciding lap: {:?}",
        w.sup.status()
    );
    let st = w.sup.status().clone();
    let d = st.deciding.clone().unwrap();
    assert_eq!(st.mode, Mode::Exploring);
    assert_eq!(st.coverage, (56, 56), "deciding comes after exploring");
    assert_eq!(d.round, 1);
    assert!(!d.arcs.is_empty());
    // Worth walking for: more than min_sigma.
    assert!(d.gain > 0.1, "{d:?}");
    assert_eq!(
        st.plan.as_ref().unwrap().kind,
        softgait::supervisor::PlanKind::Explore
    );
    // The lap walks those arcs: each gets a second sample (explore_repetitions = 1 more).
    let model = planner::model::Model::sma(3).unwrap();
    let decided: Vec<(usize, usize)> = d
        .arcs
        .iter()
        .map(|a| {
            let (f, t) = a.split_once('>').unwrap();
            (
                model.parse_state(f).unwrap().index(),
                model.parse_state(t).unwrap().index(),
            )
        })
        .collect();
    // The lap may be entered anywhere in its walk; once it is over (the next lap, or the
    // gait), every arc it named has its second sample.
    assert!(w.run_until(120.0, |s| {
        s.status().deciding.as_ref().is_none_or(|d| d.round > 1)
    }));
    for &(f, t) in &decided {
        assert!(w.sup.learner().get(f, t).unwrap().count >= 2, "{f}->{t}");
    }
    assert!(
        w.run_until(120.0, |s| s.mode() == Mode::Walking),
        "deciding did not end: {:?}",
        w.sup.status()
    );
    let st = w.sup.status().clone();
    assert!(st.deciding.is_none());
    assert!((1..=3).contains(&st.deciding_laps), "{}", st.deciding_laps);
    // Noise-free camera: the gait walked is the true optimum from where it starts.
    let plan = st.plan.clone().unwrap();
    let rewards = planner::rewards::Rewards::from_csv(&paper_csv(), model).unwrap();
    let mut req = planner::optimize::PlanRequest::paper(planner::Objective::PlusX);
    req.start = model.state(w.ex.state() as usize).ok();
    let want =
        planner::optimize::plan(&planner::graph::Graph::complete(model), &rewards, &req).unwrap();
    assert!(
        (plan.planned[0] - want.objective.dx).abs() < 1e-6,
        "{plan:?}"
    );
    let with_deciding = samples(&w.sup);
    std::fs::remove_dir_all(&dir).ok();

    // With decide_z = 0 the plan is walked as soon as exploring ends: no deciding lap, fewer
    // samples.
    let dir = temp_dir("decide-off");
    let mut cfg = config(&dir, false);
    cfg.learning.decide_margin = 0.0;
    cfg.learning.decide_z = 0.0;
    let mut w = World::new(cfg);
    assert!(w.run_until(120.0, |s| s.mode() == Mode::Walking));
    assert_eq!(w.sup.status().deciding_laps, 0);
    assert!(
        samples(&w.sup) < with_deciding,
        "{} samples without deciding, {with_deciding} with",
        samples(&w.sup)
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_fault_or_a_stop_during_a_deciding_lap_ends_it() {
    for stop in [false, true] {
        let dir = temp_dir(if stop { "decide-stop" } else { "decide-fault" });
        let mut cfg = config(&dir, false);
        cfg.learning.decide_margin = 0.0;
        let mut w = World::new(cfg);
        assert!(w.run_until(120.0, |s| s.status().deciding.is_some()));
        let laps = w.sup.status().deciding_laps;
        if stop {
            w.sup.stop_walking(&mut w.offer);
            assert_eq!(w.sup.mode(), Mode::Stopped);
        } else {
            // A robot that lost a limb moves on at once on the table as learned: no detour.
            w.sup.set_fault(2, &mut w.offer);
            assert_eq!(w.sup.mode(), Mode::Walking, "{:?}", w.sup.status());
            assert!(
                w.sup
                    .status()
                    .plan
                    .as_ref()
                    .unwrap()
                    .stuck_limbs
                    .contains(&2)
            );
        }
        w.run_until(10.0, |_| false);
        let st = w.sup.status();
        assert!(st.deciding.is_none(), "{st:?}");
        assert_eq!(st.deciding_laps, laps);
        std::fs::remove_dir_all(&dir).ok();
    }
}

#[test]
fn with_risk_z_the_gait_keeps_its_bounds_by_the_learned_uncertainty() {
    let dir = temp_dir("risk");
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-rewards.csv"),
    )
    .unwrap();
    let mut cfg = config(&dir, false);
    cfg.learning.risk_z = 1.645;
    let mut w = World::new(cfg);
    assert!(
        w.run_until(120.0, |s| s.mode() == Mode::Walking),
        "exploration did not finish: {:?}",
        w.sup.status()
    );
    // One sample an arc: each mean is uncertain by min_sigma (0.1 in y, 1 degree).
    let plan = w.sup.status().plan.clone().unwrap();
    let model = planner::model::Model::sma(3).unwrap();
    let walk: Vec<_> = plan
        .walk
        .iter()
        .map(|s| model.parse_state(s).unwrap())
        .collect();
    let gait =
        planner::gait::Gait::from_walk(walk, &planner::graph::Graph::complete(model)).unwrap();
    let var = |t: planner::graph::Transition| w.sup.learner().mean_variance_of(t);
    let sigma = planner::optimize::risk::circulation_sigma(&gait.circulation(), &var);
    assert!(sigma.dy > 0.0);
    assert!(
        plan.planned[1].abs() + 1.645 * sigma.dy <= 1.0 + 1e-6,
        "J_y {} sigma {}",
        plan.planned[1],
        sigma.dy
    );
    assert!(
        plan.planned[2].abs() + 1.645 * sigma.dtheta <= 5.0 + 1e-6,
        "{plan:?}"
    );
    // It still walks +x, and the plan on the means alone would have used the margins.
    assert!(plan.planned[0] > 5.0, "{plan:?}");
    let rewards = planner::rewards::Rewards::from_csv(&text, model).unwrap();
    let means = planner::optimize::plan(
        &planner::graph::Graph::complete(model),
        &rewards,
        &planner::optimize::PlanRequest::paper(planner::Objective::PlusX),
    )
    .unwrap();
    assert!(plan.planned[0] <= means.objective.dx + 1e-6);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_changed_surface_is_detected_and_relearned() {
    let dir = temp_dir("drift");
    // Start from the paper's prior: walking at once, then the surface turns out different.
    let mut w = World::new(config(&dir, true));
    assert_eq!(w.sup.mode(), Mode::Walking);
    w.run_until(20.0, |_| false);
    assert_eq!(w.sup.status().drifts, 0, "{:?}", w.sup.status().last_period);
    // Slippery surface: every transition moves the robot half as far.
    for r in w.robot.rewards.iter_mut() {
        r[0] *= 0.5;
        r[1] *= 0.5;
    }
    assert!(
        w.run_until(60.0, |s| s.status().drifts > 0),
        "drift not detected: {:?}",
        w.sup.status()
    );
    let p = w.sup.status().last_period.clone().unwrap();
    assert!(
        p.drift.as_deref().unwrap().contains("lower than planned"),
        "{p:?}"
    );
    assert_eq!(w.sup.mode(), Mode::Exploring);
    assert!(dir.join(BEFORE_DRIFT_FILE).exists(), "old rewards kept");
    // Re-exploration learns the new surface and re-plans.
    assert!(w.run_until(120.0, |s| s.mode() == Mode::Walking));
    assert!((mean_x(&w.sup, 0b011, 0b100) - 2.0).abs() < 1e-6);
    let plan = w.sup.status().plan.clone().unwrap();
    assert_eq!(plan.kind.name(), "task");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_failed_limb_is_walked_around_and_comes_back() {
    let dir = temp_dir("fault");
    let mut w = World::new(config(&dir, true));
    w.run_until(5.0, |_| false);
    // Limb 2's coil opens: its next activation times out.
    w.robot.open_coil = 0b010;
    assert!(
        w.run_until(30.0, |s| !s.status().faulty_limbs.is_empty()),
        "no fault noticed"
    );
    assert_eq!(w.sup.status().faulty_limbs, vec![2]);
    assert!(
        w.sup
            .status()
            .last_fault
            .as_deref()
            .unwrap()
            .contains("timed out")
    );
    let plan = w.sup.status().plan.clone().unwrap();
    assert_eq!(plan.stuck_limbs, vec![2]);
    assert!(
        plan.walk.iter().all(|s| s.as_bytes()[1] == b'0'),
        "{plan:?}"
    );
    // The robot walks on without limb 2, learning nothing new about the graph (no exploration).
    let t0 = w.ex.stats.transitions;
    w.run_until(30.0, |_| false);
    assert!(w.ex.stats.transitions > t0 + 10);
    assert_eq!(w.sup.mode(), Mode::Walking);
    assert_eq!(w.ex.stats.faults, 1);
    // Repaired: the operator clears the fault and the full graph is used again.
    w.robot.open_coil = 0;
    w.sup.clear_fault(2, &mut w.offer);
    assert!(w.sup.status().faulty_limbs.is_empty());
    assert!(w.sup.status().plan.clone().unwrap().stuck_limbs.is_empty());
    w.run_until(30.0, |_| false);
    assert_eq!(w.ex.stats.faults, 1, "{:?}", w.sup.status());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn learned_rewards_survive_a_restart() {
    let dir = temp_dir("restart");
    let mut w = World::new(config(&dir, false));
    assert!(w.run_until(120.0, |s| s.mode() == Mode::Walking));
    w.sup.save(w.now);
    let before = mean_x(&w.sup, 0b001, 0b111);
    // A new daemon on the same state directory walks at once, with the same estimates.
    let w2 = World::new(config(&dir, false));
    assert_eq!(w2.sup.mode(), Mode::Walking);
    assert_eq!(mean_x(&w2.sup, 0b001, 0b111), before);
    assert!((before - 3.5).abs() < 1e-9, "{before}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_learned_file_the_daemon_cannot_use_is_kept_aside_and_the_robot_starts_anyway() {
    let dir = temp_dir("poisoned");
    std::fs::create_dir_all(&dir).unwrap();
    // What the issue's attack left on disk: a variance that overflowed, a mean far off.
    let poisoned = "from,to,dx,dy,dtheta,count,var_dx,var_dy,var_dtheta,weight,seconds\n\
                    000,001,-2.9e302,0,0,4,inf,0,0,4,1\n";
    std::fs::write(dir.join(LEARNED_FILE), poisoned).unwrap();
    // With the paper's prior: the prior is used.
    let w = World::new(config(&dir, true));
    assert_eq!(w.sup.mode(), Mode::Walking, "planned from the prior");
    let kept = dir.join("learned-rewards.rejected-1.csv");
    assert_eq!(
        std::fs::read_to_string(&kept).unwrap(),
        poisoned,
        "kept, unchanged"
    );
    assert!(!dir.join(LEARNED_FILE).exists());
    let why = w.sup.status().last_error.clone().unwrap_or_default();
    assert!(
        why.contains("learned-rewards.csv:2: field `var_dx`: `inf` is not a finite number")
            && why.contains("rejected-1.csv"),
        "{why}"
    );
    // Again with no prior: it explores; a second bad file is kept beside the first.
    std::fs::write(dir.join(LEARNED_FILE), "not a table\n").unwrap();
    let mut w = World::new(config(&dir, false));
    assert_eq!(w.sup.mode(), Mode::Exploring);
    assert!(dir.join("learned-rewards.rejected-2.csv").exists());
    assert_eq!(std::fs::read_to_string(&kept).unwrap(), poisoned);
    // What it learns and saves, it reads back at the next start.
    assert!(w.run_until(120.0, |s| s.mode() == Mode::Walking));
    w.sup.save(w.now);
    let w2 = World::new(config(&dir, false));
    assert_eq!(w2.sup.mode(), Mode::Walking);
    assert_eq!(w2.sup.status().last_error, None);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_control_socket_drives_the_supervisor() {
    use serde_json::{Value, json};
    use softgait::service::control::{ControlServer, dispatch};
    use std::io::{BufRead, BufReader, Write};
    use std::os::unix::net::UnixStream;

    let dir = temp_dir("control");
    let mut w = World::new(config(&dir, true));
    w.run_until(3.0, |_| false);
    let path = dir.join("control.sock");
    let mut server = ControlServer::bind(&path).unwrap();
    let client = UnixStream::connect(&path).unwrap();
    client
        .set_read_timeout(Some(std::time::Duration::from_millis(5)))
        .unwrap();
    let mut reader = BufReader::new(client.try_clone().unwrap());
    let mut writer = client;
    let mut ask = |w: &mut World, req: &str| -> Value {
        writer.write_all(req.as_bytes()).unwrap();
        writer.write_all(b"\n").unwrap();
        for _ in 0..1000 {
            let rt = softgait::protocol::LoopStatus {
                ticks: 1,
                ..Default::default()
            };
            server.poll(|line| dispatch(line, &mut w.sup, &mut w.offer, &rt));
            let mut s = String::new();
            if reader.read_line(&mut s).is_ok() && !s.is_empty() {
                return serde_json::from_str(&s).unwrap();
            }
        }
        panic!("no reply to {req}");
    };

    let st = ask(&mut w, r#"{"cmd":"status"}"#);
    assert_eq!(st["ok"], json!(true));
    assert_eq!(st["status"]["mode"], json!("walking"));
    assert_eq!(st["loop"]["ticks"], json!(1));
    let x_plus = st["status"]["plan"]["planned"][0].as_f64().unwrap();
    assert!(x_plus > 10.0);

    // A task change goes through the planner and the slot like any re-plan.
    let r = ask(
        &mut w,
        r#"{"cmd":"task","task":{"objective":"-x","eps_y":1,"eps_theta":5,"l_max":15}}"#,
    );
    assert_eq!(r["ok"], json!(true), "{r}");
    assert!(r["plan"]["planned"][0].as_f64().unwrap() < -10.0, "{r}");
    w.run_until(10.0, |_| false);
    let gen_now = w.sup.status().running_generation.unwrap();
    assert_eq!(
        Some(gen_now),
        w.sup.status().plan.as_ref().map(|p| p.generation)
    );

    // A bad task is refused with a reason, and the robot keeps its task.
    let r = ask(
        &mut w,
        r#"{"cmd":"task","task":{"objective":"-x","l_max":15,"t_max":3}}"#,
    );
    assert_eq!(r["ok"], json!(false));
    assert!(r["error"].as_str().unwrap().contains("not both"), "{r}");
    assert_eq!(w.sup.task().objective.to_string(), "-x");

    // The operator fails limb 3, then clears it.
    let r = ask(&mut w, r#"{"cmd":"fault","action":"set","limb":3}"#);
    assert_eq!(r["faulty_limbs"], json!([3]));
    assert!(
        r["plan"]["walk"]
            .as_array()
            .unwrap()
            .iter()
            .all(|s| s.as_str().unwrap().ends_with('0'))
    );
    let r = ask(&mut w, r#"{"cmd":"fault","action":"clear","limb":3}"#);
    assert_eq!(r["faulty_limbs"], json!([]));
    let r = ask(&mut w, r#"{"cmd":"fault","action":"set","limb":9}"#);
    assert_eq!(r["ok"], json!(false));

    // Exports: the CSV reads back with the planner; the strip and the SVG are there.
    let r = ask(&mut w, r#"{"cmd":"rewards"}"#);
    let csv = r["csv"].as_str().unwrap();
    let model = planner::model::Model::sma(3).unwrap();
    assert!(planner::rewards::Rewards::from_csv(csv, model).is_ok());
    let r = ask(&mut w, r#"{"cmd":"gait"}"#);
    assert!(r["strip"].as_str().unwrap().len() > 10);
    let r = ask(&mut w, r#"{"cmd":"graph"}"#);
    assert!(r["svg"].as_str().unwrap().starts_with("<svg"));

    // Garbage gets an error and the connection still works.
    let r = ask(&mut w, r#"{"cmd":"status","extra":1}"#);
    assert_eq!(r["ok"], json!(false));
    let r = ask(&mut w, "]]]");
    assert_eq!(r["ok"], json!(false));
    assert_eq!(ask(&mut w, r#"{"cmd":"status"}"#)["ok"], json!(true));
    drop(server);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_board_fault_that_clears_brings_the_limb_back() {
    let dir = temp_dir("hwfault");
    let mut w = World::new(config(&dir, true));
    w.run_until(3.0, |_| false);
    assert!(w.sup.status().vision_fresh);
    // The board reports limb 3 faulty (an EMCY), then recovers.
    w.robot.faulted = 0b001;
    assert!(w.run_until(1.0, |s| s.status().faulty_limbs == vec![3]));
    assert!(
        w.sup
            .status()
            .last_fault
            .as_deref()
            .unwrap()
            .contains("hardware fault: limb 3 (right): open circuit"),
        "{:?}",
        w.sup.status().last_fault
    );
    w.run_until(3.0, |_| false);
    w.robot.faulted = 0;
    assert!(
        w.run_until(1.0, |s| s.status().faulty_limbs.is_empty()),
        "{:?}",
        w.sup.status()
    );
    let plan = w.sup.status().plan.clone().unwrap();
    assert!(plan.stuck_limbs.is_empty());
    // The camera dies: the gait goes on open-loop and the status says so.
    w.robot.frame_ns = u64::MAX / 4;
    let t0 = w.ex.stats.transitions;
    w.run_until(5.0, |_| false);
    assert!(!w.sup.status().vision_fresh);
    assert!(w.ex.stats.transitions > t0 + 3);
    assert_eq!(w.sup.mode(), Mode::Walking);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn every_limb_faulted_stops_cool_and_walking_resumes_when_they_recover() {
    // What a CAN bus-off looks like to the supervisor: every limb faulted by the hardware at once.
    let dir = temp_dir("allfault");
    let mut w = World::new(config(&dir, true));
    w.run_until(3.0, |_| false);
    assert_eq!(w.sup.mode(), Mode::Walking);
    let generation = w.sup.status().plan.as_ref().unwrap().generation;
    w.robot.faulted = 0b111;
    assert!(w.run_until(1.0, |s| s.status().faulty_limbs == vec![1, 2, 3]));
    w.run_until(0.5, |_| false);
    let st = w.sup.status();
    assert_eq!(st.mode, Mode::Stopped, "{st:?}");
    assert!(
        st.last_error
            .as_deref()
            .is_some_and(|e| e.contains("every limb is faulted")),
        "{st:?}"
    );
    assert_eq!(st.plan.as_ref().unwrap().generation, generation, "no plan");
    assert!(w.ex.is_faulted(), "the loop waits, everything cool");
    w.robot.faulted = 0;
    assert!(
        w.run_until(2.0, |s| s.status().faulty_limbs.is_empty()
            && s.mode() == Mode::Walking),
        "{:?}",
        w.sup.status()
    );
    let st = w.sup.status();
    assert!(st.plan.as_ref().unwrap().generation > generation);
    assert_eq!(st.last_error, None);
    let t0 = w.ex.stats.transitions;
    w.run_until(5.0, |_| false);
    assert!(w.ex.stats.transitions > t0 + 3, "walking again");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn limbs_that_return_one_by_one_end_in_a_gait_with_no_stale_error() {
    // After a bus-off the limbs may come back one at a time: with only limb 3 the best +x gait
    // is standing still, and once all are back the robot walks, and the status no longer says
    // it stands.
    let dir = temp_dir("onebyone");
    let mut w = World::new(config(&dir, true));
    w.run_until(3.0, |_| false);
    w.robot.faulted = 0b111;
    assert!(w.run_until(1.0, |s| s.status().faulty_limbs == vec![1, 2, 3]));
    let mut seen = Vec::new();
    for faulted in [0b110, 0b100, 0] {
        w.robot.faulted = faulted;
        w.run_until(2.0, |_| false);
        seen.push(w.sup.status().last_error.clone());
    }
    assert!(
        seen[0]
            .as_deref()
            .is_some_and(|e| e.contains("standing still")),
        "{seen:?}"
    );
    let st = w.sup.status();
    assert_eq!(st.mode, Mode::Walking, "{st:?}");
    assert_eq!(st.last_error, None, "{seen:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn when_standing_still_is_the_plan_the_robot_stands() {
    // The operator fails limbs 1 and 2: with limb 3 alone the best +x gait is standing still.
    // The daemon says stopped, and the loop stands relaxed instead of walking its last gait on.
    let dir = temp_dir("standstill");
    let mut w = World::new(config(&dir, true));
    w.run_until(3.0, |_| false);
    assert_eq!(w.sup.mode(), Mode::Walking);
    w.sup.set_fault(1, &mut w.offer);
    w.sup.set_fault(2, &mut w.offer);
    w.run_until(2.0, |_| false);
    let st = w.sup.status();
    assert_eq!(st.mode, Mode::Stopped, "{st:?}");
    assert!(
        st.last_error
            .as_deref()
            .is_some_and(|e| e.contains("standing still")),
        "{st:?}"
    );
    assert!(
        !w.ex.is_faulted(),
        "the operator's fault leaves the loop running"
    );
    let t0 = w.ex.stats.transitions;
    w.run_until(3.0, |_| false);
    assert_eq!(w.ex.stats.transitions, t0, "stopped, yet walking");
    // Limb 1 back: a gait again.
    w.sup.clear_fault(1, &mut w.offer);
    assert!(
        w.run_until(2.0, |s| s.mode() == Mode::Walking),
        "{:?}",
        w.sup.status()
    );
    let t1 = w.ex.stats.transitions;
    w.run_until(3.0, |_| false);
    assert!(w.ex.stats.transitions > t1, "walking again");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_task_that_cannot_be_planned_leaves_the_robot_walking_its_gait() {
    // x of at least 1000 a period: no gait of 15 transitions gets there.
    let dir = temp_dir("badtask");
    let mut w = World::new(config(&dir, true));
    w.run_until(3.0, |_| false);
    assert_eq!(w.sup.mode(), Mode::Walking);
    let before = w.sup.task().clone();
    let mut task = before.clone();
    task.objective = planner::Objective::PlusY;
    task.eps_x = Some(planner::Bound {
        lo: 1000.0,
        hi: 2000.0,
    });
    let superseded = w.offer.superseded();
    assert!(w.sup.set_task(task, &mut w.offer).is_err());
    assert_eq!(w.sup.task(), &before);
    assert_eq!(w.sup.mode(), Mode::Walking, "{:?}", w.sup.status());
    // No stop program was offered on the way (it would have been replaced by the old task's
    // gait before the loop took it here; on the robot the loop could take it in between).
    assert_eq!(w.offer.superseded(), superseded);
    let t0 = w.ex.stats.transitions;
    w.run_until(3.0, |_| false);
    assert!(w.ex.stats.transitions > t0 + 3, "walking on");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_flapping_limb_is_held_out_of_the_gait_longer_each_time() {
    use softgait::supervisor::{FLAP_HOLD_MAX_NS, FLAP_HOLD_NS, flap_hold_ns};
    assert_eq!((flap_hold_ns(1), flap_hold_ns(2)), (0, FLAP_HOLD_NS));
    assert_eq!(flap_hold_ns(3), 2 * FLAP_HOLD_NS);
    assert_eq!(flap_hold_ns(40), FLAP_HOLD_MAX_NS);

    let dir = temp_dir("flap");
    let mut w = World::new(config(&dir, true));
    w.run_until(3.0, |_| false);
    let trip = |w: &mut World| {
        w.robot.faulted = 0b001;
        assert!(w.run_until(1.0, |s| s.status().faulty_limbs == vec![3]));
        w.run_until(1.0, |_| false);
        w.robot.faulted = 0;
    };
    // The first fault: back as soon as the board says so.
    trip(&mut w);
    assert!(w.run_until(0.5, |s| s.status().faulty_limbs.is_empty()));
    // Again within a minute: held out for FLAP_HOLD_NS (5 s), then back.
    w.run_until(2.0, |_| false);
    trip(&mut w);
    assert!(
        !w.run_until(4.5, |s| s.status().faulty_limbs.is_empty()),
        "a limb that faulted twice in a row came back at once"
    );
    assert!(w.sup.status().plan.as_ref().unwrap().stuck_limbs == vec![3]);
    assert!(
        w.run_until(1.0, |s| s.status().faulty_limbs.is_empty()
            && s.status()
                .plan
                .as_ref()
                .is_some_and(|p| p.stuck_limbs.is_empty())),
        "not back after its hold-off: {:?}",
        w.sup.status()
    );
    // A third time: 10 s.
    trip(&mut w);
    assert!(!w.run_until(9.5, |s| s.status().faulty_limbs.is_empty()));
    assert!(w.run_until(1.0, |s| s.status().faulty_limbs.is_empty()));
    // The operator's `fault clear` ends a hold-off at once.
    trip(&mut w);
    w.run_until(0.5, |_| false);
    assert_eq!(w.sup.status().faulty_limbs, vec![3], "held off (20 s)");
    w.sup.clear_fault(3, &mut w.offer);
    assert!(w.sup.status().faulty_limbs.is_empty());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_camera_gap_at_the_end_of_the_first_lap_costs_only_the_missing_arcs() {
    // Issue 13 item 2: the poses of the last two arcs of the first lap are lost (a camera gap
    // over transitions 55 and 56 of 56). Exploring used to walk a whole second lap to pick them
    // up (113 transitions); now a walk over the missing arcs only.
    let dir = temp_dir("gap");
    let mut w = World::new(config(&dir, false));
    assert_eq!(w.sup.mode(), Mode::Exploring);
    // Exploring begins with the camera's first frame.
    assert!(w.run_until(1.0, |s| s.status().plan.is_some()));
    let lap = w.sup.status().plan.as_ref().unwrap().walk.len() - 1;
    assert_eq!(lap, 56);
    let gap = (lap as u64 - 2)..(lap as u64);
    let mut done_at = None;
    for i in 0..300_000u64 {
        w.now += MS;
        let pose = if gap.contains(&w.ex.stats.transitions) {
            None
        } else {
            w.robot.camera
        };
        tick(
            &mut w.ex,
            &mut w.robot,
            w.now,
            pose.as_ref(),
            &mut w.take,
            &mut w.tx,
        );
        if i % 10 == 0 {
            w.poll(pose);
            if w.sup.mode() == Mode::Walking {
                done_at = Some(w.ex.stats.transitions);
                break;
            }
        }
    }
    let st = w.sup.status();
    let transitions = done_at.unwrap_or_else(|| panic!("exploration did not finish: {st:?}"));
    eprintln!(
        "camera gap over the last two arcs of the first lap: exploring took {transitions} transitions"
    );
    assert!(st.without_pose >= 2, "{st:?}");
    assert_eq!(st.coverage, (56, 56));
    // The lap (its first arc has its poses: exploring waited for the first frame), the
    // transition already under way when the lap ended (its start pose lost in the gap), and a
    // covering walk of the two missing arcs plus a connecting arc: 56 + 1 + 3 = 60 here.
    assert!(transitions <= lap as u64 + 6, "{transitions} transitions");
    std::fs::remove_dir_all(&dir).ok();
}

/// One event as a subscriber sees it: its thread, level and fields as text.
type Logged = (
    std::thread::ThreadId,
    tracing::Level,
    std::collections::BTreeMap<String, String>,
);

/// Collects every event (the journald layer gets the same level and fields). Installed as the
/// global subscriber, not a thread's (`with_default`): with the other tests of this binary
/// running beside it, a thread-scoped one missed events (tracing caches each call site's
/// interest process-wide); each test reads its own thread's events.
struct Capture(std::sync::Arc<std::sync::Mutex<Vec<Logged>>>);

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for Capture {
    fn on_event(&self, e: &tracing::Event<'_>, _: tracing_subscriber::layer::Context<'_, S>) {
        struct Fields(std::collections::BTreeMap<String, String>);
        impl tracing::field::Visit for Fields {
            fn record_str(&mut self, f: &tracing::field::Field, v: &str) {
                self.0.insert(f.name().into(), v.into());
            }
            fn record_debug(&mut self, f: &tracing::field::Field, v: &dyn std::fmt::Debug) {
                self.0.insert(f.name().into(), format!("{v:?}"));
            }
        }
        let mut fields = Fields(Default::default());
        e.record(&mut fields);
        if let Ok(mut all) = self.0.lock() {
            all.push((std::thread::current().id(), *e.metadata().level(), fields.0));
        }
    }
}

/// What `journalctl -p warning LIMB=3` and `journalctl MODE=walking` find: the supervisor's
/// fault line is a warning with the limb and the cause as fields, its re-plan an info line with
/// the mode and the gait, and exploring and stopping say their mode too. (The journald layer
/// turns each field into an upper-cased journal field and each level into its priority:
/// softgait::service::log.)
#[test]
fn a_fault_is_logged_as_a_warning_with_limb_and_cause_and_the_replan_with_mode_and_gait() {
    use tracing_subscriber::layer::SubscriberExt;
    let all = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    tracing::subscriber::set_global_default(
        tracing_subscriber::registry().with(Capture(all.clone())),
    )
    .expect("the only test here that installs a subscriber");
    let dir = temp_dir("logfields");
    let mut w = World::new(config(&dir, false));
    // Explores from scratch, plans, then limb 3's board reports an open coil.
    assert!(w.run_until(600.0, |s| s.mode() == Mode::Walking));
    w.robot.faulted = 0b001;
    assert!(w.run_until(2.0, |s| s.status().faulty_limbs == vec![3]));
    let gait = w.sup.status().plan.clone().unwrap();
    let me = std::thread::current().id();
    let logged: Vec<(tracing::Level, std::collections::BTreeMap<String, String>)> = all
        .lock()
        .unwrap()
        .iter()
        .filter(|(t, ..)| *t == me)
        .map(|(_, level, fields)| (*level, fields.clone()))
        .collect();
    let message = |i: usize| logged[i].1.get("message").cloned().unwrap_or_default();
    let find = |text: &str, from: usize| {
        (from..logged.len())
            .find(|&i| message(i) == text)
            .unwrap_or_else(|| panic!("no {text:?} after line {from}: {logged:?}"))
    };
    let explore = find("exploring", 0);
    assert_eq!(logged[explore].0, tracing::Level::INFO);
    assert_eq!(logged[explore].1["mode"], "exploring");
    assert!(
        logged[explore].1["gait"].starts_with("#1 "),
        "{:?}",
        logged[explore]
    );
    let first = find("re-planned", explore);
    assert_eq!(logged[first].1["mode"], "walking");
    let fault = find("limb fault: re-planning without those limbs", first);
    let (level, f) = &logged[fault];
    assert_eq!(*level, tracing::Level::WARN);
    assert_eq!(f["limb"], "3");
    assert_eq!(f["cause"], "hardware: open circuit");
    assert!(f["fault"].contains("limb 3 (right): open circuit"), "{f:?}");
    let replan = find("re-planned", fault);
    let (level, f) = &logged[replan];
    assert_eq!(*level, tracing::Level::INFO);
    assert_eq!(f["mode"], "walking");
    assert_eq!(f["why"], "limb fault");
    // The gait of the line is the one planned without limb 3.
    assert_eq!(
        f["gait"],
        format!("#{} {}", gait.generation, gait.walk.join(" "))
    );
    assert_eq!(gait.stuck_limbs, vec![3]);
    std::fs::remove_dir_all(&dir).ok();
}
