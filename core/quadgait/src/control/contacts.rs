//! Which legs are planned on the ground: the gait clock, advanced with its support-margin check
//! at a gait switch, and landing mode (for a drop), where each leg held ready becomes a stance
//! leg as its foot reaches the ground.

use nalgebra::{Matrix3, Vector3};

use super::{Controller, GaitTuning, Landing};
use crate::error::Result;
use crate::foothold::nominal_hip_body;
use crate::gait::{Gait, GaitScheduler};
use crate::robot::Leg;
use crate::support::support_margin;

/// Height of a foot above the ground below which landing mode counts it as touched down [m].
pub(super) const TOUCHDOWN_CLEARANCE: f64 = 0.015;
/// Foot height below the hips held in the air in landing mode when falling at 2.5 m/s or faster
/// [m]: the legs reach further than in the standing pose (0.46 m) to leave more stroke for
/// braking before a knee reaches the ground (measured at 0.46 m: the knees touched down in drops
/// of 1.2 m, and at 1 m when pitched 15°).
pub(super) const LANDING_READY_HEIGHT: f64 = 0.55;
/// Range of foot depth below its own hip in landing mode [m] (a tilted body's high legs cannot
/// reach the common foot height; at full stretch the knee is singular).
pub(super) const LANDING_MAX_REACH: f64 = 0.56;
pub(super) const LANDING_MIN_REACH: f64 = 0.38;
/// Time after the first touchdown after which landing mode, with every foot down, hands over
/// to the stand gait [s].
pub(super) const LANDING_SETTLE_S: f64 = 0.5;

impl Controller {
    /// Enters landing mode (for a drop): every leg is held ready under its hip and becomes a
    /// stance leg (MPC forces, [`ControllerConfig::landing_damping`]) as its foot reaches the
    /// ground; half a second after the first touchdown with every foot down, the robot stands.
    /// The stand gait replaces the running gait at once.
    ///
    /// [`ControllerConfig::landing_damping`]: super::ControllerConfig::landing_damping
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

    /// Whether the controller is in landing mode.
    #[must_use]
    pub fn is_landing(&self) -> bool {
        self.landing.is_some()
    }

    /// Landing mode's ready foot positions relative to the base [m, world axes]: each foot
    /// vertically under its hip, every foot at one world height, so that a tilted body lands on
    /// all four feet at once instead of tipping over the first one down. The faster the fall
    /// (`vz` [m/s], world), the further below the hips' mean height that is (more stroke to
    /// brake in; a slow drop lands in the standing pose), within each leg's reach.
    pub(super) fn landing_ready_feet(
        &self,
        r_world_body: &Matrix3<f64>,
        vz: f64,
    ) -> [Vector3<f64>; 4] {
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
    pub(super) fn planned_contacts(&self) -> [bool; 4] {
        match &self.landing {
            Some(landing) => landing.touched,
            None => self.scheduler.contacts(),
        }
    }

    /// Advances the gait clock one physics step. A switch due in this step is made only when the
    /// CoM lies at least [`ControllerConfig::transition_min_margin`] inside the polygon of the
    /// feet that will then be on the ground; otherwise it waits (re-queued after the step) for
    /// a later phase-safe instant, up to [`ControllerConfig::transition_max_delay_s`].
    ///
    /// [`ControllerConfig::transition_min_margin`]: super::ControllerConfig::transition_min_margin
    /// [`ControllerConfig::transition_max_delay_s`]: super::ControllerConfig::transition_max_delay_s
    pub(super) fn advance_gait(
        &mut self,
        p_foot_world: &[Vector3<f64>; 4],
        com: Vector3<f64>,
    ) -> Result<()> {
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
    pub(super) fn update_landing(&mut self, p_foot_world: &[Vector3<f64>; 4]) {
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
}
