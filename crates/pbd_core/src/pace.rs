//! When a team of threads is worth its barriers: the leader's pacer.
//!
//! On a machine whose cores are shared, one thread of a team can lose its
//! core for a whole time slice (milliseconds) while the others wait for it
//! at the next barrier: with a busy loop on one of 2 cores, 2 threads ran
//! 2.3x slower than 1 (issue 9). The pacer times each iteration on the
//! leader (one clock read per iteration) and compares the team's pace with
//! the leader's alone:
//!
//! * a *solo stretch* runs `backoff` iterations on the leader while the
//!   other threads sleep, and records their mean time, the reference;
//! * a *team stretch* runs on the whole team and accumulates, iteration by
//!   iteration, how much slower than the reference it was (its *lateness*,
//!   negative when it was faster, floored at [`CREDIT`] reference
//!   iterations so that an old lead does not hide a new slowdown); it ends
//!   when the lateness turns positive, and a solo stretch follows.
//!
//! The back-off grows [`BACKOFF_GROWTH`]-fold (up to [`MAX_BACKOFF`]) when a
//! team stretch ended no longer than the solo stretch before it, and falls
//! back to [`MIN_BACKOFF`] when it lasted longer: under contention the team
//! is tried about once per [`MAX_BACKOFF`] iterations (a failed try costs
//! about one slow team iteration, ~2 ms against ~0.4 ms alone at 10,000
//! particles, so a try per 1,024 iterations costs under 1 %); on a quiet
//! machine the team runs but for a few solo iterations after each hiccup.
//! Which thread runs which iterations never changes a result (see
//! `parallel`).

use std::time::Instant;

/// The shortest solo stretch (iterations).
pub(crate) const MIN_BACKOFF: u32 = 2;
/// The longest solo stretch (iterations).
pub(crate) const MAX_BACKOFF: u32 = 1024;
/// The factor by which a failed try of the team lengthens the next solo
/// stretch (4: the longest is reached after 5 tries, ~700 iterations).
const BACKOFF_GROWTH: u32 = 4;
/// Lateness forgiven at the start of a team stretch, in reference iterations
/// (the sleeping threads take tens of µs to wake).
const ALLOWANCE: f64 = 0.5;
/// The most a team stretch can be ahead of the reference, in reference iterations.
const CREDIT: f64 = 2.0;

/// How the iterations of a team's loop are split between the team and its
/// leader alone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Policy {
    /// Adaptive, as described in the module docs.
    Adaptive,
    /// Fixed stretches of `team` iterations on the team and `solo` on the
    /// leader (starting with the team), whatever the clock says: for tests.
    #[cfg_attr(not(test), allow(dead_code))]
    Alternate { team: u32, solo: u32 },
}

/// The leader's record of the team's pace; kept between calls by the loop's owner.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Pacer {
    policy: Policy,
    /// Whether the current stretch runs on the leader alone.
    solo: bool,
    /// Iterations done in the current stretch.
    stretch: u32,
    /// Solo stretch: its total time; team stretch: its lateness (ns).
    acc_ns: f64,
    /// Mean iteration time of the latest solo stretch (ns), once measured.
    solo_ns: Option<f64>,
    /// Length of the next solo stretch.
    backoff: u32,
    /// The clock at the end of the previous iteration of this call.
    last: Option<Instant>,
}

impl Default for Pacer {
    fn default() -> Self {
        Self::new(Policy::Adaptive)
    }
}

impl Pacer {
    pub(crate) fn new(policy: Policy) -> Self {
        Self { policy, solo: false, stretch: 0, acc_ns: 0.0, solo_ns: None, backoff: MIN_BACKOFF, last: None }
    }

    /// Whether the current (next) iteration runs on the leader alone.
    pub(crate) fn solo(&self) -> bool {
        self.solo
    }

    /// Starts a call: the clock from now; a team stretch forgives the
    /// threads' start-up.
    pub(crate) fn begin(&mut self) {
        self.last = Some(Instant::now());
        if !self.solo {
            let allowance = -ALLOWANCE * self.solo_ns.unwrap_or(0.0);
            self.acc_ns = self.acc_ns.min(allowance);
        }
    }

    /// Ends an iteration (the clock read here); returns whether the next one
    /// runs on the leader alone.
    pub(crate) fn end_iteration(&mut self) -> bool {
        let now = Instant::now();
        let elapsed_ns = self.last.map_or(0.0, |last| now.duration_since(last).as_nanos() as f64);
        self.last = Some(now);
        self.observe(elapsed_ns)
    }

    /// [`Self::end_iteration`] with the iteration's time given.
    pub(crate) fn observe(&mut self, elapsed_ns: f64) -> bool {
        self.stretch += 1;
        let next_solo = match self.policy {
            Policy::Alternate { team, solo } => {
                let limit = if self.solo { solo } else { team };
                self.solo == (self.stretch < limit)
            }
            Policy::Adaptive if self.solo => self.after_solo(elapsed_ns),
            Policy::Adaptive => self.after_team(elapsed_ns),
        };
        if next_solo != self.solo {
            self.solo = next_solo;
            self.stretch = 0;
            let allowance = -ALLOWANCE * self.solo_ns.unwrap_or(0.0);
            self.acc_ns = if next_solo { 0.0 } else { allowance };
        }
        next_solo
    }

    fn after_solo(&mut self, elapsed_ns: f64) -> bool {
        self.acc_ns += elapsed_ns;
        if self.stretch < self.backoff {
            return true;
        }
        self.solo_ns = Some(self.acc_ns / f64::from(self.stretch));
        false
    }

    fn after_team(&mut self, elapsed_ns: f64) -> bool {
        let Some(solo_ns) = self.solo_ns else {
            return true; // measure the reference first
        };
        self.acc_ns = (self.acc_ns + elapsed_ns - solo_ns).max(-CREDIT * solo_ns);
        if self.acc_ns <= 0.0 {
            return false;
        }
        self.backoff =
            if self.stretch > self.backoff { MIN_BACKOFF } else { (BACKOFF_GROWTH * self.backoff).min(MAX_BACKOFF) };
        true
    }
}

#[cfg(test)]
mod tests {
    use super::{Pacer, Policy, MAX_BACKOFF, MIN_BACKOFF};

    /// Drives a pacer for `iterations` with the iteration time given by
    /// `time(solo)`; returns the number of solo iterations.
    fn solo_count(pacer: &mut Pacer, iterations: usize, time: impl Fn(bool) -> f64) -> usize {
        (0..iterations)
            .filter(|_| {
                let solo = pacer.solo();
                pacer.observe(time(solo));
                solo
            })
            .count()
    }

    #[test]
    fn a_faster_team_keeps_the_iterations() {
        let mut pacer = Pacer::default();
        // 260 µs per team iteration against 400 µs alone (the quiet 2-core machine).
        let solo = solo_count(&mut pacer, 1000, |solo| if solo { 400e3 } else { 260e3 });
        assert_eq!(solo, MIN_BACKOFF as usize, "only the reference is measured alone");
    }

    #[test]
    fn a_slower_team_backs_off_to_the_longest_stretch() {
        let mut pacer = Pacer::default();
        // The team at 940 µs against 414 µs alone (a busy loop on one core).
        let solo = solo_count(&mut pacer, 2000, |solo| if solo { 414e3 } else { 940e3 });
        assert_eq!(pacer.backoff, MAX_BACKOFF);
        assert!(solo >= 1980, "{solo} of 2000 iterations alone");
    }

    #[test]
    fn a_hiccup_costs_a_short_solo_stretch() {
        let mut pacer = Pacer::default();
        solo_count(&mut pacer, 100, |solo| if solo { 400e3 } else { 260e3 });
        assert!(!pacer.solo());
        assert!(pacer.observe(5e6), "a 5 ms team iteration hands the next ones to the leader");
        let solo = solo_count(&mut pacer, 100, |solo| if solo { 400e3 } else { 260e3 });
        assert_eq!(solo, MIN_BACKOFF as usize);
    }

    #[test]
    fn alternate_follows_its_schedule() {
        let mut pacer = Pacer::new(Policy::Alternate { team: 3, solo: 2 });
        let pattern: Vec<bool> = (0..10)
            .map(|_| {
                let solo = pacer.solo();
                pacer.observe(1.0);
                solo
            })
            .collect();
        assert_eq!(pattern, [false, false, false, true, true, false, false, false, true, true]);
    }
}
