//! How faithfully strips rebuild imported hair: a symmetric Chamfer distance between the original
//! geometry (card triangles, or strand polylines) and the strip meshes, and the fraction of the
//! original within a tolerance of them. Distances are exact point-to-primitive distances from
//! deterministic area- (or length-) weighted samples, through R*-trees of the primitives.

use crate::geom::closest_point_triangle;
use crate::mesh::Mesh;
use crate::rng::SplitMix64;
use glam::Vec3;
use rstar::{AABB, PointDistance, RTree, RTreeObject};

/// A triangle or a segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Primitive {
    /// A triangle.
    Triangle([Vec3; 3]),
    /// A line segment.
    Segment([Vec3; 2]),
}

impl Primitive {
    fn closest(&self, p: Vec3) -> Vec3 {
        match *self {
            Primitive::Triangle([a, b, c]) => closest_point_triangle(p, a, b, c).0,
            Primitive::Segment([a, b]) => {
                let ab = b - a;
                let l2 = ab.length_squared();
                let t = if l2 > 0.0 {
                    ((p - a).dot(ab) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                a + ab * t
            }
        }
    }

    /// Area (triangles) or length (segments).
    fn measure(&self) -> f32 {
        match *self {
            Primitive::Triangle([a, b, c]) => 0.5 * (b - a).cross(c - a).length(),
            Primitive::Segment([a, b]) => a.distance(b),
        }
    }

    /// A uniform random point.
    fn sample(&self, rng: &mut SplitMix64) -> Vec3 {
        match *self {
            Primitive::Triangle([a, b, c]) => {
                let (r1, r2) = (rng.next_f32().sqrt(), rng.next_f32());
                a * (1.0 - r1) + b * (r1 * (1.0 - r2)) + c * (r1 * r2)
            }
            Primitive::Segment([a, b]) => a.lerp(b, rng.next_f32()),
        }
    }
}

impl RTreeObject for Primitive {
    type Envelope = AABB<[f32; 3]>;
    fn envelope(&self) -> Self::Envelope {
        let (lo, hi) = match *self {
            Primitive::Triangle([a, b, c]) => (a.min(b).min(c), a.max(b).max(c)),
            Primitive::Segment([a, b]) => (a.min(b), a.max(b)),
        };
        AABB::from_corners(lo.to_array(), hi.to_array())
    }
}

impl PointDistance for Primitive {
    fn distance_2(&self, point: &[f32; 3]) -> f32 {
        let p = Vec3::from(*point);
        p.distance_squared(self.closest(p))
    }
}

/// The triangles of a mesh.
pub fn mesh_primitives(mesh: &Mesh) -> Vec<Primitive> {
    mesh.indices
        .chunks_exact(3)
        .filter_map(|t| {
            let get = |i: u32| mesh.positions.get(i as usize).copied();
            Some(Primitive::Triangle([get(t[0])?, get(t[1])?, get(t[2])?]))
        })
        .collect()
}

/// The segments of polylines.
pub fn polyline_primitives(polylines: &[Vec<Vec3>]) -> Vec<Primitive> {
    polylines
        .iter()
        .flat_map(|l| l.windows(2).map(|w| Primitive::Segment([w[0], w[1]])))
        .collect()
}

/// Weighted samples: about `n_target` points spread by area (or length), each weighing its share.
pub fn sample_primitives(primitives: &[Primitive], n_target: usize, seed: u64) -> Vec<(Vec3, f32)> {
    let total: f32 = primitives.iter().map(Primitive::measure).sum();
    if total.is_nan() || total <= 0.0 {
        return Vec::new();
    }
    let density = n_target as f32 / total;
    let mut rng = SplitMix64::new(seed);
    let mut out = Vec::with_capacity(n_target + primitives.len());
    for prim in primitives {
        let m = prim.measure();
        if m.is_nan() || m <= 0.0 {
            continue;
        }
        let k = ((m * density).ceil() as usize).clamp(1, 64);
        for _ in 0..k {
            out.push((prim.sample(&mut rng), m / k as f32));
        }
    }
    out
}

/// Round-trip figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoundTrip {
    /// Mean of the two mean distances (original → rebuilt, rebuilt → original), divided by the
    /// head's radius.
    pub chamfer: f32,
    /// Fraction of the original (by area or length) within the tolerance of the rebuilt geometry.
    pub coverage: f32,
    /// Mean distance original → rebuilt, relative to the radius.
    pub original_to_rebuilt: f32,
    /// Mean distance rebuilt → original, relative to the radius.
    pub rebuilt_to_original: f32,
}

fn mean_distance(samples: &[(Vec3, f32)], tree: &RTree<Primitive>, tolerance: f32) -> (f32, f32) {
    let mut sum = 0.0f64;
    let mut weight = 0.0f64;
    let mut within = 0.0f64;
    for (p, w) in samples {
        let d = tree
            .nearest_neighbor_iter_with_distance_2(p.to_array())
            .next()
            .map_or(f32::INFINITY, |(_, d2)| d2.sqrt());
        sum += f64::from(d) * f64::from(*w);
        weight += f64::from(*w);
        if d <= tolerance {
            within += f64::from(*w);
        }
    }
    if weight <= 0.0 {
        return (f32::INFINITY, 0.0);
    }
    ((sum / weight) as f32, (within / weight) as f32)
}

/// Chamfer distance and coverage between `original` and `rebuilt` (about `n_samples` samples on
/// each), relative to `radius`; `tolerance` (absolute) decides coverage.
pub fn round_trip(
    original: &[Primitive],
    rebuilt: &[Primitive],
    radius: f32,
    tolerance: f32,
    n_samples: usize,
) -> RoundTrip {
    let original_samples = sample_primitives(original, n_samples, 0x5eed_0001);
    let rebuilt_samples = sample_primitives(rebuilt, n_samples, 0x5eed_0002);
    let original_tree = RTree::bulk_load(original.to_vec());
    let rebuilt_tree = RTree::bulk_load(rebuilt.to_vec());
    let (forward, coverage) = mean_distance(&original_samples, &rebuilt_tree, tolerance);
    let (backward, _) = mean_distance(&rebuilt_samples, &original_tree, tolerance);
    let radius = radius.max(f32::MIN_POSITIVE);
    RoundTrip {
        chamfer: 0.5 * (forward + backward) / radius,
        coverage,
        original_to_rebuilt: forward / radius,
        rebuilt_to_original: backward / radius,
    }
}
