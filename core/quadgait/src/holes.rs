//! Holes in the map: where the ground drops away between solid rims (gaps, the deep floor between
//! stepping stones), the surface a body should follow over them, and the gaps ahead of the robot.
//!
//! A height map cannot say "no ground here": a gap reads as a floor a metre down. The torso
//! reference must not dive into it, and a foot must not be put there. A point is in a hole when
//! solid ground on two opposite sides, within [`BRIDGE_RADII`], lies more than a hole depth above
//! it; the *bridged* height is then the lower of the two rims (a morphological closing along four
//! directions). On a plane the two sides of a pair straddle the point, so the lower rim is below
//! it and nothing is bridged; a step down of a stair has ground on its own level on one side, so
//! it is not bridged either. The depth threshold keeps the terrain's own undulations out: the
//! deepest trough of the `sine` kind is 0.24 m below its crests (amplitude 0.12 m) and rocks
//! stand at most 0.20 m, against gaps and stone fields a metre deep. The largest radius bridges a
//! hole up to that wide everywhere inside it (a point next to one rim needs the pair reaching the
//! other rim): the widest gap of the `gaps` kind is 0.40 m.

use nalgebra::Vector2;

use crate::terrain::TerrainMap;

/// Depth below its rims from which a dip counts as a hole \[m\] (module docs: between the deepest
/// terrain undulation, 0.24 m, and the metre-deep gaps).
pub const HOLE_DEPTH: f64 = 0.3;

/// Half-lengths of the point pairs that bridge a hole \[m\] (module docs).
pub const BRIDGE_RADII: [f64; 4] = [0.1, 0.2, 0.3, 0.45];

/// Unit directions of the bridging pairs: along x, y and both diagonals.
const DIRECTIONS: [[f64; 2]; 4] = [
    [1.0, 0.0],
    [0.0, 1.0],
    [
        std::f64::consts::FRAC_1_SQRT_2,
        std::f64::consts::FRAC_1_SQRT_2,
    ],
    [
        std::f64::consts::FRAC_1_SQRT_2,
        -std::f64::consts::FRAC_1_SQRT_2,
    ],
];

/// The map's height at `(x, y)` with holes deeper than `hole_depth` \[m\] bridged (module docs),
/// and whether the point is in such a hole.
#[must_use]
pub fn bridged_height(map: &TerrainMap, x: f64, y: f64, hole_depth: f64) -> (f64, bool) {
    let h = map.height(x, y);
    let mut rim = f64::NEG_INFINITY;
    for r in BRIDGE_RADII {
        for [dx, dy] in DIRECTIONS {
            let a = map.height(x + r * dx, y + r * dy);
            let b = map.height(x - r * dx, y - r * dy);
            rim = rim.max(a.min(b));
        }
    }
    if rim - h > hole_depth {
        (rim, true)
    } else {
        (h, false)
    }
}

/// The first drop along a ray, as seen from its start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoleAhead {
    /// Distance from the ray's start to the drop's near rim \[m\].
    pub distance: f64,
    /// Its width along the ray \[m\]; the look-ahead's remainder when it runs on past it.
    pub width: f64,
    /// Whether ground at the rim's level was seen again beyond it within the look-ahead.
    pub closed: bool,
}

/// Spacing of the samples along a ray \[m\]: finer than the narrowest gap a foot fits into.
pub const RAY_STEP: f64 = 0.02;

/// Samples behind a point that its rim is taken from: a wall on a heightfield spans a grid cell
/// (5 cm on the default grid), not one sample.
const RIM_SAMPLES: usize = 4;

/// The first drop deeper than `hole_depth` \[m\] along the ray from `start` in the unit direction
/// `dir`, within `length` \[m\]; `None` when there is none.
///
/// A drop starts where the ground falls more than `hole_depth` below the highest of the last
/// few samples (a wall: the rim of a gap or a cliff), or where the map has looked but seen no
/// ground ([`TerrainMap::is_swept`] and not [`TerrainMap::is_known`]), and lasts while it stays
/// that far below the rim or unseen. Unlike the bridged height this needs no far rim within
/// reach, so a gap of any width and a cliff are drops; a stair going down is not, since each of
/// its steps falls less than the depth.
#[must_use]
pub fn hole_ahead(
    map: &TerrainMap,
    start: Vector2<f64>,
    dir: Vector2<f64>,
    length: f64,
    hole_depth: f64,
) -> Option<HoleAhead> {
    let steps = (length / RAY_STEP).ceil() as usize;
    let mut recent = [map.height(start.x, start.y); RIM_SAMPLES];
    // The drop being crossed: its start and its rim's height.
    let mut drop: Option<(f64, f64)> = None;
    for k in 1..=steps {
        let s = k as f64 * RAY_STEP;
        let p = start + s * dir;
        let h = map.height(p.x, p.y);
        // Unseen ground the sensor looked at (a perceived map's gap floor behind its rim) is no
        // ground to stand on. Ground it has not looked at yet is no drop: up a 30° slope the
        // rays meet the ground 0.75 m ahead, and taking what lies beyond for a cliff stopped
        // the trot on the slope (3 of the 20 climbs with σ 2 cm and 5 % dropout).
        let known = map.is_known(p.x, p.y);
        let hidden = !known && map.is_swept(p.x, p.y);
        match drop {
            None => {
                let rim = recent.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                if hidden || h < rim - hole_depth {
                    drop = Some((s - RAY_STEP, rim));
                }
            }
            Some((d, rim)) if known && h >= rim - hole_depth => {
                return Some(HoleAhead {
                    distance: d,
                    width: s - d,
                    closed: true,
                })
            }
            Some(_) => {}
        }
        recent[k % RIM_SAMPLES] = h;
    }
    drop.map(|(d, _)| HoleAhead {
        distance: d,
        width: length - d,
        closed: false,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A map sampled from `h` on a 1 cm grid over [x0, x1] × [-1, 1].
    pub(crate) fn grid(x0: f64, x1: f64, h: impl Fn(f64, f64) -> f64) -> TerrainMap {
        let d = 0.01;
        let ncol = ((x1 - x0) / d).round() as usize + 1;
        let nrow = 201;
        let mut heights = Vec::with_capacity(nrow * ncol);
        for r in 0..nrow {
            for c in 0..ncol {
                heights.push(h(x0 + c as f64 * d, -1.0 + r as f64 * d));
            }
        }
        TerrainMap::new(heights, nrow, ncol, [x0, -1.0], [d, d], vec![]).expect("a valid grid")
    }

    /// Level ground at 0 with a 1 m deep trench over `[a, b)` along x.
    pub(crate) fn trench(a: f64, b: f64) -> TerrainMap {
        grid(
            -1.0,
            3.0,
            move |x, _| if (a..b).contains(&x) { -1.0 } else { 0.0 },
        )
    }

    #[test]
    fn a_trench_is_bridged_at_its_rims_height_and_a_plane_is_not() {
        let map = trench(1.0, 1.4);
        for x in [1.01, 1.2, 1.38] {
            assert_eq!(bridged_height(&map, x, 0.0, 0.3), (0.0, true), "x = {x}");
        }
        assert_eq!(bridged_height(&map, 0.9, 0.0, 0.3), (0.0, false));
        let slope = 30f64.to_radians().tan();
        let plane = grid(-1.0, 3.0, move |x, y| slope * x - 0.2 * y);
        let (h, hole) = bridged_height(&plane, 1.0, 0.3, 0.3);
        assert!(!hole && (h - plane.height(1.0, 0.3)).abs() < 1e-12);
    }

    #[test]
    fn stairs_troughs_and_shallow_pits_are_not_holes() {
        // A stair of 25 cm rises on 26 cm runs, down and up: no point of it is a hole.
        let stairs = grid(-1.0, 3.0, |x, _| -0.25 * (x / 0.26).floor().clamp(0.0, 5.0));
        let sine = grid(-1.0, 3.0, |x, _| 0.12 * (std::f64::consts::TAU * x).cos());
        let pit = grid(
            -1.0,
            3.0,
            |x, _| if (1.0..1.3).contains(&x) { -0.2 } else { 0.0 },
        );
        for x in (0..200).map(|k| -0.5 + 0.015 * f64::from(k)) {
            assert!(!bridged_height(&stairs, x, 0.0, 0.3).1, "stairs at {x}");
            assert!(!bridged_height(&sine, x, 0.0, 0.3).1, "sine at {x}");
            assert!(!bridged_height(&pit, x, 0.0, 0.3).1, "pit at {x}");
        }
    }

    #[test]
    fn the_hole_ahead_has_its_distance_and_width() {
        let map = trench(1.0, 1.3);
        let ahead = hole_ahead(&map, Vector2::new(0.2, 0.0), Vector2::x(), 1.5, 0.3);
        let ahead = ahead.expect("the trench is seen");
        assert!((ahead.distance - 0.8).abs() <= RAY_STEP + 1e-9, "{ahead:?}");
        assert!((ahead.width - 0.3).abs() <= RAY_STEP + 1e-9, "{ahead:?}");
        assert!(ahead.closed);
        // Looking back, or short of it, there is none; past the look-ahead it is open. A stair
        // down (25 cm steps) is no drop, a cliff is.
        let stairs = grid(-1.0, 3.0, |x, _| -0.25 * (x / 0.26).floor().clamp(0.0, 5.0));
        assert_eq!(
            hole_ahead(&stairs, Vector2::new(-0.5, 0.0), Vector2::x(), 3.0, 0.3),
            None
        );
        let cliff = grid(-1.0, 3.0, |x, _| if x > 1.0 { -2.0 } else { 0.0 });
        let ahead = hole_ahead(&cliff, Vector2::new(0.0, 0.0), Vector2::x(), 2.0, 0.3);
        assert!(
            matches!(ahead, Some(HoleAhead { closed: false, .. })),
            "{ahead:?}"
        );
        assert_eq!(
            hole_ahead(&map, Vector2::new(0.2, 0.0), -Vector2::x(), 1.0, 0.3),
            None
        );
        assert_eq!(
            hole_ahead(&map, Vector2::new(0.2, 0.0), Vector2::x(), 0.5, 0.3),
            None
        );
        let open = hole_ahead(&map, Vector2::new(0.2, 0.0), Vector2::x(), 0.9, 0.3);
        assert!(matches!(open, Some(HoleAhead { closed: false, .. })));
    }

    #[test]
    fn on_a_perceived_map_unseen_ground_is_a_drop_only_where_the_sensor_looked() {
        use crate::height_map::{PerceivedMap, PerceivedMapConfig};
        let exact = grid(-1.0, 3.0, |_, _| 0.0);
        let (mut state, mut map) =
            PerceivedMap::new(PerceivedMapConfig::default(), &exact).expect("map");
        let origin = [0.0, 0.0, 0.8];
        // Level ground seen from 0 to 1 m, on a 1 cm lattice over |y| ≤ 0.3 m.
        let seen = |x0: f64, x1: f64| -> Vec<[f64; 3]> {
            let (nx, ny) = (((x1 - x0) / 0.01) as usize, 60);
            (0..=nx)
                .flat_map(|i| {
                    (0..=ny).map(move |j| [x0 + 0.01 * i as f64, -0.3 + 0.01 * j as f64, 0.0])
                })
                .collect()
        };
        for k in 0..3 {
            state
                .fuse(&mut map, &seen(0.0, 1.0), Some(origin), f64::from(k))
                .expect("fused");
        }
        // Beyond 1 m nothing was looked at (as up a slope the rays meet first): no drop.
        assert!(!map.is_known(1.2, 0.0) && !map.is_swept(1.2, 0.0));
        let start = Vector2::new(0.2, 0.0);
        assert_eq!(hole_ahead(&map, start, Vector2::x(), 1.5, 0.3), None);
        // Ground seen again at 1.4–1.6 m: its rays passed over 1.0–1.4 m and saw nothing there
        // (a gap's floor hidden behind its rim): a drop from the rim, closed at 1.4 m.
        state
            .fuse(&mut map, &seen(1.4, 1.6), Some(origin), 3.0)
            .expect("fused");
        assert!(!map.is_known(1.2, 0.0) && map.is_swept(1.2, 0.0));
        let ahead = hole_ahead(&map, start, Vector2::x(), 1.5, 0.3).expect("the gap is seen");
        assert!((ahead.distance - 0.8).abs() <= 2.0 * RAY_STEP, "{ahead:?}");
        assert!((ahead.width - 0.4).abs() <= 2.0 * RAY_STEP, "{ahead:?}");
        assert!(ahead.closed);
    }
}
