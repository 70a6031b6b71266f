//! What one joint configuration gives, computed once: every link's pose, centre of mass,
//! inertia and centre-of-mass Jacobians, every foot's position and Jacobian, and the composite
//! rigid body.
//!
//! This is the model/data split of Pinocchio (`Model`/`Data`) and MuJoCo (`mjModel`/`mjData`):
//! the geometry ([`SpotGeometry`]) and the link inertials ([`MassProperties`]) are the model,
//! constant over a run; [`RobotData`] is what a control step computes from them at the joint
//! angles it works with. The controller's consumers (the gait decider's CoM, the MPC's mass and
//! planning inertia, the stance and swing torques' Jacobians, gravity torques and leg mass
//! matrices, the friction estimate's foot velocities, the torque projection) read one value
//! instead of each turning the angles into link poses again. The quantities are the same floats
//! the per-call functions ([`MassProperties::composite`], [`kinematics::foot_jacobian`]…)
//! return: those are built on the same per-link computation.

use nalgebra::{Matrix3, Vector3};

use crate::inertia::{CompositeBody, LegLinks, MassProperties};
use crate::kinematics;
use crate::robot::{Leg, SpotGeometry};

/// The robot's kinematics and mass distribution at one joint configuration, body frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotData {
    /// The joint angles it was computed at \[rad\] (legs FL, FR, HL, HR × hx, hy, kn).
    pub q: [f64; 12],
    /// Per leg: its links' poses, centres of mass, inertias and Jacobians.
    pub legs: [LegLinks; 4],
    /// Per leg: the foot-sphere centre [m, body].
    pub feet_body: [Vector3<f64>; 4],
    /// Per leg: the foot Jacobian `∂p_foot_body / ∂q_leg` (see [`kinematics::foot_jacobian`]).
    pub foot_jacobians: [Matrix3<f64>; 4],
    /// The whole robot as one rigid body (see [`MassProperties::composite`]).
    pub body: CompositeBody,
}

impl RobotData {
    /// The data of the robot `geometry`, `mass` at joint angles `q`.
    ///
    /// ```
    /// use quadgait::inertia::{LinkInertial, MassProperties};
    /// use quadgait::robot_data::RobotData;
    /// use quadgait::SpotGeometry;
    /// let link = LinkInertial {
    ///     mass: 1.0,
    ///     com: [0.0, 0.0, -0.1],
    ///     inertia: [[1e-3, 0.0, 0.0], [0.0, 1e-3, 0.0], [0.0, 0.0, 1e-3]],
    /// };
    /// let mass = MassProperties { torso: link, legs: [[link; 3]; 4] };
    /// let geometry = SpotGeometry::default();
    /// let q = [0.0, 1.04, -1.8, 0.0, 1.04, -1.8, 0.0, 1.04, -1.8, 0.0, 1.04, -1.8];
    /// let data = RobotData::new(&geometry, &mass, &q);
    /// assert_eq!(data.body, mass.composite(&geometry, &q));
    /// ```
    #[must_use]
    pub fn new(geometry: &SpotGeometry, mass: &MassProperties, q: &[f64; 12]) -> Self {
        let legs = mass.all_leg_links(geometry, q);
        let body = mass.composite_of(&legs);
        let feet = Leg::ALL.map(|leg| {
            kinematics::foot_position_and_jacobian(geometry, leg, Self::angles_of(q, leg))
        });
        Self {
            q: *q,
            legs,
            feet_body: feet.map(|(p, _)| p),
            foot_jacobians: feet.map(|(_, j)| j),
            body,
        }
    }

    /// `leg`'s joint angles (hx, hy, kn) \[rad\].
    #[must_use]
    pub fn leg_angles(&self, leg: Leg) -> [f64; 3] {
        Self::angles_of(&self.q, leg)
    }

    fn angles_of(q: &[f64; 12], leg: Leg) -> [f64; 3] {
        let i = 3 * leg.index();
        [q[i], q[i + 1], q[i + 2]]
    }

    /// The MPC's planning inertia about the CoM [kg·m², body axes], the legs in `stance` left
    /// out (see [`MassProperties::planning_inertia`]); `mass` must be the model this data was
    /// computed with.
    #[must_use]
    pub fn planning_inertia(&self, mass: &MassProperties, stance: &[bool; 4]) -> Matrix3<f64> {
        mass.planning_inertia_of(&self.legs, stance, &self.body)
    }

    /// The joint torques [N·m] holding `leg`'s links against gravity `g_body` [m/s², body]
    /// (see [`MassProperties::leg_gravity_torques`]).
    #[must_use]
    pub fn leg_gravity_torques(&self, leg: Leg, g_body: Vector3<f64>) -> Vector3<f64> {
        self.legs[leg.index()].gravity_torques(g_body)
    }

    /// `leg`'s joint-space mass matrix [kg·m²] with `armature` on each joint (see
    /// [`MassProperties::leg_mass_matrix`]).
    #[must_use]
    pub fn leg_mass_matrix(&self, leg: Leg, armature: f64) -> Matrix3<f64> {
        self.legs[leg.index()].mass_matrix(armature)
    }
}
