//! Torso reference models: the height and attitude the MPC is asked to hold over its horizon.
//!
//! The paper (§V) picks the reference by terrain: a constant for flat ground, a ramp for an
//! incline, a sine for sine-uneven ground. Those are models *of the terrain*, fixed in advance;
//! [`ReferenceModel::TerrainHeight`] and [`ReferenceModel::TerrainAware`] instead read the
//! terrain map the controller plans on. In every model the horizontal position and yaw follow
//! the integrated velocity command; the models differ in height, roll and pitch.

use crate::error::{Error, Result};
use crate::holes::{bridged_height, HOLE_DEPTH};
use crate::terrain::TerrainMap;

/// How the reference height and attitude are made (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum ReferenceModel {
    /// Height constant at the start: ground under the start position plus the commanded height;
    /// level attitude. The paper's model for flat ground.
    Constant,
    /// Height on the plane through the ground under the stance feet (the local slope,
    /// extrapolated along the horizon); level attitude. The paper's model for an incline.
    Ramp,
    /// Height on a sine along x: the start height plus `amplitude · sin(2π x / wavelength +
    /// phase)`; level attitude. The paper's model for sine-uneven terrain (give it the terrain's
    /// own amplitude, wavelength and phase).
    Sine {
        /// Amplitude \[m\].
        amplitude: f64,
        /// Wavelength along x \[m\].
        wavelength: f64,
        /// Phase at x = 0 \[rad\].
        phase: f64,
    },
    /// Height above the terrain map under each reference point, holes bridged
    /// ([`crate::holes`]); level attitude (the default).
    #[default]
    TerrainHeight,
    /// Height above the terrain under each reference point (holes bridged), and roll and pitch
    /// along the terrain's plane under the hips: the body leans into an incline so the legs keep
    /// their working range on both ends.
    TerrainAware,
}

impl ReferenceModel {
    /// Parses `constant`, `ramp`, `sine` (with `sine` = (amplitude, wavelength, phase)),
    /// `terrain_height` or `terrain_aware`.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming `reference` for another name or an invalid sine.
    pub fn parse(name: &str, sine: (f64, f64, f64)) -> Result<Self> {
        let model = match name {
            "constant" => Self::Constant,
            "ramp" => Self::Ramp,
            "sine" => Self::Sine {
                amplitude: sine.0,
                wavelength: sine.1,
                phase: sine.2,
            },
            "terrain_height" => Self::TerrainHeight,
            "terrain_aware" => Self::TerrainAware,
            other => {
                return Err(Error::InvalidConfig {
                    field: "reference",
                    reason: format!(
                        "must be one of constant, ramp, sine, terrain_height, terrain_aware, \
                         got {other:?}"
                    ),
                })
            }
        };
        model.validate()?;
        Ok(model)
    }

    /// Checks the sine's numbers.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming `reference` for a non-finite or out-of-range sine.
    pub fn validate(&self) -> Result<()> {
        if let Self::Sine {
            amplitude,
            wavelength,
            phase,
        } = *self
        {
            let ok = amplitude.is_finite()
                && amplitude.abs() <= 1.0
                && wavelength.is_finite()
                && (0.05..=100.0).contains(&wavelength)
                && phase.is_finite();
            if !ok {
                return Err(Error::InvalidConfig {
                    field: "reference",
                    reason: format!(
                        "sine needs |amplitude| ≤ 1 m, wavelength in [0.05, 100] m and a finite \
                         phase, got ({amplitude}, {wavelength}, {phase})"
                    ),
                });
            }
        }
        Ok(())
    }

    /// The reference ground height under (x, y) \[m\] and the level-or-terrain roll and pitch
    /// \[rad\] for a body with yaw `yaw`.
    ///
    /// `start_ground` is the ground height under the start position; `stance_plane` is the
    /// plane `z = a + b x + c y` through the ground under the stance feet (for the ramp);
    /// `hips` are the body-frame hip offsets (x, y) sampled for the terrain-aware attitude.
    #[must_use]
    pub fn ground(
        &self,
        terrain: &TerrainMap,
        p: [f64; 2],
        yaw: f64,
        start_ground: f64,
        stance_plane: [f64; 3],
        hips: &[[f64; 2]; 4],
    ) -> (f64, f64, f64) {
        // The body follows the ground over a gap, not the gap's floor.
        let ground = |x: f64, y: f64| bridged_height(terrain, x, y, HOLE_DEPTH).0;
        match *self {
            Self::Constant => (start_ground, 0.0, 0.0),
            Self::Ramp => {
                let [a, b, c] = stance_plane;
                (a + b * p[0] + c * p[1], 0.0, 0.0)
            }
            Self::Sine {
                amplitude,
                wavelength,
                phase,
            } => {
                let arg = std::f64::consts::TAU * p[0] / wavelength + phase;
                (start_ground + amplitude * arg.sin(), 0.0, 0.0)
            }
            Self::TerrainHeight => (ground(p[0], p[1]), 0.0, 0.0),
            Self::TerrainAware => {
                let (s, c) = yaw.sin_cos();
                let samples = hips.map(|[hx, hy]| {
                    let x = p[0] + c * hx - s * hy;
                    let y = p[1] + s * hx + c * hy;
                    ([hx, hy], ground(x, y))
                });
                let [_, slope_fwd, slope_left] = fit_plane(&samples);
                // ZYX Euler angles: a positive pitch dips the nose, so climbing (ground rising
                // ahead) is a negative pitch; a positive roll lifts the left side.
                let pitch = -slope_fwd.atan();
                let roll = slope_left.atan();
                (ground(p[0], p[1]), roll, pitch)
            }
        }
    }
}

/// Least-squares plane `z = a + b x + c y` through `samples` ((x, y), z); a level plane at the
/// mean height when the points do not span a plane.
#[must_use]
pub fn fit_plane(samples: &[([f64; 2], f64)]) -> [f64; 3] {
    let n = samples.len() as f64;
    if samples.is_empty() {
        return [0.0; 3];
    }
    let (mut mx, mut my, mut mz) = (0.0, 0.0, 0.0);
    for &([x, y], z) in samples {
        mx += x / n;
        my += y / n;
        mz += z / n;
    }
    let (mut sxx, mut sxy, mut syy, mut sxz, mut syz) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &([x, y], z) in samples {
        let (dx, dy, dz) = (x - mx, y - my, z - mz);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
        sxz += dx * dz;
        syz += dy * dz;
    }
    let det = sxx * syy - sxy * sxy;
    if det.abs() <= 1e-12 * (sxx + syy).max(1e-12).powi(2) {
        // Collinear points (e.g. two stance feet): the slope along their line, level across it.
        let var = sxx + syy;
        if var <= 1e-12 {
            return [mz, 0.0, 0.0];
        }
        let ux = (sxx / var).sqrt();
        let uy = (syy / var).sqrt() * if sxy < 0.0 { -1.0 } else { 1.0 };
        let k = (sxz * ux + syz * uy) / var;
        let (b, c) = (k * ux, k * uy);
        return [mz - b * mx - c * my, b, c];
    }
    let b = (sxz * syy - syz * sxy) / det;
    let c = (syz * sxx - sxz * sxy) / det;
    [mz - b * mx - c * my, b, c]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plane_is_fitted_exactly() {
        let plane = |x: f64, y: f64| 0.3 + 0.5 * x - 0.2 * y;
        let pts = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.5]].map(|p| (p, plane(p[0], p[1])));
        let [a, b, c] = fit_plane(&pts);
        assert!((a - 0.3).abs() < 1e-12 && (b - 0.5).abs() < 1e-12 && (c + 0.2).abs() < 1e-12);
        // Two points: the slope along their line.
        let pair = [([0.0, 0.0], 0.0), ([1.0, 1.0], 1.0)];
        let [_, b, c] = fit_plane(&pair);
        assert!(
            (b - 0.5).abs() < 1e-12 && (c - 0.5).abs() < 1e-12,
            "{b} {c}"
        );
    }

    #[test]
    fn the_terrain_aware_attitude_leans_into_a_slope() {
        // A 20° incline rising along +x: heights on a grid.
        let slope = 20f64.to_radians().tan();
        let (nrow, ncol) = (41, 81);
        let heights: Vec<f64> = (0..nrow)
            .flat_map(|_| (0..ncol).map(move |c| slope * (f64::from(c) * 0.05)))
            .collect();
        let terrain = TerrainMap::new(heights, 41, 81, [0.0, -1.0], [0.05, 0.05], Vec::new());
        let Ok(terrain) = terrain else {
            panic!("terrain");
        };
        let hips = [[0.3, 0.1], [0.3, -0.1], [-0.3, 0.1], [-0.3, -0.1]];
        let model = ReferenceModel::TerrainAware;
        let (h, roll, pitch) = model.ground(&terrain, [2.0, 0.0], 0.0, 0.0, [0.0; 3], &hips);
        assert!((h - 2.0 * slope).abs() < 1e-9);
        assert!(roll.abs() < 1e-9);
        assert!((pitch + 20f64.to_radians()).abs() < 1e-9, "{pitch}");
        // Facing +y, the same incline rises to the robot's right (+x): right side up, roll < 0.
        let (_, roll, pitch) = model.ground(
            &terrain,
            [2.0, 0.0],
            std::f64::consts::FRAC_PI_2,
            0.0,
            [0.0; 3],
            &hips,
        );
        assert!(pitch.abs() < 1e-9);
        assert!((roll + 20f64.to_radians()).abs() < 1e-9, "{roll}");
        // The fixed models ignore the map.
        let (h, _, _) =
            ReferenceModel::Constant.ground(&terrain, [2.0, 0.0], 0.0, 0.1, [0.0; 3], &hips);
        assert_eq!(h, 0.1);
    }

    #[test]
    fn names_parse_and_bad_sines_are_refused() {
        assert_eq!(
            ReferenceModel::parse("ramp", (0.0, 1.0, 0.0)).ok(),
            Some(ReferenceModel::Ramp)
        );
        assert!(ReferenceModel::parse("wobbly", (0.0, 1.0, 0.0)).is_err());
        assert!(ReferenceModel::parse("sine", (0.1, 0.0, 0.0)).is_err());
        assert!(ReferenceModel::parse("sine", (f64::NAN, 1.0, 0.0)).is_err());
    }
}
