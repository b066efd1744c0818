//! A counting global allocator for the tests that prove a real-time path allocates nothing.
//!
//! Only threads that [`arm`] themselves are counted, so the test harness, other tests' threads
//! and the thread that builds and frees gaits off the loop do not count. Install it in a test
//! binary with:
//!
//! ```text
//! #[global_allocator]
//! static GLOBAL: alloc_count::Counting = alloc_count::Counting;
//! ```

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

/// Forwards to the system allocator and counts what armed threads do.
pub struct Counting;

static ALLOCS: AtomicU64 = AtomicU64::new(0);
static FREES: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
}

fn armed() -> bool {
    // try_with: the allocator also runs while thread-locals are torn down.
    ARMED.try_with(Cell::get).unwrap_or(false)
}

// SAFETY: every call forwards to System unchanged; the counters are plain atomics and the
// thread-local is a const-initialised Cell, neither of which allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if armed() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if armed() {
            FREES.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if armed() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Counts this thread's allocations from now on.
pub fn arm() {
    ARMED.with(|a| a.set(true));
}

/// Stops counting this thread.
pub fn disarm() {
    ARMED.with(|a| a.set(false));
}

/// Allocations and reallocations counted so far (all armed threads).
pub fn allocations() -> u64 {
    ALLOCS.load(Ordering::Relaxed)
}

/// Frees counted so far (all armed threads).
pub fn frees() -> u64 {
    FREES.load(Ordering::Relaxed)
}

/// Sets both counters back to zero; returns the allocations counted until now.
pub fn reset() -> u64 {
    FREES.store(0, Ordering::Relaxed);
    ALLOCS.swap(0, Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[global_allocator]
    static GLOBAL: Counting = Counting;

    #[test]
    fn counts_only_armed_threads() {
        reset();
        let unarmed = std::thread::spawn(|| vec![1u8; 64].len()).join().unwrap();
        assert_eq!(unarmed, 64);
        let counted = std::thread::spawn(|| {
            arm();
            let v = std::hint::black_box(vec![1u8; 64]);
            drop(v);
            disarm();
            (allocations(), frees())
        })
        .join()
        .unwrap();
        assert!(counted.0 >= 1 && counted.1 >= 1, "{counted:?}");
    }
}
