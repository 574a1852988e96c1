//! Small exact geometric queries: the closest point of a triangle to a point, with the feature
//! (face, edge or vertex) it lies on, so that callers can pick the right pseudonormal for inside tests.

use glam::Vec3;

/// Where on a triangle its closest point to a query lies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feature {
    /// Strictly inside the face.
    Face,
    /// On edge `k` (0: a–b, 1: b–c, 2: c–a).
    Edge(u8),
    /// At vertex `k` (0: a, 1: b, 2: c).
    Vertex(u8),
}

/// The point of triangle `(a, b, c)` closest to `p`, and its feature (Ericson, Real-Time Collision
/// Detection, 5.1.5).
pub fn closest_point_triangle(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> (Vec3, Feature) {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, Feature::Vertex(0));
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (b, Feature::Vertex(1));
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (a + ab * v, Feature::Edge(0));
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (c, Feature::Vertex(2));
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (a + ac * w, Feature::Edge(2));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (b + (c - b) * w, Feature::Edge(1));
    }
    let denom = va + vb + vc;
    if denom.abs() < 1e-30 {
        // Degenerate (zero-area) triangle: fall back to its first vertex.
        return (a, Feature::Vertex(0));
    }
    let v = vb / denom;
    let w = vc / denom;
    (a + ab * v + ac * w, Feature::Face)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regions() {
        let (a, b, c) = (Vec3::ZERO, Vec3::X, Vec3::Y);
        let (q, f) = closest_point_triangle(Vec3::new(0.2, 0.2, 1.0), a, b, c);
        assert!(q.distance(Vec3::new(0.2, 0.2, 0.0)) < 1e-6);
        assert_eq!(f, Feature::Face);
        assert_eq!(
            closest_point_triangle(Vec3::new(-1.0, -1.0, 0.0), a, b, c).1,
            Feature::Vertex(0)
        );
        assert_eq!(
            closest_point_triangle(Vec3::new(2.0, -0.1, 0.0), a, b, c).1,
            Feature::Vertex(1)
        );
        let (q, f) = closest_point_triangle(Vec3::new(0.5, -1.0, 0.0), a, b, c);
        assert!(q.distance(Vec3::new(0.5, 0.0, 0.0)) < 1e-6);
        assert_eq!(f, Feature::Edge(0));
        assert_eq!(
            closest_point_triangle(Vec3::new(1.0, 1.0, 0.0), a, b, c).1,
            Feature::Edge(1)
        );
        assert_eq!(
            closest_point_triangle(Vec3::new(-1.0, 0.5, 0.0), a, b, c).1,
            Feature::Edge(2)
        );
    }
}
