//! The threading of the solver loops: a team of threads that each own a
//! part of the particles and of every colour group, meeting at a barrier
//! between the steps. A team of one thread is the serial loop: its barrier
//! returns at once, so serial and threaded execution share one loop body.
//!
//! A rayon join per group costs microseconds (tens when a sleeping worker
//! must be woken), which at ~25 groups x 2 passes x 100 iterations exceeded
//! the work itself. Here the threads are entered once per call and meet at
//! a barrier that spins for up to 10 µs and
//! then sleeps on a condition variable (futex): a waiting thread frees its
//! core, so on a machine whose cores are shared the kernel can move the
//! late thread onto it, where a yielding spinner would keep the core busy
//! and collapse. The barrier can be *halted* (a worker panicked, or the
//! caller asked to stop): every wait, present and future, then returns
//! [`Halt`], so no thread is left waiting for one that will never arrive.
//!
//! A loop can be *paced* ([`run_paced_team`], see [`crate::pace`]): when the
//! team is slower than its leader alone (a thread lost its core to another
//! job), the leader runs stretches of iterations by itself while the other
//! threads sleep at the barrier. It then does every thread's part of each
//! step, in the same partition ([`Team::parts`]), so the particles and the
//! per-part sums are the same bit for bit whoever computed them.

use std::cell::{Cell, RefCell};
use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU8, AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex, PoisonError};
use std::time::{Duration, Instant};

use crate::pace::Pacer;

/// Set before this process first touches rayon's global pool (whose first use
/// starts its threads).
static GLOBAL_POOL_USED: AtomicBool = AtomicBool::new(false);

/// Whether this process may have started rayon's global pool. A process
/// `fork()`ed after that inherits the pool's bookkeeping (its size) but not
/// its threads: the core then runs its one parallel iterator serially there
/// (`global_pool_alive`) and sizes its solver teams by the inherited count;
/// a caller that forks workers meant to run one thread each (the sweep's
/// process pool) checks this first.
pub fn global_pool_used() -> bool {
    GLOBAL_POOL_USED.load(Ordering::SeqCst)
}

/// The process that first used rayon's global pool (0: none yet). A child
/// forked from it inherits this value, which is how it knows that the pool it
/// sees has no threads.
static POOL_PROCESS: AtomicU32 = AtomicU32::new(0);

/// Marks the global pool as used; call before every use of it.
pub(crate) fn use_global_pool() {
    GLOBAL_POOL_USED.store(true, Ordering::SeqCst);
    // Fails (and keeps the first user's id) when another process, or this one, set it before.
    let _ = POOL_PROCESS.compare_exchange(0, std::process::id(), Ordering::SeqCst, Ordering::SeqCst);
}

/// Marks the global pool as used and tells whether its threads exist in this
/// process: false in a process `fork()`ed after its parent started the pool
/// (Python's `multiprocessing` forks by default on Linux before 3.14), where
/// a parallel iterator would wait forever for threads that were not copied.
/// Callers then run serially. The solver's teams are scoped threads spawned
/// per call ([`run_team`]) and work in a forked child as they are.
pub(crate) fn global_pool_alive() -> bool {
    use_global_pool();
    POOL_PROCESS.load(Ordering::SeqCst) == std::process::id()
}

/// The number of threads of rayon's global pool (marked as used first).
pub(crate) fn global_pool_threads() -> usize {
    use_global_pool();
    rayon::current_num_threads()
}

/// How long a waiting thread spins on the generation before it goes to
/// sleep. Measured on the 2-core development machine (10,000 particles, 100
/// iterations): 128 `pause`s (well under a µs on its cores) sent most waits
/// to the futex, whose wake-up (~40 µs) made 2 threads 5x slower than 1
/// (216 ms against 40 ms); 10 µs gives 28 ms. With a busy loop on one core,
/// 2 threads were still 2.3x slower than 1 (1.7x with the short spin),
/// which pacing ([`crate::pace`]) addresses: see `benches/bench_contention.py`.
const SPIN_BEFORE_SLEEP: Duration = Duration::from_micros(10);
/// Spins between two reads of the clock while spinning.
const SPINS_PER_CLOCK_READ: u32 = 64;
/// A sleeping waiter re-checks at least this often (belt and braces: the
/// wake-up protocol below does not need it).
const SLEEP_SLICE: Duration = Duration::from_millis(5);
/// The largest team ([`run_team`] caps the thread count at this).
pub(crate) const MAX_TEAM: usize = 64;

/// Why a team stopped before finishing its loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Halt {
    /// The caller's stop check asked to stop.
    Interrupted,
    /// Another thread of the team panicked.
    Panicked,
}

/// A barrier for a fixed number of threads that spins, then sleeps, and
/// that can be halted.
pub(crate) struct Barrier {
    threads: usize,
    arrived: AtomicUsize,
    generation: AtomicUsize,
    sleepers: AtomicUsize,
    /// 0 while running, else `1 + Halt as u8`.
    halted: AtomicU8,
    /// The iteration from which the leader runs alone (`usize::MAX`: none).
    solo_from: AtomicUsize,
    /// How many iterations the leader ran alone, set before it rejoins.
    caught_up: AtomicUsize,
    lock: Mutex<()>,
    wake: Condvar,
}

impl Barrier {
    fn new(threads: usize) -> Self {
        Self {
            threads,
            arrived: AtomicUsize::new(0),
            generation: AtomicUsize::new(0),
            sleepers: AtomicUsize::new(0),
            halted: AtomicU8::new(0),
            solo_from: AtomicUsize::new(usize::MAX),
            caught_up: AtomicUsize::new(0),
            lock: Mutex::new(()),
            wake: Condvar::new(),
        }
    }

    fn halted(&self) -> Option<Halt> {
        match self.halted.load(Ordering::SeqCst) {
            0 => None,
            1 => Some(Halt::Interrupted),
            _ => Some(Halt::Panicked),
        }
    }

    /// Makes every present and future wait return `why` (the first reason wins).
    fn halt(&self, why: Halt) {
        let code = 1 + why as u8;
        let _ = self.halted.compare_exchange(0, code, Ordering::SeqCst, Ordering::SeqCst);
        self.wake_sleepers();
    }

    fn wake_sleepers(&self) {
        if self.sleepers.load(Ordering::SeqCst) > 0 {
            let _guard = self.lock.lock().unwrap_or_else(PoisonError::into_inner);
            self.wake.notify_all();
        }
    }

    /// Blocks until every thread has arrived; everything written before the
    /// barrier by any thread is visible after it to all.
    fn wait(&self) -> Result<(), Halt> {
        if let Some(why) = self.halted() {
            return Err(why);
        }
        if self.threads == 1 {
            return Ok(());
        }
        let generation = self.generation.load(Ordering::Acquire);
        if self.arrived.fetch_add(1, Ordering::AcqRel) + 1 == self.threads {
            self.arrived.store(0, Ordering::Relaxed);
            self.generation.store(generation.wrapping_add(1), Ordering::SeqCst);
            self.wake_sleepers();
            return Ok(());
        }
        let passed = || self.generation.load(Ordering::Acquire) != generation;
        let spin_start = Instant::now();
        while spin_start.elapsed() < SPIN_BEFORE_SLEEP {
            for _ in 0..SPINS_PER_CLOCK_READ {
                if passed() {
                    return Ok(());
                }
                std::hint::spin_loop();
            }
        }
        // Sleep. The releaser stores the generation, then reads `sleepers`;
        // this thread counts itself in `sleepers`, then reads the generation
        // (all SeqCst, under the lock that `notify_all` also takes): either
        // it sees the new generation, or the releaser sees it and wakes it.
        let mut guard = self.lock.lock().unwrap_or_else(PoisonError::into_inner);
        self.sleepers.fetch_add(1, Ordering::SeqCst);
        while self.generation.load(Ordering::SeqCst) == generation && self.halted().is_none() {
            guard = self.wake.wait_timeout(guard, SLEEP_SLICE).unwrap_or_else(PoisonError::into_inner).0;
        }
        self.sleepers.fetch_sub(1, Ordering::SeqCst);
        drop(guard);
        if passed() {
            Ok(())
        } else {
            Err(self.halted().unwrap_or(Halt::Panicked))
        }
    }
}

/// One thread's view of its team: its index, the team size and the
/// barrier; the leader of a paced team also holds the pacer.
pub(crate) struct Team<'a> {
    thread: usize,
    barrier: &'a Barrier,
    pacer: Option<RefCell<&'a mut Pacer>>,
    /// Leader: whether the current iteration runs on it alone.
    solo: Cell<bool>,
    /// Leader: iterations run alone since the others began to sit out.
    solo_iters: Cell<usize>,
    /// Leader of a paced team that started alone: starts the other threads
    /// (taken at their first team iteration, so that a call run wholly alone
    /// never waits for a thread that lost its core to wake and exit).
    spawn: Cell<Option<&'a (dyn Fn() + 'a)>>,
}

impl<'a> Team<'a> {
    fn new(
        thread: usize,
        barrier: &'a Barrier,
        pacer: Option<&'a mut Pacer>,
        spawn: Option<&'a (dyn Fn() + 'a)>,
    ) -> Self {
        let solo = pacer.as_ref().is_some_and(|p| p.solo());
        let (pacer, solo_iters, spawn) = (pacer.map(RefCell::new), Cell::new(0), Cell::new(spawn));
        Self { thread, barrier, pacer, solo: Cell::new(solo), solo_iters, spawn }
    }

    /// This thread's index, 0 for the calling thread.
    pub(crate) fn thread(&self) -> usize {
        self.thread
    }

    /// Number of threads in the team.
    pub(crate) fn threads(&self) -> usize {
        self.barrier.threads
    }

    /// Waits for the whole team (see [`Barrier`]); at once while the leader runs alone.
    #[inline]
    pub(crate) fn wait(&self) -> Result<(), Halt> {
        if self.solo.get() {
            return Ok(());
        }
        self.barrier.wait()
    }

    /// Stops the whole team: this and every other thread's next wait returns `why`.
    pub(crate) fn halt(&self, why: Halt) -> Halt {
        self.barrier.halt(why);
        why
    }

    /// The parts of the work this thread does now: its own, or every
    /// thread's while the leader runs alone.
    pub(crate) fn parts(&self) -> Range<usize> {
        if self.solo.get() {
            0..self.threads()
        } else {
            self.thread..self.thread + 1
        }
    }

    /// The part of `range` that belongs to part `part` (see [`Self::parts`]).
    pub(crate) fn part(&self, range: Range<usize>, part: usize) -> Range<usize> {
        chunk(range, part, self.threads())
    }

    /// The part of `range` that this thread does now: the union of its
    /// [`Self::parts`] (contiguous).
    pub(crate) fn own(&self, range: Range<usize>) -> Range<usize> {
        let parts = self.parts();
        self.part(range.clone(), parts.start).start..self.part(range, parts.end - 1).end
    }

    /// At the top of iteration `k` of a paced loop: a thread that the leader
    /// left out sleeps until the leader has run its stretch alone, and
    /// returns how many iterations that was (0: this thread takes part in
    /// iteration `k`).
    pub(crate) fn sit_out(&self, k: usize) -> Result<usize, Halt> {
        if self.thread == 0 || self.barrier.solo_from.load(Ordering::Acquire) != k {
            return Ok(0);
        }
        self.barrier.wait()?;
        Ok(self.barrier.caught_up.load(Ordering::Acquire))
    }

    /// Ends iteration `k` of a paced loop in place of a [`Self::wait`]: the
    /// leader times it and decides how iteration `k + 1` runs; the other
    /// threads learn it at [`Self::sit_out`].
    pub(crate) fn end_iteration(&self, k: usize) -> Result<(), Halt> {
        let Some(pacer) = &self.pacer else {
            return self.barrier.wait();
        };
        let next_solo = pacer.borrow_mut().end_iteration();
        if self.solo.get() {
            self.solo_iters.set(self.solo_iters.get() + 1);
            if !next_solo {
                self.rejoin()?;
            }
            return Ok(());
        }
        if next_solo {
            self.barrier.solo_from.store(k + 1, Ordering::Release);
        }
        self.barrier.wait()?;
        if next_solo {
            self.solo.set(true);
            self.solo_iters.set(0);
        }
        Ok(())
    }

    /// Ends a paced loop (on every thread): the leader wakes the threads
    /// that sat out its last stretch.
    pub(crate) fn finish(&self) -> Result<(), Halt> {
        if self.solo.get() && self.solo_iters.get() > 0 && self.spawn.get().is_none() {
            self.rejoin()?; // (threads never started are not waiting)
        }
        Ok(())
    }

    /// Leader: tells the threads sitting out how many iterations it ran and wakes them.
    fn rejoin(&self) -> Result<(), Halt> {
        if let Some(spawn) = self.spawn.take() {
            spawn(); // they start at iteration 0, which they sit out (`solo_from` = 0)
        }
        self.barrier.caught_up.store(self.solo_iters.replace(0), Ordering::Release);
        self.solo.set(false);
        self.barrier.wait()
    }
}

/// Halts the barrier when its thread unwinds, so the others stop waiting.
struct HaltOnPanic<'a>(&'a Barrier);

impl Drop for HaltOnPanic<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.halt(Halt::Panicked);
        }
    }
}

/// Runs `work(team)` on `threads` threads (at most [`MAX_TEAM`]; the caller
/// is thread 0, the others are scoped threads spawned for this call, about
/// 20 µs; one thread spawns nothing) and returns thread 0's result. Scoped
/// threads rather than the rayon pool's own: parked pool workers measured
/// 4-10x slower at a barrier than fresh threads on the 2-core machine. A
/// panic in any thread halts the team and is re-raised here.
pub(crate) fn run_team<T: Send>(threads: usize, work: impl Fn(&Team<'_>) -> T + Sync) -> T {
    run(threads, None, work)
}

/// [`run_team`] for a paced loop (see [`Team::end_iteration`]), with the
/// pacer that the loop's owner keeps between calls (unused on one thread).
pub(crate) fn run_paced_team<T: Send>(threads: usize, pacer: &mut Pacer, work: impl Fn(&Team<'_>) -> T + Sync) -> T {
    run(threads, Some(pacer), work)
}

fn run<T: Send>(threads: usize, mut pacer: Option<&mut Pacer>, work: impl Fn(&Team<'_>) -> T + Sync) -> T {
    let barrier = Barrier::new(threads.clamp(1, MAX_TEAM));
    let run = |thread: usize, pacer: Option<&mut Pacer>, spawn: Option<&dyn Fn()>| {
        let _guard = HaltOnPanic(&barrier);
        work(&Team::new(thread, &barrier, pacer, spawn))
    };
    if barrier.threads == 1 {
        return run(0, None, None);
    }
    let mut alone = false;
    if let Some(p) = pacer.as_deref_mut() {
        p.begin();
        alone = p.solo();
        if alone {
            barrier.solo_from.store(0, Ordering::Relaxed); // published by the spawns
        }
    }
    std::thread::scope(|scope| {
        let run = &run;
        let spawn = || {
            for t in 1..barrier.threads {
                scope.spawn(move || run(t, None, None));
            }
        };
        if alone {
            return run(0, pacer, Some(&spawn));
        }
        spawn();
        run(0, pacer, None)
    })
}

/// The part of `range` that thread `thread` of `threads` owns.
pub(crate) fn chunk(range: Range<usize>, thread: usize, threads: usize) -> Range<usize> {
    let len = range.len();
    range.start + len * thread / threads..range.start + len * (thread + 1) / threads
}

/// Raw pointer to particles written by several threads, each its own part,
/// and their number.
pub(crate) struct SharedParticles<T>(*mut T, usize);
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
        Self(x.as_mut_ptr(), x.len())
    }

    /// Number of particles.
    pub(crate) fn len(self) -> usize {
        self.1
    }

    /// The raw pointer.
    pub(crate) fn ptr(self) -> *mut T {
        self.0
    }

    /// The particles of `range` as a slice.
    ///
    /// # Safety
    /// No other thread accesses these particles
    /// while the slice lives.
    #[allow(clippy::mut_from_ref)]
    #[inline]
    pub(crate) unsafe fn slice<'a>(&self, range: Range<usize>) -> &'a mut [T] {
        assert!(range.end <= self.1, "particle range out of bounds");
        // SAFETY: in bounds (checked); exclusive access guaranteed by the caller.
        unsafe { std::slice::from_raw_parts_mut(self.0.add(range.start), range.len()) }
    }
}

#[cfg(test)]
mod tests {
    use super::{run_paced_team, run_team, Halt};
    use crate::pace::{Pacer, Policy};

    #[test]
    fn a_panic_of_the_leader_running_alone_wakes_the_others() {
        let mut pacer = Pacer::new(Policy::Alternate { team: 1, solo: 100 });
        let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            run_paced_team(2, &mut pacer, |team| {
                for k in 0..10 {
                    if team.sit_out(k)? == 0 {
                        assert!(k < 5, "the leader fails in its solo stretch");
                        team.end_iteration(k)?;
                    }
                }
                team.finish()
            })
        }));
        assert!(caught.is_err(), "the leader's panic reaches the caller");
    }

    #[test]
    fn a_panicking_thread_halts_the_others() {
        let caught = std::panic::catch_unwind(|| {
            run_team(2, |team| {
                assert!(team.thread() != 1, "worker 1 fails");
                for _ in 0..1000 {
                    team.wait()?; // would wait forever without the halt
                }
                Ok::<(), Halt>(())
            })
        });
        assert!(caught.is_err(), "the worker's panic reaches the caller");
    }

    #[test]
    fn a_halt_reaches_every_thread() {
        let out = run_team(3, |team| {
            for k in 0..100 {
                if k == 10 && team.thread() == 0 {
                    return Err(team.halt(Halt::Interrupted));
                }
                team.wait()?;
            }
            Ok(())
        });
        assert_eq!(out, Err(Halt::Interrupted));
    }

    #[test]
    fn the_barrier_orders_writes() {
        use std::sync::atomic::{AtomicUsize, Ordering};
        let counter = AtomicUsize::new(0);
        run_team(2, |team| {
            for round in 1..=200 {
                counter.fetch_add(1, Ordering::Relaxed);
                team.wait().unwrap();
                assert_eq!(counter.load(Ordering::Relaxed), 2 * round);
                team.wait().unwrap();
            }
        });
    }
}
