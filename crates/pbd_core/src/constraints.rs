//! Distance constraints in structure-of-arrays form, coloured into
//! vertex-disjoint groups, and the projection kernel of eq. (2).
//!
//! Constraints are stored sorted by colour, so each group is one contiguous
//! range: a group can be projected in parallel because no two of its
//! constraints touch the same particle. Each group holds constraints of one
//! strength only (A and B are coloured apart), so the kernel loads the gain
//! once per group, and a group is sorted by particle index, so that the
//! chunks of two threads write apart in memory (no false sharing). A lone
//! thread projects the groups in a cache-blocked order with the same result
//! bit for bit (the private module `schedule`).

use std::ops::Range;

use crate::error::{self, Error};
use crate::packed::{self, pack, unpack, Packed};
use crate::parallel::{self, Halt, SharedParticles, Team};
use crate::schedule;
use crate::template::{Template, Vec3};
use crate::tracker::{StopCheck, NEVER_STOP};

/// α of eq. (2): equal masses.
pub const ALPHA: f64 = 0.5;

/// Constraint sets whose mean colour group has at least this many
/// constraints are projected on every rayon thread (one chunk of each group
/// per thread, a spin barrier between groups); smaller ones run serially, so
/// a 64-particle sheet (about 25 constraints a group) never pays thread costs.
/// Measured on a 2-core machine (benches/README.md): starting the threads
/// costs about 70 µs per call, so one pass alone gains only beyond about
/// 3,000 constraints per group (`--bench kernels -- threshold`), while the
/// tracking loop, which enters the threads once for all its iterations,
/// gains from about 1,000 (`--bench tracker -- big`: 1.7x at 4,500).
pub const PARALLEL_THRESHOLD: usize = 1024;

/// All distance constraints of a template, coloured.
#[derive(Debug, Clone, PartialEq)]
pub struct Constraints {
    /// The particles of each constraint as kernel offsets ([`packed::offset`]).
    offsets: Vec<[u32; 2]>,
    rest_m: Vec<f64>,
    groups: Vec<Range<usize>>,
    group_gain: Vec<f64>,
    /// The groups' pieces in the order a lone thread projects them ([`schedule::blocked`]).
    serial: Vec<(usize, Range<usize>)>,
    n_particles: usize,
}

impl Constraints {
    /// A- (strength 1) and B-constraints (strength β) of the template, coloured greedily.
    pub fn from_template(template: &Template) -> Self {
        Self::from_template_with_stop(template, NEVER_STOP).expect("NEVER_STOP never stops")
    }

    /// [`Self::from_template`] that asks `stop` every 1,024 constraints of
    /// the colouring and returns [`Error::Interrupted`] when it says yes (a
    /// million-particle template takes seconds).
    pub fn from_template_with_stop(template: &Template, stop: StopCheck<'_>) -> error::Result<Self> {
        let beta = template.bending();
        let pairs: Vec<([usize; 2], f64)> =
            template.edges_a().iter().map(|&e| (e, 1.0)).chain(template.edges_b().iter().map(|&e| (e, beta))).collect();
        Self::from_pairs_with_stop(template.rest(), &pairs, stop)
    }

    /// Constraints between the given pairs, with rest lengths from `rest` and
    /// strengths `s`. Pairs must be valid particle indices with `i != j`.
    /// Pairs of each distinct strength are coloured separately (in order of
    /// first appearance), then every group is sorted by its smaller index.
    pub fn from_pairs(rest: &[Vec3], pairs: &[([usize; 2], f64)]) -> Self {
        Self::from_pairs_with_stop(rest, pairs, NEVER_STOP).expect("NEVER_STOP never stops")
    }

    /// [`Self::from_pairs`] that can be stopped as [`Self::from_template_with_stop`].
    pub fn from_pairs_with_stop(
        rest: &[Vec3],
        pairs: &[([usize; 2], f64)],
        stop: StopCheck<'_>,
    ) -> error::Result<Self> {
        let mut strengths: Vec<u64> = Vec::new();
        for p in pairs {
            if !strengths.contains(&p.1.to_bits()) {
                strengths.push(p.1.to_bits());
            }
        }
        let mut groups = Vec::new();
        let mut group_gain = Vec::new();
        let mut sorted: Vec<[usize; 2]> = Vec::with_capacity(pairs.len());
        for strength in strengths.into_iter().map(f64::from_bits) {
            let class: Vec<[usize; 2]> = pairs
                .iter()
                .filter(|p| p.1.to_bits() == strength.to_bits())
                .map(|p| [p.0[0].min(p.0[1]), p.0[0].max(p.0[1])])
                .collect();
            let colours = greedy_colouring_with_stop(rest.len(), class.iter().copied(), stop)?;
            let mut order: Vec<usize> = (0..class.len()).collect();
            order.sort_by_key(|&k| (colours[k], class[k]));
            for chunk in order.chunk_by(|&a, &b| colours[a] == colours[b]) {
                groups.push(sorted.len()..sorted.len() + chunk.len());
                group_gain.push(strength * ALPHA);
                sorted.extend(chunk.iter().map(|&k| class[k]));
            }
        }
        Ok(Self {
            offsets: sorted.iter().map(|p| p.map(packed::offset)).collect(),
            rest_m: sorted.iter().map(|p| (rest[p[0]] - rest[p[1]]).norm()).collect(),
            serial: schedule::blocked(&sorted, &groups, rest.len()),
            groups,
            group_gain,
            n_particles: rest.len(),
        })
    }

    /// Number of constraints.
    pub fn len(&self) -> usize {
        self.offsets.len()
    }

    /// True when there are no constraints.
    pub fn is_empty(&self) -> bool {
        self.offsets.is_empty()
    }

    /// Number of particles the constraints refer to.
    pub fn n_particles(&self) -> usize {
        self.n_particles
    }

    /// The colour groups as ranges of constraint indices.
    pub fn groups(&self) -> &[Range<usize>] {
        &self.groups
    }

    /// The particle pair of constraint `k` (smaller index first).
    pub fn pair(&self, k: usize) -> [usize; 2] {
        self.offsets[k].map(|v| v as usize / 4)
    }

    /// Rest length of constraint `k` in metres.
    pub fn rest_length(&self, k: usize) -> f64 {
        self.rest_m[k]
    }

    /// Strength s of constraint `k` (1 for A, β for B).
    pub fn strength(&self, k: usize) -> f64 {
        let g = self.groups.partition_point(|g| g.end <= k);
        self.group_gain[g] / ALPHA
    }

    /// Whether passes over these constraints are worth splitting across threads.
    pub fn is_parallel(&self) -> bool {
        self.is_parallel_with(PARALLEL_THRESHOLD)
    }

    /// [`Self::is_parallel`] with an explicit threshold on the mean group size.
    pub fn is_parallel_with(&self, threshold: usize) -> bool {
        !self.groups.is_empty() && self.len() / self.groups.len() >= threshold && parallel::global_pool_threads() > 1
    }

    /// One pass of eq. (2) over every constraint, group by group; on every
    /// rayon thread when [`Self::is_parallel`], else serially.
    pub fn project(&self, x: &mut [Vec3]) {
        self.project_passes(x, 1, PARALLEL_THRESHOLD);
    }

    /// One pass with an explicit threshold ([`Self::project_passes`] with 1 pass).
    pub fn project_with_threshold(&self, x: &mut [Vec3], threshold: usize) {
        self.project_passes(x, 1, threshold);
    }

    /// `passes` passes on plain positions: packs them, runs
    /// [`Self::project_packed`] and unpacks (two copies and one allocation
    /// per call; loops keep a [`Packed`] workspace instead).
    pub fn project_passes(&self, x: &mut [Vec3], passes: usize, threshold: usize) {
        assert_eq!(x.len(), self.n_particles, "shape does not match the constraints");
        let mut packed = vec![Packed::default(); x.len()];
        pack(x, &mut packed);
        self.project_packed(&mut packed, passes, threshold);
        unpack(&packed, x);
    }

    /// `passes` passes of eq. (2) over every constraint, group by group,
    /// entering the threads once for all of them (starting them costs about
    /// 70 µs on a 2-core machine, so a single threaded pass only pays off
    /// beyond about 3,000 constraints per group, several passes much
    /// earlier). `threshold` bounds the mean group size as in
    /// [`Self::is_parallel_with`] (`usize::MAX`: serial). Serial and threaded
    /// passes give the same result bit for bit, since a group's constraints
    /// touch disjoint particles. Allocation-free.
    pub fn project_packed(&self, x: &mut [Packed], passes: usize, threshold: usize) {
        assert_eq!(x.len(), self.n_particles, "shape does not match the constraints");
        let ptr = SharedParticles::new(x);
        let threads = if passes > 0 && self.is_parallel_with(threshold) { parallel::global_pool_threads() } else { 1 };
        let done = parallel::run_team(threads, |team| (0..passes).try_for_each(|_| self.project_chunks(ptr, team)));
        assert!(done.is_ok(), "nothing halts a projection team but a panic, which run_team re-raises");
    }

    /// One pass in which each thread of `team` projects its chunk of every
    /// group, waiting for the others after each group.
    ///
    /// Every thread of the team calls it with the same `x`, and nothing else
    /// touches the particles meanwhile.
    pub(crate) fn project_chunks(&self, x: SharedParticles<Packed>, team: &Team<'_>) -> Result<(), Halt> {
        assert_eq!(x.len(), self.n_particles, "shape does not match the constraints");
        if team.parts().len() == team.threads() {
            // One thread does all the work (a team of one, or the leader alone): the blocked order,
            // the same bits as group by group.
            // SAFETY: this thread alone touches the particles; indices < n_particles (checked at
            // construction); the pieces lie within the constraints and groups.
            unsafe { packed::project_pieces(x.ptr(), &self.offsets, &self.rest_m, &self.serial, &self.group_gain) };
            return team.wait();
        }
        for (g, group) in self.groups.iter().enumerate() {
            // SAFETY: chunks of one group are disjoint and vertex-disjoint,
            // with a barrier between groups; indices < n_particles (checked
            // at construction).
            unsafe { self.project_range(x, g, team.own(group.clone())) };
            team.wait()?;
        }
        Ok(())
    }

    /// Eq. (2) on the constraints in `range`, which lie in group `g`.
    ///
    /// # Safety
    /// `x` must point to `n_particles` particles, and no other thread may
    /// access the particles of these constraints meanwhile.
    #[inline]
    unsafe fn project_range(&self, x: SharedParticles<Packed>, g: usize, range: Range<usize>) {
        // SAFETY: forwarded; indices were validated at construction.
        unsafe {
            packed::project_range(x.ptr(), &self.offsets[range.clone()], &self.rest_m[range], self.group_gain[g]);
        };
    }

    /// Root mean square of (|x_i - x_j| - l_ij) over all constraints.
    pub fn rms_violation(&self, x: &[Vec3]) -> f64 {
        if self.is_empty() {
            return 0.0;
        }
        let sum: f64 = (0..self.len())
            .map(|k| {
                let [i, j] = self.pair(k);
                ((x[i] - x[j]).norm() - self.rest_m[k]).powi(2)
            })
            .sum();
        (sum / self.len() as f64).sqrt()
    }
}

/// Deterministic greedy colouring: each constraint, in order, takes the
/// smallest colour that neither of its particles already has.
pub fn greedy_colouring(n: usize, pairs: impl Iterator<Item = [usize; 2]>) -> Vec<usize> {
    greedy_colouring_with_stop(n, pairs, NEVER_STOP).expect("NEVER_STOP never stops")
}

/// [`greedy_colouring`] that asks `stop` every 1,024 pairs and returns
/// [`Error::Interrupted`] when it says yes.
pub fn greedy_colouring_with_stop(
    n: usize,
    pairs: impl Iterator<Item = [usize; 2]>,
    stop: StopCheck<'_>,
) -> error::Result<Vec<usize>> {
    let mut used: Vec<Vec<u64>> = vec![Vec::new(); n];
    pairs
        .enumerate()
        .map(|(k, [i, j])| {
            if k.is_multiple_of(1024) && stop() {
                return Err(Error::Interrupted);
            }
            let colour = (0..=pairs_bound(&used[i], &used[j]))
                .find(|&c| !has_bit(&used[i], c) && !has_bit(&used[j], c))
                .expect("a colour beyond every used one is free");
            set_bit(&mut used[i], colour);
            set_bit(&mut used[j], colour);
            Ok(colour)
        })
        .collect()
}

/// An upper bound on the colours already used by either particle.
fn pairs_bound(a: &[u64], b: &[u64]) -> usize {
    64 * a.len().max(b.len())
}

fn has_bit(words: &[u64], bit: usize) -> bool {
    words.get(bit / 64).is_some_and(|w| w >> (bit % 64) & 1 == 1)
}

fn set_bit(words: &mut Vec<u64>, bit: usize) {
    if words.len() <= bit / 64 {
        words.resize(bit / 64 + 1, 0);
    }
    words[bit / 64] |= 1 << (bit % 64);
}

#[cfg(test)]
mod tests {
    use super::Constraints;
    use crate::template::{Template, Vec3};

    /// A lone thread's blocked order gives the bits of the pass group by group.
    #[test]
    fn the_blocked_order_gives_the_bits_of_group_order() {
        let t = Template::grid(100, 100, 1.0, 1.0, 0.7).unwrap();
        let c = Constraints::from_template(&t);
        assert!(c.serial.len() > c.groups.len(), "blocked: {} pieces", c.serial.len());
        let mut in_order = c.clone();
        in_order.serial = c.groups.iter().cloned().enumerate().collect();
        let wavy = |k: usize, p: &Vec3| p + Vec3::new(0.0, 0.0, 0.5 + 0.01 * (0.37 * k as f64).sin());
        let start: Vec<Vec3> = t.rest().iter().enumerate().map(|(k, p)| wavy(k, p)).collect();
        let (mut blocked, mut grouped) = (start.clone(), start.clone());
        c.project_passes(&mut blocked, 3, usize::MAX);
        in_order.project_passes(&mut grouped, 3, usize::MAX);
        assert_ne!(blocked, start, "the passes move the particles");
        assert_eq!(blocked, grouped);
    }

    /// On a large grid the blocked pieces are whole vector steps, except
    /// each group's last: scalar tails in every piece cost 8 % of a pass.
    #[test]
    fn a_lone_thread_s_pieces_are_whole_vector_steps() {
        let t = Template::grid(100, 100, 0.297, 0.210, 1.0).unwrap();
        let c = Constraints::from_template(&t);
        let tails = c.serial.iter().filter(|(_, r)| r.len() % 8 != 0).count();
        assert!(c.serial.len() > c.groups.len(), "blocked: {} pieces", c.serial.len());
        assert!(tails <= c.groups.len(), "{tails} of {} pieces end in a scalar tail", c.serial.len());
    }
}
