//! The Python module `envs._core`: a thin binding of the quadgait core.
//!
//! Every function here does four things only: read numpy inputs, check their shapes and
//! values (naming the expected shape in the error), run the Rust computation with the GIL
//! released, and map the core's errors onto the project's Python exceptions (defined once, in
//! `envs/errors.py`). A Rust panic is caught and raised as `envs.errors.NativeError`; it never
//! crosses into Python as a crash.

use std::panic::{catch_unwind, AssertUnwindSafe};

use nalgebra::Vector3;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyArray4, PyUntypedArrayMethods};

use crate::arrays::{PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use rayon::prelude::*;

use quadgait::{kinematics, robot, Error, Leg, SpotGeometry};

mod arrays;
mod batch;
mod controller;
mod estimator;
mod mujoco_sim;
mod raycast;
mod selector;

/// An error raised to Python: the name of the class in `envs.errors`, its message and, for
/// `UnreachableError`, its keyword attributes.
pub(crate) enum PyFailure {
    Core(Error),
    Shape(String),
    NonFinite(String),
    Panic(String),
}

impl From<Error> for PyFailure {
    fn from(e: Error) -> Self {
        PyFailure::Core(e)
    }
}

impl PyFailure {
    pub(crate) fn into_pyerr(self, py: Python<'_>, context: &str) -> PyErr {
        match raise(py, self, context) {
            Ok(err) | Err(err) => err,
        }
    }
}

/// Builds the Python exception for `failure`; an error while importing `envs.errors` itself is
/// returned as is (it already describes what went wrong).
fn raise(py: Python<'_>, failure: PyFailure, context: &str) -> PyResult<PyErr> {
    let errors = py.import("envs.errors")?;
    let (class, message, kwargs) = match failure {
        PyFailure::Shape(message) => ("ShapeError", message, None),
        PyFailure::NonFinite(message) => ("NonFiniteError", format!("{context}: {message}"), None),
        PyFailure::Panic(message) => (
            "NativeError",
            format!("{context}: internal error in the native core (please report): {message}"),
            None,
        ),
        PyFailure::Core(error) => {
            let message = format!("{context}: {error}");
            match error {
                Error::Unreachable {
                    leg,
                    target,
                    reach_min,
                    reach_max,
                    ..
                } => {
                    let kwargs = PyDict::new(py);
                    kwargs.set_item("leg", leg.name())?;
                    kwargs.set_item("target", PyTuple::new(py, target)?)?;
                    kwargs.set_item("reach", (reach_min, reach_max))?;
                    ("UnreachableError", message, Some(kwargs))
                }
                Error::NonFinite { .. } => ("NonFiniteError", message, None),
                Error::InvalidConfig { .. } => ("ConfigError", message, None),
                Error::Shape { .. } => ("ShapeError", message, None),
                Error::Policy { .. } => ("PolicyError", message, None),
                _ => ("NativeError", message, None),
            }
        }
    };
    let instance = errors.getattr(class)?.call((message,), kwargs.as_ref())?;
    Ok(PyErr::from_value(instance))
}

/// Runs `work` with the GIL released, catching panics, and maps failures to Python exceptions.
pub(crate) fn run_detached<T: Send>(
    py: Python<'_>,
    context: &str,
    work: impl FnOnce() -> Result<T, PyFailure> + Send,
) -> PyResult<T> {
    let outcome = py.detach(|| catch_unwind(AssertUnwindSafe(work)));
    match outcome {
        Ok(Ok(value)) => Ok(value),
        Ok(Err(failure)) => Err(failure.into_pyerr(py, context)),
        Err(payload) => {
            let message = payload
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "panic".to_owned());
            Err(PyFailure::Panic(message).into_pyerr(py, context))
        }
    }
}

/// Checks that `shape` equals `expected` (`None` = any size) and returns a message naming both.
pub(crate) fn check_shape(
    name: &str,
    shape: &[usize],
    expected: &[Option<usize>],
) -> Result<(), PyFailure> {
    let matches = shape.len() == expected.len()
        && shape
            .iter()
            .zip(expected)
            .all(|(&s, e)| e.is_none_or(|e| e == s));
    if matches {
        return Ok(());
    }
    let want: Vec<String> = expected
        .iter()
        .map(|e| e.map_or_else(|| "N".to_owned(), |v| v.to_string()))
        .collect();
    let got: Vec<String> = shape.iter().map(ToString::to_string).collect();
    Err(PyFailure::Shape(format!(
        "{name}: expected shape ({}), got ({})",
        want.join(", "),
        got.join(", ")
    )))
}

/// Fails with `NonFiniteError` naming the multi-dimensional index of the first NaN/inf in `data`
/// (C order, shape `shape`).
pub(crate) fn check_finite_nd(name: &str, data: &[f64], shape: &[usize]) -> Result<(), PyFailure> {
    let Some(flat) = data.iter().position(|v| !v.is_finite()) else {
        return Ok(());
    };
    let mut index = Vec::with_capacity(shape.len());
    let mut rest = flat;
    for &dim in shape.iter().rev() {
        index.push((rest % dim.max(1)).to_string());
        rest /= dim.max(1);
    }
    index.reverse();
    Err(PyFailure::NonFinite(format!(
        "{name}[{}] must be finite, got {}",
        index.join(", "),
        data[flat]
    )))
}

/// Reads a C-contiguous copy of a float array's data.
pub(crate) fn to_vec<T: numpy::Element + Copy, D: numpy::ndarray::Dimension>(
    array: &numpy::PyReadonlyArray<'_, T, D>,
) -> Vec<T> {
    array.as_array().iter().copied().collect()
}

fn leg_angles(q: &[f64], leg: Leg) -> [f64; 3] {
    let i = 3 * leg.index();
    [q[i], q[i + 1], q[i + 2]]
}

/// Maps each row of a `(N, 12)` joint-angle array to `width` outputs with `per_leg` (called per
/// leg with that leg's angles and its `width / 4` output slots), in parallel with the GIL
/// released. Returns `N` and the outputs, row-major.
fn map_joint_rows(
    py: Python<'_>,
    context: &str,
    q: &PyReadonlyArray2<'_, f64>,
    width: usize,
    per_leg: impl Fn(Leg, [f64; 3], &mut [f64]) + Sync + Send,
) -> PyResult<(usize, Vec<f64>)> {
    check_shape("q", q.shape(), &[None, Some(12)]).map_err(|f| f.into_pyerr(py, context))?;
    let n = q.shape()[0];
    let q = to_vec(q);
    let out = run_detached(py, context, move || {
        check_finite_nd("q", &q, &[n, 12])?;
        let mut out = vec![0.0; n * width];
        let slot = width / 4;
        out.par_chunks_mut(width)
            .zip(q.par_chunks(12))
            .for_each(|(o, qi)| {
                for leg in Leg::ALL {
                    let k = leg.index();
                    per_leg(leg, leg_angles(qi, leg), &mut o[slot * k..slot * (k + 1)]);
                }
            });
        Ok(out)
    })?;
    Ok((n, out))
}

/// Foot-centre positions in the body frame for a batch of joint configurations.
///
/// Args:
///     q: joint angles, shape (N, 12), legs FL, FR, HL, HR × (hx, hy, kn) [rad].
///
/// Returns:
///     foot positions, shape (N, 4, 3) [m], body frame.
#[pyfunction]
fn forward_kinematics<'py>(
    py: Python<'py>,
    q: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let geometry = SpotGeometry::default();
    let (n, out) = map_joint_rows(py, "forward_kinematics", &q, 12, |leg, angles, o| {
        o.copy_from_slice(kinematics::foot_position(&geometry, leg, angles).as_slice());
    })?;
    shaped(py, "forward_kinematics", (n, 4, 3), out)
}

/// Foot Jacobians ∂p_foot_body/∂q per leg for a batch of joint configurations.
///
/// Args:
///     q: joint angles, shape (N, 12) [rad].
///
/// Returns:
///     Jacobians, shape (N, 4, 3, 3): `[n, leg, i, j]` = ∂p_i/∂q_j of that leg's joints
///     j = (hx, hy, kn) [m/rad], body frame.
#[pyfunction]
fn foot_jacobians<'py>(
    py: Python<'py>,
    q: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyArray4<f64>>> {
    let context = "foot_jacobians";
    let geometry = SpotGeometry::default();
    let (n, out) = map_joint_rows(py, context, &q, 36, |leg, angles, o| {
        let jac = kinematics::foot_jacobian(&geometry, leg, angles);
        for r in 0..3 {
            for c in 0..3 {
                o[3 * r + c] = jac[(r, c)];
            }
        }
    })?;
    shaped(py, context, (n, 4, 3, 3), out)
}

/// Closed-form inverse kinematics (knee-backward, foot-below-hip branch) for a batch of foot
/// targets.
///
/// Args:
///     p_foot_body: foot-centre targets, shape (N, 4, 3) [m], body frame.
///
/// Returns:
///     joint angles, shape (N, 12) [rad].
///
/// Raises:
///     UnreachableError: a target is outside its leg's workspace (the first one found; the
///         message names the batch index and the leg).
#[pyfunction]
fn inverse_kinematics<'py>(
    py: Python<'py>,
    p_foot_body: PyReadonlyArray3<'py, f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let context = "inverse_kinematics";
    check_shape(
        "p_foot_body",
        p_foot_body.shape(),
        &[None, Some(4), Some(3)],
    )
    .map_err(|f| f.into_pyerr(py, context))?;
    let n = p_foot_body.shape()[0];
    let p = to_vec(&p_foot_body);
    let result = py.detach(|| {
        catch_unwind(AssertUnwindSafe(|| {
            check_finite_nd("p_foot_body", &p, &[n, 4, 3]).map_err(|e| (0, e))?;
            let geometry = SpotGeometry::default();
            let mut out = vec![0.0; n * 12];
            out.par_chunks_mut(12)
                .zip(p.par_chunks(12))
                .enumerate()
                .try_for_each(|(i, (o, pi))| {
                    for leg in Leg::ALL {
                        let k = 3 * leg.index();
                        let target = Vector3::new(pi[k], pi[k + 1], pi[k + 2]);
                        let angles = kinematics::inverse_kinematics(&geometry, leg, target)
                            .map_err(|e| (i, PyFailure::Core(e)))?;
                        o[k..k + 3].copy_from_slice(&angles);
                    }
                    Ok(())
                })?;
            Ok::<_, (usize, PyFailure)>(out)
        }))
    });
    let out = match result {
        Ok(Ok(out)) => out,
        Ok(Err((i, failure))) => {
            let context = match failure {
                PyFailure::Core(_) => format!("{context}: batch index {i}"),
                _ => context.to_owned(),
            };
            return Err(failure.into_pyerr(py, &context));
        }
        Err(_) => return Err(PyFailure::Panic("panic".to_owned()).into_pyerr(py, context)),
    };
    shaped(py, context, (n, 12), out)
}

/// Joint torque limits of the Spot SDK for a batch of joint configurations.
///
/// Args:
///     q: joint angles, shape (N, 12) [rad].
///
/// Returns:
///     limits, shape (N, 12) [N·m]: 44.9 for the hips, the knee's angle-dependent limit.
#[pyfunction]
fn torque_limits<'py>(
    py: Python<'py>,
    q: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let context = "torque_limits";
    let (n, out) = map_joint_rows(py, context, &q, 12, |_, angles, o| {
        o.copy_from_slice(&robot::leg_torque_limits(angles[2]));
    })?;
    shaped(py, context, (n, 12), out)
}

/// The knee torque limit [N·m] at each knee angle of `q_knee` (shape (N,), [rad]).
#[pyfunction]
fn knee_torque_limit<'py>(
    py: Python<'py>,
    q_knee: PyReadonlyArray1<'py, f64>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let out: Vec<f64> = q_knee
        .as_array()
        .iter()
        .map(|&q| robot::knee_torque_limit(q))
        .collect();
    Ok(out.into_pyarray(py))
}

/// Joint ranges, shape (12, 2) [rad]: `(min, max)` per joint, legs FL, FR, HL, HR × (hx, hy, kn).
#[pyfunction]
fn joint_ranges(py: Python<'_>) -> PyResult<Bound<'_, PyArray2<f64>>> {
    let mut out = Vec::with_capacity(24);
    for leg in Leg::ALL {
        for joint in 0..3 {
            let (lo, hi) = robot::joint_range(leg, joint);
            out.extend([lo, hi]);
        }
    }
    shaped(py, "joint_ranges", (12, 2), out)
}

/// The leg geometry the core uses, as a dict of floats [m] (see `quadgait::SpotGeometry`).
#[pyfunction]
fn geometry(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let g = SpotGeometry::default();
    let d = PyDict::new(py);
    d.set_item("hip_x", g.hip_x)?;
    d.set_item("hip_y", g.hip_y)?;
    d.set_item("hip_to_pitch_y", g.hip_to_pitch_y)?;
    d.set_item("upper_leg", (g.upper_leg[0], g.upper_leg[1]))?;
    d.set_item("lower_leg", (g.lower_leg[0], g.lower_leg[1]))?;
    d.set_item("foot_radius", g.foot_radius)?;
    d.set_item("reach", g.reach())?;
    Ok(d)
}

/// `data` (row-major) as a numpy array of `shape`; a length mismatch is a bug in this module.
pub(crate) fn shaped<'py, D: numpy::ndarray::Dimension>(
    py: Python<'py>,
    context: &str,
    shape: impl numpy::ndarray::ShapeBuilder<Dim = D>,
    data: Vec<f64>,
) -> PyResult<Bound<'py, numpy::PyArray<f64, D>>> {
    let array = numpy::ndarray::Array::from_shape_vec(shape, data)
        .map_err(|e| PyFailure::Panic(e.to_string()).into_pyerr(py, context))?;
    Ok(array.into_pyarray(py))
}

/// The composite rigid body of the robot at joint angles `q`.
///
/// Args:
///     link_masses (13,), link_coms (13, 3), link_inertias (13, 3, 3): as for `Controller`.
///     q: (12,) joint angles [rad].
///
/// Returns:
///     (mass [kg], centre of mass (3,) [m, body frame], inertia about it (3, 3) [kg·m², body axes]).
#[pyfunction]
#[allow(clippy::type_complexity)] // reason: a plain Python tuple of arrays
fn composite_body<'py>(
    py: Python<'py>,
    link_masses: PyReadonlyArray1<'py, f64>,
    link_coms: PyReadonlyArray2<'py, f64>,
    link_inertias: PyReadonlyArray3<'py, f64>,
    q: PyReadonlyArray1<'py, f64>,
) -> PyResult<(f64, Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>)> {
    let context = "composite_body";
    let fail = |f: PyFailure| f.into_pyerr(py, context);
    let mass = controller::parse_mass(&link_masses, &link_coms, &link_inertias).map_err(fail)?;
    check_shape("q", q.shape(), &[Some(12)]).map_err(fail)?;
    let q = to_vec(&q);
    check_finite_nd("q", &q, &[12]).map_err(fail)?;
    let mut qa = [0.0; 12];
    qa.copy_from_slice(&q);
    let body = mass.composite(&SpotGeometry::default(), &qa);
    let inertia: Vec<f64> = (0..3)
        .flat_map(|r| (0..3).map(move |c| (r, c)))
        .map(|(r, c)| body.inertia_body[(r, c)])
        .collect();
    Ok((
        body.mass,
        body.com_body.as_slice().to_vec().into_pyarray(py),
        shaped(py, context, (3, 3), inertia)?,
    ))
}

/// Terrain height [m] (N,) and unit normal (N, 3) at points `xy` (N, 2), computed by the Rust
/// controller's terrain map (the twin of `envs.terrain.Terrain.height_and_normal`, clamping
/// points outside the grid to its edge).
#[pyfunction]
#[pyo3(signature = (heights, origin, spacing, box_centers, box_half_sizes, xy))]
fn terrain_height_and_normal<'py>(
    py: Python<'py>,
    heights: PyReadonlyArray2<'py, f64>,
    origin: (f64, f64),
    spacing: (f64, f64),
    box_centers: PyReadonlyArray2<'py, f64>,
    box_half_sizes: PyReadonlyArray2<'py, f64>,
    xy: PyReadonlyArray2<'py, f64>,
) -> PyResult<controller::HeightsAndNormals<'py>> {
    let context = "terrain_height_and_normal";
    let fail = |f: PyFailure| f.into_pyerr(py, context);
    let map = controller::parse_terrain(
        &heights,
        origin,
        spacing,
        Some(&box_centers),
        Some(&box_half_sizes),
    )
    .map_err(fail)?;
    controller::heights_and_normals(py, context, "xy", &map, &xy)
}

/// The native core of quadgait (Rust). See the `quadgait` crate for the algorithms.
/// The observation entries' names (index order) of layout ``version`` for the action set
/// ``gaits`` and (version 1) the terrain ``strip`` distances [m]
/// (``quadgait::observation::ObservationLayout``).
#[pyfunction]
#[pyo3(signature = (gaits, strip, version=1))]
fn observation_names(
    py: Python<'_>,
    gaits: Vec<String>,
    strip: Vec<f64>,
    version: u32,
) -> PyResult<Vec<String>> {
    Ok(batch::observation_layout(py, &gaits, strip, version, "observation_names")?.names())
}

/// The observation's groups of entries of layout ``version``, in index order: ``(index,
/// meaning, unit, frame)`` with the indices written for K gaits (the docstring table of
/// ``envs.gait_env``).
#[pyfunction]
#[pyo3(signature = (version=1))]
fn observation_groups(
    py: Python<'_>,
    version: u32,
) -> PyResult<Vec<(&'static str, &'static str, &'static str, &'static str)>> {
    use quadgait::observation::{OBSERVATION_GROUPS, OBSERVATION_GROUPS_V2};
    let groups: &[quadgait::observation::ObservationGroup] = match version {
        1 => &OBSERVATION_GROUPS,
        2 => &OBSERVATION_GROUPS_V2,
        _ => {
            let e = quadgait::Error::InvalidConfig {
                field: "observation_version",
                reason: format!("layout version {version} is not one this build knows (1, 2)"),
            };
            return Err(PyFailure::Core(e).into_pyerr(py, "observation_groups"));
        }
    };
    Ok(groups
        .iter()
        .map(|g| (g.index, g.meaning, g.unit, g.frame))
        .collect())
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(forward_kinematics, m)?)?;
    m.add_function(wrap_pyfunction!(foot_jacobians, m)?)?;
    m.add_function(wrap_pyfunction!(inverse_kinematics, m)?)?;
    m.add_function(wrap_pyfunction!(torque_limits, m)?)?;
    m.add_function(wrap_pyfunction!(knee_torque_limit, m)?)?;
    m.add_function(wrap_pyfunction!(joint_ranges, m)?)?;
    m.add_function(wrap_pyfunction!(geometry, m)?)?;
    m.add_function(wrap_pyfunction!(composite_body, m)?)?;
    m.add_function(wrap_pyfunction!(terrain_height_and_normal, m)?)?;
    m.add_function(wrap_pyfunction!(observation_names, m)?)?;
    m.add_function(wrap_pyfunction!(observation_groups, m)?)?;
    m.add(
        "OBSERVATION_LAYOUT_VERSION",
        quadgait::observation::OBSERVATION_LAYOUT_VERSION,
    )?;
    m.add_class::<controller::PyController>()?;
    m.add_class::<estimator::PyStateEstimator>()?;
    m.add_class::<batch::PyBatchController>()?;
    m.add_class::<raycast::PyRayCaster>()?;
    m.add_function(wrap_pyfunction!(raycast::cast_rays, m)?)?;
    m.add_class::<selector::PyStallTimer>()?;
    m.add_class::<selector::PySlopeSelector>()?;
    m.add_class::<selector::PySelector>()?;
    m.add_class::<selector::PyMlpPolicy>()?;
    m.add(
        "MPC_RECORD_MAGIC",
        pyo3::types::PyBytes::new(m.py(), quadgait::mpc::record::MAGIC),
    )?;
    m.add(
        "MPC_BACKENDS",
        quadgait::mpc::MpcBackend::ALL.map(|b| b.name()).to_vec(),
    )?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("RUSTC_VERSION", env!("QUADGAIT_RUSTC_VERSION"))?;
    Ok(())
}
