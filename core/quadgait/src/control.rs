//! The locomotion controller: gait scheduler → footholds → convex MPC → swing trajectories →
//! joint torques, one call per physics step.
//!
//! Stance legs apply the MPC's ground reaction forces through the leg Jacobian,
//! τ = Jᵀ R_world_bodyᵀ (−f) (the foot pushes the ground with −f so the ground pushes the robot
//! with f), plus light joint damping. Swing legs follow a swing trajectory with a Cartesian PD and
//! gravity feed-forward. Every torque is saturated at the SDK limits (the knee's by angle), and a
//! non-finite torque is an error, never an output.
//!
//! Between MPC solves the controller follows the solved force trajectory: at time t after a solve
//! it applies the plan's step ⌊t / dt_mpc⌋, not the first step held.

use nalgebra::{Matrix3, Vector3};

use crate::error::{Error, Result};
use crate::foothold::{nominal_hip_body, plan_foothold, FootholdConfig, FootholdQuery};
use crate::gait::{Gait, GaitParams, GaitScheduler};
use crate::inertia::MassProperties;
use crate::kinematics::{foot_jacobian, foot_position};
use crate::mpc::{static_force_distribution, ConvexMpc, MpcConfig, MpcProblem};
use crate::robot::{leg_torque_limits, Leg, SpotGeometry};
use crate::state::{Command, RobotState};
use crate::swing::SwingTrajectory;
use crate::terrain::TerrainMap;

/// Standard gravity [m/s²].
pub const GRAVITY: f64 = 9.81;

/// Controller settings (see each field for its unit and default).
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerConfig {
    /// Physics time step the controller is called at [s]; default 0.002.
    pub sim_dt: f64,
    /// MPC settings (horizon, period, weights, friction).
    pub mpc: MpcConfig,
    /// Swing apex height above the higher end point [m]; default 0.10.
    pub swing_height: f64,
    /// Swing Cartesian stiffness per axis, body frame [N/m]; default (1500, 1500, 1500).
    pub swing_kp: [f64; 3],
    /// Swing Cartesian damping per axis, body frame [N·s/m]; default (40, 40, 40).
    pub swing_kd: [f64; 3],
    /// Joint damping added to stance legs [N·m·s/rad]; default 0.5.
    pub stance_damping: f64,
    /// Largest command change per second: (vx, vy [m/s²], yaw rate [rad/s²]); default (1, 1, 2).
    pub command_rate: [f64; 3],
    /// Foothold heuristic settings.
    pub foothold: FootholdConfig,
}

/// MPC state weights for a Spot-sized robot (roll, pitch, yaw, x, y, z, ω, v): Cheetah's
/// weights are for a 9 kg robot whose forces are a quarter of Spot's, so attitude and height are
/// weighted up to keep the same balance against the force weight.
pub const SPOT_Q_WEIGHTS: [f64; 12] = [
    20.0, 20.0, 10.0, 5.0, 5.0, 100.0, 0.5, 0.5, 0.5, 2.0, 2.0, 2.0,
];

/// Controller settings that depend on the gait (see [`GaitTuning::for_gait`]). `None` fields
/// take the [`ControllerConfig`] value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaitTuning {
    /// MPC state weights (roll, pitch, yaw, x, y, z, ω, v), units as
    /// [`MpcConfig::q_weights`]; `None`: `ControllerConfig::mpc`'s.
    pub q_weights: Option<[f64; 12]>,
    /// Swing apex height above the higher end point [m]; `None`: `ControllerConfig::swing_height`.
    pub swing_height: Option<f64>,
    /// Lateral shift of every foothold towards the body's mid-plane [m] (0: under the hip
    /// pitch joint).
    pub foothold_inset: f64,
    /// Factor on the foothold's capture-point gain `sqrt(h / g)`; `None`:
    /// `ControllerConfig::foothold`'s.
    pub capture_gain_scale: Option<f64>,
}

impl GaitTuning {
    /// The default tuning of `gait` for a Spot-class robot.
    #[must_use]
    pub fn for_gait(gait: Gait) -> Self {
        let base = Self {
            q_weights: None,
            swing_height: None,
            foothold_inset: 0.0,
            capture_gain_scale: None,
        };
        dev_tuning(gait, base)
    }
}

// TEMPORARY development hooks (QG_* environment variables); removed before hand-off.
fn dev_f(name: &str) -> Option<f64> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}
fn dev_v<const N: usize>(name: &str) -> Option<[f64; N]> {
    let v: Vec<f64> = std::env::var(name)
        .ok()?
        .split(',')
        .filter_map(|x| x.trim().parse().ok())
        .collect();
    v.try_into().ok()
}
fn dev_tuning(gait: Gait, mut t: GaitTuning) -> GaitTuning {
    if std::env::var("QG_GAIT").ok().as_deref() != Some(gait.name()) {
        return t;
    }
    if let Some(v) = dev_v::<12>("QG_Q") {
        t.q_weights = Some(v);
    }
    if let Some(v) = dev_f("QG_SWING_H") {
        t.swing_height = Some(v);
    }
    if let Some(v) = dev_f("QG_INSET") {
        t.foothold_inset = v;
    }
    if let Some(v) = dev_f("QG_CAPTURE") {
        t.capture_gain_scale = Some(v);
    }
    t
}
fn dev_params(gait: Gait) -> GaitParams {
    let mut p = GaitParams::for_gait(gait);
    if std::env::var("QG_GAIT").ok().as_deref() == Some(gait.name()) {
        if let Some(v) = dev_f("QG_PERIOD") {
            p.period = v;
        }
        if let Some(v) = dev_f("QG_DUTY") {
            p.duty = v;
        }
    }
    p
}

impl Default for ControllerConfig {
    fn default() -> Self {
        let mpc = MpcConfig::builder()
            .q_weights(SPOT_Q_WEIGHTS)
            .f_max(dev_f("QG_FMAX").unwrap_or(600.0))
            .build()
            .unwrap_or_default();
        Self {
            sim_dt: 0.002,
            mpc,
            swing_height: 0.10,
            swing_kp: [1500.0; 3],
            swing_kd: [40.0; 3],
            stance_damping: 0.5,
            command_rate: [1.0, 1.0, 2.0],
            foothold: FootholdConfig::default(),
        }
    }
}

impl ControllerConfig {
    /// Checks every field.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the field and its allowed range.
    pub fn validate(&self) -> Result<()> {
        let range = |field: &'static str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(Error::InvalidConfig {
                    field,
                    reason: format!("must be in [{lo}, {hi}], got {v}"),
                })
            }
        };
        range("sim_dt", self.sim_dt, 1e-4, 0.01)?;
        range("swing_height", self.swing_height, 0.0, 0.4)?;
        for v in self.swing_kp {
            range("swing_kp", v, 0.0, 1e5)?;
        }
        for v in self.swing_kd {
            range("swing_kd", v, 0.0, 1e4)?;
        }
        range("stance_damping", self.stance_damping, 0.0, 20.0)?;
        for v in self.command_rate {
            range("command_rate", v, 1e-3, 100.0)?;
        }
        if self.mpc.dt() < self.sim_dt {
            return Err(Error::InvalidConfig {
                field: "mpc.dt",
                reason: format!("must be ≥ sim_dt = {}, got {}", self.sim_dt, self.mpc.dt()),
            });
        }
        Ok(())
    }
}

/// Counters of what the controller did, for metrics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ControllerStats {
    /// MPC solves attempted.
    pub mpc_solves: u64,
    /// Solves that did not return `Solved`, answered by the fallback.
    pub mpc_fallbacks: u64,
    /// Wall-clock time of each solve [s] (most recent 10 000).
    pub solve_times_s: Vec<f64>,
    /// Largest |τ| / limit before saturation, over the run.
    pub max_torque_ratio: f64,
}

/// A force plan: world-frame ground reaction forces per leg per MPC step, from `t_start`.
#[derive(Debug, Clone)]
struct ForcePlan {
    t_start: f64,
    forces: Vec<[[f64; 3]; 4]>,
}

/// What the controller computed on its last step (for logging and plots).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepOutput {
    /// Joint torques [N·m], saturated.
    pub tau: [f64; 12],
    /// Joint torques [N·m] before saturation (what the controller asked for; `tau` is this
    /// clamped at the limits), for diagnosing which joint runs out of torque in which phase.
    pub tau_requested: [f64; 12],
    /// Commanded ground reaction force per leg, world frame [N] (zero in swing).
    pub forces: [[f64; 3]; 4],
    /// Planned contact per leg.
    pub contact: [bool; 4],
}

/// The controller: one value per robot.
#[derive(Debug)]
pub struct Controller {
    config: ControllerConfig,
    geometry: SpotGeometry,
    mass: MassProperties,
    terrain: TerrainMap,
    scheduler: GaitScheduler,
    /// The tuning in force and the gait it belongs to (updated when the scheduler switches).
    tuning: GaitTuning,
    tuned_gait: Gait,
    /// Foothold settings of the current gait (the config's with the tuning's capture gain).
    foothold_config: FootholdConfig,
    mpc: ConvexMpc,
    plan: Option<ForcePlan>,
    swing: [Option<SwingTrajectory>; 4],
    command: Command,
    time: f64,
    steps_since_solve: usize,
    steps_per_solve: usize,
    stats: ControllerStats,
    last: StepOutput,
}

impl Controller {
    /// A controller for a robot with link inertials `mass` on `terrain`, starting in `gait`.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for an invalid configuration or mass model.
    pub fn new(
        config: ControllerConfig,
        mass: MassProperties,
        terrain: TerrainMap,
        gait: Gait,
    ) -> Result<Self> {
        config.validate()?;
        let mass = mass.validated()?;
        let mut scheduler = GaitScheduler::new(gait, dev_params(gait))?;
        // A gait started from rest begins where its first legs lift off; if that instant has no
        // foot on the ground (pronk), start at the next touchdown instead: from rest there is no
        // vertical velocity to fly with, and a flight from standing is a free fall of the whole
        // swing time (0.2 s, 20 cm) onto folded knees.
        if !scheduler.contacts().iter().any(|&c| c) {
            let wait = Leg::ALL
                .iter()
                .filter_map(|&leg| scheduler.time_to_touchdown(leg))
                .fold(f64::INFINITY, f64::min);
            if wait.is_finite() && wait > 0.0 {
                scheduler.advance(wait + 1e-9)?;
            }
        }
        let mut mpc = ConvexMpc::new(config.mpc.clone())?;
        let tuning = GaitTuning::for_gait(gait);
        mpc.set_weights(
            tuning.q_weights.unwrap_or(config.mpc.q_weights()),
            config.mpc.r_weight(),
        )?;
        let foothold_config = foothold_config_for(&config.foothold, &tuning)?;
        // The MPC runs every k physics steps, k the nearest whole number to dt_mpc / dt_sim.
        let steps_per_solve = ((config.mpc.dt() / config.sim_dt).round() as usize).max(1);
        Ok(Self {
            geometry: SpotGeometry::default(),
            mass,
            terrain,
            scheduler,
            tuning,
            tuned_gait: gait,
            foothold_config,
            mpc,
            plan: None,
            swing: [None, None, None, None],
            command: Command::default(),
            time: 0.0,
            steps_since_solve: usize::MAX,
            steps_per_solve,
            stats: ControllerStats::default(),
            last: StepOutput::default(),
            config,
        })
    }

    /// Counters so far.
    #[must_use]
    pub fn stats(&self) -> &ControllerStats {
        &self.stats
    }

    /// What the last step computed.
    #[must_use]
    pub fn last_output(&self) -> &StepOutput {
        &self.last
    }

    /// The current gait.
    #[must_use]
    pub fn gait(&self) -> Gait {
        self.scheduler.current()
    }

    /// Requests a gait change; it happens at the scheduler's next phase-safe moment.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for invalid gait parameters.
    pub fn request_gait(&mut self, gait: Gait) -> Result<()> {
        self.scheduler.request(gait, dev_params(gait))
    }

    /// One physics step: torques [N·m] for `state` under `command`.
    ///
    /// # Errors
    /// [`Error::NonFinite`]/[`Error::Shape`] for a bad state or command,
    /// [`Error::InvalidConfig`] for an out-of-range command; never returns non-finite torques.
    pub fn step(&mut self, state: &RobotState, command: &Command) -> Result<[f64; 12]> {
        command.validate()?;
        self.ramp_command(command);
        let r_world_body = state.rotation();
        let p_base = Vector3::from(state.p_base_world);
        let v_base = Vector3::from(state.v_base_world);
        let w_world = state.w_base_world();

        // Feet in the world frame, and their velocities.
        let mut p_foot_world = [Vector3::zeros(); 4];
        let mut jacobians = [Matrix3::zeros(); 4];
        for leg in Leg::ALL {
            let q = leg_q(&state.q, leg);
            let p_body = foot_position(&self.geometry, leg, q);
            p_foot_world[leg.index()] = p_base + r_world_body * p_body;
            jacobians[leg.index()] = foot_jacobian(&self.geometry, leg, q);
        }

        // Gait: contacts now, lift-offs start swing trajectories.
        let was_contact = self.scheduler.contacts();
        self.scheduler.advance(self.config.sim_dt)?;
        if self.scheduler.current() != self.tuned_gait {
            self.retune(self.scheduler.current())?;
        }
        let contact = self.scheduler.contacts();
        let body = self.mass.composite(&self.geometry, &state.q);
        let com_world = p_base + r_world_body * body.com_body;
        for leg in Leg::ALL {
            let i = leg.index();
            if contact[i] {
                self.swing[i] = None;
                continue;
            }
            let target = self.foothold(leg, state, &r_world_body)?;
            let elapsed = self.swing_elapsed(leg);
            match &mut self.swing[i] {
                Some(traj) if !was_contact[i] => {
                    traj.set_target(elapsed, target)?;
                }
                slot => {
                    let duration = self.scheduler.swing_duration();
                    *slot = Some(SwingTrajectory::new(
                        p_foot_world[i],
                        target,
                        self.tuning.swing_height.unwrap_or(self.config.swing_height),
                        duration,
                    )?);
                }
            }
        }

        // MPC on its period (and whenever there is no plan).
        self.steps_since_solve = self.steps_since_solve.saturating_add(1);
        if self.plan.is_none() || self.steps_since_solve >= self.steps_per_solve {
            self.solve_mpc(state, &body, com_world, &p_foot_world)?;
            self.steps_since_solve = 0;
        }
        let forces = self.current_forces(&contact);

        // Torques.
        let r_body_world = r_world_body.transpose();
        let g_body = r_body_world * Vector3::new(0.0, 0.0, -GRAVITY);
        let mut tau = [0.0; 12];
        for leg in Leg::ALL {
            let i = leg.index();
            let jac = jacobians[i];
            let qd = Vector3::from(leg_q(&state.qd, leg));
            let leg_tau = if contact[i] {
                let f = Vector3::from(forces[i]);
                jac.transpose() * (r_body_world * (-f)) - self.config.stance_damping * qd
            } else if let Some(traj) = &self.swing[i] {
                let (p_des, v_des, _a_des) = traj.sample(self.swing_elapsed(leg));
                let p_rel = p_des - p_base;
                let p_des_body = r_body_world * p_rel;
                let v_des_body = r_body_world * (v_des - v_base - w_world.cross(&p_rel));
                let p_body = r_body_world * (p_foot_world[i] - p_base);
                let v_body = jac * qd;
                let kp = Matrix3::from_diagonal(&Vector3::from(self.config.swing_kp));
                let kd = Matrix3::from_diagonal(&Vector3::from(self.config.swing_kd));
                let f_body = kp * (p_des_body - p_body) + kd * (v_des_body - v_body);
                jac.transpose() * f_body
            } else {
                -self.config.stance_damping * qd
            };
            let leg_tau = leg_tau
                + self
                    .mass
                    .leg_gravity_torques(&self.geometry, leg, leg_q(&state.q, leg), g_body);
            tau[3 * i..3 * i + 3].copy_from_slice(leg_tau.as_slice());
        }
        let tau_requested = tau;
        let tau = self.saturate(tau, &state.q)?;
        self.time += self.config.sim_dt;
        self.last = StepOutput {
            tau,
            tau_requested,
            forces,
            contact,
        };
        Ok(tau)
    }

    /// Switches the gait-dependent settings to `gait`'s tuning.
    fn retune(&mut self, gait: Gait) -> Result<()> {
        let tuning = GaitTuning::for_gait(gait);
        self.mpc.set_weights(
            tuning.q_weights.unwrap_or(self.config.mpc.q_weights()),
            self.config.mpc.r_weight(),
        )?;
        self.foothold_config = foothold_config_for(&self.config.foothold, &tuning)?;
        self.tuning = tuning;
        self.tuned_gait = gait;
        Ok(())
    }

    fn ramp_command(&mut self, target: &Command) {
        let dt = self.config.sim_dt;
        let [rx, ry, rw] = self.config.command_rate;
        let approach =
            |cur: f64, goal: f64, rate: f64| cur + (goal - cur).clamp(-rate * dt, rate * dt);
        self.command = Command {
            vx: approach(self.command.vx, target.vx, rx),
            vy: approach(self.command.vy, target.vy, ry),
            yaw_rate: approach(self.command.yaw_rate, target.yaw_rate, rw),
            height: approach(self.command.height, target.height, 0.2),
        };
    }

    /// Time since `leg` lifted off [s]: its swing progress times its trajectory's duration (a
    /// gait switch may change the gait's swing duration mid-swing; the trajectory keeps its own).
    fn swing_elapsed(&self, leg: Leg) -> f64 {
        let progress = self.scheduler.leg_phase(leg).progress();
        match &self.swing[leg.index()] {
            Some(traj) => progress * traj.duration(),
            None => progress * self.scheduler.swing_duration(),
        }
    }

    /// The touchdown point (foot-sphere centre) of `leg`'s current swing, world frame.
    fn foothold(
        &self,
        leg: Leg,
        state: &RobotState,
        r_world_body: &Matrix3<f64>,
    ) -> Result<Vector3<f64>> {
        let p_base = Vector3::from(state.p_base_world);
        let inset = Vector3::new(0.0, -leg.side_sign() * self.tuning.foothold_inset, 0.0);
        let hip_world = p_base + r_world_body * (nominal_hip_body(&self.geometry, leg) + inset);
        let yaw = state.euler()[2];
        let (s, c) = yaw.sin_cos();
        let v_cmd_world = Vector3::new(
            c * self.command.vx - s * self.command.vy,
            s * self.command.vx + c * self.command.vy,
            0.0,
        );
        let terrain = |x: f64, y: f64| {
            let (h, n) = self.terrain.height_and_normal(x, y);
            (h, [n.x, n.y, n.z])
        };
        let query = FootholdQuery {
            p_hip_world: hip_world,
            p_base_world: p_base,
            v_base_world: Vector3::from(state.v_base_world),
            v_cmd_world,
            yaw_rate_cmd: self.command.yaw_rate,
            time_to_touchdown: self.scheduler.time_to_touchdown(leg).unwrap_or(0.0),
            stance_duration: self.scheduler.stance_duration(),
            height: self.command.height,
        };
        let foothold = plan_foothold(&self.foothold_config, &query, &terrain)?;
        // The planner returns the ground point; the foot centre sits one radius along the normal.
        Ok(foothold.position + self.geometry.foot_radius * foothold.normal)
    }

    fn solve_mpc(
        &mut self,
        state: &RobotState,
        body: &crate::inertia::CompositeBody,
        com_world: Vector3<f64>,
        p_foot_world: &[Vector3<f64>; 4],
    ) -> Result<()> {
        let n = self.config.mpc.horizon();
        let dt = self.config.mpc.dt();
        let [roll, pitch, yaw] = state.euler();
        let w = state.w_base_world();
        let r_world_body = state.rotation();
        // The CoM moves with the torso; its velocity adds ω × (com − base).
        let v_com = Vector3::from(state.v_base_world) + w.cross(&(r_world_body * body.com_body));
        let x0 = [
            roll,
            pitch,
            yaw,
            com_world.x,
            com_world.y,
            com_world.z,
            w.x,
            w.y,
            w.z,
            v_com.x,
            v_com.y,
            v_com.z,
            -GRAVITY,
        ];
        // Reference: integrate the ramped command from the current pose; height above the ground
        // under the torso; level attitude.
        let cmd = self.command;
        let com_offset_z = (r_world_body * body.com_body).z;
        let mut x_ref = Vec::with_capacity(n);
        let (mut px, mut py, mut psi) = (com_world.x, com_world.y, yaw);
        for _ in 0..n {
            let (s, c) = psi.sin_cos();
            let vx = c * cmd.vx - s * cmd.vy;
            let vy = s * cmd.vx + c * cmd.vy;
            px += vx * dt;
            py += vy * dt;
            psi += cmd.yaw_rate * dt;
            let ground = self.terrain.height(px, py);
            x_ref.push([
                0.0,
                0.0,
                psi,
                px,
                py,
                ground + cmd.height + com_offset_z,
                0.0,
                0.0,
                cmd.yaw_rate,
                vx,
                vy,
                0.0,
                -GRAVITY,
            ]);
        }
        let contact = self.scheduler.contact_schedule(n, dt)?;
        // Foot positions over the horizon: stance feet stay; a swinging foot lands where its
        // trajectory ends (only matters once the schedule puts it in contact).
        let mut r_foot = Vec::with_capacity(n);
        for (k, reference) in x_ref.iter().enumerate() {
            let com_k = if k == 0 {
                com_world
            } else {
                Vector3::new(reference[3], reference[4], reference[5])
            };
            let mut rk = [[0.0; 3]; 4];
            for leg in Leg::ALL {
                let i = leg.index();
                let foot = match &self.swing[i] {
                    Some(traj) => traj.target(),
                    None => p_foot_world[i],
                };
                let r = foot - com_k;
                rk[i] = [r.x, r.y, r.z];
            }
            r_foot.push(rk);
        }
        let normal = Leg::ALL.map(|leg| {
            let p = p_foot_world[leg.index()];
            let (_, nrm) = self.terrain.height_and_normal(p.x, p.y);
            [nrm.x, nrm.y, nrm.z]
        });
        let inertia =
            self.mass
                .planning_inertia(&self.geometry, &state.q, &self.scheduler.contacts(), body);
        let inertia_body = [
            [inertia[(0, 0)], inertia[(0, 1)], inertia[(0, 2)]],
            [inertia[(1, 0)], inertia[(1, 1)], inertia[(1, 2)]],
            [inertia[(2, 0)], inertia[(2, 1)], inertia[(2, 2)]],
        ];
        let problem = MpcProblem {
            x0,
            x_ref: &x_ref,
            contact: &contact,
            r_foot: &r_foot,
            normal,
            mass: body.mass,
            inertia_body,
            yaw,
        };
        self.stats.mpc_solves += 1;
        let t_start = self.time;
        match self.mpc.solve(&problem) {
            Ok(solution) => {
                if self.stats.solve_times_s.len() < 10_000 {
                    self.stats.solve_times_s.push(solution.solve_time_s);
                }
                self.plan = Some(ForcePlan {
                    t_start,
                    forces: solution.forces.clone(),
                });
            }
            Err(Error::MpcNotSolved { .. }) => {
                // Fallback: keep following the previous plan (shifted in time); with none, or one
                // that has run out, share the weight among the stance legs.
                self.stats.mpc_fallbacks += 1;
                let usable = self
                    .plan
                    .as_ref()
                    .is_some_and(|p| ((t_start - p.t_start) / dt).floor() < p.forces.len() as f64);
                if !usable {
                    let forces = static_force_distribution(body.mass, contact[0], normal);
                    self.plan = Some(ForcePlan {
                        t_start,
                        forces: vec![forces; n],
                    });
                }
            }
            Err(other) => return Err(other),
        }
        Ok(())
    }

    /// The plan's forces at the current time, zero for legs not in contact now.
    fn current_forces(&self, contact: &[bool; 4]) -> [[f64; 3]; 4] {
        let Some(plan) = &self.plan else {
            return [[0.0; 3]; 4];
        };
        let k = ((self.time - plan.t_start) / self.config.mpc.dt())
            .floor()
            .max(0.0) as usize;
        let mut forces = plan.forces[k.min(plan.forces.len() - 1)];
        for (f, &c) in forces.iter_mut().zip(contact) {
            if !c {
                *f = [0.0; 3];
            }
        }
        forces
    }

    fn saturate(&mut self, mut tau: [f64; 12], q: &[f64; 12]) -> Result<[f64; 12]> {
        for leg in Leg::ALL {
            let limits = leg_torque_limits(q[3 * leg.index() + 2]);
            for j in 0..3 {
                let i = 3 * leg.index() + j;
                if !tau[i].is_finite() {
                    return Err(Error::NonFinite {
                        name: "tau",
                        index: i,
                        value: tau[i],
                    });
                }
                let ratio = tau[i].abs() / limits[j];
                if ratio > self.stats.max_torque_ratio {
                    self.stats.max_torque_ratio = ratio;
                }
                tau[i] = tau[i].clamp(-limits[j], limits[j]);
            }
        }
        Ok(tau)
    }
}

/// `base` with the capture-point gain of `tuning`, if it sets one.
fn foothold_config_for(base: &FootholdConfig, tuning: &GaitTuning) -> Result<FootholdConfig> {
    match tuning.capture_gain_scale {
        Some(scale) => FootholdConfig::builder()
            .workspace_radius(base.workspace_radius())
            .gravity(base.gravity())
            .yaw_gain(base.yaw_gain())
            .capture_gain_scale(scale)
            .build(),
        None => Ok(*base),
    }
}

fn leg_q(q: &[f64; 12], leg: Leg) -> [f64; 3] {
    let i = 3 * leg.index();
    [q[i], q[i + 1], q[i + 2]]
}
