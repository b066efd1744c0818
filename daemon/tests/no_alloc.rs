//! Proves the real-time loop's step allocates and frees nothing: a counting global allocator
//! counts every allocation, reallocation and free made on the loop thread while it runs many
//! ticks of the executor against simulated limbs, with gait swaps handed in through the slot by
//! another thread (which builds and frees the gaits) and events drained through the ring.

use softgait_rt::events::LoopEvent;
use softgait_rt::executor::{ExecParams, Executor, tick};
use softgait_rt::program::{GaitKind, GaitProgram};
use softgait_rt::ring::ring;
use softgait_rt::sim::SimRobot;
use softgait_rt::slot::slot;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

#[global_allocator]
static GLOBAL: alloc_count::Counting = alloc_count::Counting;

const MS: u64 = 1_000_000;

fn program(generation: u64, walk: &[&str]) -> Box<GaitProgram> {
    let model = planner::model::Model::sma(3).unwrap();
    let graph = planner::graph::Graph::complete(model);
    let states = walk.iter().map(|s| model.parse_state(s).unwrap()).collect();
    let gait = planner::gait::Gait::from_walk(states, &graph).unwrap();
    Box::new(GaitProgram::new(generation, GaitKind::Task, &gait, &graph, 0, [0.0; 3]).unwrap())
}

#[test]
fn loop_step_allocates_nothing_over_many_ticks_and_gait_swaps() {
    let (mut offer, mut take) = slot::<GaitProgram>();
    let (mut tx, mut rx) = ring::<LoopEvent, 1024>();
    let params = ExecParams {
        limbs: 3,
        activate_duty: 100,
        hold_duty: 30,
        timeout_ns: 8_000 * MS,
        settle_ns: 100 * MS,
        stale_ns: 200 * MS,
        max_heat_ns: 3_000 * MS,
    };
    let tick_no = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    const TICKS: u64 = 300_000; // 300 s of robot time at 1 kHz

    offer.offer(program(1, &["000", "011", "111", "000"]));
    let rt = {
        let tick_no = Arc::clone(&tick_no);
        let done = Arc::clone(&done);
        std::thread::spawn(move || {
            // Everything the loop uses is built before counting starts.
            let mut ex = Executor::new(params);
            let mut robot = SimRobot::new(3, vec![[0.5, 0.0, 1.0]; 64]);
            // The loop's statistics too: run_loop publishes them (and records the live
            // latency histogram) every tick.
            let loop_stats = softgait_rt::run::LoopStats::default();
            let mut ticker = softgait_rt::run::Ticker::new(MS, 0);
            alloc_count::arm();
            for i in 1..=TICKS {
                let now = i * MS;
                let pose = robot.camera;
                tick(&mut ex, &mut robot, now, pose.as_ref(), &mut take, &mut tx);
                let deadline = ticker.schedule(now);
                ticker.complete(deadline, now + i % 50 * 1000);
                loop_stats.publish(&ticker, i % 50 * 1000);
                tick_no.store(i, Ordering::Release);
                if i % 1000 == 0 {
                    // Let the supervisor thread run on a busy machine.
                    std::thread::yield_now();
                }
            }
            alloc_count::disarm();
            done.store(true, Ordering::Release);
            assert_eq!(loop_stats.latency.snapshot().count(), TICKS);
            (ex.stats, robot.writes)
        })
    };

    // The supervisor side: a new gait every 50 s of robot time, and drain the events.
    let walks: [&[&str]; 5] = [
        &["001", "011", "101", "001"],
        &["110", "100", "110"],
        &["000", "111", "000"],
        &["010", "101", "010"],
        &["000", "011", "111", "000"],
    ];
    let mut next = 0;
    let mut adopted = Vec::new();
    let mut transitions = 0u64;
    while !done.load(Ordering::Acquire) {
        let t = tick_no.load(Ordering::Acquire);
        if next < walks.len() && t >= (next as u64 + 1) * 50_000 {
            offer.offer(program(next as u64 + 2, walks[next]));
            next += 1;
        }
        while let Some(e) = rx.pop() {
            match e {
                LoopEvent::Adopted { generation, .. } => adopted.push(generation),
                LoopEvent::Transition(_) => transitions += 1,
                _ => {}
            }
        }
        offer.collect();
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    let (stats, writes) = rt.join().unwrap();
    while let Some(e) = rx.pop() {
        match e {
            LoopEvent::Adopted { generation, .. } => adopted.push(generation),
            LoopEvent::Transition(_) => transitions += 1,
            _ => {}
        }
    }

    assert_eq!(
        (alloc_count::allocations(), alloc_count::frees()),
        (0, 0),
        "allocations and frees on the loop thread"
    );
    // The run did what it claims: many transitions, every gait swapped in, no fault.
    assert_eq!(adopted, vec![1, 2, 3, 4, 5, 6]);
    assert_eq!(stats.adopted, 6);
    assert_eq!(stats.faults, 0);
    assert!(transitions > 60, "{transitions} transitions");
    assert_eq!(stats.transitions, transitions);
    assert!(writes > 100);
    assert_eq!(rx.dropped(), 0);
}
