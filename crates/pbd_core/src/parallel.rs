//! The threading of a pass: every rayon thread takes one chunk of each
//! colour group and waits at a spin barrier between groups.
//!
//! A rayon join per group costs microseconds (tens when a sleeping worker
//! must be woken), which at ~25 groups x 2 passes x 100 iterations exceeded
//! the work itself. Here the threads are entered once per call with
//! `rayon::broadcast` and synchronise with a spin barrier (a few hundred ns).

use std::ops::Range;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Spins before yielding the core, so that an oversubscribed machine does
/// not burn a whole time slice on a waiting thread.
const SPINS_BEFORE_YIELD: u32 = 1 << 10;

/// Raw pointer to particles written by several threads, each its own part.
pub(crate) struct SharedParticles<T>(*mut T);
impl<T> Clone for SharedParticles<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for SharedParticles<T> {}
// SAFETY: only used to write disjoint particles from different threads
// between two barriers.
unsafe impl<T> Send for SharedParticles<T> {}
// SAFETY: as above.
unsafe impl<T> Sync for SharedParticles<T> {}

impl<T> SharedParticles<T> {
    pub(crate) fn new(x: &mut [T]) -> Self {
        Self(x.as_mut_ptr())
    }

    /// The raw pointer.
    pub(crate) fn ptr(self) -> *mut T {
        self.0
    }

    /// Particle `i`.
    ///
    /// # Safety
    /// `i` is in bounds, and no other thread accesses particle `i` meanwhile.
    #[inline]
    #[allow(clippy::mut_from_ref)]
    pub(crate) unsafe fn get(&self, i: usize) -> &mut T {
        // SAFETY: guaranteed by the caller.
        unsafe { &mut *self.0.add(i) }
    }
}

/// A sense-reversing spin barrier for a fixed number of threads.
pub(crate) struct SpinBarrier {
    arrived: AtomicUsize,
    generation: AtomicUsize,
    threads: usize,
}

impl SpinBarrier {
    fn new(threads: usize) -> Self {
        Self { arrived: AtomicUsize::new(0), generation: AtomicUsize::new(0), threads }
    }

    /// Number of threads that meet here.
    pub(crate) fn threads(&self) -> usize {
        self.threads
    }

    /// Blocks until every thread has arrived; everything written before the
    /// barrier by any thread is visible after it to all.
    pub(crate) fn wait(&self) {
        let generation = self.generation.load(Ordering::Acquire);
        if self.arrived.fetch_add(1, Ordering::AcqRel) + 1 == self.threads {
            self.arrived.store(0, Ordering::Relaxed);
            self.generation.store(generation + 1, Ordering::Release);
            return;
        }
        let mut spins = 0u32;
        while self.generation.load(Ordering::Acquire) == generation {
            if spins < SPINS_BEFORE_YIELD {
                spins += 1;
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
    }
}

/// Runs `work(thread, barrier)` once on each of `rayon::current_num_threads()`
/// threads (the caller is thread 0, the others are scoped threads spawned
/// for this call, about 20 µs) and returns thread 0's result. Scoped threads
/// rather than the rayon pool's own: parked pool workers that spin at a
/// barrier measured 4-10x slower than fresh threads on the 2-core machine.
pub(crate) fn broadcast<T: Send>(work: impl Fn(usize, &SpinBarrier) -> T + Sync) -> T {
    let barrier = SpinBarrier::new(rayon::current_num_threads());
    std::thread::scope(|scope| {
        let (work, barrier) = (&work, &barrier);
        for t in 1..barrier.threads() {
            scope.spawn(move || work(t, barrier));
        }
        work(0, barrier)
    })
}

/// The part of `range` that thread `thread` of `threads` owns.
pub(crate) fn chunk(range: Range<usize>, thread: usize, threads: usize) -> Range<usize> {
    let len = range.len();
    range.start + len * thread / threads..range.start + len * (thread + 1) / threads
}
