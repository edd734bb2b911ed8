//! `TemplateCore`: the core template seen from Python.

use numpy::{PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pbd_core::Template;
use pyo3::prelude::*;

use crate::convert::{bad_input, points, points_to_py, run_stoppable};

/// Rest shape, mesh and constraint graph (see `shapeservo.Template`).
#[pyclass(module = "shapeservo._core", frozen)]
pub struct TemplateCore {
    pub inner: Template,
}

#[pymethods]
impl TemplateCore {
    /// From rest points (N, 3) and optional triangles (M, 3); Delaunay when
    /// `triangles` is None. Ctrl-C stops it (`KeyboardInterrupt`), as it does `grid`.
    #[new]
    #[pyo3(signature = (rest, triangles, bending))]
    fn new(
        py: Python<'_>,
        rest: PyReadonlyArray2<'_, f64>,
        triangles: Option<PyReadonlyArray2<'_, i64>>,
        bending: f64,
    ) -> PyResult<Self> {
        let rest = points(&rest, "points")?;
        let triangles = triangles.map(|t| triangle_list(&t, rest.len())).transpose()?;
        let inner = run_stoppable(py, move |stop| match triangles {
            Some(t) => Template::new_with_stop(rest, t, bending, stop),
            None => Template::from_points_with_stop(rest, bending, stop),
        })?;
        Ok(Self { inner })
    }

    /// A flat rows x cols grid of width x height metres (seconds at a
    /// million particles: without the GIL, and Ctrl-C stops it).
    #[staticmethod]
    fn grid(py: Python<'_>, rows: usize, cols: usize, width: f64, height: f64, bending: f64) -> PyResult<Self> {
        let inner = run_stoppable(py, |stop| Template::grid_with_stop(rows, cols, width, height, bending, stop))?;
        Ok(Self { inner })
    }

    /// Rest positions (N, 3), metres.
    #[getter]
    fn rest<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        points_to_py(py, self.inner.rest())
    }

    /// Triangles (M, 3).
    #[getter]
    fn triangles<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        index_rows(py, self.inner.triangles())
    }

    /// A-constraints (mesh edges), (K, 2).
    #[getter]
    fn edges_a<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        index_rows(py, self.inner.edges_a())
    }

    /// B-constraints (second-order neighbours), (K, 2).
    #[getter]
    fn edges_b<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        index_rows(py, self.inner.edges_b())
    }

    /// Number of particles.
    fn __len__(&self) -> usize {
        self.inner.len()
    }

    /// β.
    #[getter]
    fn bending(&self) -> f64 {
        self.inner.bending()
    }

    /// Number of colour groups of the constraints.
    #[getter]
    fn n_groups(&self) -> usize {
        pbd_core::Constraints::from_template(&self.inner).groups().len()
    }

    /// Constraint arrays in colour order: pairs (K, 2), rest lengths (K,),
    /// strengths (K,) and group boundaries (G + 1,). For reference
    /// implementations and plots.
    #[allow(clippy::type_complexity)]
    fn constraint_arrays<'py>(&self, py: Python<'py>) -> (Bound<'py, PyArray2<i64>>, Vec<f64>, Vec<f64>, Vec<usize>) {
        let c = pbd_core::Constraints::from_template(&self.inner);
        let pairs: Vec<[usize; 2]> = (0..c.len()).map(|k| c.pair(k)).collect();
        let mut bounds: Vec<usize> = c.groups().iter().map(|g| g.start).collect();
        bounds.push(c.len());
        let rest = (0..c.len()).map(|k| c.rest_length(k)).collect();
        let strength = (0..c.len()).map(|k| c.strength(k)).collect();
        (index_rows(py, &pairs), rest, strength, bounds)
    }
}

fn triangle_list(t: &PyReadonlyArray2<'_, i64>, n: usize) -> PyResult<Vec<[usize; 3]>> {
    if t.shape()[1] != 3 {
        return Err(bad_input(format!("triangles must have shape (M, 3), got {:?}", t.shape())));
    }
    t.as_array()
        .rows()
        .into_iter()
        .enumerate()
        .map(|(k, r)| {
            let mut tri = [0usize; 3];
            for (slot, &v) in tri.iter_mut().zip(r.iter()) {
                *slot = usize::try_from(v).map_err(|_| {
                    bad_input(format!("triangle {k} is invalid: vertex {v} is out of range for {n} particles"))
                })?;
            }
            Ok(tri)
        })
        .collect()
}

fn index_rows<'py, const K: usize>(py: Python<'py>, rows: &[[usize; K]]) -> Bound<'py, PyArray2<i64>> {
    let flat: Vec<i64> = rows.iter().flat_map(|r| r.iter().map(|&v| v as i64)).collect();
    numpy::PyArray1::from_vec(py, flat).reshape([rows.len(), K]).expect("length is K rows")
}
