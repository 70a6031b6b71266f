//! `envs._core.RayCaster` and `envs._core.cast_rays`: a height scan's rays cast in Rust against
//! the terrain's geoms (`quadgait::raycast`), one scan per call, or every robot's scan of a
//! batch in one parallel call.

use std::sync::Arc;

use numpy::{PyArray1, PyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use rayon::prelude::*;

use quadgait::raycast::{BoxGeom, Heightfield, RayCaster};

use crate::arrays::{PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use crate::{check_shape, run_detached, shaped, to_vec, PyFailure};

/// The terrain a height scan's rays may hit, as MuJoCo's model holds it: a heightfield geom
/// (optional) and box geoms, every pose in the world frame. Casting gives the distances of
/// ``mujoco.mj_multiRay`` on the same geoms (``quadgait::raycast``).
///
/// Args (keyword only; the heightfield's four together or none, the boxes' three together or
/// none):
///     hfield_data: (nrow, ncol) normalised elevation (``MjModel.hfield_data``, float32).
///     hfield_size: (4,) (radius x, radius y, elevation z, base z) [m] (``hfield_size``).
///     hfield_pos: (3,) the geom's position [m, world] (``MjData.geom_xpos``).
///     hfield_mat: (9,) its orientation, row-major (``MjData.geom_xmat``).
///     box_pos: (K, 3) box centres [m, world]. box_mat: (K, 9) orientations, row-major.
///     box_size: (K, 3) half-sizes [m].
///
/// Raises:
///     ShapeError: a wrong shape, or a group given in part. NonFiniteError: NaN or inf.
///     ConfigError: a size that is not > 0, or a grid smaller than 2 × 2 or too large.
#[pyclass(name = "RayCaster", module = "envs._core", frozen)]
pub(crate) struct PyRayCaster {
    inner: Arc<RayCaster>,
}

/// The heightfield given in parts to the constructor, checked.
fn parse_hfield(
    data: Option<&PyReadonlyArray2<'_, f32>>,
    size: Option<&PyReadonlyArray1<'_, f64>>,
    pos: Option<&PyReadonlyArray1<'_, f64>>,
    mat: Option<&PyReadonlyArray1<'_, f64>>,
) -> Result<Option<Heightfield>, PyFailure> {
    let (data, size, pos, mat) = match (data, size, pos, mat) {
        (None, None, None, None) => return Ok(None),
        (Some(d), Some(s), Some(p), Some(m)) => (d, s, p, m),
        _ => {
            return Err(PyFailure::Shape(
                "hfield_data, hfield_size, hfield_pos and hfield_mat must be given together"
                    .to_owned(),
            ))
        }
    };
    check_shape("hfield_size", size.shape(), &[Some(4)])?;
    check_shape("hfield_pos", pos.shape(), &[Some(3)])?;
    check_shape("hfield_mat", mat.shape(), &[Some(9)])?;
    let (nrow, ncol) = (data.shape()[0], data.shape()[1]);
    let (size, pos, mat) = (to_vec(size), to_vec(pos), to_vec(mat));
    Ok(Some(Heightfield {
        nrow,
        ncol,
        size: [size[0], size[1], size[2], size[3]],
        data: to_vec(data),
        pos: [pos[0], pos[1], pos[2]],
        mat: std::array::from_fn(|i| mat[i]),
    }))
}

/// The boxes given to the constructor, checked.
fn parse_boxes(
    pos: Option<&PyReadonlyArray2<'_, f64>>,
    mat: Option<&PyReadonlyArray2<'_, f64>>,
    size: Option<&PyReadonlyArray2<'_, f64>>,
) -> Result<Vec<BoxGeom>, PyFailure> {
    let (pos, mat, size) = match (pos, mat, size) {
        (None, None, None) => return Ok(Vec::new()),
        (Some(p), Some(m), Some(s)) => (p, m, s),
        _ => {
            return Err(PyFailure::Shape(
                "box_pos, box_mat and box_size must be given together".to_owned(),
            ))
        }
    };
    check_shape("box_pos", pos.shape(), &[None, Some(3)])?;
    let k = pos.shape()[0];
    check_shape("box_mat", mat.shape(), &[Some(k), Some(9)])?;
    check_shape("box_size", size.shape(), &[Some(k), Some(3)])?;
    let (pos, mat, size) = (to_vec(pos), to_vec(mat), to_vec(size));
    Ok((0..k)
        .map(|i| BoxGeom {
            pos: std::array::from_fn(|j| pos[3 * i + j]),
            mat: std::array::from_fn(|j| mat[9 * i + j]),
            size: std::array::from_fn(|j| size[3 * i + j]),
        })
        .collect())
}

/// Rays per parallel piece of one scan in `RayCaster.cast` (a scan of 2 648 rays: three).
const PIECE: usize = 1024;

/// The ray directions (K, 3) as rows.
fn parse_directions(directions: &[f64]) -> Vec<[f64; 3]> {
    directions
        .chunks_exact(3)
        .map(|d| [d[0], d[1], d[2]])
        .collect()
}

#[pymethods]
impl PyRayCaster {
    #[new]
    #[pyo3(signature = (
        *, hfield_data=None, hfield_size=None, hfield_pos=None, hfield_mat=None, box_pos=None,
        box_mat=None, box_size=None
    ))]
    #[allow(clippy::too_many_arguments)] // reason: mirrors the Python keyword arguments
    fn new(
        py: Python<'_>,
        hfield_data: Option<PyReadonlyArray2<'_, f32>>,
        hfield_size: Option<PyReadonlyArray1<'_, f64>>,
        hfield_pos: Option<PyReadonlyArray1<'_, f64>>,
        hfield_mat: Option<PyReadonlyArray1<'_, f64>>,
        box_pos: Option<PyReadonlyArray2<'_, f64>>,
        box_mat: Option<PyReadonlyArray2<'_, f64>>,
        box_size: Option<PyReadonlyArray2<'_, f64>>,
    ) -> PyResult<Self> {
        let context = "RayCaster";
        let fail = |f: PyFailure| f.into_pyerr(py, context);
        let hfield = parse_hfield(
            hfield_data.as_ref(),
            hfield_size.as_ref(),
            hfield_pos.as_ref(),
            hfield_mat.as_ref(),
        )
        .map_err(fail)?;
        let boxes =
            parse_boxes(box_pos.as_ref(), box_mat.as_ref(), box_size.as_ref()).map_err(fail)?;
        let inner = run_detached(py, context, move || Ok(RayCaster::new(hfield, boxes)?))?;
        Ok(Self {
            inner: Arc::new(inner),
        })
    }

    /// Number of box geoms.
    #[getter]
    fn num_boxes(&self) -> usize {
        self.inner.num_boxes()
    }

    /// Casts the rays ``directions`` (K, 3) from ``origin`` (3,) [m, world]: each one's distance
    /// to its nearest hit within ``max_range`` (K,) [units of its direction's length: m for a
    /// unit vector], -1 for none (as ``mj_multiRay``).
    ///
    /// Raises:
    ///     ShapeError: a wrong shape. NonFiniteError: NaN or inf. ConfigError: ``max_range``
    ///     not > 0.
    fn cast<'py>(
        &self,
        py: Python<'py>,
        origin: PyReadonlyArray1<'py, f64>,
        directions: PyReadonlyArray2<'py, f64>,
        max_range: f64,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let context = "RayCaster.cast";
        let fail = |f: PyFailure| f.into_pyerr(py, context);
        check_shape("origin", origin.shape(), &[Some(3)]).map_err(fail)?;
        check_shape("directions", directions.shape(), &[None, Some(3)]).map_err(fail)?;
        let o = to_vec(&origin);
        let directions = parse_directions(&to_vec(&directions));
        let caster = Arc::clone(&self.inner);
        let out = run_detached(py, context, move || {
            let origin = [o[0], o[1], o[2]];
            let mut out = vec![0.0; directions.len()];
            // A scan is cast in a few pieces on the batch's threads: the rays are independent,
            // and a piece of a few hundred is worth waking a thread for.
            let pieces = directions.len().div_ceil(PIECE).max(1);
            let piece = directions.len().div_ceil(pieces).max(1);
            let mut run = || {
                out.par_chunks_mut(piece)
                    .zip(directions.par_chunks(piece))
                    .try_for_each(|(o, d)| caster.cast_many(origin, d, max_range, o).map(|_| ()))
            };
            match crate::batch::step_pool() {
                Some(pool) if pieces > 1 => pool.install(run),
                _ => run(),
            }?;
            Ok(out)
        })?;
        Ok(PyArray1::from_vec(py, out))
    }
}

/// Every robot's scan of a batch in one call: robot i's rays ``directions[i]`` (K, 3) cast
/// from ``origins[i]`` [m, world] against ``casters[i]``, in parallel across robots with the
/// GIL released (the threads of ``BatchController``). Returns (N, K) distances, -1 for no hit
/// within ``max_range`` (``RayCaster.cast``).
///
/// Raises:
///     ShapeError: ``origins`` is not (N, 3) or ``directions`` not (N, K, 3), N the number of
///     casters. NonFiniteError: NaN or inf (named with the robot). ConfigError: ``max_range``
///     not > 0.
#[pyfunction]
pub(crate) fn cast_rays<'py>(
    py: Python<'py>,
    casters: Vec<Bound<'py, PyRayCaster>>,
    origins: PyReadonlyArray2<'py, f64>,
    directions: PyReadonlyArray3<'py, f64>,
    max_range: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let context = "cast_rays";
    let fail = |f: PyFailure| f.into_pyerr(py, context);
    let n = casters.len();
    check_shape("origins", origins.shape(), &[Some(n), Some(3)]).map_err(fail)?;
    check_shape("directions", directions.shape(), &[Some(n), None, Some(3)]).map_err(fail)?;
    let k = directions.shape()[1];
    let casters: Vec<Arc<RayCaster>> = casters.iter().map(|c| Arc::clone(&c.get().inner)).collect();
    let origins = to_vec(&origins);
    let directions = parse_directions(&to_vec(&directions));
    // The closure's own error names the robot: raised below with it in the context.
    let outcome = run_detached(py, context, move || {
        let mut out = vec![0.0; n * k];
        let mut run = || {
            out.par_chunks_mut(k.max(1))
                .zip(casters.par_iter())
                .enumerate()
                .try_for_each(|(i, (row, caster))| {
                    let o = [origins[3 * i], origins[3 * i + 1], origins[3 * i + 2]];
                    caster
                        .cast_many(o, &directions[k * i..k * (i + 1)], max_range, row)
                        .map(|_| ())
                        .map_err(|e| (i, e))
                })
        };
        let result = match crate::batch::step_pool() {
            Some(pool) => pool.install(run),
            None => run(),
        };
        Ok(result.map(|()| out))
    })?;
    let out = outcome
        .map_err(|(i, e)| PyFailure::Core(e).into_pyerr(py, &format!("{context}: robot {i}")))?;
    shaped(py, context, (n, k), out)
}
