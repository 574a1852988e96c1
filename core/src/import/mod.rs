//! Real hair into strips: hair-card meshes ([`cards`]) and strand grooms ([`strands`]) become
//! [`Strip`]s with layers; [`metrics`] measures how faithfully the strips rebuild the original, and
//! [`variations`] turns imported strips into a database style with blendshape variations.
//!
//! Everything here works on values already in memory (parsed OBJ meshes, strand polylines): the
//! application reads and streams files.

pub mod cards;
pub mod metrics;
pub mod strands;
pub mod variations;

use crate::db::Layer;
use crate::head::Head;
use crate::strip::{Frame, N_SAMPLES, Strip, any_perpendicular, axis_tangents};
use glam::Vec3;
use rstar::{PointDistance, RTree, RTreeObject};

/// Strips recovered from imported hair.
#[derive(Debug, Clone, PartialEq)]
pub struct Imported {
    /// The strips, frames from the original surface where there is one.
    pub strips: Vec<Strip>,
    /// Outer or inner layer of each strip, by depth.
    pub layers: Vec<Layer>,
    /// Input elements that gave no strip (faces that are not quads, degenerate cards or strands).
    pub skipped: usize,
}

impl Imported {
    /// Number of outer-layer strips.
    pub fn n_outer(&self) -> usize {
        self.layers.iter().filter(|l| **l == Layer::Outer).count()
    }
}

/// Resamples a polyline with per-point widths and normals to [`N_SAMPLES`] samples evenly spaced by
/// arc length; `None` when it has no length.
pub(crate) fn resample_with(
    points: &[Vec3],
    widths: &[f32],
    normals: &[Vec3],
) -> Option<([Vec3; N_SAMPLES], [f32; N_SAMPLES], [Vec3; N_SAMPLES])> {
    let n = points.len();
    if n < 2 || widths.len() != n || normals.len() != n {
        return None;
    }
    let mut cumulative = Vec::with_capacity(n);
    let mut total = 0.0f32;
    cumulative.push(0.0);
    for w in points.windows(2) {
        total += w[0].distance(w[1]);
        cumulative.push(total);
    }
    if total.is_nan() || total <= 1e-6 || !total.is_finite() {
        return None;
    }
    let mut out_p = [Vec3::ZERO; N_SAMPLES];
    let mut out_w = [0.0; N_SAMPLES];
    let mut out_n = [Vec3::ZERO; N_SAMPLES];
    let mut seg = 0usize;
    for k in 0..N_SAMPLES {
        let s = total * k as f32 / (N_SAMPLES - 1) as f32;
        while seg + 2 < n && cumulative[seg + 1] < s {
            seg += 1;
        }
        let span = cumulative[seg + 1] - cumulative[seg];
        let t = if span > 0.0 {
            ((s - cumulative[seg]) / span).clamp(0.0, 1.0)
        } else {
            0.0
        };
        out_p[k] = points[seg].lerp(points[seg + 1], t);
        out_w[k] = widths[seg] + (widths[seg + 1] - widths[seg]) * t;
        out_n[k] = normals[seg].lerp(normals[seg + 1], t);
    }
    Some((out_p, out_w, out_n))
}

/// A strip whose frames follow given surface normals (instead of parallel transport): `d` along
/// the axis, `n` the normal made perpendicular to it, `r = n × d`.
pub fn strip_with_normals(
    points: [Vec3; N_SAMPLES],
    widths: [f32; N_SAMPLES],
    normals: &[Vec3; N_SAMPLES],
    curvature: f32,
) -> Strip {
    let tangents = axis_tangents(&points);
    let mut frames = [Frame {
        d: Vec3::Y,
        r: Vec3::X,
        n: Vec3::Z,
    }; N_SAMPLES];
    let mut previous = any_perpendicular(tangents[0]);
    for k in 0..N_SAMPLES {
        let d = tangents[k];
        let mut n = normals[k] - d * normals[k].dot(d);
        if n.length_squared() < 1e-12 || !n.is_finite() {
            // The normal runs along the axis here: keep the previous one, made perpendicular.
            n = previous - d * previous.dot(d);
            if n.length_squared() < 1e-12 {
                n = any_perpendicular(d);
            }
        }
        let n = n.normalize();
        previous = n;
        frames[k] = Frame {
            d,
            r: n.cross(d),
            n,
        };
    }
    Strip {
        points,
        frames,
        widths,
        curvature,
    }
}

/// Outward normal of the head at `p`: the level set's gradient, or the direction from the cranium
/// centre where the gradient vanishes.
pub(crate) fn outward(head: &Head, p: Vec3) -> Vec3 {
    let (_, g) = head.level_set().sample(p);
    let g = g.normalize_or_zero();
    if g != Vec3::ZERO {
        return g;
    }
    let radial = (p - head.frame().center).normalize_or_zero();
    if radial == Vec3::ZERO {
        Vec3::Y
    } else {
        radial
    }
}

struct DepthSample {
    p: [f32; 3],
    strip: u32,
    depth: f32,
}

impl RTreeObject for DepthSample {
    type Envelope = rstar::AABB<[f32; 3]>;
    fn envelope(&self) -> Self::Envelope {
        rstar::AABB::from_point(self.p)
    }
}

impl PointDistance for DepthSample {
    fn distance_2(&self, point: &[f32; 3]) -> f32 {
        let d = Vec3::from(self.p) - Vec3::from(*point);
        d.length_squared()
    }
}

/// Outer or inner layer by depth: a sample is covered when some sample of another strip within
/// `radius` lies farther from the head by more than half their distance (more above it than beside
/// it); a strip with more than half of its samples covered is inner.
pub fn classify_layers(strips: &[Strip], head: &Head, radius: f32) -> Vec<Layer> {
    let level_set = head.level_set();
    let samples: Vec<DepthSample> = strips
        .iter()
        .enumerate()
        .flat_map(|(i, s)| {
            s.points.iter().map(move |p| DepthSample {
                p: p.to_array(),
                strip: i as u32,
                depth: level_set.signed_distance(*p),
            })
        })
        .collect();
    let depths: Vec<f32> = samples.iter().map(|s| s.depth).collect();
    let tree = RTree::bulk_load(samples);
    strips
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let covered = s
                .points
                .iter()
                .enumerate()
                .skip(1)
                .filter(|(k, p)| {
                    let own = depths[i * N_SAMPLES + k];
                    tree.locate_within_distance(p.to_array(), radius * radius)
                        .any(|q| {
                            q.strip != i as u32
                                && q.depth - own > 0.5 * Vec3::from(q.p).distance(**p)
                        })
                })
                .count();
            if covered * 2 > N_SAMPLES - 1 {
                Layer::Inner
            } else {
                Layer::Outer
            }
        })
        .collect()
}
