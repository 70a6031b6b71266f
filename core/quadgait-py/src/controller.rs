//! `envs._core.Controller`: the Rust locomotion controller, one per simulated robot.

use numpy::{IntoPyArray, PyArray1, PyArray2};
use numpy::{PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use quadgait::control::{Controller, ControllerConfig};
use quadgait::decider::GaitDecider;
use quadgait::foothold_search::FootholdSearch;
use quadgait::friction::FrictionConfig;
use quadgait::gait::Gait;
use quadgait::height_map::PerceivedMapConfig;
use quadgait::inertia::{LinkInertial, MassProperties};
use quadgait::mpc::MpcConfig;
use quadgait::observation::ObservationLayout;
use quadgait::policy::MlpPolicy;
use quadgait::reference::ReferenceModel;
use quadgait::state::{Command, RobotState};
use quadgait::terrain::TerrainMap;

use crate::arrays::{PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use crate::{check_finite_nd, check_shape, shaped, to_vec, PyFailure};

/// The locomotion controller (gait scheduler, convex MPC, swing and stance control) of one robot.
///
/// Args:
///     link_masses: (13,) [kg]: torso, then per leg FL, FR, HL, HR: hip, upper leg, lower leg.
///     link_coms: (13, 3) centres of mass in each link's frame [m].
///     link_inertias: (13, 3, 3) inertias about the centre of mass, link axes [kg·m²].
///     heights: (nrow, ncol) terrain grid [m] (rows along +y), or None for flat ground.
///     origin: (x_min, y_min) of the grid [m]. spacing: (dx, dy) [m].
///     box_centers, box_half_sizes: (K, 3) terrain boxes [m], world frame.
///     gait: starting gait name (stand, walk, trot, pace, bound, pronk, gallop).
///     mpc_hz: MPC rate [Hz]. horizon: MPC steps. sim_dt: physics step [s]. mu: friction.
///     friction_faces: faces of the MPC's friction pyramid, 4 (square) or 8 (inscribed octagon).
///     trot_duty: the trot's duty factor, in [0.5, 0.85] (default 0.6).
///     foothold_search: radius [m] of the terrain-aware foothold search around the heuristic's
///         foothold, in [0, 0.2]; 0 (the default) keeps the heuristic's foothold.
///     swing_feedforward: add the swing trajectory's acceleration times the foot's apparent mass
///         to the swing PD (default True).
///     reach_for_ground: a stance leg whose foot is not down yet reaches for the ground instead
///         of applying the plan's force (default True).
///     mpc_tolerance: the MPC solver's tolerance (gap and feasibility), in [1e-12, 1e-2]: 1e-5 keeps
///         plans within 0.5 N of a tight solve; 1e-4 saves about an iteration in six.
///     mpc_backend: the MPC's QP solver, "condensed" (the default: an interior point on the
///         condensed QP, falling back to clarabel when it does not converge) or "clarabel"
///         (the sparse QP, the reference; ``mpc_tolerance`` is clarabel's only).
///     latency_compensation_s: the known delay [s] between the state given to ``step`` and its
///         torque taking effect, in [0, 0.05]; the controller predicts the state forward by it
///         before planning (default 0: none).
///     friction_estimate: lower the μ the MPC and the foothold search plan with when loaded
///         stance feet slide, from ``mu`` down (``quadgait::friction``; default False: plan with
///         ``mu`` throughout).
///     map: what the controller plans on: "exact" (the default: the terrain given) or
///         "perceived" (a map over the terrain's extent built from the height scans given to
///         ``perceive``; ``quadgait::height_map``).
///     map_resolution: the perceived map's largest grid spacing [m], in [0.005, 0.2].
///     map_sigma: the height noise [m] the fusion assumes of one hit, in [1e-4, 0.5].
///     map_process_noise: the map's random walk relative to the robot [m/√s], in [0, 1].
///     map_prior_height: the height of vertices not observed yet [m] (the ground under the
///         start pose).
#[pyclass(name = "Controller", module = "envs._core", unsendable)]
pub(crate) struct PyController {
    inner: Controller,
}

fn link(masses: &[f64], coms: &[f64], inertias: &[f64], i: usize) -> LinkInertial {
    let c = &coms[3 * i..3 * i + 3];
    let m = &inertias[9 * i..9 * i + 9];
    LinkInertial {
        mass: masses[i],
        com: [c[0], c[1], c[2]],
        inertia: [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]],
    }
}

/// Reads the 13 link inertials (torso, then hip, upper leg, lower leg per leg FL, FR, HL, HR).
pub(crate) fn parse_mass(
    link_masses: &PyReadonlyArray1<'_, f64>,
    link_coms: &PyReadonlyArray2<'_, f64>,
    link_inertias: &PyReadonlyArray3<'_, f64>,
) -> Result<MassProperties, PyFailure> {
    check_shape("link_masses", link_masses.shape(), &[Some(13)])?;
    check_shape("link_coms", link_coms.shape(), &[Some(13), Some(3)])?;
    check_shape(
        "link_inertias",
        link_inertias.shape(),
        &[Some(13), Some(3), Some(3)],
    )?;
    let (masses, coms, inertias) = (
        to_vec(link_masses),
        to_vec(link_coms),
        to_vec(link_inertias),
    );
    let legs =
        [0, 1, 2, 3].map(|leg| [0, 1, 2].map(|j| link(&masses, &coms, &inertias, 1 + 3 * leg + j)));
    Ok(MassProperties {
        torso: link(&masses, &coms, &inertias, 0),
        legs,
    }
    .validated()?)
}

/// Reads a terrain grid (rows along +y) and its boxes.
pub(crate) fn parse_terrain(
    heights: &PyReadonlyArray2<'_, f64>,
    origin: (f64, f64),
    spacing: (f64, f64),
    box_centers: Option<&PyReadonlyArray2<'_, f64>>,
    box_half_sizes: Option<&PyReadonlyArray2<'_, f64>>,
) -> Result<TerrainMap, PyFailure> {
    let (nrow, ncol) = (heights.shape()[0], heights.shape()[1]);
    let boxes = match (box_centers, box_half_sizes) {
        (Some(c), Some(s)) => {
            check_shape("box_centers", c.shape(), &[None, Some(3)])?;
            check_shape("box_half_sizes", s.shape(), &[Some(c.shape()[0]), Some(3)])?;
            let (c, s) = (to_vec(c), to_vec(s));
            c.chunks(3)
                .zip(s.chunks(3))
                .map(|(c, s)| ([c[0], c[1], c[2]], [s[0], s[1], s[2]]))
                .collect()
        }
        (None, None) => Vec::new(),
        _ => {
            return Err(PyFailure::Shape(
                "box_centers and box_half_sizes must be given together".to_owned(),
            ))
        }
    };
    Ok(TerrainMap::new(
        to_vec(heights),
        nrow,
        ncol,
        [origin.0, origin.1],
        [spacing.0, spacing.1],
        boxes,
    )?)
}

/// The terrain map of a grid (see [`parse_terrain`]), or flat ground without one.
pub(crate) fn terrain_or_flat(
    heights: Option<&PyReadonlyArray2<'_, f64>>,
    origin: (f64, f64),
    spacing: (f64, f64),
    box_centers: Option<&PyReadonlyArray2<'_, f64>>,
    box_half_sizes: Option<&PyReadonlyArray2<'_, f64>>,
) -> Result<TerrainMap, PyFailure> {
    match heights {
        None => Ok(TerrainMap::flat()),
        Some(h) => parse_terrain(h, origin, spacing, box_centers, box_half_sizes),
    }
}

/// The controller settings a Python caller can give (see [`controller_config`]).
pub(crate) struct ConfigArgs<'a> {
    pub(crate) mpc_hz: f64,
    pub(crate) horizon: usize,
    pub(crate) sim_dt: f64,
    pub(crate) mu: f64,
    pub(crate) swing_height: f64,
    pub(crate) q_weights: Option<[f64; 12]>,
    pub(crate) r_weight: Option<f64>,
    pub(crate) reference: &'a str,
    pub(crate) reference_sine: (f64, f64, f64),
    pub(crate) track_position: bool,
    pub(crate) transition_min_margin: f64,
    pub(crate) transition_max_delay_s: f64,
    pub(crate) friction_faces: usize,
    pub(crate) mpc_tolerance: f64,
    pub(crate) mpc_backend: &'a str,
    pub(crate) trot_duty: f64,
    pub(crate) foothold_search: f64,
    pub(crate) swing_feedforward: bool,
    pub(crate) reach_for_ground: bool,
    pub(crate) latency_compensation_s: f64,
    pub(crate) friction_estimate: bool,
    pub(crate) map: MapArgs<'a>,
}

/// What `map_query` returns: heights (K,) and known (K,).
type HeightsAndKnown<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<bool>>);

/// What `map_height_and_normal` returns: heights (K,) and unit normals (K, 3).
pub(crate) type HeightsAndNormals<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>);

/// Heights (N,) [m] and unit normals (N, 3) of `map` at the points `xy` (N, 2) [m] named `name`
/// (`TerrainMap::height_and_normal`); `context` names the caller in errors.
///
/// Raises `ShapeError` when `xy` is not (N, 2), `NonFiniteError` for a non-finite coordinate.
pub(crate) fn heights_and_normals<'py>(
    py: Python<'py>,
    context: &str,
    name: &str,
    map: &TerrainMap,
    xy: &PyReadonlyArray2<'py, f64>,
) -> PyResult<HeightsAndNormals<'py>> {
    let fail = |f: PyFailure| f.into_pyerr(py, context);
    check_shape(name, xy.shape(), &[None, Some(2)]).map_err(fail)?;
    let n = xy.shape()[0];
    let points = to_vec(xy);
    check_finite_nd(name, &points, &[n, 2]).map_err(fail)?;
    let mut heights = Vec::with_capacity(n);
    let mut normals = Vec::with_capacity(3 * n);
    for p in points.chunks_exact(2) {
        let (h, normal) = map.height_and_normal(p[0], p[1]);
        heights.push(h);
        normals.extend_from_slice(normal.as_slice());
    }
    Ok((
        heights.into_pyarray(py),
        shaped(py, context, (n, 3), normals)?,
    ))
}

/// The map settings a Python caller can give (``map``, ``map_resolution``…).
#[derive(Clone, Copy)]
pub(crate) struct MapArgs<'a> {
    pub(crate) kind: &'a str,
    pub(crate) resolution: f64,
    pub(crate) sigma: f64,
    pub(crate) process_noise: f64,
    pub(crate) prior_height: f64,
}

impl MapArgs<'_> {
    /// The perceived map's settings (None for the exact map), validated.
    pub(crate) fn config(&self) -> Result<Option<PerceivedMapConfig>, PyFailure> {
        match self.kind {
            "exact" => Ok(None),
            "perceived" => {
                let config = PerceivedMapConfig {
                    resolution: self.resolution,
                    measurement_sigma: self.sigma,
                    process_noise: self.process_noise,
                    prior_height: self.prior_height,
                };
                config.validate()?;
                Ok(Some(config))
            }
            other => Err(quadgait::Error::InvalidConfig {
                field: "map",
                reason: format!("must be \"exact\" or \"perceived\", got {other:?}"),
            }
            .into()),
        }
    }
}

/// Reads ray hits (K, 3) [m, world frame]: NaN rows are rays without a hit, kept for the core
/// to skip; an infinite value is refused there.
pub(crate) fn parse_points(points: &PyReadonlyArray2<'_, f64>) -> Result<Vec<[f64; 3]>, PyFailure> {
    check_shape("points", points.shape(), &[None, Some(3)])?;
    Ok(to_vec(points)
        .chunks_exact(3)
        .map(|p| [p[0], p[1], p[2]])
        .collect())
}

/// The sensor origin of a height scan, (3,) [m, world] or None.
pub(crate) fn parse_origin(
    origin: Option<&PyReadonlyArray1<'_, f64>>,
) -> Result<Option<[f64; 3]>, PyFailure> {
    let Some(origin) = origin else {
        return Ok(None);
    };
    check_shape("origin", origin.shape(), &[Some(3)])?;
    let o = to_vec(origin);
    Ok(Some([o[0], o[1], o[2]]))
}

/// The defaults with the caller's settings, validated.
pub(crate) fn controller_config(args: &ConfigArgs<'_>) -> Result<ControllerConfig, PyFailure> {
    if !(args.mpc_hz.is_finite() && args.mpc_hz > 0.0) {
        return Err(quadgait::Error::InvalidConfig {
            field: "mpc_hz",
            reason: format!("must be > 0 Hz, got {}", args.mpc_hz),
        }
        .into());
    }
    let defaults = ControllerConfig::default();
    let mpc = MpcConfig::builder()
        .horizon(args.horizon)
        .dt(1.0 / args.mpc_hz)
        .mu(args.mu)
        .friction_faces(args.friction_faces)
        .tolerance(args.mpc_tolerance)
        .backend(args.mpc_backend.parse()?)
        .q_weights(args.q_weights.unwrap_or(defaults.mpc.q_weights()))
        .r_weight(args.r_weight.unwrap_or(defaults.mpc.r_weight()))
        .f_max(defaults.mpc.f_max())
        .du_weight(defaults.mpc.du_weight())
        .build()?;
    let reference = ReferenceModel::parse(args.reference, args.reference_sine)?;
    let config = ControllerConfig {
        sim_dt: args.sim_dt,
        mpc,
        swing_height: args.swing_height,
        reference,
        track_position: args.track_position,
        transition_min_margin: args.transition_min_margin,
        transition_max_delay_s: args.transition_max_delay_s,
        trot_duty: args.trot_duty,
        foothold_search: FootholdSearch {
            radius: args.foothold_search,
            ..FootholdSearch::default()
        },
        swing_feedforward: args.swing_feedforward,
        reach_for_ground: args.reach_for_ground,
        latency_compensation_s: args.latency_compensation_s,
        perceived_map: args.map.config()?,
        friction_estimate: args.friction_estimate.then(FrictionConfig::default),
        ..defaults
    };
    config.validate()?;
    Ok(config)
}

#[pymethods]
impl PyController {
    #[new]
    #[pyo3(signature = (
        link_masses, link_coms, link_inertias, heights=None, origin=(0.0, 0.0),
        spacing=(1.0, 1.0), box_centers=None, box_half_sizes=None, *, gait="trot",
        mpc_hz=30.0, horizon=10, sim_dt=0.002, mu=0.6, swing_height=0.10, q_weights=None,
        r_weight=None, reference="terrain_height", reference_sine=(0.0, 1.0, 0.0),
        track_position=false, transition_min_margin=0.02, transition_max_delay_s=1.0,
        friction_faces=4, mpc_tolerance=1e-5, trot_duty=0.6, foothold_search=0.0,
        swing_feedforward=true, reach_for_ground=true, mpc_backend="condensed",
        latency_compensation_s=0.0, friction_estimate=false, map="exact", map_resolution=0.02,
        map_sigma=0.02, map_process_noise=0.003, map_prior_height=0.0
    ))]
    #[allow(clippy::too_many_arguments)] // reason: mirrors the Python keyword arguments
    fn new(
        py: Python<'_>,
        link_masses: PyReadonlyArray1<'_, f64>,
        link_coms: PyReadonlyArray2<'_, f64>,
        link_inertias: PyReadonlyArray3<'_, f64>,
        heights: Option<PyReadonlyArray2<'_, f64>>,
        origin: (f64, f64),
        spacing: (f64, f64),
        box_centers: Option<PyReadonlyArray2<'_, f64>>,
        box_half_sizes: Option<PyReadonlyArray2<'_, f64>>,
        gait: &str,
        mpc_hz: f64,
        horizon: usize,
        sim_dt: f64,
        mu: f64,
        swing_height: f64,
        q_weights: Option<[f64; 12]>,
        r_weight: Option<f64>,
        reference: &str,
        reference_sine: (f64, f64, f64),
        track_position: bool,
        transition_min_margin: f64,
        transition_max_delay_s: f64,
        friction_faces: usize,
        mpc_tolerance: f64,
        trot_duty: f64,
        foothold_search: f64,
        swing_feedforward: bool,
        reach_for_ground: bool,
        mpc_backend: &str,
        latency_compensation_s: f64,
        friction_estimate: bool,
        map: &str,
        map_resolution: f64,
        map_sigma: f64,
        map_process_noise: f64,
        map_prior_height: f64,
    ) -> PyResult<Self> {
        let context = "Controller";
        let fail = |f: PyFailure| f.into_pyerr(py, context);
        let mass = parse_mass(&link_masses, &link_coms, &link_inertias).map_err(fail)?;
        let terrain = terrain_or_flat(
            heights.as_ref(),
            origin,
            spacing,
            box_centers.as_ref(),
            box_half_sizes.as_ref(),
        )
        .map_err(fail)?;
        let gait: Gait = gait.parse().map_err(|e: quadgait::Error| fail(e.into()))?;
        let config = controller_config(&ConfigArgs {
            mpc_hz,
            horizon,
            sim_dt,
            mu,
            swing_height,
            q_weights,
            r_weight,
            reference,
            reference_sine,
            track_position,
            transition_min_margin,
            transition_max_delay_s,
            friction_faces,
            mpc_tolerance,
            mpc_backend,
            trot_duty,
            foothold_search,
            swing_feedforward,
            reach_for_ground,
            latency_compensation_s,
            friction_estimate,
            map: MapArgs {
                kind: map,
                resolution: map_resolution,
                sigma: map_sigma,
                process_noise: map_process_noise,
                prior_height: map_prior_height,
            },
        })
        .map_err(fail)?;
        let inner = Controller::new(config, mass, terrain, gait).map_err(|e| fail(e.into()))?;
        Ok(Self { inner })
    }

    /// Torques (12,) [N·m] for one physics step.
    ///
    /// Args:
    ///     qpos: (19,) MuJoCo qpos of the quadgait model. qvel: (18,) its qvel.
    ///     command: (vx [m/s], vy [m/s], yaw_rate [rad/s], height [m]).
    #[pyo3(signature = (qpos, qvel, command=(0.0, 0.0, 0.0, 0.46)))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        qpos: PyReadonlyArray1<'py, f64>,
        qvel: PyReadonlyArray1<'py, f64>,
        command: (f64, f64, f64, f64),
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let context = "Controller.step";
        check_shape("qpos", qpos.shape(), &[Some(19)]).map_err(|f| f.into_pyerr(py, context))?;
        check_shape("qvel", qvel.shape(), &[Some(18)]).map_err(|f| f.into_pyerr(py, context))?;
        let (qpos, qvel) = (to_vec(&qpos), to_vec(&qvel));
        let command = Command {
            vx: command.0,
            vy: command.1,
            yaw_rate: command.2,
            height: command.3,
        };
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let state = RobotState::from_mujoco(&qpos, &qvel)?;
            self.inner.step(&state, &command)
        }));
        match result {
            Ok(Ok(tau)) => Ok(tau.to_vec().into_pyarray(py)),
            Ok(Err(e)) => Err(PyFailure::Core(e).into_pyerr(py, context)),
            Err(_) => {
                Err(PyFailure::Panic("panic in the controller".to_owned()).into_pyerr(py, context))
            }
        }
    }

    /// Runs the exported policy ``path`` (``NAME.safetensors``) inside the controller: from the
    /// next step, at the first step and every ``decision_s`` after it, the controller builds
    /// the policy's observation (terrain sampled ``strip`` [m] ahead, the policy's gaits) from
    /// the state it is given, decides the gait, requests it, and commands that gait's speed
    /// from ``gait_speeds`` [m/s] (one per policy gait) instead of the step's forward command.
    /// PolicyError for a file whose layout or gaits differ.
    fn set_policy(
        &mut self,
        py: Python<'_>,
        path: std::path::PathBuf,
        strip: Vec<f64>,
        decision_s: f64,
        gait_speeds: Vec<f64>,
    ) -> PyResult<()> {
        let context = "Controller.set_policy";
        let fail = |e: quadgait::Error| PyFailure::Core(e).into_pyerr(py, context);
        let policy = MlpPolicy::load(&path).map_err(fail)?;
        let version = policy.metadata().layout_version;
        let layout = ObservationLayout::for_version(version, policy.gaits().to_vec(), strip)
            .map_err(fail)?;
        policy.check_layout(&layout).map_err(fail)?;
        let dt = self.inner.config().sim_dt;
        if !(decision_s.is_finite() && decision_s >= dt) {
            return Err(fail(quadgait::Error::InvalidConfig {
                field: "decision_s",
                reason: format!("must be at least the control step {dt} s, got {decision_s}"),
            }));
        }
        let steps = (decision_s / dt).round() as usize;
        let decider =
            GaitDecider::new(Box::new(policy), layout, steps, gait_speeds).map_err(fail)?;
        self.inner.set_decider(Some(decider));
        Ok(())
    }

    /// Decisions the controller's own policy has made (0 without one).
    #[getter]
    fn decisions(&self) -> u64 {
        self.inner.decider().map_or(0, GaitDecider::decisions)
    }

    /// Requests a gait change (taken at the next phase-safe moment).
    fn request_gait(&mut self, py: Python<'_>, gait: &str) -> PyResult<()> {
        let context = "Controller.request_gait";
        let gait: Gait = gait
            .parse()
            .map_err(|e: quadgait::Error| PyFailure::Core(e).into_pyerr(py, context))?;
        self.inner
            .request_gait(gait)
            .map_err(|e| PyFailure::Core(e).into_pyerr(py, context))
    }

    /// The MPC's QP solver ("clarabel" or "condensed").
    #[getter]
    fn mpc_backend(&self) -> &'static str {
        self.inner.config().mpc.backend().name()
    }

    /// Starts (True) or stops and clears (False) recording the MPC problem of every solve.
    fn record_mpc_problems(&mut self, on: bool) {
        self.inner.record_mpc_problems(on);
    }

    /// The MPC problems recorded since the last call, as the records of the
    /// ``quadgait::mpc::record`` format (little-endian f32, no header; ``MPC_RECORD_MAGIC``
    /// followed by concatenated outputs of this is a file the Rust tests read).
    fn take_mpc_records<'py>(&mut self, py: Python<'py>) -> Bound<'py, PyBytes> {
        let mut out = Vec::new();
        for record in self.inner.take_mpc_records() {
            record.encode(&mut out);
        }
        PyBytes::new(py, &out)
    }

    /// The current gait's name.
    #[getter]
    fn gait(&self) -> &'static str {
        self.inner.gait().name()
    }

    /// Fuses a height scan's ray hits ``points`` (K, 3) [m, world frame; NaN rows: no hit]
    /// into the perceived map (``map="perceived"``), stamped with the controller's time. With
    /// the sensor's ``origin`` (3,) [m, world] the free space along each ray is cleared too: a
    /// vertex a ray passed well below is unknown again (a slot's floor no ray reached).
    ///
    /// Raises:
    ///     ShapeError: ``points`` is not (K, 3) or ``origin`` not (3,). NonFiniteError: an
    ///     infinite coordinate. ConfigError: the controller plans on the exact map.
    #[pyo3(signature = (points, origin=None))]
    fn perceive(
        &mut self,
        py: Python<'_>,
        points: PyReadonlyArray2<'_, f64>,
        origin: Option<PyReadonlyArray1<'_, f64>>,
    ) -> PyResult<()> {
        let context = "Controller.perceive";
        let points = parse_points(&points).map_err(|f| f.into_pyerr(py, context))?;
        let origin = parse_origin(origin.as_ref()).map_err(|f| f.into_pyerr(py, context))?;
        self.inner
            .perceive(&points, origin)
            .map_err(|e| PyFailure::Core(e).into_pyerr(py, context))
    }

    /// The map the controller plans on at ``points`` (K, 2) [m, world xy]: heights (K,) [m]
    /// and whether each rests on observations (K,) (always on the exact map).
    fn map_query<'py>(
        &self,
        py: Python<'py>,
        points: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<HeightsAndKnown<'py>> {
        check_shape("points", points.shape(), &[None, Some(2)])
            .map_err(|f| f.into_pyerr(py, "Controller.map_query"))?;
        let xy = to_vec(&points);
        let map = self.inner.terrain();
        let heights: Vec<f64> = xy.chunks_exact(2).map(|p| map.height(p[0], p[1])).collect();
        let known: Vec<bool> = xy
            .chunks_exact(2)
            .map(|p| map.is_known(p[0], p[1]))
            .collect();
        Ok((heights.into_pyarray(py), known.into_pyarray(py)))
    }

    /// The ground the controller plans on at ``points`` (K, 2) [m, world xy]: heights (K,) [m]
    /// and unit normals (K, 3) (``TerrainMap::height_and_normal``, the query the stance and
    /// foothold logic make). A state estimator that takes its ground from here stays in the
    /// frame of the controller's own map: on a perceived map fused in the estimate's frame, a
    /// drifted estimate then reads the ground its feet stand on in that map rather than the
    /// world's ground under a shifted foot.
    ///
    /// Raises:
    ///     ShapeError: ``points`` is not (K, 2). NonFiniteError: a coordinate is not finite.
    fn map_height_and_normal<'py>(
        &self,
        py: Python<'py>,
        points: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<HeightsAndNormals<'py>> {
        heights_and_normals(
            py,
            "Controller.map_height_and_normal",
            "points",
            self.inner.terrain(),
            &points,
        )
    }

    /// Whether the controller plans on a perceived map.
    #[getter]
    fn perceived(&self) -> bool {
        self.inner.terrain().is_perceived()
    }

    /// Enters landing mode (for a drop): legs held ready under the hips, each a stance leg from
    /// its touchdown; the robot stands once settled.
    fn start_landing(&mut self) {
        self.inner.start_landing();
    }

    /// Slope of the terrain map ahead along the heading [rad] (positive uphill), fitted to the
    /// ground from the torso to ``distance`` [m] ahead at the last step's pose; None before the
    /// first step.
    #[pyo3(signature = (distance=0.6))]
    fn slope_ahead(&self, distance: f64) -> Option<f64> {
        self.inner.slope_ahead(distance)
    }

    /// Whether the controller is in landing mode.
    #[getter]
    fn is_landing(&self) -> bool {
        self.inner.is_landing()
    }

    /// The set-point (CoM x, y [m], yaw [rad]) the command has integrated to from the start,
    /// or None before the first step.
    fn setpoint(&self) -> Option<(f64, f64, f64)> {
        self.inner.setpoint().map(|[x, y, yaw]| (x, y, yaw))
    }

    /// Counters: mpc_solves, mpc_fallbacks, mpc_backend_fallbacks (solves the configured
    /// backend did not converge on, answered by clarabel), solve_times_s and solve_iterations
    /// (arrays), max_torque_ratio, gait_switches, forced_switches, deferred_switch_steps,
    /// slips (stance-foot slips the friction estimate counted), switches ((n, 2): time, margin).
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.stats();
        let d = PyDict::new(py);
        d.set_item("mpc_solves", s.mpc_solves)?;
        d.set_item("mpc_fallbacks", s.mpc_fallbacks)?;
        d.set_item("mpc_solver_builds", self.inner.mpc_solver_builds())?;
        d.set_item("mpc_backend_fallbacks", self.inner.mpc_backend_fallbacks())?;
        d.set_item("solve_times_s", s.solve_times_s.clone().into_pyarray(py))?;
        d.set_item(
            "solve_iterations",
            s.solve_iterations.clone().into_pyarray(py),
        )?;
        d.set_item("max_torque_ratio", s.max_torque_ratio)?;
        d.set_item("gait_switches", s.gait_switches)?;
        d.set_item("forced_switches", s.forced_switches)?;
        d.set_item("deferred_switch_steps", s.deferred_switch_steps)?;
        d.set_item("slips", s.slips)?;
        let switches: Vec<f64> = s.switches.iter().flat_map(|&(t, m)| [t, m]).collect();
        d.set_item(
            "switches",
            switches.into_pyarray(py).reshape([s.switches.len(), 2])?,
        )?;
        Ok(d)
    }

    /// The last step's commanded forces (4, 3) [N, world], planned contacts (4,), joint torques
    /// (12,) [N·m] after (`tau`) and before (`tau_requested`) saturation, the support margin
    /// [m], the time it spent on the terrain (`terrain_s` [s]: footholds, swing apexes, the
    /// look for a gap ahead), each swinging foot's touchdown target (`swing_targets` (4, 3)
    /// [m, world], NaN rows in stance) and whether the foothold search found it safe
    /// (`foothold_safe`: per leg True, False or None in stance or with the search off), and the
    /// friction coefficient it plans with (`mu`: the online estimate, lowered by slips).
    fn last_output<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = self.inner.last_output();
        let d = PyDict::new(py);
        let forces: Vec<f64> = out.forces.iter().flatten().copied().collect();
        d.set_item("forces", forces.into_pyarray(py).reshape([4, 3])?)?;
        d.set_item("contact", out.contact.to_vec())?;
        d.set_item("tau", out.tau.to_vec().into_pyarray(py))?;
        d.set_item("tau_requested", out.tau_requested.to_vec().into_pyarray(py))?;
        d.set_item("support_margin", out.support_margin)?;
        d.set_item("terrain_s", out.terrain_s)?;
        let targets: Vec<f64> = out
            .swing_targets
            .iter()
            .flat_map(|t| t.unwrap_or([f64::NAN; 3]))
            .collect();
        d.set_item("swing_targets", targets.into_pyarray(py).reshape([4, 3])?)?;
        d.set_item("foothold_safe", out.foothold_safe.to_vec())?;
        d.set_item("mu", out.mu)?;
        Ok(d)
    }
}
