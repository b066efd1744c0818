//! PoseSubscriber::drain allocates nothing per sample (the real-time loop calls it every tick),
//! counted by a global allocator over real iceoryx2 shared memory. The one exception is the first
//! drain after a new publisher appears: iceoryx2 then maps the publisher's data segment.

use softgait::pose::{
    PosePublisher, PoseServiceConfig, PoseSubscriber, PoseValidation, flags, monotonic_now_ns,
};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;

static ALLOCS: AtomicU64 = AtomicU64::new(0);
thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
}

// SAFETY: forwards to System; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if ARMED.try_with(Cell::get).unwrap_or(false) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if ARMED.try_with(Cell::get).unwrap_or(false) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
        ARMED.with(|a| a.set(true));
        let summary = subscriber
            .drain(monotonic_now_ns(), |verdict| match verdict {
                Ok(_) => accepted += 1,
                Err(_) => rejected += 1,
            })
            .unwrap();
        ARMED.with(|a| a.set(false));
        if round == 0 {
            // The first drain after a publisher appears maps its data segment (a one-time
            // connection setup, measured at 37 allocations); steady state is what must be free.
            warmup = ALLOCS.swap(0, Ordering::Relaxed);
        }
        drained += u64::from(summary.received);
    }
    assert_eq!(drained, 50 * 16);
    assert_eq!((accepted, rejected), (50 * 15, 50));
    let allocs = ALLOCS.load(Ordering::Relaxed);
    println!("connection setup: {warmup} allocations; then {allocs} in 49 drains of 16 poses");
    assert_eq!(allocs, 0, "drain allocated {allocs} times in steady state");
}
