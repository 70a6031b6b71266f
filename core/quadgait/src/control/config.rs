//! The controller's settings: [`ControllerConfig`] (every field with its unit, default and the
//! measurement that chose it) and the gait-dependent [`GaitTuning`]. Kept apart from the
//! controller's code because they are its whole public surface of numbers.

use crate::error::{Error, Result};
use crate::foothold::FootholdConfig;
use crate::foothold_search::FootholdSearch;
use crate::friction::FrictionConfig;
use crate::gait::{Gait, GaitParams};
use crate::height_map::PerceivedMapConfig;
use crate::mpc::MpcConfig;
use crate::reference::ReferenceModel;

/// Standard gravity [m/s²].
pub const GRAVITY: f64 = 9.81;

/// Controller settings (see each field for its unit and default).
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerConfig {
    /// Physics time step the controller is called at \[s\]; default 0.002.
    pub sim_dt: f64,
    /// MPC settings (horizon, period, weights, friction).
    pub mpc: MpcConfig,
    /// Swing apex height above the higher end point \[m\]; default 0.10.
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
    /// Largest offset of the tracked set-point from the robot, horizontal \[m\] (the set-point is
    /// dragged along beyond it); default 0.3. Keeps a robot that is held back (stalled, pushed
    /// far) from being asked to make up metres at once.
    pub position_error_limit: f64,
    /// Smallest support margin \[m\] (CoM projection inside the stance feet's polygon, see
    /// [`crate::support`]) at which a gait switch is made; default 0.02. A switch whose margin
    /// would be smaller waits for a later phase-safe instant, for at most
    /// [`transition_max_delay_s`](Self::transition_max_delay_s).
    pub transition_min_margin: f64,
    /// Longest wait for a switch with enough margin \[s\]; default 1.0. After it, the switch is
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
    /// effect \[s\], in [0, 0.05]; default 0 (no compensation).
    ///
    /// With a delay, every feedback term (MPC, swing PD, foothold heuristic) acts on a state
    /// that is this old by the time its torque is applied. The controller then predicts the
    /// state forward by the delay before it plans ([`Controller::predict_latency`]): the base
    /// moves with its measured velocity, accelerated by the ground forces it commanded in the
    /// last delay (already sent, not yet applied) and gravity; the attitude turns with the
    /// measured rate; the joints move with their measured rates. Measured: see the README's
    /// robustness notes.
    ///
    /// [`Controller::predict_latency`]: super::Controller::predict_latency
    pub latency_compensation_s: f64,
    /// Plan on a map perceived by a height scan ([`crate::height_map`], fed by
    /// [`Controller::perceive`](super::Controller::perceive)) over the given terrain's extent
    /// instead of on the terrain itself; default None (the exact map).
    pub perceived_map: Option<PerceivedMapConfig>,
    /// Lower the μ the MPC and the foothold search plan with when loaded stance feet slide
    /// ([`crate::friction`]); default None: plan with `mpc.mu` throughout.
    pub friction_estimate: Option<FrictionConfig>,
}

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
    /// Lateral shift of every foothold towards the body's mid-plane \[m\] (0: under the hip
    /// pitch joint, 0.166 m from the mid-plane).
    pub foothold_inset: f64,
}

impl GaitTuning {
    /// The tuning of `gait` for a Spot-class robot:
    ///
    /// | gait | swing height scale | foothold inset \[m\] |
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
