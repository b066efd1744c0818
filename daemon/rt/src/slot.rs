//! A wait-free single-slot handoff of boxed values (new gaits) from the supervisor to the
//! real-time loop, and of the replaced values back, so that the loop never frees memory.
//!
//! Two atomic pointers. `pending` holds the newest offered value; the supervisor swaps a new one
//! in (freeing an older one the loop never took) and the loop swaps it out. `retired` holds the
//! value the loop stopped using; the loop only adopts a new value while `retired` is empty, so it
//! never has to free anything, and the supervisor empties `retired` on every call. Every
//! operation is one or two atomic swaps: no locks, no waiting, no allocation on the loop's side.

use crate::sync::{Arc, AtomicPtr, AtomicU64, Ordering};
use std::ptr;

struct Shared<T> {
    pending: AtomicPtr<T>,
    retired: AtomicPtr<T>,
    /// Values offered but replaced by a newer one before the loop took them.
    superseded: AtomicU64,
}

impl<T> Drop for Shared<T> {
    fn drop(&mut self) {
        // A swap rather than get_mut, which loom's atomics lack; both ends are gone anyway.
        for a in [&self.pending, &self.retired] {
            let p = a.swap(ptr::null_mut(), Ordering::Acquire);
            if !p.is_null() {
                // SAFETY: non-null pointers in the slot always come from Box::into_raw and are
                // owned by the slot; both ends are gone, so nobody else can reach them.
                drop(unsafe { Box::from_raw(p) });
            }
        }
    }
}

// SAFETY: the slot moves owned Boxes between threads; T must be Send.
unsafe impl<T: Send> Send for Shared<T> {}
unsafe impl<T: Send> Sync for Shared<T> {}

/// The supervisor's end: offers values and frees retired ones.
pub struct Offer<T> {
    shared: Arc<Shared<T>>,
}

/// The real-time loop's end: takes values and retires replaced ones, never freeing.
pub struct Take<T> {
    shared: Arc<Shared<T>>,
}

/// A new handoff slot (allocates here, once).
pub fn slot<T: Send>() -> (Offer<T>, Take<T>) {
    let shared = Arc::new(Shared {
        pending: AtomicPtr::new(ptr::null_mut()),
        retired: AtomicPtr::new(ptr::null_mut()),
        superseded: AtomicU64::new(0),
    });
    (
        Offer {
            shared: Arc::clone(&shared),
        },
        Take { shared },
    )
}

impl<T> Offer<T> {
    /// Makes `value` the one the loop will take next. Frees what the loop retired and an older
    /// offer the loop never took (counted as superseded).
    pub fn offer(&mut self, value: Box<T>) {
        self.collect();
        let old = self
            .shared
            .pending
            .swap(Box::into_raw(value), Ordering::AcqRel);
        if !old.is_null() {
            self.shared.superseded.fetch_add(1, Ordering::Relaxed);
            // SAFETY: the loop did not take `old` (it was still in `pending`), so we own it.
            drop(unsafe { Box::from_raw(old) });
        }
    }

    /// Frees the value the loop retired, if any; true if there was one. Call it regularly so
    /// the loop can adopt the next offer.
    pub fn collect(&mut self) -> bool {
        let r = self.shared.retired.swap(ptr::null_mut(), Ordering::AcqRel);
        if r.is_null() {
            return false;
        }
        // SAFETY: the loop gave up ownership when it stored the pointer in `retired`.
        drop(unsafe { Box::from_raw(r) });
        true
    }

    /// Whether an offered value is still waiting for the loop.
    pub fn is_pending(&self) -> bool {
        !self.shared.pending.load(Ordering::Acquire).is_null()
    }

    pub fn superseded(&self) -> u64 {
        self.shared.superseded.load(Ordering::Relaxed)
    }
}

impl<T> Take<T> {
    /// Takes the offered value if there is one and the retired slot is free (so that the value
    /// it replaces can be retired without freeing). Wait-free, no allocation.
    #[inline]
    pub fn take(&mut self) -> Option<Box<T>> {
        let s = &*self.shared;
        if !s.retired.load(Ordering::Acquire).is_null() {
            return None;
        }
        let p = s.pending.swap(ptr::null_mut(), Ordering::AcqRel);
        if p.is_null() {
            None
        } else {
            // SAFETY: `pending` only holds pointers from Box::into_raw; the swap made us owner.
            Some(unsafe { Box::from_raw(p) })
        }
    }

    /// Whether a value is offered and could be taken now.
    #[inline]
    pub fn ready(&self) -> bool {
        let s = &*self.shared;
        s.retired.load(Ordering::Acquire).is_null() && !s.pending.load(Ordering::Acquire).is_null()
    }

    /// Hands a value the loop no longer uses back to the supervisor for freeing. Only call it
    /// right after a successful [`Take::take`] (which guaranteed the retired slot empty); if the
    /// slot is somehow occupied the value is given back as Err so the caller can keep it.
    #[inline]
    pub fn retire(&mut self, value: Box<T>) -> Result<(), Box<T>> {
        let raw = Box::into_raw(value);
        match self.shared.retired.compare_exchange(
            ptr::null_mut(),
            raw,
            Ordering::AcqRel,
            Ordering::Acquire,
        ) {
            Ok(_) => Ok(()),
            // SAFETY: the exchange failed, so `raw` was not published; we still own it.
            Err(_) => Err(unsafe { Box::from_raw(raw) }),
        }
    }
}

#[cfg(all(test, not(feature = "loom")))]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicUsize;

    /// Counts drops, to see who frees what.
    struct Tracked(u32, Arc<AtomicUsize>);
    impl Drop for Tracked {
        fn drop(&mut self) {
            self.1.fetch_add(1, Ordering::SeqCst);
        }
    }

    #[test]
    fn loop_takes_newest_and_never_frees() {
        let drops = Arc::new(AtomicUsize::new(0));
        let (mut offer, mut take) = slot::<Tracked>();
        assert!(take.take().is_none());
        offer.offer(Box::new(Tracked(1, drops.clone())));
        offer.offer(Box::new(Tracked(2, drops.clone())));
        assert_eq!(offer.superseded(), 1);
        assert_eq!(
            drops.load(Ordering::SeqCst),
            1,
            "the untaken offer 1 was freed"
        );
        let mut current = take.take().unwrap();
        assert_eq!(current.0, 2);
        assert!(!offer.is_pending());

        offer.offer(Box::new(Tracked(3, drops.clone())));
        let next = take.take().unwrap();
        let old = std::mem::replace(&mut current, next);
        assert!(take.retire(old).is_ok());
        assert_eq!(drops.load(Ordering::SeqCst), 1, "retiring frees nothing");

        // While the retired slot is full the loop refuses the next offer...
        offer.shared.pending.store(
            Box::into_raw(Box::new(Tracked(4, drops.clone()))),
            Ordering::SeqCst,
        );
        assert!(!take.ready());
        assert!(take.take().is_none());
        // ...until the supervisor collects.
        assert!(offer.collect());
        assert_eq!(drops.load(Ordering::SeqCst), 2);
        assert_eq!(take.take().unwrap().0, 4);
        drop(current);
    }

    #[test]
    fn dropping_both_ends_frees_what_is_left() {
        let drops = Arc::new(AtomicUsize::new(0));
        let (mut offer, mut take) = slot::<Tracked>();
        offer.offer(Box::new(Tracked(1, drops.clone())));
        let a = take.take().unwrap();
        take.retire(a).ok();
        offer.shared.pending.store(
            Box::into_raw(Box::new(Tracked(2, drops.clone()))),
            Ordering::SeqCst,
        );
        drop(offer);
        drop(take);
        assert_eq!(drops.load(Ordering::SeqCst), 2);
    }
}

/// The slot under loom: the supervisor offers two values (the second may supersede the first)
/// while the loop takes, retires and takes again; in every interleaving the loop sees only
/// fully written values, each value is freed exactly once, and never by the loop.
#[cfg(all(test, feature = "loom"))]
mod loom_tests {
    use super::*;
    use loom::cell::UnsafeCell;

    /// A value whose contents loom tracks: reading it without a happens-before edge from its
    /// writer fails the model.
    struct Gait(UnsafeCell<u32>);

    fn gait(v: u32) -> Box<Gait> {
        let g = Box::new(Gait(UnsafeCell::new(0)));
        g.0.with_mut(|p| unsafe { *p = v });
        g
    }

    #[test]
    fn offer_take_retire_collect_in_every_interleaving() {
        loom::model(|| {
            let (mut offer, mut take) = slot::<Gait>();
            let t = loom::thread::spawn(move || {
                let mut seen = Vec::new();
                let mut current: Option<Box<Gait>> = None;
                for _ in 0..2 {
                    if let Some(new) = take.take() {
                        seen.push(new.0.with(|p| unsafe { *p }));
                        if let Some(old) = current.replace(new) {
                            // take() succeeded, so the retired slot was free.
                            assert!(take.retire(old).is_ok());
                        }
                    }
                }
                // Hand the last one back too, as the loop does when it stops using it.
                if let Some(old) = current {
                    let _ = take.retire(old);
                }
                seen
            });
            offer.offer(gait(1));
            offer.offer(gait(2));
            offer.collect();
            let seen = t.join().unwrap();
            assert!(seen.iter().all(|v| *v == 1 || *v == 2), "{seen:?}");
            assert!(seen.windows(2).all(|w| w[0] < w[1]), "{seen:?}");
            assert!(seen.len() as u64 + offer.superseded() <= 2);
            offer.collect();
        });
    }
}
