//! Pure functions on one triangle: closest point, ray intersection, solid angle and
//! triangle-triangle crossing. Corners are `[a, b, c]`, counter-clockwise seen from the
//! side the normal `(b - a) x (c - a)` points to; edge `e` joins corner `e` to corner
//! `(e + 1) % 3`.

use crate::vec3::{self, Vec3};

/// The part of a triangle a closest point lies on: the open face, one of the three
/// edges (edge `e` joins corners `e` and `(e + 1) % 3`) or one of the three corners.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Feature {
    Face,
    Edge(u8),
    Vertex(u8),
}

/// Closest point of a triangle to a query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriangleClosest {
    pub point: Vec3,
    /// Weights of corners a, b, c (non-negative, summing to one).
    pub barycentric: [f32; 3],
    pub feature: Feature,
    pub distance_squared: f32,
}

/// Closest point on triangle `[a, b, c]` to `p`, by Voronoi regions as in Ericson,
/// "Real-Time Collision Detection", 5.1.5: each region test uses only dot products of
/// edge vectors, so the regions are consistent with each other and the answer never
/// leaves the triangle, even for slivers.
#[inline]
pub fn closest_on_triangle(p: Vec3, [a, b, c]: [Vec3; 3]) -> TriangleClosest {
    let ab = vec3::sub(b, a);
    let ac = vec3::sub(c, a);
    let ap = vec3::sub(p, a);
    let d1 = vec3::dot(ab, ap);
    let d2 = vec3::dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return finish(p, a, [1.0, 0.0, 0.0], Feature::Vertex(0));
    }
    let bp = vec3::sub(p, b);
    let d3 = vec3::dot(ab, bp);
    let d4 = vec3::dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 {
        return finish(p, b, [0.0, 1.0, 0.0], Feature::Vertex(1));
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        let point = vec3::add(a, vec3::scale(ab, v));
        return finish(p, point, [1.0 - v, v, 0.0], Feature::Edge(0));
    }
    let cp = vec3::sub(p, c);
    let d5 = vec3::dot(ab, cp);
    let d6 = vec3::dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 {
        return finish(p, c, [0.0, 0.0, 1.0], Feature::Vertex(2));
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        let point = vec3::add(a, vec3::scale(ac, w));
        return finish(p, point, [1.0 - w, 0.0, w], Feature::Edge(2));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        let point = vec3::add(b, vec3::scale(vec3::sub(c, b), w));
        return finish(p, point, [0.0, 1.0 - w, w], Feature::Edge(1));
    }
    let sum = va + vb + vc;
    if sum > 0.0 {
        let v = vb / sum;
        let w = vc / sum;
        let point = vec3::add(a, vec3::add(vec3::scale(ab, v), vec3::scale(ac, w)));
        return finish(p, point, [1.0 - v - w, v, w], Feature::Face);
    }
    // Only a triangle too thin for f32 gets here; its closest point is on an edge.
    closest_on_edges(p, [a, b, c])
}

#[inline]
fn finish(p: Vec3, point: Vec3, barycentric: [f32; 3], feature: Feature) -> TriangleClosest {
    TriangleClosest {
        point,
        barycentric,
        feature,
        distance_squared: vec3::distance_squared(p, point),
    }
}

/// Closest point over the three edges, for triangles whose face region vanished in f32.
fn closest_on_edges(p: Vec3, corners: [Vec3; 3]) -> TriangleClosest {
    let mut best: Option<TriangleClosest> = None;
    for e in 0..3 {
        let (from, to) = (corners[e], corners[(e + 1) % 3]);
        let along = vec3::sub(to, from);
        let length_squared = vec3::norm_squared(along);
        let s = if length_squared > 0.0 {
            (vec3::dot(vec3::sub(p, from), along) / length_squared).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let mut barycentric = [0.0; 3];
        barycentric[e] = 1.0 - s;
        barycentric[(e + 1) % 3] = s;
        let candidate = finish(
            p,
            vec3::add(from, vec3::scale(along, s)),
            barycentric,
            Feature::Edge(e as u8),
        );
        if best.is_none_or(|b| candidate.distance_squared < b.distance_squared) {
            best = Some(candidate);
        }
    }
    // The loop runs three times, so `best` is always set.
    best.unwrap_or_else(|| finish(p, corners[0], [1.0, 0.0, 0.0], Feature::Vertex(0)))
}

/// Slack on the barycentric test of [`ray_triangle`]: a ray through a shared edge hits at
/// least one of the two triangles (possibly both, at the same `t`), so first-hit queries
/// do not leak through seams of a closed mesh.
pub const RAY_EDGE_SLACK: f32 = 1e-6;

/// Ray parameter and barycentric weights of corners (a, b, c) where `origin + t *
/// direction` crosses the triangle, by Möller & Trumbore (1997); `None` when the ray is
/// parallel to the plane or misses (either side of the triangle counts).
pub fn ray_triangle(
    origin: Vec3,
    direction: Vec3,
    [a, b, c]: [Vec3; 3],
) -> Option<(f32, [f32; 3])> {
    let e1 = vec3::sub(b, a);
    let e2 = vec3::sub(c, a);
    let p = vec3::cross(direction, e2);
    let det = vec3::dot(e1, p);
    // Relative test: `det` is |e1| |e2| |d| times the sine-like factor of the angle.
    let scale = vec3::norm(e1) * vec3::norm(e2) * vec3::norm(direction);
    let parallel = det.is_nan() || det.abs() <= 1e-10 * scale;
    if parallel {
        return None;
    }
    let inverse = 1.0 / det;
    let s = vec3::sub(origin, a);
    let u = vec3::dot(s, p) * inverse;
    if !(-RAY_EDGE_SLACK..=1.0 + RAY_EDGE_SLACK).contains(&u) {
        return None;
    }
    let q = vec3::cross(s, e1);
    let v = vec3::dot(direction, q) * inverse;
    if v < -RAY_EDGE_SLACK || u + v > 1.0 + RAY_EDGE_SLACK {
        return None;
    }
    let t = vec3::dot(e2, q) * inverse;
    Some((t, [1.0 - u - v, u, v]))
}

/// Signed solid angle of triangle `[a, b, c]` seen from `q`, divided by 4 pi (so a closed
/// outward-oriented surface sums to 1 inside, 0 outside), by Van Oosterom & Strackee
/// (1983). Positive when `q` is on the side opposite the normal. Meaningless for `q` on
/// the triangle itself.
pub fn solid_angle_fraction(q: Vec3, [a, b, c]: [Vec3; 3]) -> f32 {
    let a = vec3::sub(a, q);
    let b = vec3::sub(b, q);
    let c = vec3::sub(c, q);
    let (la, lb, lc) = (vec3::norm(a), vec3::norm(b), vec3::norm(c));
    let numerator = vec3::dot(a, vec3::cross(b, c));
    let denominator =
        la * lb * lc + vec3::dot(a, b) * lc + vec3::dot(b, c) * la + vec3::dot(c, a) * lb;
    numerator.atan2(denominator) * std::f32::consts::FRAC_1_PI * 0.5
}

/// Six times the signed volume of tetrahedron (a, b, c, d), in f64 so that the sign
/// tests of [`triangles_cross`] are exact for all but near-degenerate inputs.
fn orient(a: [f64; 3], b: [f64; 3], c: [f64; 3], d: [f64; 3]) -> f64 {
    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    let w = [d[0] - a[0], d[1] - a[1], d[2] - a[2]];
    u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0])
        + u[2] * (v[0] * w[1] - v[1] * w[0])
}

fn widen(p: Vec3) -> [f64; 3] {
    [p[0] as f64, p[1] as f64, p[2] as f64]
}

/// True when segment `p q` meets triangle `t` (touching counts). Coplanar segments are
/// left to the caller.
fn segment_meets_triangle(p: [f64; 3], q: [f64; 3], t: [[f64; 3]; 3]) -> bool {
    let side_p = orient(t[0], t[1], t[2], p);
    let side_q = orient(t[0], t[1], t[2], q);
    if (side_p > 0.0 && side_q > 0.0) || (side_p < 0.0 && side_q < 0.0) {
        return false;
    }
    if side_p == 0.0 && side_q == 0.0 {
        return false;
    }
    let s0 = orient(p, q, t[0], t[1]);
    let s1 = orient(p, q, t[1], t[2]);
    let s2 = orient(p, q, t[2], t[0]);
    (s0 >= 0.0 && s1 >= 0.0 && s2 >= 0.0) || (s0 <= 0.0 && s1 <= 0.0 && s2 <= 0.0)
}

/// True when two triangles intersect or touch. Two triangles in one plane count as
/// intersecting (conservative: the caller only uses a `false` to trust a sign shortcut).
/// Non-coplanar triangles meet exactly when an edge of one meets the other, because the
/// ends of their intersection segment lie on the boundary of one of them.
pub fn triangles_cross(first: [Vec3; 3], second: [Vec3; 3]) -> bool {
    let s = first.map(widen);
    let t = second.map(widen);
    let sides = t.map(|p| orient(s[0], s[1], s[2], p));
    if sides.iter().all(|&x| x > 0.0) || sides.iter().all(|&x| x < 0.0) {
        return false;
    }
    if sides.iter().all(|&x| x == 0.0) {
        return true;
    }
    (0..3).any(|e| {
        segment_meets_triangle(s[e], s[(e + 1) % 3], t)
            || segment_meets_triangle(t[e], t[(e + 1) % 3], s)
    })
}

/// True when two triangles that share exactly the corner `first[i]` == `second[j]` meet
/// anywhere else: a fold of the surface at that vertex. Their intersection, a segment
/// from the shared corner, ends where an edge of one crosses the other; the edges through
/// the shared corner meet the other triangle's plane only there (unless coplanar), so
/// the two opposite edges decide.
pub fn triangles_cross_beyond_corner(
    first: [Vec3; 3],
    i: usize,
    second: [Vec3; 3],
    j: usize,
) -> bool {
    let s = first.map(widen);
    let t = second.map(widen);
    segment_meets_triangle(s[(i + 1) % 3], s[(i + 2) % 3], t)
        || segment_meets_triangle(t[(j + 1) % 3], t[(j + 2) % 3], s)
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: [Vec3; 3] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];

    #[test]
    fn a_fold_at_a_shared_corner_crosses_a_fan_does_not() {
        // Both share the corner (0, 0, 0) of T.
        let beside = [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.5, 0.0]];
        assert!(!triangles_cross_beyond_corner(T, 0, beside, 0));
        let above = [[0.0, 0.0, 0.0], [0.5, 0.5, 1.0], [0.2, 0.6, 1.0]];
        assert!(!triangles_cross_beyond_corner(T, 0, above, 0));
        // Folded through T's interior: its far edge passes below the plane of T.
        let folded = [[0.0, 0.0, 0.0], [0.3, 0.3, -0.5], [0.3, 0.3, 0.5]];
        assert!(triangles_cross_beyond_corner(T, 0, folded, 0));
        // The same fold seen with the corners in another order.
        let rotated = [folded[1], folded[2], folded[0]];
        assert!(triangles_cross_beyond_corner(T, 0, rotated, 2));
    }

    #[test]
    fn closest_point_regions() {
        let face = closest_on_triangle([0.2, 0.2, 1.0], T);
        assert_eq!(face.feature, Feature::Face);
        assert!((face.distance_squared - 1.0).abs() < 1e-6);
        assert_eq!(
            closest_on_triangle([-1.0, -1.0, 0.5], T).feature,
            Feature::Vertex(0)
        );
        assert_eq!(
            closest_on_triangle([2.0, -0.1, 0.0], T).feature,
            Feature::Vertex(1)
        );
        let hypotenuse = closest_on_triangle([1.0, 1.0, 0.0], T);
        assert_eq!(hypotenuse.feature, Feature::Edge(1));
        assert!((hypotenuse.point[0] - 0.5).abs() < 1e-6);
        assert_eq!(
            closest_on_triangle([0.5, -1.0, 0.0], T).feature,
            Feature::Edge(0)
        );
        assert_eq!(
            closest_on_triangle([-1.0, 0.5, 0.0], T).feature,
            Feature::Edge(2)
        );
    }

    #[test]
    fn ray_hits_and_misses() {
        let (t, bary) = ray_triangle([0.25, 0.25, 1.0], [0.0, 0.0, -1.0], T).unwrap();
        assert!((t - 1.0).abs() < 1e-6);
        assert!((bary[1] - 0.25).abs() < 1e-6 && (bary[2] - 0.25).abs() < 1e-6);
        assert!(ray_triangle([0.9, 0.9, 1.0], [0.0, 0.0, -1.0], T).is_none());
        assert!(ray_triangle([0.2, 0.2, 1.0], [1.0, 0.0, 0.0], T).is_none());
    }

    #[test]
    fn solid_angle_of_a_face_seen_from_close_by_is_half() {
        let big = [
            [-100.0, -100.0, 0.0],
            [100.0, -100.0, 0.0],
            [0.0, 100.0, 0.0],
        ];
        assert!((solid_angle_fraction([0.0, 0.0, -0.01], big) - 0.5).abs() < 1e-3);
        assert!((solid_angle_fraction([0.0, 0.0, 0.01], big) + 0.5).abs() < 1e-3);
    }

    #[test]
    fn crossing_triangles() {
        let vertical = [[0.2, 0.2, -1.0], [0.3, 0.2, 1.0], [0.2, 0.3, 1.0]];
        assert!(triangles_cross(T, vertical));
        let above = [[0.2, 0.2, 0.5], [0.3, 0.2, 1.0], [0.2, 0.3, 1.0]];
        assert!(!triangles_cross(T, above));
        let beside = [[2.0, 0.0, -1.0], [2.0, 1.0, 1.0], [2.0, 0.0, 1.0]];
        assert!(!triangles_cross(T, beside));
    }
}
