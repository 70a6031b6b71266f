//! The terrain as the controller sees it: a height grid plus axis-aligned boxes, with height and
//! surface-normal queries.
//!
//! This is the Rust twin of `envs.terrain.Terrain`'s queries (the Python tests check that they
//! agree): the grid is interpolated on MuJoCo's triangles — each cell split along the diagonal
//! from vertex (r, c) to (r+1, c+1) — and a point covered by a box whose top is higher takes the
//! box top, with normal +z. Points outside the grid take the nearest point of the grid (the
//! controller looks a little ahead of the robot, and a clamped answer is safer than none).
//!
//! A map may also be *perceived* ([`crate::height_map`]): a grid without boxes whose vertices
//! carry a known mask. Its unknown vertices hold a prior height (so every height query stays
//! finite) and [`TerrainMap::is_known`] tells which answers rest on observations.

use nalgebra::Vector3;

use crate::error::{Error, Result};

/// How far past its edge a box still covers a point \[m\]: neighbouring boxes (a stair's treads)
/// meet at `centre ± half` computed in floating point, which can leave a sliver between them
/// where a point would read the grid under the stairs instead of a tread.
const BOX_EDGE_TOLERANCE: f64 = 1e-9;

/// A height grid with boxes, world frame \[m\].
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
    /// Per vertex (row-major, as `heights`): observed yet. None on an exact map (all known).
    known: Option<Vec<bool>>,
    /// Per vertex: a ray has passed over it or landed at it (the sensor looked there, whether
    /// or not it saw ground). None on an exact map.
    swept: Option<Vec<bool>>,
}

/// The most vertices a perceived map may have: 4 M (about 70 MB of map and fusion state, the
/// 28 m × 4 m batch course at 2 cm has 0.28 M).
pub const MAX_PERCEIVED_VERTICES: usize = 4_000_000;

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
            known: None,
            swept: None,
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
            known: None,
            swept: None,
        })
    }

    /// A perceived map over this map's x/y extent: a grid of spacing at most `resolution` \[m\]
    /// (the extent divided evenly), no boxes, every vertex unknown at height `prior` \[m\].
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] (`perceived_map.resolution`) for a non-positive resolution or
    /// a grid over [`MAX_PERCEIVED_VERTICES`] (an exact map without bounds, such as
    /// [`TerrainMap::flat`], has no extent to perceive); [`Error::NonFinite`] for `prior`.
    pub fn unknown_like(&self, resolution: f64, prior: f64) -> Result<Self> {
        crate::error::check_finite("perceived_map.prior_height", &[prior])?;
        if !(resolution.is_finite() && resolution > 0.0) {
            return Err(Error::InvalidConfig {
                field: "perceived_map.resolution",
                reason: format!("must be > 0 m, got {resolution}"),
            });
        }
        let width = self.dx * (self.ncol - 1) as f64;
        let depth = self.dy * (self.nrow - 1) as f64;
        let cells = |extent: f64| (extent / resolution).ceil().max(1.0);
        let (cx, cy) = (cells(width), cells(depth));
        if (cx + 1.0) * (cy + 1.0) > MAX_PERCEIVED_VERTICES as f64 {
            return Err(Error::InvalidConfig {
                field: "perceived_map.resolution",
                reason: format!(
                    "gives {cx} × {cy} cells over {width} m × {depth} m, more than \
                     {MAX_PERCEIVED_VERTICES} vertices (a coarser resolution, or a bounded terrain)"
                ),
            });
        }
        // Whole numbers below the 4 M cap: the casts are exact.
        let (ncol, nrow) = (cx as usize + 1, cy as usize + 1);
        Ok(Self {
            heights: vec![prior; nrow * ncol],
            nrow,
            ncol,
            x_min: self.x_min,
            y_min: self.y_min,
            dx: width / cx,
            dy: depth / cy,
            boxes: Vec::new(),
            known: Some(vec![false; nrow * ncol]),
            swept: Some(vec![false; nrow * ncol]),
        })
    }

    /// Grid shape (rows along +y, columns along +x).
    #[must_use]
    pub fn shape(&self) -> (usize, usize) {
        (self.nrow, self.ncol)
    }

    /// Vertex heights \[m\], row-major.
    #[must_use]
    pub fn heights(&self) -> &[f64] {
        &self.heights
    }

    /// Whether this is a perceived map (vertices carry a known mask).
    #[must_use]
    pub fn is_perceived(&self) -> bool {
        self.known.is_some()
    }

    /// The row-major index of the vertex nearest `(x, y)` \[m\]; None outside the grid (by more
    /// than half a cell).
    #[must_use]
    pub fn nearest_vertex(&self, x: f64, y: f64) -> Option<usize> {
        let (u, v) = self.cell_coordinates(x, y);
        let (u, v) = (u.round(), v.round());
        let inside = (0.0..self.ncol as f64).contains(&u) && (0.0..self.nrow as f64).contains(&v);
        // In range after the check (and NaN fails it): the casts are exact.
        inside.then(|| v as usize * self.ncol + u as usize)
    }

    /// Vertex spacing (dx, dy) \[m\].
    #[must_use]
    pub fn spacing(&self) -> (f64, f64) {
        (self.dx, self.dy)
    }

    /// The position of vertex (0, 0), `(x_min, y_min)` \[m\].
    #[must_use]
    pub fn origin(&self) -> (f64, f64) {
        (self.x_min, self.y_min)
    }

    /// The boxes `(centre, half-size)` \[m, world frame\], axis-aligned (none on a perceived map).
    #[must_use]
    pub fn boxes(&self) -> &[([f64; 3], [f64; 3])] {
        &self.boxes
    }

    /// `(x, y)` \[m\] in grid units: column and row coordinates, vertex (r, c) at (c, r).
    #[must_use]
    pub fn cell_coordinates(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.x_min) / self.dx, (y - self.y_min) / self.dy)
    }

    /// Writes vertex `index`'s height \[m\] and marks it known (perceived maps). An index out of
    /// range is ignored: callers take indices from [`TerrainMap::nearest_vertex`].
    pub fn set_vertex_height(&mut self, index: usize, height: f64) {
        if let Some(h) = self.heights.get_mut(index) {
            *h = height;
            if let Some(known) = self.known.as_mut() {
                known[index] = true;
            }
        }
    }

    /// Marks vertex `index` of a perceived map unobserved again, at fill height `height` \[m\]
    /// (ignored on an exact map or for an index out of range): a ray passed below what it held.
    pub fn forget_vertex(&mut self, index: usize, height: f64) {
        if let (Some(h), Some(known)) = (self.heights.get_mut(index), self.known.as_mut()) {
            *h = height;
            known[index] = false;
        }
    }

    /// Marks vertex `index` of a perceived map as looked at: a ray passed over it or landed at it
    /// (ignored on an exact map or for an index out of range).
    pub fn mark_swept(&mut self, index: usize) {
        if let Some(v) = self.swept.as_mut().and_then(|s| s.get_mut(index)) {
            *v = true;
        }
    }

    /// Takes the looked-at marks of a perceived map out of it (empty on an exact map), for a
    /// fusion that marks many at once; [`TerrainMap::put_swept`] returns them.
    pub(crate) fn take_swept(&mut self) -> Vec<bool> {
        self.swept.as_mut().map(std::mem::take).unwrap_or_default()
    }

    /// Returns the marks [`TerrainMap::take_swept`] took (ignored on an exact map).
    pub(crate) fn put_swept(&mut self, swept: Vec<bool>) {
        if let Some(s) = self.swept.as_mut() {
            *s = swept;
        }
    }

    /// Whether the sensor has looked at `(x, y)` \[m\]: always on an exact map; on a perceived map,
    /// when a ray passed over or landed at the vertex nearest it (never outside the grid). Ground
    /// that is unknown but looked at is a hole's floor or a shadow; unknown and never looked at,
    /// it lies beyond the scan's reach (up a slope that the rays met before it).
    #[must_use]
    pub fn is_swept(&self, x: f64, y: f64) -> bool {
        let Some(swept) = &self.swept else {
            return true;
        };
        self.nearest_vertex(x, y).is_some_and(|i| swept[i])
    }

    /// Writes vertex `index`'s height \[m\] without marking it known: the fill height of an
    /// unobserved vertex of a perceived map (an index out of range is ignored).
    pub fn fill_vertex_height(&mut self, index: usize, height: f64) {
        if let Some(h) = self.heights.get_mut(index) {
            *h = height;
        }
    }

    /// Whether the height at `(x, y)` \[m\] rests on observations: always on an exact map; on a
    /// perceived map, when the three vertices of the triangle under `(x, y)` have been observed
    /// (never outside the grid, where an exact map clamps).
    #[must_use]
    pub fn is_known(&self, x: f64, y: f64) -> bool {
        let Some(known) = &self.known else {
            return true;
        };
        let x_max = self.x_min + self.dx * (self.ncol - 1) as f64;
        let y_max = self.y_min + self.dy * (self.nrow - 1) as f64;
        if !((self.x_min..=x_max).contains(&x) && (self.y_min..=y_max).contains(&y)) {
            return false;
        }
        let (r, c, fu, fv) = self.cell(x, y);
        let k = |rr: usize, cc: usize| known[rr * self.ncol + cc];
        let third = if fu >= fv { k(r, c + 1) } else { k(r + 1, c) };
        k(r, c) && k(r + 1, c + 1) && third
    }

    /// The normal of the least-squares plane through the known vertices of the 5 × 5 block
    /// around the vertex nearest `(x, y)` (None with fewer than 6 of them).
    ///
    /// A perceived map's heights carry the sensor's noise, a few millimetres per vertex after
    /// fusion, and one 2 cm triangle's normal would tilt by 10–20° with it: the friction cone
    /// and the foothold search need the ground's tilt over a foot-sized patch (8 cm), where the
    /// same noise tilts the plane by under 2°. Measured on the rough 30° incline (σ = 2 cm, 5 %
    /// dropout, 40 seeds): 30 climbs with the 5 × 5 block, 22 with 3 × 3 and 22 with 7 × 7.
    fn plane_normal(&self, known: &[bool], x: f64, y: f64) -> Option<Vector3<f64>> {
        const RADIUS: usize = 2;
        // In range after the clamp by the caller: the casts are exact.
        let c0 = (((x - self.x_min) / self.dx).round() as usize).min(self.ncol - 1);
        let r0 = (((y - self.y_min) / self.dy).round() as usize).min(self.nrow - 1);
        let mut a = nalgebra::Matrix3::<f64>::zeros();
        let mut b = Vector3::<f64>::zeros();
        let mut count = 0;
        for r in r0.saturating_sub(RADIUS)..=(r0 + RADIUS).min(self.nrow - 1) {
            for c in c0.saturating_sub(RADIUS)..=(c0 + RADIUS).min(self.ncol - 1) {
                let i = r * self.ncol + c;
                if !known[i] {
                    continue;
                }
                let u = (c as f64 - c0 as f64) * self.dx;
                let v = (r as f64 - r0 as f64) * self.dy;
                let row = Vector3::new(1.0, u, v);
                a += row * row.transpose();
                b += row * self.heights[i];
                count += 1;
            }
        }
        if count < 6 {
            return None;
        }
        let coef = a.try_inverse()? * b;
        Some(Vector3::new(-coef[1], -coef[2], 1.0).normalize())
    }

    /// The cell (row, column) holding the clamped `(x, y)` and the fractions across it.
    fn cell(&self, x: f64, y: f64) -> (usize, usize, f64, f64) {
        let u = (x - self.x_min) / self.dx;
        let v = (y - self.y_min) / self.dy;
        // Truncation is the floor here: u, v ≥ 0 after the clamp.
        let c = (u.floor() as usize).min(self.ncol - 2);
        let r = (v.floor() as usize).min(self.nrow - 2);
        (r, c, u - c as f64, v - r as f64)
    }

    /// Ground height \[m\] and unit surface normal (world frame, z > 0) at `(x, y)` \[m\].
    #[must_use]
    pub fn height_and_normal(&self, x: f64, y: f64) -> (f64, Vector3<f64>) {
        let x_max = self.x_min + self.dx * (self.ncol - 1) as f64;
        let y_max = self.y_min + self.dy * (self.nrow - 1) as f64;
        let (x, y) = (x.clamp(self.x_min, x_max), y.clamp(self.y_min, y_max));
        let (r, c, fu, fv) = self.cell(x, y);
        let h = |rr: usize, cc: usize| self.heights[rr * self.ncol + cc];
        let (h00, h01, h10, h11) = (h(r, c), h(r, c + 1), h(r + 1, c), h(r + 1, c + 1));
        let (sx, sy) = if fu >= fv {
            (h01 - h00, h11 - h01)
        } else {
            (h11 - h10, h10 - h00)
        };
        let mut z = h00 + fu * sx + fv * sy;
        let mut normal = Vector3::new(-sx / self.dx, -sy / self.dy, 1.0).normalize();
        if let Some(known) = &self.known {
            if let Some(n) = self.plane_normal(known, x, y) {
                normal = n;
            }
        }
        for (centre, half) in &self.boxes {
            let covers = (x - centre[0]).abs() <= half[0] + BOX_EDGE_TOLERANCE
                && (y - centre[1]).abs() <= half[1] + BOX_EDGE_TOLERANCE;
            let top = centre[2] + half[2];
            if covers && top >= z {
                z = top;
                normal = Vector3::z();
            }
        }
        (z, normal)
    }

    /// Ground height \[m\] at `(x, y)` \[m\].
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
    fn perceived_grid_keeps_the_extent_and_starts_unknown() {
        let exact = TerrainMap::new(vec![0.0; 6], 2, 3, [-1.0, -0.5], [0.5, 1.0], vec![])
            .expect("valid grid");
        let mut map = exact.unknown_like(0.3, 0.25).expect("small grid");
        // 1 m × 1 m at ≤ 0.3 m: 4 cells of 0.25 m each way.
        assert_eq!(map.shape(), (5, 5));
        assert!(exact.is_known(0.0, 0.0) && !map.is_known(0.0, 0.0));
        assert_eq!(map.height(-0.2, 0.1), 0.25);
        let i = map.nearest_vertex(-0.49, 0.01).expect("inside");
        assert_eq!(i, 2 * 5 + 2);
        map.set_vertex_height(i, 1.0);
        assert!(!map.is_known(-0.4, 0.1), "one vertex of three");
        for (x, y) in [(-0.25, 0.0), (-0.25, 0.25)] {
            let j = map.nearest_vertex(x, y).expect("inside");
            map.set_vertex_height(j, 1.0);
        }
        // The triangle (-0.5, 0) – (-0.25, 0) – (-0.25, 0.25) is known, its neighbour is not.
        assert!(map.is_known(-0.3, 0.05));
        assert!(!map.is_known(-0.45, 0.2));
        assert!(!map.is_known(5.0, 0.0), "outside the grid");
        assert_eq!(map.nearest_vertex(1.0, 0.0), None);
        assert!(matches!(
            TerrainMap::flat().unknown_like(0.02, 0.0),
            Err(Error::InvalidConfig {
                field: "perceived_map.resolution",
                ..
            })
        ));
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
