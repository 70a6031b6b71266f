//! `envs._core.BatchController`: N controllers stepped in parallel (rayon) with the GIL released.

use std::panic::{catch_unwind, AssertUnwindSafe};

use numpy::PyUntypedArrayMethods;
use numpy::{IntoPyArray, PyArray1, PyArray2};
use numpy::{PyArrayMethods, PyReadwriteArray1, PyReadwriteArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;

use quadgait::control::{Controller, ControllerConfig};
use quadgait::estimator::EstimatorConfig;
use quadgait::gait::Gait;
use quadgait::inertia::MassProperties;
use quadgait::measured::{sensed_contact, MeasuredState, TrueState, NOISE_COLUMNS};
use quadgait::observation::{BaseMeasurement, ObservationBuilder, ObservationLayout};
use quadgait::state::{Command, RobotState};

use crate::arrays::{PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use crate::controller::{
    controller_config, parse_mass, parse_origin, parse_points, terrain_or_flat, ConfigArgs, MapArgs,
};
use crate::mujoco_sim::{MjSim, MjStep};
use crate::{check_shape, to_vec, PyFailure};

/// What `step` returns: torques (N, 12) and per-environment health (N,).
type TorquesAndOk<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<bool>>);
/// What `read_state` returns: qpos (N, 19) and qvel (N, 18).
type StateArrays<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>);

/// What an environment's robot has done since its reset, tallied every step in `step`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Tally {
    /// Positive mechanical work of the joint torques, Σ max(τ·q̇, 0)·dt [J].
    positive_work_j: f64,
    /// ∫ Σ τ² dt [N²·m²·s] (the Joule-loss term of a power model, before its coefficient).
    torque_sq_s: f64,
    /// Latched: a fall sensor read > 0, the torso tipped past the fall tilt, or the state was
    /// bad. Work stops being tallied from then on.
    fallen: bool,
}

/// Why an environment's controller stopped; its torques are zero from then until its reset.
#[derive(Debug, Clone, PartialEq)]
enum Health {
    Ok,
    Failed(String),
}

/// The controllers of N simulated robots, one per environment, each on its own terrain.
///
/// ``step`` computes every robot's torques in one call, in parallel across robots, with the GIL
/// released. A robot whose state is bad (NaN/inf, wrong for the model) or whose controller
/// fails gets zero torques and ``ok[i] = False`` from then on, with the reason in
/// ``failure(i)``, until ``reset(i, ...)``; the other robots are not affected.
///
/// Args:
///     link_masses, link_coms, link_inertias: the 13 link inertials (see ``Controller``).
///     num_envs: N ≥ 1.
///     mpc_hz, horizon, sim_dt, mu, swing_height, reference, track_position, friction_faces,
///     mpc_tolerance, trot_duty, foothold_search, swing_feedforward, reach_for_ground,
///     mpc_backend, map, map_resolution, map_sigma, map_process_noise: as ``Controller``
///         (each ``reset`` gives the perceived map's prior height).
///     fall_sensors: columns of ``sensordata`` (given to ``step``) whose reading > 0 means a
///         fall (the torso and knee touch sensors); None: no sensor test.
///     fall_tilt_deg: the torso's tilt from upright beyond which the robot has fallen [deg].
///     estimate_state: in ``advance``, each controller reads the state as a robot would: the
///         sensors with the noise ``advance`` is given, the torso's position and velocity from
///         a state estimator (``StateEstimator``) fed the accelerometer at ``accel_sensor``
///         (the first of its 3 columns of ``sensordata``), the planned contacts and the
///         controller's own map; ``slip_speed`` is the estimator's slip rejection [m/s] (None:
///         off). The falls and the work are tallied on the simulator's state.
///     contact_sensors: with ``estimate_state``, each foot's first column of its contact
///         sensor ``[n, fx, fy, fz]`` in ``sensordata`` (4 feet, the controller's leg order):
///         a planned stance foot counts as one only while its sensor reads touch
///         (``quadgait::measured::sensed_contact``); None: the plan alone.
///     stagger: spread the robots' periodic MPC solves over the MPC period (robot i's solves
///         come i mod k steps earlier, k the physics steps per MPC period). Off by default: it
///         made no difference beyond the noise, measured with 16 robots on 2 cores (``quadgait
///         bench env --profile fast``: 17.5k robot-steps/s staggered, 17.3k synchronized, with
///         ``advance``; 12.4k and 12.5k with one ``step`` per physics step). ``advance`` runs
///         each robot's steps in one task, so the solves' timing only moves work within it.
#[pyclass(name = "BatchController", module = "envs._core")]
pub(crate) struct PyBatchController {
    mass: MassProperties,
    config: ControllerConfig,
    stagger: bool,
    envs: Vec<Option<Controller>>,
    health: Vec<Health>,
    tallies: Vec<Tally>,
    fall_sensors: Vec<usize>,
    /// cos(fall tilt): the torso's up vector below this z component is a fall.
    fall_up_z: f64,
    /// Each robot's MuJoCo simulation, for `advance` (see `attach`).
    sims: Vec<Option<MjSim>>,
    /// MuJoCo's `mj_step`, for `advance` (see `set_mj_step`).
    mj_step: Option<MjStep>,
    /// Each robot's observation builder (see `set_observation`); empty until set.
    observers: Vec<ObservationBuilder>,
    /// With ``estimate_state``: what each robot's controller reads (noisy sensors, the
    /// estimator's torso position and velocity); None otherwise.
    measured: Vec<Option<MeasuredState>>,
    /// First column of the accelerometer (``imu_accel``) in each robot's sensor readings.
    accel_sensor: Option<usize>,
    /// First column of each foot's contact sensor (``[n, fx, fy, fz]``), if read.
    contact_sensors: Option<[usize; 4]>,
}

/// The observation layout of `version` over `gaits` (names) and (version 1) `strip` [m],
/// errors raised for `context`.
pub(crate) fn observation_layout(
    py: Python<'_>,
    gaits: &[String],
    strip: Vec<f64>,
    version: u32,
    context: &str,
) -> PyResult<ObservationLayout> {
    let fail = |e: quadgait::Error| PyFailure::Core(e).into_pyerr(py, context);
    let gaits = gaits
        .iter()
        .map(|g| g.parse())
        .collect::<Result<Vec<Gait>, _>>()
        .map_err(fail)?;
    ObservationLayout::for_version(version, gaits, strip).map_err(fail)
}

/// The threads `BatchController.step` runs on: the first caller's thread (Python's main
/// thread, in practice) plus one worker per remaining core.
///
/// Why not rayon's global pool: a call from a thread outside the pool hands the work to the
/// pool's threads and sleeps until they finish, so every physics step pays two thread
/// hand-offs (to the pool and back) and leaves the calling thread idle. With the caller a
/// worker of the pool it computes its share itself and only the other workers are woken.
/// A second pool cannot claim the same thread, so there is one, shared by every
/// `BatchController` of the process; calls from other threads still work (they hand off).
/// None if no pool could be built: `step` then runs on rayon's global pool.
pub(crate) fn step_pool() -> Option<&'static rayon::ThreadPool> {
    static POOL: std::sync::OnceLock<Option<rayon::ThreadPool>> = std::sync::OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .use_current_thread()
            .build()
            .or_else(|_| rayon::ThreadPoolBuilder::new().build())
            .ok()
    })
    .as_ref()
}

/// z component of the torso's up vector for the MuJoCo quaternion (w, x, y, z); a
/// non-normalised quaternion is normalised (MuJoCo's own quaternions are).
fn torso_up_z(quat: &[f64]) -> f64 {
    let (w, x, y, z) = (quat[0], quat[1], quat[2], quat[3]);
    let norm_sq = w * w + x * x + y * y + z * z;
    (w * w - x * x - y * y + z * z) / norm_sq
}

/// Whether any of the fall sensors' `columns` of one robot's sensor `readings` reads contact.
fn touching(columns: &[usize], readings: &[f64]) -> bool {
    columns.iter().any(|&c| readings[c] > 0.0)
}

/// One robot's inputs to a control step.
struct Robot<'a> {
    /// MuJoCo qpos (19) and qvel (18): the simulator's (the falls and the work are tallied on
    /// them).
    qpos: &'a [f64],
    qvel: &'a [f64],
    /// What the controller reads: the same, or with ``estimate_state`` the measured state.
    read_qpos: &'a [f64],
    read_qvel: &'a [f64],
    /// Whether a fall sensor reads contact.
    touching: bool,
}

/// One control step of one robot: its torques (zero for a robot whose controller has failed or
/// that was never reset), its health updated, and its work and falls tallied.
fn control_one(
    controller: Option<&mut Controller>,
    health: &mut Health,
    tally: &mut Tally,
    robot: &Robot<'_>,
    command: &[f64],
    fall_up_z: f64,
    dt: f64,
) -> [f64; 12] {
    let Some(controller) = controller else {
        *health = Health::Failed("not reset".to_owned());
        return [0.0; 12];
    };
    if *health != Health::Ok {
        tally.fallen = true;
        return [0.0; 12];
    }
    let command = Command {
        vx: command[0],
        vy: command[1],
        yaw_rate: command[2],
        height: command[3],
    };
    let result = catch_unwind(AssertUnwindSafe(|| {
        let state = RobotState::from_mujoco(robot.read_qpos, robot.read_qvel)?;
        controller.step(&state, &command)
    }));
    let tau = match result {
        Ok(Ok(t)) => t,
        Ok(Err(e)) => {
            *health = Health::Failed(e.to_string());
            [0.0; 12]
        }
        Err(_) => {
            *health = Health::Failed("panic in the controller".to_owned());
            [0.0; 12]
        }
    };
    tally.fallen |=
        *health != Health::Ok || robot.touching || torso_up_z(&robot.qpos[3..7]) < fall_up_z;
    if !tally.fallen {
        for (t, v) in tau.iter().zip(&robot.qvel[6..18]) {
            tally.positive_work_j += (t * v).max(0.0) * dt;
            tally.torque_sq_s += t * t * dt;
        }
    }
    tau
}

fn gait_of(py: Python<'_>, name: &str, context: &str) -> PyResult<Gait> {
    name.parse()
        .map_err(|e: quadgait::Error| PyFailure::Core(e).into_pyerr(py, context))
}

impl PyBatchController {
    fn index(&self, py: Python<'_>, i: usize, context: &str) -> PyResult<usize> {
        if i < self.envs.len() {
            Ok(i)
        } else {
            Err(PyFailure::Shape(format!(
                "environment index {i} out of range for {} environments",
                self.envs.len()
            ))
            .into_pyerr(py, context))
        }
    }

    fn controller(&self, py: Python<'_>, i: usize, context: &str) -> PyResult<&Controller> {
        let i = self.index(py, i, context)?;
        self.envs[i].as_ref().ok_or_else(|| {
            PyFailure::Shape(format!("environment {i} has not been reset yet"))
                .into_pyerr(py, context)
        })
    }
}

#[pymethods]
impl PyBatchController {
    #[new]
    #[pyo3(signature = (
        link_masses, link_coms, link_inertias, num_envs, *, mpc_hz=30.0, horizon=10,
        sim_dt=0.002, mu=0.6, swing_height=0.10, reference="terrain_height",
        track_position=false, stagger=false, friction_faces=4, mpc_tolerance=1e-5,
        trot_duty=0.6, foothold_search=0.0, swing_feedforward=true, reach_for_ground=true,
        fall_sensors=None,
        fall_tilt_deg=60.0, mpc_backend="condensed", map="exact", map_resolution=0.02,
        map_sigma=0.02, map_process_noise=0.003, estimate_state=false, accel_sensor=None,
        slip_speed=None, contact_sensors=None
    ))]
    #[allow(clippy::too_many_arguments)] // reason: mirrors the Python keyword arguments
    fn new(
        py: Python<'_>,
        link_masses: PyReadonlyArray1<'_, f64>,
        link_coms: PyReadonlyArray2<'_, f64>,
        link_inertias: PyReadonlyArray3<'_, f64>,
        num_envs: usize,
        mpc_hz: f64,
        horizon: usize,
        sim_dt: f64,
        mu: f64,
        swing_height: f64,
        reference: &str,
        track_position: bool,
        stagger: bool,
        friction_faces: usize,
        mpc_tolerance: f64,
        trot_duty: f64,
        foothold_search: f64,
        swing_feedforward: bool,
        reach_for_ground: bool,
        fall_sensors: Option<Vec<usize>>,
        fall_tilt_deg: f64,
        mpc_backend: &str,
        map: &str,
        map_resolution: f64,
        map_sigma: f64,
        map_process_noise: f64,
        estimate_state: bool,
        accel_sensor: Option<usize>,
        slip_speed: Option<f64>,
        contact_sensors: Option<Vec<usize>>,
    ) -> PyResult<Self> {
        let fail = |f: PyFailure| f.into_pyerr(py, "BatchController");
        let contact_sensors = contact_sensors
            .map(|c| {
                <[usize; 4]>::try_from(c.as_slice()).map_err(|_| {
                    fail(PyFailure::Shape(format!(
                        "contact_sensors must name 4 columns (one per foot), got {}",
                        c.len()
                    )))
                })
            })
            .transpose()?;
        if estimate_state && accel_sensor.is_none() {
            return Err(fail(
                quadgait::Error::InvalidConfig {
                    field: "accel_sensor",
                    reason: "estimate_state needs the accelerometer's sensor column".to_owned(),
                }
                .into(),
            ));
        }
        let measured = if estimate_state {
            let config = EstimatorConfig {
                slip_speed,
                ..EstimatorConfig::default()
            };
            let one = MeasuredState::new(config).map_err(|e| fail(e.into()))?;
            vec![Some(one); num_envs]
        } else {
            vec![None; num_envs]
        };
        if num_envs == 0 || num_envs > 4096 {
            return Err(fail(
                quadgait::Error::InvalidConfig {
                    field: "num_envs",
                    reason: format!("must be in [1, 4096], got {num_envs}"),
                }
                .into(),
            ));
        }
        if !(fall_tilt_deg > 0.0 && fall_tilt_deg <= 180.0) {
            return Err(fail(
                quadgait::Error::InvalidConfig {
                    field: "fall_tilt_deg",
                    reason: format!("must be in (0, 180] degrees, got {fall_tilt_deg}"),
                }
                .into(),
            ));
        }
        let mass = parse_mass(&link_masses, &link_coms, &link_inertias).map_err(fail)?;
        let config = controller_config(&ConfigArgs {
            mpc_hz,
            horizon,
            sim_dt,
            mu,
            swing_height,
            q_weights: None,
            r_weight: None,
            reference,
            reference_sine: (0.0, 1.0, 0.0),
            track_position,
            transition_min_margin: ControllerConfig::default().transition_min_margin,
            transition_max_delay_s: ControllerConfig::default().transition_max_delay_s,
            friction_faces,
            mpc_tolerance,
            mpc_backend,
            trot_duty,
            foothold_search,
            swing_feedforward,
            reach_for_ground,
            latency_compensation_s: 0.0,
            friction_estimate: false,
            map: MapArgs {
                kind: map,
                resolution: map_resolution,
                sigma: map_sigma,
                process_noise: map_process_noise,
                prior_height: 0.0,
            },
        })
        .map_err(fail)?;
        Ok(Self {
            mass,
            config,
            stagger,
            envs: (0..num_envs).map(|_| None).collect(),
            health: vec![Health::Ok; num_envs],
            tallies: vec![Tally::default(); num_envs],
            fall_sensors: fall_sensors.unwrap_or_default(),
            fall_up_z: fall_tilt_deg.to_radians().cos(),
            sims: (0..num_envs).map(|_| None).collect(),
            mj_step: None,
            observers: Vec::new(),
            measured,
            accel_sensor,
            contact_sensors,
        })
    }

    /// Number of environments.
    #[getter]
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// A fresh controller for environment ``i`` on the terrain grid ``heights`` (rows along
    /// +y; None: flat ground) with its boxes, starting in ``gait``; a perceived map
    /// (``map="perceived"``) covers the grid's extent, its unobserved vertices at
    /// ``map_prior_height`` [m].
    #[pyo3(signature = (i, heights=None, origin=(0.0, 0.0), spacing=(1.0, 1.0), box_centers=None, box_half_sizes=None, gait="trot", map_prior_height=0.0))]
    #[allow(clippy::too_many_arguments)] // reason: mirrors the Python keyword arguments
    fn reset(
        &mut self,
        py: Python<'_>,
        i: usize,
        heights: Option<PyReadonlyArray2<'_, f64>>,
        origin: (f64, f64),
        spacing: (f64, f64),
        box_centers: Option<PyReadonlyArray2<'_, f64>>,
        box_half_sizes: Option<PyReadonlyArray2<'_, f64>>,
        gait: &str,
        map_prior_height: f64,
    ) -> PyResult<()> {
        let context = "BatchController.reset";
        let i = self.index(py, i, context)?;
        let fail = |f: PyFailure| f.into_pyerr(py, context);
        let terrain = terrain_or_flat(
            heights.as_ref(),
            origin,
            spacing,
            box_centers.as_ref(),
            box_half_sizes.as_ref(),
        )
        .map_err(fail)?;
        let gait = gait_of(py, gait, context)?;
        let mut config = self.config.clone();
        if let Some(map) = config.perceived_map.as_mut() {
            map.prior_height = map_prior_height;
        }
        let mut controller = Controller::new(config, self.mass.clone(), terrain, gait)
            .map_err(|e| fail(e.into()))?;
        if self.stagger {
            controller.stagger_mpc(i);
        }
        self.envs[i] = Some(controller);
        self.health[i] = Health::Ok;
        self.tallies[i] = Tally::default();
        if let Some(observer) = self.observers.get_mut(i) {
            observer.reset();
        }
        if let Some(Some(m)) = self.measured.get_mut(i) {
            m.reset();
        }
        Ok(())
    }

    /// Sets the gait selector's observation (``quadgait::observation``) of layout ``version``:
    /// the one-hot over ``gaits`` (the action set, in order) and, in version 1, the terrain
    /// sampled ``strip`` [m] ahead of the torso (version 2 summarises the map 3 m ahead
    /// instead). Every robot's builder starts afresh (as at a reset).
    #[pyo3(signature = (gaits, strip, version=1))]
    fn set_observation(
        &mut self,
        py: Python<'_>,
        gaits: Vec<String>,
        strip: Vec<f64>,
        version: u32,
    ) -> PyResult<()> {
        let context = "BatchController.set_observation";
        let layout = observation_layout(py, &gaits, strip, version, context)?;
        self.observers = (0..self.envs.len())
            .map(|_| ObservationBuilder::new(layout.clone()))
            .collect();
        Ok(())
    }

    /// The names of the observation entries (``set_observation``), in index order.
    #[getter]
    fn observation_names(&self) -> Vec<String> {
        self.observers
            .first()
            .map(|o| o.layout().names())
            .unwrap_or_default()
    }

    /// The gait selector's observation (M, n) float32 of the robots ``indices`` (None: all, in
    /// order), from the batch's state arrays as ``advance`` leaves them (``qpos`` (N, 19),
    /// ``qvel`` (N, 18), ``com`` (N, 3), ``time`` (N,)) and the ``commands`` (N, 4), with each
    /// controller's gait, phase, counters and terrain map. Each call is a decision: the builders
    /// record the progress history and the counters seen (``quadgait::observation``).
    #[pyo3(signature = (qpos, qvel, com, time, commands, indices=None))]
    #[allow(clippy::too_many_arguments)] // reason: the batch's state arrays, one each
    fn observe<'py>(
        &mut self,
        py: Python<'py>,
        qpos: PyReadonlyArray2<'py, f64>,
        qvel: PyReadonlyArray2<'py, f64>,
        com: PyReadonlyArray2<'py, f64>,
        time: PyReadonlyArray1<'py, f64>,
        commands: PyReadonlyArray2<'py, f64>,
        indices: Option<Vec<usize>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let context = "BatchController.observe";
        let n = self.envs.len();
        let fail = |f: PyFailure| f.into_pyerr(py, context);
        if self.observers.is_empty() {
            return Err(fail(PyFailure::Shape(
                "set_observation was not called".to_owned(),
            )));
        }
        check_shape("qpos", qpos.shape(), &[Some(n), Some(19)]).map_err(fail)?;
        check_shape("qvel", qvel.shape(), &[Some(n), Some(18)]).map_err(fail)?;
        check_shape("com", com.shape(), &[Some(n), Some(3)]).map_err(fail)?;
        check_shape("time", time.shape(), &[Some(n)]).map_err(fail)?;
        check_shape("commands", commands.shape(), &[Some(n), Some(4)]).map_err(fail)?;
        let indices = indices.unwrap_or_else(|| (0..n).collect());
        if let Some(&bad) = indices.iter().find(|&&i| i >= n) {
            return Err(fail(PyFailure::Shape(format!(
                "environment index {bad} out of range for {n} environments"
            ))));
        }
        let (qpos, qvel, com) = (qpos.as_array(), qvel.as_array(), com.as_array());
        let (time, commands) = (time.as_array(), commands.as_array());
        let width = self.observers[0].layout().len();
        let mut out = vec![0.0f32; indices.len() * width];
        for (row, &i) in out.chunks_mut(width).zip(&indices) {
            let Some(controller) = self.envs[i].as_ref() else {
                return Err(fail(PyFailure::Shape(format!(
                    "environment {i} has not been reset yet"
                ))));
            };
            let base = BaseMeasurement {
                qpos: std::array::from_fn(|k| qpos[[i, k]]),
                qvel: std::array::from_fn(|k| qvel[[i, k]]),
                com_x: com[[i, 0]],
                time_s: time[i],
            };
            let command = [commands[[i, 0]], commands[[i, 1]], commands[[i, 2]]];
            self.observers[i]
                .observe_controller(controller, &base, command, row)
                .map_err(|e| fail(e.into()))?;
        }
        out.into_pyarray(py).reshape([indices.len(), width])
    }

    /// Torques (N, 12) [N·m] and ``ok`` (N,) for one physics step of every environment.
    ///
    /// Also tallies each robot's work and falls (see ``tallies``), reading the fall sensors'
    /// columns of ``sensordata`` when they were given to the constructor.
    ///
    /// Args:
    ///     qpos: (N, 19). qvel: (N, 18). commands: (N, 4) rows (vx, vy, yaw_rate, height).
    ///     sensordata: (N, S) MuJoCo sensor readings, or None (no sensor fall test).
    #[pyo3(signature = (qpos, qvel, commands, sensordata=None))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        qpos: PyReadonlyArray2<'py, f64>,
        qvel: PyReadonlyArray2<'py, f64>,
        commands: PyReadonlyArray2<'py, f64>,
        sensordata: Option<PyReadonlyArray2<'py, f64>>,
    ) -> PyResult<TorquesAndOk<'py>> {
        let context = "BatchController.step";
        let n = self.envs.len();
        let fail = |f: PyFailure| f.into_pyerr(py, context);
        check_shape("qpos", qpos.shape(), &[Some(n), Some(19)]).map_err(fail)?;
        check_shape("qvel", qvel.shape(), &[Some(n), Some(18)]).map_err(fail)?;
        check_shape("commands", commands.shape(), &[Some(n), Some(4)]).map_err(fail)?;
        let sensors = match &sensordata {
            Some(data) => {
                check_shape("sensordata", data.shape(), &[Some(n), None]).map_err(fail)?;
                let columns = data.shape()[1];
                if let Some(&bad) = self.fall_sensors.iter().find(|&&c| c >= columns) {
                    return Err(fail(PyFailure::Shape(format!(
                        "fall sensor column {bad} out of range for sensordata with {columns} \
                         columns"
                    ))));
                }
                Some((to_vec(data), columns))
            }
            None => None,
        };
        let (qpos, qvel, commands) = (to_vec(&qpos), to_vec(&qvel), to_vec(&commands));
        let dt = self.config.sim_dt;
        let (fall_sensors, fall_up_z) = (&self.fall_sensors, self.fall_up_z);
        let envs = &mut self.envs;
        let health = &mut self.health;
        let tallies = &mut self.tallies;
        let tau = py.detach(|| {
            let mut tau = vec![0.0; 12 * n];
            let mut run = || {
                envs.par_iter_mut()
                    .zip(health.par_iter_mut())
                    .zip(tallies.par_iter_mut())
                    .zip(tau.par_chunks_mut(12))
                    .enumerate()
                    .for_each(|(i, (((env, health), tally), out))| {
                        let c = &commands[4 * i..4 * i + 4];
                        let robot = Robot {
                            qpos: &qpos[19 * i..19 * i + 19],
                            qvel: &qvel[18 * i..18 * i + 18],
                            read_qpos: &qpos[19 * i..19 * i + 19],
                            read_qvel: &qvel[18 * i..18 * i + 18],
                            touching: sensors.as_ref().is_some_and(|(data, columns)| {
                                touching(fall_sensors, &data[columns * i..columns * (i + 1)])
                            }),
                        };
                        let t = control_one(env.as_mut(), health, tally, &robot, c, fall_up_z, dt);
                        out.copy_from_slice(&t);
                    });
            };
            match step_pool() {
                Some(pool) => pool.install(run),
                None => run(),
            }
            tau
        });
        let ok: Vec<bool> = self.health.iter().map(|h| *h == Health::Ok).collect();
        let tau = tau.into_pyarray(py).reshape([n, 12])?;
        Ok((tau, ok.into_pyarray(py)))
    }

    /// Sets MuJoCo's ``mj_step`` by its C address (``ctypes.cast(libmujoco.mj_step,
    /// ctypes.c_void_p).value``, the library of the ``mujoco`` module in use), for ``advance``.
    /// ``envs.batch.BatchSim`` does this; an address that is not ``mj_step`` crashes ``advance``.
    fn set_mj_step(&mut self, py: Python<'_>, address: usize) -> PyResult<()> {
        if address == 0 {
            return Err(PyFailure::Shape("mj_step address is null".to_owned())
                .into_pyerr(py, "BatchController.set_mj_step"));
        }
        self.mj_step = MjStep::from_address(address);
        Ok(())
    }

    /// Attaches robot ``i``'s simulation: a ``mujoco.MjModel`` and its ``mujoco.MjData`` (19
    /// qpos, 18 qvel, 12 actuators), the robot's centre of mass being ``subtree_com[torso]``.
    /// Kept (referenced) until replaced; ``advance`` steps it.
    fn attach(
        &mut self,
        py: Python<'_>,
        i: usize,
        model: Bound<'_, PyAny>,
        data: Bound<'_, PyAny>,
        torso: usize,
    ) -> PyResult<()> {
        let context = "BatchController.attach";
        let i = self.index(py, i, context)?;
        let sim = MjSim::new(&model, &data, torso).map_err(|f| f.into_pyerr(py, context))?;
        if let Some(bad) = self.accel_sensor.filter(|&c| c + 3 > sim.nsensordata()) {
            return Err(PyFailure::Shape(format!(
                "accelerometer columns {bad}..{} out of range for {} sensor readings",
                bad + 3,
                sim.nsensordata()
            ))
            .into_pyerr(py, context));
        }
        let contacts = self.contact_sensors.iter().flatten();
        if let Some(&bad) = contacts.into_iter().find(|&&c| c + 4 > sim.nsensordata()) {
            return Err(PyFailure::Shape(format!(
                "contact sensor columns {bad}..{} out of range for {} sensor readings",
                bad + 4,
                sim.nsensordata()
            ))
            .into_pyerr(py, context));
        }
        if let Some(&bad) = self.fall_sensors.iter().find(|&&c| c >= sim.nsensordata()) {
            return Err(PyFailure::Shape(format!(
                "fall sensor column {bad} out of range for {} sensor readings",
                sim.nsensordata()
            ))
            .into_pyerr(py, context));
        }
        self.sims[i] = Some(sim);
        Ok(())
    }

    /// Advances every robot ``steps`` physics steps, each a control step (as ``step``, with
    /// the work and falls tallied) then MuJoCo's ``mj_step`` on its attached simulation, one
    /// robot per parallel task with the GIL released. Returns ``ok`` (N,).
    ///
    /// The arrays are the batch's state as numpy sees it: ``qpos`` (N, 19), ``qvel`` (N, 18)
    /// and ``ctrl`` (N, 12) are loaded into the simulations first (so writes to them take
    /// effect), and afterwards they, ``sensordata`` (N, S), ``com`` (N, 3) and ``time`` (N,)
    /// (advanced by ``steps`` · dt) hold the simulations' new values.
    ///
    /// With ``estimate_state``, each control step reads the state through the sensors:
    /// ``noise`` (N, steps, 36) is each robot's sensor noise per step (columns as
    /// ``quadgait::measured::NOISE_COLUMNS``: attitude rotation vector, joint angles, torso
    /// velocity, body rates, joint rates, accelerometer; None: exact sensors), the torso's
    /// position and velocity are the state estimator's, fed the accelerometer, the planned
    /// contacts and the controller's own map; ``read_state`` returns what was read. A robot
    /// whose estimator fails stops as one whose controller fails does.
    #[pyo3(signature = (steps, commands, qpos, qvel, ctrl, sensordata, com, time, noise=None))]
    #[allow(clippy::too_many_arguments)] // reason: the batch's state arrays, one each
    fn advance<'py>(
        &mut self,
        py: Python<'py>,
        steps: usize,
        commands: PyReadonlyArray2<'py, f64>,
        mut qpos: PyReadwriteArray2<'py, f64>,
        mut qvel: PyReadwriteArray2<'py, f64>,
        mut ctrl: PyReadwriteArray2<'py, f64>,
        mut sensordata: PyReadwriteArray2<'py, f64>,
        mut com: PyReadwriteArray2<'py, f64>,
        mut time: PyReadwriteArray1<'py, f64>,
        noise: Option<PyReadonlyArray3<'py, f64>>,
    ) -> PyResult<Bound<'py, PyArray1<bool>>> {
        let context = "BatchController.advance";
        let n = self.envs.len();
        let fail = |f: PyFailure| f.into_pyerr(py, context);
        let Some(mj_step) = self.mj_step else {
            return Err(fail(PyFailure::Shape(
                "set_mj_step was not called".to_owned(),
            )));
        };
        if let Some(i) = self.sims.iter().position(Option::is_none) {
            return Err(fail(PyFailure::Shape(format!(
                "robot {i} has no simulation attached"
            ))));
        }
        let nsensor = self.sims[0].as_ref().map_or(0, MjSim::nsensordata);
        if nsensor == 0 {
            // The per-robot rows below are chunks of `sensordata`: with no columns there would
            // be no rows, and no robot would be stepped.
            return Err(fail(PyFailure::Shape(
                "the attached simulations have no sensors (the robot model's fall sensors)"
                    .to_owned(),
            )));
        }
        if self
            .sims
            .iter()
            .flatten()
            .any(|s| s.nsensordata() != nsensor)
        {
            return Err(fail(PyFailure::Shape(
                "the attached simulations have different sensor counts".to_owned(),
            )));
        }
        check_shape("commands", commands.shape(), &[Some(n), Some(4)]).map_err(fail)?;
        check_shape("qpos", qpos.shape(), &[Some(n), Some(19)]).map_err(fail)?;
        check_shape("qvel", qvel.shape(), &[Some(n), Some(18)]).map_err(fail)?;
        check_shape("ctrl", ctrl.shape(), &[Some(n), Some(12)]).map_err(fail)?;
        check_shape("sensordata", sensordata.shape(), &[Some(n), Some(nsensor)]).map_err(fail)?;
        check_shape("com", com.shape(), &[Some(n), Some(3)]).map_err(fail)?;
        check_shape("time", time.shape(), &[Some(n)]).map_err(fail)?;
        let estimating = self.measured.iter().any(Option::is_some);
        let given = match &noise {
            Some(_) if !estimating => {
                return Err(fail(PyFailure::Shape(
                    "noise is for a batch made with estimate_state=True".to_owned(),
                )))
            }
            Some(a) => {
                check_shape(
                    "noise",
                    a.shape(),
                    &[Some(n), Some(steps), Some(NOISE_COLUMNS)],
                )
                .map_err(fail)?;
                let v = to_vec(a);
                crate::check_finite_nd("noise", &v, &[n, steps, NOISE_COLUMNS]).map_err(fail)?;
                Some(v)
            }
            None => None,
        };
        // Each robot's rows of noise; at least one element per robot, so that the zip below
        // covers them all (a batch that estimates nothing allocates no rows).
        let per_robot = steps * NOISE_COLUMNS;
        let (noise, per_robot) = match given {
            Some(v) if per_robot > 0 => (v, per_robot),
            None if estimating && per_robot > 0 => (vec![0.0; n * per_robot], per_robot),
            _ => (vec![0.0; n], 1),
        };
        let accel_sensor = self.accel_sensor.unwrap_or(0);
        let contact_sensors = self.contact_sensors;
        let contiguous =
            |name: &str| fail(PyFailure::Shape(format!("{name} must be C-contiguous")));
        let commands = to_vec(&commands);
        let qpos = qpos.as_slice_mut().map_err(|_| contiguous("qpos"))?;
        let qvel = qvel.as_slice_mut().map_err(|_| contiguous("qvel"))?;
        let ctrl = ctrl.as_slice_mut().map_err(|_| contiguous("ctrl"))?;
        let sensordata = sensordata
            .as_slice_mut()
            .map_err(|_| contiguous("sensordata"))?;
        let com = com.as_slice_mut().map_err(|_| contiguous("com"))?;
        let time = time.as_slice_mut().map_err(|_| contiguous("time"))?;
        let dt = self.config.sim_dt;
        let (fall_sensors, fall_up_z) = (&self.fall_sensors, self.fall_up_z);
        let (envs, health, tallies, sims, measured) = (
            &mut self.envs,
            &mut self.health,
            &mut self.tallies,
            &mut self.sims,
            &mut self.measured,
        );
        py.detach(|| {
            let mut run = || {
                envs.par_iter_mut()
                    .zip(health.par_iter_mut())
                    .zip(tallies.par_iter_mut())
                    .zip(sims.par_iter_mut())
                    .zip(qpos.par_chunks_mut(19))
                    .zip(qvel.par_chunks_mut(18))
                    .zip(ctrl.par_chunks_mut(12))
                    .zip(sensordata.par_chunks_mut(nsensor))
                    .zip(com.par_chunks_mut(3))
                    .zip(time.par_iter_mut())
                    .zip(measured.par_iter_mut())
                    .zip(noise.par_chunks(per_robot))
                    .enumerate()
                    .for_each(|(i, row)| {
                        let (
                            ((((((((((env, health), tally), sim), q), qd), u), sens), c), t), m),
                            e,
                        ) = row;
                        let Some(sim) = sim else { return };
                        let command = &commands[4 * i..4 * i + 4];
                        sim.load(q, qd, u);
                        for s in 0..steps {
                            let tau = {
                                let (q_now, qd_now) = sim.state();
                                let read = match (m.as_mut(), env.as_ref()) {
                                    (Some(m), Some(controller)) if *health == Health::Ok => {
                                        let r = sim.sensordata();
                                        let accel = [
                                            r[accel_sensor],
                                            r[accel_sensor + 1],
                                            r[accel_sensor + 2],
                                        ];
                                        let row = &e[s * NOISE_COLUMNS..(s + 1) * NOISE_COLUMNS];
                                        let truth = TrueState {
                                            qpos: q_now,
                                            qvel: qd_now,
                                            accel_body: accel,
                                        };
                                        let planned = controller.last_output().contact;
                                        let contact = match contact_sensors {
                                            Some(cols) => sensed_contact(
                                                planned,
                                                cols.map(|c| [r[c + 1], r[c + 2], r[c + 3]]),
                                            ),
                                            None => planned,
                                        };
                                        match m.read(&truth, row, contact, controller.terrain(), dt)
                                        {
                                            Ok((a, b)) => Some((*a, *b)),
                                            Err(err) => {
                                                *health = Health::Failed(format!(
                                                    "state estimator: {err}"
                                                ));
                                                None
                                            }
                                        }
                                    }
                                    _ => None,
                                };
                                let (read_qpos, read_qvel) = read
                                    .as_ref()
                                    .map_or((q_now, qd_now), |(a, b)| (a.as_slice(), b.as_slice()));
                                let robot = Robot {
                                    qpos: q_now,
                                    qvel: qd_now,
                                    read_qpos,
                                    read_qvel,
                                    touching: touching(fall_sensors, sim.sensordata()),
                                };
                                control_one(
                                    env.as_mut(),
                                    health,
                                    tally,
                                    &robot,
                                    command,
                                    fall_up_z,
                                    dt,
                                )
                            };
                            sim.step(mj_step, &tau);
                            *t += dt;
                        }
                        sim.save(q, qd, u, sens, c);
                    });
            };
            match step_pool() {
                Some(pool) => pool.install(run),
                None => run(),
            }
        });
        let ok: Vec<bool> = self.health.iter().map(|h| *h == Health::Ok).collect();
        Ok(ok.into_pyarray(py))
    }

    /// Fuses robot ``i``'s height scan ``points`` (K, 3) [m, world frame; NaN rows: no hit]
    /// into its perceived map, with the free space from the sensor's ``origin`` (3,) [m,
    /// world] when given (``Controller.perceive``).
    ///
    /// Raises:
    ///     ShapeError: a bad index or shape. NonFiniteError: an infinite coordinate.
    ///     ConfigError: the batch plans on the exact map.
    #[pyo3(signature = (i, points, origin=None))]
    fn perceive(
        &mut self,
        py: Python<'_>,
        i: usize,
        points: PyReadonlyArray2<'_, f64>,
        origin: Option<PyReadonlyArray1<'_, f64>>,
    ) -> PyResult<()> {
        let context = "BatchController.perceive";
        let i = self.index(py, i, context)?;
        let points = parse_points(&points).map_err(|f| f.into_pyerr(py, context))?;
        let origin = parse_origin(origin.as_ref()).map_err(|f| f.into_pyerr(py, context))?;
        let Some(controller) = self.envs[i].as_mut() else {
            return Err(
                PyFailure::Shape(format!("environment {i} has not been reset yet"))
                    .into_pyerr(py, context),
            );
        };
        controller
            .perceive(&points, origin)
            .map_err(|e| PyFailure::Core(e).into_pyerr(py, context))
    }

    /// Fuses every robot's height scan at once: robot i's hits ``points[i]`` (K, 3) [m, world
    /// frame; NaN rows: no hit] into its perceived map, with the free space from its sensor's
    /// ``origins[i]`` [m, world] when given, in parallel across robots with the GIL released
    /// (each as ``perceive(i, points[i], origins[i])``). Every input is checked before any map
    /// changes.
    ///
    /// Raises:
    ///     ShapeError: ``points`` is not (N, K, 3) or ``origins`` not (N, 3), or a robot has not
    ///     been reset. NonFiniteError: an infinite coordinate or a non-finite origin.
    ///     ConfigError: the batch plans on the exact map.
    #[pyo3(signature = (points, origins=None))]
    fn perceive_all(
        &mut self,
        py: Python<'_>,
        points: PyReadonlyArray3<'_, f64>,
        origins: Option<PyReadonlyArray2<'_, f64>>,
    ) -> PyResult<()> {
        let context = "BatchController.perceive_all";
        let n = self.envs.len();
        let fail = |f: PyFailure| f.into_pyerr(py, context);
        check_shape("points", points.shape(), &[Some(n), None, Some(3)]).map_err(fail)?;
        let k = points.shape()[1];
        let origins = match &origins {
            Some(o) => {
                check_shape("origins", o.shape(), &[Some(n), Some(3)]).map_err(fail)?;
                let o = to_vec(o);
                crate::check_finite_nd("origins", &o, &[n, 3]).map_err(fail)?;
                Some(o)
            }
            None => None,
        };
        for (i, env) in self.envs.iter().enumerate() {
            match env {
                None => {
                    return Err(fail(PyFailure::Shape(format!(
                        "environment {i} has not been reset yet"
                    ))))
                }
                Some(c) if !c.terrain().is_perceived() => {
                    return Err(fail(
                        quadgait::Error::InvalidConfig {
                            field: "perceived_map",
                            reason: "is off: this batch plans on the exact map".to_owned(),
                        }
                        .into(),
                    ))
                }
                Some(_) => {}
            }
        }
        let points = to_vec(&points);
        if let Some(flat) = points.iter().position(|v| v.is_infinite()) {
            let (i, j) = (flat / (3 * k.max(1)), flat % (3 * k.max(1)));
            return Err(fail(PyFailure::NonFinite(format!(
                "points[{i}, {}, {}] must be finite or NaN (no hit), got {}",
                j / 3,
                j % 3,
                points[flat]
            ))));
        }
        let envs = &mut self.envs;
        crate::run_detached(py, context, move || {
            let mut run = || {
                envs.par_iter_mut().enumerate().try_for_each(|(i, env)| {
                    let Some(controller) = env.as_mut() else {
                        return Ok(());
                    };
                    let scan: Vec<[f64; 3]> = points[3 * k * i..3 * k * (i + 1)]
                        .chunks_exact(3)
                        .map(|p| [p[0], p[1], p[2]])
                        .collect();
                    let origin = origins
                        .as_ref()
                        .map(|o| [o[3 * i], o[3 * i + 1], o[3 * i + 2]]);
                    controller.perceive(&scan, origin)
                })
            };
            match step_pool() {
                Some(pool) => pool.install(run),
                None => run(),
            }
            .map_err(PyFailure::Core)
        })
    }

    /// Ground heights (N, K) [m] under ``points`` (N, K, 2) [m, world xy], each environment on
    /// the map its controller plans on: its own terrain (heightfield and boxes; points outside
    /// it take the nearest edge, as ``Terrain.height(..., outside="clamp")``), or its perceived
    /// map. NaN for an environment not reset.
    fn ground_heights<'py>(
        &self,
        py: Python<'py>,
        points: PyReadonlyArray3<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let context = "BatchController.ground_heights";
        let n = self.envs.len();
        let shape = points.shape();
        check_shape("points", shape, &[Some(n), None, Some(2)])
            .map_err(|f| f.into_pyerr(py, context))?;
        let k = shape[1];
        let xy = to_vec(&points);
        let heights: Vec<f64> = (0..n * k)
            .map(|j| {
                self.envs[j / k.max(1)]
                    .as_ref()
                    .map_or(f64::NAN, |c| c.terrain().height(xy[2 * j], xy[2 * j + 1]))
            })
            .collect();
        heights.into_pyarray(py).reshape([n, k])
    }

    /// What each robot's controller read at its last control step of ``advance`` (with
    /// ``estimate_state``): ``qpos`` (N, 19) and ``qvel`` (N, 18), the sensors' readings with
    /// the estimator's torso position and velocity (before a robot's first step: zeros).
    ///
    /// Raises:
    ///     ConfigError: the batch was made without ``estimate_state``.
    fn read_state<'py>(&self, py: Python<'py>) -> PyResult<StateArrays<'py>> {
        let context = "BatchController.read_state";
        let mut qpos = Vec::with_capacity(19 * self.measured.len());
        let mut qvel = Vec::with_capacity(18 * self.measured.len());
        for m in &self.measured {
            let Some(m) = m else {
                return Err(PyFailure::Core(quadgait::Error::InvalidConfig {
                    field: "estimate_state",
                    reason: "this batch reads the simulator's state: nothing is estimated"
                        .to_owned(),
                })
                .into_pyerr(py, context));
            };
            let (q, qd) = m.last();
            qpos.extend_from_slice(q);
            qvel.extend_from_slice(qd);
        }
        let n = self.measured.len();
        Ok((
            qpos.into_pyarray(py).reshape([n, 19])?,
            qvel.into_pyarray(py).reshape([n, 18])?,
        ))
    }

    /// (N,) slope of each environment's terrain map over ``distance`` [m] ahead of its torso
    /// [rad] (``Controller.slope_ahead``); NaN for an environment not reset or not yet stepped.
    #[pyo3(signature = (distance=0.6))]
    fn slope_ahead<'py>(&self, py: Python<'py>, distance: f64) -> Bound<'py, PyArray1<f64>> {
        let slopes: Vec<f64> = self
            .envs
            .iter()
            .map(|c| {
                c.as_ref()
                    .and_then(|c| c.slope_ahead(distance))
                    .unwrap_or(f64::NAN)
            })
            .collect();
        slopes.into_pyarray(py)
    }

    /// Per environment, since its reset: ``fallen`` (bool, latched: a fall sensor > 0, the
    /// torso tipped past ``fall_tilt_deg``, or a bad state), ``positive_work_j`` (Σ max(τ·q̇,
    /// 0)·dt [J]) and ``torque_sq_s`` (∫ Σ τ² dt [N²·m²·s]); work stops counting at a fall.
    fn tallies<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let fallen: Vec<bool> = self.tallies.iter().map(|t| t.fallen).collect();
        d.set_item("fallen", fallen.into_pyarray(py))?;
        let work: Vec<f64> = self.tallies.iter().map(|t| t.positive_work_j).collect();
        d.set_item("positive_work_j", work.into_pyarray(py))?;
        let sq: Vec<f64> = self.tallies.iter().map(|t| t.torque_sq_s).collect();
        d.set_item("torque_sq_s", sq.into_pyarray(py))?;
        Ok(d)
    }

    /// Wall time of each of environment ``i``'s successful MPC solves since its reset, the
    /// first 10 000 (n,) [s] (measured inside the batch, so with its cache and core sharing).
    fn solve_times<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let controller = self.controller(py, i, "BatchController.solve_times")?;
        Ok(controller.stats().solve_times_s.clone().into_pyarray(py))
    }

    /// Why environment ``i``'s controller stopped, or None while it runs.
    fn failure(&self, py: Python<'_>, i: usize) -> PyResult<Option<String>> {
        let i = self.index(py, i, "BatchController.failure")?;
        Ok(match &self.health[i] {
            Health::Ok => None,
            Health::Failed(reason) => Some(reason.clone()),
        })
    }

    /// Requests a gait change for environment ``i`` (made at its next phase-safe instant).
    fn request_gait(&mut self, py: Python<'_>, i: usize, gait: &str) -> PyResult<()> {
        let context = "BatchController.request_gait";
        let gait = gait_of(py, gait, context)?;
        let i = self.index(py, i, context)?;
        let controller = self.envs[i].as_mut().ok_or_else(|| {
            PyFailure::Shape(format!("environment {i} has not been reset yet"))
                .into_pyerr(py, context)
        })?;
        controller
            .request_gait(gait)
            .map_err(|e| PyFailure::Core(e).into_pyerr(py, context))
    }

    /// Whether environment ``i`` may be asked for ``gait`` now: the gait running, or one its
    /// scheduler can switch to at a phase-safe instant.
    fn can_switch(&self, py: Python<'_>, i: usize, gait: &str) -> PyResult<bool> {
        let context = "BatchController.can_switch";
        let gait = gait_of(py, gait, context)?;
        Ok(self.controller(py, i, context)?.can_switch_to(gait))
    }

    /// Per environment: gait name, gait phase, whether a switch is pending, MPC solves and
    /// fallbacks, backend fallbacks (solves the configured MPC backend left to clarabel), the
    /// last MPC objective, gait switches made, peak torque ratio.
    fn status<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let each = |f: &dyn Fn(&Controller) -> f64| -> Vec<f64> {
            self.envs
                .iter()
                .map(|c| c.as_ref().map_or(f64::NAN, f))
                .collect()
        };
        let gaits: Vec<&str> = self
            .envs
            .iter()
            .map(|c| c.as_ref().map_or("", |c| c.gait().name()))
            .collect();
        d.set_item("gait", gaits)?;
        d.set_item("phase", each(&|c| c.gait_phase()).into_pyarray(py))?;
        d.set_item(
            "pending",
            each(&|c| f64::from(u8::from(c.switch_pending()))).into_pyarray(py),
        )?;
        d.set_item(
            "mpc_solves",
            each(&|c| c.stats().mpc_solves as f64).into_pyarray(py),
        )?;
        d.set_item(
            "mpc_fallbacks",
            each(&|c| c.stats().mpc_fallbacks as f64).into_pyarray(py),
        )?;
        d.set_item(
            "mpc_backend_fallbacks",
            each(&|c| c.mpc_backend_fallbacks() as f64).into_pyarray(py),
        )?;
        d.set_item("mpc_cost", each(&|c| c.last_mpc_cost()).into_pyarray(py))?;
        d.set_item(
            "gait_switches",
            each(&|c| c.stats().gait_switches as f64).into_pyarray(py),
        )?;
        d.set_item(
            "max_torque_ratio",
            each(&|c| c.stats().max_torque_ratio).into_pyarray(py),
        )?;
        Ok(d)
    }
}
