//! The atomics and the cell the ring and slot are built on: std's, or loom's with the `loom`
//! feature so that the model checker sees every access (tests `ring::loom_tests`,
//! `slot::loom_tests`).

#[cfg(feature = "loom")]
pub(crate) use loom::cell::UnsafeCell;
#[cfg(feature = "loom")]
pub(crate) use loom::sync::Arc;
#[cfg(feature = "loom")]
pub(crate) use loom::sync::atomic::{AtomicPtr, AtomicU64, AtomicUsize, Ordering, fence};

#[cfg(not(feature = "loom"))]
pub(crate) use std::sync::Arc;
#[cfg(not(feature = "loom"))]
pub(crate) use std::sync::atomic::{AtomicPtr, AtomicU64, AtomicUsize, Ordering, fence};

/// std's UnsafeCell with loom's access API (`with`, `with_mut`), so one code path serves both.
#[cfg(not(feature = "loom"))]
#[derive(Debug)]
pub(crate) struct UnsafeCell<T>(std::cell::UnsafeCell<T>);

#[cfg(not(feature = "loom"))]
impl<T> UnsafeCell<T> {
    pub(crate) const fn new(v: T) -> Self {
        UnsafeCell(std::cell::UnsafeCell::new(v))
    }

    #[inline]
    pub(crate) fn with<R>(&self, f: impl FnOnce(*const T) -> R) -> R {
        f(self.0.get())
    }

    #[inline]
    pub(crate) fn with_mut<R>(&self, f: impl FnOnce(*mut T) -> R) -> R {
        f(self.0.get())
    }
}

/// Loads an index that only the calling thread stores (the producer's tail, the consumer's
/// head): a relaxed load. Under loom it is `unsync_load`, loom's word for exactly this (a
/// relaxed load there also stopped its exploration of the ring after one interleaving).
#[inline]
pub(crate) fn own_load(a: &AtomicUsize) -> usize {
    #[cfg(feature = "loom")]
    // SAFETY: only this thread stores to `a`, so no store races with the read.
    return unsafe { a.unsync_load() };
    #[cfg(not(feature = "loom"))]
    return a.load(Ordering::Relaxed);
}
