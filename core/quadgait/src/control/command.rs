//! The command the controller follows: the owned gait decider's choice, the rate-limited ramp,
//! the integral of the velocity error and the set-point tracking that pulls a pushed robot back
//! onto its trajectory.

use nalgebra::Vector3;

use super::Controller;
use crate::decider::DecisionInputs;
use crate::error::Result;
use crate::observation::BaseMeasurement;
use crate::robot_data::RobotData;
use crate::state::{Command, RobotState};

/// Largest position-tracking velocity correction [m/s].
pub(super) const TRACK_SPEED_LIMIT: f64 = 0.5;
/// Largest position-tracking yaw-rate correction [rad/s].
pub(super) const TRACK_YAW_RATE_LIMIT: f64 = 0.5;

impl Controller {
    /// At a decision step of the decider, decides and requests the gait; returns the command
    /// to follow (the chosen gait's speed forward).
    pub(super) fn run_decider(
        &mut self,
        state: &RobotState,
        data: &RobotData,
        command: &Command,
    ) -> Result<Command> {
        let Some(mut decider) = self.decider.take() else {
            return Ok(*command);
        };
        let mut decide = || -> Result<()> {
            if !decider.due() {
                return Ok(());
            }
            let body = &data.body;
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
            let gait = decider.decide(&*self, &inputs)?;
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

    /// Integrates the ramped command into the set-point, and drags the tracked copy to within
    /// the error limit of the robot.
    pub(super) fn update_setpoint(&mut self, com: Vector3<f64>, yaw: f64) {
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
    pub(super) fn effective_command(&self) -> Command {
        Command {
            vx: self.command.vx + self.track[0],
            vy: self.command.vy + self.track[1],
            yaw_rate: self.command.yaw_rate + self.track[2],
            height: self.command.height,
        }
    }

    /// Integrates the heading-frame velocity error into `v_bias` (see
    /// [`ControllerConfig::velocity_integral_gain`]).
    ///
    /// [`ControllerConfig::velocity_integral_gain`]: super::ControllerConfig::velocity_integral_gain
    pub(super) fn integrate_velocity_error(&mut self, state: &RobotState) {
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

    pub(super) fn ramp_command(&mut self, target: &Command) {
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
}

/// `angle` wrapped into (−π, π].
pub(super) fn wrap_pi(angle: f64) -> f64 {
    let wrapped = angle.rem_euclid(std::f64::consts::TAU);
    if wrapped > std::f64::consts::PI {
        wrapped - std::f64::consts::TAU
    } else {
        wrapped
    }
}
