//! `ControllerCore` (Algorithm 2, lines 1-13) and the rigid-motion helpers.

use numpy::{PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use pbd_core::procrustes::rigid_fit as core_rigid_fit;
use pbd_core::{se3, ControlParams, Error, Patch, ShapeController, Vec3};
use pyo3::prelude::*;

use crate::convert::{
    bad_input, busy, ids, points, points_to_py, pose, pose_to_py, poses, poses_to_py, run, CoreError,
};
use crate::template::TemplateCore;

/// (predicted, camera_from_target, camera_from_next, errors (M, 6), snapped).
type Step<'py> =
    (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray3<f64>>, Bound<'py, PyArray3<f64>>, Bound<'py, PyArray2<f64>>, bool);

/// Algorithm 2 with its workspace (see `shapeservo.ShapeController`).
#[pyclass(module = "shapeservo._core")]
pub struct ControllerCore {
    inner: ShapeController,
}

#[pymethods]
impl ControllerCore {
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (template, patch_ids, patch_points, *, lam, solver_iters, eps_c, max_step_m, max_step_rad))]
    fn new(
        py: Python<'_>,
        template: &TemplateCore,
        patch_ids: Vec<PyReadonlyArray1<'_, i64>>,
        patch_points: Vec<PyReadonlyArray2<'_, f64>>,
        lam: f64,
        solver_iters: usize,
        eps_c: f64,
        max_step_m: f64,
        max_step_rad: f64,
    ) -> PyResult<Self> {
        if patch_ids.len() != patch_points.len() {
            return Err(bad_input(format!(
                "{} patch id arrays but {} point arrays",
                patch_ids.len(),
                patch_points.len()
            )));
        }
        let n = template.inner.len();
        let patches = patch_ids
            .iter()
            .zip(&patch_points)
            .enumerate()
            .map(|(k, (i, p))| {
                Patch::new(k, ids(i, "patch ids", n)?, points(p, "patch points")?, n).map_err(|e| CoreError(e).into())
            })
            .collect::<PyResult<Vec<_>>>()?;
        let params = ControlParams { lam, solver_iters, eps_c_m: eps_c, max_step_m, max_step_rad };
        let template = &template.inner;
        let inner = run(py, move || ShapeController::new(template, patches, params))?;
        Ok(Self { inner })
    }

    /// One control step. A step of the same controller already running in another thread is a
    /// `TrackerBusyError` (pyo3's own borrow check raised a bare `RuntimeError: Already borrowed`).
    fn step<'py>(
        slf: &Bound<'py, Self>,
        tracked: PyReadonlyArray2<'_, f64>,
        desired: PyReadonlyArray2<'_, f64>,
        camera_from_ee: PyReadonlyArray3<'_, f64>,
    ) -> PyResult<Step<'py>> {
        let py = slf.py();
        let mut this = slf.try_borrow_mut().map_err(|_| busy("controller"))?;
        let (tracked, desired) = (points(&tracked, "tracked")?, points(&desired, "desired")?);
        let current = poses(&camera_from_ee, "camera_from_ee")?;
        let controller = &mut this.inner;
        let (commands, snapped) = run(py, || {
            let commands = controller.step(&tracked, &desired, &current)?;
            Ok((commands, controller.snapped()))
        })?;
        let targets: Vec<_> = commands.iter().map(|c| c.camera_from_target).collect();
        let nexts: Vec<_> = commands.iter().map(|c| c.camera_from_next).collect();
        let errors: Vec<Vec3> = commands.iter().flat_map(|c| [c.error.0, c.error.1]).collect();
        let errors = points_to_py(py, &errors).reshape([commands.len(), 6])?;
        Ok((
            points_to_py(py, this.inner.predicted()),
            poses_to_py(py, &targets),
            poses_to_py(py, &nexts),
            errors,
            snapped,
        ))
    }
}

/// `target_from_source` (4, 4) minimising Σ|R s + t - d|² (Kabsch, reflection-safe).
#[pyfunction]
pub fn rigid_fit<'py>(
    py: Python<'py>,
    source: PyReadonlyArray2<'_, f64>,
    target: PyReadonlyArray2<'_, f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (s, t) = (points(&source, "source")?, points(&target, "target")?);
    if s.len() != t.len() {
        return Err(CoreError(Error::ShapeMismatch { what: "target points", expected: s.len(), got: t.len() }).into());
    }
    let fit =
        core_rigid_fit(&s, &t).map_err(|why| bad_input(format!("cannot fit the point sets: {}", why.describe())))?;
    Ok(pose_to_py(py, &fit))
}

/// The pose error (t, θu) of a 4x4 transform, as a (6,) array.
#[pyfunction]
pub fn pose_error<'py>(py: Python<'py>, transform: PyReadonlyArray2<'_, f64>) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let (t, r) = se3::pose_error(&pose(&transform, "transform")?);
    Ok(PyArray1::from_vec(py, vec![t.x, t.y, t.z, r.x, r.y, r.z]))
}

/// The 4x4 transform with pose error (t, θu) given as a (6,) array.
#[pyfunction]
pub fn from_pose_error<'py>(py: Python<'py>, error: PyReadonlyArray1<'_, f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let e = error.as_slice()?;
    if e.len() != 6 || e.iter().any(|v| !v.is_finite()) {
        return Err(bad_input("error must be 6 finite numbers (t [m], theta*u [rad])"));
    }
    let t = se3::from_pose_error(&Vec3::new(e[0], e[1], e[2]), &Vec3::new(e[3], e[4], e[5])).map_err(CoreError)?;
    Ok(pose_to_py(py, &t))
}
