//! Joint torques: stance legs push the planned force through the leg Jacobian, a stance foot
//! not yet down reaches for the ground, swing legs follow their trajectory with a Cartesian PD
//! and feed-forward, every leg carries its own weight; then saturation at the motor limits, by
//! the closest torque-feasible foot force for stance legs.

use nalgebra::{Matrix3, Vector3};

use super::swing::{REACH_DEPTH, REACH_TARGET_DISTANCE};
use super::{leg_q, Controller, GRAVITY};
use crate::error::{Error, Result};
use crate::robot::{leg_torque_limits, Leg};
use crate::robot_data::RobotData;
use crate::state::RobotState;

impl Controller {
    /// Every leg's joint torques [N·m] before saturation: the planned `forces` [N, world]
    /// through a stance leg's Jacobian, the reach of a stance foot not yet down, the swing's
    /// PD and feed-forward, landing mode's ready pose; each leg's own gravity torques on top.
    pub(super) fn leg_torques(
        &self,
        state: &RobotState,
        data: &RobotData,
        p_foot_world: &[Vector3<f64>; 4],
        contact: &[bool; 4],
        forces: &[[f64; 3]; 4],
    ) -> [f64; 12] {
        let r_world_body = state.rotation();
        let p_base = Vector3::from(state.p_base_world);
        let v_base = Vector3::from(state.v_base_world);
        let w_world = state.w_base_world();
        let r_body_world = r_world_body.transpose();
        let g_body = r_body_world * Vector3::new(0.0, 0.0, -GRAVITY);
        let ready_feet = self
            .landing
            .map(|_| self.landing_ready_feet(&r_world_body, state.v_base_world[2]));
        let mut tau = [0.0; 12];
        for leg in Leg::ALL {
            let i = leg.index();
            let jac = data.foot_jacobians[i];
            let qd = Vector3::from(leg_q(&state.qd, leg));
            let gravity = data.leg_gravity_torques(leg, g_body);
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
                    let f_ff = self.foot_inertia(leg, data, &jac) * (r_body_world * a_des);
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
        tau
    }

    /// Saturates `tau` at the limits: legs with `project` set by [`project_torque`], the others
    /// joint by joint. The torque-ratio statistic is taken on `tau` as requested, before either.
    pub(super) fn saturate(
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
pub(super) fn within_limits(
    base: Vector3<f64>,
    extra: Vector3<f64>,
    limits: [f64; 3],
) -> Vector3<f64> {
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
pub(super) fn project_torque(
    tau: Vector3<f64>,
    limits: [f64; 3],
    jac: &Matrix3<f64>,
) -> Vector3<f64> {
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
