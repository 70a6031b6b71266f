//! Feeds the stance feet's slip signals (tangential speed against the planned force) to the
//! online friction estimate ([`crate::friction`]) and hands its μ to the MPC.

use nalgebra::{Matrix3, Vector3};

use super::{leg_q, Controller};
use crate::error::Result;
use crate::friction::StanceFoot;
use crate::robot::Leg;
use crate::state::RobotState;

impl Controller {
    /// Feeds this step's stance feet to the friction estimate; when it drops, the MPC plans
    /// with the new μ from its next solve (the foothold search reads the MPC's).
    pub(super) fn estimate_friction(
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
}
