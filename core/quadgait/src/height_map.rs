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
    /// Per block of [`TOP_BLOCK`] × [`TOP_BLOCK`] vertices (row-major): at least the highest
    /// height a known vertex of it has had [m] (−∞ for none), so that a ray passing above it
    /// carves nothing there ([`PerceivedMap::walk_ray`]).
    known_top: Vec<f64>,
    /// Blocks along x.
    top_cols: usize,
    /// What one fusion works in, kept from scan to scan so that a fusion allocates nothing.
    scratch: Scratch,
}

/// Vertices per side of a block of [`PerceivedMap`]'s `known_top`: 16 cm at the 2 cm default,
/// so that a carve's 30 cm meets a few.
const TOP_BLOCK: usize = 8;

/// The buffers of one fusion.
#[derive(Debug, Clone, Default)]
struct Scratch {
    faces: FaceFinder,
    is_face: Vec<bool>,
    heights_seen: Vec<f64>,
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
/// within `FACE_NEIGHBOURHOOD` (0.08 m) of each (the eigenvector of their covariance with the
/// least spread, as a depth camera's point cloud gives normals) leans further than that from
/// the vertical. Rows with a NaN (misses) are never faces.
#[must_use]
pub fn face_hits(points: &[[f64; 3]]) -> Vec<bool> {
    let mut faces = Vec::new();
    FaceFinder::default().find(points, &mut faces);
    faces
}

/// The neighbourhoods of [`face_hits`]: the hits binned into squares of `FACE_NEIGHBOURHOOD`,
/// so that a hit's neighbours lie in the 3 × 3 squares around its own. The squares are a dense
/// grid over the scan's hits (a counting sort: no map and no allocation once the buffers have
/// grown), visited in the same order as before they were (column by column, each square's hits
/// in their order in the scan), so that every covariance is summed in the same order.
#[derive(Debug, Clone, Default)]
struct FaceFinder {
    /// Per point: its square (x, y), or None for a miss.
    square: Vec<Option<(i64, i64)>>,
    /// Per square of the grid (x-major): where its points start in `order`.
    start: Vec<u32>,
    /// Point indices, square by square.
    order: Vec<u32>,
    /// The counting sort's next free slot per square.
    fill: Vec<u32>,
    /// The points in that order (their neighbours are read square by square).
    sorted: Vec<[f64; 3]>,
    /// One hit's neighbours.
    near: Vec<[f64; 3]>,
}

/// The most squares of [`FaceFinder`]'s grid: beyond, the hits of one call are spread over
/// more than 160 m × 160 m, and the grid's squares grow (a 3 × 3 block of larger squares still
/// holds every neighbourhood).
const MAX_FACE_SQUARES: usize = 4_000_000;

impl FaceFinder {
    /// [`face_hits`] into `out`.
    fn find(&mut self, points: &[[f64; 3]], out: &mut Vec<bool>) {
        out.clear();
        out.resize(points.len(), false);
        let finite = |p: &[f64; 3]| p.iter().all(|v| v.is_finite());
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in points.iter().filter(|p| finite(p)) {
            lo = [lo[0].min(p[0]), lo[1].min(p[1])];
            hi = [hi[0].max(p[0]), hi[1].max(p[1])];
        }
        if lo[0] > hi[0] {
            return;
        }
        // Squares of the neighbourhood's size (the bins the normals were first computed with),
        // or larger where the hits spread too far for a grid of them.
        let span = (hi[0] - lo[0]).max(hi[1] - lo[1]);
        let size = FACE_NEIGHBOURHOOD.max(span / (MAX_FACE_SQUARES as f64).sqrt() * 1.001);
        let square = |v: f64| (v / size).floor() as i64;
        let (x0, y0) = (square(lo[0]) - 1, square(lo[1]) - 1);
        // Whole numbers, at most about 2 000 each after the choice of `size`: the casts are exact.
        let nx = (square(hi[0]) - x0 + 2) as usize;
        let ny = (square(hi[1]) - y0 + 2) as usize;
        let at = |(x, y): (i64, i64)| (x - x0) as usize * ny + (y - y0) as usize;
        self.square.clear();
        self.square.extend(
            points
                .iter()
                .map(|p| finite(p).then(|| (square(p[0]), square(p[1])))),
        );
        self.start.clear();
        self.start.resize(nx * ny + 1, 0);
        for s in self.square.iter().flatten() {
            self.start[at(*s) + 1] += 1;
        }
        for i in 1..self.start.len() {
            self.start[i] += self.start[i - 1];
        }
        self.order.clear();
        self.order.resize(self.start[nx * ny] as usize, 0);
        // Counting sort, stable: each square's points keep their order in the scan. Every
        // count fits u32: a scan has far fewer than 4 G points.
        self.fill.clear();
        self.fill.extend_from_slice(&self.start);
        for (i, s) in self.square.iter().enumerate() {
            if let Some(s) = s {
                let slot = &mut self.fill[at(*s)];
                self.order[*slot as usize] = i as u32;
                *slot += 1;
            }
        }
        self.sorted.clear();
        self.sorted
            .extend(self.order.iter().map(|&j| points[j as usize]));
        let r2 = FACE_NEIGHBOURHOOD * FACE_NEIGHBOURHOOD;
        for (i, p) in points.iter().enumerate() {
            let Some((cx, cy)) = self.square[i] else {
                continue;
            };
            // Every candidate is written and only those within reach are kept (the count moves
            // by the test): a branch there, taken for about half of them at random, cost more
            // than all the rest of the search.
            let mut kept = 0;
            for dx in -1..=1 {
                for dy in -1..=1 {
                    let k = at((cx + dx, cy + dy));
                    let (a, b) = (self.start[k] as usize, self.start[k + 1] as usize);
                    if self.near.len() < kept + (b - a) {
                        self.near.resize(kept + (b - a), [0.0; 3]);
                    }
                    for q in &self.sorted[a..b] {
                        // The squared distance summed in the order of its first version.
                        let (ex, ey, ez) = (q[0] - p[0], q[1] - p[1], q[2] - p[2]);
                        self.near[kept] = *q;
                        kept += usize::from(ex * ex + ey * ey + ez * ez <= r2);
                    }
                }
            }
            out[i] = steep(&self.near[..kept]);
        }
    }
}

/// Whether the hits `near` (a neighbourhood) lie on a face steeper than [`FACE_SLOPE_DEG`]
/// (false with fewer than [`FACE_MIN_HITS`]).
///
/// The eigenvector of least spread in closed form: the smallest eigenvalue of the covariance
/// by the trigonometric solution of its characteristic cubic (Smith, "Eigenvalues of a
/// symmetric 3 × 3 matrix", Communications of the ACM 4(4), 1961), and its eigenvector as the
/// longest cross product of two rows of the covariance less that eigenvalue (Kopp,
/// "Efficient numerical diagonalization of hermitian 3×3 matrices", Int. J. Mod. Phys. C 19(3),
/// 2008). Where that is ill-conditioned (two spreads within a millionth of the largest) or the
/// normal leans within 1e-8 of the threshold, nalgebra's iterative `SymmetricEigen` decides, as
/// it decided every hit before: the two agree to about 1e-10 elsewhere, so a scan's faces are
/// the same.
fn steep(near: &[[f64; 3]]) -> bool {
    if near.len() < FACE_MIN_HITS {
        return false;
    }
    let n = near.len() as f64;
    let mean = near
        .iter()
        .fold([0.0; 3], |m, q| [m[0] + q[0], m[1] + q[1], m[2] + q[2]]);
    let mean = [mean[0] / n, mean[1] / n, mean[2] / n];
    // The covariance's six entries, each summed in the order nalgebra's sum of outer products
    // took (the matrix is symmetric to the bit: its products commute).
    let mut c = [0.0f64; 6];
    for q in near {
        let d = [q[0] - mean[0], q[1] - mean[1], q[2] - mean[2]];
        c[0] += d[0] * d[0];
        c[1] += d[0] * d[1];
        c[2] += d[0] * d[2];
        c[3] += d[1] * d[1];
        c[4] += d[1] * d[2];
        c[5] += d[2] * d[2];
    }
    let cos_max = FACE_SLOPE_DEG.to_radians().cos();
    // Level enough for certain: the spread along z is at least the least spread plus
    // (1 − n_z²) times the middle one (n the least spread's direction), and the middle one at
    // least the lesser spread of the horizontal block (Cauchy's interlacing), so a vertical
    // spread below (1 − cos²) of that puts n within the threshold of the vertical.
    let (half, dev) = (0.5 * (c[0] + c[3]), 0.5 * (c[0] - c[3]));
    let horizontal_least = half - (dev * dev + c[1] * c[1]).sqrt();
    if c[5] < (1.0 - cos_max * cos_max) * horizontal_least * (1.0 - 1e-6) {
        return false;
    }
    let cov = nalgebra::Matrix3::new(c[0], c[1], c[2], c[1], c[3], c[4], c[2], c[4], c[5]);
    match least_spread_lean(&cov) {
        Some(z) if (z - cos_max).abs() > 1e-8 => z < cos_max,
        _ => {
            let eigen = nalgebra::SymmetricEigen::new(cov);
            let least = eigen.eigenvalues.imin();
            eigen.eigenvectors.column(least)[2].abs() < cos_max
        }
    }
}

/// |z| of the unit eigenvector of the symmetric `m`'s smallest eigenvalue, in closed form
/// ([`steep`]); None where the closed form is ill-conditioned.
fn least_spread_lean(m: &nalgebra::Matrix3<f64>) -> Option<f64> {
    let (a, b, c) = (m[(0, 0)], m[(1, 1)], m[(2, 2)]);
    let (d, e, f) = (m[(0, 1)], m[(0, 2)], m[(1, 2)]);
    let off = d * d + e * e + f * f;
    let q = (a + b + c) / 3.0;
    let p2 = (a - q).powi(2) + (b - q).powi(2) + (c - q).powi(2) + 2.0 * off;
    let p = (p2 / 6.0).sqrt();
    if !(p > 0.0 && p.is_finite()) {
        return None;
    }
    // B = (M − qI)/p; its determinant's half is the cosine of three times the angle.
    let (ba, bb, bc, bd, be, bf) = ((a - q) / p, (b - q) / p, (c - q) / p, d / p, e / p, f / p);
    let det = ba * (bb * bc - bf * bf) - bd * (bd * bc - bf * be) + be * (bd * bf - bb * be);
    let phi = (0.5 * det).clamp(-1.0, 1.0).acos() / 3.0;
    let largest = q + 2.0 * p * phi.cos();
    let least = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
    let middle = 3.0 * q - largest - least;
    if middle - least <= 1e-6 * (largest - least) {
        return None;
    }
    let rows = [[a - least, d, e], [d, b - least, f], [e, f, c - least]];
    let cross = |u: &[f64; 3], v: &[f64; 3]| {
        [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ]
    };
    let norm2 = |v: &[f64; 3]| v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    let candidates = [
        cross(&rows[0], &rows[1]),
        cross(&rows[0], &rows[2]),
        cross(&rows[1], &rows[2]),
    ];
    let best = candidates
        .iter()
        .max_by(|x, y| norm2(x).total_cmp(&norm2(y)))?;
    let length2 = norm2(best);
    if !(length2 > 0.0 && length2.is_finite()) {
        return None;
    }
    Some(best[2].abs() / length2.sqrt())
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
            known_top: vec![f64::NEG_INFINITY; nrow.div_ceil(TOP_BLOCK) * ncol.div_ceil(TOP_BLOCK)],
            top_cols: ncol.div_ceil(TOP_BLOCK),
            scratch: Scratch::default(),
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

    /// One Kalman update of vertex `j` (row `row`, column `col`) with a hit at height `z` [m]
    /// of variance `r` [m²].
    #[allow(clippy::too_many_arguments)] // reason: the vertex both ways, the hit, the filter
    fn update(
        &mut self,
        map: &mut TerrainMap,
        (j, row, col): (usize, usize, usize),
        z: f64,
        r: f64,
        q: f64,
        time: f64,
    ) {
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
        self.raise_top(row, col, h);
        // Rounded to f32 for storage: a variance of (2 cm)² keeps 7 digits.
        self.variance[j] = var as f32;
        self.stamp[j] = time as f32;
    }

    /// Raises the top of vertex (`row`, `col`)'s block to the height `h` \[m\] it now has, known.
    fn raise_top(&mut self, row: usize, col: usize, h: f64) {
        let b = (row / TOP_BLOCK) * self.top_cols + col / TOP_BLOCK;
        if let Some(top) = self.known_top.get_mut(b) {
            *top = top.max(h);
        }
    }

    /// The highest `known_top` of the blocks with a vertex within half a cell of the box
    /// `lo`–`hi` \[m, world\] (−∞ for none).
    fn top_over(&self, map: &TerrainMap, lo: [f64; 2], hi: [f64; 2]) -> f64 {
        let (nrow, ncol) = map.shape();
        let (u0, v0) = map.cell_coordinates(lo[0], lo[1]);
        let (u1, v1) = map.cell_coordinates(hi[0], hi[1]);
        let block = |x: f64, n: usize| {
            // Clamped into the grid (NaN: 0): the cast is exact.
            let x = (x / TOP_BLOCK as f64)
                .max(0.0)
                .min(n.div_ceil(TOP_BLOCK) as f64 - 1.0);
            x as usize
        };
        let (c0, c1) = (block(u0 - 1.0, ncol), block(u1 + 1.0, ncol));
        let (r0, r1) = (block(v0 - 1.0, nrow), block(v1 + 1.0, nrow));
        let mut top = f64::NEG_INFINITY;
        for r in r0..=r1 {
            for c in c0..=c1 {
                top = top.max(self.known_top[r * self.top_cols + c]);
            }
        }
        top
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
        let mut scratch = std::mem::take(&mut self.scratch);
        scratch.faces.find(points, &mut scratch.is_face);
        scratch.heights_seen.clear();
        for (p, &face) in points.iter().zip(&scratch.is_face) {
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
                        self.update(map, (j, rr, cc), p[2], r, q, time);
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
                        self.update(map, (j, rr, cc), p[2], r * 2.0 * d2, q, time);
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
            scratch.heights_seen.push(p[2]);
        }
        if let Some(origin) = origin {
            let mut swept = map.take_swept();
            for p in points.iter().filter(|p| p.iter().all(|v| v.is_finite())) {
                self.walk_ray(map, &mut swept, origin, *p);
            }
            map.put_swept(swept);
        }
        self.close_pinholes(map, points);
        self.follow_ground(map, &mut scratch.heights_seen);
        self.scratch = scratch;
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
                let h = heights.iter().sum::<f64>() / 8.0;
                map.set_vertex_height(j, h);
                self.raise_top(r, c, h);
                self.variance[j] = variance;
                self.fill_weight[j] = 0.0;
            }
        }
    }

    /// The free space along the ray from `origin` to its hit `hit` (module docs) and the
    /// vertices it looked at, in one pass over the ray, back from its hit.
    ///
    /// The carve: every known vertex the ray passes within half a cell of, on its last
    /// [`CARVE_LENGTH`] but for the last `3 σ` before the hit, and more than [`CARVE_TOLERANCE`]
    /// below the height of, is unknown again at the ray's height, tested at samples half a map
    /// resolution apart along the ray's shadow. A ray that passes higher above every known
    /// vertex near that stretch (`known_top`) than the tolerance skips it: on level ground,
    /// nearly every ray. A sample's vertex comes from a running grid coordinate, and the exact
    /// one ([`TerrainMap::nearest_vertex`] of its own position) only where that lies within
    /// 1e-9 of a cell of halfway between two vertices: the same vertices, and the same map, as
    /// testing every sample's own.
    ///
    /// The sweep: the walk crosses the squares of the vertices (a cell's size, centred on
    /// each) that the ray's shadow crosses, in order ([`squares`]), and marks each looked at
    /// ([`TerrainMap::is_swept`]): ground there that is still unknown was hidden (a hole's
    /// floor, a shadow), not out of the sensor's reach. (It marked the vertices nearest
    /// samples half a cell apart, which left out a vertex whose square the shadow only clips
    /// at a corner, at two divisions and two roundings a sample.)
    fn walk_ray(
        &mut self,
        map: &mut TerrainMap,
        swept: &mut [bool],
        origin: [f64; 3],
        hit: [f64; 3],
    ) {
        let d = [hit[0] - origin[0], hit[1] - origin[1], hit[2] - origin[2]];
        let grid = Locator::new(map);
        // The carve's samples: t along the ray, 1 at the hit, 0 at the origin.
        let length = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let horizontal = d[0].hypot(d[1]);
        let mut tc = 1.0 - 3.0 * self.config.measurement_sigma / length;
        let t_stop = (1.0 - CARVE_LENGTH / horizontal).max(0.0);
        let step = 0.5 * self.config.resolution / horizontal;
        let at = |t: f64| {
            [
                origin[0] + t * d[0],
                origin[1] + t * d[1],
                origin[2] + t * d[2],
            ]
        };
        if length > 0.0 && horizontal > 0.0 && tc >= t_stop {
            let (a, b) = (at(tc), at(t_stop));
            let low = a[2].min(b[2]) - Z_MARGIN;
            let lo = [a[0].min(b[0]), a[1].min(b[1])];
            let top = self.top_over(map, lo, [a[0].max(b[0]), a[1].max(b[1])]);
            if top <= low + CARVE_TOLERANCE {
                tc = f64::NEG_INFINITY;
            }
        } else {
            tc = f64::NEG_INFINITY;
        }
        // The walk, back from the hit: s = 1 − t, in the grid coordinates of the vertices'
        // squares (vertex (r, c)'s spans [c, c + 1) × [r, r + 1)).
        let start = [
            (hit[0] - grid.x_min) * grid.inv[0] + 0.5,
            (hit[1] - grid.y_min) * grid.inv[1] + 0.5,
        ];
        let rate = [-d[0] * grid.inv[0], -d[1] * grid.inv[1]];
        let (variance, fill_weight) = (&mut self.variance, &mut self.fill_weight);
        while tc >= t_stop {
            carve_at(variance, fill_weight, map, &grid, at(tc));
            tc -= step;
        }
        let ncol = grid.n[0];
        squares(start, rate, grid.n, |c, r| {
            if let Some(mark) = swept.get_mut(r * ncol + c) {
                *mark = true;
            }
        });
    }
}

/// The squares of `[0, n)` (unit squares) that the segment `p + s·d`, `s ∈ [0, 1]`, crosses,
/// in order (Amanatides & Woo's traversal); those of a segment outside the grid are left out.
fn squares(p: [f64; 2], d: [f64; 2], n: [usize; 2], mut visit: impl FnMut(usize, usize)) {
    // The stretch of s inside the grid.
    let (mut s0, mut s1) = (0.0f64, 1.0f64);
    for k in 0..2 {
        let hi = n[k] as f64;
        if d[k] == 0.0 {
            if !(0.0..hi).contains(&p[k]) {
                return;
            }
        } else {
            let (a, b) = (-p[k] / d[k], (hi - p[k]) / d[k]);
            s0 = s0.max(a.min(b));
            s1 = s1.min(a.max(b));
        }
    }
    if s0 > s1 {
        return;
    }
    let cell = |k: usize| {
        let x = (p[k] + s0 * d[k]).max(0.0).min(n[k] as f64 - 1.0);
        // In [0, n − 1]: the cast is exact after truncation (the floor, x ≥ 0).
        x as i64
    };
    let (mut c, mut r) = (cell(0), cell(1));
    let axis = |k: usize, i: i64| -> (i64, f64, f64) {
        if d[k] > 0.0 {
            (1, 1.0 / d[k], ((i + 1) as f64 - p[k]) / d[k])
        } else if d[k] < 0.0 {
            (-1, -1.0 / d[k], (i as f64 - p[k]) / d[k])
        } else {
            (0, f64::INFINITY, f64::INFINITY)
        }
    };
    let ((sc, dc, mut tc), (sr, dr, mut tr)) = (axis(0, c), axis(1, r));
    let (nc, nr) = (n[0] as i64, n[1] as i64);
    loop {
        let leave = tc.min(tr).min(s1);
        // In [0, n) (checked on every step): the casts are exact.
        visit(c as usize, r as usize);
        if leave >= s1 {
            return;
        }
        // Selects rather than a branch: along a diagonal the next crossing alternates at
        // random between the axes.
        let across = tc < tr;
        c += if across { sc } else { 0 };
        r += if across { 0 } else { sr };
        tc += if across { dc } else { 0.0 };
        tr += if across { 0.0 } else { dr };
        // Below 0 wraps around to beyond the grid.
        if c as u64 >= nc as u64 || r as u64 >= nr as u64 {
            return;
        }
    }
}

/// The carve's test at one sample `[x, y, z]` of a ray (module docs): the known vertex
/// nearest it, more than [`CARVE_TOLERANCE`] (or three standard deviations of its estimate)
/// above the ray there, is unknown again at the ray's height.
fn carve_at(
    variance: &mut [f32],
    fill_weight: &mut [f32],
    map: &mut TerrainMap,
    grid: &Locator,
    [x, y, z]: [f64; 3],
) {
    let j = grid
        .nearest(
            (x - grid.x_min) * grid.inv[0],
            (y - grid.y_min) * grid.inv[1],
        )
        .unwrap_or_else(|| map.nearest_vertex(x, y));
    let Some(j) = j else {
        return;
    };
    let (var, h) = (variance[j], map.heights()[j]);
    // z + max(tolerance, 3σ) is at least z + tolerance: most samples pass well above the
    // ground, and the root is taken only below it.
    if var.is_finite() && h > z + CARVE_TOLERANCE {
        // A vertex seen only a few times may sit centimetres off: a slanted ray's range noise
        // moves its hit sideways, so on a slope it lands at another height.
        let sigma = f64::from(var).sqrt();
        if sigma.is_finite() && h > z + CARVE_TOLERANCE.max(3.0 * sigma) {
            map.forget_vertex(j, z);
            variance[j] = f32::INFINITY;
            fill_weight[j] = 0.0;
        }
    }
}

/// Margin \[m\] of the test that a ray passes above every known vertex near its last stretch:
/// far above the rounding of a height, far below the carve's tolerance.
const Z_MARGIN: f64 = 1e-9;

/// A map's grid for [`PerceivedMap::walk_ray`]'s running coordinates.
struct Locator {
    x_min: f64,
    y_min: f64,
    /// 1 / spacing along x and y.
    inv: [f64; 2],
    /// Columns and rows.
    n: [usize; 2],
}

/// How close \[cells\] to halfway between two vertices a running coordinate must come for its
/// vertex to be found exactly: far above the running coordinate's drift (about 1e-12 of a cell
/// on a 1 500-cell grid), and the exact search costs only where it is needed.
const HALFWAY_MARGIN: f64 = 1e-9;

impl Locator {
    fn new(map: &TerrainMap) -> Self {
        let (x_min, y_min) = map.origin();
        let (dx, dy) = map.spacing();
        let (nrow, ncol) = map.shape();
        Self {
            x_min,
            y_min,
            inv: [1.0 / dx, 1.0 / dy],
            n: [ncol, nrow],
        }
    }

    /// The vertex nearest the grid coordinates (u, v) (`Some(None)` outside the grid), as
    /// [`TerrainMap::nearest_vertex`] rounds them; None where a coordinate lies within
    /// [`HALFWAY_MARGIN`] of halfway between two vertices (the caller finds it exactly).
    ///
    /// The rounding adds and subtracts 1.5 · 2⁵²: the sum's last bits are the coordinate
    /// rounded to an integer (ties to even, where `round` takes them away from zero: only
    /// halfway, within the margin), in two additions where `round` is a call on x86-64's
    /// baseline and a saturating conversion to an integer a handful of instructions.
    fn nearest(&self, u: f64, v: f64) -> Option<Option<usize>> {
        const SHIFT: f64 = 6_755_399_441_055_744.0;
        if !(u.abs() < 1e9 && v.abs() < 1e9) {
            return None;
        }
        let (su, sv) = (u + SHIFT, v + SHIFT);
        let (du, dv) = (u - (su - SHIFT), v - (sv - SHIFT));
        if du.abs() > 0.5 - HALFWAY_MARGIN || dv.abs() > 0.5 - HALFWAY_MARGIN {
            return None;
        }
        // The low 32 bits of the shifted sums: the rounded coordinates, two's complement (a
        // coordinate below 0 wraps to beyond the grid).
        let (c, r) = (su.to_bits() as u32 as usize, sv.to_bits() as u32 as usize);
        Some((c < self.n[0] && r < self.n[1]).then(|| r * self.n[0] + c))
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
    fn the_closed_form_normal_decides_as_the_iterative_one() {
        // Noisy patches of planes at slopes around the threshold, lines and blobs.
        let mut noise = Noise(21);
        let iterative = |near: &[[f64; 3]]| {
            let n = near.len() as f64;
            let m = near
                .iter()
                .fold([0.0; 3], |m, q| [m[0] + q[0], m[1] + q[1], m[2] + q[2]]);
            let mean = Vector3::new(m[0] / n, m[1] / n, m[2] / n);
            let cov = near.iter().fold(nalgebra::Matrix3::zeros(), |c, q| {
                let d = Vector3::new(q[0], q[1], q[2]) - mean;
                c + d * d.transpose()
            });
            let eigen = nalgebra::SymmetricEigen::new(cov);
            let least = eigen.eigenvalues.imin();
            eigen.eigenvectors.column(least)[2].abs() < FACE_SLOPE_DEG.to_radians().cos()
        };
        let mut steep_ones = 0;
        for k in 0..4000 {
            let slope = (50.0 + 20.0 * noise.uniform()).to_radians().tan();
            let sigma = [0.0, 0.002, 0.02][k % 3];
            let near: Vec<[f64; 3]> = (0..(5 + k % 30))
                .map(|_| {
                    let (a, b) = (0.08 * noise.uniform(), 0.08 * noise.uniform());
                    match k % 7 {
                        0 => [a, 0.3 * a, 0.1 * a + noise.normal(sigma)],
                        1 => [a, b, 0.05 + noise.normal(sigma)],
                        2 => [noise.normal(0.03), noise.normal(0.03), noise.normal(0.03)],
                        _ => [a, b, slope * a + noise.normal(sigma)],
                    }
                })
                .collect();
            assert_eq!(steep(&near), iterative(&near), "patch {k}");
            steep_ones += usize::from(steep(&near));
        }
        assert!(steep_ones > 500, "{steep_ones} steep patches");
    }

    #[test]
    fn running_coordinates_find_the_exact_nearest_vertex() {
        let (_, map) = PerceivedMap::new(PerceivedMapConfig::default(), &extent()).expect("map");
        let grid = Locator::new(&map);
        let (x0, y0) = map.origin();
        let (dx, dy) = map.spacing();
        let mut noise = Noise(4);
        let mut fallbacks = 0;
        for k in 0..20_000 {
            // Anywhere, or within rounding of halfway between vertices, or of the edges.
            let (mut u, mut v) = (
                -3.0 + 110.0 * noise.uniform(),
                -3.0 + 56.0 * noise.uniform(),
            );
            if k % 4 == 0 {
                u = (u.round() + 0.5) + 1e-13 * (noise.uniform() - 0.5);
            }
            if k % 8 == 1 {
                v = -0.5 + 1e-12 * (noise.uniform() - 0.5);
            }
            let (x, y) = (x0 + u * dx, y0 + v * dy);
            let (gu, gv) = (
                (x - grid.x_min) * grid.inv[0],
                (y - grid.y_min) * grid.inv[1],
            );
            match grid.nearest(gu, gv) {
                Some(j) => assert_eq!(j, map.nearest_vertex(x, y), "({x}, {y})"),
                None => fallbacks += 1,
            }
        }
        assert!(
            (4_000..8_000).contains(&fallbacks),
            "{fallbacks} found exactly"
        );
    }

    #[test]
    fn a_ray_sweeps_every_vertex_square_its_shadow_crosses() {
        let (mut state, mut map) =
            PerceivedMap::new(PerceivedMapConfig::default(), &extent()).expect("map");
        let (origin, hit) = ([0.211, 0.307, 0.8], [1.333, 0.719, 0.0]);
        state
            .fuse(&mut map, &[hit], Some(origin), 0.0)
            .expect("fused");
        // The shadow sampled a thousand times a cell: every vertex nearest a sample is swept.
        let (dx, dy) = map.spacing();
        let (x0, y0) = map.origin();
        let steps = 100_000;
        let mut crossed = std::collections::BTreeSet::new();
        for k in 0..=steps {
            let t = f64::from(k) / f64::from(steps);
            let (x, y) = (
                origin[0] + t * (hit[0] - origin[0]),
                origin[1] + t * (hit[1] - origin[1]),
            );
            crossed.insert(map.nearest_vertex(x, y).expect("inside"));
        }
        let (nrow, ncol) = map.shape();
        for j in 0..nrow * ncol {
            let (x, y) = (x0 + dx * (j % ncol) as f64, y0 + dy * (j / ncol) as f64);
            assert_eq!(
                map.is_swept(x, y),
                crossed.contains(&j),
                "vertex {j} at ({x}, {y})"
            );
        }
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
