//! The terrain as the controller sees it: a height grid plus axis-aligned boxes, with height and
//! surface-normal queries.
//!
//! This is the Rust twin of `envs.terrain.Terrain`'s queries (the Python tests check that they
//! agree): the grid is interpolated on MuJoCo's triangles — each cell split along the diagonal
//! from vertex (r, c) to (r+1, c+1) — and a point covered by a box whose top is higher takes the
//! box top, with normal +z. Points outside the grid take the nearest point of the grid (the
//! controller looks a little ahead of the robot, and a clamped answer is safer than none).

use nalgebra::Vector3;

use crate::error::{Error, Result};

/// A height grid with boxes, world frame [m].
#[derive(Debug, Clone, PartialEq)]
pub struct TerrainMap {
    heights: Vec<f64>,
    nrow: usize,
    ncol: usize,
    x_min: f64,
    y_min: f64,
    dx: f64,
    dy: f64,
    /// Boxes as (centre, half-size), axis-aligned.
    boxes: Vec<([f64; 3], [f64; 3])>,
}

impl TerrainMap {
    /// Level ground at height 0 (a 2 × 2 grid spanning ±1 km).
    #[must_use]
    pub fn flat() -> Self {
        Self {
            heights: vec![0.0; 4],
            nrow: 2,
            ncol: 2,
            x_min: -1000.0,
            y_min: -1000.0,
            dx: 2000.0,
            dy: 2000.0,
            boxes: Vec::new(),
        }
    }

    /// A grid `heights` (row-major, `nrow × ncol`, rows along +y): vertex (r, c) at
    /// `(x_min + c·dx, y_min + r·dy)`, plus boxes `(centre, half_size)`.
    ///
    /// # Errors
    /// [`Error::Shape`] when `heights.len() != nrow·ncol`; [`Error::InvalidConfig`] for a grid
    /// smaller than 2 × 2, non-positive spacing or half-sizes; [`Error::NonFinite`] for NaN/inf.
    pub fn new(
        heights: Vec<f64>,
        nrow: usize,
        ncol: usize,
        origin: [f64; 2],
        spacing: [f64; 2],
        boxes: Vec<([f64; 3], [f64; 3])>,
    ) -> Result<Self> {
        if nrow < 2 || ncol < 2 {
            return Err(Error::InvalidConfig {
                field: "terrain.shape",
                reason: format!("must be at least 2 × 2, got {nrow} × {ncol}"),
            });
        }
        if heights.len() != nrow * ncol {
            return Err(Error::Shape {
                name: "terrain.heights",
                expected: nrow * ncol,
                got: heights.len(),
            });
        }
        crate::error::check_finite("terrain.heights", &heights)?;
        crate::error::check_finite("terrain.origin", &origin)?;
        crate::error::check_finite("terrain.spacing", &spacing)?;
        if spacing.iter().any(|&s| s <= 0.0) {
            return Err(Error::InvalidConfig {
                field: "terrain.spacing",
                reason: format!("must be > 0 m, got {spacing:?}"),
            });
        }
        for (c, s) in &boxes {
            crate::error::check_finite("terrain.boxes", c)?;
            crate::error::check_finite("terrain.boxes", s)?;
            if s.iter().any(|&h| h <= 0.0) {
                return Err(Error::InvalidConfig {
                    field: "terrain.boxes",
                    reason: format!("half-sizes must be > 0 m, got {s:?}"),
                });
            }
        }
        Ok(Self {
            heights,
            nrow,
            ncol,
            x_min: origin[0],
            y_min: origin[1],
            dx: spacing[0],
            dy: spacing[1],
            boxes,
        })
    }

    /// Ground height [m] and unit surface normal (world frame, z > 0) at `(x, y)` [m].
    #[must_use]
    pub fn height_and_normal(&self, x: f64, y: f64) -> (f64, Vector3<f64>) {
        let x_max = self.x_min + self.dx * (self.ncol - 1) as f64;
        let y_max = self.y_min + self.dy * (self.nrow - 1) as f64;
        let (x, y) = (x.clamp(self.x_min, x_max), y.clamp(self.y_min, y_max));
        let u = (x - self.x_min) / self.dx;
        let v = (y - self.y_min) / self.dy;
        // Truncation is the floor here: u, v ≥ 0 after the clamp.
        let c = (u.floor() as usize).min(self.ncol - 2);
        let r = (v.floor() as usize).min(self.nrow - 2);
        let (fu, fv) = (u - c as f64, v - r as f64);
        let h = |rr: usize, cc: usize| self.heights[rr * self.ncol + cc];
        let (h00, h01, h10, h11) = (h(r, c), h(r, c + 1), h(r + 1, c), h(r + 1, c + 1));
        let (sx, sy) = if fu >= fv {
            (h01 - h00, h11 - h01)
        } else {
            (h11 - h10, h10 - h00)
        };
        let mut z = h00 + fu * sx + fv * sy;
        let mut normal = Vector3::new(-sx / self.dx, -sy / self.dy, 1.0).normalize();
        for (centre, half) in &self.boxes {
            let covers = (x - centre[0]).abs() <= half[0] && (y - centre[1]).abs() <= half[1];
            let top = centre[2] + half[2];
            if covers && top >= z {
                z = top;
                normal = Vector3::z();
            }
        }
        (z, normal)
    }

    /// Ground height [m] at `(x, y)` [m].
    #[must_use]
    pub fn height(&self, x: f64, y: f64) -> f64 {
        self.height_and_normal(x, y).0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_is_level() {
        let t = TerrainMap::flat();
        let (z, n) = t.height_and_normal(3.0, -2.0);
        assert_eq!(z, 0.0);
        assert_eq!(n, Vector3::z());
    }

    #[test]
    fn plane_is_interpolated_exactly_and_boxes_win() {
        // z = 0.1 x on a 3 × 4 grid with 0.5 m spacing.
        let (nrow, ncol) = (3, 4);
        let mut heights = Vec::new();
        for _r in 0..nrow {
            for c in 0..ncol {
                heights.push(0.1 * 0.5 * c as f64);
            }
        }
        let boxes = vec![([0.5, 0.5, 0.0], [0.1, 0.1, 0.5])];
        let t = TerrainMap::new(heights, nrow, ncol, [0.0, 0.0], [0.5, 0.5], boxes)
            .expect("valid grid");
        let (z, n) = t.height_and_normal(1.23, 0.77);
        assert!((z - 0.123).abs() < 1e-12);
        assert!((n - Vector3::new(-0.1, 0.0, 1.0).normalize()).norm() < 1e-12);
        assert_eq!(t.height(0.55, 0.45), 0.5);
        // Clamped outside the grid.
        assert!((t.height(10.0, 0.2) - 0.15).abs() < 1e-12);
    }

    #[test]
    fn bad_grids_are_typed_errors() {
        assert!(matches!(
            TerrainMap::new(vec![0.0; 5], 2, 3, [0.0; 2], [0.1; 2], vec![]),
            Err(Error::Shape { .. })
        ));
        assert!(matches!(
            TerrainMap::new(vec![0.0; 6], 2, 3, [0.0; 2], [0.0, 0.1], vec![]),
            Err(Error::InvalidConfig { .. })
        ));
        assert!(matches!(
            TerrainMap::new(vec![f64::NAN; 6], 2, 3, [0.0; 2], [0.1; 2], vec![]),
            Err(Error::NonFinite { .. })
        ));
    }
}
