//! The robot state the controller reads and the command it follows.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::error::{check_finite, Result};

/// The measured robot state (from the simulator or an estimator).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// Torso origin, world frame \[m\].
    pub p_base_world: [f64; 3],
    /// Torso orientation, body → world, as a quaternion (w, x, y, z).
    pub quat_world_body: [f64; 4],
    /// Torso-origin linear velocity, world frame [m/s].
    pub v_base_world: [f64; 3],
    /// Torso angular velocity, body frame [rad/s].
    pub w_base_body: [f64; 3],
    /// Joint angles (FL, FR, HL, HR × hx, hy, kn) \[rad\].
    pub q: [f64; 12],
    /// Joint rates [rad/s].
    pub qd: [f64; 12],
}

impl RobotState {
    /// Reads a state from MuJoCo's `qpos` (19) and `qvel` (18) of the quadgait model: free joint
    /// (position, quaternion wxyz; linear velocity world, angular velocity body), then 12 joints.
    ///
    /// # Errors
    /// [`crate::Error::Shape`] for wrong lengths, [`crate::Error::NonFinite`] for NaN/inf.
    pub fn from_mujoco(qpos: &[f64], qvel: &[f64]) -> Result<Self> {
        if qpos.len() != 19 {
            return Err(crate::Error::Shape {
                name: "qpos",
                expected: 19,
                got: qpos.len(),
            });
        }
        if qvel.len() != 18 {
            return Err(crate::Error::Shape {
                name: "qvel",
                expected: 18,
                got: qvel.len(),
            });
        }
        check_finite("qpos", qpos)?;
        check_finite("qvel", qvel)?;
        let take3 = |s: &[f64]| [s[0], s[1], s[2]];
        let mut q = [0.0; 12];
        q.copy_from_slice(&qpos[7..19]);
        let mut qd = [0.0; 12];
        qd.copy_from_slice(&qvel[6..18]);
        let norm = qpos[3..7].iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm < 1e-9 {
            return Err(crate::Error::InvalidConfig {
                field: "qpos[3:7]",
                reason: "the base quaternion must be non-zero".to_owned(),
            });
        }
        Ok(Self {
            p_base_world: take3(&qpos[0..3]),
            quat_world_body: [
                qpos[3] / norm,
                qpos[4] / norm,
                qpos[5] / norm,
                qpos[6] / norm,
            ],
            v_base_world: take3(&qvel[0..3]),
            w_base_body: take3(&qvel[3..6]),
            q,
            qd,
        })
    }

    /// `R_world_body`: maps body-frame vectors to the world frame.
    #[must_use]
    pub fn rotation(&self) -> Matrix3<f64> {
        let [w, x, y, z] = self.quat_world_body;
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
            .to_rotation_matrix()
            .into_inner()
    }

    /// Roll, pitch, yaw (ZYX Euler angles) \[rad\] of the torso.
    #[must_use]
    pub fn euler(&self) -> [f64; 3] {
        let [w, x, y, z] = self.quat_world_body;
        let (roll, pitch, yaw) =
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)).euler_angles();
        [roll, pitch, yaw]
    }

    /// Angular velocity in the world frame [rad/s].
    #[must_use]
    pub fn w_base_world(&self) -> Vector3<f64> {
        self.rotation() * Vector3::from(self.w_base_body)
    }
}

/// What the operator asks for: body velocities and height, ramped by the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Forward velocity in the heading frame [m/s].
    pub vx: f64,
    /// Lateral velocity in the heading frame (+ left) [m/s].
    pub vy: f64,
    /// Yaw rate [rad/s].
    pub yaw_rate: f64,
    /// Torso height above the ground under it \[m\].
    pub height: f64,
}

impl Default for Command {
    /// Stand still at the nominal height.
    fn default() -> Self {
        Self {
            vx: 0.0,
            vy: 0.0,
            yaw_rate: 0.0,
            height: NOMINAL_HEIGHT,
        }
    }
}

/// Nominal torso-origin height above the ground \[m\]: the home pose (spot_facts §5) with the foot
/// sphere resting on the ground.
pub const NOMINAL_HEIGHT: f64 = 0.46;

impl Command {
    /// Checks the command is finite and within what the robot can do.
    ///
    /// # Errors
    /// [`crate::Error::NonFinite`] or [`crate::Error::InvalidConfig`] naming the field.
    pub fn validate(&self) -> Result<()> {
        check_finite("command", &[self.vx, self.vy, self.yaw_rate, self.height])?;
        let check = |field: &'static str, v: f64, lo: f64, hi: f64| {
            if (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(crate::Error::InvalidConfig {
                    field,
                    reason: format!("must be in [{lo}, {hi}], got {v}"),
                })
            }
        };
        check("command.vx", self.vx, -3.0, 3.0)?;
        check("command.vy", self.vy, -1.5, 1.5)?;
        check("command.yaw_rate", self.yaw_rate, -2.0, 2.0)?;
        check("command.height", self.height, 0.25, 0.6)
    }
}
