//! Latency compensation: the measured state predicted forward by the known delay
//! ([`ControllerConfig::latency_compensation_s`](super::ControllerConfig::latency_compensation_s)),
//! with the commands already sent and not yet applied.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::swing::LEG_ARMATURE;
use super::{leg_q, Controller, Pending, GRAVITY};
use crate::robot::Leg;
use crate::robot_data::RobotData;
use crate::state::RobotState;

impl Controller {
    /// The delay of [`ControllerConfig::latency_compensation_s`] in physics steps.
    ///
    /// [`ControllerConfig::latency_compensation_s`]: super::ControllerConfig::latency_compensation_s
    pub(super) fn latency_steps(&self) -> usize {
        (self.config.latency_compensation_s / self.config.sim_dt).round() as usize
    }

    /// Keeps this step's command for the latency prediction.
    pub(super) fn remember_command(&mut self, pending: Pending) {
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
    ///
    /// [`ControllerConfig::latency_compensation_s`]: super::ControllerConfig::latency_compensation_s
    #[must_use]
    pub fn predict_latency(&self, state: &RobotState) -> RobotState {
        let steps = self.latency_steps();
        if steps == 0 {
            return *state;
        }
        let dt = self.config.sim_dt;
        let gravity = Vector3::new(0.0, 0.0, -GRAVITY);
        // The measured joint angles': the step's own data is of the predicted ones.
        let data = RobotData::new(&self.geometry, &self.mass, &state.q);
        let body = &data.body;
        let [w, x, y, z] = state.quat_world_body;
        let mut attitude = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        let r0 = attitude.to_rotation_matrix().into_inner();
        let com_rel = r0 * body.com_body;
        let feet_rel = data.feet_body.map(|p_body| r0 * p_body - com_rel);
        // The whole robot's inertia about its CoM (every leg's links counted, as for a rigid
        // body), not the MPC's torso-only planning inertia: the prediction is of what the robot
        // does with the forces over 10 ms, and with the torso's inertia alone its turn rate
        // came out about twice too fast (measured: the trot with 10 ms latency fell within 4 s
        // on flat ground).
        let inertia_body = data.planning_inertia(&self.mass, &[false; 4]);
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
                    // These angles have moved on from the measured ones since the first step.
                    let links = self.mass.leg_links(&self.geometry, *leg, angles);
                    let m = links.mass_matrix(LEG_ARMATURE);
                    let hold = links.gravity_torques(g_body);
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
}
