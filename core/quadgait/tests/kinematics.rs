//! Property tests of the leg kinematics: IK inverts FK over the joint ranges, the analytic
//! Jacobian equals finite differences of FK, and unreachable targets are typed errors.

use nalgebra::Vector3;
use quadgait::kinematics::{foot_jacobian, foot_position, inverse_kinematics};
use quadgait::robot::joint_range;
use quadgait::{Error, Leg, SpotGeometry};

/// SplitMix64: a tiny deterministic generator, so the tests need no RNG crate.
struct SplitMix(u64);

impl SplitMix {
    fn next_unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    fn joint_angles(&mut self, leg: Leg) -> [f64; 3] {
        let mut q = [0.0; 3];
        for (j, qj) in q.iter_mut().enumerate() {
            let (lo, hi) = joint_range(leg, j);
            *qj = lo + (hi - lo) * self.next_unit();
        }
        q
    }
}

/// Whether the foot lies below the hip in the rolled hip frame (the IK's branch).
fn foot_below_hip(g: &SpotGeometry, leg: Leg, q: [f64; 3]) -> bool {
    let p = foot_position(g, leg, q) - Vector3::from(g.hip_position(leg));
    // Un-roll by q_hx and look at the sagittal z.
    let (s, c) = q[0].sin_cos();
    -s * p.y + c * p.z < 0.0
}

#[test]
fn ik_inverts_fk_over_the_joint_ranges() {
    let g = SpotGeometry::default();
    let mut rng = SplitMix(7);
    let mut checked = 0;
    for _ in 0..20_000 {
        for leg in Leg::ALL {
            let q = rng.joint_angles(leg);
            if !foot_below_hip(&g, leg, q) {
                continue;
            }
            let p = foot_position(&g, leg, q);
            let q_back = inverse_kinematics(&g, leg, p).expect("reachable by construction");
            for j in 0..3 {
                assert!(
                    (q_back[j] - q[j]).abs() < 1e-9,
                    "leg {leg} q {q:?} -> {q_back:?}"
                );
            }
            checked += 1;
        }
    }
    assert!(checked > 40_000, "only {checked} configurations checked");
}

#[test]
fn jacobian_equals_finite_differences() {
    let g = SpotGeometry::default();
    let mut rng = SplitMix(11);
    let h = 1e-6;
    for _ in 0..2_000 {
        for leg in Leg::ALL {
            let q = rng.joint_angles(leg);
            let jac = foot_jacobian(&g, leg, q);
            for j in 0..3 {
                let (mut qp, mut qm) = (q, q);
                qp[j] += h;
                qm[j] -= h;
                let fd = (foot_position(&g, leg, qp) - foot_position(&g, leg, qm)) / (2.0 * h);
                let err = (jac.column(j) - fd).norm();
                assert!(err < 1e-8, "leg {leg} joint {j} q {q:?}: error {err}");
            }
        }
    }
}

#[test]
fn unreachable_targets_are_typed_errors() {
    let g = SpotGeometry::default();
    let (_, reach_max) = g.reach();
    for leg in Leg::ALL {
        let hip = Vector3::from(g.hip_position(leg));
        let side = Vector3::new(0.0, g.pitch_offset_y(leg), 0.0);
        // Straight down, beyond full extension.
        let far = hip + side + Vector3::new(0.0, 0.0, -(reach_max + 0.01));
        match inverse_kinematics(&g, leg, far) {
            Err(Error::Unreachable {
                leg: l,
                target,
                distance,
                reach_max: r,
                ..
            }) => {
                assert_eq!(l, leg);
                assert_eq!(target, [far.x, far.y, far.z]);
                assert!(distance > r);
            }
            other => panic!("expected Unreachable, got {other:?}"),
        }
        // On the hip roll axis: inside the lateral-offset cylinder.
        let inside = hip + Vector3::new(0.1, 0.0, 0.0);
        assert!(matches!(
            inverse_kinematics(&g, leg, inside),
            Err(Error::Unreachable { .. })
        ));
        // Non-finite input.
        let nan = Vector3::new(f64::NAN, 0.0, -0.4);
        assert!(matches!(
            inverse_kinematics(&g, leg, nan),
            Err(Error::NonFinite { index: 0, .. })
        ));
    }
}

#[test]
fn full_extension_is_reachable_at_the_boundary() {
    let g = SpotGeometry::default();
    let (_, reach_max) = g.reach();
    let leg = Leg::HR;
    let hip = Vector3::from(g.hip_position(leg));
    let p = hip + Vector3::new(0.0, g.pitch_offset_y(leg), -reach_max * (1.0 - 1e-12));
    let q = inverse_kinematics(&g, leg, p).expect("on the boundary");
    assert!((foot_position(&g, leg, q) - p).norm() < 1e-6);
}
