//! The perceived map: ray hits of a height scan fused into a height grid, one Kalman filter per
//! grid vertex.
//!
//! Each vertex carries a height estimate (in the [`TerrainMap`] the controller plans on, so every
//! height query reads it unchanged) and its variance (here). A hit `z` on a vertex with estimate
//! `h` and variance `P` updates it as the scalar Kalman filter of a constant state observed with
//! noise `σ²` (Fankhauser et al., "Robot-Centric Elevation Mapping with Uncertainty Estimates",
//! CLAWAR 2014, §III-B, the height update without their ray-direction variance):
//! `h ← (σ² h + P z) / (σ² + P)`, `P ← σ² P / (σ² + P)`. Between observations the variance grows
//! by `q² Δt` (a random walk of the map relative to the robot: the sensor's pose drift), so old
//! estimates give way to new ones at the rate the drift makes them wrong rather than freezing.
//! A vertex's first hit sets `h = z`, `P = σ²`.
//!
//! Only the vertex nearest a hit becomes *known*: a splat that marked its neighbours known would
//! mark the vertices just inside a gap as observed at the edge's height, which a foothold search
//! would take for ground. With nearest-vertex marking a vertex is known only where a ray landed
//! within half a cell of it, so a gap bottom hidden behind its edge stays unknown. The scan (3 cm
//! near the feet, 5 cm further, on the 2 cm map) moves with the robot and is jittered at every
//! scan, so the ground the feet reach is known within a few scans.
//!
//! The heights, though, take a small splat, for two measured reasons (the rough 30° incline with
//! σ = 2 cm: 0 of 10 climbs with nearest-vertex heights alone). A hit also updates its known
//! neighbours of the 3 × 3 block around its vertex, with half the weight one cell off and a
//! quarter diagonally: that halves the height noise (the stance logic takes a foot 8 mm above
//! the map for one not down yet) at the price of a 2 cm blur of step edges. And a hit pulls
//! the *fill* height of the unknown vertices within two cells toward it (weight 1/(1 + d²),
//! d in cells), without marking them known: an unknown vertex among known ones then holds
//! about its neighbours' height instead of the prior, which on a slope would be a spike into
//! every triangle it belongs to. Vertices far from every hit keep the prior.
//!
//! **Free space.** A ray also says where the ground is *not*: it passed above the ground along
//! its whole way to the hit. Where it passed more than [`CARVE_TOLERANCE`] (or three standard
//! deviations of the vertex's estimate) below a known vertex's height, that height is wrong,
//! and the vertex is unknown again, at the ray's height
//! (Hornung et al., "OctoMap", Autonomous Robots 2013, clear free space along each beam; here
//! in 2.5-D). This is what keeps a narrow slot on the map: a slot between two stepping stones
//! is too narrow for a slanted ray to reach its floor, so its only hits are on the far stone's
//! face, a few centimetres below the rim, and the splats of the rim's hits and those filled it
//! in as ground 1–3 cm down (measured: the trot's first step onto the stones at level 0.5,
//! chosen safe in that fill, was the fall of 3 of its 5 lost seeds in 20). The last `3 σ` of
//! each ray before its hit is left out, where the range noise may have carried it under the
//! surface. A cleared vertex may be seen again: keeping each ray's height as a lasting ceiling
//! that later hits could not rise above cost the bound a seed in several cells that passed
//! before (rough inclines at 0.25–0.75, stairs at 0.25: 4 of 7 such seeds fell with the
//! ceiling, none without; the cause was not isolated).
//!
//! **Faces.** A hit on a surface steeper than [`FACE_SLOPE_DEG`] (a riser, a stone's side) is
//! left out of the heights ([`face_hits`]: the normal of its neighbouring hits, as a depth
//! camera's point cloud gives one); its ray still carves and sweeps. A height map holds no
//! vertical face, and averaged into the vertices at a riser's foot and top a riser's hits read as
//! a ramp there. **Pinholes.** A lone unknown vertex whose eight neighbours are known and
//! level is made known at their mean (`PerceivedMap::close_pinholes`). Measured together on the
//! stairs at level 0.75 (20 seeds, σ 2 cm): the bound 60 → 95 %, with the foothold search and
//! the swing's apex discounting the map's noise ([`crate::foothold_search`], [`crate::control`]).

use crate::error::{Error, Result};
use crate::terrain::TerrainMap;

#[cfg(test)]
use nalgebra::Vector3;

/// Settings of the perceived map's fusion (see each field for its unit and default).
#[derive(Debug, Clone, PartialEq)]
pub struct PerceivedMapConfig {
    /// Largest grid spacing \[m\], in [0.005, 0.2]; default 0.02 (the scan's spacing near the
    /// feet, fine enough to place a 5 cm gap's edge within a centimetre).
    pub resolution: f64,
    /// Standard deviation of one hit's height that the fusion assumes \[m\], in [1e-4, 0.5];
    /// default 0.02 (the scanner's default range noise, `envs.height_scan`).
    pub measurement_sigma: f64,
    /// Random-walk intensity of the map relative to the robot [m/√s], in [0, 1]: a vertex's
    /// variance grows by its square per second between observations; default 0.003. It also
    /// bounds how well a vertex seen over and over is known (about 3 mm at 5 scans/s and 2 cm
    /// hit noise), so it should be the sensor's drift where there is one, and small otherwise.
    pub process_noise: f64,
    /// Height of the vertices not observed yet \[m\], |h| ≤ 1000; default 0. The controller's
    /// callers set it to the ground under the start pose (what the standing feet touch); from
    /// the first scan on, the prior follows the median height of each scan's hits.
    pub prior_height: f64,
}

impl Default for PerceivedMapConfig {
    fn default() -> Self {
        Self {
            resolution: 0.02,
            measurement_sigma: 0.02,
            process_noise: 0.003,
            prior_height: 0.0,
        }
    }
}

impl PerceivedMapConfig {
    /// Checks every field.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the first field out of range (`perceived_map.*`).
    pub fn validate(&self) -> Result<()> {
        let checks: [(&'static str, f64, f64, f64); 4] = [
            ("perceived_map.resolution", self.resolution, 0.005, 0.2),
            (
                "perceived_map.measurement_sigma",
                self.measurement_sigma,
                1e-4,
                0.5,
            ),
            ("perceived_map.process_noise", self.process_noise, 0.0, 1.0),
            ("perceived_map.prior_height", self.prior_height, -1e3, 1e3),
        ];
        crate::error::check_ranges(&checks)
    }
}

/// What one fusion did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FusionStats {
    /// Hits fused into a vertex.
    pub fused: usize,
    /// Rows without a hit (NaN).
    pub misses: usize,
    /// Hits outside the grid.
    pub outside: usize,
    /// Hits on a face steeper than [`FACE_SLOPE_DEG`] (a riser, a stone's side), left out of
    /// the heights ([`face_hits`]).
    pub faces: usize,
}

/// The fusion state of a perceived [`TerrainMap`]: per vertex the variance of its height and
/// when it was last updated. `f32` halves the memory (16 robots on the 28 m × 4 m course at 2 cm
/// hold 4.5 M vertices); its 7 digits are far finer than the sensor.
#[derive(Debug, Clone)]
pub struct PerceivedMap {
    config: PerceivedMapConfig,
    /// Variance of each vertex's height [m²]; infinite while unknown.
    variance: Vec<f32>,
    /// Time of each vertex's last update [s].
    stamp: Vec<f32>,
    /// Of each unknown vertex: the weight of the nearby hits its fill height averages.
    fill_weight: Vec<f32>,
    /// The height of the vertices no hit has come near [m] ([`PerceivedMap::follow_ground`]).
    prior: f64,
}

/// Fewest hits in a scan for its median to move the prior.
const MIN_HITS_FOR_PRIOR: usize = 50;
/// The prior is rewritten (every unseen vertex) only when the ground has moved this much [m].
const PRIOR_STEP: f64 = 0.02;

/// Largest height difference [m] across which a hit spreads to a neighbouring vertex: five
/// times the default range noise, far above a 30° slope's 1.6 cm over a cell's diagonal, far
/// below a gap's or a stone's edge.
const SPLAT_GATE: f64 = 0.1;
/// How far below a vertex's height \[m\] a ray must pass for the vertex to be wrong, at least:
/// above a well-seen vertex's noise (a few millimetres) and a 30° slope's rise across the 1 cm
/// between the ray's samples and the vertex, below a slot's fill (module docs). A vertex seen
/// less needs three standard deviations of its estimate: with 2 cm alone, vertices of the rough
/// 30° incline seen once or twice were cleared, and the trot climbed it in 13 of 20 trials on
/// the perceived map (σ 2 cm, 5 % dropout) against 17 without free space.
pub const CARVE_TOLERANCE: f64 = 0.02;
/// Horizontal length of each ray [m], back from its hit, over which free space is carved: a
/// stepping-stone slot or a gap's near part, not the whole way to the sensor (the ray is high
/// above the ground there, and the cost grows with the length).
const CARVE_LENGTH: f64 = 0.3;

/// Steepest surface \[deg\] whose hits are fused: a height map holds no vertical face, and a
/// riser's hits, all within a centimetre or two of its foot, averaged into the vertices at
/// its foot and top read as a 4–10 cm ramp there, which the splat's gate and the carve then
/// turn into unknown vertices: the foothold search lost the last 4–6 cm of every tread and
/// the first of the next (stairs at level 0.75, noise-free scan). Steeper than the friction
/// cone holds (31° at μ 0.6) and than any slope of the courses' inclines (30°) with the
/// normal's noise on top.
pub const FACE_SLOPE_DEG: f64 = 60.0;
/// Radius [m] of the neighbourhood whose hits give a hit's surface normal: two of the scan's
/// far spacings (5 cm), so that a face's hits, a few centimetres apart up the face, have
/// neighbours, and under the range noise (2 cm) the normal of level ground stays within a
/// few degrees of vertical.
const FACE_NEIGHBOURHOOD: f64 = 0.08;
/// Fewest hits (the hit itself included) to estimate a normal; a hit with fewer is fused.
const FACE_MIN_HITS: usize = 5;

/// Which of `points` lie on a face steeper than [`FACE_SLOPE_DEG`]: the normal of the hits
/// within `FACE_NEIGHBOURHOOD` (0.08 m) of each (the eigenvector of their covariance with the least
/// spread, as a depth camera's point cloud gives normals) leans further than that from the
/// vertical. Rows with a NaN (misses) are never faces.
#[must_use]
pub fn face_hits(points: &[[f64; 3]]) -> Vec<bool> {
    use std::collections::HashMap;
    let cell = |p: &[f64; 3]| {
        (
            (p[0] / FACE_NEIGHBOURHOOD).floor() as i64,
            (p[1] / FACE_NEIGHBOURHOOD).floor() as i64,
        )
    };
    let finite = |p: &[f64; 3]| p.iter().all(|v| v.is_finite());
    let mut bins: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    for (i, p) in points.iter().enumerate().filter(|(_, p)| finite(p)) {
        bins.entry(cell(p)).or_default().push(i);
    }
    let cos_max = FACE_SLOPE_DEG.to_radians().cos();
    let r2 = FACE_NEIGHBOURHOOD * FACE_NEIGHBOURHOOD;
    let mut near = Vec::new();
    points
        .iter()
        .map(|p| {
            if !finite(p) {
                return false;
            }
            let (cx, cy) = cell(p);
            near.clear();
            for dx in -1..=1 {
                for dy in -1..=1 {
                    let Some(bin) = bins.get(&(cx + dx, cy + dy)) else {
                        continue;
                    };
                    near.extend(
                        bin.iter()
                            .map(|&j| points[j])
                            .filter(|q| (0..3).map(|k| (q[k] - p[k]).powi(2)).sum::<f64>() <= r2),
                    );
                }
            }
            if near.len() < FACE_MIN_HITS {
                return false;
            }
            let n = near.len() as f64;
            let mean = near
                .iter()
                .fold([0.0; 3], |m, q| [m[0] + q[0], m[1] + q[1], m[2] + q[2]]);
            let mean = nalgebra::Vector3::new(mean[0] / n, mean[1] / n, mean[2] / n);
            let cov = near.iter().fold(nalgebra::Matrix3::zeros(), |c, q| {
                let d = nalgebra::Vector3::new(q[0], q[1], q[2]) - mean;
                c + d * d.transpose()
            });
            let eigen = nalgebra::SymmetricEigen::new(cov);
            let least = eigen.eigenvalues.imin();
            eigen.eigenvectors.column(least)[2].abs() < cos_max
        })
        .collect()
}

/// Largest spread [m] of an unknown vertex's eight neighbours' heights for the vertex to be
/// made known at their mean ([`PerceivedMap::close_pinholes`]): the foothold search's edge
/// height (3 cm), so that it closes nothing the search would call an edge.
const PINHOLE_SPREAD: f64 = 0.03;

/// Radius [vertices] within which a hit fills the heights of unknown vertices.
const FILL_RADIUS: usize = 2;
/// The largest weight a fill height keeps, so that later hits still move it (the robot walks
/// toward what it saw from afar).
const FILL_WEIGHT_CAP: f64 = 4.0;

impl PerceivedMap {
    /// An empty map over `exact`'s x/y extent: the fusion state and the grid it writes, every
    /// vertex unknown at the prior height.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for an invalid configuration or a grid too large
    /// ([`TerrainMap::unknown_like`]).
    pub fn new(config: PerceivedMapConfig, exact: &TerrainMap) -> Result<(Self, TerrainMap)> {
        config.validate()?;
        let grid = exact.unknown_like(config.resolution, config.prior_height)?;
        let prior = config.prior_height;
        let (nrow, ncol) = grid.shape();
        let state = Self {
            config,
            variance: vec![f32::INFINITY; nrow * ncol],
            stamp: vec![0.0; nrow * ncol],
            fill_weight: vec![0.0; nrow * ncol],
            prior,
        };
        Ok((state, grid))
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &PerceivedMapConfig {
        &self.config
    }

    /// Moves the prior, the height of the vertices no hit has come near, to the median of this
    /// scan's hits (`heights`, reordered): the ground around the robot now.
    ///
    /// The start pose's ground would do on level courses, but the map's unseen parts are then
    /// metres off once the robot has climbed: on the 30° incline the plateau beyond the crest,
    /// seen only from the crest, sat 2.3 m below it until then, and the torso reference and
    /// the foothold normals near the crest read that cliff (4 of 20 climbs fell there).
    fn follow_ground(&mut self, map: &mut TerrainMap, heights: &mut [f64]) {
        if heights.len() < MIN_HITS_FOR_PRIOR {
            return;
        }
        let mid = heights.len() / 2;
        let (_, &mut median, _) = heights.select_nth_unstable_by(mid, f64::total_cmp);
        if (median - self.prior).abs() < PRIOR_STEP {
            return;
        }
        self.prior = median;
        for (j, (&var, &fill)) in self.variance.iter().zip(&self.fill_weight).enumerate() {
            if var.is_infinite() && fill == 0.0 {
                map.fill_vertex_height(j, median);
            }
        }
    }

    /// One Kalman update of vertex `j` with a hit at height `z` [m] of variance `r` [m²].
    fn update(&mut self, map: &mut TerrainMap, j: usize, z: f64, r: f64, q: f64, time: f64) {
        let prior_var = f64::from(self.variance[j]);
        let (h, var) = if prior_var.is_finite() {
            let elapsed = (time - f64::from(self.stamp[j])).max(0.0);
            let p_var = prior_var + q * elapsed;
            let h = map.heights()[j];
            ((r * h + p_var * z) / (r + p_var), r * p_var / (r + p_var))
        } else {
            (z, r)
        };
        map.set_vertex_height(j, h);
        // Rounded to f32 for storage: a variance of (2 cm)² keeps 7 digits.
        self.variance[j] = var as f32;
        self.stamp[j] = time as f32;
    }

    /// Variance of vertex `index`'s height \[m²\] (infinite while unknown; None out of range).
    #[must_use]
    pub fn variance(&self, index: usize) -> Option<f64> {
        self.variance.get(index).map(|&v| f64::from(v))
    }

    /// Fuses world-frame ray hits `points` \[m\] taken at time `time` \[s\] into `map` (the grid
    /// [`PerceivedMap::new`] returned). A row with a NaN is a ray that hit nothing and is
    /// skipped; hits outside the grid are skipped. With the sensor's `origin` [m, world] the
    /// free space along each ray is carved too (module docs).
    ///
    /// # Errors
    /// [`Error::NonFinite`] (`points`) for an infinite coordinate or a non-finite `time`;
    /// [`Error::Shape`] when `map` is not this state's grid. Nothing is fused on an error.
    pub fn fuse(
        &mut self,
        map: &mut TerrainMap,
        points: &[[f64; 3]],
        origin: Option<[f64; 3]>,
        time: f64,
    ) -> Result<FusionStats> {
        crate::error::check_finite("perceive.time", &[time])?;
        if let Some(o) = origin {
            crate::error::check_finite("perceive.origin", &o)?;
        }
        let (nrow, ncol) = map.shape();
        if nrow * ncol != self.variance.len() || !map.is_perceived() {
            return Err(Error::Shape {
                name: "perceived_map.grid",
                expected: self.variance.len(),
                got: nrow * ncol,
            });
        }
        if let Some((i, j)) = points
            .iter()
            .enumerate()
            .find_map(|(i, p)| p.iter().position(|v| v.is_infinite()).map(|j| (i, j)))
        {
            return Err(Error::NonFinite {
                name: "points",
                index: 3 * i + j,
                value: points[i][j],
            });
        }
        let r = self.config.measurement_sigma.powi(2);
        let q = self.config.process_noise.powi(2);
        let mut stats = FusionStats::default();
        let mut heights_seen = Vec::with_capacity(points.len());
        let faces = face_hits(points);
        for (p, &face) in points.iter().zip(&faces) {
            if p.iter().any(|v| v.is_nan()) {
                stats.misses += 1;
                continue;
            }
            if face {
                // Its ray still carves and sweeps (below): it passed above the ground.
                stats.faces += 1;
                continue;
            }
            let Some(index) = map.nearest_vertex(p[0], p[1]) else {
                stats.outside += 1;
                continue;
            };
            let (r0, c0) = (index / ncol, index % ncol);
            // The corners of the grid cell the hit lies in (the nearest vertex is one of them).
            let (u, v) = map.cell_coordinates(p[0], p[1]);
            let (row0, col0) = (v.floor() as i64, u.floor() as i64);
            let corner = |rr: usize, cc: usize| {
                (0..=1).contains(&(rr as i64 - row0)) && (0..=1).contains(&(cc as i64 - col0))
            };
            let rows = r0.saturating_sub(FILL_RADIUS)..=(r0 + FILL_RADIUS).min(nrow - 1);
            for rr in rows {
                let cols = c0.saturating_sub(FILL_RADIUS)..=(c0 + FILL_RADIUS).min(ncol - 1);
                for cc in cols {
                    let j = rr * ncol + cc;
                    let d2 = (rr.abs_diff(r0).pow(2) + cc.abs_diff(c0).pow(2)) as f64;
                    let known = self.variance[j].is_finite();
                    if j == index {
                        self.update(map, j, p[2], r, q, time);
                    } else if (known || corner(rr, cc))
                        && d2 <= 2.0
                        && (!known || (p[2] - map.heights()[j]).abs() <= SPLAT_GATE)
                    {
                        // The 3 × 3 splat: a hit one cell off counts with half the weight
                        // (twice the variance), one diagonal cell off with a quarter. It also
                        // makes the other corners of the hit's own cell known: with the rays
                        // 3 cm apart and the vertices 2 cm, the nearest vertex alone left a
                        // third of the triangles unseen after a scan, and the foothold search
                        // refuses unseen ground (gaps at 0.5 on the perceived map: 60 % of 10
                        // seeds for the trot and none for the bound with the nearest vertex
                        // alone, 100 % for both with the corners). The price: a hit marks a
                        // vertex up to a cell's diagonal (2.8 cm) away, so a slot narrower
                        // than about three cells (a 7 cm gap between a landing and a stone)
                        // can vanish from the map. A hit does not spread to a known neighbour
                        // more than `SPLAT_GATE` off: that is an edge, and across it the splat
                        // would pull a gap's floor up to its rim.
                        self.update(map, j, p[2], r * 2.0 * d2, q, time);
                    } else if !known {
                        // Fill only: the height moves toward nearby hits, the vertex stays
                        // unknown.
                        let w = 1.0 / (1.0 + d2);
                        let total = f64::from(self.fill_weight[j]);
                        let h = map.heights()[j];
                        map.fill_vertex_height(j, (total * h + w * p[2]) / (total + w));
                        self.fill_weight[j] = (total + w).min(FILL_WEIGHT_CAP) as f32;
                    }
                }
            }
            stats.fused += 1;
            heights_seen.push(p[2]);
        }
        if let Some(origin) = origin {
            for p in points.iter().filter(|p| p.iter().all(|v| v.is_finite())) {
                self.carve(map, origin, *p);
                sweep(map, origin, *p);
            }
        }
        self.close_pinholes(map, points);
        self.follow_ground(map, &mut heights_seen);
        Ok(stats)
    }

    /// Makes known every unknown vertex within this scan's hits whose eight neighbours are all
    /// known and agree within [`PINHOLE_SPREAD`], at their mean height: one unseen vertex
    /// among seen level ground is no hole a foot could fall into (a gap or a slot is at least
    /// a line of them), but the foothold search refuses every spot whose 7.5 cm disc touches
    /// one, and at 1–2 % of a tread's vertices that left a bound's front foot no safe spot on
    /// a 29.5 cm stair tread (stairs at level 0.75).
    fn close_pinholes(&mut self, map: &mut TerrainMap, points: &[[f64; 3]]) {
        let finite = points.iter().filter(|p| p.iter().all(|v| v.is_finite()));
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in finite {
            lo = [lo[0].min(p[0]), lo[1].min(p[1])];
            hi = [hi[0].max(p[0]), hi[1].max(p[1])];
        }
        if lo[0] > hi[0] {
            return;
        }
        let (nrow, ncol) = map.shape();
        let (u0, v0) = map.cell_coordinates(lo[0], lo[1]);
        let (u1, v1) = map.cell_coordinates(hi[0], hi[1]);
        let clamp = |x: f64, n: usize| (x.max(1.0) as usize).min(n.saturating_sub(2));
        let (c0, c1) = (clamp(u0.floor(), ncol), clamp(u1.ceil(), ncol));
        let (r0, r1) = (clamp(v0.floor(), nrow), clamp(v1.ceil(), nrow));
        for r in r0..=r1 {
            for c in c0..=c1 {
                let j = r * ncol + c;
                if self.variance[j].is_finite() {
                    continue;
                }
                let neighbours = [
                    j - ncol - 1,
                    j - ncol,
                    j - ncol + 1,
                    j - 1,
                    j + 1,
                    j + ncol - 1,
                    j + ncol,
                    j + ncol + 1,
                ];
                if neighbours.iter().any(|&k| self.variance[k].is_infinite()) {
                    continue;
                }
                let heights = neighbours.map(|k| map.heights()[k]);
                let (min, max) = heights
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &h| {
                        (a.min(h), b.max(h))
                    });
                if max - min > PINHOLE_SPREAD {
                    continue;
                }
                let variance = neighbours
                    .iter()
                    .map(|&k| self.variance[k])
                    .fold(0.0_f32, f32::max);
                map.set_vertex_height(j, heights.iter().sum::<f64>() / 8.0);
                self.variance[j] = variance;
                self.fill_weight[j] = 0.0;
            }
        }
    }

    /// The free space along the ray from `origin` to its hit `hit` (module docs): every known
    /// vertex it passes within half a cell of, on its last [`CARVE_LENGTH`] but for the last
    /// `3 σ` before the hit, and more than [`CARVE_TOLERANCE`] below the height of, is unknown
    /// again at the ray's height.
    fn carve(&mut self, map: &mut TerrainMap, origin: [f64; 3], hit: [f64; 3]) {
        let d = [hit[0] - origin[0], hit[1] - origin[1], hit[2] - origin[2]];
        let length = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let horizontal = d[0].hypot(d[1]);
        if length <= 0.0 || horizontal <= 0.0 {
            return;
        }
        // Parameter t along the ray: 1 at the hit, 0 at the origin.
        let t_last = 1.0 - 3.0 * self.config.measurement_sigma / length;
        let t_first = 1.0 - CARVE_LENGTH / horizontal;
        let step = 0.5 * self.config.resolution / horizontal;
        let mut t = t_last;
        while t >= t_first.max(0.0) {
            let (x, y, z) = (
                origin[0] + t * d[0],
                origin[1] + t * d[1],
                origin[2] + t * d[2],
            );
            t -= step;
            let Some(j) = map.nearest_vertex(x, y) else {
                continue;
            };
            // A vertex seen only a few times may sit centimetres off: a slanted ray's range
            // noise moves its hit sideways, so on a slope it lands at another height.
            let sigma = f64::from(self.variance[j]).sqrt();
            if sigma.is_finite() && map.heights()[j] > z + CARVE_TOLERANCE.max(3.0 * sigma) {
                map.forget_vertex(j, z);
                self.variance[j] = f32::INFINITY;
                self.fill_weight[j] = 0.0;
            }
        }
    }
}

/// Marks every vertex the ray from `origin` to its hit `hit` passes over, and the hit's, as looked
/// at ([`TerrainMap::is_swept`]): ground there that is still unknown was hidden (a hole's floor,
/// a shadow), not out of the sensor's reach.
fn sweep(map: &mut TerrainMap, origin: [f64; 3], hit: [f64; 3]) {
    let (dx, dy) = (hit[0] - origin[0], hit[1] - origin[1]);
    let (sx, sy) = map.spacing();
    let steps = (dx.abs() / sx).max(dy.abs() / sy).ceil() * 2.0;
    // At most half a cell per step along either axis, so no vertex the ray passes near is
    // skipped; a ray straight down takes one step.
    let steps = steps.clamp(1.0, 1e5) as usize;
    for k in 0..=steps {
        let t = k as f64 / steps as f64;
        if let Some(j) = map.nearest_vertex(origin[0] + t * dx, origin[1] + t * dy) {
            map.mark_swept(j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic normal sampler (Box–Muller on a 64-bit LCG), to keep the tests free
    /// of a random-number dependency.
    struct Noise(u64);
    impl Noise {
        fn uniform(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        fn normal(&mut self, sigma: f64) -> f64 {
            let (u1, u2) = (self.uniform(), self.uniform());
            sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        }
    }

    /// A 2 m × 1 m exact map (its extent is all the perceived map takes from it).
    fn extent() -> TerrainMap {
        TerrainMap::new(vec![0.0; 4], 2, 2, [0.0, 0.0], [2.0, 1.0], vec![]).expect("grid")
    }

    /// Scans of `ground` at 1 cm spacing over x in [x0, x1], y in [0.2, 0.8], with noise σ.
    fn scan(
        ground: impl Fn(f64) -> f64,
        x0: f64,
        x1: f64,
        noise: &mut Noise,
        sigma: f64,
    ) -> Vec<[f64; 3]> {
        let mut points = Vec::new();
        let mut x = x0;
        while x <= x1 {
            let mut y = 0.2;
            while y <= 0.8 {
                // A ray that lands off a vertex: jittered by up to half the 1 cm spacing.
                let (jx, jy) = (
                    0.01 * (noise.uniform() - 0.5),
                    0.01 * (noise.uniform() - 0.5),
                );
                points.push([x + jx, y + jy, ground(x + jx) + noise.normal(sigma)]);
                y += 0.01;
            }
            x += 0.01;
        }
        points
    }

    fn fused_error(
        ground: impl Fn(f64) -> f64 + Copy,
        sigma: f64,
        scans: usize,
        skip_edge: Option<f64>,
    ) -> f64 {
        let config = PerceivedMapConfig {
            measurement_sigma: sigma,
            ..PerceivedMapConfig::default()
        };
        let (mut state, mut map) = PerceivedMap::new(config, &extent()).expect("map");
        let mut noise = Noise(7);
        for k in 0..scans {
            let points = scan(ground, 0.3, 1.7, &mut noise, sigma);
            state
                .fuse(&mut map, &points, None, 0.1 * k as f64)
                .expect("fused");
        }
        // The worst error over the scanned vertices (their cells known), away from an edge.
        let mut worst: f64 = 0.0;
        let mut x = 0.31;
        while x < 1.66 {
            let mut y = 0.21;
            while y < 0.79 {
                let near_edge = skip_edge.is_some_and(|e| (x - e).abs() < 0.03);
                assert!(map.is_known(x, y), "({x}, {y}) was scanned");
                if !near_edge {
                    worst = worst.max((map.height(x, y) - ground(x)).abs());
                }
                y += 0.037;
            }
            x += 0.037;
        }
        worst
    }

    #[test]
    fn converges_on_flat_ground_under_noise() {
        let ground = |_x: f64| 0.1;
        // One noisy scan: about σ; 20 scans average it down (σ/√n per vertex, a worst case over
        // a few hundred queries of about 3–4 times that).
        let one = fused_error(ground, 0.02, 1, None);
        let many = fused_error(ground, 0.02, 20, None);
        assert!(one < 0.1, "one scan: {one}");
        assert!(many < 0.02, "20 scans: {many}");
        assert!(many < one);
        assert!(
            fused_error(ground, 0.0001, 1, None) < 1e-3,
            "noise-free hits are exact"
        );
    }

    #[test]
    fn converges_on_a_step_under_noise() {
        // A 15 cm step up at x = 1.0.
        let ground = |x: f64| if x < 1.0 { 0.0 } else { 0.15 };
        let err = fused_error(ground, 0.02, 20, Some(1.0));
        assert!(err < 0.02, "away from the edge: {err}");
    }

    #[test]
    fn unobserved_vertices_stay_unknown_at_the_prior() {
        let config = PerceivedMapConfig {
            prior_height: 0.3,
            ..PerceivedMapConfig::default()
        };
        let (mut state, mut map) = PerceivedMap::new(config, &extent()).expect("map");
        // A gap between x = 1.0 and 1.2 whose bottom no ray reached: hits on both sides only.
        let mut noise = Noise(3);
        let mut points = scan(|_| 0.0, 0.5, 0.99, &mut noise, 0.01);
        points.extend(scan(|_| 0.0, 1.21, 1.5, &mut noise, 0.01));
        points.push([f64::NAN, f64::NAN, f64::NAN]);
        points.push([5.0, 0.5, 0.0]);
        let stats = state.fuse(&mut map, &points, None, 0.0).expect("fused");
        assert_eq!((stats.misses, stats.outside), (1, 1));
        for x in [1.04, 1.1, 1.16] {
            assert!(!map.is_known(x, 0.5), "gap bottom at x = {x}");
            let i = map.nearest_vertex(x, 0.5).expect("inside");
            assert_eq!(state.variance(i), Some(f64::INFINITY));
        }
        // Two cells from every hit: filled toward them (not known); further: the prior, which
        // has followed the hits' median from the start pose's 0.3 m.
        let near = map.nearest_vertex(1.02, 0.5).expect("inside");
        assert!(
            map.heights()[near].abs() < 0.05,
            "filled toward the edge's height"
        );
        let far = map.nearest_vertex(1.1, 0.5).expect("inside");
        assert!(map.heights()[far].abs() < 0.005, "the prior now");
        assert_eq!(
            map.heights()[far],
            map.height(0.1, 0.1),
            "one prior for the unseen"
        );
        assert!(map.is_known(0.9, 0.5) && map.is_known(1.3, 0.5));
        assert!(!map.is_known(0.1, 0.5), "never scanned");
    }

    #[test]
    fn normals_come_from_a_foot_sized_patch() {
        // A 20° plane along x, hits with 2 cm noise.
        let slope = 20f64.to_radians().tan();
        let ground = move |x: f64| slope * x;
        let config = PerceivedMapConfig::default();
        let (mut state, mut map) = PerceivedMap::new(config, &extent()).expect("map");
        let mut noise = Noise(5);
        for k in 0..10 {
            let points = scan(ground, 0.3, 1.7, &mut noise, 0.02);
            state
                .fuse(&mut map, &points, None, 0.2 * k as f64)
                .expect("fused");
        }
        let truth = Vector3::new(-slope, 0.0, 1.0).normalize();
        let mut worst: f64 = 0.0;
        for i in 0..40 {
            let (x, y) = (0.4 + 0.03 * i as f64, 0.3 + 0.01 * i as f64);
            let (_, n) = map.height_and_normal(x, y);
            worst = worst.max(n.angle(&truth).to_degrees());
        }
        assert!(worst < 4.0, "worst normal error {worst}°");
    }

    /// Rays from `origin` to the points of `ground` at 1 cm over x in [x0, x1], y in
    /// [0.3, 0.7], with range noise σ along each ray (a slanted ray's noise moves its hit
    /// sideways as well as down).
    fn rays(
        ground: impl Fn(f64) -> f64,
        origin: [f64; 3],
        (x0, x1): (f64, f64),
        noise: &mut Noise,
        sigma: f64,
    ) -> Vec<[f64; 3]> {
        let mut points = Vec::new();
        let mut x = x0;
        while x <= x1 {
            let mut y = 0.3;
            while y <= 0.7 {
                let p = [x, y, ground(x)];
                let d = [p[0] - origin[0], p[1] - origin[1], p[2] - origin[2]];
                let n = noise.normal(sigma) / (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                points.push([p[0] + n * d[0], p[1] + n * d[1], p[2] + n * d[2]]);
                y += 0.01;
            }
            x += 0.01;
        }
        points
    }

    /// Rays from `origin` through the points of the level plane z = 0 `spacing` apart over x
    /// in [x0, x1], y in [0.3, 0.7], each jittered within its cell as the scan's are, to where
    /// they meet `ground` (a riser is met on its face), with range noise σ along each ray.
    fn rays_onto(
        ground: impl Fn(f64) -> f64,
        origin: [f64; 3],
        (x0, x1): (f64, f64),
        spacing: f64,
        noise: &mut Noise,
        sigma: f64,
    ) -> Vec<[f64; 3]> {
        let mut points = Vec::new();
        let at = |d: [f64; 3], t: f64| {
            [
                origin[0] + t * d[0],
                origin[1] + t * d[1],
                origin[2] + t * d[2],
            ]
        };
        let mut x = x0;
        while x <= x1 {
            let mut y = 0.3;
            while y <= 0.7 {
                let (jx, jy) = (noise.uniform() - 0.5, noise.uniform() - 0.5);
                let d = [
                    x + spacing * jx - origin[0],
                    y + spacing * jy - origin[1],
                    -origin[2],
                ];
                // Bisect for the first t where the ray is under the ground (it is above at 0
                // and under at 1 for ground at or above z = 0).
                let (mut lo, mut hi) = (0.0, 1.0);
                let mut t = 0.0;
                while t < 1.0 {
                    let p = at(d, t);
                    if p[2] <= ground(p[0]) {
                        break;
                    }
                    lo = t;
                    t += 0.01;
                }
                hi = t.min(hi);
                for _ in 0..40 {
                    let mid = 0.5 * (lo + hi);
                    let p = at(d, mid);
                    if p[2] <= ground(p[0]) {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                }
                let length = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                points.push(at(d, hi + noise.normal(sigma) / length));
                y += spacing;
            }
            x += spacing;
        }
        points
    }

    #[test]
    fn a_risers_hits_are_left_out_of_the_heights() {
        // A 20 cm riser at x = 1, seen from 0.8 m up and 0.8 m back, under 2 cm range noise.
        let step = |x: f64| if x < 1.0 { 0.0 } else { 0.2 };
        let origin = [0.2, 0.5, 0.8];
        let mut noise = Noise(13);
        let (mut state, mut map) =
            PerceivedMap::new(PerceivedMapConfig::default(), &extent()).expect("map");
        let (mut on_face, mut face_as_face, mut level, mut level_as_face) = (0, 0, 0, 0);
        for k in 0..30 {
            let points = rays_onto(step, origin, (0.5, 1.6), 0.05, &mut noise, 0.02);
            let faces = face_hits(&points);
            for (p, &face) in points.iter().zip(&faces) {
                if (0.04..0.16).contains(&p[2]) && (p[0] - 1.0).abs() < 0.03 {
                    on_face += 1;
                    face_as_face += usize::from(face);
                } else if (p[0] - 1.0).abs() > 0.1 {
                    level += 1;
                    level_as_face += usize::from(face);
                }
            }
            state
                .fuse(&mut map, &points, Some(origin), 0.2 * f64::from(k))
                .expect("fused");
        }
        // Measured: 687 of 716 face hits found, 36 of 2 883 level ones taken for faces.
        assert!(
            face_as_face * 10 >= on_face * 9,
            "{face_as_face} of {on_face} face hits"
        );
        assert!(
            level_as_face * 50 <= level,
            "{level_as_face} of {level} level hits"
        );
        // The treads read as treads up to a vertex from the riser (2 cm): no ramp before it
        // (with the riser's hits fused, the vertex 2 cm before it read 5.9 cm), no dip behind it
        // beyond the splat's blur.
        let treads = (0..6).map(|i| (0.88 + 0.02 * f64::from(i), 0.0));
        for (x, want) in treads.chain((0..5).map(|i| (1.04 + 0.02 * f64::from(i), 0.2))) {
            let h = map.height(x, 0.5);
            assert!(
                map.is_known(x, 0.5) && (h - want).abs() < 0.012,
                "x {x}: {h}"
            );
        }
    }

    #[test]
    fn faces_are_told_from_level_ground_and_slopes() {
        // Noise-free points 3 cm apart: a vertical wall, a 30° slope, level ground.
        let grid = |f: &dyn Fn(f64, f64) -> [f64; 3]| -> Vec<[f64; 3]> {
            (0..8)
                .flat_map(|i| (0..8).map(move |j| (0.03 * f64::from(i), 0.03 * f64::from(j))))
                .map(|(a, b)| f(a, b))
                .collect()
        };
        let slope = 30f64.to_radians().tan();
        let wall = face_hits(&grid(&|a, b| [1.0, b, a]));
        let incline = face_hits(&grid(&|a, b| [a, b, slope * a]));
        let level = face_hits(&grid(&|a, b| [a, b, 0.1]));
        assert!(wall.iter().all(|&f| f));
        assert!(incline.iter().chain(&level).all(|&f| !f));
        // Too few neighbours to tell, and misses, are never faces.
        assert_eq!(
            face_hits(&[[0.0, 0.0, 0.0], [0.0, 0.0, 0.05], [f64::NAN; 3]]),
            [false; 3]
        );
    }

    #[test]
    fn a_lone_unseen_vertex_among_level_ground_is_closed_but_not_an_unseen_line() {
        let (mut state, mut map) =
            PerceivedMap::new(PerceivedMapConfig::default(), &extent()).expect("map");
        let hits = |x0: f64, x1: f64| -> Vec<[f64; 3]> {
            let n = ((x1 - x0) / 0.01).round() as i32;
            (0..=n)
                .flat_map(|i| {
                    (0..=20)
                        .map(move |j| [x0 + 0.01 * f64::from(i), 0.4 + 0.01 * f64::from(j), 0.05])
                })
                .collect()
        };
        state
            .fuse(&mut map, &hits(0.9, 1.1), None, 0.0)
            .expect("fused");
        // Unseen again: the vertex at (1.0, 0.5), and the line x = 1.06 (as a carve leaves them).
        let mut forget = |x: f64, y: f64| {
            let j = map.nearest_vertex(x, y).expect("inside");
            map.forget_vertex(j, 0.0);
            state.variance[j] = f32::INFINITY;
        };
        forget(1.0, 0.5);
        for j in 0..=10 {
            forget(1.06, 0.4 + 0.02 * f64::from(j));
        }
        assert!(!map.is_known(1.0, 0.5) && !map.is_known(1.06, 0.5));
        // A scan whose hits span both but touch neither.
        let mut far = hits(0.9, 0.92);
        far.extend(hits(1.1, 1.1));
        state.fuse(&mut map, &far, None, 0.1).expect("fused");
        let j = map.nearest_vertex(1.0, 0.5).expect("inside");
        assert!(
            state.variance(j).is_some_and(f64::is_finite),
            "a pinhole is closed"
        );
        assert!((map.heights()[j] - 0.05).abs() < 1e-9);
        let j = map.nearest_vertex(1.06, 0.5).expect("inside");
        assert!(
            state.variance(j).is_some_and(f64::is_infinite),
            "a line stays unseen"
        );
    }

    #[test]
    fn free_space_clears_a_slot_filled_in_as_ground() {
        // A slot from x = 1.0 to 1.1 whose vertices were filled in 1.5 cm down (what the
        // splats of its rims' and far wall's hits leave), then rays from a sensor 0.85 m up and
        // 0.7 m back that enter it at its near rim and hit its far wall 12 cm down.
        let (mut state, mut map) =
            PerceivedMap::new(PerceivedMapConfig::default(), &extent()).expect("map");
        let fill: Vec<[f64; 3]> = (0..=5)
            .flat_map(|i| {
                (0..=20)
                    .map(move |j| [1.0 + 0.02 * f64::from(i), 0.4 + 0.01 * f64::from(j), -0.015])
            })
            .collect();
        state.fuse(&mut map, &fill, None, 0.0).expect("fused");
        assert!(map.is_known(1.05, 0.5));
        let origin = [0.3, 0.5, 0.85];
        let wall: Vec<[f64; 3]> = (0..=20)
            .map(|j| {
                let y = 0.4 + 0.01 * f64::from(j);
                // The ray through the rim (1.0, y, 0) meets the wall x = 1.1 at z = -0.85/7.
                [1.1, y, -0.85 / 7.0]
            })
            .collect();
        let mut without = map.clone();
        let mut state_without = state.clone();
        state_without
            .fuse(&mut without, &wall, None, 0.1)
            .expect("fused");
        assert!(without.is_known(1.05, 0.5), "no origin: nothing carved");
        state
            .fuse(&mut map, &wall, Some(origin), 0.1)
            .expect("fused");
        for x in [1.045, 1.055] {
            for y in [0.45, 0.5, 0.55] {
                assert!(
                    !map.is_known(x, y),
                    "({x}, {y}): a ray passed below its fill"
                );
            }
        }
    }

    #[test]
    fn free_space_leaves_seen_ground_known() {
        // Level ground and a 30° ramp, scanned with slanted rays and 2 cm range noise: no ray
        // passes far enough below the fused heights to clear a vertex.
        for (ground, name) in [
            (Box::new(|_: f64| 0.0) as Box<dyn Fn(f64) -> f64>, "level"),
            (Box::new(|x: f64| (x - 0.6).max(0.0) * 0.577), "30° ramp"),
        ] {
            let (mut state, mut map) =
                PerceivedMap::new(PerceivedMapConfig::default(), &extent()).expect("map");
            let mut noise = Noise(11);
            for k in 0..20 {
                let origin = [0.2 + 0.02 * f64::from(k), 0.5, 0.85];
                let points = rays(&ground, origin, (0.6, 1.4), &mut noise, 0.02);
                state
                    .fuse(&mut map, &points, Some(origin), 0.2 * f64::from(k))
                    .expect("fused");
            }
            let mut x = 0.62;
            while x < 1.38 {
                let mut y = 0.32;
                while y < 0.68 {
                    assert!(map.is_known(x, y), "{name}: ({x}, {y}) was scanned");
                    y += 0.017;
                }
                x += 0.017;
            }
        }
    }

    #[test]
    fn drift_lets_new_hits_replace_old_ones() {
        let config = PerceivedMapConfig {
            process_noise: 0.05,
            ..PerceivedMapConfig::default()
        };
        let (mut state, mut map) = PerceivedMap::new(config, &extent()).expect("map");
        for k in 0..20 {
            state
                .fuse(&mut map, &[[1.0, 0.5, 0.0]], None, 0.01 * k as f64)
                .expect("fused");
        }
        // After 10 s a new height carries most of the weight.
        state
            .fuse(&mut map, &[[1.0, 0.5, 0.1]], None, 10.2)
            .expect("fused");
        assert!(map.height(1.0, 0.5) > 0.09);
    }

    #[test]
    fn bad_input_is_refused_by_name() {
        for (config, field) in [
            (
                PerceivedMapConfig {
                    resolution: 0.0,
                    ..PerceivedMapConfig::default()
                },
                "perceived_map.resolution",
            ),
            (
                PerceivedMapConfig {
                    measurement_sigma: f64::NAN,
                    ..PerceivedMapConfig::default()
                },
                "perceived_map.measurement_sigma",
            ),
            (
                PerceivedMapConfig {
                    process_noise: -0.1,
                    ..PerceivedMapConfig::default()
                },
                "perceived_map.process_noise",
            ),
        ] {
            match PerceivedMap::new(config, &extent()) {
                Err(Error::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: {other:?}"),
            }
        }
        let (mut state, mut map) =
            PerceivedMap::new(PerceivedMapConfig::default(), &extent()).expect("map");
        assert!(matches!(
            state.fuse(
                &mut map,
                &[[0.5, 0.5, 0.0], [0.5, f64::INFINITY, 0.0]],
                None,
                0.0
            ),
            Err(Error::NonFinite {
                name: "points",
                index: 4,
                ..
            })
        ));
        assert!(!map.is_known(0.5, 0.5), "nothing fused on an error");
        let mut exact = extent();
        assert!(matches!(
            state.fuse(&mut exact, &[[0.5, 0.5, 0.0]], None, 0.0),
            Err(Error::Shape { .. })
        ));
    }

    #[test]
    fn the_controller_plans_on_what_it_perceives() {
        use crate::control::{Controller, ControllerConfig};
        use crate::gait::Gait;
        use crate::inertia::{LinkInertial, MassProperties};
        let link = |mass| LinkInertial {
            mass,
            com: [0.0; 3],
            inertia: [[1e-3, 0.0, 0.0], [0.0, 1e-3, 0.0], [0.0, 0.0, 1e-3]],
        };
        let mass = MassProperties {
            torso: link(21.2),
            legs: [[link(1.08), link(1.51), link(0.23)]; 4],
        };
        let perceived = |map: PerceivedMapConfig| ControllerConfig {
            perceived_map: Some(map),
            ..ControllerConfig::default()
        };
        let mut exact = Controller::new(
            ControllerConfig::default(),
            mass.clone(),
            extent(),
            Gait::Stand,
        )
        .expect("controller");
        assert!(matches!(
            exact.perceive(&[[0.5, 0.5, 0.0]], None),
            Err(Error::InvalidConfig {
                field: "perceived_map",
                ..
            })
        ));
        let bad = PerceivedMapConfig {
            resolution: 0.5,
            ..PerceivedMapConfig::default()
        };
        assert!(matches!(
            Controller::new(perceived(bad), mass.clone(), extent(), Gait::Stand),
            Err(Error::InvalidConfig {
                field: "perceived_map.resolution",
                ..
            })
        ));
        let prior = PerceivedMapConfig {
            prior_height: 0.2,
            ..PerceivedMapConfig::default()
        };
        let mut c = Controller::new(perceived(prior), mass, extent(), Gait::Stand).expect("ok");
        assert_eq!(c.terrain().height(1.0, 0.5), 0.2);
        let mut noise = Noise(11);
        c.perceive(&scan(|_| 0.05, 0.8, 1.2, &mut noise, 0.0), None)
            .expect("fused");
        assert!(c.terrain().is_known(1.0, 0.5));
        assert!((c.terrain().height(1.0, 0.5) - 0.05).abs() < 1e-12);
        assert!(!c.terrain().is_known(0.5, 0.5));
        assert!(matches!(
            c.perceive(&[[f64::NEG_INFINITY, 0.0, 0.0]], None),
            Err(Error::NonFinite { .. })
        ));
    }
}
