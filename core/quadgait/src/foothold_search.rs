//! Terrain-aware foothold selection: moves the heuristic's foothold to the best nearby spot of
//! the height map (the paper's future work, "perception-based foothold selection").
//!
//! The heuristic ([`crate::foothold`]) knows where the foot should go for balance; it does not
//! look at what is there. On rough ground the spot it picks may be a steep facet or an edge. A
//! foot on a facet tilted by α holds a vertical load only with friction ≥ tan α. On the incline
//! scenario's 30° course (2 cm roughness on a 10 cm lattice) a foot's 3 cm footprint tilts by
//! 20.5–38° (5th–95th percentile, up to 45°): a third of the spots (32 %) are steeper than the
//! 32.9° that the MPC's friction pyramid (μ 0.7, octagon: 0.647) allows a vertical load, and 4 %
//! steeper than the feet's μ 0.8 holds. The search scores candidates on a world-fixed lattice
//! within `radius` of the heuristic's foothold:
//!
//! ```text
//! cost = tan(tilt of the footprint's plane)          friction a vertical load needs there
//!      + edge_weight · max |residual| / footprint     height off that plane: edges, bumps
//!      + distance_weight · (|c − nominal| / radius)²  stay near the balance foothold
//!      + stick_weight · |c − previous| / radius       do not hop between near-equal spots
//! ```
//!
//! The footprint's plane is the least-squares plane through the height at the candidate and at
//! four points `footprint` away (the foot sphere rests on a patch, not a point, and on a
//! heightfield a point's normal is one triangle's). A candidate more than `max_drop` below the
//! nominal foothold (a hole, a gap) is not taken. On flat ground every candidate costs only its
//! distance (and its distance from the previous choice), so a first search keeps the nominal
//! foothold exactly. The controller searches again only when the heuristic's foothold has moved
//! 1 cm, and not after 70 % of the swing, so there its footholds lag the heuristic's by up to
//! that much.
//!
//! The lattice is fixed in the world so that, as the heuristic's foothold drifts during a swing,
//! the chosen spot stays put instead of sliding with it.

use nalgebra::{Vector2, Vector3};

use crate::error::{Error, Result};
use crate::reference::fit_plane;

/// Search settings; `radius` 0 turns the search off (the heuristic's foothold as it is).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootholdSearch {
    /// Largest distance from the heuristic's foothold [m], in [0, 0.2]; default 0.08.
    pub radius: f64,
    /// Lattice spacing of the candidates [m], in [0.005, 0.1]; default 0.02.
    pub spacing: f64,
    /// Distance from a candidate to the four points of its footprint [m]; default 0.03 (the foot
    /// sphere's radius is 0.036 m, and it rests on the patch within about that).
    pub footprint: f64,
    /// Weight of the footprint's height residual (per metre of footprint); default 1.0.
    pub edge_weight: f64,
    /// Weight of the squared distance from the nominal foothold, per radius²; default 0.25.
    pub distance_weight: f64,
    /// Weight of the distance from the previous choice, per radius; default 0.1.
    pub stick_weight: f64,
    /// Deepest a candidate may lie below the nominal foothold [m]; default 0.15.
    pub max_drop: f64,
}

impl Default for FootholdSearch {
    fn default() -> Self {
        Self {
            radius: 0.08,
            spacing: 0.02,
            footprint: 0.03,
            edge_weight: 1.0,
            distance_weight: 0.25,
            stick_weight: 0.1,
            max_drop: 0.15,
        }
    }
}

/// A selected foothold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SelectedFoothold {
    /// The chosen ground point [m] (height from the map).
    pub position: Vector3<f64>,
    /// The map's unit normal there (the MPC's friction cone axis).
    pub normal: Vector3<f64>,
    /// The candidate's cost (module docs).
    pub cost: f64,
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
    /// [`Error::InvalidConfig`] naming the first field out of range (`foothold_search.*`).
    pub fn validate(&self) -> Result<()> {
        let checks: [(&'static str, f64, f64, f64); 7] = [
            ("foothold_search.radius", self.radius, 0.0, 0.2),
            ("foothold_search.spacing", self.spacing, 0.005, 0.1),
            ("foothold_search.footprint", self.footprint, 0.005, 0.1),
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
            ("foothold_search.max_drop", self.max_drop, 0.0, 1.0),
        ];
        for (field, value, lo, hi) in checks {
            if !(lo..=hi).contains(&value) {
                return Err(Error::InvalidConfig {
                    field,
                    reason: format!("must be in [{lo}, {hi}], got {value}"),
                });
            }
        }
        Ok(())
    }

    /// The best candidate near `nominal` (a ground point, world frame), given the previous
    /// choice for this swing, if any; `terrain(x, y)` gives the map's height and unit normal.
    #[must_use]
    pub fn select(
        &self,
        nominal: Vector3<f64>,
        previous: Option<Vector2<f64>>,
        terrain: &dyn Fn(f64, f64) -> (f64, Vector3<f64>),
    ) -> SelectedFoothold {
        let here = nominal.xy();
        let mut best = self.evaluate(here, here, previous, terrain);
        if !self.is_on() {
            return best;
        }
        let s = self.spacing;
        let steps = (self.radius / s).floor() as i64;
        let (i0, j0) = ((here.x / s).round() as i64, (here.y / s).round() as i64);
        for i in (i0 - steps)..=(i0 + steps) {
            for j in (j0 - steps)..=(j0 + steps) {
                let c = Vector2::new(i as f64 * s, j as f64 * s);
                if (c - here).norm() > self.radius {
                    continue;
                }
                let candidate = self.evaluate(c, here, previous, terrain);
                if candidate.cost < best.cost && candidate.position.z >= nominal.z - self.max_drop {
                    best = candidate;
                }
            }
        }
        best
    }

    /// Candidate `c` scored against the nominal foothold `here` (module docs).
    fn evaluate(
        &self,
        c: Vector2<f64>,
        here: Vector2<f64>,
        previous: Option<Vector2<f64>>,
        terrain: &dyn Fn(f64, f64) -> (f64, Vector3<f64>),
    ) -> SelectedFoothold {
        let (h, normal) = terrain(c.x, c.y);
        let d = self.footprint;
        let mut samples = [([0.0, 0.0], h); 5];
        for (k, (dx, dy)) in [(d, 0.0), (-d, 0.0), (0.0, d), (0.0, -d)]
            .into_iter()
            .enumerate()
        {
            samples[k + 1] = ([dx, dy], terrain(c.x + dx, c.y + dy).0);
        }
        let [a, b, cy] = fit_plane(&samples);
        let residual = samples
            .iter()
            .map(|&([x, y], z)| (z - (a + b * x + cy * y)).abs())
            .fold(0.0, f64::max);
        let tilt = b.hypot(cy);
        let (dist, moved) = if self.is_on() {
            let moved = previous.map_or(0.0, |p| (c - p).norm() / self.radius);
            ((c - here).norm() / self.radius, moved)
        } else {
            (0.0, 0.0)
        };
        let cost = tilt
            + self.edge_weight * residual / d
            + self.distance_weight * dist * dist
            + self.stick_weight * moved;
        SelectedFoothold {
            position: Vector3::new(c.x, c.y, h),
            normal,
            cost,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A height function with its numerical normal, as a [`crate::TerrainMap`] query gives them.
    fn map(h: impl Fn(f64, f64) -> f64) -> impl Fn(f64, f64) -> (f64, Vector3<f64>) {
        move |x, y| {
            let e = 1e-4;
            let gx = (h(x + e, y) - h(x - e, y)) / (2.0 * e);
            let gy = (h(x, y + e) - h(x, y - e)) / (2.0 * e);
            (h(x, y), Vector3::new(-gx, -gy, 1.0).normalize())
        }
    }

    fn nominal(x: f64, y: f64, h: &dyn Fn(f64, f64) -> (f64, Vector3<f64>)) -> Vector3<f64> {
        Vector3::new(x, y, h(x, y).0)
    }

    #[test]
    fn flat_ground_keeps_the_nominal_foothold() {
        let flat = map(|_, _| 0.2);
        let p = nominal(0.313, -0.171, &flat);
        for search in [FootholdSearch::default(), FootholdSearch::off()] {
            let s = search.select(p, None, &flat);
            assert_eq!(s.position, p);
            assert_eq!(s.normal, Vector3::z());
        }
        // A plane, however steep, has no better spot either: every candidate has its tilt.
        let plane = map(|x, _| 30f64.to_radians().tan() * x);
        let p = nominal(1.0, 0.0, &plane);
        assert!((FootholdSearch::default().select(p, None, &plane).position - p).norm() < 1e-12);
    }

    #[test]
    fn a_steep_facet_is_traded_for_a_flatter_spot_within_the_radius() {
        // 30° ground with a bump: a 40 % steeper facet on its near flank (x < 1), a 40 % flatter
        // one on its far flank. The nominal foothold sits on the steep flank.
        let slope = 30f64.to_radians().tan();
        let bumpy =
            map(move |x, _| slope * x + 0.02 * (std::f64::consts::TAU * (x - 1.0) / 0.2).cos());
        let p = nominal(0.95, 0.0, &bumpy);
        let search = FootholdSearch::default();
        let s = search.select(p, None, &bumpy);
        let tilt = |q: Vector3<f64>| bumpy(q.x, q.y).1.z.acos();
        assert!(
            tilt(s.position) < tilt(p) - 0.1,
            "{} vs {}",
            tilt(s.position),
            tilt(p)
        );
        assert!((s.position.xy() - p.xy()).norm() <= search.radius + 1e-12);
        // The choice is on the lattice, with the map's height and normal.
        let on_lattice = |v: f64| ((v / search.spacing).round() * search.spacing - v).abs() < 1e-9;
        assert!(on_lattice(s.position.x) && on_lattice(s.position.y));
        assert_eq!(s.position.z, bumpy(s.position.x, s.position.y).0);
    }

    #[test]
    fn edges_are_avoided_and_holes_not_taken() {
        // A 10 cm step up at x = 0.5: the nominal foothold 1 cm before its edge moves off it.
        let step = map(|x, _| if x >= 0.5 { 0.1 } else { 0.0 });
        let p = nominal(0.49, 0.0, &step);
        let s = FootholdSearch::default().select(p, None, &step);
        assert!((s.position.x - 0.5).abs() >= 0.03, "{}", s.position.x);
        // A deep hole beside a nominal foothold on a steep facet: the search keeps out of it.
        let holed = map(|x, _| if x > 0.03 { -0.5 } else { 0.6 * x });
        let p = nominal(0.0, 0.0, &holed);
        let s = FootholdSearch::default().select(p, None, &holed);
        assert!(s.position.z >= p.z - FootholdSearch::default().max_drop);
    }

    #[test]
    fn the_previous_choice_is_kept_between_equal_spots() {
        // Two equally flat spots (a crest and a trough) 6 cm either side of the nominal foothold,
        // which sits on the steep flank between them.
        let valley = map(|x, _| 0.02 * (std::f64::consts::TAU * x / 0.24).sin());
        let p = nominal(0.0, 0.0, &valley);
        let search = FootholdSearch::default();
        for side in [-0.06, 0.06] {
            let s = search.select(p, Some(Vector2::new(side, 0.0)), &valley);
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
            radius: f64::NAN,
            ..FootholdSearch::default()
        };
        assert!(bad.validate().is_err());
    }
}
