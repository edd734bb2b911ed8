//! The order in which a lone thread projects the colour groups' constraints:
//! cache-blocked across groups, with the same result bit for bit.
//!
//! A pass in group order sweeps nearly every particle once per group, so on
//! a template larger than the L1 cache every group streams all particles in
//! from L2 and back (at 10,000 particles that traffic alone costs more than
//! the arithmetic, benches/README.md). The result of a pass depends only on
//! the order in which each particle meets its constraints: any order in
//! which every particle sees the groups of its constraints in increasing
//! order gives the same bits (a constraint reads the same two values as
//! before, by induction). So a lone thread takes the groups a few at a time
//! (a sweep) and walks the particles in blocks: at step t of a sweep, group
//! g0 + q projects its constraints whose smaller particle index lies in
//! block t − q. Two constraints that share a particle have smaller indices
//! at most `span` apart (the largest j − i of any pair), so with blocks
//! `span` wide their blocks differ by at most one, and the later group
//! comes at least one step later: the order is kept. Pieces cut at whole
//! vector steps (no scalar tails) move a boundary by up to 7 constraints,
//! which blocks 64 or 128 particles wider usually absorb; the first of those
//! that passes the check is taken, the exact one otherwise. A sweep keeps about
//! (groups per sweep + 1) blocks of particles busy, which is sized to fit
//! in L1. The schedule is checked (every particle meets its groups in
//! increasing order, every constraint once) and falls back to group order
//! otherwise.

use std::ops::Range;

/// Bytes of particles a sweep may keep busy (about 2/3 of a 48 KiB L1).
const WINDOW_BYTES: usize = 32 * 1024;
/// Bytes of one particle ([`crate::packed::Packed`]).
const PARTICLE_BYTES: usize = std::mem::size_of::<crate::packed::Packed>();

/// Pieces (group, constraint range) in the order a lone thread projects
/// them. `pairs` are the constraints' particles, smaller index first, sorted
/// by it within each group; `groups` the colour groups in order; `n` the
/// number of particles.
pub(crate) fn blocked(pairs: &[[usize; 2]], groups: &[Range<usize>], n: usize) -> Vec<(usize, Range<usize>)> {
    let span = pairs.iter().map(|p| p[1] - p[0]).max().unwrap_or(0).max(1);
    // Pieces cut at whole vector steps need blocks a little wider than the span (checked).
    STEP_MARGINS
        .iter()
        .map(|m| (span + m, STEP))
        .chain([(span, 1)])
        .filter_map(|(width, align)| sweeps(pairs, groups, n, width, align))
        .find(|pieces| keeps_order(pairs, pieces, n))
        .unwrap_or_else(|| groups.iter().cloned().enumerate().collect())
}

/// Constraints per vector step of the AVX-512 kernel: pieces start at multiples of it within their group.
const STEP: usize = 8;
/// Extra block widths tried, in this order, for pieces rounded to whole
/// steps, particle indices (the 100 x 100 grid needs 128: with 64 a
/// rounded boundary breaks a particle's order, and the exact schedule's
/// scalar tails, 1,097 of its 1,180 pieces, cost 8 % of a pass).
const STEP_MARGINS: [usize; 2] = [64, 128];

/// The blocked order with blocks `width` particles wide and piece
/// boundaries rounded down to multiples of `align` constraints from the
/// group's start; `None` where no two groups fit in the window or the
/// particles fit in it already.
fn sweeps(
    pairs: &[[usize; 2]],
    groups: &[Range<usize>],
    n: usize,
    width: usize,
    align: usize,
) -> Option<Vec<(usize, Range<usize>)>> {
    let per_sweep = (WINDOW_BYTES / PARTICLE_BYTES / width).saturating_sub(1);
    if n * PARTICLE_BYTES <= WINDOW_BYTES || per_sweep < 2 {
        return None;
    }
    let blocks = n.div_ceil(width);
    let mut pieces = Vec::new();
    for g0 in (0..groups.len()).step_by(per_sweep) {
        let sweep = g0..(g0 + per_sweep).min(groups.len());
        for t in 0..blocks + sweep.len() - 1 {
            for g in sweep.clone() {
                let Some(b) = t.checked_sub(g - g0).filter(|&b| b < blocks) else { continue };
                let r = &groups[g];
                let below = |limit: usize| {
                    let k = pairs[r.clone()].partition_point(|p| p[0] < limit);
                    r.start + if b + 1 == blocks && limit >= n { k } else { k / align * align }
                };
                let piece = below(b * width)..below((b + 1) * width);
                if !piece.is_empty() {
                    pieces.push((g, piece));
                }
            }
        }
    }
    Some(pieces)
}

/// Whether `pieces` project every constraint once and every particle meets
/// its constraints' groups in increasing order.
fn keeps_order(pairs: &[[usize; 2]], pieces: &[(usize, Range<usize>)], n: usize) -> bool {
    let mut last: Vec<Option<usize>> = vec![None; n];
    let mut seen = vec![false; pairs.len()];
    for (g, r) in pieces {
        for k in r.clone() {
            if std::mem::replace(&mut seen[k], true) {
                return false;
            }
            for p in pairs[k] {
                if last[p] >= Some(*g) {
                    return false;
                }
                last[p] = Some(*g);
            }
        }
    }
    seen.iter().all(|&s| s)
}

#[cfg(test)]
mod tests {
    use super::{blocked, keeps_order};

    /// A chain of n particles, constraints (i, i+1) and (i, i+2) in 4 vertex-disjoint groups.
    fn chain(n: usize) -> (Vec<[usize; 2]>, Vec<std::ops::Range<usize>>) {
        let mut pairs = Vec::new();
        let mut groups = Vec::new();
        // (step, first index mod 2 step of each pair): vertex-disjoint within a colour.
        let colours = [(1, 0..1), (1, 1..2), (2, 0..2), (2, 2..4)];
        for (step, phase) in colours {
            let start = pairs.len();
            pairs.extend((0..n - step).filter(|i| phase.contains(&(i % (2 * step)))).map(|i| [i, i + step]));
            groups.push(start..pairs.len());
        }
        (pairs, groups)
    }

    #[test]
    fn a_large_template_gets_blocks_and_keeps_every_particle_s_order() {
        let (pairs, groups) = chain(5000);
        assert!(keeps_order(&pairs, &groups.iter().cloned().enumerate().collect::<Vec<_>>(), 5000), "valid groups");
        let pieces = blocked(&pairs, &groups, 5000);
        assert!(pieces.len() > groups.len(), "blocked: {} pieces", pieces.len());
        assert!(keeps_order(&pairs, &pieces, 5000));
    }

    #[test]
    fn a_small_template_keeps_group_order() {
        let (pairs, groups) = chain(500);
        assert_eq!(blocked(&pairs, &groups, 500), groups.iter().cloned().enumerate().collect::<Vec<_>>());
    }

    #[test]
    fn an_order_that_breaks_a_particle_s_sequence_is_refused() {
        let pairs = [[0, 1], [1, 2], [0, 2]];
        assert!(keeps_order(&pairs, &[(0, 0..1), (1, 1..2), (2, 2..3)], 3));
        assert!(!keeps_order(&pairs, &[(1, 1..2), (0, 0..1), (2, 2..3)], 3), "particle 1 meets group 1 before 0");
        assert!(!keeps_order(&pairs, &[(0, 0..1), (2, 2..3)], 3), "a constraint left out");
    }
}
