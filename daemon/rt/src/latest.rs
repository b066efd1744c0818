//! [`PoseCell`]: the latest pose the loop accepted, for the supervisor to read (a navigator
//! must know where the robot stands while no transition runs, and so no observation comes).
//!
//! A seqlock of atomics: the loop's store is wait-free (four relaxed stores between two
//! sequence stores); a reader retries a few times while a store is under way and then gives up
//! rather than spin, so neither side can block the other. Checked under loom
//! (`latest::loom_tests`).

use crate::hardware::Pose;
use crate::sync::{AtomicU64, Ordering, fence};

/// The part of a pose a navigator needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSample {
    pub capture_ns: u64,
    pub x: f64,
    pub y: f64,
    /// Radians.
    pub theta: f64,
}

/// The latest pose: written by one thread (the loop), read by any.
#[derive(Debug)]
pub struct PoseCell {
    /// Even: stable; odd: a store is under way. 0: never written.
    seq: AtomicU64,
    capture_ns: AtomicU64,
    x: AtomicU64,
    y: AtomicU64,
    theta: AtomicU64,
}

impl Default for PoseCell {
    fn default() -> Self {
        PoseCell::new()
    }
}

impl PoseCell {
    pub fn new() -> PoseCell {
        PoseCell {
            seq: AtomicU64::new(0),
            capture_ns: AtomicU64::new(0),
            x: AtomicU64::new(0),
            y: AtomicU64::new(0),
            theta: AtomicU64::new(0),
        }
    }

    /// Stores `p`. Only one thread may call this (the loop's).
    #[inline]
    pub fn store(&self, p: &Pose) {
        let s = self.seq.load(Ordering::Relaxed);
        self.seq.store(s.wrapping_add(1), Ordering::Relaxed);
        // The odd sequence is visible before any field changes.
        fence(Ordering::Release);
        self.capture_ns.store(p.capture_ns, Ordering::Relaxed);
        self.x.store(p.x.to_bits(), Ordering::Relaxed);
        self.y.store(p.y.to_bits(), Ordering::Relaxed);
        self.theta.store(p.theta.to_bits(), Ordering::Relaxed);
        self.seq.store(s.wrapping_add(2), Ordering::Release);
    }

    /// The latest pose stored, or None if none was, or if stores kept overlapping the read.
    pub fn load(&self) -> Option<PoseSample> {
        for _ in 0..4 {
            let s1 = self.seq.load(Ordering::Acquire);
            if s1 == 0 {
                return None;
            }
            if s1 % 2 == 1 {
                continue;
            }
            let sample = PoseSample {
                capture_ns: self.capture_ns.load(Ordering::Relaxed),
                x: f64::from_bits(self.x.load(Ordering::Relaxed)),
                y: f64::from_bits(self.y.load(Ordering::Relaxed)),
                theta: f64::from_bits(self.theta.load(Ordering::Relaxed)),
            };
            // The fields are read before the sequence is checked again.
            fence(Ordering::Acquire);
            if self.seq.load(Ordering::Relaxed) == s1 {
                return Some(sample);
            }
        }
        None
    }
}

#[cfg(all(test, not(feature = "loom")))]
mod tests {
    use super::*;

    fn pose(k: f64) -> Pose {
        Pose {
            capture_ns: k as u64,
            x: k,
            y: -k,
            theta: 0.5 * k,
            ..Pose::default()
        }
    }

    #[test]
    fn empty_until_stored_then_the_latest() {
        let c = PoseCell::default();
        assert_eq!(c.load(), None);
        c.store(&pose(1.0));
        c.store(&pose(2.0));
        let p = c.load().unwrap();
        assert_eq!((p.capture_ns, p.x, p.y, p.theta), (2, 2.0, -2.0, 1.0));
    }
}

#[cfg(all(test, feature = "loom"))]
mod loom_tests {
    use super::*;
    use crate::sync::Arc;

    /// A reader never sees a torn pose: fields of two different stores. Every interleaving
    /// with at most two preemptions: the unbounded search took 492 s, this one 5 s, and it
    /// fails in 0.1 s with the reader's re-check or either fence taken out.
    #[test]
    fn a_read_is_one_store_or_nothing_in_every_interleaving() {
        let mut model = loom::model::Builder::new();
        model.preemption_bound = Some(2);
        model.check(|| {
            let c = Arc::new(PoseCell::new());
            let r = c.clone();
            let reader = loom::thread::spawn(move || {
                let got = r.load();
                if let Some(p) = got {
                    assert_eq!(p.x, p.capture_ns as f64, "torn: {p:?}");
                    assert_eq!(p.y, p.x, "torn: {p:?}");
                    assert_eq!(p.theta, p.x, "torn: {p:?}");
                }
            });
            for k in 1..=2u64 {
                let v = k as f64;
                c.store(&Pose {
                    capture_ns: k,
                    x: v,
                    y: v,
                    theta: v,
                    ..Pose::default()
                });
            }
            reader.join().unwrap();
            assert_eq!(c.load().map(|p| p.capture_ns), Some(2));
        });
    }
}
