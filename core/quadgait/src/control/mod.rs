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
//! it applies the plan's step ⌊t / dt_mpc⌋, not the first step held. The MPC is solved on its
//! period and also whenever a leg's planned contact changes
//! ([`ControllerConfig::solve_on_contact_change`]); its reference velocity carries the integral
//! of the velocity error ([`ControllerConfig::velocity_integral_gain`]). A stance leg asking for
//! more torque than its motors have gets the closest torque-feasible foot force rather than a
//! per-joint clamp ([`ControllerConfig::stance_force_projection`]). Gait-dependent settings
//! (swing apex, foothold inset) are in [`GaitTuning`].
//!
//! The code is split by concern, so that each part of a step reads as one piece: this module
//! holds the controller's state and the step's order; the settings ([`ControllerConfig`],
//! [`GaitTuning`]) and each stage (which legs are down, the command, the latency prediction,
//! swing and reach, the MPC's plan, the joint torques, the friction estimate, the terrain's
//! signals) are private modules, each an `impl Controller` block of its own. A step computes the
//! robot's kinematics once ([`RobotData`]) and every stage reads them.

mod command;
mod config;
mod contacts;
mod friction_estimate;
mod latency;
mod mpc_plan;
mod swing;
mod terrain_signals;
mod torques;

#[cfg(test)]
mod tests;

use std::collections::VecDeque;

use nalgebra::{Vector2, Vector3};

pub use config::{ControllerConfig, GaitTuning, GRAVITY, SPOT_Q_WEIGHTS};

use crate::decider::{DecisionContext, GaitDecider};
use crate::error::{Error, Result};
use crate::friction::FrictionEstimate;
use crate::gait::{Gait, GaitScheduler};
use crate::height_map::PerceivedMap;
use crate::inertia::MassProperties;
use crate::mpc::record::MpcRecord;
use crate::mpc::ConvexMpc;
use crate::observation::ObservedController;
use crate::robot::{Leg, SpotGeometry};
use crate::robot_data::RobotData;
use crate::state::{Command, RobotState};
use crate::support::support_margin;
use crate::swing::SwingTrajectory;
use crate::terrain::TerrainMap;

/// Counters of what the controller did, for metrics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ControllerStats {
    /// MPC solves attempted.
    pub mpc_solves: u64,
    /// Solves that did not return `Solved`, answered by the fallback.
    pub mpc_fallbacks: u64,
    /// Wall-clock time of each successful solve \[s\] (the first 10 000).
    pub solve_times_s: Vec<f64>,
    /// clarabel's interior-point iterations of each successful solve (the first 10 000).
    pub solve_iterations: Vec<u32>,
    /// Largest |τ| / limit before saturation, over the run.
    pub max_torque_ratio: f64,
    /// Gait switches made.
    pub gait_switches: u64,
    /// Switches made after the longest wait, whatever their margin.
    pub forced_switches: u64,
    /// Physics steps a due switch was held back for lack of support margin.
    pub deferred_switch_steps: u64,
    /// Time \[s\] and support margin \[m\] of each switch (most recent 1000).
    pub switches: Vec<(f64, f64)>,
    /// Stance-foot slips the friction estimate counted ([`crate::friction`]).
    pub slips: u64,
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
    /// Commanded ground reaction force per leg, world frame \[N\] (zero in swing).
    pub forces: [[f64; 3]; 4],
    /// Planned contact per leg.
    pub contact: [bool; 4],
    /// Support margin of the planned stance feet \[m\] (see [`crate::support`]); `None` with
    /// no foot planned on the ground.
    pub support_margin: Option<f64>,
    /// Time this step spent on the terrain \[s\]: the footholds and their search, the swing apex
    /// over obstacles and the look for a gap ahead (`quadgait bench controller` reports it).
    pub terrain_s: f64,
    /// Touchdown target of each swinging leg's foot centre [m, world] (`None` in stance).
    pub swing_targets: [Option<[f64; 3]>; 4],
    /// Whether the foothold search found a safe spot for each swinging leg's target (`None` in
    /// stance or with the search off): `false` means every candidate in reach failed the
    /// safety test and the target is the search's fallback.
    pub foothold_safe: [Option<bool>; 4],
    /// The friction coefficient the MPC and the foothold search plan with now (the online
    /// estimate, [`ControllerConfig::friction_estimate`]).
    pub mu: f64,
}

/// A swinging leg's foothold search: the heuristic's foothold it ran for, the spot it chose and
/// whether that spot passed the safety test.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Searched {
    nominal: Vector2<f64>,
    choice: Vector2<f64>,
    safe: bool,
}

/// One step's command, kept for the latency prediction ([`Controller::predict_latency`]).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pending {
    /// Ground reaction force per leg [N, world] (zero in swing).
    forces: [[f64; 3]; 4],
    /// Joint torques [N·m], saturated.
    tau: [f64; 12],
    /// Planned contact per leg.
    contact: [bool; 4],
}

/// Landing mode: the legs are held ready under the hips and each becomes a stance leg when its
/// foot reaches the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Landing {
    touched: [bool; 4],
    first_touch: Option<f64>,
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
    mpc: ConvexMpc,
    plan: Option<ForcePlan>,
    swing: [Option<SwingTrajectory>; 4],
    /// Per swinging leg: the heuristic's foothold at the last search and the spot chosen then.
    searched: [Option<Searched>; 4],
    command: Command,
    time: f64,
    steps_since_solve: usize,
    steps_per_solve: usize,
    stats: ControllerStats,
    last: StepOutput,
    /// Integral of the heading-frame velocity error (vx, vy) [m/s], added to the MPC's
    /// reference velocity.
    v_bias: [f64; 2],
    /// The set-point (CoM x, y [m], yaw [rad]): the integrated command from the start pose, and
    /// the same dragged to within the error limit of the robot (what the reference starts at).
    setpoint_ideal: Option<[f64; 3]>,
    setpoint: [f64; 3],
    /// Position-tracking correction to the command: heading-frame vx, vy [m/s], yaw rate [rad/s].
    track: [f64; 3],
    /// Ground height under the start position (for the constant and sine references).
    start_ground: Option<f64>,
    /// When the pending gait change was requested [s].
    switch_requested_at: Option<f64>,
    landing: Option<Landing>,
    /// Base position and yaw at the last step (for terrain queries ahead of the robot).
    last_pose: Option<([f64; 3], f64)>,
    last_mpc_cost: f64,
    /// Steps by which the periodic solves are moved earlier (see [`Controller::stagger_mpc`]).
    mpc_offset: usize,
    /// The MPC problems solved since recording was switched on (None: off).
    mpc_records: Option<Vec<MpcRecord>>,
    /// The gait selector this controller runs itself (None: the caller requests gaits).
    decider: Option<GaitDecider>,
    /// What was commanded in each of the last steps, oldest first: what is still on its way to
    /// the robot under [`ControllerConfig::latency_compensation_s`].
    pending: VecDeque<Pending>,
    /// The forward speed cap before a gap too wide to step over [m/s] (None: no such gap ahead),
    /// and the steps until the next look.
    gap_cap: Option<f64>,
    gap_check_in: usize,
    /// Looks in a row that found no such gap.
    gap_clear_checks: usize,
    /// The gait the robot walked in before it stopped and stood at a gap.
    stood_from: Option<Gait>,
    /// The fusion state of `terrain` when it is perceived ([`ControllerConfig::perceived_map`]).
    perceived: Option<PerceivedMap>,
    /// Per stance leg: the foot-centre target its last swing was aimed at [m, world].
    touchdown_target: [Option<Vector3<f64>>; 4],
    /// The ground's μ as the slips of stance feet tell it ([`ControllerConfig::friction_estimate`]).
    friction: Option<FrictionEstimate>,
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
        let mut scheduler = GaitScheduler::new(gait, config.gait_params(gait))?;
        // A gait started from rest begins where its first legs lift off; if every leg is then
        // in the air (pronk), start at the next touchdown instead: from rest there is no
        // vertical velocity to fly with, and a flight from standing is a free fall of the whole
        // swing time (0.12 s, 7 cm) onto folded knees.
        let mut probe = scheduler.clone();
        probe.advance(config.sim_dt)?;
        if !probe.contacts().iter().any(|&c| c) {
            let wait = Leg::ALL
                .iter()
                .filter_map(|&leg| probe.time_to_touchdown(leg))
                .fold(f64::INFINITY, f64::min);
            if wait.is_finite() {
                // Land just past the touchdown instant, so that the first step is in stance.
                scheduler.advance(config.sim_dt + wait + 1e-9)?;
            }
        }
        let (perceived, terrain) = match &config.perceived_map {
            None => (None, terrain),
            Some(map) => {
                let (state, grid) = PerceivedMap::new(map.clone(), &terrain)?;
                (Some(state), grid)
            }
        };
        let mpc = ConvexMpc::new(config.mpc.clone())?;
        let friction = config
            .friction_estimate
            .map(|f| FrictionEstimate::new(f, config.mpc.mu()))
            .transpose()?;
        // The MPC runs every k physics steps, k the nearest whole number to dt_mpc / dt_sim.
        let steps_per_solve = ((config.mpc.dt() / config.sim_dt).round() as usize).max(1);
        Ok(Self {
            geometry: SpotGeometry::default(),
            mass,
            terrain,
            scheduler,
            tuning: GaitTuning::for_gait(gait),
            tuned_gait: gait,
            mpc,
            plan: None,
            swing: [None, None, None, None],
            searched: [None; 4],
            command: Command::default(),
            time: 0.0,
            steps_since_solve: usize::MAX,
            steps_per_solve,
            stats: ControllerStats::default(),
            last: StepOutput::default(),
            v_bias: [0.0; 2],
            setpoint_ideal: None,
            setpoint: [0.0; 3],
            track: [0.0; 3],
            start_ground: None,
            switch_requested_at: None,
            landing: None,
            last_pose: None,
            last_mpc_cost: 0.0,
            mpc_offset: 0,
            mpc_records: None,
            decider: None,
            pending: VecDeque::new(),
            gap_cap: None,
            gap_check_in: 0,
            gap_clear_checks: 0,
            stood_from: None,
            perceived,
            friction,
            touchdown_target: [None; 4],
            config,
        })
    }

    /// Fuses a height scan's world-frame ray hits `points` \[m\] (NaN rows: rays without a hit)
    /// into the perceived map, stamped with the controller's time; with the sensor's `origin`
    /// [m, world], the free space along each ray is carved too ([`crate::height_map`]).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] (`perceived_map`) when the controller plans on the exact map;
    /// [`Error::NonFinite`] for an infinite coordinate or a non-finite origin (nothing is fused
    /// then).
    pub fn perceive(&mut self, points: &[[f64; 3]], origin: Option<[f64; 3]>) -> Result<()> {
        let Some(state) = self.perceived.as_mut() else {
            return Err(Error::InvalidConfig {
                field: "perceived_map",
                reason: "is off: this controller plans on the exact map".to_owned(),
            });
        };
        state.fuse(&mut self.terrain, points, origin, self.time)?;
        Ok(())
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// Counters so far.
    #[must_use]
    pub fn stats(&self) -> &ControllerStats {
        &self.stats
    }

    /// Clarabel solvers the MPC has built so far (one per QP layout kept, see
    /// [`ConvexMpc::solver_builds`]).
    #[must_use]
    pub fn mpc_solver_builds(&self) -> u32 {
        self.mpc.solver_builds()
    }

    /// MPC solves the configured backend did not converge on, answered by clarabel instead
    /// (see [`ConvexMpc::backend_fallbacks`]); not counted in [`ControllerStats::mpc_fallbacks`].
    #[must_use]
    pub fn mpc_backend_fallbacks(&self) -> u64 {
        self.mpc.backend_fallbacks()
    }

    /// Starts (`true`) or stops and clears (`false`) recording every MPC problem this controller
    /// solves, for replay through the MPC backends ([`crate::mpc::record`]).
    pub fn record_mpc_problems(&mut self, on: bool) {
        self.mpc_records = on.then(Vec::new);
    }

    /// The MPC problems recorded since the last call (empty when recording is off).
    pub fn take_mpc_records(&mut self) -> Vec<MpcRecord> {
        self.mpc_records
            .as_mut()
            .map(std::mem::take)
            .unwrap_or_default()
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
        let already = self.scheduler.pending().map(|p| p.gait) == Some(gait);
        self.scheduler
            .request(gait, self.config.gait_params(gait))?;
        if self.scheduler.pending().is_none() {
            self.switch_requested_at = None;
        } else if !already {
            self.switch_requested_at = Some(self.time);
        }
        Ok(())
    }

    /// The gait clock's cycle phase in [0, 1).
    #[must_use]
    pub fn gait_phase(&self) -> f64 {
        self.scheduler.phase()
    }

    /// Whether a requested gait change is waiting for its phase-safe instant.
    #[must_use]
    pub fn switch_pending(&self) -> bool {
        self.scheduler.pending().is_some()
    }

    /// Whether [`request_gait`](Self::request_gait)`(gait)` would be accepted now: the gait
    /// running, or one the scheduler can switch to at some phase-safe instant.
    #[must_use]
    pub fn can_switch_to(&self, gait: Gait) -> bool {
        let mut probe = self.scheduler.clone();
        probe.request(gait, self.config.gait_params(gait)).is_ok()
    }

    /// The terrain this controller plans on.
    #[must_use]
    pub fn terrain(&self) -> &TerrainMap {
        &self.terrain
    }

    /// The objective of the last successful MPC solve (0 before any).
    #[must_use]
    pub fn last_mpc_cost(&self) -> f64 {
        self.last_mpc_cost
    }

    /// Moves this controller's periodic MPC solves `offset` physics steps earlier in their
    /// period (from the second solve on), so that robots simulated side by side do not all
    /// solve on the same step.
    pub fn stagger_mpc(&mut self, offset: usize) {
        self.mpc_offset = offset % self.steps_per_solve;
    }

    /// The set-point (CoM x, y \[m\], yaw \[rad\]) the command has integrated to from the start
    /// pose, `None` before the first step. With [`ControllerConfig::track_position`] the
    /// reference starts from it (dragged to within the error limit).
    #[must_use]
    pub fn setpoint(&self) -> Option<[f64; 3]> {
        self.setpoint_ideal
    }

    /// Gives the controller a gait selector to run itself (None: none, the caller requests
    /// gaits): from the next step, at the first step and every decision period after it, the
    /// decider chooses the gait and its speed replaces the command's forward velocity
    /// ([`crate::decider`]).
    pub fn set_decider(&mut self, decider: Option<GaitDecider>) {
        self.decider = decider;
    }

    /// The gait selector the controller runs, if any.
    #[must_use]
    pub fn decider(&self) -> Option<&GaitDecider> {
        self.decider.as_ref()
    }

    /// One physics step: torques [N·m] for `state` under `command`.
    ///
    /// # Errors
    /// [`Error::NonFinite`]/[`Error::Shape`] for a bad state or command,
    /// [`Error::InvalidConfig`] for an out-of-range command; never returns non-finite torques.
    pub fn step(&mut self, state: &RobotState, command: &Command) -> Result<[f64; 12]> {
        command.validate()?;
        let predicted = self.predict_latency(state);
        let state = &predicted;
        // The kinematics of the joint angles this step plans with: every stage below reads them.
        let data = RobotData::new(&self.geometry, &self.mass, &state.q);
        let command = &self.run_decider(state, &data, command)?;
        let terrain_start = std::time::Instant::now();
        let command = &self.stop_before_gap(state, command)?;
        let mut terrain_s = terrain_start.elapsed().as_secs_f64();
        self.ramp_command(command);
        self.integrate_velocity_error(state);
        let r_world_body = state.rotation();
        let p_base = Vector3::from(state.p_base_world);

        // Feet in the world frame.
        let p_foot_world = data.feet_body.map(|p_body| p_base + r_world_body * p_body);

        let yaw = state.euler()[2];
        self.last_pose = Some((state.p_base_world, yaw));
        let com_world = p_base + r_world_body * data.body.com_body;
        self.update_setpoint(com_world, yaw);

        // Gait: contacts now, lift-offs start swing trajectories.
        let was_contact = self.planned_contacts();
        self.advance_gait(&p_foot_world, com_world)?;
        if self.scheduler.current() != self.tuned_gait {
            self.tuned_gait = self.scheduler.current();
            self.tuning = GaitTuning::for_gait(self.tuned_gait);
        }
        self.update_landing(&p_foot_world);
        let contact = self.planned_contacts();
        self.update_swings(
            state,
            &r_world_body,
            &p_foot_world,
            [was_contact, contact],
            &mut terrain_s,
        )?;

        // MPC on its period (and whenever there is no plan).
        self.steps_since_solve = self.steps_since_solve.saturating_add(1);
        let contact_changed = self.config.solve_on_contact_change && contact != was_contact;
        if self.plan.is_none() || self.steps_since_solve >= self.steps_per_solve || contact_changed
        {
            let first = self.stats.mpc_solves == 0;
            self.solve_mpc(state, &data, com_world, &p_foot_world, &contact)?;
            self.steps_since_solve = if first { self.mpc_offset } else { 0 };
        }
        let forces = self.current_forces(&contact);

        let tau = self.leg_torques(state, &data, &p_foot_world, &contact, &forces);
        let tau_requested = tau;
        self.estimate_friction(
            state,
            &p_foot_world,
            &data.foot_jacobians,
            &contact,
            &forces,
        )?;
        let project = contact.map(|c| c && self.config.stance_force_projection);
        let tau = self.saturate(tau, &state.q, &data.foot_jacobians, project)?;
        self.time += self.config.sim_dt;
        let stance_xy: Vec<[f64; 2]> = Leg::ALL
            .iter()
            .filter(|leg| contact[leg.index()])
            .map(|leg| [p_foot_world[leg.index()].x, p_foot_world[leg.index()].y])
            .collect();
        self.remember_command(Pending {
            forces,
            tau,
            contact,
        });
        self.last = StepOutput {
            tau,
            tau_requested,
            forces,
            contact,
            support_margin: support_margin(&stance_xy, [com_world.x, com_world.y]),
            terrain_s,
            swing_targets: std::array::from_fn(|i| {
                self.swing[i]
                    .as_ref()
                    .filter(|_| !contact[i])
                    .map(|traj| traj.target().into())
            }),
            mu: self.mpc.config().mu(),
            foothold_safe: std::array::from_fn(|i| {
                self.searched[i]
                    .filter(|_| !contact[i])
                    .map(|done| done.safe)
            }),
        };
        Ok(tau)
    }
}

/// The observation's view of the controller ([`crate::observation`] does not know the controller).
impl ObservedController for Controller {
    fn gait(&self) -> Gait {
        Controller::gait(self)
    }

    fn gait_phase(&self) -> f64 {
        Controller::gait_phase(self)
    }

    fn mpc_fallbacks(&self) -> u64 {
        self.stats.mpc_fallbacks
    }

    fn gait_switches(&self) -> u64 {
        self.stats.gait_switches
    }

    fn last_mpc_cost(&self) -> f64 {
        Controller::last_mpc_cost(self)
    }

    fn terrain(&self) -> &TerrainMap {
        Controller::terrain(self)
    }

    fn pending_gait(&self) -> Option<Gait> {
        self.scheduler.pending().map(|p| p.gait)
    }

    fn tracked_command(&self) -> [f64; 3] {
        let c = self.effective_command();
        [c.vx, c.vy, c.yaw_rate]
    }

    fn slope_ahead(&self, distance: f64) -> Option<f64> {
        Controller::slope_ahead(self, distance)
    }
}

/// The decider's view of the controller that owns it ([`crate::decider`]).
impl DecisionContext for Controller {
    fn can_switch_to(&self, gait: Gait) -> bool {
        Controller::can_switch_to(self, gait)
    }
}

/// `leg`'s three entries of a 12-vector (legs FL, FR, HL, HR × hx, hy, kn).
fn leg_q(q: &[f64; 12], leg: Leg) -> [f64; 3] {
    let i = 3 * leg.index();
    [q[i], q[i + 1], q[i + 2]]
}
