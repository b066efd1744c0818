//! PoseSubscriber::drain allocates nothing per sample (the real-time loop calls it every tick),
//! counted by a global allocator over real iceoryx2 shared memory. The one exception is the first
//! drain after a new publisher appears: iceoryx2 then maps the publisher's data segment.

use softgait::pose::{
    PosePublisher, PoseServiceConfig, PoseSubscriber, PoseValidation, flags, monotonic_now_ns,
};

#[global_allocator]
static GLOBAL: alloc_count::Counting = alloc_count::Counting;

#[test]
fn draining_poses_allocates_nothing() {
    let config = PoseServiceConfig {
        service: format!("softgait/test/alloc/{}", std::process::id()),
        iceoryx2_config: None,
        node_name: "pose-alloc-test".to_string(),
    };
    let mut subscriber = PoseSubscriber::new(&config, PoseValidation::default()).unwrap();
    let mut publisher = PosePublisher::new(&config).unwrap();
    let (mut drained, mut accepted, mut rejected, mut warmup) = (0u64, 0u64, 0u64, 0u64);
    for round in 0..50u64 {
        let t = monotonic_now_ns();
        for i in 0..16u64 {
            let x = if i == 7 {
                f64::NAN
            } else {
                (round * 16 + i) as f64 * 1e-3
            };
            publisher
                .publish(t + i, x, 0.0, 0.1, 1.0, flags::VALID, 0)
                .unwrap();
        }
        alloc_count::arm();
        let summary = subscriber
            .drain(monotonic_now_ns(), |verdict| match verdict {
                Ok(_) => accepted += 1,
                Err(_) => rejected += 1,
            })
            .unwrap();
        alloc_count::disarm();
        if round == 0 {
            // The first drain after a publisher appears maps its data segment (a one-time
            // connection setup, measured at 37 allocations); steady state is what must be free.
            warmup = alloc_count::reset();
        }
        drained += u64::from(summary.received);
    }
    assert_eq!(drained, 50 * 16);
    assert_eq!((accepted, rejected), (50 * 15, 50));
    let allocs = alloc_count::allocations();
    println!("connection setup: {warmup} allocations; then {allocs} in 49 drains of 16 poses");
    assert_eq!(allocs, 0, "drain allocated {allocs} times in steady state");
}
