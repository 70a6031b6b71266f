//! Rays cast against the terrain's own geometry: MuJoCo's heightfield triangles and its boxes,
//! with the distances MuJoCo's `mj_multiRay` returns, found by a grid traversal.
//!
//! A height scan (`envs.height_scan`) casts a few thousand rays from one sensor origin. MuJoCo's
//! `mj_rayHfield` tests the two triangles of every cell in the bounding rectangle of the ray's
//! shadow, which for a slanted ray 2 m long on a 4 cm grid is hundreds of cells. Here the
//! shadow's cells are walked in the order it crosses them (Amanatides & Woo, "A Fast Voxel
//! Traversal Algorithm for Ray Tracing", Eurographics 1987, in two dimensions): first in blocks
//! of [`BLOCK`] × [`BLOCK`] cells, to the first block the ray does not pass above (above its
//! highest vertex and box top over the whole stretch it spends there), then cell by cell from
//! where the ray comes down to that block's top, testing the cells it does not pass above, to
//! the first cell it enters beyond the nearest hit found so far.
//!
//! **The same numbers as MuJoCo.** What the walk tests is computed as `engine_ray.c` computes it
//! (MuJoCo's source, 3.x): the heightfield geom's base box and top box (`ray_box`, with its
//! bounding-sphere test), each cell split along the diagonal from vertex (r, c) to (r+1, c+1)
//! into the triangles (r, c)–(r, c+1)–(r+1, c+1) and (r, c)–(r+1, c+1)–(r+1, c) (`ray_triangle`,
//! in the plane normal to the ray), the top box's side walls below the grid's edge, and each box
//! geom (`ray_box`). Every intersection uses the same operations in the same order on the same
//! inputs (the model's float32 elevation, `hfield_size`, `geom_xpos`, `geom_xmat`), so a hit's
//! distance equals MuJoCo's to the last bit where neither compiler contracts a multiply and an
//! add into one instruction (the `mujoco` 4.2 wheel for x86-64 does not;
//! `tests/test_height_scan.py` checks against `mj_multiRay`). The walk only decides which
//! triangles and boxes are tested: every cell's stretch of the ray is widened, the height test
//! has a margin of [`Z_TOLERANCE`], and where the ray passes within the tolerance of a corner
//! the cells beside it are tested too, so that rounding cannot drop one the ray touches. Two
//! tests MuJoCo makes on every ray are made only where they can matter: the top box's (for a
//! ray plainly entering it from above or from inside: it decides only whether the triangles
//! are tested, and its sides lie beyond where the shadow leaves the grid) and the base box's
//! (below the grid's lowest point).
//!
//! Distances are in units of the ray's direction vector (metres for a unit vector), as
//! MuJoCo's; a ray with no hit within `max_range` returns nothing.

use crate::error::{Error, Result};
use crate::terrain::TerrainMap;

/// MuJoCo's `mjMINVAL`: the smallest denominator (and squared ray length) its ray functions
/// accept.
const MINVAL: f64 = 1e-15;
/// Cells per side of a block of the traversal's coarse level: 32 cm at the courses' 4 cm, so
/// that a 2 m ray crosses about ten blocks, nearly all skipped, before it reaches the ground.
pub const BLOCK: usize = 8;
/// How far the grid is widened where a traversal clips the ray to it, in units of a cell (or
/// block): far above the rounding of a cell coordinate (1e-13 of a cell on a 1 000-cell grid),
/// far below anything that would add work.
pub const EPS: f64 = 1e-6;
/// Margin \[m\] of the test that the ray passes above a cell or block: far above the rounding of
/// a height (1e-15 m), far below anything that would add work.
pub const Z_TOLERANCE: f64 = 1e-9;
/// The most vertices a heightfield may have: 16 M (the 28 m × 4 m batch course at 4 cm has
/// 71 k).
pub const MAX_VERTICES: usize = 16_000_000;

/// A heightfield geom as MuJoCo holds it: `mjModel`'s `hfield_*` fields and the geom's pose.
#[derive(Debug, Clone, PartialEq)]
pub struct Heightfield {
    /// Rows (along the geom's y), ≥ 2 (`hfield_nrow`).
    pub nrow: usize,
    /// Columns (along the geom's x), ≥ 2 (`hfield_ncol`).
    pub ncol: usize,
    /// (radius x, radius y, elevation z, base z) \[m\], all > 0 (`hfield_size`): the grid spans
    /// ±radius about the geom's origin, a vertex stands `elevation · data` above it, and a solid
    /// base reaches `base` below it.
    pub size: [f64; 4],
    /// Normalised elevation (`hfield_data`), `nrow · ncol` finite values, row-major with row 0
    /// at −y: vertex (r, c) at `(−rx + 2·rx·c/(ncol−1), −ry + 2·ry·r/(nrow−1))` in the geom frame.
    pub data: Vec<f32>,
    /// The geom's position \[m, world\] (`geom_xpos`).
    pub pos: [f64; 3],
    /// The geom's orientation, row-major, mapping geom-frame vectors to the world (`geom_xmat`).
    pub mat: [f64; 9],
}

/// A box geom as MuJoCo holds it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxGeom {
    /// Centre \[m, world\] (`geom_xpos`).
    pub pos: [f64; 3],
    /// Orientation, row-major, box frame to world (`geom_xmat`).
    pub mat: [f64; 9],
    /// Half-sizes \[m\], all > 0 (`geom_size`).
    pub size: [f64; 3],
}

/// The identity rotation, row-major.
pub const IDENTITY: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

/// A terrain ready for ray casting: a heightfield (optional) and boxes, with the traversal's
/// blocks and per-cell heights computed once.
#[derive(Debug, Clone)]
pub struct RayCaster {
    field: Option<Field>,
    boxes: Vec<BoxGeom>,
    /// Boxes not inside the heightfield's grid (all of them without one): tested on every ray.
    loose: Vec<usize>,
}

/// The heightfield and the traversal's grid over it.
///
/// The grid has one cell of padding on every side (so that a box reaching a little past the
/// heightfield's edge, a stair tread as wide as the course, is still found by the walk): padded
/// cell (iu, iv) is heightfield cell (iv − 1, iu − 1), and the padding holds boxes only.
#[derive(Debug, Clone)]
struct Field {
    nrow: usize,
    ncol: usize,
    size: [f64; 4],
    data: Vec<f32>,
    pos: [f64; 3],
    mat: [f64; 9],
    /// Vertex spacing in the geom frame \[m\], as MuJoCo computes it.
    dx: f64,
    dy: f64,
    base_pos: [f64; 3],
    base_size: [f64; 3],
    top_pos: [f64; 3],
    top_size: [f64; 3],
    /// Padded cells along x and y: `ncol + 1`, `nrow + 1`.
    pu: usize,
    pv: usize,
    /// Per heightfield cell (row-major, `(nrow − 1) · (ncol − 1)`): its highest vertex in the geom
    /// frame plus [`Z_TOLERANCE`] \[m\].
    cell_top: Vec<f64>,
    /// Blocks along x and y.
    nbu: usize,
    nbv: usize,
    /// Per block: the highest of its cells' tops and its boxes' tops (geom frame, with the
    /// tolerance), −∞ for an empty block.
    block_top: Vec<f64>,
    /// The boxes meeting block b: `block_boxes[block_start[b]..block_start[b + 1]]`.
    block_start: Vec<usize>,
    block_boxes: Vec<u32>,
    /// Per box: its footprint in padded cell coordinates, widened by [`EPS`] (u from, u to,
    /// v from, v to) and its top in the geom frame with the tolerance: a cell the ray crosses
    /// below that top, within the footprint, is where the box may be hit.
    box_extent: Vec<[f64; 5]>,
    /// The highest of every block's top.
    top: f64,
}

fn dot3(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn sub3(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// MuJoCo's `mju_normalize3`.
fn normalize3(v: &mut [f64; 3]) {
    let norm = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if norm < MINVAL {
        *v = [1.0, 0.0, 0.0];
    } else {
        let inv = 1.0 / norm;
        v[0] *= inv;
        v[1] *= inv;
        v[2] *= inv;
    }
}

/// MuJoCo's `ray_map`: the ray in the frame of a geom at `pos` with orientation `mat`.
fn ray_map(pos: &[f64; 3], mat: &[f64; 9], pnt: &[f64; 3], vec: &[f64; 3]) -> ([f64; 3], [f64; 3]) {
    let dif = sub3(pnt, pos);
    let rot = |v: &[f64; 3]| {
        [
            mat[0] * v[0] + mat[3] * v[1] + mat[6] * v[2],
            mat[1] * v[0] + mat[4] * v[1] + mat[7] * v[2],
            mat[2] * v[0] + mat[5] * v[1] + mat[8] * v[2],
        ]
    };
    (rot(&dif), rot(vec))
}

/// MuJoCo's `ray_quad`: the smallest non-negative root of `a x² + 2 b x + c`, or −1.
fn ray_quad(a: f64, b: f64, c: f64) -> f64 {
    let det = b * b - a * c;
    if det < 0.0 || a < MINVAL {
        return -1.0;
    }
    let det = det.sqrt();
    let x0 = (-b - det) / a;
    let x1 = (-b + det) / a;
    if x0 >= 0.0 {
        x0
    } else if x1 >= 0.0 {
        x1
    } else {
        -1.0
    }
}

/// MuJoCo's `ray_sphere` (a sphere of squared radius `dist_sqr` at `pos`).
fn ray_sphere(pos: &[f64; 3], dist_sqr: f64, pnt: &[f64; 3], vec: &[f64; 3]) -> f64 {
    let dif = sub3(pnt, pos);
    let a = vec[0] * vec[0] + vec[1] * vec[1] + vec[2] * vec[2];
    let b = vec[0] * dif[0] + vec[1] * dif[1] + vec[2] * dif[2];
    let c = dif[0] * dif[0] + dif[1] * dif[1] + dif[2] * dif[2] - dist_sqr;
    ray_quad(a, b, c)
}

/// MuJoCo's `ray_box`: the nearest face hit, or −1, and each face's hit (−x, +x, −y, +y, −z,
/// +z; −1 for none), which `mj_rayHfield` reads for the top box's sides.
#[inline]
fn ray_box_faces(
    pos: &[f64; 3],
    mat: &[f64; 9],
    size: &[f64; 3],
    pnt: &[f64; 3],
    vec: &[f64; 3],
) -> (f64, [f64; 6]) {
    const IFACE: [[usize; 2]; 3] = [[1, 2], [0, 2], [0, 1]];
    let mut all = [-1.0; 6];
    let ssz = size[0] * size[0] + size[1] * size[1] + size[2] * size[2];
    if ray_sphere(pos, ssz, pnt, vec) < 0.0 {
        return (-1.0, all);
    }
    let (lpnt, lvec) = ray_map(pos, mat, pnt, vec);
    let mut x = -1.0;
    for i in 0..3 {
        if lvec[i].abs() > MINVAL {
            for (k, side) in [-1.0, 1.0].into_iter().enumerate() {
                let sol = (side * size[i] - lpnt[i]) / lvec[i];
                if sol >= 0.0 {
                    let [j0, j1] = IFACE[i];
                    let p0 = lpnt[j0] + sol * lvec[j0];
                    let p1 = lpnt[j1] + sol * lvec[j1];
                    if p0.abs() <= size[j0] && p1.abs() <= size[j1] {
                        if x < 0.0 || sol < x {
                            x = sol;
                        }
                        all[2 * i + k] = sol;
                    }
                }
            }
        }
    }
    (x, all)
}

/// MuJoCo's `ray_box`: the nearest face hit, or −1.
fn ray_box(pos: &[f64; 3], mat: &[f64; 9], size: &[f64; 3], pnt: &[f64; 3], vec: &[f64; 3]) -> f64 {
    ray_box_faces(pos, mat, size, pnt, vec).0
}

/// MuJoCo's `ray_triangle`: the ray `lpnt + x·lvec` against triangle `v`, tested in the plane
/// spanned by `b0`, `b1` (normal to the ray); −1 for a miss.
fn ray_triangle(
    v: &[[f64; 3]; 3],
    lpnt: &[f64; 3],
    lvec: &[f64; 3],
    b0: &[f64; 3],
    b1: &[f64; 3],
) -> f64 {
    let dif = [sub3(&v[0], lpnt), sub3(&v[1], lpnt), sub3(&v[2], lpnt)];
    let planar = dif.map(|d| [dot3(b0, &d), dot3(b1, &d)]);
    let same_side = |k: usize, positive: bool| {
        planar
            .iter()
            .all(|p| if positive { p[k] > 0.0 } else { p[k] < 0.0 })
    };
    if same_side(0, true) || same_side(0, false) || same_side(1, true) || same_side(1, false) {
        return -1.0;
    }
    let a = [
        planar[0][0] - planar[2][0],
        planar[1][0] - planar[2][0],
        planar[0][1] - planar[2][1],
        planar[1][1] - planar[2][1],
    ];
    let b = [-planar[2][0], -planar[2][1]];
    let det = a[0] * a[3] - a[1] * a[2];
    if det.abs() < MINVAL {
        return -1.0;
    }
    let t0 = (a[3] * b[0] - a[1] * b[1]) / det;
    let t1 = (-a[2] * b[0] + a[0] * b[1]) / det;
    if t0 < 0.0 || t1 < 0.0 || t0 + t1 > 1.0 {
        return -1.0;
    }
    let e0 = sub3(&v[0], &v[2]);
    let e1 = sub3(&v[1], &v[2]);
    let e2 = sub3(lpnt, &v[2]);
    let nrm = cross(&e0, &e1);
    let denom = dot3(lvec, &nrm);
    if denom.abs() < MINVAL {
        return -1.0;
    }
    -dot3(&e2, &nrm) / denom
}

/// Two unit vectors spanning the plane normal to a ray.
type Basis = ([f64; 3], [f64; 3]);

/// MuJoCo's basis of the plane normal to `lvec` (`mj_rayHfield`, `mj_rayMesh`).
fn normal_basis(lvec: &[f64; 3]) -> Basis {
    let mut b0 = [1.0, 1.0, 1.0];
    if lvec[0].abs() >= lvec[1].abs() && lvec[0].abs() >= lvec[2].abs() {
        b0[0] = 0.0;
    } else if lvec[1].abs() >= lvec[2].abs() {
        b0[1] = 0.0;
    } else {
        b0[2] = 0.0;
    }
    let scl = -dot3(lvec, &b0) / dot3(lvec, lvec);
    let mut b1 = [
        b0[0] + scl * lvec[0],
        b0[1] + scl * lvec[1],
        b0[2] + scl * lvec[2],
    ];
    normalize3(&mut b1);
    let mut b0 = cross(&b1, lvec);
    normalize3(&mut b0);
    (b0, b1)
}

/// Keeps `d` in `best` when it is a hit nearer than `best` (MuJoCo's update rule).
fn take(best: &mut f64, d: f64) {
    if d >= 0.0 && (d < *best || *best < 0.0) {
        *best = d;
    }
}

/// Per box, the last ray that tested it: a box meets many blocks, and one test per ray is
/// enough.
struct Stamps {
    last: Vec<u32>,
    ray: u32,
}

impl Stamps {
    fn new(boxes: usize) -> Self {
        Self {
            last: vec![0; boxes],
            ray: 0,
        }
    }

    fn next_ray(&mut self) {
        self.ray = self.ray.wrapping_add(1);
        if self.ray == 0 {
            self.last.fill(0);
            self.ray = 1;
        }
    }

    /// Whether box `k` is untested by this ray (and marks it tested).
    fn first(&mut self, k: usize) -> bool {
        let fresh = self.last[k] != self.ray;
        self.last[k] = self.ray;
        fresh
    }
}

/// The relative widening of the stretch of the ray parameter `t` each cell is given, and how
/// close two boundary crossings count as one (the shadow through a corner): far above the
/// traversal's rounding (its crossings accumulate about 1e-13 of `t` over a thousand cells),
/// far below anything that would add work.
const T_TOLERANCE: f64 = 1e-9;

fn widen(t: f64) -> f64 {
    T_TOLERANCE * (1.0 + t.abs())
}

/// `x` rounded down and clamped to `[lo, hi]`, `lo ≥ 0`: clamped first to `[lo − 1, hi + 1]`,
/// where truncation toward zero rounds down wherever the result is not clamped again (libm's
/// `floor` is a call on x86-64's baseline).
fn floor_clamped(x: f64, lo: usize, hi: usize) -> usize {
    let x = x.max(lo as f64 - 1.0).min(hi as f64 + 1.0);
    // In [lo − 1, hi + 1] (NaN: 0): the cast is exact after truncation.
    let t = x as i64;
    t.clamp(lo as i64, hi as i64) as usize
}

/// One axis of a traversal from cell `c` at `p` moving at `d` cells per unit of `t` (`inv` is
/// `1 / d`): the step, the `t` between crossings, and the `t` of the first crossing. Products
/// by `inv` stand for quotients by `d`: the widening of every stretch covers their rounding.
fn axis(p: f64, d: f64, inv: f64, c: usize) -> (isize, f64, f64) {
    if d > 0.0 {
        (1, inv, ((c + 1) as i64 as f64 - p) * inv)
    } else if d < 0.0 {
        (-1, -inv, (c as i64 as f64 - p) * inv)
    } else {
        (0, f64::INFINITY, f64::INFINITY)
    }
}

/// Visits, in the order of `t`, the cells of `[0, hi)` (a grid of unit cells) that the segment
/// `p + t·d`, `t ∈ [t0, t1]`, crosses (Amanatides & Woo's traversal, in two dimensions), each
/// with its stretch of `t` widened by [`widen`]; where the segment passes through a corner (two
/// crossings within the tolerance) the two cells beside the corner are visited too. Stops when
/// `visit` returns false. `inv` is `1 / d` (infinite where `d` is 0).
#[inline(always)]
fn traverse(
    p: [f64; 2],
    d: [f64; 2],
    inv: [f64; 2],
    (mut t0, mut t1): (f64, f64),
    hi: [usize; 2],
    mut visit: impl FnMut(usize, usize, f64, f64) -> bool,
) {
    if hi[0] == 0 || hi[1] == 0 {
        return;
    }
    for k in 0..2 {
        let (a, b) = (-EPS, hi[k] as f64 + EPS);
        if d[k] == 0.0 {
            if p[k] < a || p[k] > b {
                return;
            }
        } else {
            let (ta, tb) = ((a - p[k]) * inv[k], (b - p[k]) * inv[k]);
            let (ta, tb) = if d[k] > 0.0 { (ta, tb) } else { (tb, ta) };
            t0 = t0.max(ta);
            t1 = t1.min(tb);
        }
    }
    if t0 > t1 {
        return;
    }
    let mut cu = floor_clamped(p[0] + t0 * d[0], 0, hi[0] - 1);
    let mut cv = floor_clamped(p[1] + t0 * d[1], 0, hi[1] - 1);
    let (su, du, mut tu) = axis(p[0], d[0], inv[0], cu);
    let (sv, dv, mut tv) = axis(p[1], d[1], inv[1], cv);
    let mut ta = t0;
    loop {
        let tb = if tu < tv { tu } else { tv };
        let tb = if tb < t1 { tb } else { t1 };
        let tb = if tb > ta { tb } else { ta };
        if !visit(cu, cv, ta - widen(ta), tb + widen(tb)) || tb >= t1 {
            return;
        }
        let w = widen(tb);
        let gap = tu - tv;
        if gap.abs() <= w {
            // Through a corner: the cells beside it, then the one across it.
            let (u, v) = (cu.wrapping_add_signed(su), cv.wrapping_add_signed(sv));
            if u < hi[0] && !visit(u, cv, tb - w, tb + w) {
                return;
            }
            if v < hi[1] && !visit(cu, v, tb - w, tb + w) {
                return;
            }
            (cu, cv) = (u, v);
            tu += du;
            tv += dv;
        } else if gap < 0.0 {
            cu = cu.wrapping_add_signed(su);
            tu += du;
        } else {
            cv = cv.wrapping_add_signed(sv);
            tv += dv;
        }
        // A step below 0 wraps around to beyond `hi`.
        if cu >= hi[0] || cv >= hi[1] {
            return;
        }
        ta = tb;
    }
}

impl Field {
    fn new(h: Heightfield, boxes: &[BoxGeom]) -> Result<(Self, Vec<usize>)> {
        let (nrow, ncol) = (h.nrow, h.ncol);
        if nrow < 2 || ncol < 2 {
            return Err(Error::InvalidConfig {
                field: "ray_caster.hfield",
                reason: format!("must be at least 2 × 2 vertices, got {nrow} × {ncol}"),
            });
        }
        if nrow.saturating_mul(ncol) > MAX_VERTICES {
            return Err(Error::InvalidConfig {
                field: "ray_caster.hfield",
                reason: format!("{nrow} × {ncol} vertices, more than {MAX_VERTICES}"),
            });
        }
        if h.data.len() != nrow * ncol {
            return Err(Error::Shape {
                name: "ray_caster.hfield_data",
                expected: nrow * ncol,
                got: h.data.len(),
            });
        }
        if let Some(i) = h.data.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                name: "ray_caster.hfield_data",
                index: i,
                value: f64::from(h.data[i]),
            });
        }
        crate::error::check_finite("ray_caster.hfield_size", &h.size)?;
        crate::error::check_finite("ray_caster.hfield_pos", &h.pos)?;
        crate::error::check_finite("ray_caster.hfield_mat", &h.mat)?;
        if h.size.iter().any(|&s| s <= 0.0) {
            return Err(Error::InvalidConfig {
                field: "ray_caster.hfield_size",
                reason: format!("must all be > 0 m, got {:?}", h.size),
            });
        }
        let Heightfield {
            size,
            data,
            pos,
            mat,
            ..
        } = h;
        // MuJoCo's own expressions (mj_rayHfield), so that every vertex is the same double.
        let dx = (2.0 * size[0]) / (ncol - 1) as f64;
        let dy = (2.0 * size[1]) / (nrow - 1) as f64;
        let base_pos = [
            pos[0] - mat[2] * size[3] * 0.5,
            pos[1] - mat[5] * size[3] * 0.5,
            pos[2] - mat[8] * size[3] * 0.5,
        ];
        let top_pos = [
            pos[0] + mat[2] * size[2] * 0.5,
            pos[1] + mat[5] * size[2] * 0.5,
            pos[2] + mat[8] * size[2] * 0.5,
        ];
        let mut cell_top = Vec::with_capacity((nrow - 1) * (ncol - 1));
        for r in 0..nrow - 1 {
            for c in 0..ncol - 1 {
                let z = [
                    data[r * ncol + c],
                    data[r * ncol + c + 1],
                    data[(r + 1) * ncol + c],
                    data[(r + 1) * ncol + c + 1],
                ]
                .into_iter()
                .map(|v| f64::from(v) * size[2])
                .fold(f64::NEG_INFINITY, f64::max);
                cell_top.push(z + Z_TOLERANCE);
            }
        }
        let (pu, pv) = (ncol + 1, nrow + 1);
        let (nbu, nbv) = (pu.div_ceil(BLOCK), pv.div_ceil(BLOCK));
        let mut block_top = vec![f64::NEG_INFINITY; nbu * nbv];
        for (i, &t) in cell_top.iter().enumerate() {
            let (r, c) = (i / (ncol - 1), i % (ncol - 1));
            let b = ((r + 1) / BLOCK) * nbu + (c + 1) / BLOCK;
            block_top[b] = block_top[b].max(t);
        }
        let mut field = Self {
            nrow,
            ncol,
            size,
            data,
            pos,
            mat,
            dx,
            dy,
            base_pos,
            base_size: [size[0], size[1], size[3] * 0.5],
            top_pos,
            top_size: [size[0], size[1], size[2] * 0.5],
            pu,
            pv,
            cell_top,
            nbu,
            nbv,
            block_top,
            block_start: Vec::new(),
            block_boxes: Vec::new(),
            box_extent: Vec::new(),
            top: f64::NEG_INFINITY,
        };
        let loose = field.bin_boxes(boxes);
        field.top = field
            .block_top
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        Ok((field, loose))
    }

    /// The padded cell coordinates (u, v) of a point of the geom frame.
    fn padded(&self, local: [f64; 2]) -> [f64; 2] {
        [
            (local[0] + self.size[0]) / self.dx + 1.0,
            (local[1] + self.size[1]) / self.dy + 1.0,
        ]
    }

    /// Puts each box into the blocks its footprint meets and raises their tops to the box's;
    /// returns the boxes that reach beyond the padded grid.
    fn bin_boxes(&mut self, boxes: &[BoxGeom]) -> Vec<usize> {
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); self.nbu * self.nbv];
        let mut loose = Vec::new();
        for (k, g) in boxes.iter().enumerate() {
            let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
            for corner in 0..8 {
                let s = [
                    if corner & 1 == 0 {
                        -g.size[0]
                    } else {
                        g.size[0]
                    },
                    if corner & 2 == 0 {
                        -g.size[1]
                    } else {
                        g.size[1]
                    },
                    if corner & 4 == 0 {
                        -g.size[2]
                    } else {
                        g.size[2]
                    },
                ];
                let m = &g.mat;
                let world = [
                    g.pos[0] + m[0] * s[0] + m[1] * s[1] + m[2] * s[2],
                    g.pos[1] + m[3] * s[0] + m[4] * s[1] + m[5] * s[2],
                    g.pos[2] + m[6] * s[0] + m[7] * s[1] + m[8] * s[2],
                ];
                let (local, _) = ray_map(&self.pos, &self.mat, &world, &[0.0; 3]);
                for i in 0..3 {
                    lo[i] = lo[i].min(local[i]);
                    hi[i] = hi[i].max(local[i]);
                }
            }
            let (a, b) = (self.padded([lo[0], lo[1]]), self.padded([hi[0], hi[1]]));
            let top = hi[2] + Z_TOLERANCE;
            self.box_extent
                .push([a[0] - EPS, b[0] + EPS, a[1] - EPS, b[1] + EPS, top]);
            let inside = a[0] - EPS >= 0.0
                && a[1] - EPS >= 0.0
                && b[0] + EPS <= self.pu as f64
                && b[1] + EPS <= self.pv as f64;
            if !inside || u32::try_from(k).is_err() {
                loose.push(k);
                continue;
            }
            let block =
                |x: f64, n: usize| ((x / BLOCK as f64).floor().max(0.0) as usize).min(n - 1);
            for bv in block(a[1] - EPS, self.nbv)..=block(b[1] + EPS, self.nbv) {
                for bu in block(a[0] - EPS, self.nbu)..=block(b[0] + EPS, self.nbu) {
                    let i = bv * self.nbu + bu;
                    // Checked above: k fits.
                    lists[i].push(k as u32);
                    self.block_top[i] = self.block_top[i].max(top);
                }
            }
        }
        self.block_start = Vec::with_capacity(lists.len() + 1);
        self.block_start.push(0);
        for list in &lists {
            self.block_boxes.extend_from_slice(list);
            self.block_start.push(self.block_boxes.len());
        }
        loose
    }

    /// The two triangles of cell (r, c), their vertices as MuJoCo computes them (geom frame).
    fn triangles(&self, r: usize, c: usize) -> [[[f64; 3]; 3]; 2] {
        let (ncol, s) = (self.ncol, &self.size);
        // Through i64 (one instruction where usize takes a dozen): the same double.
        let vertex = |rr: usize, cc: usize| {
            [
                self.dx * cc as i64 as f64 - s[0],
                self.dy * rr as i64 as f64 - s[1],
                f64::from(self.data[rr * ncol + cc]) * s[2],
            ]
        };
        let (v00, v01, v11, v10) = (
            vertex(r, c),
            vertex(r, c + 1),
            vertex(r + 1, c + 1),
            vertex(r + 1, c),
        );
        [[v00, v01, v11], [v00, v11, v10]]
    }

    /// MuJoCo's test of the top box's side `i` (−x, +x, −y, +y) hit at `t`: whether the hit
    /// lies below the grid's edge there.
    fn below_side(&self, i: usize, t: f64, lpnt: &[f64; 3], lvec: &[f64; 3]) -> bool {
        let (nrow, ncol, s) = (self.nrow, self.ncol, &self.size);
        let z = (lpnt[2] + t * lvec[2]) / s[2];
        let clamp = |y: f64, n: usize| {
            let m = if ((n - 2) as f64) < y.floor() {
                (n - 2) as f64
            } else {
                y.floor()
            };
            if 0.0 > m {
                0.0
            } else {
                m
            }
        };
        // y0 is a whole number in [0, n − 2]: the casts are exact.
        let (y, y0, z0, z1) = if i < 2 {
            let y = (lpnt[1] + t * lvec[1] + s[1]) / self.dy;
            let y0 = clamp(y, nrow);
            let col = if i == 1 { ncol - 1 } else { 0 };
            let at = |row: f64| f64::from(self.data[row.round() as usize * ncol + col]);
            (y, y0, at(y0), at(y0 + 1.0))
        } else {
            let y = (lpnt[0] + t * lvec[0] + s[0]) / self.dx;
            let y0 = clamp(y, ncol);
            let row = if i == 3 { (nrow - 1) * ncol } else { 0 };
            let at = |col: f64| f64::from(self.data[col.round() as usize + row]);
            (y, y0, at(y0), at(y0 + 1.0))
        };
        z < z0 * (y0 + 1.0 - y) + z1 * (y - y0)
    }

    /// The nearest hit of the ray on the heightfield and on the boxes binned in its grid
    /// (MuJoCo's `mj_rayHfield` and `ray_box`), no further than `range`; −1 for none.
    fn cast(
        &self,
        boxes: &[BoxGeom],
        stamps: &mut Stamps,
        pnt: &[f64; 3],
        vec: &[f64; 3],
        range: f64,
    ) -> f64 {
        let (lpnt, lvec) = ray_map(&self.pos, &self.mat, pnt, vec);
        // MuJoCo's test of the top box decides whether the triangles are tested and gives the
        // sides. Where the ray plainly crosses the top box, from above the grid or from inside
        // it, the first is known, and the second matters only past where the ray's shadow
        // leaves the grid: the test is made only if the walk finds nothing nearer.
        let Some(leaves) = self.plainly_enters_top(&lpnt, &lvec) else {
            return self.cast_exactly(boxes, stamps, pnt, vec, range);
        };
        let basis = Some(normal_basis(&lvec));
        let mut best = self.walk(boxes, stamps, pnt, vec, (lpnt, lvec, basis), -1.0, range);
        if best < 0.0 || best >= leaves * (1.0 - T_TOLERANCE) - T_TOLERANCE {
            let (top, all) = ray_box_faces(&self.top_pos, &self.mat, &self.top_size, pnt, vec);
            if top < 0.0 {
                // Not the plain crossing it looked like (rounding at the box's faces).
                return self.cast_exactly(boxes, stamps, pnt, vec, range);
            }
            for (i, &t) in all.iter().take(4).enumerate() {
                if t >= 0.0 && (t < best || best < 0.0) && self.below_side(i, t, &lpnt, &lvec) {
                    best = t;
                }
            }
        }
        self.with_base(best, &lpnt, &lvec, pnt, vec)
    }

    /// Where the ray `lpnt + t·lvec` (geom frame) plainly crosses the top box: from a point
    /// above the grid or inside the box, coming down through its top or bottom face well inside
    /// their edges, so that MuJoCo's test of the box finds that face whatever its rounding.
    /// Returns where the ray's shadow leaves the grid (where the sides begin to matter).
    fn plainly_enters_top(&self, lpnt: &[f64; 3], lvec: &[f64; 3]) -> Option<f64> {
        let (s0, s1, ez) = (self.size[0], self.size[1], self.size[2]);
        let within = |x: f64, y: f64| {
            x.abs() < s0 * (1.0 - T_TOLERANCE) - Z_TOLERANCE
                && y.abs() < s1 * (1.0 - T_TOLERANCE) - Z_TOLERANCE
        };
        let (z, dz) = (lpnt[2], lvec[2]);
        if !(within(lpnt[0], lpnt[1]) && dz < -MINVAL) {
            return None;
        }
        let at = |t: f64| within(lpnt[0] + t * lvec[0], lpnt[1] + t * lvec[1]);
        let face = if z > ez + Z_TOLERANCE {
            (ez - z) / dz
        } else if z > Z_TOLERANCE && z < ez - Z_TOLERANCE {
            -z / dz
        } else {
            return None;
        };
        if !at(face) {
            return None;
        }
        let leaves = |l: f64, v: f64, s: f64| {
            if v > 0.0 {
                (s - l) / v
            } else if v < 0.0 {
                (-s - l) / v
            } else {
                f64::INFINITY
            }
        };
        Some(leaves(lpnt[0], lvec[0], s0).min(leaves(lpnt[1], lvec[1], s1)))
    }

    /// [`Field::cast`] in MuJoCo's order: the top box's test first, the sides, the walk.
    fn cast_exactly(
        &self,
        boxes: &[BoxGeom],
        stamps: &mut Stamps,
        pnt: &[f64; 3],
        vec: &[f64; 3],
        range: f64,
    ) -> f64 {
        let (top, all) = ray_box_faces(&self.top_pos, &self.mat, &self.top_size, pnt, vec);
        let (lpnt, lvec) = ray_map(&self.pos, &self.mat, pnt, vec);
        let basis = (top >= 0.0).then(|| normal_basis(&lvec));
        let mut best = -1.0;
        if basis.is_some() {
            // MuJoCo checks the sides after the triangles and keeps the nearest hit: the same
            // minimum, and found first it shortens the walk.
            for (i, &t) in all.iter().take(4).enumerate() {
                if t >= 0.0 && (t < best || best < 0.0) && self.below_side(i, t, &lpnt, &lvec) {
                    best = t;
                }
            }
        }
        stamps.next_ray();
        best = self.walk(boxes, stamps, pnt, vec, (lpnt, lvec, basis), best, range);
        self.with_base(best, &lpnt, &lvec, pnt, vec)
    }

    /// `best` or MuJoCo's hit on the base box if nearer. The base box lies below the geom
    /// frame's z = 0: a ray that starts above it meets it no sooner than where it comes down to
    /// that height, so its test is made only where that is not beyond `best` (a ray between
    /// two triangles that rounding lets through, a ray from the side or from below).
    fn with_base(
        &self,
        mut best: f64,
        lpnt: &[f64; 3],
        lvec: &[f64; 3],
        pnt: &[f64; 3],
        vec: &[f64; 3],
    ) -> f64 {
        let (z, dz) = (lpnt[2], lvec[2]);
        let above = z > Z_TOLERANCE;
        let beyond =
            dz >= 0.0 || (best >= 0.0 && best < (z / -dz) * (1.0 - T_TOLERANCE) - T_TOLERANCE);
        if !(above && beyond) {
            take(
                &mut best,
                ray_box(&self.base_pos, &self.mat, &self.base_size, pnt, vec),
            );
        }
        best
    }

    /// The walk of [`Field::cast`]: the triangles (where MuJoCo tests them: `basis`) and the
    /// binned boxes along the ray, starting from the nearest hit `best` so far.
    ///
    /// The blocks are walked first, to the first one the ray does not pass above, and the
    /// cells from where the ray comes down to that block's top, every one to the nearest hit
    /// (on level ground, the next cell or two).
    #[allow(clippy::too_many_arguments)] // reason: one ray's state, computed by the caller
    fn walk(
        &self,
        boxes: &[BoxGeom],
        stamps: &mut Stamps,
        pnt: &[f64; 3],
        vec: &[f64; 3],
        (lpnt, lvec, basis): ([f64; 3], [f64; 3], Option<Basis>),
        mut best: f64,
        range: f64,
    ) -> f64 {
        // The stretch of the ray below everything in the grid.
        let (mut t0, mut t1) = (0.0, range);
        let (z, dz) = (lpnt[2], lvec[2]);
        if dz < 0.0 {
            t0 = f64::max(t0, (self.top - z) / dz);
        } else if dz > 0.0 {
            t1 = t1.min((self.top - z) / dz);
        } else if z > self.top {
            return best;
        }
        if t0 > t1 {
            return best;
        }
        let low = |ta: f64, tb: f64| {
            let (za, zb) = (z + ta * dz, z + tb * dz);
            if za < zb {
                za
            } else {
                zb
            }
        };
        let limit = |best: f64| {
            if best >= 0.0 && best < range {
                best
            } else {
                range
            }
        };
        let p = self.padded([lpnt[0], lpnt[1]]);
        let d = [lvec[0] / self.dx, lvec[1] / self.dy];
        let inv = [1.0 / d[0], 1.0 / d[1]];
        let b = BLOCK as f64;
        let mut start = None;
        traverse(
            [p[0] / b, p[1] / b],
            [d[0] / b, d[1] / b],
            [inv[0] * b, inv[1] * b],
            (t0, t1),
            [self.nbu, self.nbv],
            |bu, bv, ta, tb| {
                if ta > limit(best) {
                    return false;
                }
                let top = self.block_top[bv * self.nbu + bu];
                if low(ta, tb) <= top {
                    // A ray coming down passes above the block until it is down to its top.
                    start = Some(if dz < 0.0 { ta.max((top - z) / dz) } else { ta });
                    return false;
                }
                true
            },
        );
        let Some(start) = start else {
            return best;
        };
        let (tri, (b0, b1)) = match basis {
            Some(b) => (true, b),
            None => (false, ([0.0; 3], [0.0; 3])),
        };
        let (ncol, nrow, nbu) = (self.ncol, self.nrow, self.nbu);
        traverse(
            p,
            d,
            inv,
            (start.max(t0), t1),
            [self.pu, self.pv],
            |iu, iv, ta, tb| {
                if ta > limit(best) {
                    return false;
                }
                let z_low = low(ta, tb);
                let blk = (iv / BLOCK) * nbu + iu / BLOCK;
                let (first, last) = (self.block_start[blk], self.block_start[blk + 1]);
                if first < last {
                    for &k in &self.block_boxes[first..last] {
                        let k = k as usize;
                        let [u0, u1, v0, v1, top] = self.box_extent[k];
                        let (u, v) = (iu as i64 as f64, iv as i64 as f64);
                        let meets = u <= u1 && u + 1.0 >= u0 && v <= v1 && v + 1.0 >= v0;
                        if meets && z_low <= top && stamps.first(k) {
                            let g = &boxes[k];
                            take(&mut best, ray_box(&g.pos, &g.mat, &g.size, pnt, vec));
                        }
                    }
                }
                // The padding holds no triangles.
                if tri && iu != 0 && iv != 0 && iu < ncol && iv < nrow {
                    let (r, c) = (iv - 1, iu - 1);
                    if z_low <= self.cell_top[r * (ncol - 1) + c] {
                        for tri in self.triangles(r, c) {
                            take(&mut best, ray_triangle(&tri, &lpnt, &lvec, &b0, &b1));
                        }
                    }
                }
                true
            },
        );
        best
    }
}

impl RayCaster {
    /// A caster over a heightfield (None: boxes only) and boxes, as MuJoCo's model holds them.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for a grid smaller than 2 × 2 or over [`MAX_VERTICES`], or a size
    /// or half-size that is not > 0; [`Error::Shape`] when the elevation data is not
    /// `nrow · ncol` long; [`Error::NonFinite`] for a NaN or infinite input.
    pub fn new(hfield: Option<Heightfield>, boxes: Vec<BoxGeom>) -> Result<Self> {
        for g in &boxes {
            crate::error::check_finite("ray_caster.box_pos", &g.pos)?;
            crate::error::check_finite("ray_caster.box_mat", &g.mat)?;
            crate::error::check_finite("ray_caster.box_size", &g.size)?;
            if g.size.iter().any(|&s| s <= 0.0) {
                return Err(Error::InvalidConfig {
                    field: "ray_caster.box_size",
                    reason: format!("half-sizes must be > 0 m, got {:?}", g.size),
                });
            }
        }
        let (field, loose) = match hfield {
            Some(h) => {
                let (field, loose) = Field::new(h, &boxes)?;
                (Some(field), loose)
            }
            None => (None, (0..boxes.len()).collect()),
        };
        Ok(Self {
            field,
            boxes,
            loose,
        })
    }

    /// The caster of `terrain`'s grid and boxes as `envs.terrain.Terrain` gives them to MuJoCo:
    /// the heightfield's geom at the grid's centre and lowest height, unrotated, its elevation
    /// normalised over the grid's height range and rounded to float32 (as MuJoCo stores it), a
    /// base `base_depth` \[m\] deep; axis-aligned boxes. A perceived map casts as its grid.
    ///
    /// # Errors
    /// As [`RayCaster::new`] (a `base_depth` that is not > 0).
    pub fn from_terrain(terrain: &TerrainMap, base_depth: f64) -> Result<Self> {
        crate::error::check_finite("ray_caster.base_depth", &[base_depth])?;
        let (nrow, ncol) = terrain.shape();
        let (dx, dy) = terrain.spacing();
        let (x_min, y_min) = terrain.origin();
        let heights = terrain.heights();
        let lo = heights.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = heights.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        // MuJoCo needs an elevation > 0; a level grid's data is all 0 then.
        let scale = if hi > lo { hi - lo } else { 1.0 };
        let (rx, ry) = (0.5 * dx * (ncol - 1) as f64, 0.5 * dy * (nrow - 1) as f64);
        let hfield = Heightfield {
            nrow,
            ncol,
            size: [rx, ry, scale, base_depth],
            data: heights
                .iter()
                .map(|&h| ((h - lo) / scale).clamp(0.0, 1.0) as f32)
                .collect(),
            pos: [x_min + rx, y_min + ry, lo],
            mat: IDENTITY,
        };
        let boxes = terrain
            .boxes()
            .iter()
            .map(|&(pos, size)| BoxGeom {
                pos,
                mat: IDENTITY,
                size,
            })
            .collect();
        Self::new(Some(hfield), boxes)
    }

    /// Number of box geoms.
    #[must_use]
    pub fn num_boxes(&self) -> usize {
        self.boxes.len()
    }

    fn cast_one(&self, stamps: &mut Stamps, pnt: &[f64; 3], vec: &[f64; 3], range: f64) -> f64 {
        // mj_multiRay's test of the ray's length.
        if dot3(vec, vec) < MINVAL {
            return -1.0;
        }
        stamps.next_ray();
        let mut best = -1.0;
        for &k in &self.loose {
            let g = &self.boxes[k];
            take(&mut best, ray_box(&g.pos, &g.mat, &g.size, pnt, vec));
        }
        if let Some(field) = &self.field {
            let limit = if best >= 0.0 { best.min(range) } else { range };
            take(&mut best, field.cast(&self.boxes, stamps, pnt, vec, limit));
        }
        if best >= 0.0 && best <= range {
            best
        } else {
            -1.0
        }
    }

    /// The distance from `origin` \[m, world\] along `direction` to the nearest hit within
    /// `max_range` (units of `direction`'s length: metres for a unit vector), None without one.
    ///
    /// # Errors
    /// [`Error::NonFinite`] for a NaN or infinite input; [`Error::InvalidConfig`] for a
    /// `max_range` that is not > 0.
    ///
    /// # Examples
    /// ```
    /// use quadgait::raycast::RayCaster;
    /// use quadgait::terrain::TerrainMap;
    /// let ground = TerrainMap::new(vec![0.0, 0.0, 0.1, 0.1], 2, 2, [0.0, 0.0], [1.0, 1.0], vec![])?;
    /// let caster = RayCaster::from_terrain(&ground, 0.5)?;
    /// let d = caster.cast([0.5, 0.5, 1.0], [0.0, 0.0, -1.0], 3.0)?.expect("a hit");
    /// assert!((d - 0.95).abs() < 1e-6); // the plane z = 0.1 y
    /// # Ok::<(), quadgait::Error>(())
    /// ```
    pub fn cast(
        &self,
        origin: [f64; 3],
        direction: [f64; 3],
        max_range: f64,
    ) -> Result<Option<f64>> {
        let mut out = [0.0];
        self.cast_many(origin, &[direction], max_range, &mut out)?;
        Ok((out[0] >= 0.0).then_some(out[0]))
    }

    /// Casts every ray of `directions` from `origin` \[m, world\] (a scan's pattern), writing
    /// each one's distance to its nearest hit within `max_range` into `distances` (−1 for
    /// none, as `mj_multiRay`); returns how many hit.
    ///
    /// # Errors
    /// [`Error::Shape`] when `distances` is not as long as `directions`; [`Error::NonFinite`]
    /// for a NaN or infinite input (named `ray.origin`, `ray.directions` with the flat index);
    /// [`Error::InvalidConfig`] for a `max_range` that is not > 0. Nothing is written then.
    pub fn cast_many(
        &self,
        origin: [f64; 3],
        directions: &[[f64; 3]],
        max_range: f64,
        distances: &mut [f64],
    ) -> Result<usize> {
        if distances.len() != directions.len() {
            return Err(Error::Shape {
                name: "ray.distances",
                expected: directions.len(),
                got: distances.len(),
            });
        }
        crate::error::check_finite("ray.origin", &origin)?;
        if let Some((i, j)) = directions
            .iter()
            .enumerate()
            .find_map(|(i, d)| d.iter().position(|v| !v.is_finite()).map(|j| (i, j)))
        {
            return Err(Error::NonFinite {
                name: "ray.directions",
                index: 3 * i + j,
                value: directions[i][j],
            });
        }
        if !(max_range.is_finite() && max_range > 0.0) {
            return Err(Error::InvalidConfig {
                field: "ray.max_range",
                reason: format!("must be a finite distance > 0, got {max_range}"),
            });
        }
        let mut stamps = Stamps::new(self.boxes.len());
        let mut hits = 0;
        for (out, dir) in distances.iter_mut().zip(directions) {
            *out = self.cast_one(&mut stamps, &origin, dir, max_range);
            hits += usize::from(*out >= 0.0);
        }
        Ok(hits)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The nearest hit by brute force: every triangle of the grid, the sides, the base box and
    /// every box, as MuJoCo's `mj_rayHfield` and `mj_ray` test them (no traversal).
    fn brute_force(caster: &RayCaster, pnt: [f64; 3], vec: [f64; 3]) -> f64 {
        let mut best = -1.0;
        for g in &caster.boxes {
            take(&mut best, ray_box(&g.pos, &g.mat, &g.size, &pnt, &vec));
        }
        if let Some(f) = &caster.field {
            let mut x = ray_box(&f.base_pos, &f.mat, &f.base_size, &pnt, &vec);
            let (top, all) = ray_box_faces(&f.top_pos, &f.mat, &f.top_size, &pnt, &vec);
            if top >= 0.0 {
                let (lpnt, lvec) = ray_map(&f.pos, &f.mat, &pnt, &vec);
                let (b0, b1) = normal_basis(&lvec);
                for r in 0..f.nrow - 1 {
                    for c in 0..f.ncol - 1 {
                        for tri in f.triangles(r, c) {
                            take(&mut x, ray_triangle(&tri, &lpnt, &lvec, &b0, &b1));
                        }
                    }
                }
                for (i, &t) in all.iter().take(4).enumerate() {
                    if t >= 0.0 && (t < x || x < 0.0) && f.below_side(i, t, &lpnt, &lvec) {
                        x = t;
                    }
                }
            }
            take(&mut best, x);
        }
        best
    }

    /// A small deterministic uniform sampler (a 64-bit LCG).
    struct Uniform(u64);
    impl Uniform {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
    }

    /// Rough ground on a 30 × 20 grid (5 cm), with a step of boxes, one rotated box and one box
    /// reaching past the grid.
    fn rough() -> RayCaster {
        let (nrow, ncol) = (20, 30);
        let mut u = Uniform(3);
        let heights: Vec<f64> = (0..nrow * ncol)
            .map(|i| 0.3 * ((i % ncol) as f64 * 0.2).sin() + 0.05 * u.next())
            .collect();
        let terrain =
            TerrainMap::new(heights, nrow, ncol, [-0.5, -0.4], [0.05, 0.05], vec![]).expect("grid");
        let mut caster = RayCaster::from_terrain(&terrain, 0.5).expect("caster");
        let (c, s) = (0.3f64.cos(), 0.3f64.sin());
        let boxes = vec![
            BoxGeom {
                pos: [0.2, 0.0, 0.3],
                mat: IDENTITY,
                size: [0.1, 0.42, 0.1],
            },
            BoxGeom {
                pos: [0.5, 0.1, 0.2],
                mat: [c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0],
                size: [0.08, 0.05, 0.3],
            },
            BoxGeom {
                pos: [1.0, 0.3, 0.1],
                mat: IDENTITY,
                size: [0.2, 0.2, 0.2],
            },
        ];
        let field = caster.field.take().map(|f| Heightfield {
            nrow: f.nrow,
            ncol: f.ncol,
            size: f.size,
            data: f.data,
            pos: f.pos,
            mat: f.mat,
        });
        caster = RayCaster::new(field, boxes).expect("caster");
        caster
    }

    #[test]
    fn the_walk_finds_what_every_triangle_and_box_gives() {
        let caster = rough();
        assert_eq!(caster.loose, vec![2], "the box past the grid's edge");
        let mut u = Uniform(11);
        let (mut hits, mut misses) = (0, 0);
        for k in 0..20_000 {
            // From above, from inside the terrain's height range, from outside the grid, and a
            // few straight down or level.
            let pnt = [
                -0.8 + 2.4 * u.next(),
                -0.7 + 1.4 * u.next(),
                -0.2 + 1.4 * u.next(),
            ];
            let mut vec = [u.next() - 0.5, u.next() - 0.5, -u.next()];
            match k % 50 {
                0 => vec = [0.0, 0.0, -1.0],
                1 => vec[2] = 0.0,
                2 => vec = [0.0, vec[1], vec[2]],
                _ => {}
            }
            let want = brute_force(&caster, pnt, vec);
            let got = caster.cast(pnt, vec, 10.0).expect("finite").unwrap_or(-1.0);
            let want = if want > 10.0 { -1.0 } else { want };
            assert_eq!(
                got.to_bits(),
                want.to_bits(),
                "ray {k} from {pnt:?} along {vec:?}"
            );
            if got >= 0.0 {
                hits += 1;
            } else {
                misses += 1;
            }
        }
        assert!(
            hits > 5_000 && misses > 5_000,
            "{hits} hits, {misses} misses"
        );
    }

    #[test]
    fn a_level_grid_and_a_box_are_hit_where_expected() {
        let ground = TerrainMap::new(
            vec![0.2; 9],
            3,
            3,
            [0.0, 0.0],
            [1.0, 1.0],
            vec![([1.5, 1.5, 0.25], [0.2, 0.2, 0.25])],
        )
        .expect("grid");
        let caster = RayCaster::from_terrain(&ground, 0.5).expect("caster");
        let down = |x: f64, y: f64| caster.cast([x, y, 2.0], [0.0, 0.0, -1.0], 5.0).expect("ok");
        assert!((down(0.3, 0.7).expect("hit") - 1.8).abs() < 1e-12);
        assert!(
            (down(1.5, 1.6).expect("hit") - 1.5).abs() < 1e-12,
            "the box top"
        );
        assert_eq!(down(3.0, 0.5), None, "beyond the grid");
        let slant = caster
            .cast([0.0, 0.5, 1.2], [0.6, 0.0, -0.8], 5.0)
            .expect("ok")
            .expect("hit");
        assert!((slant - 1.25).abs() < 1e-12);
        assert_eq!(
            caster
                .cast([0.0, 0.5, 1.2], [0.6, 0.0, -0.8], 1.0)
                .expect("ok"),
            None
        );
        assert_eq!(
            caster
                .cast([0.5, 0.5, 1.0], [0.0, 0.0, 0.0], 5.0)
                .expect("ok"),
            None
        );
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let caster = rough();
        assert!(matches!(
            caster.cast([f64::NAN, 0.0, 1.0], [0.0, 0.0, -1.0], 3.0),
            Err(Error::NonFinite {
                name: "ray.origin",
                ..
            })
        ));
        assert!(matches!(
            caster.cast_many(
                [0.0; 3],
                &[[0.0, 0.0, -1.0], [0.0, f64::INFINITY, 0.0]],
                3.0,
                &mut [0.0; 2]
            ),
            Err(Error::NonFinite {
                name: "ray.directions",
                index: 4,
                ..
            })
        ));
        assert!(matches!(
            caster.cast([0.0; 3], [0.0, 0.0, -1.0], 0.0),
            Err(Error::InvalidConfig {
                field: "ray.max_range",
                ..
            })
        ));
        assert!(matches!(
            caster.cast_many([0.0; 3], &[[0.0, 0.0, -1.0]], 3.0, &mut [0.0; 2]),
            Err(Error::Shape { .. })
        ));
        let field = |data: Vec<f32>, size: [f64; 4]| Heightfield {
            nrow: 2,
            ncol: 2,
            size,
            data,
            pos: [0.0; 3],
            mat: IDENTITY,
        };
        assert!(matches!(
            RayCaster::new(Some(field(vec![0.0; 3], [1.0; 4])), vec![]),
            Err(Error::Shape { .. })
        ));
        assert!(matches!(
            RayCaster::new(Some(field(vec![0.0; 4], [1.0, 1.0, 0.0, 1.0])), vec![]),
            Err(Error::InvalidConfig { .. })
        ));
        assert!(matches!(
            RayCaster::new(Some(field(vec![0.0, f32::NAN, 0.0, 0.0], [1.0; 4])), vec![]),
            Err(Error::NonFinite { .. })
        ));
        let flat = BoxGeom {
            pos: [0.0; 3],
            mat: IDENTITY,
            size: [1.0, 0.0, 1.0],
        };
        assert!(matches!(
            RayCaster::new(None, vec![flat]),
            Err(Error::InvalidConfig { .. })
        ));
    }
}
