//! The sparse normal matrix of the Levenberg-Marquardt loop and its Cholesky structure.

use faer::dyn_stack::{MemBuffer, StackReq};
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, SymbolicCholesky, SymmetricOrdering,
};
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::{FaerError, SymbolicSparseColMatRef};
use faer::{Par, Side, Spec};
use nalgebra::Matrix3;

use super::split::{Split, SPLIT_ABOVE};
use super::stencil::Stencil;
use crate::error::{try_filled, try_reserved, Error, Result};
use crate::template::Vec3;

/// What [`Error::OutOfMemory`] names when a buffer of the refinement cannot be
/// allocated: the factor and its workspace grow like n^1.5 (about 300 MB at
/// 10,000 particles with H's factor, ~200 MB with the conjugate-gradient
/// steps' sparser one; several GB at 100,000).
pub(super) const MEMORY: &str = "refinement: the sparse Cholesky factor and its workspace";

/// Which part of H a block is added to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Part {
    /// The positive semi-definite part (`Normal::hessian`).
    Definite,
    /// The compressed edges' negative curvature (`Normal::compressed`).
    Compressed,
}

/// A block (a, b), a ≤ b, of H that the prior fills: column block b and a's slot in it
/// (`upper_count[b]` for the diagonal block).
#[derive(Debug, Clone, Copy)]
pub(super) struct PriorBlock {
    column_block: usize,
    slot: usize,
    row_block: usize,
}

/// The sparse normal matrix H (upper triangle, CSC) over the free particles,
/// its symbolic Cholesky factorisation and every buffer of the loop.
pub(super) struct Normal {
    /// Block index of each particle, or `usize::MAX` when it is known (fixed).
    pub(super) block: Vec<usize>,
    pub(super) col_ptr: Vec<usize>,
    pub(super) row_idx: Vec<usize>,
    /// Slot of each edge's off-diagonal block in its column block (`usize::MAX`: not both free).
    pub(super) edge_slot: Vec<usize>,
    /// Off-diagonal blocks above the diagonal in each column block.
    pub(super) upper_count: Vec<usize>,
    /// H's symbolic factorisation; None where the steps are taken by [`Split`].
    pub(super) symbolic: Option<SymbolicCholesky<usize>>,
    /// The conjugate-gradient step of a template of more than [`SPLIT_ABOVE`] free particles.
    pub(super) split: Option<Split>,
    /// The blocks of H that the prior fills.
    pub(super) prior_blocks: Vec<PriorBlock>,
    /// Per block (`prior_ranges[b]..prior_ranges[b + 1]`), every stencil k with both of the
    /// block's particles among its members, and c_a c_b.
    pub(super) prior_terms: Vec<(f64, usize)>,
    pub(super) prior_ranges: Vec<usize>,
    /// Per stencil, μ² n_k n_kᵀ (symmetric: xx, xy, xz, yy, yz, zz), set by the caller before `add_prior`.
    pub(super) prior_normals: Vec<[f64; 6]>,
    /// The positive semi-definite part of H (every term but the compressed edges' negative curvature).
    pub(super) hessian: Vec<f64>,
    /// The compressed edges' negative curvature κ² e/|d| (I - u uᵀ), e < 0, in the layout of `hessian`.
    pub(super) compressed: Vec<f64>,
    pub(super) damped: Vec<f64>,
    pub(super) factor: Vec<f64>,
    pub(super) gradient: Vec<f64>,
    pub(super) step: Vec<f64>,
    pub(super) scaling: Vec<f64>,
    pub(super) trial: Vec<Vec3>,
    pub(super) stack: MemBuffer,
}

impl std::fmt::Debug for Normal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Normal")
            .field("unknowns", &self.gradient.len())
            .field("nnz", &self.hessian.len())
            .finish_non_exhaustive()
    }
}

impl Normal {
    /// H's pattern over the particles not in `known_sorted`, its steps taken by [`Split`] or by a
    /// Cholesky factorisation of H as `split` says (None: by the number of free particles, [`SPLIT_ABOVE`]).
    pub(super) fn build(
        n: usize,
        edges: &[[usize; 2]],
        stencils: &[Stencil],
        known_sorted: &[usize],
        split: Option<bool>,
    ) -> Result<Self> {
        let mut block = vec![usize::MAX; n];
        let mut free = 0;
        for (i, b) in block.iter_mut().enumerate() {
            if known_sorted.binary_search(&i).is_err() {
                *b = free;
                free += 1;
            }
        }
        // For every column block, the lower-numbered free blocks it is coupled with
        // (by a mesh edge or by sharing a curvature-variation stencil), sorted and unique.
        let mut above: Vec<Vec<usize>> = vec![Vec::new(); free];
        let stencil_pairs = stencils.iter().flat_map(|s| {
            s.members().flat_map(move |(a, _)| s.members().map(move |(b, _)| [a, b])).filter(|[a, b]| a < b)
        });
        for [i, j] in edges.iter().copied().chain(stencil_pairs) {
            let (bi, bj) = (block[i], block[j]);
            if bi != usize::MAX && bj != usize::MAX {
                above[bi.max(bj)].push(bi.min(bj));
            }
        }
        for list in &mut above {
            list.sort_unstable();
            list.dedup();
        }
        let slot = |r: usize, c: usize| above[c].binary_search(&r).expect("every coupled pair has a slot");
        let edge_slot = edges
            .iter()
            .map(|&[i, j]| {
                let (bi, bj) = (block[i], block[j]);
                if bi == usize::MAX || bj == usize::MAX {
                    usize::MAX
                } else {
                    slot(bi.min(bj), bi.max(bj))
                }
            })
            .collect();
        let entries = above.iter().map(|list| 9 * list.len() + 6).sum();
        let (mut col_ptr, mut row_idx) = (Vec::with_capacity(3 * free + 1), try_reserved(entries, MEMORY)?);
        col_ptr.push(0);
        for (c_block, list) in above.iter().enumerate() {
            for c in 0..3 {
                row_idx.extend(list.iter().flat_map(|&r_block| 3 * r_block..3 * r_block + 3));
                row_idx.extend(3 * c_block..=3 * c_block + c);
                col_ptr.push(row_idx.len());
            }
        }
        let dim = 3 * free;
        let split = split.unwrap_or(free > SPLIT_ABOVE);
        let symbolic = if split {
            None
        } else {
            Some(symbolic_factor(SymbolicSparseColMatRef::new_checked(dim, dim, &col_ptr, None, &row_idx))?)
        };
        let scratch = symbolic.as_ref().map_or(StackReq::EMPTY, |symbolic| {
            StackReq::any_of(&[
                symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Spec::default()),
                symbolic.solve_in_place_scratch::<f64>(1, Par::Seq),
            ])
        });
        let nnz = row_idx.len();
        let mut normal = Self {
            prior_blocks: Vec::new(),
            prior_terms: Vec::new(),
            prior_ranges: Vec::new(),
            prior_normals: vec![[0.0; 6]; stencils.len()],
            upper_count: above.iter().map(Vec::len).collect(),
            block,
            col_ptr,
            row_idx,
            edge_slot,
            factor: try_filled(symbolic.as_ref().map_or(0, SymbolicCholesky::len_val), 0.0, MEMORY)?,
            symbolic,
            split: None,
            hessian: try_filled(nnz, 0.0, MEMORY)?,
            compressed: try_filled(nnz, 0.0, MEMORY)?,
            damped: try_filled(nnz, 0.0, MEMORY)?,
            gradient: try_filled(dim, 0.0, MEMORY)?,
            step: try_filled(dim, 0.0, MEMORY)?,
            scaling: try_filled(dim, 0.0, MEMORY)?,
            trial: try_filled(n, Vec3::zeros(), MEMORY)?,
            stack: MemBuffer::try_new(scratch).map_err(|_| Error::OutOfMemory {
                what: MEMORY,
                bytes: Some(scratch.unaligned_bytes_required() as u64),
            })?,
        };
        normal.fill_prior_blocks(stencils, &above)?;
        if split {
            let mut by_block = try_reserved(edges.len(), MEMORY)?;
            by_block.extend(edges.iter().map(|&[i, j]| [normal.block[i], normal.block[j]]));
            let mut pairs = try_reserved(normal.prior_blocks.len(), MEMORY)?;
            pairs.extend(normal.prior_blocks.iter().map(|p| [p.row_block, p.column_block]));
            normal.split = Some(Split::new(free, &by_block, &pairs)?);
        }
        Ok(normal)
    }

    /// Every block of H that the prior fills, with the stencils that fill it.
    fn fill_prior_blocks(&mut self, stencils: &[Stencil], above: &[Vec<usize>]) -> Result<()> {
        // Every block of H's pattern by its place: column block bb, slot s (the diagonal last).
        let mut first = Vec::with_capacity(above.len() + 1);
        first.push(0);
        for list in above {
            first.push(first.last().copied().unwrap_or(0) + list.len() + 1);
        }
        let place = |ba: usize, bb: usize| {
            let slot = if ba == bb { above[bb].len() } else { above[bb].binary_search(&ba).expect("coupled") };
            first[bb] + slot
        };
        let pairs = |visit: &mut dyn FnMut(usize, f64, usize)| {
            for (k, s) in stencils.iter().enumerate() {
                for (a, ca) in s.members() {
                    for (b, cb) in s.members() {
                        let (ba, bb) = (self.block[a], self.block[b]);
                        if ba != usize::MAX && bb != usize::MAX && ba <= bb {
                            visit(place(ba, bb), ca * cb, k);
                        }
                    }
                }
            }
        };
        // Counting sort of the terms by block, each block's terms in stencil order.
        let total = first[above.len()];
        let mut start = vec![0usize; total + 1];
        pairs(&mut |id, _, _| start[id + 1] += 1);
        for id in 0..total {
            start[id + 1] += start[id];
        }
        let mut terms = try_filled(start[total], (0.0, 0), MEMORY)?;
        let mut next = start.clone();
        pairs(&mut |id, weight, k| {
            terms[next[id]] = (weight, k);
            next[id] += 1;
        });
        // The terms are in block order already: each block that has any keeps its range.
        self.prior_ranges.push(0);
        for (bb, list) in above.iter().enumerate() {
            for slot in 0..=list.len() {
                let id = first[bb] + slot;
                if start[id + 1] > start[id] {
                    self.prior_ranges.push(start[id + 1]);
                    let row_block = if slot == list.len() { bb } else { list[slot] };
                    self.prior_blocks.push(PriorBlock { column_block: bb, slot, row_block });
                }
            }
        }
        self.prior_terms = terms;
        Ok(())
    }

    /// Adds μ² Σ_k S_kᵀS_k ⊗ n_k n_kᵀ (`prior_normals`) to `hessian`.
    pub(super) fn add_prior(&mut self) {
        for b in 0..self.prior_blocks.len() {
            let p = self.prior_blocks[b];
            let mut v = [0.0; 6];
            for &(weight, k) in &self.prior_terms[self.prior_ranges[b]..self.prior_ranges[b + 1]] {
                let m = &self.prior_normals[k];
                v = [
                    v[0] + weight * m[0],
                    v[1] + weight * m[1],
                    v[2] + weight * m[2],
                    v[3] + weight * m[3],
                    v[4] + weight * m[4],
                    v[5] + weight * m[5],
                ];
            }
            let block = Matrix3::new(v[0], v[1], v[2], v[1], v[3], v[4], v[2], v[4], v[5]);
            if let Some(split) = &mut self.split {
                split.add_prior(b, [p.row_block, p.column_block], &block);
            }
            if p.slot == self.upper_count[p.column_block] {
                self.add_diagonal(Part::Definite, p.column_block, &block);
            } else {
                self.add_off_diagonal(Part::Definite, p.column_block, p.slot, &block);
            }
        }
    }

    /// Adds a 3 x 3 block at (row block, column block) = (b, b) (upper part only) of `part`.
    pub(super) fn add_diagonal(&mut self, part: Part, b: usize, m: &Matrix3<f64>) {
        let values = match part {
            Part::Definite => &mut self.hessian,
            Part::Compressed => &mut self.compressed,
        };
        for c in 0..3 {
            let start = self.col_ptr[3 * b + c] + 3 * self.upper_count[b];
            for r in 0..=c {
                values[start + r] += m[(r, c)];
            }
        }
    }

    /// Adds a 3 x 3 block at the edge's off-diagonal position (rows of the lower block) of `part`.
    pub(super) fn add_off_diagonal(&mut self, part: Part, column_block: usize, slot: usize, m: &Matrix3<f64>) {
        let values = match part {
            Part::Definite => &mut self.hessian,
            Part::Compressed => &mut self.compressed,
        };
        for c in 0..3 {
            let start = self.col_ptr[3 * column_block + c] + 3 * slot;
            for r in 0..3 {
                values[start + r] += m[(r, c)];
            }
        }
    }

    /// Adds the blocks of mesh edge `e` between blocks `bi` and `bj` (`usize::MAX`: known):
    /// `m` on both diagonals, `-m` off the diagonal, into `part`.
    pub(super) fn add_edge(&mut self, part: Part, e: usize, [bi, bj]: [usize; 2], m: &Matrix3<f64>) {
        if bi != usize::MAX {
            self.add_diagonal(part, bi, m);
        }
        if bj != usize::MAX {
            self.add_diagonal(part, bj, m);
        }
        if bi != usize::MAX && bj != usize::MAX {
            self.add_off_diagonal(part, bi.max(bj), self.edge_slot[e], &-m);
        }
    }

    pub(super) fn add_gradient(&mut self, b: usize, g: &Vec3) {
        for (k, v) in g.iter().enumerate() {
            self.gradient[3 * b + k] += v;
        }
    }

    /// Index of the diagonal entry of unknown `j` in the value arrays.
    pub(super) fn diagonal_index(&self, j: usize) -> usize {
        self.col_ptr[j + 1] - 1
    }
}

/// Envelope of the template's own numbering, relative to the fill of AMD's,
/// below which the template's numbering is kept: the factor in that order
/// stays inside the envelope, and on a sheet numbered row by row it is a band
/// whose wide supernodes faer factorises faster than AMD's narrower ones
/// (9 x 10 sheet with the curvature-variation prior: 145 against 165 µs per
/// factorisation, 1.23 x AMD's fill). On a large sheet the band is far wider
/// than AMD's fill and AMD is kept.
const BAND_FILL_RATIO: f64 = 1.3;

/// The symbolic Cholesky factorisation of H: AMD's ordering or the template's
/// own numbering where that is a narrow band ([`BAND_FILL_RATIO`]).
pub(super) fn symbolic_factor(pattern: SymbolicSparseColMatRef<'_, usize>) -> Result<SymbolicCholesky<usize>> {
    let factor = |ordering| {
        factorize_symbolic_cholesky(
            pattern,
            Side::Upper,
            ordering,
            CholeskySymbolicParams {
                // Supernodal (dense blocks) even where faer's flop estimate picks the
                // simplicial variant: 1.5 x faster on the 90-particle sheet.
                supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL,
                ..CholeskySymbolicParams::default()
            },
        )
        .map_err(|e| match e {
            FaerError::OutOfMemory => Error::OutOfMemory { what: MEMORY, bytes: None },
            other => Error::Underdetermined(format!("refinement: symbolic factorisation failed ({other:?})")),
        })
    };
    let amd = factor(SymmetricOrdering::Amd)?;
    // Upper triangle by columns: column j of the factor lies in rows first(j)..=j.
    let envelope: usize = (0..pattern.ncols())
        .map(|j| pattern.row_idx_of_col_raw(j).iter().min().map_or(0, |&first| j + 1 - first))
        .sum();
    if (envelope as f64) <= BAND_FILL_RATIO * amd.len_val() as f64 {
        factor(SymmetricOrdering::Identity)
    } else {
        Ok(amd)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::template::Template;

    fn normal(rows: usize, cols: usize) -> Normal {
        let template = Template::grid(rows, cols, 0.297, 0.210, 1.0).unwrap();
        Normal::build(template.len(), template.edges_a(), &Stencil::variation(&template), &[], None).unwrap()
    }

    #[test]
    fn a_small_sheet_keeps_its_band_and_a_large_one_takes_amd() {
        let (small, large) = (normal(9, 10), normal(100, 100));
        let (small, large) = (small.symbolic.unwrap(), large.split.unwrap().symbolic);
        assert!(small.perm().is_none(), "the 9 x 10 sheet is factorised in its own numbering");
        assert!(large.perm().is_some(), "the 100 x 100 sheet is reordered by AMD");
    }
}
