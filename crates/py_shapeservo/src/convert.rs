//! Conversions between numpy arrays and core types, and the one helper that
//! releases the GIL and maps errors.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, PoisonError};
use std::time::Duration;

use nalgebra::{Isometry3, Matrix4};
use numpy::{
    PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3,
    PyUntypedArrayMethods,
};
use pbd_core::{se3::isometry_from_matrix, tracker::StopCheck, Error, Vec3};
use pyo3::prelude::*;

pyo3::import_exception!(shapeservo.errors, InputError);
pyo3::import_exception!(shapeservo.errors, InternalError);
pyo3::import_exception!(shapeservo.errors, OutOfMemoryError);
pyo3::import_exception!(shapeservo.errors, TrackingDivergedError);
pyo3::import_exception!(shapeservo.errors, TrackerBusyError);

/// Orphan-rule newtype so core errors convert into Python exceptions.
pub struct CoreError(pub Error);

impl From<Error> for CoreError {
    fn from(e: Error) -> Self {
        Self(e)
    }
}

impl From<CoreError> for PyErr {
    fn from(e: CoreError) -> Self {
        match e.0 {
            Error::Diverged { .. } => TrackingDivergedError::new_err(e.0.to_string()),
            Error::Interrupted => pyo3::exceptions::PyKeyboardInterrupt::new_err(e.0.to_string()),
            Error::OutOfMemory { .. } => OutOfMemoryError::new_err(e.0.to_string()),
            other => InputError::new_err(other.to_string()),
        }
    }
}

/// An `InputError` (a `ShapeServoError` and a `ValueError`) with `msg`.
pub fn bad_input(msg: impl Into<String>) -> PyErr {
    InputError::new_err(msg.into())
}

/// Runs `f` without the GIL; maps core errors, and turns a panic into a
/// `shapeservo.errors.InternalError` so that it never unwinds into Python.
pub fn run<T: Send>(py: Python<'_>, f: impl FnOnce() -> Result<T, Error> + Send) -> PyResult<T> {
    run_stoppable(py, |_| f())
}

/// [`run`] for a long call that takes a stop check: it first re-arms the allocator's reserve
/// ([`crate::reserve`]; `OutOfMemoryError` where that does not fit); while it runs, the check
/// re-attaches to Python every [`SIGNAL_CHECK_EVERY`] to run the signal
/// handlers (on the main thread), so that Ctrl-C stops the call and raises
/// `KeyboardInterrupt` (or whatever the handler raised).
pub fn run_stoppable<T: Send>(py: Python<'_>, f: impl FnOnce(StopCheck<'_>) -> Result<T, Error> + Send) -> PyResult<T> {
    if !crate::reserve::arm() {
        return Err(CoreError(Error::OutOfMemory {
            what: "shapeservo._core's reserve against running out of memory during a call",
            bytes: Some(crate::reserve::RESERVE_BYTES as u64),
        })
        .into());
    }
    let signals = SignalCheck::new();
    let out = py.detach(|| catch_unwind(AssertUnwindSafe(|| f(&|| signals.poll()))));
    if let Some(raised) = signals.raised.into_inner().unwrap_or_else(PoisonError::into_inner) {
        return Err(raised);
    }
    match out {
        Ok(result) => result.map_err(|e| CoreError(e).into()),
        Err(_) => Err(InternalError::new_err("internal error in shapeservo._core (a bug: please report it)")),
    }
}

/// How often a long call looks for pending signals.
pub const SIGNAL_CHECK_EVERY: Duration = Duration::from_millis(20);

/// The stop check of [`run_stoppable`]: a read of a coarse clock on every call
/// (4 ns: an iteration of Algorithm 1 on 80 particles takes 1.5 µs) and a brief
/// re-attach to Python at most every [`SIGNAL_CHECK_EVERY`], so that short
/// calls never touch the interpreter. Every call reads the clock, so a caller
/// whose steps are slow (a Levenberg-Marquardt step) is stopped at the next
/// one; skipping calls by a counter (as this did) after a fast loop left the
/// refinement that followed it seven steps, seconds, behind a Ctrl-C.
struct SignalCheck {
    next_check_ns: AtomicU64,
    raised: Mutex<Option<PyErr>>,
}

impl SignalCheck {
    fn new() -> Self {
        Self {
            next_check_ns: AtomicU64::new(coarse_now_ns() + SIGNAL_CHECK_EVERY.as_nanos() as u64),
            raised: Mutex::new(None),
        }
    }

    fn poll(&self) -> bool {
        let now = coarse_now_ns();
        if now < self.next_check_ns.load(Ordering::Relaxed) {
            return false;
        }
        self.next_check_ns.store(now + SIGNAL_CHECK_EVERY.as_nanos() as u64, Ordering::Relaxed);
        #[allow(clippy::redundant_closure_for_method_calls)] // the method path is not general over the lifetime
        let signals = Python::attach(|py| py.check_signals());
        match signals {
            Ok(()) => false,
            Err(raised) => {
                *self.raised.lock().unwrap_or_else(PoisonError::into_inner) = Some(raised);
                true
            }
        }
    }
}

/// Monotonic nanoseconds from a clock that is cheap to read: Linux's
/// `CLOCK_MONOTONIC_COARSE` (a few ns, one-tick resolution, a few ms), the
/// standard monotonic clock elsewhere.
#[cfg(target_os = "linux")]
fn coarse_now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC_COARSE exists on every Linux since 2.6.32.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC_COARSE, &raw mut ts) };
    debug_assert_eq!(rc, 0);
    (ts.tv_sec as u64).wrapping_mul(1_000_000_000).wrapping_add(ts.tv_nsec as u64)
}

/// Monotonic nanoseconds (see the Linux version).
#[cfg(not(target_os = "linux"))]
fn coarse_now_ns() -> u64 {
    use std::sync::OnceLock;
    use std::time::Instant;
    static START: OnceLock<Instant> = OnceLock::new();
    START.get_or_init(Instant::now).elapsed().as_nanos() as u64
}

/// A `TrackerBusyError` for an object already in use by another thread.
pub fn busy(what: &str) -> PyErr {
    TrackerBusyError::new_err(format!(
        "this {what} is in use by another thread (one call at a time per object; use one {what} per thread)"
    ))
}

/// (N, 3) float64 array into particle positions.
pub fn points(a: &PyReadonlyArray2<'_, f64>, what: &str) -> PyResult<Vec<Vec3>> {
    let shape = a.shape();
    if shape[1] != 3 {
        return Err(bad_input(format!("{what} must have shape (N, 3), got {shape:?}")));
    }
    let view = a.as_array();
    Ok(view.rows().into_iter().map(|r| Vec3::new(r[0], r[1], r[2])).collect())
}

/// (N,) int64 array into ids; negative ids are refused.
pub fn ids(a: &PyReadonlyArray1<'_, i64>, what: &'static str, n: usize) -> PyResult<Vec<usize>> {
    a.as_array()
        .iter()
        .map(|&id| usize::try_from(id).map_err(|_| CoreError(Error::IdOutOfRange { what, id, n }).into()))
        .collect()
}

/// (M, 4, 4) float64 array into rigid transforms (each validated as SE(3)).
pub fn poses(a: &PyReadonlyArray3<'_, f64>, what: &str) -> PyResult<Vec<Isometry3<f64>>> {
    let shape = a.shape();
    if shape[1] != 4 || shape[2] != 4 {
        return Err(bad_input(format!("{what} must have shape (M, 4, 4), got {shape:?}")));
    }
    let view = a.as_array();
    (0..shape[0])
        .map(|k| {
            let m = Matrix4::from_fn(|r, c| view[[k, r, c]]);
            isometry_from_matrix(&m, &format!("{what}[{k}]")).map_err(|e| CoreError(e).into())
        })
        .collect()
}

/// One 4x4 pose.
pub fn pose(a: &PyReadonlyArray2<'_, f64>, what: &str) -> PyResult<Isometry3<f64>> {
    let shape = a.shape();
    if shape != [4, 4] {
        return Err(bad_input(format!("{what} must have shape (4, 4), got {shape:?}")));
    }
    let view = a.as_array();
    let m = Matrix4::from_fn(|r, c| view[[r, c]]);
    isometry_from_matrix(&m, what).map_err(|e| CoreError(e).into())
}

/// Particle positions into an (N, 3) array.
pub fn points_to_py<'py>(py: Python<'py>, p: &[Vec3]) -> Bound<'py, PyArray2<f64>> {
    let flat: Vec<f64> = p.iter().flat_map(|v| [v.x, v.y, v.z]).collect();
    PyArray1::from_vec(py, flat).reshape([p.len(), 3]).expect("length is 3 N")
}

/// Rigid transforms into an (M, 4, 4) array.
pub fn poses_to_py<'py>(py: Python<'py>, p: &[Isometry3<f64>]) -> Bound<'py, PyArray3<f64>> {
    let flat: Vec<f64> = p.iter().flat_map(matrix_row_major).collect();
    PyArray1::from_vec(py, flat).reshape([p.len(), 4, 4]).expect("length is 16 M")
}

/// One rigid transform as a 4x4 array.
pub fn pose_to_py<'py>(py: Python<'py>, t: &Isometry3<f64>) -> Bound<'py, PyArray2<f64>> {
    PyArray1::from_vec(py, matrix_row_major(t).to_vec()).reshape([4, 4]).expect("16 entries")
}

fn matrix_row_major(t: &Isometry3<f64>) -> [f64; 16] {
    let m = t.to_homogeneous();
    std::array::from_fn(|k| m[(k / 4, k % 4)])
}
