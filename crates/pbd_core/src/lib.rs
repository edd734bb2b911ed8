//! # pbd_core — the particle engine of shapeservo
//!
//! A deformable sheet is a system of n particles x_i ∈ ℝ³ (camera frame,
//! metres) with a *template*: a rest shape x^r, a mesh and distance
//! constraints (Aranda et al., "Monocular visual shape tracking and servoing
//! for isometrically deforming objects", IROS 2020, section III).
//!
//! ## Deformation law, eq. (1)-(2)
//! Every constraint ij keeps g_ij = |x_i - x_j| - l_ij = 0, with l_ij the rest
//! distance. A projection moves both particles along their joining line:
//!
//! ```text
//! Δx_i = -s_ij α (|x_i - x_j| - l_ij) (x_i - x_j)/|x_i - x_j|,   Δx_j = -Δx_i
//! ```
//!
//! with α = 0.5 (equal masses), s_ij = 1 on mesh edges (A-constraints) and
//! s_ij = β ∈ (0, 1] between second-order neighbours (B-constraints,
//! bending). Constraints are coloured into vertex-disjoint groups
//! ([`constraints::greedy_colouring`]); one group is projected in parallel.
//! The solver loops keep particles padded to `[x, y, z, 0]` ([`packed`]) so
//! that a SIMD kernel (AVX-512 or AVX2, chosen at run time) moves a particle
//! per instruction; it computes 1/|x_i - x_j| by a reciprocal-square-root
//! estimate refined by Newton steps, with no square root or division.
//!
//! ## Reprojection, eq. (3)
//! A visible particle with unit line of sight l_i is moved to the foot of
//! its perpendicular on that line: x_i ← l_i l_iᵀ x_i.
//!
//! ## Tracking, Algorithm 1
//! From the previous shape, repeat: x̂ = x + (1-μ)v; reproject the visible
//! particles; solverIters times project every constraint and pin the known
//! (gripped) particles; v = x̂ - x; x = x̂; until RMS(v) ≤ ε or maxIters.
//! A shape behind the camera is mirrored. See [`tracker::Tracker`]; the first
//! frame starts from the maximum-depth shape of [`init`].
//!
//! ## Refinement (maximum likelihood)
//! After the from-scratch inference, [`refine`] minimises
//! E(x) = ½ Σ ρ(|W(π(x_i) - m_i)|²) + ½ κ² Σ_A (|x_i - x_j| - c_ij)² + ½ μ² Σ_A' (n_ijᵀ A₀ (K_i - K_j))²
//! over the positions of the particles that are not known: the reprojection
//! error in pixels (π the pinhole projection, m_i the match, W the upper 2 x 2
//! of K) under a Cauchy loss ρ, the mesh edges held at the chords c_ij of an
//! isometric bend as a stiff penalty, and a weak prior on the variation of
//! curvature (K_i the cotangent Laplacian over the Voronoi area: the
//! mean-curvature normal; zero on planes and cylinders); sparse
//! Levenberg-Marquardt with the `faer` crate's Cholesky, or, above 1,000 free
//! particles, conjugate gradients preconditioned by a sparser factor (the
//! prior kept along the surface normals). It stops when the predicted or
//! actual relative decrease of E is below a tolerance; otherwise the input
//! shape is kept. The maths, and what each choice was measured against: the
//! module docs of [`refine`].
//!
//! ## Control, Algorithm 2
//! Feasible Shape Interpolation x^pred = x^tr + λ(x^des - x^tr) followed by
//! constraint projection (or x^pred = x^des when RMS(x^tr - x^des) < ε_c);
//! then for each gripper the Procrustes fit (see [`procrustes`]) of its
//! patch to x^pred, the pose error (t, θu) of that target relative to the
//! current end-effector pose ([`se3`]) and its linear saturation.

#![warn(missing_docs)]

pub mod constraints;
pub mod control;
pub mod error;
pub mod init;
mod pace;
pub mod packed;
mod parallel;
pub mod procrustes;
pub mod quality;
pub mod refine;
mod schedule;
pub mod se3;
pub mod template;
pub mod tracker;

pub use constraints::Constraints;
pub use control::{ControlParams, GripperCommand, Patch, ShapeController};
pub use error::{Error, Result};
pub use parallel::global_pool_used;
pub use quality::{fit_quality, FitQuality};
pub use template::{Template, Vec3};
pub use tracker::{KnownPoints, Observations, TrackOutcome, Tracker, TrackerParams};
