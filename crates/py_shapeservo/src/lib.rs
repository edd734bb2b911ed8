//! `shapeservo._core`: the thin pyo3 layer over `pbd_core`. It converts numpy
//! arrays, releases the GIL around the heavy calls, and maps core errors onto
//! `shapeservo.errors.ShapeServoError`. Nothing else lives here.

// pyo3 hands the extracted arguments over by value.
#![allow(clippy::needless_pass_by_value)]

mod control;
mod convert;
mod refine;
mod reserve;
mod template;
mod tracker;

/// The system allocator with a reserve, so that running out of memory mid-call raises
/// `OutOfMemoryError` instead of aborting the interpreter (see [`reserve`]).
#[global_allocator]
static ALLOCATOR: reserve::Reserved = reserve::Reserved;

use pyo3::prelude::*;

/// The compiled core of shapeservo.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("DEFAULT_INIT_BENDING", pbd_core::tracker::DEFAULT_INIT_BENDING)?;
    m.add("PARALLEL_THRESHOLD", pbd_core::constraints::PARALLEL_THRESHOLD)?;
    refine::add_defaults(m)?;
    m.add_class::<template::TemplateCore>()?;
    m.add_class::<tracker::TrackerCore>()?;
    m.add_class::<control::ControllerCore>()?;
    m.add_function(wrap_pyfunction!(control::rigid_fit, m)?)?;
    m.add_function(wrap_pyfunction!(control::pose_error, m)?)?;
    m.add_function(wrap_pyfunction!(control::from_pose_error, m)?)?;
    m.add_function(wrap_pyfunction!(global_pool_used, m)?)?;
    Ok(())
}

/// Whether this process may have started the core's thread pool (rayon's global pool); a
/// process forked after that inherits the pool's size without its threads (the core then runs
/// its parallel loop serially there), so callers that fork workers of one thread check it.
#[pyfunction]
fn global_pool_used() -> bool {
    pbd_core::global_pool_used()
}
