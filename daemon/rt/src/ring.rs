//! A wait-free single-producer single-consumer ring of `Copy` items with a fixed capacity.
//!
//! The real-time loop pushes observations and events; the supervisor pops them. Neither side
//! ever waits for the other or allocates after construction: a full ring refuses the item and
//! counts it as dropped (the loop must never block on a slow supervisor).

use crate::sync::{Arc, AtomicU64, AtomicUsize, Ordering, UnsafeCell, own_load};
use std::mem::MaybeUninit;

struct Shared<T, const N: usize> {
    /// N slots, on the heap (built in place: a large ring would not fit on a stack).
    buf: Box<[UnsafeCell<MaybeUninit<T>>]>,
    /// Next slot the consumer reads (only the consumer stores it).
    head: AtomicUsize,
    /// Next slot the producer writes (only the producer stores it).
    tail: AtomicUsize,
    dropped: AtomicU64,
}

// SAFETY: a slot is written only by the producer while it is outside [head, tail), and read only
// by the consumer while inside; the Release/Acquire pairs on head and tail order those accesses.
unsafe impl<T: Copy + Send, const N: usize> Sync for Shared<T, N> {}

/// The producing end (one thread).
pub struct Producer<T: Copy, const N: usize> {
    shared: Arc<Shared<T, N>>,
}

/// The consuming end (one thread).
pub struct Consumer<T: Copy, const N: usize> {
    shared: Arc<Shared<T, N>>,
}

// SAFETY: each end is used by one thread at a time (they are not Clone, and &mut self methods).
unsafe impl<T: Copy + Send, const N: usize> Send for Producer<T, N> {}
unsafe impl<T: Copy + Send, const N: usize> Send for Consumer<T, N> {}

/// A ring holding up to N - 1 items (one slot tells full from empty). Allocates once, here.
pub fn ring<T: Copy + Send, const N: usize>() -> (Producer<T, N>, Consumer<T, N>) {
    const { assert!(N >= 2, "a ring needs at least two slots") };
    let shared = Arc::new(Shared {
        buf: (0..N)
            .map(|_| UnsafeCell::new(MaybeUninit::uninit()))
            .collect(),
        head: AtomicUsize::new(0),
        tail: AtomicUsize::new(0),
        dropped: AtomicU64::new(0),
    });
    (
        Producer {
            shared: Arc::clone(&shared),
        },
        Consumer { shared },
    )
}

impl<T: Copy, const N: usize> Producer<T, N> {
    /// Appends `item`; when the ring is full, drops it, counts it and returns false.
    #[inline]
    pub fn push(&mut self, item: T) -> bool {
        let s = &*self.shared;
        let tail = own_load(&s.tail);
        let next = (tail + 1) % N;
        if next == s.head.load(Ordering::Acquire) {
            s.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        // SAFETY: slot `tail` is not readable by the consumer until tail is published below.
        s.buf[tail].with_mut(|p| unsafe { (*p).write(item) });
        s.tail.store(next, Ordering::Release);
        true
    }

    /// Items refused because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }
}

impl<T: Copy, const N: usize> Consumer<T, N> {
    /// Takes the oldest item, if any.
    #[inline]
    pub fn pop(&mut self) -> Option<T> {
        let s = &*self.shared;
        let head = own_load(&s.head);
        if head == s.tail.load(Ordering::Acquire) {
            return None;
        }
        // SAFETY: slot `head` was initialised by the producer before it published tail past it.
        let item = s.buf[head].with(|p| unsafe { (*p).assume_init() });
        s.head.store((head + 1) % N, Ordering::Release);
        Some(item)
    }

    /// Items the producer had to drop because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }
}

#[cfg(all(test, not(feature = "loom")))]
mod tests {
    use super::*;

    #[test]
    fn fifo_order_capacity_and_drops() {
        let (mut p, mut c) = ring::<u32, 4>();
        assert!(p.push(1) && p.push(2) && p.push(3));
        assert!(!p.push(4), "capacity is N - 1");
        assert_eq!(p.dropped(), 1);
        assert_eq!(c.pop(), Some(1));
        assert!(p.push(5));
        assert_eq!(
            (c.pop(), c.pop(), c.pop(), c.pop()),
            (Some(2), Some(3), Some(5), None)
        );
    }

    #[test]
    fn two_threads_see_every_item_in_order() {
        let (mut p, mut c) = ring::<u64, 64>();
        const COUNT: u64 = 200_000;
        let t = std::thread::spawn(move || {
            let mut i = 0;
            while i < COUNT {
                if p.push(i) {
                    i += 1;
                } else {
                    std::hint::spin_loop();
                }
            }
        });
        let mut expect = 0;
        while expect < COUNT {
            if let Some(v) = c.pop() {
                assert_eq!(v, expect);
                expect += 1;
            }
        }
        t.join().unwrap();
    }
}

/// The ring under loom: every interleaving of a producer and a consumer (with loom's model of
/// the C++ memory orderings) delivers every item once, in order, and never reads a slot the
/// producer has not finished writing (loom's cell tracking fails the test on such a race).
#[cfg(all(test, feature = "loom"))]
mod loom_tests {
    use super::*;

    #[test]
    fn producer_and_consumer_in_every_interleaving() {
        loom::model(|| {
            // Three slots: capacity 2, so the three pushes wrap around and meet a full ring.
            let (mut p, mut c) = ring::<u32, 3>();
            let t = loom::thread::spawn(move || {
                let mut sent = 0;
                for i in 1..=3 {
                    if p.push(i) {
                        sent += 1;
                    }
                }
                (sent, p.dropped())
            });
            let mut got = Vec::new();
            for _ in 0..3 {
                if let Some(v) = c.pop() {
                    got.push(v);
                }
            }
            let (sent, dropped) = t.join().unwrap();
            while let Some(v) = c.pop() {
                got.push(v);
            }
            assert_eq!(got.len(), sent, "{got:?}");
            assert_eq!(sent as u64 + dropped, 3);
            assert!(got.windows(2).all(|w| w[0] < w[1]), "order: {got:?}");
        });
    }
}
