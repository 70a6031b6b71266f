//! Terrain-aware foothold selection: moves the heuristic's foothold to the best safe spot of the
//! height map within the leg's reach (the paper's future work, "perception-based foothold
//! selection").
//!
//! The heuristic ([`crate::foothold`]) knows where the foot should go for balance; it does not
//! look at what is there. On rough ground the spot it picks may be a steep facet or an edge; over
//! a gap it is the gap. A foot on a facet tilted by α holds a vertical load only with friction ≥
//! tan α. On the incline scenario's 30° course (2 cm roughness on a 10 cm lattice) a foot's 3 cm
//! footprint tilts by 20.5–38° (5th–95th percentile, up to 45°): a third of the spots (32 %) are
//! steeper than the 32.9° that the MPC's friction pyramid (μ 0.7, octagon: 0.647) allows a
//! vertical load, and 4 % steeper than the feet's μ 0.8 holds.
//!
//! **Safe spots.** A candidate is safe when the map knows it, it is not in a hole (more than
//! `hole_depth` below the bridged ground, [`crate::holes`], at the nominal foothold or under the
//! hip: the floor of a gap is level, so only its depth gives it away), its footprint is no steeper than the friction cone holds (`tan tilt ≤ μ`), and no
//! point of the footprint or of the disc `footprint + margin` around it (sampled on two rings)
//! is unseen or lies more than `edge_height` off the footprint's plane: the disc is the foot
//! sphere's size plus what the swing's tracking may miss by, so a safe foot lands clear of every
//! edge and hole.
//!
//! **Cost.** Among the candidates on a world-fixed lattice within `reach` of the heuristic's
//! foothold (and `lateral_reach` of it across the heading), `hip_reach` of the hip at touchdown,
//! and at least `min_half_width` from the body's centre line on the leg's own side:
//!
//! ```text
//! cost = (tan(tilt of the footprint's plane) − n/footprint)⁺  friction a vertical load needs
//!      + edge_weight · (max |residual| − n)⁺ / footprint       height off that plane: edges
//!      + distance_weight · (|c − nominal| / radius)²            stay near the balance foothold
//!      + stick_weight · |c − previous| / radius                 do not hop between near-equal spots
//! ```
//!
//! where `n` is `NOISE_SIGMAS` (2) standard deviations of the map's height at the nominal foothold
//! ([`SearchQuery::map_sigma`], 0 on an exact map): tilt and residual that a perceived map's noise
//! alone gives are no reason to move. The cheapest safe one wins. Candidates are scored nearest
//! first, and the scan stops once the distance term alone reaches the best cost so far: on safe
//! ground only the nominal foothold and the first ring are scored, and a first search keeps the
//! nominal foothold exactly on flat ground. When no candidate within reach is safe, the foot steps
//! back onto the safest spot within `radius` of where it lifted off, if one is safe (a shorter
//! step); else (a gap wider than the reach) the cheapest candidate within `radius` is taken, as
//! without safety, and [`SelectedFoothold::safe`] says so; the controller then stops the body
//! before such a gap ([`crate::control`]).
//!
//! The footprint's plane is the least-squares plane through the height at the candidate and at
//! four points `footprint` away (the foot sphere rests on a patch, not a point, and on a
//! heightfield a point's normal is one triangle's). The lattice is fixed in the world so that, as
//! the heuristic's foothold drifts during a swing, the chosen spot stays put instead of sliding
//! with it.

use nalgebra::{Vector2, Vector3};

use crate::error::Result;
use crate::holes::{bridged_height, HOLE_DEPTH};
use crate::reference::fit_plane;
use crate::terrain::TerrainMap;

/// Search settings; `radius` 0 turns the search off (the heuristic's foothold as it is).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootholdSearch {
    /// Scale of the distance cost, and the farthest an unsafe choice moves \[m\], in [0, 0.2];
    /// default 0.08.
    pub radius: f64,
    /// Farthest a safe choice may lie from the heuristic's foothold \[m\], in [0, 0.5]; default
    /// 0.25 (a gap's half-width plus the margins: the widest gap of the `gaps` kind is 0.40 m).
    pub reach: f64,
    /// Farthest a choice may lie from the hip at touchdown, horizontally \[m\], in [0.05, 0.6];
    /// default 0.35: Spot's leg (0.32 m thigh, 0.34 m shin) reaches 0.37 m out at the nominal
    /// 0.46 m body height.
    pub hip_reach: f64,
    /// Farthest a choice may lie sideways (across the heading) from the heuristic's foothold
    /// \[m\], in [0, 0.5]; default 0.2: a foot in the middle of a stone field's lanes (17.5 cm
    /// at level 0.5, 23.75 cm at 0.75) gets out by half a lane plus the margin. Unlimited, the
    /// search put a left foot under the right one on the stones (the trot fell, legs crossed).
    pub lateral_reach: f64,
    /// Least distance of a foot from the body's centre line on its own side \[m\], in [0, 0.3];
    /// default 0.04: the feet never cross.
    pub min_half_width: f64,
    /// Lattice spacing of the candidates \[m\], in [0.005, 0.1]; default 0.02.
    pub spacing: f64,
    /// Distance from a candidate to the four points of its footprint \[m\]; default 0.03 (the foot
    /// sphere's radius is 0.036 m, and it rests on the patch within about that).
    pub footprint: f64,
    /// Clearance kept between the footprint and an edge or hole \[m\], in [0, 0.2]; default 0.045:
    /// the ring `footprint + margin` = 0.075 m is the foot sphere's 0.036 m radius plus a swing
    /// tracking error of 4 cm.
    pub margin: f64,
    /// Largest height off the footprint's plane within that ring \[m\], in [0.005, 0.5]; default
    /// 0.03. On a perceived map a narrow slot reads as a shallow dip (rays hit its far wall a
    /// few centimetres below the rim): against 0.05, 0.03 took the trot over the 0.5 stepping
    /// stones in 7 of 10 seeds instead of 3, and up the 0.75 incline in 8 instead of 6; 0.02
    /// lost stones again (6 of 10), the fused map's own noise then reading as edges.
    pub edge_height: f64,
    /// Depth below its rims from which a dip is a hole \[m\], in [0.05, 2]; default
    /// [`HOLE_DEPTH`].
    pub hole_depth: f64,
    /// Widest hole the gait steps over \[m\], in [0, 1]; a wider one ahead stops the body before
    /// it. Default 0.45: the farthest a foot can be moved on (`reach`) on either side of a gap,
    /// less the margins.
    pub max_gap: f64,
    /// Weight of the footprint's height residual (per metre of footprint); default 1.0.
    pub edge_weight: f64,
    /// Weight of the squared distance from the nominal foothold, per radius²; default 0.25.
    pub distance_weight: f64,
    /// Weight of the distance from the previous choice, per radius; default 0.1.
    pub stick_weight: f64,
}

impl Default for FootholdSearch {
    fn default() -> Self {
        Self {
            radius: 0.08,
            reach: 0.25,
            hip_reach: 0.35,
            lateral_reach: 0.2,
            min_half_width: 0.04,
            spacing: 0.02,
            footprint: 0.03,
            margin: 0.045,
            edge_height: 0.03,
            hole_depth: HOLE_DEPTH,
            max_gap: 0.45,
            edge_weight: 1.0,
            distance_weight: 0.25,
            stick_weight: 0.1,
        }
    }
}

/// A selected foothold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SelectedFoothold {
    /// The chosen ground point \[m\] (height from the map).
    pub position: Vector3<f64>,
    /// The map's unit normal there (the MPC's friction cone axis).
    pub normal: Vector3<f64>,
    /// The candidate's cost (module docs).
    pub cost: f64,
    /// Whether the spot is safe (module docs); false when none within reach is.
    pub safe: bool,
}

/// Where the foot should go and what it can reach, for one search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchQuery {
    /// The heuristic's foothold (a ground point, world frame) \[m\].
    pub nominal: Vector3<f64>,
    /// The hip's horizontal position at touchdown (world frame) \[m\].
    pub hip: Vector2<f64>,
    /// The previous choice for this swing, if any.
    pub previous: Option<Vector2<f64>>,
    /// The friction coefficient the MPC's cone assumes: steeper footprints are not safe.
    pub mu: f64,
    /// Standard deviation of the map's heights at the heuristic's foothold \[m\]; 0 on an exact
    /// map. Tilt and residual within `NOISE_SIGMAS` (2) of it cost nothing (module docs).
    pub map_sigma: f64,
    /// The body's centre (horizontal, world frame) \[m\].
    pub centre: Vector2<f64>,
    /// The unit vector to the body's left (horizontal, world frame).
    pub left: Vector2<f64>,
    /// The leg's side: +1 for a left leg, −1 for a right one.
    pub side: f64,
    /// Where the swinging foot lifted off (horizontal, world frame) \[m\], if known: the spot to
    /// step back onto when nothing safe lies within reach of the nominal foothold.
    pub lift_off: Option<Vector2<f64>>,
}

/// A candidate's score.
struct Score {
    cost: f64,
    safe: bool,
    /// Seen, and no hole's floor.
    solid: bool,
    height: f64,
}

impl FootholdSearch {
    /// No search: the heuristic's foothold as it is.
    #[must_use]
    pub fn off() -> Self {
        Self {
            radius: 0.0,
            ..Self::default()
        }
    }

    /// Whether the search moves footholds at all.
    #[must_use]
    pub fn is_on(&self) -> bool {
        self.radius > 0.0
    }

    /// Checks every field's range.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`](crate::Error::InvalidConfig) naming the first field out of range
    /// (`foothold_search.*`).
    pub fn validate(&self) -> Result<()> {
        let checks: [(&'static str, f64, f64, f64); 14] = [
            ("foothold_search.radius", self.radius, 0.0, 0.2),
            ("foothold_search.reach", self.reach, 0.0, 0.5),
            ("foothold_search.hip_reach", self.hip_reach, 0.05, 0.6),
            (
                "foothold_search.lateral_reach",
                self.lateral_reach,
                0.0,
                0.5,
            ),
            (
                "foothold_search.min_half_width",
                self.min_half_width,
                0.0,
                0.3,
            ),
            ("foothold_search.spacing", self.spacing, 0.005, 0.1),
            ("foothold_search.footprint", self.footprint, 0.005, 0.1),
            ("foothold_search.margin", self.margin, 0.0, 0.2),
            ("foothold_search.edge_height", self.edge_height, 0.005, 0.5),
            ("foothold_search.hole_depth", self.hole_depth, 0.05, 2.0),
            ("foothold_search.max_gap", self.max_gap, 0.0, 1.0),
            ("foothold_search.edge_weight", self.edge_weight, 0.0, 100.0),
            (
                "foothold_search.distance_weight",
                self.distance_weight,
                0.0,
                100.0,
            ),
            (
                "foothold_search.stick_weight",
                self.stick_weight,
                0.0,
                100.0,
            ),
        ];
        crate::error::check_ranges(&checks)
    }

    /// The cheapest safe candidate for `query` on `map` (module docs).
    #[must_use]
    pub fn select(&self, query: &SearchQuery, map: &TerrainMap) -> SelectedFoothold {
        let here = query.nominal.xy();
        // The ground the foot steps from and towards, over any hole: a spot far below both is a
        // hole's floor (a stair's step down, or a pit, is shallower than a hole).
        let ground = bridged_height(map, here.x, here.y, self.hole_depth)
            .0
            .max(bridged_height(map, query.hip.x, query.hip.y, self.hole_depth).0);
        let chosen = |c: Vector2<f64>, score: &Score| SelectedFoothold {
            position: Vector3::new(c.x, c.y, score.height),
            normal: map.height_and_normal(c.x, c.y).1,
            cost: score.cost,
            safe: score.safe,
        };
        if !self.is_on() {
            return chosen(here, &self.score(here, query, ground, map));
        }
        // A choice already made for this swing moves on by at most `radius` while a safe spot
        // the hip reaches lies there, however far the heuristic's foothold has moved: as that
        // drifts across a gap, the choice would otherwise flip from one rim to the other in
        // mid-swing, and the foot, already on its way, lands in between (measured: a bound's
        // hind feet in the second gap of `gaps` at level 0.5, and its front feet before the
        // stones of `stepping_stones` at 0.25, every seed).
        if let Some(previous) = query.previous {
            let near = self.lattice(previous, self.radius, here);
            if let Some((c, score)) = self.cheapest_safe(&near, f64::INFINITY, query, ground, map) {
                return chosen(c, &score);
            }
        }
        // The nominal foothold first, then the lattice nearest first.
        let mut candidates = vec![(0.0, here)];
        candidates.extend(self.lattice(here, self.reach.max(self.radius), here));
        if let Some((c, score)) = self.cheapest_safe(&candidates, self.reach, query, ground, map) {
            return chosen(c, &score);
        }
        // Nothing safe within reach: a shorter step, back onto a safe spot near the one the
        // foot lifted off from. Measured: a trot's hind foot before a 31 cm gap (gaps at
        // 0.75), whose nominal foothold lay in the gap with both rims just beyond reach, went
        // for the gap's floor until the nominal moved back within reach of the near rim, by
        // then too late in the swing to return (5 of 20 seeds).
        if let Some(lift_off) = query.lift_off {
            // Within `radius` of it: the lift-off spot itself may have its disc on the rim.
            let mut near = vec![(0.0, lift_off)];
            near.extend(self.lattice(lift_off, self.radius, lift_off));
            if let Some((c, score)) = self.cheapest_safe(&near, self.radius, query, ground, map) {
                return chosen(c, &score);
            }
        }
        // Nothing safe within reach: the cheapest spot within the radius that the map has seen
        // and that is no hole's floor (an edge or a steep facet beats a gap), else the cheapest.
        let rank = |score: &Score| (!score.solid, score.cost);
        let mut best = (here, self.score(here, query, ground, map));
        for &(d, c) in candidates.iter().skip(1) {
            if d <= self.radius {
                let score = self.score(c, query, ground, map);
                if rank(&score) < rank(&best.1) {
                    best = (c, score);
                }
            }
        }
        best.1.safe = false;
        chosen(best.0, &best.1)
    }

    /// The lattice points within `radius` of `centre`, each with its distance from `nominal`,
    /// nearest to `nominal` first.
    fn lattice(
        &self,
        centre: Vector2<f64>,
        radius: f64,
        nominal: Vector2<f64>,
    ) -> Vec<(f64, Vector2<f64>)> {
        let s = self.spacing;
        let steps = (radius / s).floor() as i64 + 1;
        let (i0, j0) = ((centre.x / s).round() as i64, (centre.y / s).round() as i64);
        let mut points = Vec::new();
        for i in (i0 - steps)..=(i0 + steps) {
            for j in (j0 - steps)..=(j0 + steps) {
                let c = Vector2::new(i as f64 * s, j as f64 * s);
                if (c - centre).norm() <= radius {
                    points.push(((c - nominal).norm(), c));
                }
            }
        }
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        points
    }

    /// The cheapest safe candidate of `candidates` (distance from the nominal foothold, point;
    /// nearest first) within `reach` of the nominal foothold and `hip_reach` of the hip, with
    /// its score, if any.
    fn cheapest_safe(
        &self,
        candidates: &[(f64, Vector2<f64>)],
        reach: f64,
        query: &SearchQuery,
        ground: f64,
        map: &TerrainMap,
    ) -> Option<(Vector2<f64>, Score)> {
        let mut best: Option<(Vector2<f64>, Score)> = None;
        for &(d, c) in candidates {
            let distance_cost = self.distance_weight * (d / self.radius).powi(2);
            if best.as_ref().is_some_and(|(_, b)| b.cost <= distance_cost) {
                break;
            }
            let sideways = (c - query.nominal.xy()).dot(&query.left);
            let own_side = query.side * (c - query.centre).dot(&query.left);
            if d > reach
                || (c - query.hip).norm() > self.hip_reach
                || sideways.abs() > self.lateral_reach
                || own_side < self.min_half_width
            {
                continue;
            }
            let score = self.score(c, query, ground, map);
            if score.safe && best.as_ref().is_none_or(|(_, b)| score.cost < b.cost) {
                best = Some((c, score));
            }
        }
        best
    }

    /// Candidate `c` scored for `query` (module docs); `ground` is the higher of the bridged
    /// heights at the nominal foothold and under the hip.
    fn score(&self, c: Vector2<f64>, query: &SearchQuery, ground: f64, map: &TerrainMap) -> Score {
        let h = map.height(c.x, c.y);
        let d = self.footprint;
        let mut samples = [([0.0, 0.0], h); 5];
        for (k, (dx, dy)) in [(d, 0.0), (-d, 0.0), (0.0, d), (0.0, -d)]
            .into_iter()
            .enumerate()
        {
            samples[k + 1] = ([dx, dy], map.height(c.x + dx, c.y + dy));
        }
        let [a, b, cy] = fit_plane(&samples);
        let off_plane = |[x, y]: [f64; 2], z: f64| (z - (a + b * x + cy * y)).abs();
        let residual = samples
            .iter()
            .map(|&(xy, z)| off_plane(xy, z))
            .fold(0.0, f64::max);
        let tilt = b.hypot(cy);
        // What the map's own noise gives a flat footprint (a slope component is the difference
        // of two heights `2 d` apart; the residual is one height's error) is no reason to move.
        let noise = NOISE_SIGMAS * query.map_sigma;
        let (dist, moved) = if self.is_on() {
            let moved = query.previous.map_or(0.0, |p| (c - p).norm() / self.radius);
            ((c - query.nominal.xy()).norm() / self.radius, moved)
        } else {
            (0.0, 0.0)
        };
        let cost = (tilt - noise / d).max(0.0)
            + self.edge_weight * (residual - noise).max(0.0) / d
            + self.distance_weight * dist * dist
            + self.stick_weight * moved;
        let solid = h >= ground - self.hole_depth && map.is_known(c.x, c.y);
        let mut safe = solid && tilt <= query.mu && residual <= self.edge_height;
        if safe {
            // The footprint and the disc around it: seen, and clear of edges and holes (a
            // perceived map does not know a gap's floor hidden behind its rim, nor what no ray
            // reached). The disc is sampled on rings at half the margin and at the whole of it:
            // the outer ring alone stepped over the 3–6 cm unseen strip that a perceived map
            // leaves between stepping stones, where the fusion blurs the rim into a 27° ramp
            // the footprint's plane matches (measured: a trot's foot chosen 1 cm from a rim).
            safe = samples[1..]
                .iter()
                .all(|&([dx, dy], _)| map.is_known(c.x + dx, c.y + dy))
                && RING_RADII.iter().all(|&fraction| {
                    let r = self.footprint + fraction * self.margin;
                    RING.iter().all(|&[ux, uy]| {
                        let (x, y) = (c.x + r * ux, c.y + r * uy);
                        map.is_known(x, y)
                            && off_plane([r * ux, r * uy], map.height(x, y)) <= self.edge_height
                    })
                });
        }
        Score {
            cost,
            safe,
            solid,
            height: h,
        }
    }
}

/// Standard deviations of the map's height noise below which a footprint's tilt and residual
/// are not counted in its cost: on a perceived map each fused vertex is off by 5–10 mm, which
/// tilts a 3 cm footprint by 0.1–0.3 and costs as much as a move of 5–9 cm would, so the
/// search moved the feet that far on level treads, scan after scan (stairs at 0.75, bound).
const NOISE_SIGMAS: f64 = 2.0;

/// Radii of the rings around a footprint checked for edges and holes, as fractions of the margin
/// beyond the footprint (2.25 cm apart at the default margin: finer than the unseen strip the
/// fusion leaves at a 2 cm grid's rim, which spans at least one cell).
const RING_RADII: [f64; 2] = [0.5, 1.0];

/// Eight unit directions: the rings around a footprint checked for edges and holes.
const RING: [[f64; 2]; 8] = [
    [1.0, 0.0],
    [
        std::f64::consts::FRAC_1_SQRT_2,
        std::f64::consts::FRAC_1_SQRT_2,
    ],
    [0.0, 1.0],
    [
        -std::f64::consts::FRAC_1_SQRT_2,
        std::f64::consts::FRAC_1_SQRT_2,
    ],
    [-1.0, 0.0],
    [
        -std::f64::consts::FRAC_1_SQRT_2,
        -std::f64::consts::FRAC_1_SQRT_2,
    ],
    [0.0, -1.0],
    [
        std::f64::consts::FRAC_1_SQRT_2,
        -std::f64::consts::FRAC_1_SQRT_2,
    ],
];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::Error;
    use crate::holes::tests::{grid, trench};

    fn query(map: &TerrainMap, x: f64, y: f64) -> SearchQuery {
        // A left leg of a body heading +x whose centre line runs 0.2 m to the right.
        SearchQuery {
            nominal: Vector3::new(x, y, map.height(x, y)),
            hip: Vector2::new(x, y),
            previous: None,
            mu: 0.7,
            map_sigma: 0.0,
            centre: Vector2::new(x, y - 0.2),
            left: Vector2::y(),
            side: 1.0,
            lift_off: None,
        }
    }

    /// A perceived map on a 2 cm grid over x in [0, 2] m whose vertices at x have been seen at
    /// height `seen(x)`, and the others not (they hold the prior, 0).
    fn perceived(seen: impl Fn(f64) -> Option<f64>) -> TerrainMap {
        let exact = grid(0.0, 2.0, |_, _| 0.0);
        let mut map = exact.unknown_like(0.02, 0.0).expect("a grid");
        let (nrow, ncol) = map.shape();
        for index in 0..nrow * ncol {
            if let Some(h) = seen((index % ncol) as f64 * 0.02) {
                map.set_vertex_height(index, h);
            }
        }
        map
    }

    /// Distance from `p` to the nearest point of the map whose height differs from `p`'s by
    /// more than 5 cm, searched on a 5 mm grid within 0.2 m.
    fn clearance(map: &TerrainMap, p: Vector3<f64>) -> f64 {
        let mut nearest = f64::INFINITY;
        for i in -40..=40 {
            for j in -40..=40 {
                let (dx, dy) = (0.005 * f64::from(i), 0.005 * f64::from(j));
                if (map.height(p.x + dx, p.y + dy) - p.z).abs() > 0.05 {
                    nearest = nearest.min(dx.hypot(dy));
                }
            }
        }
        nearest
    }

    #[test]
    fn a_perceived_maps_noise_does_not_move_the_foot() {
        // Level ground with 6 mm of height noise per vertex, as a fused map has it.
        let mut state = 11u64;
        let mut noise = move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1);
            0.012 * (((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5) * 3f64.sqrt()
        };
        let heights: Vec<f64> = (0..401 * 201).map(|_| noise()).collect();
        let map = TerrainMap::new(heights, 201, 401, [-1.0, -1.0], [0.01, 0.01], vec![])
            .expect("a valid grid");
        let search = FootholdSearch::default();
        let moved = |sigma: f64| {
            let (mut total, mut n) = (0.0, 0.0);
            for k in 0..20 {
                let x = 0.5 + 0.037 * f64::from(k);
                let q = SearchQuery {
                    map_sigma: sigma,
                    ..query(&map, x, 0.0)
                };
                total += (search.select(&q, &map).position.xy() - q.nominal.xy()).norm();
                n += 1.0;
            }
            total / n
        };
        let (exact, perceived) = (moved(0.0), moved(0.006));
        // Taken for real ground, the noise moved the foot 2.4 cm on average; within it, 0.5 mm.
        assert!(exact > 0.015, "{exact}");
        assert!(perceived < 0.2 * exact, "{perceived} against {exact}");
    }

    #[test]
    fn flat_ground_keeps_the_nominal_foothold() {
        let flat = grid(-1.0, 1.0, |_, _| 0.2);
        let q = query(&flat, 0.313, -0.171);
        for search in [FootholdSearch::default(), FootholdSearch::off()] {
            let s = search.select(&q, &flat);
            assert!((s.position - q.nominal).norm() < 1e-12);
            assert!((s.normal - Vector3::z()).norm() < 1e-12);
            assert!(s.safe);
        }
        // A plane, however steep, has no better spot either: every candidate has its tilt.
        let slope = 30f64.to_radians().tan();
        let plane = grid(0.0, 2.0, move |x, _| slope * x);
        let q = query(&plane, 1.0, 0.0);
        let s = FootholdSearch::default().select(&q, &plane);
        assert!((s.position - q.nominal).norm() < 1e-9 && s.safe);
        // Steeper than the cone holds, it is kept but not safe.
        let s = FootholdSearch::default().select(&SearchQuery { mu: 0.5, ..q }, &plane);
        assert!((s.position - q.nominal).norm() < 1e-9 && !s.safe);
    }

    #[test]
    fn a_steep_facet_is_traded_for_a_flatter_spot_within_the_radius() {
        // 30° ground with a bump: a 40 % steeper facet on its near flank (x < 1), a 40 % flatter
        // one on its far flank. The nominal foothold sits on the steep flank.
        let slope = 30f64.to_radians().tan();
        let bumpy = grid(0.0, 2.0, move |x, _| {
            slope * x + 0.02 * (std::f64::consts::TAU * (x - 1.0) / 0.2).cos()
        });
        let q = query(&bumpy, 0.95, 0.0);
        let search = FootholdSearch::default();
        let s = search.select(&q, &bumpy);
        let tilt = |p: Vector3<f64>| bumpy.height_and_normal(p.x + 0.003, p.y).1.z.acos();
        assert!(tilt(s.position) < tilt(q.nominal) - 0.1);
        // Safe or not (the bump's 4 cm from crest to trough exceed the edge height within the
        // ring), the cheapest spot is the flatter one.
        assert!((s.position.xy() - q.nominal.xy()).norm() <= search.reach + 1e-12);
        // The choice is on the lattice, with the map's height.
        let on_lattice = |v: f64| ((v / search.spacing).round() * search.spacing - v).abs() < 1e-9;
        assert!(on_lattice(s.position.x) && on_lattice(s.position.y));
        assert_eq!(s.position.z, bumpy.height(s.position.x, s.position.y));
    }

    #[test]
    fn a_foot_is_never_chosen_in_a_gap_or_over_an_edge() {
        let search = FootholdSearch::default();
        let ring = search.footprint + search.margin;
        // A 30 cm trench and a 15 cm step up: from nominal footholds all over and around them,
        // every choice is on solid ground, the ring's width clear of the rims.
        let gap = trench(1.0, 1.3);
        let step = grid(0.0, 2.0, |x, _| if x >= 1.0 { 0.15 } else { 0.0 });
        for map in [&gap, &step] {
            for k in 0..40 {
                let x = 0.8 + 0.0175 * f64::from(k);
                let s = search.select(&query(map, x, 0.03), map);
                assert!(s.safe, "x = {x}: {s:?}");
                assert!(s.position.z > -0.5, "x = {x}: in the gap");
                let c = clearance(map, s.position);
                assert!(c >= ring - 0.006, "x = {x}: {c} m from an edge");
            }
        }
    }

    #[test]
    fn stones_are_stepped_on_their_tops_clear_of_their_edges() {
        // 30 cm stones at a 45 cm pitch over a floor a metre down (the map's boxes).
        let mut boxes = Vec::new();
        for i in 0..6 {
            for j in -2..=2 {
                let (x, y) = (0.45 * f64::from(i), 0.45 * f64::from(j));
                boxes.push(([x, y, -0.5], [0.15, 0.15, 0.5]));
            }
        }
        let floor = vec![-1.0; 4];
        let map = TerrainMap::new(floor, 2, 2, [-1.0, -2.0], [5.0, 4.0], boxes).expect("valid");
        let search = FootholdSearch::default();
        for k in 0..60 {
            let (x, y) = (0.2 + 0.031 * f64::from(k), -0.3 + 0.011 * f64::from(k));
            let s = search.select(&query(&map, x, y), &map);
            assert!(s.safe && s.position.z == 0.0, "({x}, {y}): {s:?}");
            // The nearest stone's edges are the ring's width away.
            let (cx, cy) = (
                (s.position.x / 0.45).round() * 0.45,
                (s.position.y / 0.45).round() * 0.45,
            );
            let inset = 0.15 - (s.position.x - cx).abs().max((s.position.y - cy).abs());
            assert!(
                inset >= search.footprint + search.margin - 1e-9,
                "({x}, {y}): {inset}"
            );
        }
    }

    #[test]
    fn unseen_ground_is_never_chosen() {
        // A perceived map of level ground that has seen x < 1.0 only (a gap's floor hidden
        // behind its rim reads the same): its unseen vertices hold the ground's own height, so
        // only the known mask tells them apart.
        let seen = perceived(|x| (x < 1.0).then_some(0.0));
        let search = FootholdSearch::default();
        for k in 0..20 {
            let x = 0.9 + 0.01 * f64::from(k);
            let s = search.select(&query(&seen, x, 0.0), &seen);
            assert!(s.safe, "x = {x}");
            let clear = 1.0 - 0.02 - s.position.x;
            assert!(
                clear >= search.footprint + search.margin - 1e-9,
                "x = {x}: {clear}"
            );
        }
    }

    #[test]
    fn a_narrow_unseen_strip_inside_the_disc_makes_a_spot_unsafe() {
        // What a perceived map makes of the slot between two stepping stones: the fusion blurs
        // the near rim and the far stone's face into one ramp (here 14°, which the friction
        // cone holds, and on which every seen point lies on the footprint's plane), with one
        // column of unseen vertices (x = 1.04) left where the rays went down the slot. Only
        // the unseen strip, 1.5–4.5 cm from the spot, gives the slot away: the outer ring
        // alone, at 7.5 cm, lies past it.
        let seen =
            perceived(|x| ((x - 1.04).abs() > 1e-9).then(|| 0.02 - 0.25 * (x - 0.9).max(0.0)));
        let search = FootholdSearch::default();
        let q = query(&seen, 1.0, 0.0);
        let ground = 0.02;
        let at = |x: f64| search.score(Vector2::new(x, 0.0), &q, ground, &seen);
        assert!(at(0.85).safe, "flat and seen");
        assert!(at(0.94).safe, "on the ramp, the strip beyond the disc");
        for x in [0.96, 0.98, 1.0, 1.015, 1.07, 1.1] {
            assert!(
                !at(x).safe,
                "x = {x}: the unseen strip lies within the disc"
            );
        }
    }

    #[test]
    fn with_both_rims_beyond_reach_the_foot_steps_back_where_it_lifted_off() {
        // A 0.6 m trench with the nominal foothold in its middle: no rim within reach (0.25 m
        // plus the disc), so the foot goes back to its lift-off spot, on the near side.
        let map = trench(1.0, 1.6);
        let search = FootholdSearch::default();
        let lift_off = Vector2::new(0.85, 0.0);
        let q = SearchQuery {
            lift_off: Some(lift_off),
            hip: Vector2::new(1.05, 0.0),
            ..query(&map, 1.3, 0.0)
        };
        let s = search.select(&q, &map);
        assert!(s.safe);
        assert!((s.position.xy() - lift_off).norm() <= search.radius + 1e-12);
        // A lift-off spot with nothing safe near it (in the trench) is no way out.
        let q = SearchQuery {
            lift_off: Some(Vector2::new(1.2, 0.0)),
            ..q
        };
        assert!(!search.select(&q, &map).safe);
    }

    #[test]
    fn a_gap_wider_than_the_reach_has_no_safe_foothold() {
        // 70 cm: wider than the reach on both sides of a foothold in its middle.
        let wide = trench(1.0, 1.7);
        let s = FootholdSearch::default().select(&query(&wide, 1.35, 0.0), &wide);
        assert!(!s.safe);
        // The unsafe choice moves no farther than the radius.
        assert!((s.position.xy() - Vector2::new(1.35, 0.0)).norm() <= 0.08 + 1e-12);
    }

    #[test]
    fn the_previous_choice_is_kept_between_equal_spots() {
        // Two equally flat spots (a crest and a trough) 6 cm either side of the nominal foothold,
        // which sits on the steep flank between them.
        let valley = grid(-1.0, 1.0, |x, _| {
            0.02 * (std::f64::consts::TAU * x / 0.24).sin()
        });
        let search = FootholdSearch::default();
        for side in [-0.06, 0.06] {
            let q = SearchQuery {
                previous: Some(Vector2::new(side, 0.0)),
                ..query(&valley, 0.0, 0.0)
            };
            let s = search.select(&q, &valley);
            assert!(
                (s.position.x - side).abs() < 0.011,
                "{side}: {}",
                s.position.x
            );
        }
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        assert!(FootholdSearch::default().validate().is_ok());
        assert!(FootholdSearch::off().validate().is_ok());
        let bad = FootholdSearch {
            spacing: 0.0,
            ..FootholdSearch::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(Error::InvalidConfig {
                field: "foothold_search.spacing",
                ..
            })
        ));
        let bad = FootholdSearch {
            margin: f64::NAN,
            ..FootholdSearch::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(Error::InvalidConfig {
                field: "foothold_search.margin",
                ..
            })
        ));
    }
}
