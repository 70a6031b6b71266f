//! Base position and velocity estimated from the IMU and the legs: a linear Kalman filter over
//! the torso and the four feet, after Bledt et al., *MIT Cheetah 3* (IROS 2018), §IV-B.
//!
//! State (18, world frame): torso position p and velocity v, and the four foot positions. The
//! prediction integrates the IMU's acceleration (its specific force rotated to the world frame,
//! plus gravity); the feet stay where they are. The measurements, per foot: its position
//! relative to the torso from leg kinematics (`R · fk(q)`), and for a foot in stance the torso
//! velocity its leg implies (`−R (J q̇ + ω × fk(q))`, the foot not slipping) and its height on
//! the ground. A swinging foot's measurements and process noise are made large, so stance feet
//! anchor the estimate and swing feet follow the kinematics. Orientation and angular velocity
//! are the IMU's own (an attitude filter's output); only p and v are estimated here.
//!
//! The feet are spheres that roll: in stance the point in contact is still, not the foot's
//! centre (which the kinematics give), so a stance foot's centre moves at `ω_shank × r n` (its
//! lower leg's angular velocity, the radius along the ground normal). The prediction moves
//! stance feet by it and the odometry adds it. Measured in MuJoCo on the trot at 0.5 m/s with
//! exact sensors: leaving it out biased the velocity by −0.042 m/s (the shank turns at about
//! 1 rad/s in stance, times 0.036 m), 0.37 m of position error in 9 s; on a 20° slope, taking
//! the normal as world z instead of the ground's leaves a vertical bias of r ω sin 20°, about
//! 0.01 m/s.
//!
//! The stance flags are usually the gait's plan, and a planned stance foot may still be in the
//! air, or slide on a slope: its odometry then reports a moving foot as a still one. With
//! [`EstimatorConfig::slip_speed`] set, a stance leg whose odometry is further than that from
//! the accelerometer-predicted torso velocity is left out of the step's update as a swinging
//! leg is (measured on the robustness scenario's `paper` course, its rough 20° incline: the trot
//! on the estimate climbs 10 of 10 seeds with 0.1 m/s, 0 or 1 of 10 without).

use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3};

use crate::error::{check_finite, Error, Result};
use crate::kinematics::{foot_jacobian, foot_position};
use crate::robot::{Leg, SpotGeometry};

const N: usize = 18;
const M: usize = 28;

/// Noise settings of the filter (standard deviations).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorConfig {
    /// Accelerometer noise [m/s²].
    pub accel_sigma: f64,
    /// Random walk of the torso position per √s \[m\].
    pub position_sigma: f64,
    /// Random walk of a stance foot per √s \[m\] (slip).
    pub stance_foot_sigma: f64,
    /// Random walk of a swinging foot per √s \[m\] (it moves).
    pub swing_foot_sigma: f64,
    /// Leg-kinematics foot position error \[m\].
    pub kinematics_sigma: f64,
    /// Leg-odometry velocity error [m/s].
    pub velocity_sigma: f64,
    /// Stance-foot height error \[m\].
    pub height_sigma: f64,
    /// Slip rejection (None: off): a stance leg whose odometry velocity differs from the
    /// predicted torso velocity by more than this [m/s] is taken to slip, and dropped from that
    /// step's update as a swinging leg is (its odometry ignored, its foot free to move), unless
    /// every stance leg differs (then the prediction is the odd one out and all are kept).
    /// The odometry assumes a still contact point; a foot sliding down a slope breaks that,
    /// and the filter would otherwise carry the torso along with the slide.
    pub slip_speed: Option<f64>,
}

impl EstimatorConfig {
    /// Checks that every standard deviation is finite and positive (a zero one would make the
    /// filter trust that input exactly, and its covariance singular).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the field.
    pub fn validate(&self) -> Result<()> {
        let fields = [
            ("accel_sigma", self.accel_sigma),
            ("position_sigma", self.position_sigma),
            ("stance_foot_sigma", self.stance_foot_sigma),
            ("swing_foot_sigma", self.swing_foot_sigma),
            ("kinematics_sigma", self.kinematics_sigma),
            ("velocity_sigma", self.velocity_sigma),
            ("height_sigma", self.height_sigma),
        ];
        let slip = self.slip_speed.map(|v| ("slip_speed", v));
        for (field, v) in fields.into_iter().chain(slip) {
            if !(v.is_finite() && (1e-6..=1e3).contains(&v)) {
                return Err(Error::InvalidConfig {
                    field,
                    reason: format!("must be in [1e-6, 1e3], got {v}"),
                });
            }
        }
        Ok(())
    }
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            accel_sigma: 0.5,
            position_sigma: 0.01,
            stance_foot_sigma: 0.01,
            swing_foot_sigma: 10.0,
            kinematics_sigma: 0.01,
            velocity_sigma: 0.1,
            height_sigma: 0.01,
            slip_speed: None,
        }
    }
}

/// One step's sensor readings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorInputs {
    /// Torso orientation (w, x, y, z), body → world.
    pub quat_world_body: [f64; 4],
    /// Angular velocity, body frame [rad/s].
    pub gyro_body: [f64; 3],
    /// Specific force (the accelerometer), body frame [m/s²].
    pub accel_body: [f64; 3],
    /// Joint angles and rates (FL, FR, HL, HR × hx, hy, kn).
    pub q: [f64; 12],
    /// Joint rates [rad/s].
    pub qd: [f64; 12],
    /// Which feet are in stance (the gait's plan or a contact detector).
    pub contact: [bool; 4],
    /// The height each foot's centre has when it stands on the ground [m, world]: the ground
    /// under it plus the foot radius along the normal (`h + r / n_z`).
    pub ground_z: [f64; 4],
    /// The ground's normal under each foot (world frame; normalised here): a stance foot
    /// rolls about its contact point, one radius along it.
    pub ground_normal: [[f64; 3]; 4],
}

/// The Kalman filter's state and covariance.
#[derive(Debug, Clone)]
pub struct StateEstimator {
    config: EstimatorConfig,
    geometry: SpotGeometry,
    x: SVector<f64, N>,
    p: SMatrix<f64, N, N>,
}

impl StateEstimator {
    /// A filter starting at torso position `p0` at rest, the feet where the kinematics of
    /// `inputs` put them.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for an invalid `config`, [`Error::NonFinite`] for a NaN/inf
    /// input.
    pub fn new(config: EstimatorConfig, p0: [f64; 3], inputs: &EstimatorInputs) -> Result<Self> {
        config.validate()?;
        check_inputs(inputs)?;
        check_finite("p0", &p0)?;
        let geometry = SpotGeometry::default();
        let r = rotation(inputs);
        let mut x = SVector::<f64, N>::zeros();
        x.fixed_rows_mut::<3>(0).copy_from(&Vector3::from(p0));
        for leg in Leg::ALL {
            let foot = Vector3::from(p0) + r * leg_foot(&geometry, leg, &inputs.q);
            x.fixed_rows_mut::<3>(6 + 3 * leg.index()).copy_from(&foot);
        }
        let p = SMatrix::<f64, N, N>::identity() * 1e-4;
        Ok(Self {
            config,
            geometry,
            x,
            p,
        })
    }

    /// Torso position estimate [m, world].
    #[must_use]
    pub fn position(&self) -> [f64; 3] {
        [self.x[0], self.x[1], self.x[2]]
    }

    /// Torso velocity estimate [m/s, world].
    #[must_use]
    pub fn velocity(&self) -> [f64; 3] {
        [self.x[3], self.x[4], self.x[5]]
    }

    /// Foot position estimates [m, world], FL, FR, HL, HR.
    #[must_use]
    pub fn feet(&self) -> [[f64; 3]; 4] {
        Leg::ALL.map(|leg| {
            let i = 6 + 3 * leg.index();
            [self.x[i], self.x[i + 1], self.x[i + 2]]
        })
    }

    /// The noise settings.
    #[must_use]
    pub fn config(&self) -> &EstimatorConfig {
        &self.config
    }

    /// One predict-and-correct step of `dt` seconds.
    ///
    /// # Errors
    /// [`Error::NonFinite`] for a NaN/inf input, [`Error::InvalidConfig`] for a `dt` outside
    /// (0, 0.1] s or a zero quaternion (the estimate is then unchanged).
    pub fn step(&mut self, inputs: &EstimatorInputs, dt: f64) -> Result<()> {
        check_inputs(inputs)?;
        if !(dt.is_finite() && dt > 0.0 && dt <= 0.1) {
            return Err(Error::InvalidConfig {
                field: "dt",
                reason: format!("must be in (0, 0.1] s, got {dt}"),
            });
        }
        let c = self.config;
        let r = rotation(inputs);
        let accel = r * Vector3::from(inputs.accel_body) + Vector3::new(0.0, 0.0, -9.81);
        let rolling = Leg::ALL.map(|leg| self.rolling_velocity(&r, inputs, leg));
        let omega = Vector3::from(inputs.gyro_body);
        // The torso velocity each leg's odometry implies (meaningful for stance legs only).
        let v_leg = Leg::ALL.map(|leg| {
            let i = leg.index();
            let r_foot = leg_foot(&self.geometry, leg, &inputs.q);
            let j = foot_jacobian(&self.geometry, leg, leg_angles(&inputs.q, leg));
            let qd = Vector3::new(inputs.qd[3 * i], inputs.qd[3 * i + 1], inputs.qd[3 * i + 2]);
            rolling[i] - r * (j * qd + omega.cross(&r_foot))
        });
        let stance = self.anchored(inputs, &v_leg, dt, &accel);

        // Predict.
        let mut a = SMatrix::<f64, N, N>::identity();
        for k in 0..3 {
            a[(k, 3 + k)] = dt;
        }
        let mut x = a * self.x;
        for k in 0..3 {
            x[k] += 0.5 * dt * dt * accel[k];
            x[3 + k] += dt * accel[k];
        }
        for leg in Leg::ALL.iter().filter(|leg| stance[leg.index()]) {
            for k in 0..3 {
                x[6 + 3 * leg.index() + k] += dt * rolling[leg.index()][k];
            }
        }
        let mut q = SMatrix::<f64, N, N>::zeros();
        for k in 0..3 {
            q[(k, k)] = c.position_sigma.powi(2) * dt;
            q[(3 + k, 3 + k)] = (c.accel_sigma * dt).powi(2);
        }
        for leg in Leg::ALL {
            let sigma = if stance[leg.index()] {
                c.stance_foot_sigma
            } else {
                c.swing_foot_sigma
            };
            for k in 0..3 {
                let i = 6 + 3 * leg.index() + k;
                q[(i, i)] = sigma.powi(2) * dt;
            }
        }
        let p = a * self.p * a.transpose() + q;

        // Correct.
        let mut h = SMatrix::<f64, M, N>::zeros();
        let mut y = SVector::<f64, M>::zeros();
        let mut noise = SVector::<f64, M>::zeros();
        let big = 1e3;
        for leg in Leg::ALL {
            let i = leg.index();
            // A slipping stance foot is still on the ground: its height stays measured.
            let on_ground = inputs.contact[i];
            let stance = stance[i];
            let rel = r * leg_foot(&self.geometry, leg, &inputs.q);
            for k in 0..3 {
                // Foot relative to the torso.
                h[(3 * i + k, k)] = -1.0;
                h[(3 * i + k, 6 + 3 * i + k)] = 1.0;
                y[3 * i + k] = rel[k];
                noise[3 * i + k] = c.kinematics_sigma.powi(2) * if stance { 1.0 } else { big };
                // The torso velocity the stance leg implies.
                h[(12 + 3 * i + k, 3 + k)] = 1.0;
                y[12 + 3 * i + k] = v_leg[i][k];
                noise[12 + 3 * i + k] = c.velocity_sigma.powi(2) * if stance { 1.0 } else { big };
            }
            // A stance foot's height is the ground's.
            h[(24 + i, 6 + 3 * i + 2)] = 1.0;
            y[24 + i] = inputs.ground_z[i];
            noise[24 + i] = c.height_sigma.powi(2) * if on_ground { 1.0 } else { big * big };
        }
        // The measurement noise is diagonal, so the measurements can be folded in one at a
        // time (scalar updates, no matrix inverse): the same posterior, O(M·N²) work.
        let (mut x, mut p) = (x, p);
        for m in 0..M {
            let row = h.row(m);
            let ph = p * row.transpose();
            let innovation_var = (row * ph)[0] + noise[m];
            if innovation_var.is_nan() || innovation_var <= 0.0 {
                continue;
            }
            let gain = ph / innovation_var;
            let residual = y[m] - (row * x)[0];
            x += gain * residual;
            p -= gain * ph.transpose();
        }
        if x.iter().all(|v| v.is_finite()) {
            self.x = x;
            self.p = 0.5 * (p + p.transpose()); // symmetric against rounding drift
        }
        Ok(())
    }
}

impl StateEstimator {
    /// Which legs anchor this step: the stance legs, less those slipping (see
    /// [`EstimatorConfig::slip_speed`]) against the torso velocity predicted from the last
    /// estimate and the accelerometer.
    fn anchored(
        &self,
        inputs: &EstimatorInputs,
        v_leg: &[Vector3<f64>; 4],
        dt: f64,
        accel: &Vector3<f64>,
    ) -> [bool; 4] {
        let Some(limit) = self.config.slip_speed else {
            return inputs.contact;
        };
        let predicted = Vector3::new(self.x[3], self.x[4], self.x[5]) + dt * accel;
        let mut anchored = inputs.contact;
        for (i, a) in anchored.iter_mut().enumerate() {
            *a = *a && (v_leg[i] - predicted).norm() <= limit;
        }
        if anchored.iter().any(|&a| a) {
            anchored
        } else {
            inputs.contact
        }
    }

    /// The velocity [m/s, world] of `leg`'s foot centre rolling without slipping: its lower
    /// leg's angular velocity (the torso's, plus the hip roll about body x and hip pitch and
    /// knee about the rolled y axis) crossed with the radius along the ground's normal.
    fn rolling_velocity(
        &self,
        r: &nalgebra::Matrix3<f64>,
        inputs: &EstimatorInputs,
        leg: Leg,
    ) -> Vector3<f64> {
        let i = 3 * leg.index();
        let (s, c) = inputs.q[i].sin_cos();
        let w_shank_body = Vector3::from(inputs.gyro_body)
            + Vector3::x() * inputs.qd[i]
            + Vector3::new(0.0, c, s) * (inputs.qd[i + 1] + inputs.qd[i + 2]);
        let normal = Vector3::from(inputs.ground_normal[leg.index()]).normalize();
        (r * w_shank_body).cross(&(self.geometry.foot_radius * normal))
    }
}

fn leg_angles(q: &[f64; 12], leg: Leg) -> [f64; 3] {
    let i = 3 * leg.index();
    [q[i], q[i + 1], q[i + 2]]
}

fn leg_foot(geometry: &SpotGeometry, leg: Leg, q: &[f64; 12]) -> Vector3<f64> {
    foot_position(geometry, leg, leg_angles(q, leg))
}

fn rotation(inputs: &EstimatorInputs) -> nalgebra::Matrix3<f64> {
    let [w, x, y, z] = inputs.quat_world_body;
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
        .to_rotation_matrix()
        .into_inner()
}

fn check_inputs(inputs: &EstimatorInputs) -> Result<()> {
    check_finite("quat_world_body", &inputs.quat_world_body)?;
    check_finite("gyro_body", &inputs.gyro_body)?;
    check_finite("accel_body", &inputs.accel_body)?;
    check_finite("q", &inputs.q)?;
    check_finite("qd", &inputs.qd)?;
    check_finite("ground_z", &inputs.ground_z)?;
    for n in &inputs.ground_normal {
        check_finite("ground_normal", n)?;
        if n.iter().map(|v| v * v).sum::<f64>() < 1e-12 {
            return Err(Error::InvalidConfig {
                field: "ground_normal",
                reason: "each normal must be a non-zero vector".to_owned(),
            });
        }
    }
    let norm = inputs
        .quat_world_body
        .iter()
        .map(|v| v * v)
        .sum::<f64>()
        .sqrt();
    if norm < 1e-9 {
        return Err(Error::InvalidConfig {
            field: "quat_world_body",
            reason: "must be a non-zero quaternion".to_owned(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn standing() -> EstimatorInputs {
        let mut q = [0.0; 12];
        for leg in 0..4 {
            q[3 * leg + 1] = 1.04;
            q[3 * leg + 2] = -1.8;
        }
        EstimatorInputs {
            quat_world_body: [1.0, 0.0, 0.0, 0.0],
            gyro_body: [0.0; 3],
            accel_body: [0.0, 0.0, 9.81],
            q,
            qd: [0.0; 12],
            contact: [true; 4],
            ground_z: [0.0; 4],
            ground_normal: [[0.0, 0.0, 1.0]; 4],
        }
    }

    #[test]
    fn a_standing_robot_stays_put_and_a_moving_one_is_tracked() {
        let inputs = standing();
        let foot_z = leg_foot(&SpotGeometry::default(), Leg::FL, &inputs.q).z;
        let mut est = StateEstimator::new(EstimatorConfig::default(), [0.0, 0.0, -foot_z], &inputs)
            .unwrap_or_else(|e| panic!("{e}"));
        for _ in 0..200 {
            est.step(&inputs, 0.002).unwrap_or_else(|e| panic!("{e}"));
        }
        let v = est.velocity();
        assert!(v.iter().all(|c| c.abs() < 1e-6), "{v:?}");
        assert!((est.position()[2] + foot_z).abs() < 1e-6);
        // An accelerometer bias of 0.5 m/s² forward for 1 s: pure integration would drift
        // 0.5 m/s; the stance legs hold the velocity near zero.
        let mut biased = inputs;
        biased.accel_body[0] = 0.5;
        for _ in 0..500 {
            est.step(&biased, 0.002).unwrap_or_else(|e| panic!("{e}"));
        }
        assert!(est.velocity()[0].abs() < 0.05, "{:?}", est.velocity());
        let mut bad = inputs;
        bad.gyro_body[1] = f64::NAN;
        assert!(est.step(&bad, 0.002).is_err());
        assert!(est.step(&inputs, 0.0).is_err());
        let mut zero = inputs;
        zero.quat_world_body = [0.0; 4];
        assert!(matches!(
            est.step(&zero, 0.002),
            Err(Error::InvalidConfig {
                field: "quat_world_body",
                ..
            })
        ));
    }

    #[test]
    fn a_slipping_stance_leg_is_dropped_and_a_common_motion_kept() {
        // FL's hip pitch turns while the robot stands: its odometry says the torso moves at
        // about 0.2 m/s, the other three legs and the accelerometer that it stands still.
        let mut slipping = standing();
        slipping.qd[1] = 0.5;
        let foot_z = leg_foot(&SpotGeometry::default(), Leg::FL, &slipping.q).z;
        let run = |config: EstimatorConfig, inputs: &EstimatorInputs| {
            let mut est = StateEstimator::new(config, [0.0, 0.0, -foot_z], inputs)
                .unwrap_or_else(|e| panic!("{e}"));
            for _ in 0..100 {
                est.step(inputs, 0.002).unwrap_or_else(|e| panic!("{e}"));
            }
            Vector3::from(est.velocity()).norm()
        };
        let off = EstimatorConfig::default();
        let on = EstimatorConfig {
            slip_speed: Some(0.1),
            ..off
        };
        let v_leg = run(off, &slipping);
        assert!(v_leg > 0.02, "without rejection the slip leaks in: {v_leg}");
        // Dropped as a swinging leg is: its odometry weighted a thousandth.
        let v = run(on, &slipping);
        assert!(
            v < 0.01 * v_leg,
            "the slipping leg was kept: {v} (without: {v_leg})"
        );
        // Every leg reports the same motion: the prediction is the odd one out, and the legs
        // are kept (the estimate moves as without rejection).
        let mut all = standing();
        for leg in 0..4 {
            all.qd[3 * leg + 1] = 0.5;
        }
        assert!((run(on, &all) - run(off, &all)).abs() < 1e-12);
        let bad = EstimatorConfig {
            slip_speed: Some(f64::NAN),
            ..off
        };
        assert!(matches!(
            bad.validate(),
            Err(Error::InvalidConfig {
                field: "slip_speed",
                ..
            })
        ));
    }

    #[test]
    fn invalid_noise_settings_are_refused() {
        let config = EstimatorConfig {
            velocity_sigma: 0.0,
            ..EstimatorConfig::default()
        };
        assert!(matches!(
            StateEstimator::new(config, [0.0; 3], &standing()),
            Err(Error::InvalidConfig {
                field: "velocity_sigma",
                ..
            })
        ));
    }
}
