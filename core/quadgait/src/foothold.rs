//! Foothold planning: where a swinging foot should touch down.
//!
//! The heuristic of the MIT Mini Cheetah controller (Kim et al., "Highly Dynamic Quadruped
//! Locomotion via Whole-Body Impulse Control and Model Predictive Control", arXiv:1909.06586,
//! 2019, eq. 4), built on Raibert's neutral-point rule (Raibert, "Legged Robots That Balance",
//! 1986) and the capture point (Pratt et al., Humanoids 2006). Everything is in the world frame,
//! horizontal (x, y) unless stated:
//!
//! ```text
//! p_foot = p_hip(t_td)                          hip at touchdown, moving with the command
//!        + (T_stance / 2) · v                   Raibert: stance centred under the hip
//!        + k_v · (v − v_cmd)                    capture-point feedback, k_v = sqrt(h / g)
//!        + c_ω · sqrt(h / g) · (v × ω_cmd)      centripetal term for turning, c_ω = 0.5
//! ```
//!
//! where `p_hip(t_td)` is the hip's position after the time to touchdown, with the body moving at
//! the commanded velocity and yaw rate (a constant-twist arc: the commanded velocity turns with
//! the body), `v` the measured body velocity and `h` the body height above the ground. The
//! offset from the hip is clamped to a horizontal workspace radius so that the leg can still
//! reach the foothold, and the foothold's height and surface normal come from a terrain query the
//! caller supplies.
//!
//! ## Example
//!
//! ```
//! use nalgebra::Vector3;
//! use quadgait::foothold::{plan_foothold, FootholdConfig, FootholdQuery};
//! let config = FootholdConfig::builder().workspace_radius(0.25).build()?;
//! let query = FootholdQuery {
//!     p_hip_world: Vector3::new(0.30, 0.17, 0.46),
//!     p_base_world: Vector3::new(0.0, 0.0, 0.46),
//!     v_base_world: Vector3::new(0.5, 0.0, 0.0),
//!     v_cmd_world: Vector3::new(0.5, 0.0, 0.0),
//!     yaw_rate_cmd: 0.0,
//!     time_to_touchdown: 0.0,
//!     stance_duration: 0.3,
//!     height: 0.46,
//! };
//! let flat = |_x: f64, _y: f64| (0.0, [0.0, 0.0, 1.0]);
//! let foothold = plan_foothold(&config, &query, &flat)?;
//! assert!((foothold.position.x - (0.30 + 0.5 * 0.3 / 2.0)).abs() < 1e-12);
//! # Ok::<(), quadgait::Error>(())
//! ```

use nalgebra::{Vector2, Vector3};

use crate::error::{check_finite, Error, Result};
use crate::robot::{Leg, SpotGeometry};

/// Foothold heuristic settings; build with [`FootholdConfig::builder`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootholdConfig {
    workspace_radius: f64,
    gravity: f64,
    capture_gain_scale: f64,
    yaw_gain: f64,
}

impl Default for FootholdConfig {
    fn default() -> Self {
        Self {
            workspace_radius: 0.25,
            gravity: 9.81,
            capture_gain_scale: 1.0,
            yaw_gain: 0.5,
        }
    }
}

impl FootholdConfig {
    /// A builder starting from the defaults.
    #[must_use]
    pub fn builder() -> FootholdConfigBuilder {
        FootholdConfigBuilder {
            config: Self::default(),
        }
    }

    /// Largest horizontal distance from the hip's ground point at touchdown to the foothold \[m\].
    #[must_use]
    pub fn workspace_radius(&self) -> f64 {
        self.workspace_radius
    }

    /// Gravitational acceleration [m/s²].
    #[must_use]
    pub fn gravity(&self) -> f64 {
        self.gravity
    }

    /// Factor on the capture-point gain `sqrt(h / g)` (1 = the heuristic as published).
    #[must_use]
    pub fn capture_gain_scale(&self) -> f64 {
        self.capture_gain_scale
    }

    /// Coefficient `c_ω` of the turning term `c_ω · sqrt(h / g) · (v × ω_cmd)`.
    #[must_use]
    pub fn yaw_gain(&self) -> f64 {
        self.yaw_gain
    }

    /// The capture-point gain `k_v = scale · sqrt(h / g)` \[s\] at body height `height` \[m\].
    #[must_use]
    pub fn capture_gain(&self, height: f64) -> f64 {
        self.capture_gain_scale * (height / self.gravity).sqrt()
    }

    fn validate(&self) -> Result<()> {
        check_range(
            "workspace_radius",
            self.workspace_radius,
            0.0,
            1.0,
            "m",
            false,
        )?;
        check_range("gravity", self.gravity, 0.0, 30.0, "m/s²", false)?;
        check_range(
            "capture_gain_scale",
            self.capture_gain_scale,
            0.0,
            5.0,
            "",
            true,
        )?;
        check_range("yaw_gain", self.yaw_gain, 0.0, 5.0, "", true)?;
        Ok(())
    }
}

/// `value` must lie in (lo, hi] (or [lo, hi] when `closed_low`); NaN fails.
fn check_range(
    field: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    unit: &str,
    closed_low: bool,
) -> Result<()> {
    let ok = if closed_low {
        value >= lo && value <= hi
    } else {
        value > lo && value <= hi
    };
    if ok {
        return Ok(());
    }
    let open = if closed_low { '[' } else { '(' };
    Err(Error::InvalidConfig {
        field,
        reason: format!("must be in {open}{lo}, {hi}] {unit}, got {value}"),
    })
}

/// Builder of a [`FootholdConfig`]; [`build`](Self::build) validates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootholdConfigBuilder {
    config: FootholdConfig,
}

impl FootholdConfigBuilder {
    /// Largest horizontal hip-to-foothold distance \[m\], in (0, 1]; default 0.25 (a little under
    /// half of Spot's leg reach, so that the foot stays reachable at the body heights used).
    #[must_use]
    pub fn workspace_radius(mut self, value: f64) -> Self {
        self.config.workspace_radius = value;
        self
    }

    /// Gravitational acceleration [m/s²], in (0, 30]; default 9.81.
    #[must_use]
    pub fn gravity(mut self, value: f64) -> Self {
        self.config.gravity = value;
        self
    }

    /// Factor on the capture-point gain `sqrt(h / g)`, in [0, 5]; default 1.
    #[must_use]
    pub fn capture_gain_scale(mut self, value: f64) -> Self {
        self.config.capture_gain_scale = value;
        self
    }

    /// Coefficient of the turning term, in [0, 5]; default 0.5 (Kim et al. 2019).
    #[must_use]
    pub fn yaw_gain(mut self, value: f64) -> Self {
        self.config.yaw_gain = value;
        self
    }

    /// The validated configuration.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the first field out of its range.
    pub fn build(self) -> Result<FootholdConfig> {
        self.config.validate()?;
        Ok(self.config)
    }
}

/// What the planner needs to know about one leg and the body; all vectors in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootholdQuery {
    /// The leg's hip point now \[m\]: the point whose ground projection is the neutral foothold
    /// (e.g. [`nominal_hip_body`] mapped to the world).
    pub p_hip_world: Vector3<f64>,
    /// The point the body turns about now (torso origin or CoM) \[m\].
    pub p_base_world: Vector3<f64>,
    /// Measured body velocity [m/s]; its z is ignored.
    pub v_base_world: Vector3<f64>,
    /// Commanded body velocity [m/s]; its z is ignored.
    pub v_cmd_world: Vector3<f64>,
    /// Commanded yaw rate about world z [rad/s].
    pub yaw_rate_cmd: f64,
    /// Time until the foot touches down \[s\] (≥ 0; [`crate::GaitScheduler::time_to_touchdown`]).
    pub time_to_touchdown: f64,
    /// Stance duration of the gait \[s\] (≥ 0).
    pub stance_duration: f64,
    /// Body height above the ground \[m\] (> 0): the `h` of `sqrt(h / g)`.
    pub height: f64,
}

/// A planned foothold; vectors in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Foothold {
    /// Touchdown point on the terrain surface \[m\] (the contact point, not the foot centre).
    pub position: Vector3<f64>,
    /// Unit terrain normal at the foothold, pointing up (z > 0 after orientation).
    pub normal: Vector3<f64>,
    /// The hip's predicted ground point at touchdown \[m\] (the neutral foothold).
    pub hip_ground: Vector3<f64>,
    /// Whether the workspace radius clamped the offset from the hip.
    pub clamped: bool,
}

/// The hip point of `leg` in the body frame \[m\]: the hip pitch joint at zero roll, i.e. the
/// hip roll joint shifted by the lateral hip offset. Below it lies the leg's neutral foothold.
#[must_use]
pub fn nominal_hip_body(geometry: &SpotGeometry, leg: Leg) -> Vector3<f64> {
    Vector3::from(geometry.hip_position(leg)) + Vector3::new(0.0, geometry.pitch_offset_y(leg), 0.0)
}

/// Horizontal displacement [m] over `t` [s] of a body moving at `v` [m/s] (world frame at
/// t = 0) whose velocity turns at `omega` [rad/s]: `∫₀ᵗ Rz(ω s) v ds`.
fn arc_displacement(v: Vector2<f64>, omega: f64, t: f64) -> Vector2<f64> {
    let theta = omega * t;
    // sin(θ)/ω and (1 − cos θ)/ω, by series when θ is small to avoid 0/0.
    let (s, c) = if theta.abs() < 1e-6 {
        (t, 0.5 * omega * t * t)
    } else {
        (theta.sin() / omega, (1.0 - theta.cos()) / omega)
    };
    Vector2::new(s * v.x - c * v.y, c * v.x + s * v.y)
}

/// Rotates a horizontal vector by `angle` [rad] about z.
fn rotate_z(p: Vector2<f64>, angle: f64) -> Vector2<f64> {
    let (s, c) = angle.sin_cos();
    Vector2::new(c * p.x - s * p.y, s * p.x + c * p.y)
}

/// Plans the touchdown point of one leg (module docs), querying `terrain(x, y)` for the height
/// \[m\] and surface normal (world frame, any length) of the ground at world `(x, y)`.
///
/// # Errors
/// [`Error::NonFinite`] naming the first non-finite input or a non-finite terrain answer
/// (`terrain_height`, `terrain_normal`); [`Error::InvalidConfig`] naming `time_to_touchdown`,
/// `stance_duration` (both must be ≥ 0 s), `height` (must be > 0 m) or `terrain_normal` (must
/// not be zero). A downward normal is flipped: a surface's normal sign is a convention.
pub fn plan_foothold(
    config: &FootholdConfig,
    query: &FootholdQuery,
    terrain: &dyn Fn(f64, f64) -> (f64, [f64; 3]),
) -> Result<Foothold> {
    check_finite("p_hip_world", query.p_hip_world.as_slice())?;
    check_finite("p_base_world", query.p_base_world.as_slice())?;
    check_finite("v_base_world", query.v_base_world.as_slice())?;
    check_finite("v_cmd_world", query.v_cmd_world.as_slice())?;
    check_finite("yaw_rate_cmd", &[query.yaw_rate_cmd])?;
    check_range(
        "time_to_touchdown",
        query.time_to_touchdown,
        0.0,
        f64::MAX,
        "s",
        true,
    )?;
    check_range(
        "stance_duration",
        query.stance_duration,
        0.0,
        f64::MAX,
        "s",
        true,
    )?;
    check_range("height", query.height, 0.0, f64::MAX, "m", false)?;

    let v = query.v_base_world.xy();
    let v_cmd = query.v_cmd_world.xy();
    let omega = query.yaw_rate_cmd;
    let t = query.time_to_touchdown;

    // Hip at touchdown: the base follows the commanded twist, the hip turns with it.
    let base = query.p_base_world.xy();
    let hip_rel = query.p_hip_world.xy() - base;
    let hip_td = base + arc_displacement(v_cmd, omega, t) + rotate_z(hip_rel, omega * t);

    let root = (query.height / config.gravity).sqrt();
    let raibert = 0.5 * query.stance_duration * v;
    let capture = config.capture_gain(query.height) * (v - v_cmd);
    // v × (0, 0, ω) = (v_y ω, −v_x ω, 0).
    let turning = config.yaw_gain * root * Vector2::new(v.y * omega, -v.x * omega);
    let mut offset = raibert + capture + turning;
    let norm = offset.norm();
    let clamped = norm > config.workspace_radius;
    if clamped {
        offset *= config.workspace_radius / norm;
    }
    let foot = hip_td + offset;

    let (hip_height, _) = query_terrain(terrain, hip_td)?;
    let (height, normal) = query_terrain(terrain, foot)?;
    Ok(Foothold {
        position: Vector3::new(foot.x, foot.y, height),
        normal,
        hip_ground: Vector3::new(hip_td.x, hip_td.y, hip_height),
        clamped,
    })
}

/// Height and unit upward normal of the terrain at `p`, checked.
fn query_terrain(
    terrain: &dyn Fn(f64, f64) -> (f64, [f64; 3]),
    p: Vector2<f64>,
) -> Result<(f64, Vector3<f64>)> {
    let (height, normal) = terrain(p.x, p.y);
    check_finite("terrain_height", &[height])?;
    check_finite("terrain_normal", &normal)?;
    let n = Vector3::from(normal);
    let len = n.norm();
    if len <= f64::MIN_POSITIVE {
        return Err(Error::InvalidConfig {
            field: "terrain_normal",
            reason: format!("must be non-zero, got {normal:?} at ({}, {})", p.x, p.y),
        });
    }
    let n = if n.z < 0.0 { -n / len } else { n / len };
    Ok((height, n))
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "in a test a failed unwrap is the failure report"
)]
mod tests {
    use super::*;

    const H: f64 = 0.46;

    fn flat(_x: f64, _y: f64) -> (f64, [f64; 3]) {
        (0.0, [0.0, 0.0, 1.0])
    }

    fn query() -> FootholdQuery {
        FootholdQuery {
            p_hip_world: Vector3::new(0.30, 0.17, H),
            p_base_world: Vector3::new(0.0, 0.0, H),
            v_base_world: Vector3::zeros(),
            v_cmd_world: Vector3::zeros(),
            yaw_rate_cmd: 0.0,
            time_to_touchdown: 0.0,
            stance_duration: 0.3,
            height: H,
        }
    }

    fn plan(q: &FootholdQuery) -> Foothold {
        plan_foothold(&FootholdConfig::default(), q, &flat).unwrap()
    }

    #[test]
    fn standing_still_gives_the_hip_ground_point() {
        let mut q = query();
        q.time_to_touchdown = 0.2;
        let f = plan(&q);
        assert!((f.position - Vector3::new(0.30, 0.17, 0.0)).norm() < 1e-12);
        assert_eq!(f.position, f.hip_ground);
        assert_eq!(f.normal, Vector3::z());
        assert!(!f.clamped);
    }

    #[test]
    fn forward_velocity_moves_the_foothold_by_half_a_stance() {
        let mut q = query();
        q.v_base_world = Vector3::new(0.8, 0.0, 0.05);
        q.v_cmd_world = Vector3::new(0.8, 0.0, 0.0);
        let f = plan(&q);
        assert!((f.position.x - (0.30 + 0.8 * 0.3 / 2.0)).abs() < 1e-12);
        assert!((f.position.y - 0.17).abs() < 1e-12);
        // The hip moves with the commanded velocity until touchdown.
        q.time_to_touchdown = 0.1;
        let g = plan(&q);
        assert!((g.hip_ground.x - (0.30 + 0.08)).abs() < 1e-12);
        assert!((g.position.x - f.position.x - 0.08).abs() < 1e-12);
    }

    #[test]
    fn velocity_error_adds_the_capture_term() {
        let mut q = query();
        q.v_base_world = Vector3::new(0.5, -0.1, 0.0);
        q.v_cmd_world = Vector3::new(0.3, 0.0, 0.0);
        let f = plan(&q);
        let k = (H / 9.81).sqrt();
        let expected_x = 0.30 + 0.15 * 0.5 + k * 0.2;
        let expected_y = 0.17 - 0.15 * 0.1 - k * 0.1;
        assert!((f.position.x - expected_x).abs() < 1e-12);
        assert!((f.position.y - expected_y).abs() < 1e-12);
        assert!((FootholdConfig::default().capture_gain(H) - k).abs() < 1e-15);
    }

    #[test]
    fn turning_adds_the_centripetal_term_and_turns_the_hip() {
        let mut q = query();
        q.v_base_world = Vector3::new(1.0, 0.0, 0.0);
        q.v_cmd_world = Vector3::new(1.0, 0.0, 0.0);
        q.yaw_rate_cmd = 0.8;
        let f = plan(&q);
        let root = (H / 9.81).sqrt();
        // Turning left: the foot goes outward (to the right), by 0.5 sqrt(h/g) v ω.
        assert!((f.position.y - (0.17 - 0.5 * root * 0.8)).abs() < 1e-12);

        // The hip's predicted position follows the commanded arc: integrate it numerically.
        q.time_to_touchdown = 0.25;
        let g = plan(&q);
        let (mut base, mut yaw) = (Vector2::new(0.0, 0.0), 0.0_f64);
        let n = 100_000;
        let dt = 0.25 / f64::from(n);
        for _ in 0..n {
            let mid = yaw + 0.5 * 0.8 * dt;
            base += dt * Vector2::new(mid.cos(), mid.sin());
            yaw += 0.8 * dt;
        }
        let hip = base + rotate_z(Vector2::new(0.30, 0.17), yaw);
        assert!(
            (g.hip_ground.xy() - hip).norm() < 1e-9,
            "{} vs {hip}",
            g.hip_ground
        );
        // A straight line when not turning.
        assert!(
            (arc_displacement(Vector2::new(1.0, 2.0), 0.0, 0.5) - Vector2::new(0.5, 1.0)).norm()
                < 1e-15
        );
    }

    #[test]
    fn the_workspace_clamp_holds() {
        let mut q = query();
        q.v_base_world = Vector3::new(3.0, 1.0, 0.0);
        q.v_cmd_world = Vector3::new(0.5, 0.0, 0.0);
        q.yaw_rate_cmd = -1.0;
        let f = plan(&q);
        assert!(f.clamped);
        let offset = f.position.xy() - f.hip_ground.xy();
        assert!((offset.norm() - 0.25).abs() < 1e-12);
        // The direction is kept.
        let small = plan_foothold(
            &FootholdConfig::builder()
                .workspace_radius(1.0)
                .build()
                .unwrap(),
            &q,
            &flat,
        )
        .unwrap();
        let unclamped = small.position.xy() - small.hip_ground.xy();
        assert!((offset.normalize() - unclamped.normalize()).norm() < 1e-12);
    }

    #[test]
    fn terrain_height_and_normal_are_used() {
        let slope = |x: f64, _y: f64| (0.1 + 0.2 * x, [-0.2, 0.0, 1.0]);
        let mut q = query();
        q.v_base_world = Vector3::new(0.6, 0.0, 0.0);
        q.v_cmd_world = q.v_base_world;
        let f = plan_foothold(&FootholdConfig::default(), &q, &slope).unwrap();
        assert!((f.position.z - (0.1 + 0.2 * f.position.x)).abs() < 1e-12);
        assert!((f.hip_ground.z - (0.1 + 0.2 * 0.30)).abs() < 1e-12);
        assert!((f.normal.norm() - 1.0).abs() < 1e-12);
        assert!((f.normal.x / f.normal.z + 0.2).abs() < 1e-12);
        // A downward normal describes the same plane: it comes back upward.
        let down = |x: f64, y: f64| {
            let (h, [a, b, c]) = slope(x, y);
            (h, [-a, -b, -c])
        };
        let g = plan_foothold(&FootholdConfig::default(), &q, &down).unwrap();
        assert!((g.normal - f.normal).norm() < 1e-15);
    }

    #[test]
    fn bad_inputs_name_the_field() {
        let field = |r: Result<Foothold>| match r {
            Err(Error::InvalidConfig { field, .. }) | Err(Error::NonFinite { name: field, .. }) => {
                field
            }
            other => panic!("{other:?}"),
        };
        let c = FootholdConfig::default();
        let mut q = query();
        q.time_to_touchdown = -0.1;
        assert_eq!(field(plan_foothold(&c, &q, &flat)), "time_to_touchdown");
        let mut q = query();
        q.height = 0.0;
        assert_eq!(field(plan_foothold(&c, &q, &flat)), "height");
        let mut q = query();
        q.stance_duration = f64::NAN;
        assert_eq!(field(plan_foothold(&c, &q, &flat)), "stance_duration");
        let mut q = query();
        q.v_cmd_world.x = f64::INFINITY;
        assert_eq!(field(plan_foothold(&c, &q, &flat)), "v_cmd_world");
        let q = query();
        let zero = |_x: f64, _y: f64| (0.0, [0.0; 3]);
        assert_eq!(field(plan_foothold(&c, &q, &zero)), "terrain_normal");
        let hole = |_x: f64, _y: f64| (f64::NAN, [0.0, 0.0, 1.0]);
        assert_eq!(field(plan_foothold(&c, &q, &hole)), "terrain_height");
    }

    #[test]
    fn config_builder_validates() {
        let field = |r: Result<FootholdConfig>| match r {
            Err(Error::InvalidConfig { field, reason }) => {
                assert!(reason.contains("must be in"), "{reason}");
                field
            }
            other => panic!("{other:?}"),
        };
        let b = FootholdConfig::builder;
        assert_eq!(field(b().workspace_radius(0.0).build()), "workspace_radius");
        assert_eq!(
            field(b().workspace_radius(f64::NAN).build()),
            "workspace_radius"
        );
        assert_eq!(field(b().gravity(-9.81).build()), "gravity");
        assert_eq!(
            field(b().capture_gain_scale(-1.0).build()),
            "capture_gain_scale"
        );
        assert_eq!(field(b().yaw_gain(10.0).build()), "yaw_gain");
        assert_eq!(b().build().unwrap(), FootholdConfig::default());
        let c = b().workspace_radius(0.3).yaw_gain(0.0).build().unwrap();
        assert_eq!((c.workspace_radius(), c.yaw_gain()), (0.3, 0.0));
    }

    #[test]
    fn nominal_hip_is_above_the_home_foot_laterally() {
        let g = SpotGeometry::default();
        let p = nominal_hip_body(&g, Leg::HR);
        assert!((p - Vector3::new(-0.29785, -0.1658, 0.0)).norm() < 1e-12);
    }
}
