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
    /// Mass \[kg\], > 0.
    pub mass: f64,
    /// Centre of mass in the link frame \[m\].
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
    /// Total mass \[kg\].
    pub mass: f64,
    /// Centre of mass in the body frame \[m\].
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

    /// Total mass \[kg\].
    #[must_use]
    pub fn total_mass(&self) -> f64 {
        self.torso.mass + self.legs.iter().flatten().map(|l| l.mass).sum::<f64>()
    }

    /// The composite rigid body at joint angles `q` (12, legs FL, FR, HL, HR × hx, hy, kn):
    /// total mass, centre of mass and the inertia about it (parallel-axis theorem over links).
    #[must_use]
    pub fn composite(&self, geometry: &SpotGeometry, q: &[f64; 12]) -> CompositeBody {
        self.composite_of(&self.all_leg_links(geometry, q))
    }

    /// [`composite`](Self::composite) from the legs' links already placed at a configuration
    /// (see [`crate::robot_data::RobotData`]).
    #[must_use]
    pub fn composite_of(&self, legs: &[LegLinks; 4]) -> CompositeBody {
        // (mass, com in body frame, inertia about own com in body axes) of every link.
        let mut parts: Vec<(f64, Vector3<f64>, Matrix3<f64>)> = Vec::with_capacity(13);
        parts.push((
            self.torso.mass,
            Vector3::from(self.torso.com),
            self.torso.inertia_matrix(),
        ));
        for leg in legs {
            for link in &leg.links {
                parts.push((link.mass, link.com, link.inertia));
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

    /// `leg`'s three links (hip, upper, lower leg) at joint angles `q` \[rad\]: their poses,
    /// centres of mass, inertias and centre-of-mass Jacobians, body frame.
    #[must_use]
    pub fn leg_links(&self, geometry: &SpotGeometry, leg: Leg, q: [f64; 3]) -> LegLinks {
        let [hip, upper, lower] = &self.legs[leg.index()];
        let [hip_frame, upper_frame, lower_frame] = link_jacobians(geometry, leg, q);
        LegLinks {
            links: [
                hip_frame.at(hip),
                upper_frame.at(upper),
                lower_frame.at(lower),
            ],
        }
    }

    /// [`leg_links`](Self::leg_links) of every leg at joint angles `q` (12).
    #[must_use]
    pub fn all_leg_links(&self, geometry: &SpotGeometry, q: &[f64; 12]) -> [LegLinks; 4] {
        Leg::ALL.map(|leg| {
            let i = 3 * leg.index();
            self.leg_links(geometry, leg, [q[i], q[i + 1], q[i + 2]])
        })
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
        self.planning_inertia_of(&self.all_leg_links(geometry, q), stance, body)
    }

    /// [`planning_inertia`](Self::planning_inertia) from the legs' links already placed at a
    /// configuration (see [`crate::robot_data::RobotData`]).
    #[must_use]
    pub fn planning_inertia_of(
        &self,
        legs: &[LegLinks; 4],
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
        for (leg, &down) in legs.iter().zip(stance) {
            if down {
                continue;
            }
            for link in &leg.links {
                total = add(total, link.mass, link.com, link.inertia);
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
        self.leg_links(geometry, leg, q).gravity_torques(g_body)
    }

    /// The joint-space mass matrix [kg·m²] of `leg`'s three links (hip, upper, lower leg) at
    /// joint angles `q`, as if the torso were fixed, plus `armature` [kg·m²] on each joint:
    /// `M = Σ m Jvᵀ Jv + Jωᵀ I Jω` over the links' centres of mass.
    #[must_use]
    pub fn leg_mass_matrix(
        &self,
        geometry: &SpotGeometry,
        leg: Leg,
        q: [f64; 3],
        armature: f64,
    ) -> Matrix3<f64> {
        self.leg_links(geometry, leg, q).mass_matrix(armature)
    }
}

/// One leg link at a joint configuration, body frame: pose, centre of mass, inertia and the
/// Jacobians of its centre of mass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkState {
    /// Mass \[kg\] (the link inertial's).
    pub mass: f64,
    /// `R_body_link`.
    pub rotation: Matrix3<f64>,
    /// Link frame origin [m, body].
    pub origin: Vector3<f64>,
    /// Centre of mass [m, body].
    pub com: Vector3<f64>,
    /// Inertia about the centre of mass, body axes [kg·m²].
    pub inertia: Matrix3<f64>,
    /// Linear Jacobian of the centre of mass, `∂com/∂q` over the leg's (hx, hy, kn) [m/rad];
    /// columns past the link's own joint are zero.
    pub jv: Matrix3<f64>,
    /// Angular Jacobian (body frame) over the leg's joints (dimensionless); columns past the
    /// link's own joint are zero.
    pub jw: Matrix3<f64>,
}

/// One leg's three links (hip, upper leg, lower leg) at a joint configuration
/// ([`MassProperties::leg_links`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegLinks {
    /// Hip, upper leg, lower leg.
    pub links: [LinkState; 3],
}

impl LegLinks {
    /// [`MassProperties::leg_gravity_torques`] at this configuration [N·m], for the gravity
    /// vector `g_body` [m/s², body frame].
    #[must_use]
    pub fn gravity_torques(&self, g_body: Vector3<f64>) -> Vector3<f64> {
        let mut tau = Vector3::zeros();
        for link in &self.links {
            tau -= link.jv.transpose() * (link.mass * g_body);
        }
        tau
    }

    /// [`MassProperties::leg_mass_matrix`] at this configuration [kg·m²], with `armature`
    /// [kg·m²] on each joint.
    #[must_use]
    pub fn mass_matrix(&self, armature: f64) -> Matrix3<f64> {
        let mut m = Matrix3::from_diagonal_element(armature);
        for link in &self.links {
            m += link.mass * link.jv.transpose() * link.jv
                + link.jw.transpose() * link.inertia * link.jw;
        }
        m
    }
}

/// One leg link's pose and the joints that move it, body frame.
struct LinkFrame {
    rotation: Matrix3<f64>,
    origin: Vector3<f64>,
    /// Joint axes and anchor points; columns past the link's own joint are zero.
    axes: [Vector3<f64>; 3],
    anchors: [Vector3<f64>; 3],
    /// Index of the link's own joint: joints 0..=joint move it.
    joint: usize,
}

impl LinkFrame {
    /// The link's centre of mass and inertia about it (body axes) and the linear and angular
    /// Jacobians of that centre of mass.
    fn at(&self, link: &LinkInertial) -> LinkState {
        let com = self.origin + self.rotation * Vector3::from(link.com);
        let inertia = self.rotation * link.inertia_matrix() * self.rotation.transpose();
        let mut jv = Matrix3::zeros();
        let mut jw = Matrix3::zeros();
        for k in 0..=self.joint {
            jv.set_column(k, &self.axes[k].cross(&(com - self.anchors[k])));
            jw.set_column(k, &self.axes[k]);
        }
        LinkState {
            mass: link.mass,
            rotation: self.rotation,
            origin: self.origin,
            com,
            inertia,
            jv,
            jw,
        }
    }
}

/// The three links of `leg` at joint angles `q`. Joint axes (body frame) and anchor points: hx
/// about x at the hip, hy and kn about the rolled y axis at the upper- and lower-leg origins.
fn link_jacobians(geometry: &SpotGeometry, leg: Leg, q: [f64; 3]) -> [LinkFrame; 3] {
    let poses = link_poses(geometry, leg, q);
    let axes = [
        Vector3::x(),
        poses[1].0 * Vector3::y(),
        poses[1].0 * Vector3::y(),
    ];
    let anchors = [poses[0].1, poses[1].1, poses[2].1];
    let mut joint = 0;
    poses.map(|(rotation, origin)| {
        let frame = LinkFrame {
            rotation,
            origin,
            axes,
            anchors,
            joint,
        };
        joint += 1;
        frame
    })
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
    fn a_point_mass_on_the_foot_has_the_jacobians_mass_matrix() {
        // All leg mass at the foot centre: M = m Jᵀ J (+ armature), so the foot's apparent mass
        // (J M⁻¹ Jᵀ)⁻¹ is m in every direction.
        let mut props = MassProperties {
            torso: point(10.0, [0.0; 3]),
            legs: [[point(1e-9, [0.0; 3]); 3]; 4],
        };
        props.legs[1][2] = point(2.0, [0.0, 0.0, -0.3365]);
        let g = SpotGeometry::default();
        let q = [-0.2, 0.7, -1.4];
        let m = props.leg_mass_matrix(&g, Leg::FR, q, 0.02);
        let jac = crate::kinematics::foot_jacobian(&g, Leg::FR, q);
        let expected = 2.0 * jac.transpose() * jac + Matrix3::from_diagonal_element(0.02);
        // Up to the 1e-6 kg·m² link inertias of the near-massless links.
        assert!((m - expected).norm() < 1e-5, "{m} vs {expected}");
        assert!((m - m.transpose()).norm() < 1e-12);
    }

    #[test]
    fn the_mass_matrix_gives_the_links_kinetic_energy() {
        // ½ q̇ᵀ M q̇ against the links' energy from finite-differenced poses.
        let props = MassProperties {
            torso: point(10.0, [0.0; 3]),
            legs: [[
                LinkInertial {
                    mass: 1.7,
                    com: [-0.005, 0.013, 0.0],
                    inertia: [[2e-3, 0.0, 0.0], [0.0, 1.8e-3, 0.0], [0.0, 0.0, 2.3e-3]],
                },
                LinkInertial {
                    mass: 2.3,
                    com: [0.005, -0.002, -0.12],
                    inertia: [[0.028, 0.0, 0.0], [0.0, 0.027, 0.0], [0.0, 0.0, 0.003]],
                },
                LinkInertial {
                    mass: 0.35,
                    com: [0.002, 0.0, -0.18],
                    inertia: [[4e-3, 0.0, 0.0], [0.0, 4e-3, 0.0], [0.0, 0.0, 1.5e-4]],
                },
            ]; 4],
        };
        let g = SpotGeometry::default();
        let (q, qd) = ([0.15, 0.6, -1.3], Vector3::new(1.1, -2.0, 3.0));
        let m = props.leg_mass_matrix(&g, Leg::HL, q, 0.0);
        let h = 1e-6;
        let shifted = |s: f64| link_poses(&g, Leg::HL, [0, 1, 2].map(|k| q[k] + s * qd[k]));
        let (before, after) = (shifted(-h), shifted(h));
        let mut energy = 0.0;
        for (link, ((r0, p0), (r1, p1))) in props.legs[2].iter().zip(before.iter().zip(&after)) {
            let c = Vector3::from(link.com);
            let v = ((p1 + r1 * c) - (p0 + r0 * c)) / (2.0 * h);
            // ω× ≈ Ṙ Rᵀ, in the body frame.
            let r = (r0 + r1) / 2.0;
            let w_hat = (r1 - r0) / (2.0 * h) * r.transpose();
            let w = Vector3::new(w_hat[(2, 1)], w_hat[(0, 2)], w_hat[(1, 0)]);
            let inertia = r * link.inertia_matrix() * r.transpose();
            energy += 0.5 * link.mass * v.norm_squared() + 0.5 * w.dot(&(inertia * w));
        }
        let from_matrix = 0.5 * qd.dot(&(m * qd));
        assert!(
            (from_matrix - energy).abs() < 1e-6 * energy,
            "{from_matrix} vs {energy}"
        );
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
