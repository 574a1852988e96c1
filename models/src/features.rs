//! What the network sees: strips in the head's frame, normalised by the cranium radius, put in a
//! canonical order (so that the order in which they were drawn never matters), and paired: every pair
//! i < j of n ≥ 2 strips, or a single strip with itself. Also the drawn-stroke perturbations the
//! training and evaluation sets are made with.

use crate::net::PAIR_INPUT;
use hairbrush_core::glam::{Quat, Vec3};
use hairbrush_core::head::HeadFrame;
use hairbrush_core::rng::SplitMix64;
use hairbrush_core::strip::{Axis, N_SAMPLES, resample_axis};

/// One strip as network input: 30 samples × (x, y, z), head-relative and radius-normalised.
pub type StripInput = [f32; N_SAMPLES * 3];

/// Normalises an axis: `(p − centre) / radius`.
pub fn normalise(axis: &Axis, frame: &HeadFrame) -> StripInput {
    let inv = 1.0 / frame.radius.max(f32::MIN_POSITIVE);
    let mut out = [0.0; N_SAMPLES * 3];
    for (k, p) in axis.iter().enumerate() {
        let q = (*p - frame.center) * inv;
        out[3 * k] = q.x;
        out[3 * k + 1] = q.y;
        out[3 * k + 2] = q.z;
    }
    out
}

/// Sorts strips lexicographically by their values (total order): any permutation of the same strips
/// gives the same pairs in the same order.
pub fn canonical_order(strips: &mut [StripInput]) {
    strips.sort_by(|a, b| {
        a.iter()
            .zip(b.iter())
            .map(|(x, y)| x.total_cmp(y))
            .find(|o| o.is_ne())
            .unwrap_or(std::cmp::Ordering::Equal)
    });
}

/// Number of pairs for `n` strips.
pub fn n_pairs(n: usize) -> usize {
    if n <= 1 { n } else { n * (n - 1) / 2 }
}

/// The pair rows (n_pairs × 180, row-major) of strips already in canonical order.
pub fn pair_rows(strips: &[StripInput]) -> Vec<f32> {
    let n = strips.len();
    let mut out = Vec::with_capacity(n_pairs(n) * PAIR_INPUT);
    if n == 1 {
        out.extend_from_slice(&strips[0]);
        out.extend_from_slice(&strips[0]);
        return out;
    }
    for i in 0..n {
        for j in i + 1..n {
            out.extend_from_slice(&strips[i]);
            out.extend_from_slice(&strips[j]);
        }
    }
    out
}

/// The strips of axes in any order, normalised and in canonical order, flattened (n × 90): the input
/// of [`crate::net::Model::forward_strip_batch`].
pub fn strips_of_axes(axes: &[Axis], frame: &HeadFrame) -> Vec<f32> {
    let mut strips: Vec<StripInput> = axes.iter().map(|a| normalise(a, frame)).collect();
    canonical_order(&mut strips);
    strips.into_iter().flatten().collect()
}

/// The pair rows of axes in any order.
pub fn pairs_of_axes(axes: &[Axis], frame: &HeadFrame) -> Vec<f32> {
    let mut strips: Vec<StripInput> = axes.iter().map(|a| normalise(a, frame)).collect();
    canonical_order(&mut strips);
    pair_rows(&strips)
}

/// How strongly drawn strokes differ from database strips (lengths relative to the cranium radius).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Perturbation {
    /// Per-point jitter of the drawn polyline (standard deviation).
    pub jitter: f32,
    /// Uneven speed: how far the drawing parameter strays from arc length (0 = even).
    pub speed: f32,
    /// Shortest kept fraction of the strip's length (1 = never shortened).
    pub min_length: f32,
    /// Largest offset of the whole drawing (roots a little off the scalp).
    pub offset: f32,
    /// Largest rotation of the whole drawing about the head's centre (radians).
    pub rotation: f32,
}

impl Default for Perturbation {
    fn default() -> Self {
        Self {
            jitter: 0.012,
            speed: 0.25,
            min_length: 0.7,
            offset: 0.04,
            rotation: 0.08,
        }
    }
}

/// A strip as a user might draw it: a shorter prefix of it, walked at uneven speed with a jittery
/// hand, then resampled like every stroke. `shift` and `rotation` are shared by one drawing.
pub fn drawn(
    axis: &Axis,
    frame: &HeadFrame,
    p: &Perturbation,
    shift: Vec3,
    rotation: Quat,
    rng: &mut SplitMix64,
) -> Axis {
    const DENSE: usize = 48;
    let keep = rng.range(p.min_length.min(1.0), 1.0);
    let phase = rng.range(0.0, std::f32::consts::TAU);
    let amount = rng.range(-p.speed, p.speed);
    let r = frame.radius;
    let mut dense = Vec::with_capacity(DENSE);
    for d in 0..DENSE {
        let t = d as f32 / (DENSE - 1) as f32;
        // A monotone warp of the parameter: uneven speed along the stroke.
        let warped = (t + amount * libm::sinf(std::f32::consts::PI * t + phase) * t * (1.0 - t))
            .clamp(0.0, 1.0);
        let s = warped * keep * (N_SAMPLES - 1) as f32;
        let k = (s as usize).min(N_SAMPLES - 2);
        let q = axis[k].lerp(axis[k + 1], s - k as f32);
        let noise = if d == 0 {
            Vec3::ZERO
        } else {
            Vec3::new(rng.normal(), rng.normal(), rng.normal()) * (p.jitter * r)
        };
        dense.push(frame.center + rotation * (q + noise - frame.center) + shift);
    }
    resample_axis(&dense).unwrap_or(*axis)
}

/// The shared shift and rotation of one drawing.
pub fn drawing_transform(
    frame: &HeadFrame,
    p: &Perturbation,
    rng: &mut SplitMix64,
) -> (Vec3, Quat) {
    let dir = Vec3::new(rng.normal(), rng.normal(), rng.normal()).normalize_or_zero();
    let shift = dir * (rng.range(0.0, p.offset) * frame.radius);
    let axis = Vec3::new(rng.normal(), rng.normal(), rng.normal()).normalize_or(Vec3::Y);
    let rotation = Quat::from_axis_angle(axis, rng.range(-p.rotation, p.rotation));
    (shift, rotation)
}
