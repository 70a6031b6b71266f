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

use std::collections::VecDeque;

use nalgebra::{Matrix3, UnitQuaternion, Vector2, Vector3};

use crate::decider::{DecisionInputs, GaitDecider};
use crate::error::{Error, Result};
use crate::foothold::{nominal_hip_body, plan_foothold, FootholdConfig, FootholdQuery};
use crate::foothold_search::{FootholdSearch, SearchQuery};
use crate::friction::{FrictionConfig, FrictionEstimate, StanceFoot};
use crate::gait::{Gait, GaitParams, GaitScheduler};
use crate::height_map::{PerceivedMap, PerceivedMapConfig};
use crate::holes::hole_ahead;
use crate::inertia::MassProperties;
use crate::kinematics::{foot_jacobian, foot_position};
use crate::mpc::record::MpcRecord;
use crate::mpc::{static_force_distribution, ConvexMpc, MpcConfig, MpcProblem};
use crate::observation::BaseMeasurement;
use crate::reference::{fit_plane, ReferenceModel};
use crate::robot::{leg_torque_limits, Leg, SpotGeometry};
use crate::state::{Command, RobotState};
use crate::support::support_margin;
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
    /// Whether the MPC is also solved at once whenever a leg's planned contact changes
    /// (touchdown or lift-off), not only on its period; default true.
    ///
    /// The MPC's contact plan is sampled at the start of each of its steps, so between periodic
    /// solves a leg that touches down mid-step gets no force until the plan's next step (up to
    /// one MPC step, 33 ms, of a 150 ms bound stance), and a leg that lifts off mid-step takes
    /// away force the plan counted on. Solving at the event makes step 0 of the plan start with
    /// the true contact set. Measured: bound at 1 m/s went from a 29° pitch and a fall to 4°;
    /// the trot's peak torque ratio at 1.5 m/s dropped from 1.65 to 1.16. The extra solves cost
    /// two per leg per gait cycle.
    pub solve_on_contact_change: bool,
    /// Integral gain on the horizontal velocity error [1/s]; default 1.0; 0 turns it off.
    ///
    /// The MPC and the foothold heuristic are proportional controllers, and every touchdown takes
    /// a little forward momentum (the foot lands still moving): measured, the trot ran 5 % and
    /// the pronk 9 % under the command. The integral of the heading-frame velocity error is
    /// added to the MPC's reference velocity (not to the foothold's, whose hip prediction must
    /// use the real command), so the steady-state error goes to zero.
    pub velocity_integral_gain: f64,
    /// Bound on the integral's velocity offset, per axis: `limit[0] + limit[1] · |command|`
    /// ([m/s], fraction); default (0.05, 0.25). Keeps a stuck or pushed robot from winding up.
    pub velocity_integral_limit: [f64; 2],
    /// Whether a stance leg whose torques exceed the limits gets the torque-feasible foot force
    /// closest to the planned one instead of a per-joint clamp; default true.
    ///
    /// Clamping one joint changes the foot force along the direction that joint alone pushes;
    /// for the hip pitch that is along the shank, i.e. mostly the weight support, and the hip
    /// pitch is what saturates in fast bounds (the MPC knows the friction cone, not the
    /// motors). The closest feasible force keeps the support and gives up the horizontal part.
    /// Measured on a 0.3 s / duty 0.55 bound at 2 m/s: peak pitch 22.7° → 7.8°.
    pub stance_force_projection: bool,
    /// How the MPC's reference height and attitude are made; default
    /// [`ReferenceModel::TerrainHeight`].
    pub reference: ReferenceModel,
    /// Whether the robot is held on the set-point trajectory (the integrated command from the
    /// start pose); default false.
    ///
    /// The MPC's reference starts at the current pose at every solve, so without tracking a push
    /// leaves a permanent offset in position and heading. With tracking, the set-point error
    /// times [`position_gain`](Self::position_gain) is added to the velocity command (at most
    /// 0.5 m/s and 0.5 rad/s), which pulls the robot back onto the trajectory.
    pub track_position: bool,
    /// Gain from set-point error to velocity command [1/s]; default 2.0.
    pub position_gain: f64,
    /// Largest offset of the tracked set-point from the robot, horizontal [m] (the set-point is
    /// dragged along beyond it); default 0.3. Keeps a robot that is held back (stalled, pushed
    /// far) from being asked to make up metres at once.
    pub position_error_limit: f64,
    /// Smallest support margin [m] (CoM projection inside the stance feet's polygon, see
    /// [`crate::support`]) at which a gait switch is made; default 0.02. A switch whose margin
    /// would be smaller waits for a later phase-safe instant, for at most
    /// [`transition_max_delay_s`](Self::transition_max_delay_s).
    pub transition_min_margin: f64,
    /// Longest wait for a switch with enough margin [s]; default 1.0. After it, the switch is
    /// made at the next phase-safe instant whatever the margin (and counted as forced).
    pub transition_max_delay_s: f64,
    /// Joint damping of stance legs in landing mode [N·m·s/rad]; default 3.0.
    pub landing_damping: f64,
    /// Duty factor of the trot (the stance fraction of its 0.5 s cycle), in [0.5, 0.85];
    /// default 0.6, the gait table's. Above 0.5 both diagonal pairs are down together twice a
    /// cycle. On a rough 30° incline 0.7 climbed in 8 of 20 seeds against 1 of 10 at 0.6, but
    /// 0.65 climbed in none of 10: see the README's incline notes.
    pub trot_duty: f64,
    /// Terrain-aware foothold selection around the heuristic's foothold; default off
    /// ([`FootholdSearch::off`]). Measured on the rough incline: see the README's incline notes.
    pub foothold_search: FootholdSearch,
    /// Whether the swing control adds the feed-forward force `Λ a` (the swing trajectory's
    /// acceleration times the foot's apparent mass) to its PD; default true.
    ///
    /// A trot swing of 0.2 s with a 0.10 m apex asks for up to 58 m/s² at the foot, about
    /// 100 N on Spot's leg: without it, the 1500 N/m PD lags the trajectory by centimetres and
    /// the foot comes down at 1.7–2.6 m/s instead of at rest. Measured on a smooth 30° incline:
    /// touchdown speed 0.3–0.4 → 0.05–0.1 m/s, and the trot climbs at 0.5 m/s where it crept at
    /// 0.1 m/s and fell (the impacts and slips ate the plan's friction margin).
    pub swing_feedforward: bool,
    /// Whether a leg scheduled in stance whose foot is still above the terrain map (a late
    /// touchdown, or a foot that lost the ground) reaches down for it with the swing PD instead
    /// of pushing the planned force into the air; default true.
    ///
    /// The planned force on an unloaded leg accelerates the foot at hundreds of m/s²: measured
    /// on the rough 30° incline, stance feet flew at 4–8 m/s and struck with 600–700 N. The
    /// controller sees no contact forces; the map (it plans on the same one the simulation
    /// uses) and the foot's kinematics tell it the foot's clearance. Measured: 30° climbed in
    /// 40 of 40 seeds with it, 33 of 40 without (`quadgait scenario incline --no-reach`).
    pub reach_for_ground: bool,
    /// The known delay between the state the controller reads and the moment its torque takes
    /// effect [s], in [0, 0.05]; default 0 (no compensation).
    ///
    /// With a delay, every feedback term (MPC, swing PD, foothold heuristic) acts on a state
    /// that is this old by the time its torque is applied. The controller then predicts the
    /// state forward by the delay before it plans ([`Controller::predict_latency`]): the base
    /// moves with its measured velocity, accelerated by the ground forces it commanded in the
    /// last delay (already sent, not yet applied) and gravity; the attitude turns with the
    /// measured rate; the joints move with their measured rates. Measured: see the README's
    /// robustness notes.
    pub latency_compensation_s: f64,
    /// Plan on a map perceived by a height scan ([`crate::height_map`], fed by
    /// [`Controller::perceive`]) over the given terrain's extent instead of on the terrain
    /// itself; default None (the exact map).
    pub perceived_map: Option<PerceivedMapConfig>,
    /// Lower the μ the MPC and the foothold search plan with when loaded stance feet slide
    /// ([`crate::friction`]); default None: plan with `mpc.mu` throughout.
    pub friction_estimate: Option<FrictionConfig>,
}

/// Joint armature of the simulated motors [kg·m²] (`SimOptions.joint_armature` in the MJCF);
/// the swing feed-forward's leg inertia includes it.
const LEG_ARMATURE: f64 = 0.02;

/// Added to the inverse apparent mass of a swinging foot [1/kg]: caps the feed-forward's mass at
/// 10 kg along a stretched leg, where `J M⁻¹ Jᵀ` loses rank (the leg's own mass is 4.4 kg).
const FOOT_INERTIA_FLOOR: f64 = 0.1;

/// A stance foot this far above the terrain map [m] is not down yet. Measured on the rough 30°
/// incline (40 seeds, before the foothold freeze of [`SEARCH_UNTIL`]): 0.025 m climbs in 31,
/// 0.015 m in 34, 0.008 m and 0.005 m in 38.
const TOUCH_CLEARANCE: f64 = 0.008;
/// On a perceived map, a stance foot is down within this many standard deviations of the map's
/// height under it beyond [`TOUCH_CLEARANCE`] (each vertex's fusion variance, at most
/// [`MAP_SIGMA_CAP`]; an unseen vertex's is infinite). Measured on the perceived per-gait map
/// (20 seeds): with 0 the trot climbed the 0.75 incline in 16 and the bound crossed the 0.5
/// stepping stones in 14; with 2, 20 and 20.
const TOUCH_SIGMAS: f64 = 2.0;
/// Largest map standard deviation counted in the touchdown test, the swing's obstacles and the
/// foothold search's noise [m] (an unseen vertex's is infinite).
const MAP_SIGMA_CAP: f64 = 0.01;
/// How far into the ground a stance foot that is not down reaches [m] (0.01 m: 36 of the 40
/// climbs above, against 38 at 0.02 m).
const REACH_DEPTH: f64 = 0.02;
/// A stance foot that is not down and is farther than this from its swing's target [m] reaches
/// for the ground at the target instead of under itself.
const REACH_TARGET_DISTANCE: f64 = 0.02;

/// Fraction of a swing after which its foothold is no longer searched again. Measured on the
/// rough 30° incline (40 seeds): 0.5 climbs in 35, 0.7 in 40; never freezing also climbs (38)
/// but asks for swing torques of 3.6 times a limit. Moving the frozen choice along with the
/// heuristic's late corrections instead: 22 of 40.
const SEARCH_UNTIL: f64 = 0.7;

/// How far the heuristic's foothold may move before the spot chosen for it is searched again
/// [m]: half the default lattice spacing, so the choice follows a drifting foothold lattice
/// point by lattice point, and a swing costs a handful of searches instead of one per step.
const RESEARCH_DISTANCE: f64 = 0.01;

/// How far ahead of the front hips the controller looks for a gap it cannot step over [m]: the
/// stop from 1 m/s at [`GAP_DECELERATION`] (0.63 m) plus [`GAP_STANDOFF`], plus room to see the
/// far rim of a gap the gait can cross.
const GAP_LOOKAHEAD: f64 = 1.5;
/// Deceleration planned for a stop before a gap [m/s²]: below the command ramp's 1 m/s², so the
/// ramped command follows the speed cap.
const GAP_DECELERATION: f64 = 0.8;
/// Where the front hips stop before a gap's rim [m]: a front foot at rest lands about under its
/// hip, and the foothold search keeps it a further 7.5 cm from the rim.
const GAP_STANDOFF: f64 = 0.2;
/// Physics steps between two looks for a gap ahead (20 ms at 2 ms: the body moves 2 cm).
const GAP_CHECK_STEPS: usize = 10;
/// Looks in a row without a gap ahead before a robot standing at one walks on (0.5 s).
const GAP_CLEAR_CHECKS: usize = 25;
/// Below this speed [m/s], stopped before a gap, the robot stands (the trot steps in place
/// otherwise).
const STAND_SPEED: f64 = 0.1;
/// Clearance of the foot sphere over an obstacle on the swing's path [m].
const SWING_OBSTACLE_CLEARANCE: f64 = 0.03;
/// Highest apex a swing raises to clear an obstacle [m].
const SWING_OBSTACLE_APEX_MAX: f64 = 0.2;
/// Samples in time along a swing checked for obstacles.
const SWING_PATH_SAMPLES: usize = 32;

/// MPC state weights for a Spot-sized robot (roll, pitch, yaw, x, y, z, ω, v): Cheetah's
/// weights are for a 9 kg robot whose forces are a quarter of Spot's, so attitude and height are
/// weighted up to keep the same balance against the force weight.
pub const SPOT_Q_WEIGHTS: [f64; 12] = [
    20.0, 20.0, 10.0, 5.0, 5.0, 100.0, 0.5, 0.5, 0.5, 2.0, 2.0, 2.0,
];

/// Controller settings that depend on the gait ([`GaitTuning::for_gait`]); the controller
/// switches to the new gait's tuning when the scheduler switches gaits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaitTuning {
    /// Factor on [`ControllerConfig::swing_height`] (1: the configured apex height).
    pub swing_height_scale: f64,
    /// Lateral shift of every foothold towards the body's mid-plane [m] (0: under the hip
    /// pitch joint, 0.166 m from the mid-plane).
    pub foothold_inset: f64,
}

impl GaitTuning {
    /// The tuning of `gait` for a Spot-class robot:
    ///
    /// | gait | swing height scale | foothold inset [m] |
    /// |---|---|---|
    /// | pace | 1.0 | 0.08 |
    /// | bound | 0.6 | 0 |
    /// | pronk | 0.8 | 0 |
    /// | others | 1.0 | 0 |
    ///
    /// Why: in a pace the two stance feet are on one side, 0.166 m from the centre of mass,
    /// and Spot's roll inertia is small, so their weight rolls the body over within a swing
    /// (measured: 56° and a fall within 0.8 s) unless lateral forces cancel that moment, which
    /// pushes the hip roll motor (lever 0.11 m from the hip roll axis) into saturation. Footholds
    /// 8 cm in (0.086 m from the mid-plane, still outside the roll axes) shorten that lever arm
    /// by half: pace at 0.5 m/s then needs no more than 0.9 of any torque limit. Bound and
    /// pronk swings are short (0.12 s); a lower apex lowers the vertical swing acceleration and
    /// the touchdown speed: with a 0.06 m instead of a 0.10 m apex the bound at 1 m/s lands its
    /// feet at 1.8 instead of 3.1 m/s and its peak contact force drops from 535 to 316 N (pronk:
    /// 0.08 m, 2.05 → 1.8 m/s); both gaits are for flat ground.
    #[must_use]
    pub fn for_gait(gait: Gait) -> Self {
        let (swing_height_scale, foothold_inset) = match gait {
            Gait::Pace => (1.0, 0.08),
            Gait::Bound => (0.6, 0.0),
            Gait::Pronk => (0.8, 0.0),
            Gait::Stand | Gait::Walk | Gait::Trot | Gait::Gallop => (1.0, 0.0),
        };
        Self {
            swing_height_scale,
            foothold_inset,
        }
    }
}

impl Default for ControllerConfig {
    fn default() -> Self {
        let mpc = MpcConfig::builder()
            .q_weights(SPOT_Q_WEIGHTS)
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
            solve_on_contact_change: true,
            velocity_integral_gain: 1.0,
            velocity_integral_limit: [0.05, 0.25],
            stance_force_projection: true,
            reference: ReferenceModel::default(),
            track_position: false,
            position_gain: 2.0,
            position_error_limit: 0.3,
            transition_min_margin: 0.02,
            transition_max_delay_s: 1.0,
            landing_damping: 3.0,
            trot_duty: Gait::Trot.default_params().duty,
            foothold_search: FootholdSearch::off(),
            swing_feedforward: true,
            reach_for_ground: true,
            latency_compensation_s: 0.0,
            perceived_map: None,
            friction_estimate: None,
        }
    }
}

impl ControllerConfig {
    /// The timing `gait` runs with: the gait table's, with [`trot_duty`](Self::trot_duty) for
    /// the trot.
    #[must_use]
    pub fn gait_params(&self, gait: Gait) -> GaitParams {
        let mut params = GaitParams::for_gait(gait);
        if gait == Gait::Trot {
            params.duty = self.trot_duty;
        }
        params
    }

    /// Checks every field.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the field and its allowed range.
    pub fn validate(&self) -> Result<()> {
        let range = crate::error::check_range;
        range("sim_dt", self.sim_dt, 1e-4, 0.01)?;
        range("swing_height", self.swing_height, 0.0, 0.4)?;
        for v in self.swing_kp {
            range("swing_kp", v, 0.0, 1e5)?;
        }
        for v in self.swing_kd {
            range("swing_kd", v, 0.0, 1e4)?;
        }
        range("stance_damping", self.stance_damping, 0.0, 20.0)?;
        range("trot_duty", self.trot_duty, 0.5, 0.85)?;
        for v in self.command_rate {
            range("command_rate", v, 1e-3, 100.0)?;
        }
        range(
            "velocity_integral_gain",
            self.velocity_integral_gain,
            0.0,
            100.0,
        )?;
        range(
            "velocity_integral_limit",
            self.velocity_integral_limit[0],
            0.0,
            2.0,
        )?;
        range(
            "velocity_integral_limit",
            self.velocity_integral_limit[1],
            0.0,
            1.0,
        )?;
        range("position_error_limit", self.position_error_limit, 0.0, 10.0)?;
        range(
            "transition_min_margin",
            self.transition_min_margin,
            -1.0,
            1.0,
        )?;
        range(
            "transition_max_delay_s",
            self.transition_max_delay_s,
            0.0,
            60.0,
        )?;
        range("landing_damping", self.landing_damping, 0.0, 50.0)?;
        range("position_gain", self.position_gain, 0.0, 20.0)?;
        range(
            "latency_compensation_s",
            self.latency_compensation_s,
            0.0,
            0.05,
        )?;
        self.reference.validate()?;
        self.foothold_search.validate()?;
        if let Some(map) = &self.perceived_map {
            map.validate()?;
        }
        if let Some(friction) = &self.friction_estimate {
            friction.validate()?;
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
    /// Wall-clock time of each successful solve [s] (the first 10 000).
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
    /// Time [s] and support margin [m] of each switch (most recent 1000).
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
    /// Commanded ground reaction force per leg, world frame [N] (zero in swing).
    pub forces: [[f64; 3]; 4],
    /// Planned contact per leg.
    pub contact: [bool; 4],
    /// Support margin of the planned stance feet [m] (see [`crate::support`]); `None` with
    /// no foot planned on the ground.
    pub support_margin: Option<f64>,
    /// Time this step spent on the terrain [s]: the footholds and their search, the swing apex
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

/// Largest position-tracking velocity correction [m/s].
const TRACK_SPEED_LIMIT: f64 = 0.5;
/// Largest position-tracking yaw-rate correction [rad/s].
const TRACK_YAW_RATE_LIMIT: f64 = 0.5;

/// Height of a foot above the ground below which landing mode counts it as touched down [m].
const TOUCHDOWN_CLEARANCE: f64 = 0.015;
/// Foot height below the hips held in the air in landing mode when falling at 2.5 m/s or faster
/// [m]: the legs reach further than in the standing pose (0.46 m) to leave more stroke for
/// braking before a knee reaches the ground (measured at 0.46 m: the knees touched down in drops
/// of 1.2 m, and at 1 m when pitched 15°).
const LANDING_READY_HEIGHT: f64 = 0.55;
/// Range of foot depth below its own hip in landing mode [m] (a tilted body's high legs cannot
/// reach the common foot height; at full stretch the knee is singular).
const LANDING_MAX_REACH: f64 = 0.56;
const LANDING_MIN_REACH: f64 = 0.38;
/// Time after the first touchdown after which landing mode, with every foot down, hands over
/// to the stand gait [s].
const LANDING_SETTLE_S: f64 = 0.5;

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

    /// Fuses a height scan's world-frame ray hits `points` [m] (NaN rows: rays without a hit)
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

    /// Enters landing mode (for a drop): every leg is held ready under its hip and becomes a
    /// stance leg (MPC forces, [`ControllerConfig::landing_damping`]) as its foot reaches the
    /// ground; half a second after the first touchdown with every foot down, the robot stands.
    /// The stand gait replaces the running gait at once.
    pub fn start_landing(&mut self) {
        self.scheduler = GaitScheduler::from_gait(Gait::Stand);
        self.tuned_gait = Gait::Stand;
        self.tuning = GaitTuning::for_gait(Gait::Stand);
        self.switch_requested_at = None;
        self.swing = [None, None, None, None];
        self.plan = None;
        self.landing = Some(Landing {
            touched: [false; 4],
            first_touch: None,
        });
    }

    /// Slope of the terrain map ahead of the robot along its heading [rad] (positive uphill):
    /// the least-squares slope of the ground heights sampled every 5 cm from the torso's centre
    /// to `distance` [m] ahead (clamped to [0.1, 5] m), at the pose of the last step; `None`
    /// before the first step.
    #[must_use]
    pub fn slope_ahead(&self, distance: f64) -> Option<f64> {
        let ([x, y, _], yaw) = self.last_pose?;
        let distance = if distance.is_finite() {
            distance.clamp(0.1, 5.0)
        } else {
            0.6
        };
        let (s, c) = yaw.sin_cos();
        let n = (distance / 0.05).round() as usize + 1;
        let samples: Vec<([f64; 2], f64)> = (0..n)
            .map(|k| {
                let d = distance * k as f64 / (n - 1) as f64;
                ([d, 0.0], self.terrain.height(x + c * d, y + s * d))
            })
            .collect();
        Some(fit_plane(&samples)[1].atan())
    }

    /// Whether the controller is in landing mode.
    #[must_use]
    pub fn is_landing(&self) -> bool {
        self.landing.is_some()
    }

    /// The set-point (CoM x, y [m], yaw [rad]) the command has integrated to from the start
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

    /// At a decision step of the decider, decides and requests the gait; returns the command
    /// to follow (the chosen gait's speed forward).
    fn run_decider(&mut self, state: &RobotState, command: &Command) -> Result<Command> {
        let Some(mut decider) = self.decider.take() else {
            return Ok(*command);
        };
        let mut decide = || -> Result<()> {
            if !decider.due() {
                return Ok(());
            }
            let body = self.mass.composite(&self.geometry, &state.q);
            let com = Vector3::from(state.p_base_world) + state.rotation() * body.com_body;
            let (p, q) = (state.p_base_world, state.quat_world_body);
            let (v, w) = (state.v_base_world, state.w_base_body);
            let inputs = DecisionInputs {
                base: BaseMeasurement {
                    qpos: [p[0], p[1], p[2], q[0], q[1], q[2], q[3]],
                    qvel: [v[0], v[1], v[2], w[0], w[1], w[2]],
                    com_x: com.x,
                    time_s: self.time,
                },
                command: [command.vx, command.vy, command.yaw_rate],
            };
            let gait = decider.decide(self, &inputs)?;
            if gait != self.gait() && self.can_switch_to(gait) {
                self.request_gait(gait)?;
            }
            Ok(())
        };
        let outcome = decide();
        let speed = decider.speed();
        self.decider = Some(decider);
        outcome?;
        Ok(Command {
            vx: speed.unwrap_or(command.vx),
            ..*command
        })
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
        let command = &self.run_decider(state, command)?;
        let terrain_start = std::time::Instant::now();
        let command = &self.stop_before_gap(state, command)?;
        let mut terrain_s = terrain_start.elapsed().as_secs_f64();
        self.ramp_command(command);
        self.integrate_velocity_error(state);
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

        let yaw = state.euler()[2];
        self.last_pose = Some((state.p_base_world, yaw));
        let body = self.mass.composite(&self.geometry, &state.q);
        let com_world = p_base + r_world_body * body.com_body;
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
        for leg in Leg::ALL {
            let i = leg.index();
            if self.landing.is_some() {
                continue;
            }
            if contact[i] {
                if let Some(traj) = self.swing[i].take() {
                    self.touchdown_target[i] = Some(traj.target());
                }
                self.searched[i] = None;
                continue;
            }
            self.touchdown_target[i] = None;
            let leg_start = std::time::Instant::now();
            let start = match &self.swing[i] {
                Some(traj) if !was_contact[i] => traj.start(),
                _ => p_foot_world[i],
            };
            let target = self.foothold(leg, state, &r_world_body, start)?;
            let elapsed = self.swing_elapsed(leg);
            let apex = self.swing_apex(start, target);
            terrain_s += leg_start.elapsed().as_secs_f64();
            match &mut self.swing[i] {
                Some(traj) if !was_contact[i] => {
                    traj.set_apex_height(apex)?;
                    traj.set_target(elapsed, target)?;
                }
                slot => {
                    let duration = self.scheduler.swing_duration();
                    *slot = Some(SwingTrajectory::new(
                        p_foot_world[i],
                        target,
                        apex,
                        duration,
                    )?);
                }
            }
        }

        // MPC on its period (and whenever there is no plan).
        self.steps_since_solve = self.steps_since_solve.saturating_add(1);
        let contact_changed = self.config.solve_on_contact_change && contact != was_contact;
        if self.plan.is_none() || self.steps_since_solve >= self.steps_per_solve || contact_changed
        {
            let first = self.stats.mpc_solves == 0;
            self.solve_mpc(state, &body, com_world, &p_foot_world, &contact)?;
            self.steps_since_solve = if first { self.mpc_offset } else { 0 };
        }
        let forces = self.current_forces(&contact);

        // Torques.
        let r_body_world = r_world_body.transpose();
        let g_body = r_body_world * Vector3::new(0.0, 0.0, -GRAVITY);
        let ready_feet = self
            .landing
            .map(|_| self.landing_ready_feet(&r_world_body, state.v_base_world[2]));
        let mut tau = [0.0; 12];
        for leg in Leg::ALL {
            let i = leg.index();
            let jac = jacobians[i];
            let qd = Vector3::from(leg_q(&state.qd, leg));
            let gravity =
                self.mass
                    .leg_gravity_torques(&self.geometry, leg, leg_q(&state.q, leg), g_body);
            let damping = if self.landing.is_some() {
                self.config.landing_damping
            } else {
                self.config.stance_damping
            };
            let reach = if contact[i] && self.config.reach_for_ground && self.landing.is_none() {
                self.ground_below(p_foot_world[i]).map(|below| {
                    // A foot short of its target when its stance begins (a hind foot lagging
                    // 12–14 cm behind its swing up a 20 cm stair) reaches on for the target,
                    // not straight down onto the tread below or the riser's edge (measured:
                    // the bound up the perceived 0.75 stairs, 13 of 20 against 10).
                    match self.touchdown_target[i] {
                        Some(t) if (t - p_foot_world[i]).xy().norm() > REACH_TARGET_DISTANCE => {
                            let (_, n) = self.terrain.height_and_normal(t.x, t.y);
                            t - REACH_DEPTH * n
                        }
                        _ => below,
                    }
                })
            } else {
                None
            };
            // The swing PD's foot force (body frame) towards a world point moving at `v_des`.
            let kp = Matrix3::from_diagonal(&Vector3::from(self.config.swing_kp));
            let kd = Matrix3::from_diagonal(&Vector3::from(self.config.swing_kd));
            let foot_pd = |p_des: Vector3<f64>, v_des: Vector3<f64>| {
                let p_rel = p_des - p_base;
                let p_des_body = r_body_world * p_rel;
                let v_des_body = r_body_world * (v_des - v_base - w_world.cross(&p_rel));
                let p_body = r_body_world * (p_foot_world[i] - p_base);
                kp * (p_des_body - p_body) + kd * (v_des_body - jac * qd)
            };
            let leg_tau = if let Some(ground) = reach {
                // Scheduled in stance but not yet down (or already up): the planned force would
                // fling the unloaded leg; reach for the ground under the foot instead.
                jac.transpose() * foot_pd(ground, Vector3::zeros())
            } else if contact[i] {
                let f = Vector3::from(forces[i]);
                jac.transpose() * (r_body_world * (-f)) - damping * qd
            } else if let Some(ready) = &ready_feet {
                // Ready, at rest relative to the body.
                let p_ready = r_body_world * ready[i];
                let p_body = r_body_world * (p_foot_world[i] - p_base);
                jac.transpose() * (kp * (p_ready - p_body) - kd * (jac * qd))
            } else if let Some(traj) = &self.swing[i] {
                let (p_des, v_des, a_des) = traj.sample(self.swing_elapsed(leg));
                let tau_pd = jac.transpose() * foot_pd(p_des, v_des);
                if self.config.swing_feedforward {
                    let f_ff = self.foot_inertia(leg, &state.q, &jac) * (r_body_world * a_des);
                    let tau_ff = jac.transpose() * f_ff;
                    let limits = leg_torque_limits(state.q[3 * i + 2]);
                    tau_pd + within_limits(tau_pd + gravity, tau_ff, limits)
                } else {
                    tau_pd
                }
            } else {
                -self.config.stance_damping * qd
            };
            let leg_tau = leg_tau + gravity;
            tau[3 * i..3 * i + 3].copy_from_slice(leg_tau.as_slice());
        }
        let tau_requested = tau;
        self.estimate_friction(state, &p_foot_world, &jacobians, &contact, &forces)?;
        let project = contact.map(|c| c && self.config.stance_force_projection);
        let tau = self.saturate(tau, &state.q, &jacobians, project)?;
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

    /// The delay of [`ControllerConfig::latency_compensation_s`] in physics steps.
    fn latency_steps(&self) -> usize {
        (self.config.latency_compensation_s / self.config.sim_dt).round() as usize
    }

    /// Keeps this step's command for the latency prediction.
    fn remember_command(&mut self, pending: Pending) {
        let steps = self.latency_steps();
        if steps == 0 {
            return;
        }
        self.pending.push_back(pending);
        while self.pending.len() > steps {
            self.pending.pop_front();
        }
    }

    /// `state` predicted forward by [`ControllerConfig::latency_compensation_s`] (itself when
    /// that is 0): the state the torque computed now will meet.
    ///
    /// Each physics step of the delay applies the command sent that many steps ago (the oldest
    /// first), as a single rigid body with swinging legs:
    /// - the base accelerates by the planned ground forces over the robot's mass, plus gravity,
    ///   and turns by their moment about the CoM through the whole robot's inertia;
    /// - a leg planned in swing accelerates by its torques less gravity through its own
    ///   joint-space mass matrix (the torso's motion and the velocity terms left out: a swing
    ///   trajectory asks for up to 58 m/s² at the foot, which over 10 ms is 0.6 m/s the swing
    ///   PD would otherwise damp against); a stance leg keeps its joint rates.
    ///
    /// Before there are enough commanded steps (the first steps), the missing ones count as
    /// holding the weight still.
    #[must_use]
    pub fn predict_latency(&self, state: &RobotState) -> RobotState {
        let steps = self.latency_steps();
        if steps == 0 {
            return *state;
        }
        let dt = self.config.sim_dt;
        let gravity = Vector3::new(0.0, 0.0, -GRAVITY);
        let body = self.mass.composite(&self.geometry, &state.q);
        let [w, x, y, z] = state.quat_world_body;
        let mut attitude = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        let r0 = attitude.to_rotation_matrix().into_inner();
        let com_rel = r0 * body.com_body;
        let feet_rel = Leg::ALL
            .map(|leg| r0 * foot_position(&self.geometry, leg, leg_q(&state.q, leg)) - com_rel);
        // The whole robot's inertia about its CoM (every leg's links counted, as for a rigid
        // body), not the MPC's torso-only planning inertia: the prediction is of what the robot
        // does with the forces over 10 ms, and with the torso's inertia alone its turn rate
        // came out about twice too fast (measured: the trot with 10 ms latency fell within 4 s
        // on flat ground).
        let inertia_body = self
            .mass
            .planning_inertia(&self.geometry, &state.q, &[false; 4], &body);
        let inertia_inv = (r0 * inertia_body * r0.transpose())
            .try_inverse()
            .unwrap_or_else(Matrix3::zeros);
        let g_body = r0.transpose() * gravity;
        let mut p = Vector3::from(state.p_base_world);
        let mut v = Vector3::from(state.v_base_world);
        let mut omega = r0 * Vector3::from(state.w_base_body);
        let (mut q, mut qd) = (state.q, state.qd);
        let missing = steps.saturating_sub(self.pending.len());
        for k in 0..steps {
            let command = k.checked_sub(missing).map(|i| &self.pending[i]);
            if let Some(c) = command {
                let force: Vector3<f64> = c.forces.iter().map(|f| Vector3::from(*f)).sum();
                let moment: Vector3<f64> = c
                    .forces
                    .iter()
                    .zip(&feet_rel)
                    .map(|(f, r)| r.cross(&Vector3::from(*f)))
                    .sum();
                v += (force / body.mass + gravity) * dt;
                omega += inertia_inv * moment * dt;
                for leg in Leg::ALL.iter().filter(|leg| !c.contact[leg.index()]) {
                    let i = 3 * leg.index();
                    let angles = leg_q(&q, *leg);
                    let m = self
                        .mass
                        .leg_mass_matrix(&self.geometry, *leg, angles, LEG_ARMATURE);
                    let hold = self
                        .mass
                        .leg_gravity_torques(&self.geometry, *leg, angles, g_body);
                    let tau = Vector3::new(c.tau[i], c.tau[i + 1], c.tau[i + 2]);
                    if let Some(m_inv) = m.try_inverse() {
                        let qdd = m_inv * (tau - hold);
                        for j in 0..3 {
                            qd[i + j] += qdd[j] * dt;
                        }
                    }
                }
            }
            p += v * dt;
            attitude = UnitQuaternion::from_scaled_axis(omega * dt) * attitude;
            for (angle, rate) in q.iter_mut().zip(&qd) {
                *angle += rate * dt;
            }
        }
        let quat = attitude.quaternion();
        let w_body = attitude.to_rotation_matrix().into_inner().transpose() * omega;
        let predicted = RobotState {
            p_base_world: p.into(),
            quat_world_body: [quat.w, quat.i, quat.j, quat.k],
            v_base_world: v.into(),
            w_base_body: w_body.into(),
            q,
            qd,
        };
        // A prediction that went non-finite (it cannot with finite inputs, but it must never
        // reach the torques) falls back to the measurement.
        let finite = predicted.p_base_world.iter().all(|v| v.is_finite())
            && predicted.v_base_world.iter().all(|v| v.is_finite())
            && predicted.w_base_body.iter().all(|v| v.is_finite())
            && predicted
                .q
                .iter()
                .chain(&predicted.qd)
                .all(|v| v.is_finite());
        if finite {
            predicted
        } else {
            *state
        }
    }

    /// Standard deviation of the perceived map's height at the vertex nearest (x, y) [m], at
    /// most [`MAP_SIGMA_CAP`] (which an unseen vertex gets); 0 on an exact map.
    fn map_sigma(&self, x: f64, y: f64) -> f64 {
        self.perceived
            .as_ref()
            .and_then(|m| {
                self.terrain
                    .nearest_vertex(x, y)
                    .and_then(|j| m.variance(j))
            })
            .map_or(0.0, |v| v.sqrt().min(MAP_SIGMA_CAP))
    }

    /// Where a stance foot (centre at `p_foot`) clear of the terrain map by more than
    /// [`TOUCH_CLEARANCE`] (on a perceived map, plus [`TOUCH_SIGMAS`] standard deviations of the
    /// map's height there) should reach to: [`REACH_DEPTH`] into the ground along its normal.
    /// None when the foot is down.
    fn ground_below(&self, p_foot: Vector3<f64>) -> Option<Vector3<f64>> {
        let (h, n) = self.terrain.height_and_normal(p_foot.x, p_foot.y);
        let clearance =
            (p_foot - Vector3::new(p_foot.x, p_foot.y, h)).dot(&n) - self.geometry.foot_radius;
        // On a perceived map the ground itself is known only to within its estimate's noise: a
        // foot resting on ground the map holds 8 mm low read as not down and pushed with the
        // reach's PD instead of its share of the weight.
        let sigma = self.map_sigma(p_foot.x, p_foot.y);
        (clearance > TOUCH_CLEARANCE + TOUCH_SIGMAS * sigma)
            .then(|| p_foot - (clearance + REACH_DEPTH) * n)
    }

    /// The swinging foot's apparent mass [kg], body axes: `Λ = (J M⁻¹ Jᵀ)⁻¹` for the leg's
    /// joint-space mass matrix `M` (with the model's joint armature), with `Λ⁻¹` shifted by
    /// [`FOOT_INERTIA_FLOOR`] so that a stretched leg's singular direction stays bounded.
    fn foot_inertia(&self, leg: Leg, q: &[f64; 12], jac: &Matrix3<f64>) -> Matrix3<f64> {
        let m = self
            .mass
            .leg_mass_matrix(&self.geometry, leg, leg_q(q, leg), LEG_ARMATURE);
        let Some(m_inv) = m.try_inverse() else {
            return Matrix3::zeros();
        };
        let lam_inv =
            jac * m_inv * jac.transpose() + Matrix3::from_diagonal_element(FOOT_INERTIA_FLOOR);
        lam_inv.try_inverse().unwrap_or_else(Matrix3::zeros)
    }

    /// Landing mode's ready foot positions relative to the base [m, world axes]: each foot
    /// vertically under its hip, every foot at one world height, so that a tilted body lands on
    /// all four feet at once instead of tipping over the first one down. The faster the fall
    /// (`vz` [m/s], world), the further below the hips' mean height that is (more stroke to
    /// brake in; a slow drop lands in the standing pose), within each leg's reach.
    fn landing_ready_feet(&self, r_world_body: &Matrix3<f64>, vz: f64) -> [Vector3<f64>; 4] {
        let hips = Leg::ALL.map(|leg| r_world_body * nominal_hip_body(&self.geometry, leg));
        let mean_hip_z = hips.iter().map(|h| h.z).sum::<f64>() / 4.0;
        let fall_speed = (-vz).max(0.0);
        let ready_height = self.command.height
            + (LANDING_READY_HEIGHT - self.command.height) * (fall_speed / 2.5).min(1.0);
        hips.map(|hip| {
            let foot_z = (mean_hip_z - ready_height)
                .clamp(hip.z - LANDING_MAX_REACH, hip.z - LANDING_MIN_REACH);
            Vector3::new(hip.x, hip.y, foot_z)
        })
    }

    /// The planned contacts: the scheduler's, or in landing mode the feet that have touched.
    fn planned_contacts(&self) -> [bool; 4] {
        match &self.landing {
            Some(landing) => landing.touched,
            None => self.scheduler.contacts(),
        }
    }

    /// Advances the gait clock one physics step. A switch due in this step is made only when the
    /// CoM lies at least [`ControllerConfig::transition_min_margin`] inside the polygon of the
    /// feet that will then be on the ground; otherwise it waits (re-queued after the step) for
    /// a later phase-safe instant, up to [`ControllerConfig::transition_max_delay_s`].
    fn advance_gait(&mut self, p_foot_world: &[Vector3<f64>; 4], com: Vector3<f64>) -> Result<()> {
        let dt = self.config.sim_dt;
        let Some(pending) = self.scheduler.pending().copied() else {
            return self.scheduler.advance(dt);
        };
        let mut probe = self.scheduler.clone();
        probe.advance(dt)?;
        if probe.pending().is_some() {
            // Not due in this step.
            self.scheduler = probe;
            return Ok(());
        }
        // The feet on the ground at the switch instant: at a phase-safe instant both gaits agree
        // on them, and the switch is due within this step, so they are those down now (the
        // probe's, after the rest of the step in the new gait, may have lifted off already).
        let contacts = self.scheduler.contacts();
        let feet: Vec<[f64; 2]> = Leg::ALL
            .iter()
            .filter(|leg| contacts[leg.index()])
            .map(|leg| [p_foot_world[leg.index()].x, p_foot_world[leg.index()].y])
            .collect();
        let margin = support_margin(&feet, [com.x, com.y]).unwrap_or(f64::NEG_INFINITY);
        let waited = self.switch_requested_at.map_or(0.0, |t| self.time - t);
        let forced = waited >= self.config.transition_max_delay_s;
        if margin >= self.config.transition_min_margin || forced {
            self.scheduler = probe;
            self.switch_requested_at = None;
            self.stats.gait_switches += 1;
            if margin < self.config.transition_min_margin {
                self.stats.forced_switches += 1;
            }
            if self.stats.switches.len() < 1000 {
                self.stats.switches.push((self.time + dt, margin));
            }
            return Ok(());
        }
        // Hold the switch back: run the current gait through this step, then queue it again.
        self.stats.deferred_switch_steps += 1;
        self.scheduler.cancel_request();
        self.scheduler.advance(dt)?;
        self.scheduler.request(pending.gait, pending.params)
    }

    /// Landing mode: latches touchdowns, and hands over to standing once settled.
    fn update_landing(&mut self, p_foot_world: &[Vector3<f64>; 4]) {
        let Some(landing) = &mut self.landing else {
            return;
        };
        for leg in Leg::ALL {
            let p = p_foot_world[leg.index()];
            let clearance = p.z - self.terrain.height(p.x, p.y) - self.geometry.foot_radius;
            if clearance < TOUCHDOWN_CLEARANCE {
                landing.touched[leg.index()] = true;
                landing.first_touch.get_or_insert(self.time);
            }
        }
        let settled = landing
            .first_touch
            .is_some_and(|t| self.time - t >= LANDING_SETTLE_S);
        if settled && landing.touched.iter().all(|&t| t) {
            self.landing = None;
            // The set-point restarts where the robot came to rest.
            self.setpoint_ideal = None;
        }
    }

    /// Integrates the ramped command into the set-point, and drags the tracked copy to within
    /// the error limit of the robot.
    fn update_setpoint(&mut self, com: Vector3<f64>, yaw: f64) {
        let dt = self.config.sim_dt;
        let ideal = self.setpoint_ideal.get_or_insert([com.x, com.y, yaw]);
        let (s, c) = ideal[2].sin_cos();
        let cmd = self.command;
        ideal[0] += (c * cmd.vx - s * cmd.vy) * dt;
        ideal[1] += (s * cmd.vx + c * cmd.vy) * dt;
        ideal[2] += cmd.yaw_rate * dt;
        if self.steps_since_solve == usize::MAX || self.landing.is_some() {
            // First step (or landing): the tracked set-point starts at the ideal one.
            self.setpoint = *ideal;
        } else {
            let (s, c) = self.setpoint[2].sin_cos();
            self.setpoint[0] += (c * cmd.vx - s * cmd.vy) * dt;
            self.setpoint[1] += (s * cmd.vx + c * cmd.vy) * dt;
            self.setpoint[2] += cmd.yaw_rate * dt;
        }
        let (ex, ey) = (self.setpoint[0] - com.x, self.setpoint[1] - com.y);
        let err = ex.hypot(ey);
        let limit = self.config.position_error_limit;
        if err > limit {
            self.setpoint[0] = com.x + ex * limit / err;
            self.setpoint[1] = com.y + ey * limit / err;
        }
        // Yaw: the same drag, at 0.35 rad (20°).
        let yaw_err = wrap_pi(self.setpoint[2] - yaw).clamp(-0.35, 0.35);
        self.setpoint[2] = yaw + yaw_err;
        if self.config.track_position && self.landing.is_none() {
            // Position feedback as a velocity command (heading frame), for the footholds and the
            // MPC alike: a reference offset alone asks the MPC to move the body sideways over
            // feet that the foothold heuristic keeps under the hips, and the body rolls instead
            // (measured: a 150 N side push on a trot drifted 0.7 m and rolled 21°).
            let gain = self.config.position_gain;
            let (s, c) = yaw.sin_cos();
            let (ex, ey) = (self.setpoint[0] - com.x, self.setpoint[1] - com.y);
            let limit = TRACK_SPEED_LIMIT;
            self.track = [
                (gain * (c * ex + s * ey)).clamp(-limit, limit),
                (gain * (-s * ex + c * ey)).clamp(-limit, limit),
                (gain * yaw_err).clamp(-TRACK_YAW_RATE_LIMIT, TRACK_YAW_RATE_LIMIT),
            ];
        } else {
            self.track = [0.0; 3];
        }
    }

    /// The ramped command plus the position-tracking correction.
    fn effective_command(&self) -> Command {
        Command {
            vx: self.command.vx + self.track[0],
            vy: self.command.vy + self.track[1],
            yaw_rate: self.command.yaw_rate + self.track[2],
            height: self.command.height,
        }
    }

    /// Integrates the heading-frame velocity error into `v_bias` (see
    /// [`ControllerConfig::velocity_integral_gain`]).
    fn integrate_velocity_error(&mut self, state: &RobotState) {
        let gain = self.config.velocity_integral_gain;
        // Standing (no swing), there are no touchdowns to make up for and the feet cannot
        // follow a velocity: a bias would only lean the body.
        if gain == 0.0 || self.scheduler.swing_duration() == 0.0 {
            self.v_bias = [0.0; 2];
            return;
        }
        let (s, c) = state.euler()[2].sin_cos();
        let v = state.v_base_world;
        let v_heading = [c * v[0] + s * v[1], -s * v[0] + c * v[1]];
        let effective = self.effective_command();
        let commanded = [effective.vx, effective.vy];
        let [limit_abs, limit_rel] = self.config.velocity_integral_limit;
        for k in 0..2 {
            let limit = limit_abs + limit_rel * commanded[k].abs();
            let error = commanded[k] - v_heading[k];
            self.v_bias[k] =
                (self.v_bias[k] + gain * error * self.config.sim_dt).clamp(-limit, limit);
        }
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

    /// The touchdown point (foot-sphere centre) of `leg`'s current swing, world frame;
    /// `lift_off` is the foot centre where that swing started.
    fn foothold(
        &mut self,
        leg: Leg,
        state: &RobotState,
        r_world_body: &Matrix3<f64>,
        lift_off: Vector3<f64>,
    ) -> Result<Vector3<f64>> {
        let p_base = Vector3::from(state.p_base_world);
        let inset = Vector3::new(0.0, -leg.side_sign() * self.tuning.foothold_inset, 0.0);
        let hip_world = p_base + r_world_body * (nominal_hip_body(&self.geometry, leg) + inset);
        let yaw = state.euler()[2];
        let (s, c) = yaw.sin_cos();
        let cmd = self.effective_command();
        let v_cmd_world = Vector3::new(c * cmd.vx - s * cmd.vy, s * cmd.vx + c * cmd.vy, 0.0);
        let terrain = |x: f64, y: f64| {
            let (h, n) = self.terrain.height_and_normal(x, y);
            (h, [n.x, n.y, n.z])
        };
        let query = FootholdQuery {
            p_hip_world: hip_world,
            p_base_world: p_base,
            v_base_world: Vector3::from(state.v_base_world),
            v_cmd_world,
            yaw_rate_cmd: cmd.yaw_rate,
            time_to_touchdown: self.scheduler.time_to_touchdown(leg).unwrap_or(0.0),
            stance_duration: self.scheduler.stance_duration(),
            height: self.command.height,
        };
        let foothold = plan_foothold(&self.config.foothold, &query, &terrain)?;
        let search = self.config.foothold_search;
        let (position, normal) = if search.is_on() {
            let nominal = foothold.position.xy();
            let map = |x: f64, y: f64| self.terrain.height_and_normal(x, y);
            let progress = self.swing_elapsed(leg) / self.scheduler.swing_duration();
            let choice = match self.searched[leg.index()] {
                // Late in the swing the choice stands: a jump to another spot then needs violent
                // accelerations (swing torques asked for 3.6 times a hip's limit at 20°).
                Some(done) if progress > SEARCH_UNTIL => done.choice,
                // The chosen spot stands until the heuristic's foothold has moved on.
                Some(done) if (nominal - done.nominal).norm() < RESEARCH_DISTANCE => done.choice,
                previous => {
                    let query = SearchQuery {
                        nominal: foothold.position,
                        hip: (hip_world + v_cmd_world * query.time_to_touchdown).xy(),
                        previous: previous.map(|p| p.choice),
                        mu: self.mpc.config().mu(),
                        map_sigma: self.map_sigma(nominal.x, nominal.y),
                        centre: (p_base + v_cmd_world * query.time_to_touchdown).xy(),
                        left: Vector2::new(-s, c),
                        side: leg.side_sign(),
                        lift_off: Some(lift_off.xy()),
                    };
                    let chosen = search.select(&query, &self.terrain);
                    self.searched[leg.index()] = Some(Searched {
                        nominal,
                        choice: chosen.position.xy(),
                        safe: chosen.safe,
                    });
                    chosen.position.xy()
                }
            };
            let (h, n) = map(choice.x, choice.y);
            (Vector3::new(choice.x, choice.y, h), n)
        } else {
            (foothold.position, foothold.normal)
        };
        // The planner returns the ground point; the foot centre sits one radius along the normal.
        Ok(position + self.geometry.foot_radius * normal)
    }

    /// Feeds this step's stance feet to the friction estimate; when it drops, the MPC plans
    /// with the new μ from its next solve (the foothold search reads the MPC's).
    fn estimate_friction(
        &mut self,
        state: &RobotState,
        p_foot_world: &[Vector3<f64>; 4],
        jacobians: &[Matrix3<f64>; 4],
        contact: &[bool; 4],
        forces: &[[f64; 3]; 4],
    ) -> Result<()> {
        if self.friction.is_none() || self.landing.is_some() {
            return Ok(());
        }
        let r_world_body = state.rotation();
        let p_base = Vector3::from(state.p_base_world);
        let v_base = Vector3::from(state.v_base_world);
        let w_world = state.w_base_world();
        let feet = std::array::from_fn(|i| {
            let leg = Leg::ALL[i];
            let p = p_foot_world[i];
            if !contact[i] || self.ground_below(p).is_some() {
                return StanceFoot::AIR;
            }
            let (_, n) = self.terrain.height_and_normal(p.x, p.y);
            let qd = Vector3::from(leg_q(&state.qd, leg));
            let v = v_base + w_world.cross(&(p - p_base)) + r_world_body * (jacobians[i] * qd);
            let f = Vector3::from(forces[i]);
            let f_n = f.dot(&n);
            let v_t = v - v.dot(&n) * n;
            let f_t = f - f_n * n;
            StanceFoot {
                down: true,
                tangential_speed: v_t.norm(),
                normal_force: f_n,
                tangential_force: f_t.norm(),
                lift_off_in: self.scheduler.time_to_liftoff(leg).unwrap_or(f64::INFINITY),
                against_force: -v_t.dot(&f_t) / (v_t.norm() * f_t.norm()).max(1e-9),
            }
        });
        let Some(friction) = &mut self.friction else {
            return Ok(());
        };
        let slips = friction.slips();
        if friction.update(&feet, self.config.sim_dt) {
            self.mpc.set_mu(friction.mu())?;
        }
        self.stats.slips += friction.slips() - slips;
        Ok(())
    }

    /// The swing's apex height above the higher of `p0` and `p1` (foot centres, world frame)
    /// [m]: the configured one, raised where the foot sphere would pass less than
    /// [`SWING_OBSTACLE_CLEARANCE`] above ground that stands higher than both ends (a stone's
    /// edge, a rock).
    ///
    /// The path is sampled in time as [`SwingTrajectory`] moves: horizontally along the straight
    /// line by the minimum-jerk fraction of the whole swing, vertically by that of each half.
    /// Raising only where the configured swing would pass too low keeps the legs' usual motion
    /// elsewhere: raising whenever the ground rose above both ends (rocks) folded a hind leg so
    /// far that its knee struck the rock it stepped over.
    fn swing_apex(&self, p0: Vector3<f64>, p1: Vector3<f64>) -> f64 {
        let nominal = self.tuning.swing_height_scale * self.config.swing_height;
        if !self.config.foothold_search.is_on() {
            return nominal;
        }
        let min_jerk = |t: f64| t * t * t * (10.0 + t * (-15.0 + 6.0 * t));
        let top = p0.z.max(p1.z);
        // At swing time fraction τ: the ground under the foot, the half's end point's height
        // and the vertical fraction from it towards the apex.
        let at = |tau: f64| {
            let p = p0 + min_jerk(tau) * (p1 - p0);
            let (end, up) = if tau < 0.5 {
                (p0.z, min_jerk(2.0 * tau))
            } else {
                (p1.z, 1.0 - min_jerk(2.0 * tau - 1.0))
            };
            // A perceived map's noise (TOUCH_SIGMAS standard deviations) is no obstacle:
            // otherwise a tread's vertices a few millimetres above the touchdown's ground would
            // raise the apex, as raising over risers did on the exact map (below).
            (
                self.terrain.height(p.x, p.y),
                self.map_sigma(p.x, p.y),
                end,
                up,
            )
        };
        let mut apex = nominal;
        let mut last = at(0.0);
        for k in 1..=SWING_PATH_SAMPLES {
            let next = at(k as f64 / SWING_PATH_SAMPLES as f64);
            // Over each interval: the higher ground against the lower foot.
            let ground = last.0.max(next.0);
            let noise = TOUCH_SIGMAS * last.1.max(next.1);
            let (end, up) = if last.3 < next.3 {
                (last.2, last.3)
            } else {
                (next.2, next.3)
            };
            last = next;
            if up < 0.05 {
                continue; // at lift-off or touchdown, on the end point's own ground
            }
            if ground <= top - self.geometry.foot_radius + SWING_OBSTACLE_CLEARANCE + noise {
                // No higher than the higher end's ground: a stair's riser on the way up, which
                // the configured apex above that end clears (raising there cost the bound the
                // 0.75 stairs, every seed).
                continue;
            }
            let need = ground + self.geometry.foot_radius + SWING_OBSTACLE_CLEARANCE;
            apex = apex.max((need - end) / up - (top - end));
        }
        apex.min(SWING_OBSTACLE_APEX_MAX.max(nominal))
    }

    /// Caps the forward command before a gap too wide to step over (checked every
    /// [`GAP_CHECK_STEPS`]), and stands once stopped there; walks on in the gait it stood from
    /// once no such gap is ahead or the command turns back. Only with the foothold search on,
    /// and the stand only when the controller runs no decider of its own (the decider owns the
    /// gait then).
    fn stop_before_gap(&mut self, state: &RobotState, command: &Command) -> Result<Command> {
        if !self.config.foothold_search.is_on() {
            return Ok(*command);
        }
        if self.gap_check_in == 0 {
            self.gap_cap = self.gap_speed_cap(state);
            self.gap_check_in = GAP_CHECK_STEPS;
            self.gap_clear_checks = match self.gap_cap {
                Some(_) => 0,
                None => self.gap_clear_checks.saturating_add(1),
            };
        }
        self.gap_check_in -= 1;
        let cap = match self.gap_cap {
            Some(cap) if command.vx > 0.0 => cap,
            _ => {
                // Walk on only once the way has been clear for a while: a map still filling in
                // (a perceived one) may show the gap and hide it again from one look to the
                // next, and each stand and start costs a gait switch.
                let clear = self.gap_clear_checks >= GAP_CLEAR_CHECKS || command.vx <= 0.0;
                if let Some(gait) = self.stood_from.filter(|_| clear) {
                    if self.can_switch_to(gait) {
                        self.request_gait(gait)?;
                        self.stood_from = None;
                    }
                }
                return Ok(*command);
            }
        };
        let speed = state.v_base_world[0].hypot(state.v_base_world[1]);
        let gait = self.scheduler.current();
        if cap == 0.0
            && speed < STAND_SPEED
            && self.decider.is_none()
            && self.stood_from.is_none()
            && gait != Gait::Stand
            && self.can_switch_to(Gait::Stand)
        {
            self.request_gait(Gait::Stand)?;
            self.stood_from = Some(gait);
        }
        Ok(Command {
            vx: command.vx.min(cap),
            ..*command
        })
    }

    /// The forward speed [m/s] from which the body stops [`GAP_STANDOFF`] before the nearest
    /// gap ahead that the gait cannot step over (wider than `max_gap`, or running on past the
    /// look-ahead), at [`GAP_DECELERATION`]; None when there is none. A gap counts only when it
    /// cuts every line ahead, through both front hips and the centre: between stepping stones a
    /// line may run along a lane of the deep floor that a foot never needs to cross.
    fn gap_speed_cap(&self, state: &RobotState) -> Option<f64> {
        let search = self.config.foothold_search;
        let (s, c) = state.euler()[2].sin_cos();
        let dir = Vector2::new(c, s);
        let p = state.p_base_world;
        let left = nominal_hip_body(&self.geometry, Leg::FL);
        let right = nominal_hip_body(&self.geometry, Leg::FR);
        let mut nearest = f64::NEG_INFINITY;
        for h in [left, (left + right) / 2.0, right] {
            let start = Vector2::new(p[0] + c * h.x - s * h.y, p[1] + s * h.x + c * h.y);
            let hole = hole_ahead(&self.terrain, start, dir, GAP_LOOKAHEAD, search.hole_depth)?;
            if hole.closed && hole.width <= search.max_gap {
                return None;
            }
            nearest = nearest.max(hole.distance);
        }
        Some((2.0 * GAP_DECELERATION * (nearest - GAP_STANDOFF).max(0.0)).sqrt())
    }

    fn solve_mpc(
        &mut self,
        state: &RobotState,
        body: &crate::inertia::CompositeBody,
        com_world: Vector3<f64>,
        p_foot_world: &[Vector3<f64>; 4],
        contact_now: &[bool; 4],
    ) -> Result<()> {
        if self.landing.is_some() && !contact_now.iter().any(|&c| c) {
            // In the air before the first touchdown: nothing to plan.
            self.plan = None;
            return Ok(());
        }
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
        let mut cmd = self.effective_command();
        cmd.vx += self.v_bias[0];
        cmd.vy += self.v_bias[1];
        let com_offset_z = (r_world_body * body.com_body).z;
        let start_ground = *self
            .start_ground
            .get_or_insert_with(|| self.terrain.height(com_world.x, com_world.y));
        // The ramp's plane: through the ground under the feet planned on it now.
        let stance: Vec<([f64; 2], f64)> = Leg::ALL
            .iter()
            .filter(|leg| contact_now[leg.index()])
            .map(|leg| {
                let p = p_foot_world[leg.index()];
                ([p.x, p.y], self.terrain.height(p.x, p.y))
            })
            .collect();
        let stance_plane = if stance.is_empty() {
            [self.terrain.height(com_world.x, com_world.y), 0.0, 0.0]
        } else {
            fit_plane(&stance)
        };
        let hips = Leg::ALL.map(|leg| {
            let h = nominal_hip_body(&self.geometry, leg);
            [h.x, h.y]
        });
        let mut x_ref = Vec::with_capacity(n);
        let (mut px, mut py, mut psi) = (com_world.x, com_world.y, yaw);
        for _ in 0..n {
            let (s, c) = psi.sin_cos();
            let vx = c * cmd.vx - s * cmd.vy;
            let vy = s * cmd.vx + c * cmd.vy;
            px += vx * dt;
            py += vy * dt;
            psi += cmd.yaw_rate * dt;
            let (ground, roll_ref, pitch_ref) = self.config.reference.ground(
                &self.terrain,
                [px, py],
                psi,
                start_ground,
                stance_plane,
                &hips,
            );
            x_ref.push([
                roll_ref,
                pitch_ref,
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
        let contact = match &self.landing {
            // Landing: the feet down now; the others are expected down from the next step on
            // (a leg held ready lands within a few steps of the first).
            Some(landing) => {
                let mut plan = vec![[true; 4]; n];
                plan[0] = landing.touched;
                plan
            }
            None => self.scheduler.contact_schedule(n, dt)?,
        };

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
        let inertia = self
            .mass
            .planning_inertia(&self.geometry, &state.q, contact_now, body);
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
        if let Some(records) = &mut self.mpc_records {
            records.push(MpcRecord::new(&problem, &self.config.mpc));
        }
        let t_start = self.time;
        match self.mpc.solve(&problem) {
            Ok(solution) => {
                self.last_mpc_cost = solution.cost;
                if self.stats.solve_times_s.len() < 10_000 {
                    self.stats.solve_times_s.push(solution.solve_time_s);
                    self.stats.solve_iterations.push(solution.iterations);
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

    /// Saturates `tau` at the limits: legs with `project` set by [`project_torque`], the others
    /// joint by joint. The torque-ratio statistic is taken on `tau` as requested, before either.
    fn saturate(
        &mut self,
        mut tau: [f64; 12],
        q: &[f64; 12],
        jacobians: &[Matrix3<f64>; 4],
        project: [bool; 4],
    ) -> Result<[f64; 12]> {
        if let Some((index, &value)) = tau.iter().enumerate().find(|(_, t)| !t.is_finite()) {
            return Err(Error::NonFinite {
                name: "tau",
                index,
                value,
            });
        }
        for leg in Leg::ALL {
            let limits = leg_torque_limits(q[3 * leg.index() + 2]);
            let joints = &mut tau[3 * leg.index()..3 * leg.index() + 3];
            for (t, limit) in joints.iter().zip(limits) {
                self.stats.max_torque_ratio = self.stats.max_torque_ratio.max(t.abs() / limit);
            }
            if project[leg.index()] {
                let t = project_torque(
                    Vector3::from_column_slice(joints),
                    limits,
                    &jacobians[leg.index()],
                );
                joints.copy_from_slice(t.as_slice());
            }
            // Also after a projection, which lands on the bounds only up to rounding.
            for (t, limit) in joints.iter_mut().zip(limits) {
                *t = t.clamp(-limit, limit);
            }
        }
        Ok(tau)
    }
}

/// `extra` cut, joint by joint, to the room `base` leaves under `limits` (none on a joint
/// already past its limit): the share of the swing feed-forward the motors can still give.
/// Per joint, not scaled as a whole: one saturated joint (the hip roll at a trot's lift-off)
/// would otherwise take the feed-forward away from the other two.
fn within_limits(base: Vector3<f64>, extra: Vector3<f64>, limits: [f64; 3]) -> Vector3<f64> {
    Vector3::from_fn(|j, _| {
        let (b, l) = (base[j], limits[j]);
        // A hair under the limit so that `base + extra` does not round past it.
        let margin = 1e-12 * l;
        extra[j].clamp((-l - b + margin).min(0.0), (l - b - margin).max(0.0))
    })
}

/// The torque within the box `|τ_j| ≤ limits[j]` whose foot force is closest to the one `tau`
/// asks for: min ‖J⁻ᵀ(τ − tau)‖² over the box. Clamping each joint on its own changes the foot
/// force along whatever direction that joint alone pushes (for the hip pitch: along the shank,
/// i.e. mostly the vertical support); the closest force keeps what the other joints can still
/// give. Exact by enumerating which joints sit at which bound (27 cases, 3 unknowns).
fn project_torque(tau: Vector3<f64>, limits: [f64; 3], jac: &Matrix3<f64>) -> Vector3<f64> {
    let inside = |t: &Vector3<f64>, slack: f64| {
        t.iter()
            .zip(limits)
            .all(|(t, limit)| t.abs() <= limit * (1.0 + slack))
    };
    if inside(&tau, 0.0) {
        return tau;
    }
    // Force error per torque change: Δf = −J⁻ᵀ Δτ, so ‖Δf‖² = Δτᵀ W Δτ with W = (Jᵀ J)⁻¹.
    let Some(w) = (jac.transpose() * jac).try_inverse() else {
        return tau;
    };
    let mut best: Option<(f64, Vector3<f64>)> = None;
    for code in 0..27_u32 {
        // Per joint: 0 free, 1 at −limit, 2 at +limit. Unknown x = τ − tau; a free joint's row
        // is the stationarity condition (W x)_j = 0, a bound joint's row fixes x_j.
        let bound = [code % 3, (code / 3) % 3, code / 9];
        let mut a = Matrix3::zeros();
        let mut b = Vector3::zeros();
        for j in 0..3 {
            match bound[j] {
                0 => a.set_row(j, &w.row(j)),
                side => {
                    a[(j, j)] = 1.0;
                    let target = if side == 1 { -limits[j] } else { limits[j] };
                    b[j] = target - tau[j];
                }
            }
        }
        let Some(x) = a.lu().solve(&b) else {
            continue;
        };
        let candidate = tau + x;
        if !inside(&candidate, 1e-9) {
            continue;
        }
        let cost = x.dot(&(w * x));
        if best.is_none_or(|(c, _)| cost < c) {
            best = Some((cost, candidate));
        }
    }
    best.map_or(tau, |(_, t)| t)
}

/// `angle` wrapped into (−π, π].
fn wrap_pi(angle: f64) -> f64 {
    let wrapped = angle.rem_euclid(std::f64::consts::TAU);
    if wrapped > std::f64::consts::PI {
        wrapped - std::f64::consts::TAU
    } else {
        wrapped
    }
}

fn leg_q(q: &[f64; 12], leg: Leg) -> [f64; 3] {
    let i = 3 * leg.index();
    [q[i], q[i + 1], q[i + 2]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::inertia::LinkInertial;

    fn link(mass: f64) -> LinkInertial {
        LinkInertial {
            mass,
            com: [0.0; 3],
            inertia: [[1e-3, 0.0, 0.0], [0.0, 1e-3, 0.0], [0.0, 0.0, 1e-3]],
        }
    }

    /// Spot's link masses (torso, hip, upper leg, lower leg), point-like.
    fn spot_like() -> MassProperties {
        MassProperties {
            torso: link(21.2),
            legs: [[link(1.08), link(1.51), link(0.23)]; 4],
        }
    }

    /// A stance pose's Jacobian and limits: foot 0.42 m under the hip, 0.15 m behind it.
    fn stance_leg() -> (Matrix3<f64>, [f64; 3]) {
        let g = SpotGeometry::default();
        let q = [0.0, 1.1, -1.8];
        (foot_jacobian(&g, Leg::HL, q), leg_torque_limits(q[2]))
    }

    /// The home pose standing on flat ground (MuJoCo qpos and qvel).
    fn home_state() -> RobotState {
        let mut qpos = vec![0.0, 0.0, 0.55, 1.0, 0.0, 0.0, 0.0];
        for _ in 0..4 {
            qpos.extend([0.0, 1.04, -1.8]);
        }
        RobotState::from_mujoco(&qpos, &[0.0; 18]).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn an_owned_selector_decides_at_its_period_and_commands_its_gaits_speed() {
        use crate::decider::GaitDecider;
        use crate::observation::ObservationLayout;
        use crate::selector::FixedGait;

        let layout = ObservationLayout::new(vec![Gait::Trot, Gait::Bound], vec![0.5, 1.0])
            .unwrap_or_else(|e| panic!("{e}"));
        let decider =
            GaitDecider::new(Box::new(FixedGait(Gait::Bound)), layout, 10, vec![0.6, 1.2])
                .unwrap_or_else(|e| panic!("{e}"));
        let mut c = Controller::new(
            ControllerConfig::default(),
            spot_like(),
            TerrainMap::flat(),
            Gait::Trot,
        )
        .unwrap_or_else(|e| panic!("{e}"));
        c.set_decider(Some(decider));
        let state = home_state();
        let command = Command::default();
        for step in 0..25 {
            let tau = c.step(&state, &command).unwrap_or_else(|e| panic!("{e}"));
            assert!(tau.iter().all(|t| t.is_finite()));
            let decisions = c.decider().map_or(0, GaitDecider::decisions);
            assert_eq!(decisions, 1 + step / 10, "step {step}");
        }
        let d = c.decider().unwrap_or_else(|| panic!("the decider is kept"));
        assert_eq!(d.chosen(), Some(Gait::Bound));
        assert_eq!(d.kind(), "fixed");
        assert_eq!(d.last_observation().len(), 24);
        // Bound was requested at the first step (pending or made), and the command ramps
        // towards the bound's speed, not the caller's zero.
        assert!(c.switch_pending() || c.gait() == Gait::Bound);
        assert!(c.command.vx > 0.0);
        let bad = ObservationLayout::new(vec![Gait::Trot, Gait::Bound], vec![0.5])
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(GaitDecider::new(Box::new(FixedGait(Gait::Trot)), bad.clone(), 0, vec![]).is_err());
        assert!(GaitDecider::new(Box::new(FixedGait(Gait::Trot)), bad, 5, vec![1.0]).is_err());
    }

    #[test]
    fn projection_leaves_feasible_torques_alone() {
        let (jac, limits) = stance_leg();
        let tau = Vector3::new(10.0, -30.0, 80.0);
        assert_eq!(project_torque(tau, limits, &jac), tau);
    }

    #[test]
    fn projection_lands_in_the_box_and_beats_the_clamp_in_force() {
        let (jac, limits) = stance_leg();
        let w = (jac.transpose() * jac).try_inverse().unwrap_or_default();
        for tau in [
            Vector3::new(5.0, -90.0, 60.0),
            Vector3::new(-60.0, 50.0, 150.0),
            Vector3::new(0.0, 44.0, -200.0),
            Vector3::new(80.0, -80.0, 80.0),
        ] {
            let projected = project_torque(tau, limits, &jac);
            for j in 0..3 {
                assert!(
                    projected[j].abs() <= limits[j] * (1.0 + 1e-9),
                    "{projected}"
                );
            }
            let clamped = Vector3::from_fn(|j, _| tau[j].clamp(-limits[j], limits[j]));
            let cost = |t: Vector3<f64>| (t - tau).dot(&(w * (t - tau)));
            assert!(cost(projected) <= cost(clamped) + 1e-9, "{tau}");
        }
    }

    #[test]
    fn the_feed_forward_is_cut_to_the_room_under_each_limit() {
        let limits = [10.0, 20.0, 30.0];
        // Room for all of it on the first joint, part on the second, none on the third (already
        // past its limit: only a push back in is kept).
        let base = Vector3::new(2.0, 15.0, 31.0);
        let cut = within_limits(base, Vector3::new(-5.0, 8.0, 4.0), limits);
        assert!((cut - Vector3::new(-5.0, 5.0, 0.0)).norm() < 1e-9, "{cut}");
        let back = within_limits(base, Vector3::new(0.0, 0.0, -70.0), limits);
        assert!((back[2] + 61.0).abs() < 1e-9, "{back}");
        for (b, c, l) in [(base, cut, limits), (base, back, limits)] {
            for j in 0..3 {
                assert!((b[j] + c[j]).abs() <= l[j] || (b[j] + c[j]).abs() <= b[j].abs());
            }
        }
    }

    #[test]
    fn a_stance_foot_above_the_ground_reaches_for_it() -> Result<()> {
        let c = Controller::new(
            ControllerConfig::default(),
            spot_like(),
            TerrainMap::flat(),
            Gait::Stand,
        )?;
        let r = c.geometry.foot_radius;
        // Resting (or pressed in): down.
        assert_eq!(c.ground_below(Vector3::new(0.3, 0.1, r + 0.005)), None);
        assert_eq!(c.ground_below(Vector3::new(0.3, 0.1, r - 0.01)), None);
        // 5 cm up: the target is REACH_DEPTH into the ground, straight below.
        let target = c.ground_below(Vector3::new(0.3, 0.1, r + 0.05));
        let expected = Vector3::new(0.3, 0.1, r - REACH_DEPTH);
        assert!(
            target.is_some_and(|t| (t - expected).norm() < 1e-12),
            "{target:?}"
        );

        // Standing 8 cm too high, every foot in the air: the stance legs pull their feet down
        // with the PD instead of applying the plan's forces to the air.
        let mut q = [0.0; 12];
        for leg in Leg::ALL {
            q[3 * leg.index()..3 * leg.index() + 3].copy_from_slice(&[0.0, 0.8, -1.6]);
        }
        let feet_z = Leg::ALL.map(|leg| foot_position(&c.geometry, leg, [0.0, 0.8, -1.6]).z);
        let state = RobotState {
            p_base_world: [0.0, 0.0, r - feet_z[0] + 0.08],
            quat_world_body: [1.0, 0.0, 0.0, 0.0],
            v_base_world: [0.0; 3],
            w_base_body: [0.0; 3],
            q,
            qd: [0.0; 12],
        };
        let command = Command::default();
        let mut reaching = c;
        let tau = reaching.step(&state, &command)?;
        let mut pushing = Controller::new(
            ControllerConfig {
                reach_for_ground: false,
                ..ControllerConfig::default()
            },
            spot_like(),
            TerrainMap::flat(),
            Gait::Stand,
        )?;
        let tau_push = pushing.step(&state, &command)?;
        for leg in Leg::ALL {
            let i = 3 * leg.index();
            let jac = foot_jacobian(&reaching.geometry, leg, [0.0, 0.8, -1.6]);
            let gravity = reaching.mass.leg_gravity_torques(
                &reaching.geometry,
                leg,
                [0.0, 0.8, -1.6],
                Vector3::new(0.0, 0.0, -GRAVITY),
            );
            // Foot force (body frame) of the torques beyond the leg's own weight: the PD's
            // 1500 N/m × 10 cm down with reach (8 cm up plus REACH_DEPTH); without it, the
            // plan's force (here next to none: the MPC lets the body fall to its height).
            let force = |t: &[f64; 12]| {
                let leg_tau = Vector3::new(t[i], t[i + 1], t[i + 2]) - gravity;
                jac.transpose().try_inverse().map(|m| m * leg_tau)
            };
            let (Some(reach), Some(push)) = (force(&tau), force(&tau_push)) else {
                panic!("singular leg");
            };
            assert!(
                (reach - Vector3::new(0.0, 0.0, -150.0)).norm() < 1e-6,
                "{reach}"
            );
            let planned = Vector3::from(pushing.last_output().forces[leg.index()]);
            assert!((push + planned).norm() < 1e-6, "{push} vs {planned}");
        }

        // A foot short of its swing's target (4 cm behind it, as a hind foot lagging up a stair)
        // reaches for the ground at the target: 4 cm forward as well as down.
        let mut late = Controller::new(
            ControllerConfig::default(),
            spot_like(),
            TerrainMap::flat(),
            Gait::Stand,
        )?;
        let foot = Vector3::from(state.p_base_world)
            + foot_position(&late.geometry, Leg::FL, [0.0, 0.8, -1.6]);
        late.touchdown_target[Leg::FL.index()] = Some(Vector3::new(foot.x + 0.04, foot.y, r));
        let tau_late = late.step(&state, &command)?;
        let jac = foot_jacobian(&late.geometry, Leg::FL, [0.0, 0.8, -1.6]);
        let gravity = late.mass.leg_gravity_torques(
            &late.geometry,
            Leg::FL,
            [0.0, 0.8, -1.6],
            Vector3::new(0.0, 0.0, -GRAVITY),
        );
        let leg_tau = Vector3::new(tau_late[0], tau_late[1], tau_late[2]) - gravity;
        let force = jac.transpose().try_inverse().map(|m| m * leg_tau);
        assert!(
            force.is_some_and(|f| (f - Vector3::new(60.0, 0.0, -150.0)).norm() < 1e-6),
            "{force:?}"
        );
        Ok(())
    }

    #[test]
    fn on_a_perceived_map_a_foot_within_the_maps_noise_of_the_ground_is_down() -> Result<()> {
        // A level 4 m × 4 m course, perceived: one hit at (1, 0) leaves its vertex 2 cm
        // uncertain (the sensor's σ), a hundred leave it a few millimetres.
        let course = TerrainMap::new(vec![0.0; 4], 2, 2, [-2.0, -2.0], [4.0, 4.0], vec![])?;
        let config = ControllerConfig {
            perceived_map: Some(PerceivedMapConfig::default()),
            ..ControllerConfig::default()
        };
        let r = SpotGeometry::default().foot_radius;
        let foot = Vector3::new(1.0, 0.0, r + 0.015);
        let mut once = Controller::new(config.clone(), spot_like(), course.clone(), Gait::Stand)?;
        once.perceive(&[[1.0, 0.0, 0.0]], None)?;
        assert_eq!(
            once.ground_below(foot),
            None,
            "1.5 cm up, within 2σ of a 2 cm map: down"
        );
        let mut often = Controller::new(config, spot_like(), course, Gait::Stand)?;
        for _ in 0..100 {
            often.perceive(&[[1.0, 0.0, 0.0]], None)?;
        }
        assert!(
            often.ground_below(foot).is_some(),
            "1.5 cm up on a well-seen map: not down"
        );
        // The exact map has no noise: 1.5 cm up is not down.
        let exact = Controller::new(
            ControllerConfig::default(),
            spot_like(),
            TerrainMap::flat(),
            Gait::Stand,
        )?;
        assert!(exact.ground_below(foot).is_some());
        Ok(())
    }

    #[test]
    fn a_swing_is_not_raised_over_a_perceived_maps_noise() -> Result<()> {
        // Level ground perceived with a 4.5 cm bump just before the touchdown, where the foot
        // is already low: 1.5 cm more than the obstacle clearance, within two of its standard
        // deviations when seen once (capped at 1 cm), beyond them when seen a hundred times.
        let course = TerrainMap::new(vec![0.0; 4], 2, 2, [-2.0, -2.0], [4.0, 4.0], vec![])?;
        let config = ControllerConfig {
            foothold_search: FootholdSearch::default(),
            perceived_map: Some(PerceivedMapConfig::default()),
            ..ControllerConfig::default()
        };
        let r = SpotGeometry::default().foot_radius;
        let (p0, p1) = (Vector3::new(0.0, 0.0, r), Vector3::new(0.3, 0.0, r));
        let bump: Vec<[f64; 3]> = (0..5)
            .flat_map(|i| {
                (0..5).map(move |j| {
                    [
                        0.22 + 0.02 * f64::from(i),
                        -0.04 + 0.02 * f64::from(j),
                        0.045,
                    ]
                })
            })
            .collect();
        let mut once = Controller::new(config.clone(), spot_like(), course.clone(), Gait::Trot)?;
        once.perceive(&bump, None)?;
        let nominal = once.tuning.swing_height_scale * once.config.swing_height;
        assert_eq!(
            once.swing_apex(p0, p1),
            nominal,
            "within the noise: not raised"
        );
        let mut often = Controller::new(config, spot_like(), course, Gait::Trot)?;
        for _ in 0..100 {
            often.perceive(&bump, None)?;
        }
        assert!(often.swing_apex(p0, p1) > nominal, "well seen: raised");
        Ok(())
    }

    #[test]
    fn a_swing_over_a_stone_is_raised_to_clear_it_and_nowhere_else() -> Result<()> {
        // A 12 cm stone between two level spots 30 cm apart, and the same course without it.
        let stone = vec![([0.15, 0.0, 0.06], [0.05, 0.2, 0.06])];
        let course = |boxes| TerrainMap::new(vec![0.0; 4], 2, 2, [-5.0, -5.0], [10.0, 10.0], boxes);
        let config = ControllerConfig {
            foothold_search: FootholdSearch::default(),
            ..ControllerConfig::default()
        };
        let r = SpotGeometry::default().foot_radius;
        let (p0, p1) = (Vector3::new(0.0, 0.0, r), Vector3::new(0.3, 0.0, r));
        let plain = Controller::new(config.clone(), spot_like(), course(vec![])?, Gait::Trot)?;
        let nominal = plain.tuning.swing_height_scale * plain.config.swing_height;
        assert_eq!(plain.swing_apex(p0, p1), nominal);
        let over = Controller::new(config, spot_like(), course(stone)?, Gait::Trot)?;
        let apex = over.swing_apex(p0, p1);
        assert!(apex > nominal && apex <= SWING_OBSTACLE_APEX_MAX, "{apex}");
        // The swing planned with it passes over the stone with the clearance.
        let swing = SwingTrajectory::new(p0, p1, apex, 0.25)?;
        for k in 0..=250 {
            let (p, _, _) = swing.sample(0.001 * f64::from(k));
            let ground = over.terrain.height(p.x, p.y);
            let gap = p.z - r - ground;
            assert!(
                ground == 0.0 || gap >= SWING_OBSTACLE_CLEARANCE - 2e-3,
                "{k} ms: {gap}"
            );
        }
        Ok(())
    }

    #[test]
    fn a_pronk_from_rest_starts_on_the_ground() {
        let config = ControllerConfig::default();
        let pronk = Controller::new(config.clone(), spot_like(), TerrainMap::flat(), Gait::Pronk);
        let Ok(pronk) = pronk else {
            panic!("{pronk:?}");
        };
        assert_eq!(pronk.scheduler.contacts(), [true; 4]);
        let stance = pronk.scheduler.stance_duration();
        let lift_off = pronk.scheduler.time_to_liftoff(Leg::FL).unwrap_or(0.0);
        assert!((lift_off - stance).abs() < 1e-3, "{lift_off} vs {stance}");
        // Gaits that start with some feet down start as the scheduler says.
        let trot = Controller::new(config, spot_like(), TerrainMap::flat(), Gait::Trot);
        let Ok(trot) = trot else {
            panic!("{trot:?}");
        };
        let reference = GaitScheduler::new(Gait::Trot, GaitParams::for_gait(Gait::Trot));
        assert_eq!(
            trot.scheduler.leg_cycle_phase(Leg::FL),
            reference
                .map(|s| s.leg_cycle_phase(Leg::FL))
                .unwrap_or(f64::NAN)
        );
    }

    #[test]
    fn a_controller_can_move_between_threads() {
        // The batched binding steps controllers on rayon's threads.
        fn is_send<T: Send>() {}
        is_send::<Controller>();
    }

    #[test]
    fn the_latency_prediction_moves_the_state_on_by_the_delay() -> Result<()> {
        let mut state = home_state();
        state.v_base_world = [0.5, 0.0, 0.0];
        state.w_base_body = [0.0, 0.0, 0.2];
        state.qd[1] = 1.0;
        let config = ControllerConfig {
            latency_compensation_s: 0.01,
            ..ControllerConfig::default()
        };
        let mut controller = Controller::new(config, spot_like(), TerrainMap::flat(), Gait::Stand)?;
        // Before any command was sent, the missing ones hold the weight: the base coasts.
        let predicted = controller.predict_latency(&state);
        assert!((predicted.p_base_world[0] - 0.005).abs() < 1e-9);
        assert!((predicted.euler()[2] - 0.002).abs() < 1e-9);
        assert!((predicted.q[1] - (1.04 + 0.01)).abs() < 1e-9);
        // Standing on its feet at the nominal height, after some steps, the commanded forces
        // hold the weight: the predicted velocity stays near zero, where coasting under
        // gravity alone would fall at 0.1 m/s.
        let mut still = home_state();
        let g = SpotGeometry::default();
        still.p_base_world[2] = g.foot_radius - foot_position(&g, Leg::FL, [0.0, 1.04, -1.8]).z;
        for _ in 0..20 {
            controller.step(&still, &Command::default())?;
        }
        let predicted = controller.predict_latency(&still);
        let dv = Vector3::from(predicted.v_base_world) - Vector3::from(still.v_base_world);
        assert!(dv.norm() < 0.05, "{dv:?}");
        assert!(predicted.p_base_world.iter().all(|v| v.is_finite()));
        // Off, the state is the measurement.
        let off = Controller::new(
            ControllerConfig::default(),
            spot_like(),
            TerrainMap::flat(),
            Gait::Stand,
        )?;
        assert_eq!(off.predict_latency(&state), state);
        Ok(())
    }

    #[test]
    fn new_settings_are_validated() {
        let latency = ControllerConfig {
            latency_compensation_s: 0.06,
            ..ControllerConfig::default()
        };
        assert!(matches!(
            latency.validate(),
            Err(Error::InvalidConfig {
                field: "latency_compensation_s",
                ..
            })
        ));
        let mut config = ControllerConfig {
            velocity_integral_gain: -1.0,
            ..ControllerConfig::default()
        };
        assert!(config.validate().is_err());
        config.velocity_integral_gain = 1.0;
        config.velocity_integral_limit = [0.05, 2.0];
        assert!(config.validate().is_err());
        config.velocity_integral_limit = [0.05, 0.25];
        assert!(config.validate().is_ok());
        config.trot_duty = 0.45;
        assert!(config.validate().is_err());
        config.trot_duty = f64::NAN;
        assert!(config.validate().is_err());
    }

    #[test]
    fn the_trot_duty_sets_the_trots_stance_fraction_only() -> Result<()> {
        let config = ControllerConfig {
            trot_duty: 0.7,
            ..ControllerConfig::default()
        };
        assert_eq!(config.gait_params(Gait::Trot).duty, 0.7);
        assert_eq!(
            config.gait_params(Gait::Bound),
            GaitParams::for_gait(Gait::Bound)
        );
        // Over whole cycles, each leg is scheduled in stance for the duty fraction.
        let mut scheduler = GaitScheduler::new(Gait::Trot, config.gait_params(Gait::Trot))?;
        let (dt, steps) = (0.002, 1000); // 2 s: four cycles
        let mut stance = [0usize; 4];
        for _ in 0..steps {
            scheduler.advance(dt)?;
            for (count, down) in stance.iter_mut().zip(scheduler.contacts()) {
                *count += usize::from(down);
            }
        }
        for count in stance {
            let fraction = count as f64 / steps as f64;
            assert!((fraction - 0.7).abs() < 0.01, "{fraction}");
        }
        Ok(())
    }
}
