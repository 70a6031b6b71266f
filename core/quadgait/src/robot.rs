//! Facts about the Spot-class robot: leg order, geometry, joint ranges and torque limits.
//!
//! Numbers come from `shared/docs/spot_facts.md` (§1.2 geometry, §2 ranges, §3 torque limits),
//! which cites Boston Dynamics' public URDF (via MuJoCo Menagerie) and the Spot SDK.

use std::fmt;

/// A leg, in the project's order FL, FR, HL, HR (front/hind, left/right).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Leg {
    /// Front left.
    FL = 0,
    /// Front right.
    FR = 1,
    /// Hind left.
    HL = 2,
    /// Hind right.
    HR = 3,
}

impl Leg {
    /// All legs in array order.
    pub const ALL: [Leg; 4] = [Leg::FL, Leg::FR, Leg::HL, Leg::HR];

    /// The leg's index in arrays (0..4).
    #[must_use]
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The leg at array index `i`, if `i < 4`.
    #[must_use]
    pub const fn from_index(i: usize) -> Option<Leg> {
        match i {
            0 => Some(Leg::FL),
            1 => Some(Leg::FR),
            2 => Some(Leg::HL),
            3 => Some(Leg::HR),
            _ => None,
        }
    }

    /// The leg's name as used in the MJCF and in Python (`"FL"`, …).
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            Leg::FL => "FL",
            Leg::FR => "FR",
            Leg::HL => "HL",
            Leg::HR => "HR",
        }
    }

    /// +1 for front legs, −1 for hind legs.
    #[must_use]
    pub const fn fore_aft_sign(self) -> f64 {
        match self {
            Leg::FL | Leg::FR => 1.0,
            Leg::HL | Leg::HR => -1.0,
        }
    }

    /// +1 for left legs, −1 for right legs.
    #[must_use]
    pub const fn side_sign(self) -> f64 {
        match self {
            Leg::FL | Leg::HL => 1.0,
            Leg::FR | Leg::HR => -1.0,
        }
    }
}

impl fmt::Display for Leg {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Joint names within a leg, in array order.
pub const JOINT_NAMES: [&str; 3] = ["hx", "hy", "kn"];

/// Leg geometry of a Spot-class robot (all legs share it, mirrored in y).
///
/// The chain per leg (spot_facts §1.2): hip roll joint `hx` about body x at
/// `(±hip_x, ±hip_y, 0)`; hip pitch joint `hy` about the rolled y axis, offset laterally by
/// `±hip_to_pitch_y`; knee `kn` about y at `upper_leg` from the pitch axis; foot centre at
/// `lower_leg` from the knee. Right legs' joint axes are not mirrored: the same angle is the same
/// rotation on both sides.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpotGeometry {
    /// Fore-aft distance of the hip roll axes from the body origin \[m\].
    pub hip_x: f64,
    /// Lateral distance of the hip roll joints from the body's mid-plane \[m\].
    pub hip_y: f64,
    /// Lateral offset from the hip roll joint to the hip pitch joint \[m\].
    pub hip_to_pitch_y: f64,
    /// Hip pitch axis to knee axis, in the upper-leg frame (x, z) \[m\].
    pub upper_leg: [f64; 2],
    /// Knee axis to foot centre, in the lower-leg frame (x, z) \[m\].
    pub lower_leg: [f64; 2],
    /// Foot sphere radius \[m\].
    pub foot_radius: f64,
}

impl Default for SpotGeometry {
    /// Spot's numbers (spot_facts §1.2).
    fn default() -> Self {
        Self {
            hip_x: 0.29785,
            hip_y: 0.055,
            hip_to_pitch_y: 0.1108,
            upper_leg: [0.025, -0.32],
            lower_leg: [0.0, -0.3365],
            foot_radius: 0.036,
        }
    }
}

impl SpotGeometry {
    /// Position of the leg's hip roll joint in the body frame \[m\].
    #[must_use]
    pub fn hip_position(&self, leg: Leg) -> [f64; 3] {
        [
            leg.fore_aft_sign() * self.hip_x,
            leg.side_sign() * self.hip_y,
            0.0,
        ]
    }

    /// Signed lateral offset from the hip roll joint to the hip pitch joint \[m\].
    #[must_use]
    pub fn pitch_offset_y(&self, leg: Leg) -> f64 {
        leg.side_sign() * self.hip_to_pitch_y
    }

    /// Length of the upper leg (pitch axis to knee axis) \[m\].
    #[must_use]
    pub fn upper_leg_length(&self) -> f64 {
        self.upper_leg[0].hypot(self.upper_leg[1])
    }

    /// Length of the lower leg (knee axis to foot centre) \[m\].
    #[must_use]
    pub fn lower_leg_length(&self) -> f64 {
        self.lower_leg[0].hypot(self.lower_leg[1])
    }

    /// The reachable range of hip-pitch-axis-to-foot-centre distances `(min, max)` \[m\], from the
    /// link lengths alone (joint ranges narrow it further).
    #[must_use]
    pub fn reach(&self) -> (f64, f64) {
        let (a, b) = (self.upper_leg_length(), self.lower_leg_length());
        ((a - b).abs(), a + b)
    }
}

/// Joint position range `(min, max)` \[rad\] of joint `joint` (0 = hx, 1 = hy, 2 = kn) of `leg`
/// (spot_facts §2, the URDF's ranges).
#[must_use]
pub const fn joint_range(leg: Leg, joint: usize) -> (f64, f64) {
    match (joint, leg) {
        // ±45°: the URDF writes 0.785398.
        (0, _) => (-std::f64::consts::FRAC_PI_4, std::f64::consts::FRAC_PI_4),
        (1, Leg::FR) => (-0.898845, 2.24363),
        (1, _) => (-0.898845, 2.29511),
        (_, Leg::FL) => (-2.7929, -0.254402),
        (_, Leg::FR) => (-2.7929, -0.255648),
        (_, Leg::HL) => (-2.7929, -0.247067),
        (_, Leg::HR) => (-2.7929, -0.248282),
    }
}

/// Hip (hx, hy) torque limit of the Spot SDK [N·m].
pub const HIP_TORQUE_LIMIT: f64 = 44.9;

/// The knee's largest torque limit over its range [N·m], used as the MJCF actuator bound.
pub const KNEE_TORQUE_LIMIT_MAX: f64 = 113.2;

/// Knee torque limit vs. knee angle, from the Spot SDK's knee table (spot_facts §3):
/// `(knee angle [rad], limit [N·m])`, ascending in angle.
const KNEE_TORQUE_TABLE: [(f64, f64); 13] = [
    (-2.793, 37.2),
    (-2.538, 59.1),
    (-2.284, 78.8),
    (-2.029, 95.1),
    (-1.800, 106.0),
    (-1.571, 112.2),
    (-1.444, 113.2),
    (-1.316, 112.4),
    (-1.062, 104.9),
    (-0.807, 89.2),
    (-0.553, 66.1),
    (-0.298, 36.9),
    (-0.247, 30.6),
];

/// The knee's torque limit at knee angle `q_knee` \[rad\] in N·m: linear interpolation in the SDK
/// table, held constant beyond its ends. The limit varies because the knee's ball-screw and
/// push-rod transmission ratio changes with angle.
#[must_use]
pub fn knee_torque_limit(q_knee: f64) -> f64 {
    let table = &KNEE_TORQUE_TABLE;
    if q_knee.is_nan() {
        // The smallest limit: the safe answer when the angle is unknown.
        return table.iter().map(|&(_, t)| t).fold(f64::INFINITY, f64::min);
    }
    let (first, last) = (table[0], table[table.len() - 1]);
    if q_knee <= first.0 {
        return first.1;
    }
    if q_knee >= last.0 {
        return last.1;
    }
    let upper = table.partition_point(|&(q, _)| q < q_knee);
    let (q0, t0) = table[upper - 1];
    let (q1, t1) = table[upper];
    t0 + (t1 - t0) * (q_knee - q0) / (q1 - q0)
}

/// Torque limits [N·m] of one leg's three joints at knee angle `q_knee` \[rad\].
#[must_use]
pub fn leg_torque_limits(q_knee: f64) -> [f64; 3] {
    [
        HIP_TORQUE_LIMIT,
        HIP_TORQUE_LIMIT,
        knee_torque_limit(q_knee),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn knee_limit_matches_table_points_and_interpolates() {
        assert_eq!(knee_torque_limit(-1.444), 113.2);
        assert_eq!(knee_torque_limit(-2.793), 37.2);
        assert_eq!(knee_torque_limit(-3.0), 37.2);
        assert_eq!(knee_torque_limit(0.0), 30.6);
        let mid = knee_torque_limit(-1.9145);
        assert!((mid - 0.5 * (95.1 + 106.0)).abs() < 1e-9, "{mid}");
        assert_eq!(knee_torque_limit(f64::NAN), 30.6);
    }

    #[test]
    fn knee_limit_never_exceeds_actuator_bound() {
        for i in 0..=1000 {
            let q = -2.8 + 2.6 * f64::from(i) / 1000.0;
            let t = knee_torque_limit(q);
            assert!((30.6..=KNEE_TORQUE_LIMIT_MAX).contains(&t), "{q} {t}");
        }
    }

    #[test]
    fn leg_order_round_trips() {
        for (i, leg) in Leg::ALL.iter().enumerate() {
            assert_eq!(leg.index(), i);
            assert_eq!(Leg::from_index(i), Some(*leg));
        }
        assert_eq!(Leg::from_index(4), None);
    }

    #[test]
    fn reach_is_link_sum_and_difference() {
        let g = SpotGeometry::default();
        let (lo, hi) = g.reach();
        assert!((hi - (0.320_975 + 0.3365)).abs() < 1e-5);
        assert!((lo - (0.3365 - 0.320_975)).abs() < 1e-5);
    }
}
