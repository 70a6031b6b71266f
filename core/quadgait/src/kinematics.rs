//! Leg kinematics: forward kinematics, closed-form inverse kinematics and the foot Jacobian.
//!
//! The chain is the paper's (Saraf et al. 2021, §II): hip roll about x, hip pitch and knee about
//! y, with Spot's offsets (the lateral hip offset and the upper leg's forward kink of
//! spot_facts §1.2, which the paper's DH table leaves out). The paper's FK table and IK
//! equations have typos (`a_1`/`a_l`, `C_I`/`C_1`, an `atan(Y/X)` hip roll); everything here is
//! derived afresh and checked against MuJoCo in the Python tests.
//!
//! All positions are foot-sphere centres in the body frame \[m\]; joint angles \[rad\] are ordered
//! (hx, hy, kn).
//!
//! Derivation. Write `Rx`, `Ry` for rotations about x and y, `h` for the hip roll joint's
//! position, `d` for the signed lateral hip-to-pitch offset, `u` and `l` for the upper- and
//! lower-leg vectors (in the x–z plane of their frames). Then
//!
//! ```text
//! p = h + Rx(q_hx) · ( (0, d, 0) + Ry(q_hy) · (u + Ry(q_kn) · l) )
//! ```
//!
//! Let `v = Ry(q_hy)(u + Ry(q_kn) l)` (in the hip's x–z plane) and `r = p − h`. Then
//! `r_x = v_x`, and `(r_y, r_z)` is `(d, v_z)` rotated by `q_hx`, so
//! `v_z = −sqrt(r_y² + r_z² − d²)` (foot below the hip) and
//! `q_hx = atan2(r_z, r_y) − atan2(v_z, d)`. The knee follows from the law of cosines on
//! `|v|² = |u|² + |l|² + 2 u · Ry(q_kn) l`, taking the knee-backward branch,
//! and the hip pitch from the angle between `v` and `u + Ry(q_kn) l`.

use nalgebra::{Matrix3, Vector3};
use std::f64::consts::PI;

use crate::error::{Error, Result};
use crate::robot::{Leg, SpotGeometry};

/// Joint angles of one leg (hx, hy, kn) \[rad\].
pub type LegAngles = [f64; 3];

/// Rotates `(x, z)` about the y axis by `angle`: `Ry(angle) · (x, 0, z)`.
fn rotate_y(angle: f64, [x, z]: [f64; 2]) -> [f64; 2] {
    let (s, c) = angle.sin_cos();
    [c * x + s * z, -s * x + c * z]
}

/// Positions of a leg's hip roll joint, hip pitch joint, knee and foot in the body frame [m],
/// and the hip pitch axis direction (the rolled y axis).
struct LegChain {
    hip_pitch: Vector3<f64>,
    knee: Vector3<f64>,
    foot: Vector3<f64>,
    pitch_axis: Vector3<f64>,
}

fn leg_chain(geometry: &SpotGeometry, leg: Leg, [q_hx, q_hy, q_kn]: LegAngles) -> LegChain {
    let hip = Vector3::from(geometry.hip_position(leg));
    let d = geometry.pitch_offset_y(leg);
    let (s, c) = q_hx.sin_cos();
    // Rx(q_hx) applied to a hip-frame vector (x, y, z).
    let roll = |x: f64, y: f64, z: f64| Vector3::new(x, c * y - s * z, s * y + c * z);
    let knee_xz = rotate_y(q_hy, geometry.upper_leg);
    let lower_xz = rotate_y(q_hy + q_kn, geometry.lower_leg);
    let hip_pitch = hip + roll(0.0, d, 0.0);
    let knee = hip_pitch + roll(knee_xz[0], 0.0, knee_xz[1]);
    let foot = knee + roll(lower_xz[0], 0.0, lower_xz[1]);
    LegChain {
        hip_pitch,
        knee,
        foot,
        pitch_axis: roll(0.0, 1.0, 0.0),
    }
}

/// Poses of a leg's three links in the body frame: `(R_body_link, p_link_body)` for the hip
/// (after the roll joint), the upper leg (after the pitch joint) and the lower leg (after the
/// knee), matching the MJCF bodies `{LEG}_hip`, `{LEG}_uleg`, `{LEG}_lleg`.
#[must_use]
pub fn link_poses(
    geometry: &SpotGeometry,
    leg: Leg,
    [q_hx, q_hy, q_kn]: LegAngles,
) -> [(Matrix3<f64>, Vector3<f64>); 3] {
    let rot_x = |a: f64| {
        let (s, c) = a.sin_cos();
        Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
    };
    let rot_y = |a: f64| {
        let (s, c) = a.sin_cos();
        Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
    };
    let r_hip = rot_x(q_hx);
    let p_hip = Vector3::from(geometry.hip_position(leg));
    let r_uleg = r_hip * rot_y(q_hy);
    let p_uleg = p_hip + r_hip * Vector3::new(0.0, geometry.pitch_offset_y(leg), 0.0);
    let r_lleg = r_uleg * rot_y(q_kn);
    let [u_x, u_z] = geometry.upper_leg;
    let p_lleg = p_uleg + r_uleg * Vector3::new(u_x, 0.0, u_z);
    [(r_hip, p_hip), (r_uleg, p_uleg), (r_lleg, p_lleg)]
}

/// Foot-centre position of `leg` in the body frame \[m\] for joint angles `q` \[rad\].
#[must_use]
pub fn foot_position(geometry: &SpotGeometry, leg: Leg, q: LegAngles) -> Vector3<f64> {
    leg_chain(geometry, leg, q).foot
}

/// Knee-axis position of `leg` in the body frame \[m\] for joint angles `q` \[rad\].
#[must_use]
pub fn knee_position(geometry: &SpotGeometry, leg: Leg, q: LegAngles) -> Vector3<f64> {
    leg_chain(geometry, leg, q).knee
}

/// The foot Jacobian `∂p_foot_body / ∂q` (3 × 3; column j is joint j = hx, hy, kn) of `leg` at
/// `q`. Each column is the joint axis crossed with the joint-to-foot vector.
#[must_use]
pub fn foot_jacobian(geometry: &SpotGeometry, leg: Leg, q: LegAngles) -> Matrix3<f64> {
    chain_jacobian(geometry, leg, &leg_chain(geometry, leg, q))
}

/// [`foot_position`] and [`foot_jacobian`] of `leg` at `q` from one pass down the chain.
#[must_use]
pub fn foot_position_and_jacobian(
    geometry: &SpotGeometry,
    leg: Leg,
    q: LegAngles,
) -> (Vector3<f64>, Matrix3<f64>) {
    let chain = leg_chain(geometry, leg, q);
    (chain.foot, chain_jacobian(geometry, leg, &chain))
}

fn chain_jacobian(geometry: &SpotGeometry, leg: Leg, chain: &LegChain) -> Matrix3<f64> {
    let hip = Vector3::from(geometry.hip_position(leg));
    let col_hx = Vector3::x().cross(&(chain.foot - hip));
    let col_hy = chain.pitch_axis.cross(&(chain.foot - chain.hip_pitch));
    let col_kn = chain.pitch_axis.cross(&(chain.foot - chain.knee));
    Matrix3::from_columns(&[col_hx, col_hy, col_kn])
}

/// Wraps an angle to (−π, π].
fn wrap_angle(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI {
        w + 2.0 * PI
    } else {
        w
    }
}

/// Closed-form inverse kinematics of `leg`: joint angles (hx, hy, kn) \[rad\] that put the foot
/// centre at `p_foot_body` \[m\].
///
/// Takes the branch with the foot below the hip (hip-frame `z < 0`) and the knee pointing
/// backward (`q_kn < 0`), Spot's only configuration. For any `q` in the joint ranges with the
/// foot below the hip, `inverse_kinematics(foot_position(q)) == q` to rounding. Joint ranges are
/// not enforced here: check them with [`crate::robot::joint_range`].
///
/// # Errors
/// [`Error::NonFinite`] for a NaN/inf target; [`Error::Unreachable`] when the target lies inside
/// the hip-offset cylinder (closer than the lateral offset to the hip roll axis) or its distance
/// from the hip pitch axis lies outside the leg's reach.
pub fn inverse_kinematics(
    geometry: &SpotGeometry,
    leg: Leg,
    p_foot_body: Vector3<f64>,
) -> Result<LegAngles> {
    crate::error::check_finite("p_foot_body", p_foot_body.as_slice())?;
    let r = p_foot_body - Vector3::from(geometry.hip_position(leg));
    let d = geometry.pitch_offset_y(leg);
    let (reach_min, reach_max) = geometry.reach();
    let unreachable = |distance: f64, reason: &'static str| Error::Unreachable {
        leg,
        target: [p_foot_body.x, p_foot_body.y, p_foot_body.z],
        distance,
        reach_min,
        reach_max,
        reason,
    };

    let lateral_sq = r.y * r.y + r.z * r.z - d * d;
    if lateral_sq < 0.0 {
        return Err(unreachable(
            0.0,
            "target inside the hip-offset cylinder around the hip roll axis",
        ));
    }
    let v_z = -lateral_sq.sqrt();
    let v_x = r.x;
    let distance = v_x.hypot(v_z);
    if !(reach_min..=reach_max).contains(&distance) {
        return Err(unreachable(distance, "distance outside the leg's reach"));
    }
    let q_hx = wrap_angle(r.z.atan2(r.y) - v_z.atan2(d));

    // Law of cosines. With α, β the directions of u and l measured as atan2(x, z), Ry(q) turns a
    // direction by +q, so u·Ry(q_kn)l = |u||l| cos(q_kn + β − α) and
    // |v|² = |u|² + |l|² + 2|u||l| cos(q_kn + β − α).
    let [u_x, u_z] = geometry.upper_leg;
    let [l_x, l_z] = geometry.lower_leg;
    let (len_u, len_l) = (geometry.upper_leg_length(), geometry.lower_leg_length());
    let alpha = u_x.atan2(u_z);
    let beta = l_x.atan2(l_z);
    let cos_arg = ((distance * distance - len_u * len_u - len_l * len_l) / (2.0 * len_u * len_l))
        .clamp(-1.0, 1.0);
    // Knee backward (q_kn + β − α < 0) is the negative acos branch.
    let q_kn = wrap_angle(alpha - beta - cos_arg.acos());

    let shank = rotate_y(q_kn, geometry.lower_leg);
    let w = [u_x + shank[0], u_z + shank[1]];
    // Ry(q_hy) rotates w onto v; in (x, z) coordinates that is a rotation by −q_hy.
    let q_hy = wrap_angle(w[1].atan2(w[0]) - v_z.atan2(v_x));
    Ok([q_hx, q_hy, q_kn])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn home_pose_matches_spot_facts() {
        // spot_facts §5: the foot centre sits (−0.0315, 0, −0.4275) from the hy axis at home.
        let g = SpotGeometry::default();
        let p = foot_position(&g, Leg::FL, [0.0, 1.04, -1.8]);
        assert!((p.x - (0.29785 - 0.0315)).abs() < 5e-4, "{p}");
        assert!((p.y - 0.1658).abs() < 1e-9, "{p}");
        assert!((p.z + 0.4275).abs() < 5e-4, "{p}");
    }

    #[test]
    fn wrap_angle_range() {
        for a in [-7.0, -PI, -1.0, 0.0, 1.0, PI, 7.0] {
            let w = wrap_angle(a);
            assert!(w > -PI && w <= PI, "{a} -> {w}");
            assert!(((a - w) / (2.0 * PI) - ((a - w) / (2.0 * PI)).round()).abs() < 1e-12);
        }
    }
}
