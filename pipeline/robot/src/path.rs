//! The reference path for path efficiency: the shortest path from one point to another that
//! passes over the (inflated) obstacles, in the vertical plane through the two points.
//!
//! In that plane every obstacle the straight segment crosses is a rectangle; the shortest
//! path above them is the upper convex hull of the two end points and the rectangles' top
//! corners. Going around an obstacle sideways can be shorter in some layouts, so this is a
//! feasible (not always globally shortest) reference; it is exact when nothing is in the way.

use rapier3d::na::Vector3;

/// An axis-aligned box by its corners.
#[derive(Debug, Clone, Copy)]
pub struct Box3 {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

/// Length of the shortest path from `a` to `b` over `obstacles` grown by `clearance`.
pub fn feasible_length(a: &Vector3<f64>, b: &Vector3<f64>, obstacles: &[Box3], clearance: f64) -> f64 {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let len = dx.hypot(dy);
    if len < 1e-9 {
        return (b - a).norm();
    }
    let mut pts = vec![(0.0, a.z), (len, b.z)];
    for o in obstacles {
        let Some((t0, t1)) = clip_segment(a, dx, dy, o, clearance) else { continue };
        let top = o.max[2] + clearance;
        let s0 = (t0 * len).max(1e-9);
        let s1 = (t1 * len).min(len - 1e-9);
        pts.push((s0, top));
        pts.push((s1, top));
    }
    pts.sort_by(|p, q| p.0.total_cmp(&q.0));
    upper_hull_length(&pts)
}

/// Parameter interval in [0, 1] where the segment's ground projection crosses the box's
/// (grown) footprint, by the slab method.
fn clip_segment(a: &Vector3<f64>, dx: f64, dy: f64, o: &Box3, c: f64) -> Option<(f64, f64)> {
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    for (p, d, lo, hi) in [(a.x, dx, o.min[0] - c, o.max[0] + c), (a.y, dy, o.min[1] - c, o.max[1] + c)] {
        if d.abs() < 1e-12 {
            if p < lo || p > hi {
                return None;
            }
            continue;
        }
        let (mut u0, mut u1) = ((lo - p) / d, (hi - p) / d);
        if u0 > u1 {
            std::mem::swap(&mut u0, &mut u1);
        }
        t0 = t0.max(u0);
        t1 = t1.min(u1);
    }
    (t0 < t1).then_some((t0, t1))
}

/// Length of the upper convex hull of points sorted by abscissa (Andrew's monotone chain).
fn upper_hull_length(pts: &[(f64, f64)]) -> f64 {
    let mut hull: Vec<(f64, f64)> = Vec::with_capacity(pts.len());
    for &p in pts {
        while hull.len() >= 2 {
            let (o, q) = (hull[hull.len() - 2], hull[hull.len() - 1]);
            let cross = (q.0 - o.0) * (p.1 - o.1) - (q.1 - o.1) * (p.0 - o.0);
            if cross >= 0.0 {
                hull.pop();
            } else {
                break;
            }
        }
        hull.push(p);
    }
    hull.windows(2).map(|w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unobstructed_path_is_straight() {
        let a = Vector3::new(0.0, 0.0, 1.0);
        let b = Vector3::new(0.3, 0.4, 1.0);
        let wall = Box3 { min: [1.0, 1.0, 0.0], max: [2.0, 2.0, 1.0] };
        assert!((feasible_length(&a, &b, &[wall], 0.0) - 0.5).abs() < 1e-12);
    }

    /// Over a wall 0.1 high and 0.2 deep centred between points 1 m apart on the floor:
    /// up 0.1 diagonally to the near top corner, across 0.2, down to the far point.
    #[test]
    fn wall_is_climbed_over() {
        let a = Vector3::new(0.0, 0.0, 0.0);
        let b = Vector3::new(1.0, 0.0, 0.0);
        let wall = Box3 { min: [0.4, -1.0, 0.0], max: [0.6, 1.0, 0.1] };
        let expect = 2.0 * 0.4_f64.hypot(0.1) + 0.2;
        assert!((feasible_length(&a, &b, &[wall], 0.0) - expect).abs() < 1e-9);
        assert!(feasible_length(&a, &b, &[wall], 0.05) > expect);
    }
}
