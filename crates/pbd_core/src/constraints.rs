//! Distance constraints in structure-of-arrays form, coloured into
//! vertex-disjoint groups, and the projection kernel of eq. (2).
//!
//! Constraints are stored sorted by colour, so each group is one contiguous
//! range: a group can be projected in parallel because no two of its
//! constraints touch the same particle.

use std::ops::Range;

use rayon::prelude::*;

use crate::template::{Template, Vec3};

/// α of eq. (2): equal masses.
pub const ALPHA: f64 = 0.5;

/// Groups with at least this many constraints are split across rayon
/// threads; smaller ones run serially. Measured with
/// `cargo bench --bench kernels -- threshold` on a 2-core machine: below
/// about 4,000 constraints a parallel split costs more than it saves.
pub const PARALLEL_THRESHOLD: usize = 4096;

/// All distance constraints of a template, coloured.
#[derive(Debug, Clone)]
pub struct Constraints {
    first: Vec<u32>,
    second: Vec<u32>,
    rest_m: Vec<f64>,
    gain: Vec<f64>,
    groups: Vec<Range<usize>>,
    n_particles: usize,
}

impl Constraints {
    /// A- (strength 1) and B-constraints (strength β) of the template, coloured greedily.
    pub fn from_template(template: &Template) -> Self {
        let beta = template.bending();
        let pairs: Vec<([usize; 2], f64)> =
            template.edges_a().iter().map(|&e| (e, 1.0)).chain(template.edges_b().iter().map(|&e| (e, beta))).collect();
        Self::from_pairs(template.rest(), &pairs)
    }

    /// Constraints between the given pairs, with rest lengths from `rest` and
    /// strengths `s`. Pairs must be valid particle indices with `i != j`.
    pub fn from_pairs(rest: &[Vec3], pairs: &[([usize; 2], f64)]) -> Self {
        let colours = greedy_colouring(rest.len(), pairs.iter().map(|p| p.0));
        let n_colours = colours.iter().max().map_or(0, |c| c + 1);
        let mut order: Vec<usize> = (0..pairs.len()).collect();
        order.sort_by_key(|&k| colours[k]);
        let mut sizes = vec![0usize; n_colours];
        for &c in &colours {
            sizes[c] += 1;
        }
        let groups = sizes
            .iter()
            .scan(0, |start, &size| {
                *start += size;
                Some(*start - size..*start)
            })
            .collect();
        let sorted: Vec<([usize; 2], f64)> = order.iter().map(|&k| pairs[k]).collect();
        Self {
            first: sorted.iter().map(|p| p.0[0] as u32).collect(),
            second: sorted.iter().map(|p| p.0[1] as u32).collect(),
            rest_m: sorted.iter().map(|p| (rest[p.0[0]] - rest[p.0[1]]).norm()).collect(),
            gain: sorted.iter().map(|p| p.1 * ALPHA).collect(),
            groups,
            n_particles: rest.len(),
        }
    }

    /// Number of constraints.
    pub fn len(&self) -> usize {
        self.first.len()
    }

    /// True when there are no constraints.
    pub fn is_empty(&self) -> bool {
        self.first.is_empty()
    }

    /// Number of particles the constraints refer to.
    pub fn n_particles(&self) -> usize {
        self.n_particles
    }

    /// The colour groups as ranges of constraint indices.
    pub fn groups(&self) -> &[Range<usize>] {
        &self.groups
    }

    /// The particle pair of constraint `k`.
    pub fn pair(&self, k: usize) -> [usize; 2] {
        [self.first[k] as usize, self.second[k] as usize]
    }

    /// Rest length of constraint `k` in metres.
    pub fn rest_length(&self, k: usize) -> f64 {
        self.rest_m[k]
    }

    /// Strength s of constraint `k` (1 for A, β for B).
    pub fn strength(&self, k: usize) -> f64 {
        self.gain[k] / ALPHA
    }

    /// One pass of eq. (2) over every constraint, group by group; groups of
    /// at least [`PARALLEL_THRESHOLD`] constraints are split across threads.
    pub fn project(&self, x: &mut [Vec3]) {
        self.project_with_threshold(x, PARALLEL_THRESHOLD);
    }

    /// [`Self::project`] with an explicit parallel threshold (`usize::MAX`: serial).
    pub fn project_with_threshold(&self, x: &mut [Vec3], threshold: usize) {
        assert_eq!(x.len(), self.n_particles, "shape does not match the constraints");
        let ptr = SharedParticles(x.as_mut_ptr());
        for group in &self.groups {
            if group.len() < threshold {
                // SAFETY: indices < n_particles (checked at construction) and x has that length.
                unsafe { self.project_range(ptr, group.clone()) };
            } else {
                let chunk = group.len().div_ceil(rayon::current_num_threads());
                group.clone().into_par_iter().step_by(chunk).for_each(|start| {
                    let end = (start + chunk).min(group.end);
                    // SAFETY: constraints of one group are vertex-disjoint, so
                    // the chunks write disjoint particles.
                    unsafe { self.project_range(ptr, start..end) };
                });
            }
        }
    }

    /// Eq. (2) on the constraints in `range`.
    ///
    /// # Safety
    /// `x` must point to `n_particles` particles, and no other thread may
    /// access the particles of these constraints meanwhile.
    #[inline]
    unsafe fn project_range(&self, x: SharedParticles, range: Range<usize>) {
        let x = x.0;
        let (first, second) = (&self.first[range.clone()], &self.second[range.clone()]);
        let (rest, gain) = (&self.rest_m[range.clone()], &self.gain[range]);
        for k in 0..first.len() {
            // SAFETY: guaranteed by the caller; indices were validated at construction.
            unsafe {
                let pi = x.add(*first.get_unchecked(k) as usize);
                let pj = x.add(*second.get_unchecked(k) as usize);
                let d = *pi - *pj;
                let len = d.norm();
                if len > f64::MIN_POSITIVE {
                    // eq. (2): Δx_i = -s α (|d| - l) d/|d|, Δx_j = -Δx_i
                    let step = d * (*gain.get_unchecked(k) * (len - *rest.get_unchecked(k)) / len);
                    *pi -= step;
                    *pj += step;
                }
            }
        }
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

/// Raw pointer to the particle array shared by the threads of one group.
#[derive(Clone, Copy)]
struct SharedParticles(*mut Vec3);
// SAFETY: only used to write vertex-disjoint particles from different threads.
unsafe impl Send for SharedParticles {}
// SAFETY: as above.
unsafe impl Sync for SharedParticles {}

/// Deterministic greedy colouring: each constraint, in order, takes the
/// smallest colour that neither of its particles already has.
pub fn greedy_colouring(n: usize, pairs: impl Iterator<Item = [usize; 2]>) -> Vec<usize> {
    let mut used: Vec<Vec<u64>> = vec![Vec::new(); n];
    pairs
        .map(|[i, j]| {
            let colour = (0..=pairs_bound(&used[i], &used[j]))
                .find(|&c| !has_bit(&used[i], c) && !has_bit(&used[j], c))
                .expect("a colour beyond every used one is free");
            set_bit(&mut used[i], colour);
            set_bit(&mut used[j], colour);
            colour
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
