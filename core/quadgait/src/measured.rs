//! What a controller reads on a robot: the simulator's state through noisy sensors, with the
//! torso's position and velocity from the state estimator ([`StateEstimator`]) instead of the
//! simulator's, as on hardware, where nothing measures them.
//!
//! Each step takes the true state, one row of sensor noise already drawn by the caller (seeded
//! streams stay in one place, and a noise-free row gives exact sensors), the accelerometer's
//! specific force, the stance flags (the gait's plan, with [`sensed_contact`] where the feet's
//! contact sensors are read) and the map the controller plans on for the ground under the
//! estimated feet. On a perceived map fused in the estimate's frame
//! the estimate and the ground it reads then share one frame. The returned state is the
//! measured one with the estimate's position and velocity in place of the simulator's.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::error::{check_finite, Error, Result};
use crate::estimator::{EstimatorConfig, EstimatorInputs, StateEstimator};
use crate::robot::SpotGeometry;
use crate::terrain::TerrainMap;

/// Columns of one step's sensor noise, in this order: the attitude error as a rotation vector
/// in the body frame (3) \[rad\], the joint angles (12) \[rad\], the torso's velocity (3) [m/s],
/// the body rates (3) [rad/s], the joint rates (12) [rad/s], the accelerometer (3) [m/s²].
pub const NOISE_COLUMNS: usize = 36;

/// Net force on a foot above which its contact sensor reads touch \[N\]: about a fifth of the
/// robot's weight (Spot, 32.7 kg: 321 N), below a loaded stance foot's 80–160 N, so that a foot
/// only touching down or lifting off, when it slides most, anchors no odometry. Bound on the
/// perceived map and the estimate, 16 `mixed` evaluation courses: 8 reached the goal at 60 N,
/// 7 at 15 N, 4 with the plan alone (5, 5 and 1 of 8 `paper` courses).
pub const CONTACT_FORCE_N: f64 = 60.0;

/// The stance flags the estimator trusts: a foot the gait plans in stance whose contact sensor
/// reads touch (`force`: the net force on each foot \[N\], world frame, MuJoCo's `contact`
/// sensor). The plan alone calls a foot still in the air at a bound's touchdown, or off the
/// ground in its flight, a still stance foot, and its odometry then pulls the estimate; the
/// sensor alone would count a swing foot that brushes a step's edge.
#[must_use]
pub fn sensed_contact(planned: [bool; 4], force: [[f64; 3]; 4]) -> [bool; 4] {
    let mut out = [false; 4];
    for (k, f) in force.iter().enumerate() {
        let norm2 = f[0] * f[0] + f[1] * f[1] + f[2] * f[2];
        out[k] = planned[k] && norm2 > CONTACT_FORCE_N * CONTACT_FORCE_N;
    }
    out
}

/// What the simulator knows of one robot at a step: the truth the sensors measure.
#[derive(Debug, Clone, Copy)]
pub struct TrueState<'a> {
    /// MuJoCo qpos (19).
    pub qpos: &'a [f64],
    /// MuJoCo qvel (18).
    pub qvel: &'a [f64],
    /// The accelerometer's specific force [m/s², body].
    pub accel_body: [f64; 3],
}

/// One robot's estimated state (see the module documentation).
#[derive(Debug, Clone)]
pub struct MeasuredState {
    config: EstimatorConfig,
    foot_radius: f64,
    estimator: Option<StateEstimator>,
    qpos: [f64; 19],
    qvel: [f64; 18],
}

impl MeasuredState {
    /// A state that starts its filter at the first [`read`](Self::read), from the true pose.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for an invalid filter `config`.
    pub fn new(config: EstimatorConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            config,
            foot_radius: SpotGeometry::default().foot_radius,
            estimator: None,
            qpos: [0.0; 19],
            qvel: [0.0; 18],
        })
    }

    /// Forgets the filter: the next read starts it again from the true pose (a new episode).
    pub fn reset(&mut self) {
        self.estimator = None;
    }

    /// The last state read (MuJoCo layout: qpos 19, qvel 18).
    #[must_use]
    pub fn last(&self) -> (&[f64; 19], &[f64; 18]) {
        (&self.qpos, &self.qvel)
    }

    /// One step: the state the controller reads, from the `truth`, one row of `noise`
    /// ([`NOISE_COLUMNS`]), the planned `contact`s and the `ground` the controller plans on.
    ///
    /// # Errors
    /// [`Error::Shape`] for wrong lengths; [`Error::NonFinite`] for a NaN/inf input (the last
    /// state read is then unchanged).
    pub fn read(
        &mut self,
        truth: &TrueState<'_>,
        noise: &[f64],
        contact: [bool; 4],
        ground: &TerrainMap,
        dt: f64,
    ) -> Result<(&[f64; 19], &[f64; 18])> {
        let (qpos, accel_body) = (truth.qpos, truth.accel_body);
        let (mut q, mut qd) = (fixed::<19>("qpos", qpos)?, fixed::<18>("qvel", truth.qvel)?);
        let noise = fixed::<NOISE_COLUMNS>("noise", noise)?;
        check_finite("qpos", &q)?;
        check_finite("qvel", &qd)?;
        check_finite("noise", &noise)?;
        check_finite("accel_body", &accel_body)?;
        // The attitude error turns the body frame: the true quaternion times the error's.
        let turn = UnitQuaternion::from_scaled_axis(Vector3::new(noise[0], noise[1], noise[2]));
        let measured = Quaternion::new(q[3], q[4], q[5], q[6]) * turn.into_inner();
        let attitude = [measured.w, measured.i, measured.j, measured.k];
        q[3..7].copy_from_slice(&attitude);
        add(&mut q[7..19], &noise[3..15]);
        add(&mut qd[0..3], &noise[15..18]);
        add(&mut qd[3..6], &noise[18..21]);
        add(&mut qd[6..18], &noise[21..33]);
        let mut accel = accel_body;
        add(&mut accel, &noise[33..36]);
        let mut inputs = EstimatorInputs {
            quat_world_body: attitude,
            gyro_body: [qd[3], qd[4], qd[5]],
            accel_body: accel,
            q: tail::<12>(&q[7..19]),
            qd: tail::<12>(&qd[6..18]),
            contact,
            ground_z: [0.0; 4],
            ground_normal: [[0.0, 0.0, 1.0]; 4],
        };
        let estimator = match &mut self.estimator {
            Some(estimator) => {
                for (k, foot) in estimator.feet().iter().enumerate() {
                    let (h, n) = ground.height_and_normal(foot[0], foot[1]);
                    // A stance foot's centre sits one radius from the ground along its normal:
                    // r / n_z above the ground under it.
                    inputs.ground_z[k] = h + self.foot_radius / n[2];
                    inputs.ground_normal[k] = [n[0], n[1], n[2]];
                }
                estimator.step(&inputs, dt)?;
                estimator
            }
            // Started from the known pose at rest (the constructor reads no contacts or ground).
            slot @ None => slot.insert(StateEstimator::new(
                self.config,
                [qpos[0], qpos[1], qpos[2]],
                &inputs,
            )?),
        };
        q[0..3].copy_from_slice(&estimator.position());
        qd[0..3].copy_from_slice(&estimator.velocity());
        (self.qpos, self.qvel) = (q, qd);
        Ok((&self.qpos, &self.qvel))
    }
}

fn fixed<const K: usize>(name: &'static str, v: &[f64]) -> Result<[f64; K]> {
    v.try_into().map_err(|_| Error::Shape {
        name,
        expected: K,
        got: v.len(),
    })
}

fn tail<const K: usize>(v: &[f64]) -> [f64; K] {
    let mut out = [0.0; K];
    out.copy_from_slice(v);
    out
}

fn add(v: &mut [f64], e: &[f64]) {
    for (a, b) in v.iter_mut().zip(e) {
        *a += b;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn standing() -> ([f64; 19], [f64; 18]) {
        let mut q = [0.0; 19];
        q[2] = 0.5;
        q[3] = 1.0;
        for leg in 0..4 {
            q[7 + 3 * leg + 1] = 1.04;
            q[7 + 3 * leg + 2] = -1.8;
        }
        (q, [0.0; 18])
    }

    const G: [f64; 3] = [0.0, 0.0, 9.81];

    fn flat() -> TerrainMap {
        TerrainMap::flat()
    }

    fn truth<'a>(qpos: &'a [f64], qvel: &'a [f64], accel_body: [f64; 3]) -> TrueState<'a> {
        TrueState {
            qpos,
            qvel,
            accel_body,
        }
    }

    #[test]
    fn a_planned_stance_foot_counts_only_while_its_sensor_reads_touch() {
        let push = [0.0, 0.0, -120.0];
        let brush = [3.0, 0.0, -5.0];
        let force = [push, brush, push, [0.0; 3]];
        assert_eq!(
            sensed_contact([true, true, false, true], force),
            [true, false, false, false]
        );
        // A slope's normal force counts by its size, not its vertical part alone.
        let slope = [-70.0, 0.0, -10.0];
        assert_eq!(sensed_contact([true; 4], [slope; 4]), [true; 4]);
    }

    #[test]
    fn noise_free_reads_start_at_the_true_pose_and_stay_near_it_at_rest() {
        let mut m =
            MeasuredState::new(EstimatorConfig::default()).unwrap_or_else(|e| panic!("{e}"));
        let (q, qd) = standing();
        let ground = flat();
        let g = G;
        let noise = [0.0; NOISE_COLUMNS];
        let (first, _) = m
            .read(&truth(&q, &qd, g), &noise, [true; 4], &ground, 0.002)
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(first, &q);
        for _ in 0..500 {
            m.read(&truth(&q, &qd, g), &noise, [true; 4], &ground, 0.002)
                .unwrap_or_else(|e| panic!("{e}"));
        }
        let (read, read_v) = m.last();
        // Joints and attitude pass through; the estimate holds the pose the legs say.
        assert_eq!(&read[3..], &q[3..]);
        assert!((read[2] - q[2]).abs() < 0.05, "{}", read[2]);
        assert!(read_v[..3].iter().all(|v| v.abs() < 0.05), "{read_v:?}");
    }

    #[test]
    fn the_noise_row_lands_on_its_columns() {
        let mut m =
            MeasuredState::new(EstimatorConfig::default()).unwrap_or_else(|e| panic!("{e}"));
        let (q, qd) = standing();
        let mut noise = [0.0; NOISE_COLUMNS];
        noise[2] = 0.1; // yaw error 0.1 rad
        noise[3] = 0.01; // FL hip roll
        noise[18] = 0.2; // roll rate
        noise[21] = -0.3; // FL hip roll rate
        let (read, read_v) = m
            .read(&truth(&q, &qd, G), &noise, [true; 4], &flat(), 0.002)
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(
            (read[3] - (0.05f64).cos()).abs() < 1e-12 && (read[6] - (0.05f64).sin()).abs() < 1e-12
        );
        assert!((read[7] - 0.01).abs() < 1e-15);
        assert!((read_v[3] - 0.2).abs() < 1e-15 && (read_v[6] + 0.3).abs() < 1e-15);
    }

    #[test]
    fn bad_inputs_are_errors_and_keep_the_last_read() {
        let mut m =
            MeasuredState::new(EstimatorConfig::default()).unwrap_or_else(|e| panic!("{e}"));
        let (q, qd) = standing();
        let noise = [0.0; NOISE_COLUMNS];
        m.read(&truth(&q, &qd, G), &noise, [true; 4], &flat(), 0.002)
            .unwrap_or_else(|e| panic!("{e}"));
        let before = *m.last().0;
        let mut bad = q;
        bad[8] = f64::NAN;
        assert!(matches!(
            m.read(&truth(&bad, &qd, G), &noise, [true; 4], &flat(), 0.002),
            Err(Error::NonFinite { .. })
        ));
        assert!(matches!(
            m.read(&truth(&q[..18], &qd, G), &noise, [true; 4], &flat(), 0.002),
            Err(Error::Shape { .. })
        ));
        assert_eq!(m.last().0, &before);
    }
}
