//! The one error type of the core. Every variant carries the context a user
//! needs to find the bad value; the Python binding maps them to
//! `shapeservo.ShapeServoError`.

use thiserror::Error;

/// Everything that can go wrong in the core. All variants but `Diverged`,
/// `Interrupted` and `OutOfMemory` describe bad input: the core does not fail
/// on valid input.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum Error {
    /// An array does not have the expected length.
    #[error("{what}: expected {expected} entries, got {got}")]
    ShapeMismatch {
        /// Which argument.
        what: &'static str,
        /// The length it should have.
        expected: usize,
        /// The length it has.
        got: usize,
    },
    /// A NaN or infinity was found.
    #[error("{what} contains a non-finite value (NaN or inf) at index {index}")]
    NonFinite {
        /// Which argument.
        what: &'static str,
        /// The first offending entry.
        index: usize,
    },
    /// A particle id is outside `0..n`.
    #[error("{what}: particle id {id} is out of range for a template of {n} particles")]
    IdOutOfRange {
        /// Which argument.
        what: &'static str,
        /// The offending id.
        id: i64,
        /// The number of particles.
        n: usize,
    },
    /// A particle id appears twice in one set.
    #[error("{what}: particle id {id} appears more than once")]
    RepeatedId {
        /// Which argument.
        what: &'static str,
        /// The repeated id.
        id: usize,
    },
    /// Fewer than three particles.
    #[error("a template needs at least 3 particles, got {got}")]
    TooFewParticles {
        /// How many were given.
        got: usize,
    },
    /// Two rest points coincide.
    #[error("rest points {i} and {j} coincide (duplicate rest point)")]
    DuplicateRestPoint {
        /// First particle.
        i: usize,
        /// Second particle.
        j: usize,
    },
    /// A triangle refers to a particle that does not exist or repeats a vertex.
    #[error("triangle {index} is invalid: {reason}")]
    BadTriangle {
        /// Which triangle.
        index: usize,
        /// Why.
        reason: String,
    },
    /// A mesh edge has zero rest length.
    #[error("edge ({i}, {j}) has zero rest length")]
    ZeroLengthEdge {
        /// First particle.
        i: usize,
        /// Second particle.
        j: usize,
    },
    /// The rest points do not span a surface (all collinear) or no mesh could be built.
    #[error("cannot triangulate the rest points: {reason}")]
    Triangulation {
        /// Why.
        reason: String,
    },
    /// A parameter is outside its valid range.
    #[error("{name} = {} is out of range: {range}", readable(*.value))]
    OutOfRange {
        /// Parameter name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// The valid range, in words.
        range: &'static str,
    },
    /// A gripper patch cannot define a rigid pose.
    #[error("patch {patch} is degenerate: {reason}")]
    DegeneratePatch {
        /// Index of the patch.
        patch: usize,
        /// Why.
        reason: String,
    },
    /// A 4x4 matrix is not a rigid transform.
    #[error("{what} is not a rigid transform (SE(3)): {reason}")]
    NotRigid {
        /// Which argument.
        what: String,
        /// Why.
        reason: String,
    },
    /// A line of sight is not usable (zero or pointing backwards).
    #[error("line of sight {index} is invalid: {reason}")]
    BadRay {
        /// Which ray.
        index: usize,
        /// Why.
        reason: &'static str,
    },
    /// The solver produced a non-finite shape (inputs too large for float64).
    #[error("the tracked shape is not finite after {iterations} iterations (inputs too large for float64?); the previous shape was kept")]
    Diverged {
        /// Iterations run.
        iterations: usize,
    },
    /// The caller's stop check asked a long call to stop (e.g. Ctrl-C).
    #[error("interrupted; the previous shape was kept")]
    Interrupted,
    /// A size limit would be exceeded (checked before allocating).
    #[error("{what} = {value} exceeds the limit of {limit}")]
    TooLarge {
        /// What is counted.
        what: &'static str,
        /// The count asked for (saturated at `u64::MAX`).
        value: u64,
        /// The largest count accepted.
        limit: u64,
    },
    /// An allocation failed: the machine (or the process's limit) has too little
    /// memory for the call (a refinement of a very large template).
    #[error("{what}: out of memory{}; nothing was changed", megabytes(*.bytes))]
    OutOfMemory {
        /// What was being allocated.
        what: &'static str,
        /// The size asked for, where known (saturated at `u64::MAX`).
        bytes: Option<u64>,
    },
    /// Nothing constrains the shape.
    #[error("{0}")]
    Underdetermined(String),
    /// The refinement needs at least 3 distinct visible or known particles.
    #[error(
        "refinement needs at least 3 visible or known particles (distinct ids), got {visible} visible and {known} known"
    )]
    TooFewForRefinement {
        /// Visible particles given.
        visible: usize,
        /// Known particles given.
        known: usize,
    },
    /// Every visible and known particle lies on one line of sight: the depths are undetermined.
    #[error("refinement: all {particles} visible and known particles lie on one line of sight, so their depths are undetermined")]
    OneLineOfSight {
        /// How many particles.
        particles: usize,
    },
}

/// " (N MB could not be allocated)" for a known size, nothing otherwise.
fn megabytes(bytes: Option<u64>) -> String {
    bytes.map_or_else(String::new, |b| format!(" ({:.1} MB could not be allocated)", b as f64 / 1e6))
}

/// A number as a person writes it: plain decimals for ordinary magnitudes,
/// scientific notation for huge or tiny ones (Rust's `{}` prints 1e300 with
/// 300 digits).
fn readable(value: f64) -> String {
    let magnitude = value.abs();
    if magnitude == 0.0 || !magnitude.is_finite() || (1e-4..1e15).contains(&magnitude) {
        format!("{value}")
    } else {
        format!("{value:e}")
    }
}

/// Shorthand for results of the core.
pub type Result<T> = std::result::Result<T, Error>;

/// Checks that every value is finite, naming the argument otherwise.
pub(crate) fn check_finite(what: &'static str, values: impl IntoIterator<Item = f64>) -> Result<()> {
    match values.into_iter().position(|v| !v.is_finite()) {
        Some(index) => Err(Error::NonFinite { what, index }),
        None => Ok(()),
    }
}

/// Checks that ids are in `0..n` and unique; returns them as `u32`.
pub(crate) fn check_ids(what: &'static str, ids: &[usize], n: usize) -> Result<()> {
    let mut seen = vec![false; n];
    for &id in ids {
        if id >= n {
            return Err(Error::IdOutOfRange { what, id: id as i64, n });
        }
        if std::mem::replace(&mut seen[id], true) {
            return Err(Error::RepeatedId { what, id });
        }
    }
    Ok(())
}

/// An empty vector with room for `len` items, or [`Error::OutOfMemory`] naming
/// `what` where the allocation fails.
pub(crate) fn try_reserved<T>(len: usize, what: &'static str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(len).map_err(|_| Error::OutOfMemory {
        what,
        bytes: Some((len as u64).saturating_mul(std::mem::size_of::<T>() as u64)),
    })?;
    Ok(v)
}

/// `len` copies of `value`, or [`Error::OutOfMemory`] naming `what` where the
/// allocation fails (an aborting `vec!` would take the Python process down).
pub(crate) fn try_filled<T: Clone>(len: usize, value: T, what: &'static str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(len).map_err(|_| Error::OutOfMemory {
        what,
        bytes: Some((len as u64).saturating_mul(std::mem::size_of::<T>() as u64)),
    })?;
    v.resize(len, value);
    Ok(v)
}
