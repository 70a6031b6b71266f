//! Mass properties of the whole robot: total mass, centre of mass and the composite inertia about
//! it at the current joint configuration — the single rigid body the MPC plans for.
//!
//! The link inertials come from the simulation model (the MJCF's `body_mass`, `body_ipos`,
//! `body_iquat`, `body_inertia`), so the controller and the physics agree on one set of numbers.

use nalgebra::{Matrix3, Vector3};

use crate::error::{Error, Result};
use crate::kinematics::link_poses;
use crate::robot::{Leg, SpotGeometry};

/// One rigid link's inertial properties, in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkInertial {
    /// Mass [kg], > 0.
    pub mass: f64,
    /// Centre of mass in the link frame [m].
    pub com: [f64; 3],
    /// Inertia about the centre of mass, in the link frame's axes [kg·m²] (symmetric).
    pub inertia: [[f64; 3]; 3],
}

impl LinkInertial {
    fn validate(&self, field: &'static str) -> Result<()> {
        let values = std::iter::once(self.mass)
            .chain(self.com)
            .chain(self.inertia.iter().flatten().copied());
        if values.clone().any(|v| !v.is_finite()) {
            return Err(Error::InvalidConfig {
                field,
                reason: "must be finite".to_owned(),
            });
        }
        if self.mass <= 0.0 {
            return Err(Error::InvalidConfig {
                field,
                reason: format!("mass must be > 0 kg, got {}", self.mass),
            });
        }
        let m = Matrix3::from(self.inertia).transpose();
        if (m - m.transpose()).abs().max() > 1e-9 * m.abs().max().max(1e-12) {
            return Err(Error::InvalidConfig {
                field,
                reason: "inertia must be symmetric".to_owned(),
            });
        }
        if m.symmetric_eigenvalues().min() <= 0.0 {
            return Err(Error::InvalidConfig {
                field,
                reason: "inertia must be positive definite".to_owned(),
            });
        }
        Ok(())
    }

    fn inertia_matrix(&self) -> Matrix3<f64> {
        // nalgebra's From<[[f64; 3]; 3]> reads columns; the array is row-major.
        Matrix3::from(self.inertia).transpose()
    }
}

/// The robot's links: the torso and, per leg (FL, FR, HL, HR), hip, upper leg and lower leg.
#[derive(Debug, Clone, PartialEq)]
pub struct MassProperties {
    /// The torso, in the body frame.
    pub torso: LinkInertial,
    /// Per leg: hip, upper leg, lower leg, each in its own link frame.
    pub legs: [[LinkInertial; 3]; 4],
}

/// The robot as one rigid body at a joint configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CompositeBody {
    /// Total mass [kg].
    pub mass: f64,
    /// Centre of mass in the body frame [m].
    pub com_body: Vector3<f64>,
    /// Inertia about the centre of mass, body-frame axes [kg·m²].
    pub inertia_body: Matrix3<f64>,
}

impl MassProperties {
    /// Checks every link (finite, positive mass, symmetric positive-definite inertia).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the first bad link.
    pub fn validated(self) -> Result<Self> {
        self.torso.validate("mass_properties.torso")?;
        const NAMES: [[&str; 3]; 4] = [
            ["FL_hip", "FL_uleg", "FL_lleg"],
            ["FR_hip", "FR_uleg", "FR_lleg"],
            ["HL_hip", "HL_uleg", "HL_lleg"],
            ["HR_hip", "HR_uleg", "HR_lleg"],
        ];
        for (links, names) in self.legs.iter().zip(NAMES) {
            for (link, name) in links.iter().zip(names) {
                link.validate(name)?;
            }
        }
        Ok(self)
    }

    /// Total mass [kg].
    #[must_use]
    pub fn total_mass(&self) -> f64 {
        self.torso.mass + self.legs.iter().flatten().map(|l| l.mass).sum::<f64>()
    }

    /// The composite rigid body at joint angles `q` (12, legs FL, FR, HL, HR × hx, hy, kn):
    /// total mass, centre of mass and the inertia about it (parallel-axis theorem over links).
    #[must_use]
    pub fn composite(&self, geometry: &SpotGeometry, q: &[f64; 12]) -> CompositeBody {
        // (mass, com in body frame, inertia about own com in body axes) of every link.
        let mut parts: Vec<(f64, Vector3<f64>, Matrix3<f64>)> = Vec::with_capacity(13);
        parts.push((
            self.torso.mass,
            Vector3::from(self.torso.com),
            self.torso.inertia_matrix(),
        ));
        for leg in Leg::ALL {
            let i = 3 * leg.index();
            let poses = link_poses(geometry, leg, [q[i], q[i + 1], q[i + 2]]);
            for (link, (r, p)) in self.legs[leg.index()].iter().zip(poses) {
                let com = p + r * Vector3::from(link.com);
                parts.push((link.mass, com, r * link.inertia_matrix() * r.transpose()));
            }
        }
        let mass: f64 = parts.iter().map(|(m, _, _)| m).sum();
        let com_body = parts
            .iter()
            .fold(Vector3::zeros(), |acc, (m, c, _)| acc + *m * c)
            / mass;
        let inertia_body = parts.iter().fold(Matrix3::zeros(), |acc, (m, c, i)| {
            let d = c - com_body;
            acc + i + *m * (Matrix3::identity() * d.norm_squared() - d * d.transpose())
        });
        CompositeBody {
            mass,
            com_body,
            inertia_body,
        }
    }
}

impl MassProperties {
    /// The rotational inertia the MPC plans with [kg·m², body axes], about the whole robot's
    /// centre of mass `body.com_body`: the torso and the swing legs (carried rigidly by their
    /// joint servos), but not the stance legs, whose feet are pinned to the ground so that they
    /// do not turn with the torso.
    ///
    /// Spot's legs are a third of its mass. Counting the stance legs' parallel-axis terms as the
    /// rigid-body composite does doubles the roll inertia; measured in MuJoCo, a 30 Hz MPC
    /// planning with it over-corrects the torso into a growing oscillation at half the MPC rate
    /// while standing, and standing is still at 0.01° with this inertia.
    #[must_use]
    pub fn planning_inertia(
        &self,
        geometry: &SpotGeometry,
        q: &[f64; 12],
        stance: &[bool; 4],
        body: &CompositeBody,
    ) -> Matrix3<f64> {
        let add = |acc: Matrix3<f64>, mass: f64, com: Vector3<f64>, inertia: Matrix3<f64>| {
            let d = com - body.com_body;
            acc + inertia + mass * (Matrix3::identity() * d.norm_squared() - d * d.transpose())
        };
        let mut total = add(
            Matrix3::zeros(),
            self.torso.mass,
            Vector3::from(self.torso.com),
            self.torso.inertia_matrix(),
        );
        for leg in Leg::ALL {
            if stance[leg.index()] {
                continue;
            }
            let i = 3 * leg.index();
            let poses = link_poses(geometry, leg, [q[i], q[i + 1], q[i + 2]]);
            for (link, (r, p)) in self.legs[leg.index()].iter().zip(poses) {
                let com = p + r * Vector3::from(link.com);
                total = add(
                    total,
                    link.mass,
                    com,
                    r * link.inertia_matrix() * r.transpose(),
                );
            }
        }
        total
    }

    /// Joint torques [N·m] (hx, hy, kn) that hold `leg`'s own links still against gravity:
    /// τ = −Σ_links J_comᵀ m g_body, with `g_body` the gravity vector in the body frame [m/s²].
    ///
    /// Spot's legs are about a third of its mass, too much to neglect (the single-rigid-body MPC
    /// plans forces for the whole robot; this term makes the feet apply them).
    #[must_use]
    pub fn leg_gravity_torques(
        &self,
        geometry: &SpotGeometry,
        leg: Leg,
        q: [f64; 3],
        g_body: Vector3<f64>,
    ) -> Vector3<f64> {
        let poses = link_poses(geometry, leg, q);
        // Joint axes (body frame) and anchor points: hx about x at the hip, hy and kn about the
        // rolled y axis at the upper- and lower-leg origins.
        let axes = [
            Vector3::x(),
            poses[1].0 * Vector3::y(),
            poses[1].0 * Vector3::y(),
        ];
        let anchors = [poses[0].1, poses[1].1, poses[2].1];
        let mut tau = Vector3::zeros();
        for (j, (link, (r, p))) in self.legs[leg.index()].iter().zip(poses).enumerate() {
            let com = p + r * Vector3::from(link.com);
            let weight = link.mass * g_body;
            // Joints 0..=j move link j.
            for k in 0..=j {
                tau[k] -= axes[k].cross(&(com - anchors[k])).dot(&weight);
            }
        }
        tau
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(mass: f64, com: [f64; 3]) -> LinkInertial {
        LinkInertial {
            mass,
            com,
            inertia: [[1e-6, 0.0, 0.0], [0.0, 1e-6, 0.0], [0.0, 0.0, 1e-6]],
        }
    }

    #[test]
    fn point_masses_give_parallel_axis_inertia() {
        let props = MassProperties {
            torso: point(10.0, [0.0, 0.0, 0.0]),
            legs: [[point(1.0, [0.0, 0.0, 0.0]); 3]; 4],
        };
        let g = SpotGeometry::default();
        let q = [0.0; 12];
        let body = props.composite(&g, &q);
        assert!((body.mass - 22.0).abs() < 1e-12);
        // Symmetric legs: the com lies on the mid-plane.
        assert!(body.com_body.y.abs() < 1e-12);
        // Izz = Σ m (x² + y²) about the com, to within the tiny link inertias.
        let mut izz = 10.0 * (body.com_body.x.powi(2) + body.com_body.y.powi(2));
        for leg in Leg::ALL {
            for (_, p) in link_poses(&g, leg, [0.0; 3]) {
                let d = p - body.com_body;
                izz += d.x * d.x + d.y * d.y;
            }
        }
        assert!(
            (body.inertia_body[(2, 2)] - izz).abs() < 1e-4,
            "{}",
            body.inertia_body
        );
    }

    #[test]
    fn gravity_torques_balance_a_point_mass_on_the_foot() {
        // All leg mass at the lower leg's com: the torques equal Jᵀ of the weight there.
        let mut props = MassProperties {
            torso: point(10.0, [0.0; 3]),
            legs: [[point(1e-9, [0.0; 3]); 3]; 4],
        };
        props.legs[0][2] = point(2.0, [0.0, 0.0, -0.3365]);
        let g = SpotGeometry::default();
        let q = [0.1, 0.9, -1.6];
        let g_body = Vector3::new(0.0, 0.0, -9.81);
        let tau = props.leg_gravity_torques(&g, Leg::FL, q, g_body);
        let jac = crate::kinematics::foot_jacobian(&g, Leg::FL, q);
        let expected = -(jac.transpose() * (2.0 * g_body));
        assert!((tau - expected).norm() < 1e-6, "{tau} vs {expected}");
    }

    #[test]
    fn invalid_links_are_rejected_by_name() {
        let mut props = MassProperties {
            torso: point(10.0, [0.0; 3]),
            legs: [[point(1.0, [0.0; 3]); 3]; 4],
        };
        props.legs[2][1].mass = -1.0;
        match props.clone().validated() {
            Err(Error::InvalidConfig { field, .. }) => assert_eq!(field, "HL_uleg"),
            other => panic!("{other:?}"),
        }
        props.legs[2][1].mass = 1.0;
        props.torso.inertia[0][1] = 0.5;
        assert!(props.validated().is_err());
    }
}
