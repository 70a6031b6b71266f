//! The static-stability margin: how far the centre of mass's ground projection lies inside the
//! support polygon of the stance feet.
//!
//! The support polygon is the convex hull of the stance feet's ground points (x, y). The margin
//! is the signed distance from the CoM projection to the hull's boundary: positive inside,
//! negative outside. With two stance feet the hull is a segment and with one a point, so the
//! margin is then never positive: those phases are balanced dynamically (by the MPC), not
//! statically. Gait switches are made in four-foot-support windows, where the polygon is a
//! quadrilateral, and the controller defers a switch whose margin would be below its threshold
//! (see [`crate::control::ControllerConfig::transition_min_margin`]).

/// Signed distance \[m\] from `p` to the boundary of the convex hull of `points` (positive
/// inside), or `None` for no points.
#[must_use]
pub fn support_margin(points: &[[f64; 2]], p: [f64; 2]) -> Option<f64> {
    let hull = convex_hull(points);
    match hull.len() {
        0 => None,
        1 => Some(-distance(hull[0], p)),
        2 => Some(-segment_distance(hull[0], hull[1], p)),
        n => {
            // Counter-clockwise hull: p is inside iff it is left of every edge; the margin is
            // then the smallest edge distance, and outside it is minus the distance to the hull.
            let mut inside = true;
            let mut nearest_edge = f64::INFINITY;
            let mut nearest_boundary = f64::INFINITY;
            for i in 0..n {
                let (a, b) = (hull[i], hull[(i + 1) % n]);
                let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
                let len = ex.hypot(ey);
                let left = (ex * (p[1] - a[1]) - ey * (p[0] - a[0])) / len;
                if left < 0.0 {
                    inside = false;
                }
                nearest_edge = nearest_edge.min(left);
                nearest_boundary = nearest_boundary.min(segment_distance(a, b, p));
            }
            Some(if inside {
                nearest_edge
            } else {
                -nearest_boundary
            })
        }
    }
}

/// The convex hull of `points`, counter-clockwise, without collinear or repeated points
/// (Andrew's monotone chain).
#[must_use]
pub fn convex_hull(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut pts: Vec<[f64; 2]> = points.to_vec();
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup_by(|a, b| (a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12);
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = hull.len();
        let ordered: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for &p in ordered {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 1e-12
            {
                hull.pop();
            }
            hull.push(p);
        }
        // The last point of each chain is the first of the other.
        hull.pop();
    }
    hull
}

fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn segment_distance(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> f64 {
    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
    let len2 = ex * ex + ey * ey;
    if len2 == 0.0 {
        return distance(a, p);
    }
    let t = (((p[0] - a[0]) * ex + (p[1] - a[1]) * ey) / len2).clamp(0.0, 1.0);
    distance([a[0] + t * ex, a[1] + t * ey], p)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Option<f64>, b: f64) -> bool {
        a.is_some_and(|a| (a - b).abs() < 1e-12)
    }

    #[test]
    fn a_square_gives_the_distance_to_its_nearest_edge() {
        let square = [[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]];
        assert!(close(support_margin(&square, [0.0, 0.0]), 1.0));
        assert!(close(support_margin(&square, [0.5, 0.0]), 0.5));
        assert!(close(support_margin(&square, [3.0, 0.0]), -2.0));
        // Outside past a corner: the distance to the corner.
        assert!(close(support_margin(&square, [4.0, 5.0]), -5.0));
        // Any order and interior points give the same hull.
        let shuffled = [
            [-1.0, -1.0],
            [0.2, 0.1],
            [1.0, 1.0],
            [1.0, -1.0],
            [-1.0, 1.0],
        ];
        assert_eq!(convex_hull(&shuffled).len(), 4);
        assert!(close(support_margin(&shuffled, [0.5, 0.0]), 0.5));
    }

    #[test]
    fn fewer_than_three_feet_are_never_statically_stable() {
        let pair = [[0.3, 0.2], [-0.3, -0.2]];
        assert!(close(support_margin(&pair, [0.0, 0.0]), 0.0));
        let off = support_margin(&pair, [0.0, 1.0]).unwrap_or(f64::NAN);
        assert!(off < 0.0);
        assert!(close(support_margin(&[[1.0, 0.0]], [0.0, 0.0]), -1.0));
        assert!(support_margin(&[], [0.0, 0.0]).is_none());
        // Collinear triples are a segment.
        let line = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]];
        assert_eq!(convex_hull(&line).len(), 2);
    }

    #[test]
    fn a_triangle_margin_is_its_inradius_at_the_incentre() {
        // 3-4-5 right triangle: inradius (3 + 4 − 5) / 2 = 1 at (1, 1).
        let tri = [[0.0, 0.0], [4.0, 0.0], [0.0, 3.0]];
        assert!(close(support_margin(&tri, [1.0, 1.0]), 1.0));
    }
}
