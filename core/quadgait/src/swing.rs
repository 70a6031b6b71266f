//! Swing-foot trajectories: from lift-off to touchdown in the world frame.
//!
//! Each axis is a chain of quintic polynomials with position, velocity and acceleration fixed at
//! both ends of every piece, i.e. minimum-jerk segments (Flash & Hogan, "The coordination of arm
//! movements", J. Neurosci. 1985). Horizontally (x, y) one piece runs from the lift-off point to
//! the touchdown point. Vertically two pieces meet at the apex, `apex_height` above the higher of
//! the two end points, at mid-swing. The foot starts and ends at rest (zero velocity and
//! acceleration): lift-off from a stance foot is at rest, and a touchdown at rest limits the
//! impact. The curve is C² everywhere, also across a retarget.
//!
//! Retargeting ([`SwingTrajectory::set_target`]) re-plans from the current time: the new pieces
//! start from the trajectory's position, velocity and acceleration at that instant, so the
//! commanded foot motion stays C². Retargets late in the swing need large accelerations (they
//! scale as displacement / remaining time²): callers should freeze the target near touchdown.
//!
//! ## Example
//!
//! ```
//! use nalgebra::Vector3;
//! use quadgait::SwingTrajectory;
//! let p0 = Vector3::new(0.3, 0.17, 0.0);
//! let p1 = Vector3::new(0.45, 0.17, 0.0);
//! let mut swing = SwingTrajectory::new(p0, p1, 0.10, 0.2)?;
//! let (p_mid, _v, _a) = swing.sample(0.1);
//! assert!((p_mid.z - 0.10).abs() < 1e-12);
//! // Move the touchdown point at t = 0.05 s: the position does not jump.
//! let (before, _, _) = swing.sample(0.05);
//! assert!(swing.set_target(0.05, Vector3::new(0.5, 0.2, 0.02))?);
//! let (after, _, _) = swing.sample(0.05);
//! assert!((after - before).norm() < 1e-12);
//! # Ok::<(), quadgait::Error>(())
//! ```

use nalgebra::Vector3;

use crate::error::{check_finite, Error, Result};

/// Shortest allowed swing duration \[s\].
pub const SWING_DURATION_MIN: f64 = 0.01;
/// Longest allowed swing duration \[s\].
pub const SWING_DURATION_MAX: f64 = 10.0;
/// Highest allowed apex height above the higher end point \[m\].
pub const SWING_APEX_MAX: f64 = 1.0;

/// Pieces shorter than this [s] are not planned: their coefficients would grow as 1/D⁵.
const MIN_PIECE: f64 = 1e-6;

/// A retarget re-plans the apex only while at least this fraction of the swing is left before
/// mid-swing: reaching a moved apex in less time would need a violent vertical acceleration,
/// and so late the foot is already close to the apex anyway.
const APEX_REPLAN_FRACTION: f64 = 0.1;

/// One quintic `p(τ) = Σ cₖ τᵏ`, `τ = t − t0 ∈ [0, duration]`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Quintic {
    t0: f64,
    duration: f64,
    c: [f64; 6],
}

/// Position, velocity and acceleration of one axis.
type AxisState = (f64, f64, f64);

impl Quintic {
    /// The quintic from `start` (p, v, a) at `t0` to `end` at `t0 + duration`.
    fn new(t0: f64, duration: f64, start: AxisState, end: AxisState) -> Self {
        let (p0, v0, a0) = start;
        let (p1, v1, a1) = end;
        let d = duration;
        let h = p1 - p0;
        let (d2, d3) = (d * d, d * d * d);
        let c = [
            p0,
            v0,
            0.5 * a0,
            (20.0 * h - (8.0 * v1 + 12.0 * v0) * d - (3.0 * a0 - a1) * d2) / (2.0 * d3),
            (-30.0 * h + (14.0 * v1 + 16.0 * v0) * d + (3.0 * a0 - 2.0 * a1) * d2) / (2.0 * d3 * d),
            (12.0 * h - 6.0 * (v1 + v0) * d + (a1 - a0) * d2) / (2.0 * d3 * d2),
        ];
        Self { t0, duration, c }
    }

    /// A constant (used before any piece exists and for the degenerate vertical case).
    fn hold(t0: f64, p: f64) -> Self {
        Self {
            t0,
            duration: 0.0,
            c: [p, 0.0, 0.0, 0.0, 0.0, 0.0],
        }
    }

    fn end_time(&self) -> f64 {
        self.t0 + self.duration
    }

    /// (p, v, a) at `t`, clamped to the piece.
    fn eval(&self, t: f64) -> AxisState {
        let s = (t - self.t0).clamp(0.0, self.duration);
        let c = &self.c;
        let p = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))));
        let v = c[1] + s * (2.0 * c[2] + s * (3.0 * c[3] + s * (4.0 * c[4] + s * 5.0 * c[5])));
        let a = 2.0 * c[2] + s * (6.0 * c[3] + s * (12.0 * c[4] + s * 20.0 * c[5]));
        (p, v, a)
    }
}

/// A swing-foot path from lift-off point `p0` to touchdown point `p1` (world frame \[m\]) over
/// `duration` \[s\], clearing `apex_height` \[m\] above the higher end point at mid-swing.
///
/// Time `t` is measured from lift-off \[s\]. See the module docs for the curve.
#[derive(Debug, Clone, PartialEq)]
pub struct SwingTrajectory {
    p0: Vector3<f64>,
    p1: Vector3<f64>,
    apex_height: f64,
    duration: f64,
    /// Time of the last (re)plan [s]; the pieces cover [t_start, duration].
    t_start: f64,
    /// x and y pieces over [t_start, duration].
    xy: [Quintic; 2],
    /// z: up to the apex, then down; the second starts where the first ends.
    z: [Quintic; 2],
}

impl SwingTrajectory {
    /// A swing from `p0` to `p1` (world frame \[m\]) with apex `apex_height` \[m\] above the higher
    /// of the two, lasting `duration` \[s\]; the foot starts and ends at rest.
    ///
    /// # Errors
    /// [`Error::NonFinite`] naming `p0` or `p1`; [`Error::InvalidConfig`] naming `apex_height`
    /// (allowed [0, 1] m) or `duration` (allowed [0.01, 10] s).
    pub fn new(
        p0: Vector3<f64>,
        p1: Vector3<f64>,
        apex_height: f64,
        duration: f64,
    ) -> Result<Self> {
        check_finite("p0", p0.as_slice())?;
        check_finite("p1", p1.as_slice())?;
        if !(0.0..=SWING_APEX_MAX).contains(&apex_height) {
            return Err(Error::InvalidConfig {
                field: "apex_height",
                reason: format!("must be in [0, {SWING_APEX_MAX}] m, got {apex_height}"),
            });
        }
        if !(SWING_DURATION_MIN..=SWING_DURATION_MAX).contains(&duration) {
            return Err(Error::InvalidConfig {
                field: "duration",
                reason: format!(
                    "must be in [{SWING_DURATION_MIN}, {SWING_DURATION_MAX}] s, got {duration}"
                ),
            });
        }
        let mut swing = Self {
            p0,
            p1,
            apex_height,
            duration,
            t_start: 0.0,
            xy: [Quintic::hold(0.0, p0.x), Quintic::hold(0.0, p0.y)],
            z: [Quintic::hold(0.0, p0.z), Quintic::hold(0.0, p0.z)],
        };
        swing.plan_from(0.0, [(p0.x, 0.0, 0.0), (p0.y, 0.0, 0.0), (p0.z, 0.0, 0.0)]);
        Ok(swing)
    }

    /// Lift-off point, world frame \[m\].
    #[must_use]
    pub fn start(&self) -> Vector3<f64> {
        self.p0
    }

    /// Touchdown point, world frame \[m\].
    #[must_use]
    pub fn target(&self) -> Vector3<f64> {
        self.p1
    }

    /// Swing duration \[s\].
    #[must_use]
    pub fn duration(&self) -> f64 {
        self.duration
    }

    /// Apex height above the higher end point \[m\].
    #[must_use]
    pub fn apex_height(&self) -> f64 {
        self.apex_height
    }

    /// Sets the apex height above the higher end point \[m\] for the next (re)plan
    /// ([`Self::set_target`]).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming `apex_height` outside [0, 1] m.
    pub fn set_apex_height(&mut self, apex_height: f64) -> Result<()> {
        if !(0.0..=SWING_APEX_MAX).contains(&apex_height) {
            return Err(Error::InvalidConfig {
                field: "apex_height",
                reason: format!("must be in [0, {SWING_APEX_MAX}] m, got {apex_height}"),
            });
        }
        self.apex_height = apex_height;
        Ok(())
    }

    /// Height of the apex, world frame \[m\]: `apex_height` above the higher end point.
    #[must_use]
    pub fn apex_z(&self) -> f64 {
        self.p0.z.max(self.p1.z) + self.apex_height
    }

    /// Position \[m\], velocity [m/s] and acceleration [m/s²] (world frame) at `t` \[s\] after
    /// lift-off. `t` is clamped to [t_r, duration], where t_r is the last retarget time (0
    /// before any): the part before a retarget is not kept. NaN reads as t_r.
    #[must_use]
    pub fn sample(&self, t: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let t = if t.is_nan() {
            self.t_start
        } else {
            t.clamp(self.t_start, self.duration)
        };
        let (x, vx, ax) = self.xy[0].eval(t);
        let (y, vy, ay) = self.xy[1].eval(t);
        let piece = if t < self.z[0].end_time() {
            &self.z[0]
        } else {
            &self.z[1]
        };
        let (z, vz, az) = piece.eval(t);
        (
            Vector3::new(x, y, z),
            Vector3::new(vx, vy, vz),
            Vector3::new(ax, ay, az),
        )
    }

    /// Moves the touchdown point to `p1` (world frame \[m\]) at time `t` \[s\] after lift-off,
    /// re-planning from the current position, velocity and acceleration so that the path stays
    /// C². Until 10 % of the duration before mid-swing the apex is re-planned too
    /// (`apex_height` above the higher of the lift-off point and the new target, at mid-swing);
    /// later the foot goes straight to the new target. A `t` earlier than the last retarget
    /// reads as that retarget's time.
    ///
    /// Returns `Ok(false)`, changing nothing, when the swing is over (`t` within 1 µs of the
    /// duration): the target can then no longer move without a jump.
    ///
    /// # Errors
    /// [`Error::NonFinite`] naming `t` or `p1`.
    pub fn set_target(&mut self, t: f64, p1: Vector3<f64>) -> Result<bool> {
        check_finite("t", &[t])?;
        check_finite("p1", p1.as_slice())?;
        let t = t.max(self.t_start);
        if self.duration - t < MIN_PIECE {
            return Ok(false);
        }
        let (p, v, a) = self.sample(t);
        self.p1 = p1;
        self.plan_from(t, [(p.x, v.x, a.x), (p.y, v.y, a.y), (p.z, v.z, a.z)]);
        Ok(true)
    }

    /// Plans every piece from `state` (per axis p, v, a) at `t` to `p1` at rest at the end.
    fn plan_from(&mut self, t: f64, state: [AxisState; 3]) {
        let end = self.duration;
        let remaining = end - t;
        self.t_start = t;
        self.xy = [
            Quintic::new(t, remaining, state[0], (self.p1.x, 0.0, 0.0)),
            Quintic::new(t, remaining, state[1], (self.p1.y, 0.0, 0.0)),
        ];
        let mid = 0.5 * end;
        let touchdown = (self.p1.z, 0.0, 0.0);
        let apex_room = if t == 0.0 {
            MIN_PIECE
        } else {
            APEX_REPLAN_FRACTION * end
        };
        self.z = if mid - t >= apex_room {
            let apex = (self.apex_z(), 0.0, 0.0);
            [
                Quintic::new(t, mid - t, state[2], apex),
                Quintic::new(mid, end - mid, apex, touchdown),
            ]
        } else {
            let down = Quintic::new(t, remaining, state[2], touchdown);
            [down, down]
        };
    }
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "in a test a failed unwrap is the failure report"
)]
mod tests {
    use super::*;

    fn swing() -> SwingTrajectory {
        SwingTrajectory::new(
            Vector3::new(0.30, 0.17, 0.02),
            Vector3::new(0.48, 0.12, 0.05),
            0.10,
            0.25,
        )
        .unwrap()
    }

    fn close(a: Vector3<f64>, b: Vector3<f64>, tol: f64) -> bool {
        (a - b).norm() <= tol
    }

    #[test]
    fn quintic_meets_its_boundary_conditions() {
        let q = Quintic::new(0.3, 0.7, (1.0, -2.0, 3.0), (-0.5, 0.25, -1.5));
        let (p, v, a) = q.eval(0.3);
        assert!((p - 1.0).abs() < 1e-12 && (v + 2.0).abs() < 1e-12 && (a - 3.0).abs() < 1e-12);
        let (p, v, a) = q.eval(1.0);
        assert!((p + 0.5).abs() < 1e-12 && (v - 0.25).abs() < 1e-12 && (a + 1.5).abs() < 1e-10);
    }

    #[test]
    fn endpoints_are_met_at_rest() {
        let s = swing();
        let zero = Vector3::zeros();
        let (p, v, a) = s.sample(0.0);
        assert!(close(p, s.start(), 1e-12) && close(v, zero, 1e-12) && close(a, zero, 1e-9));
        let (p, v, a) = s.sample(s.duration());
        assert!(close(p, s.target(), 1e-12) && close(v, zero, 1e-12) && close(a, zero, 1e-9));
        // Clamped outside [0, T], and NaN reads as the start.
        assert_eq!(s.sample(-1.0), s.sample(0.0));
        assert_eq!(s.sample(5.0), s.sample(s.duration()));
        assert_eq!(s.sample(f64::NAN), s.sample(0.0));
    }

    #[test]
    fn apex_is_reached_at_mid_swing_and_never_exceeded() {
        let s = swing();
        let apex = 0.05 + 0.10;
        assert!((s.apex_z() - apex).abs() < 1e-15);
        let (p, v, _) = s.sample(0.5 * s.duration());
        assert!((p.z - apex).abs() < 1e-12);
        assert!(v.z.abs() < 1e-12);
        for i in 0..=1000 {
            let t = s.duration() * f64::from(i) / 1000.0;
            let (p, _, _) = s.sample(t);
            assert!(p.z <= apex + 1e-12);
            assert!(p.z >= 0.02 - 1e-12);
        }
        // The lower end point rises to the same apex: it is above the higher one.
        let down =
            SwingTrajectory::new(Vector3::new(0.0, 0.0, 0.2), Vector3::zeros(), 0.08, 0.3).unwrap();
        assert!((down.sample(0.15).0.z - 0.28).abs() < 1e-12);
    }

    /// Central differences of position and velocity match velocity and acceleration.
    fn check_derivatives(s: &SwingTrajectory, from: f64) {
        let h = 1e-6;
        let n = 200;
        for i in 1..n {
            let t = from + (s.duration() - from) * f64::from(i) / f64::from(n);
            if t - h < from || t + h > s.duration() {
                continue;
            }
            let (_, v, a) = s.sample(t);
            let (pm, vm, _) = s.sample(t - h);
            let (pp, vp, _) = s.sample(t + h);
            let v_fd = (pp - pm) / (2.0 * h);
            let a_fd = (vp - vm) / (2.0 * h);
            assert!(
                close(v, v_fd, 1e-6 * (1.0 + v.norm())),
                "t {t}: {v} vs {v_fd}"
            );
            // The jerk may jump where pieces meet (the path is C², not C³), which costs the
            // central difference of the velocity up to |Δjerk|·h there.
            let a_tol = 1e-4 * (1.0 + a.norm()) + 1e4 * h;
            assert!(close(a, a_fd, a_tol), "t {t}: {a} vs {a_fd}");
        }
    }

    #[test]
    fn velocity_and_acceleration_match_finite_differences() {
        check_derivatives(&swing(), 0.0);
    }

    #[test]
    fn retarget_keeps_the_path_c2_and_lands_on_the_new_target() {
        for t_r in [0.03, 0.1249, 0.125, 0.2] {
            let mut s = swing();
            let before = s.sample(t_r);
            let target = Vector3::new(0.52, 0.20, 0.09);
            assert!(s.set_target(t_r, target).unwrap());
            let after = s.sample(t_r);
            assert!(close(before.0, after.0, 1e-12), "position jumps at {t_r}");
            assert!(close(before.1, after.1, 1e-9), "velocity jumps at {t_r}");
            assert!(
                close(before.2, after.2, 1e-6),
                "acceleration jumps at {t_r}"
            );
            let (p, v, _) = s.sample(s.duration());
            assert!(close(p, target, 1e-12) && v.norm() < 1e-9);
            assert_eq!(s.target(), target);
            check_derivatives(&s, t_r);
            if t_r <= 0.1 {
                // Early enough before mid-swing: the new, higher apex is met.
                assert!((s.sample(0.125).0.z - (0.09 + 0.10)).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn repeated_retargets_stay_continuous() {
        let mut s = swing();
        let mut t = 0.0;
        let mut last = s.sample(0.0).0;
        while t < 0.24 {
            t += 0.002;
            let (p, _, _) = s.sample(t);
            assert!((p - last).norm() < 0.02, "step at {t}");
            let drift = Vector3::new(0.48 + 0.2 * t, 0.12 - 0.1 * t, 0.05);
            assert!(s.set_target(t, drift).unwrap());
            assert!(close(s.sample(t).0, p, 1e-12));
            last = p;
        }
    }

    #[test]
    fn retarget_after_touchdown_is_refused() {
        let mut s = swing();
        let before = s.clone();
        assert!(!s.set_target(0.25, Vector3::new(1.0, 1.0, 1.0)).unwrap());
        assert!(!s.set_target(7.0, Vector3::new(1.0, 1.0, 1.0)).unwrap());
        assert_eq!(s, before);
        assert!(matches!(
            s.set_target(0.1, Vector3::new(f64::NAN, 0.0, 0.0)),
            Err(Error::NonFinite { name: "p1", .. })
        ));
        assert!(matches!(
            s.set_target(f64::NAN, Vector3::zeros()),
            Err(Error::NonFinite { name: "t", .. })
        ));
        assert_eq!(s, before);
    }

    #[test]
    fn invalid_inputs_name_the_field() {
        let p = Vector3::zeros();
        let field = |r: Result<SwingTrajectory>| match r {
            Err(Error::InvalidConfig { field, .. }) | Err(Error::NonFinite { name: field, .. }) => {
                field
            }
            other => panic!("{other:?}"),
        };
        assert_eq!(field(SwingTrajectory::new(p, p, -0.1, 0.2)), "apex_height");
        assert_eq!(
            field(SwingTrajectory::new(p, p, f64::NAN, 0.2)),
            "apex_height"
        );
        assert_eq!(field(SwingTrajectory::new(p, p, 0.1, 0.0)), "duration");
        assert_eq!(
            field(SwingTrajectory::new(p, p, 0.1, f64::INFINITY)),
            "duration"
        );
        let bad = Vector3::new(0.0, f64::INFINITY, 0.0);
        assert_eq!(field(SwingTrajectory::new(bad, p, 0.1, 0.2)), "p0");
        assert_eq!(field(SwingTrajectory::new(p, bad, 0.1, 0.2)), "p1");
    }
}
