//! `envs._core.StateEstimator`: the torso position and velocity from the IMU and the legs
//! (`quadgait::estimator`, a linear Kalman filter over the torso and the four feet).

use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

use quadgait::estimator::{EstimatorConfig, EstimatorInputs, StateEstimator};

use crate::arrays::{PyReadonlyArray1, PyReadonlyArray2};
use crate::{check_finite_nd, check_shape, to_vec, PyFailure};

/// The torso position and velocity [world frame] of one robot, estimated from its IMU and its
/// legs (Bledt et al., *MIT Cheetah 3*, IROS 2018, §IV-B): the accelerometer predicts, and each
/// stance foot's leg kinematics and odometry correct. Orientation and angular rate are the
/// IMU's own; only position and velocity are estimated.
///
/// Args:
///     p0: (3,) starting torso position [m, world]; the robot is assumed at rest.
///     quat_world_body: (4,) torso orientation, quaternion (w, x, y, z), body → world.
///     gyro_body: (3,) angular rate [rad/s, body]. accel_body: (3,) accelerometer's specific
///         force [m/s², body] (+9.81 along z at rest).
///     q: (12,) joint angles [rad]. qd: (12,) joint rates [rad/s].
///     contact: 4 booleans, FL, FR, HL, HR: which feet are in stance (the gait's plan).
///     ground_normal: (4, 3) the ground's unit normal under each foot [world] (keyword; default
///         world z): a stance foot rolls about its contact point, one radius along it.
///     ground_z: (4,) height of each foot's centre when it stands on the ground [m, world]:
///         the ground under it plus the foot radius along the normal (``h + r / n_z``).
///     accel_sigma … height_sigma: the filter's noise standard deviations (see
///         ``quadgait::estimator::EstimatorConfig``), each in [1e-6, 1e3].
///     slip_speed: slip rejection [m/s] in [1e-6, 1e3] (None, the default: off): a stance
///         leg whose odometry differs from the predicted torso velocity by more than this is
///         left out of that step's update, unless every stance leg does.
#[pyclass(name = "StateEstimator", module = "envs._core", unsendable)]
pub(crate) struct PyStateEstimator {
    inner: StateEstimator,
}

/// Reads a 1-D float array of length `N` named `name`, finite.
fn fixed<const N: usize>(
    name: &str,
    array: &PyReadonlyArray1<'_, f64>,
) -> Result<[f64; N], PyFailure> {
    check_shape(name, array.shape(), &[Some(N)])?;
    let v = to_vec(array);
    check_finite_nd(name, &v, &[N])?;
    let mut out = [0.0; N];
    out.copy_from_slice(&v);
    Ok(out)
}

/// The (4, 3) normals, world z without them.
fn normals(ground_normal: Option<&PyReadonlyArray2<'_, f64>>) -> Result<[[f64; 3]; 4], PyFailure> {
    let Some(array) = ground_normal else {
        return Ok([[0.0, 0.0, 1.0]; 4]);
    };
    check_shape("ground_normal", array.shape(), &[Some(4), Some(3)])?;
    let v = to_vec(array);
    check_finite_nd("ground_normal", &v, &[4, 3])?;
    Ok([0, 1, 2, 3].map(|i| [v[3 * i], v[3 * i + 1], v[3 * i + 2]]))
}

/// The readings of one step, checked (shape errors name the argument and both shapes).
#[allow(clippy::too_many_arguments)] // reason: one argument per sensor, as in Python
fn inputs(
    quat_world_body: &PyReadonlyArray1<'_, f64>,
    gyro_body: &PyReadonlyArray1<'_, f64>,
    accel_body: &PyReadonlyArray1<'_, f64>,
    q: &PyReadonlyArray1<'_, f64>,
    qd: &PyReadonlyArray1<'_, f64>,
    contact: &[bool],
    ground_z: &PyReadonlyArray1<'_, f64>,
    ground_normal: Option<&PyReadonlyArray2<'_, f64>>,
) -> Result<EstimatorInputs, PyFailure> {
    let contact: [bool; 4] = contact.try_into().map_err(|_| {
        PyFailure::Shape(format!(
            "contact: expected shape (4), got ({})",
            contact.len()
        ))
    })?;
    Ok(EstimatorInputs {
        quat_world_body: fixed("quat_world_body", quat_world_body)?,
        gyro_body: fixed("gyro_body", gyro_body)?,
        accel_body: fixed("accel_body", accel_body)?,
        q: fixed("q", q)?,
        qd: fixed("qd", qd)?,
        contact,
        ground_z: fixed("ground_z", ground_z)?,
        ground_normal: normals(ground_normal)?,
    })
}

#[pymethods]
impl PyStateEstimator {
    #[new]
    #[pyo3(signature = (
        p0, quat_world_body, gyro_body, accel_body, q, qd, contact, ground_z, *,
        ground_normal=None, accel_sigma=0.5, position_sigma=0.01, stance_foot_sigma=0.01, swing_foot_sigma=10.0,
        kinematics_sigma=0.01, velocity_sigma=0.1, height_sigma=0.01, slip_speed=None
    ))]
    #[allow(clippy::too_many_arguments)] // reason: mirrors the Python keyword arguments
    fn new(
        py: Python<'_>,
        p0: PyReadonlyArray1<'_, f64>,
        quat_world_body: PyReadonlyArray1<'_, f64>,
        gyro_body: PyReadonlyArray1<'_, f64>,
        accel_body: PyReadonlyArray1<'_, f64>,
        q: PyReadonlyArray1<'_, f64>,
        qd: PyReadonlyArray1<'_, f64>,
        contact: Vec<bool>,
        ground_z: PyReadonlyArray1<'_, f64>,
        ground_normal: Option<PyReadonlyArray2<'_, f64>>,
        accel_sigma: f64,
        position_sigma: f64,
        stance_foot_sigma: f64,
        swing_foot_sigma: f64,
        kinematics_sigma: f64,
        velocity_sigma: f64,
        height_sigma: f64,
        slip_speed: Option<f64>,
    ) -> PyResult<Self> {
        let context = "StateEstimator";
        let fail = |f: PyFailure| f.into_pyerr(py, context);
        let p0 = fixed::<3>("p0", &p0).map_err(fail)?;
        let readings = inputs(
            &quat_world_body,
            &gyro_body,
            &accel_body,
            &q,
            &qd,
            &contact,
            &ground_z,
            ground_normal.as_ref(),
        )
        .map_err(fail)?;
        let config = EstimatorConfig {
            accel_sigma,
            position_sigma,
            stance_foot_sigma,
            swing_foot_sigma,
            kinematics_sigma,
            velocity_sigma,
            height_sigma,
            slip_speed,
        };
        let inner =
            StateEstimator::new(config, p0, &readings).map_err(|e| fail(PyFailure::Core(e)))?;
        Ok(Self { inner })
    }

    /// One predict-and-correct step over ``dt`` [s] with this step's readings (the arguments
    /// of the constructor, less ``p0``). ShapeError, NonFiniteError or ConfigError (``dt``
    /// outside (0, 0.1] s, a zero quaternion or normal) leave the estimate unchanged.
    #[pyo3(signature = (
        quat_world_body, gyro_body, accel_body, q, qd, contact, ground_z, dt, *,
        ground_normal=None
    ))]
    #[allow(clippy::too_many_arguments)] // reason: one argument per sensor, as in Python
    fn step(
        &mut self,
        py: Python<'_>,
        quat_world_body: PyReadonlyArray1<'_, f64>,
        gyro_body: PyReadonlyArray1<'_, f64>,
        accel_body: PyReadonlyArray1<'_, f64>,
        q: PyReadonlyArray1<'_, f64>,
        qd: PyReadonlyArray1<'_, f64>,
        contact: Vec<bool>,
        ground_z: PyReadonlyArray1<'_, f64>,
        dt: f64,
        ground_normal: Option<PyReadonlyArray2<'_, f64>>,
    ) -> PyResult<()> {
        let context = "StateEstimator.step";
        let fail = |f: PyFailure| f.into_pyerr(py, context);
        let readings = inputs(
            &quat_world_body,
            &gyro_body,
            &accel_body,
            &q,
            &qd,
            &contact,
            &ground_z,
            ground_normal.as_ref(),
        )
        .map_err(fail)?;
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            self.inner.step(&readings, dt)
        }));
        match result {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => Err(fail(PyFailure::Core(e))),
            Err(_) => Err(fail(PyFailure::Panic("panic in the estimator".to_owned()))),
        }
    }

    /// Torso position estimate (3,) [m, world].
    #[getter]
    fn position<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.position().to_vec().into_pyarray(py)
    }

    /// Torso velocity estimate (3,) [m/s, world].
    #[getter]
    fn velocity<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.velocity().to_vec().into_pyarray(py)
    }

    /// Foot position estimates (4, 3) [m, world], FL, FR, HL, HR.
    #[getter]
    fn feet<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let flat: Vec<f64> = self.inner.feet().iter().flatten().copied().collect();
        flat.into_pyarray(py).reshape([4, 3])
    }
}
