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
    /// Jitter of the drawn polyline: the standard deviation of each point's offset.
    pub jitter: f32,
    /// Correlation width of the jitter along the stroke, as a fraction of the stroke (the σ of a
    /// Gaussian over the stroke's parameter). A hand's tremor and its drift from the intended
    /// curve are smooth over a stroke, not independent from point to point: independent offsets
    /// of 0.012 radii at 48 points turn a 0.1-radius eyebrow hair into a scribble ~1.3 radii long.
    /// 0 (the default, which every published held-out figure uses) gives independent offsets.
    /// Correlated jitter turned out to change nothing the network does: 40-epoch networks trained
    /// with widths 0, 0.06 and 0.3 score within a point of each other on held-out sets of every one
    /// of those widths, and the shipped network scores the same on held-out strokes with no
    /// perturbation at all (its errors come from the variations, not from the drawing).
    pub jitter_width: f32,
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
            jitter_width: 0.0,
            speed: 0.25,
            min_length: 0.7,
            offset: 0.04,
            rotation: 0.08,
        }
    }
}

impl Perturbation {
    /// The default perturbation with the jitter correlated over `width` of the stroke.
    pub fn with_jitter_width(width: f32) -> Self {
        Self {
            jitter_width: width,
            ..Self::default()
        }
    }

    /// No perturbation: "drawn" strips are the database's own (resampled).
    pub const NONE: Self = Self {
        jitter: 0.0,
        jitter_width: 0.0,
        speed: 0.0,
        min_length: 1.0,
        offset: 0.0,
        rotation: 0.0,
    };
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
    let noise = tremor::<DENSE>(p.jitter * r, p.jitter_width, rng);
    let mut dense = Vec::with_capacity(DENSE);
    for (d, noise) in noise.iter().enumerate() {
        let t = d as f32 / (DENSE - 1) as f32;
        // A monotone warp of the parameter: uneven speed along the stroke.
        let warped = (t + amount * libm::sinf(std::f32::consts::PI * t + phase) * t * (1.0 - t))
            .clamp(0.0, 1.0);
        let s = warped * keep * (N_SAMPLES - 1) as f32;
        let k = (s as usize).min(N_SAMPLES - 2);
        let q = axis[k].lerp(axis[k + 1], s - k as f32);
        dense.push(frame.center + rotation * (q + *noise - frame.center) + shift);
    }
    resample_axis(&dense).unwrap_or(*axis)
}

/// Offsets of the `N` points of a drawn stroke, the first (the root) fixed: independent normal
/// offsets of standard deviation `sigma` (`width` 0), or the same draws smoothed along the stroke
/// by a Gaussian of `width` (a fraction of the stroke), rescaled so that each point still strays
/// by `sigma` and shifted so that the root stays put.
fn tremor<const N: usize>(sigma: f32, width: f32, rng: &mut SplitMix64) -> [Vec3; N] {
    let draw = |rng: &mut SplitMix64| Vec3::new(rng.normal(), rng.normal(), rng.normal());
    let mut white = [Vec3::ZERO; N];
    for w in white.iter_mut().skip(1) {
        *w = draw(rng);
    }
    if width <= 0.0 || N < 2 {
        return white.map(|w| w * sigma);
    }
    let h = width * (N - 1) as f32;
    let reach = (3.0 * h).ceil() as usize;
    let kernel: Vec<f32> = (0..=reach)
        .map(|k| libm::expf(-0.5 * (k as f32 / h).powi(2)))
        .collect();
    // The white draws extended by `reach` more on either side (the root's own among those
    // before it, since its offset is removed below), so that every point is smoothed over the same
    // statistics: `ext[i]` is point `i − reach`. The kernel's norm makes each smoothed point unit
    // variance; removing the root's offset adds a second such variance far from the root.
    let mut ext: Vec<Vec3> = Vec::with_capacity(N + 2 * reach);
    for _ in 0..=reach {
        ext.push(draw(rng));
    }
    ext.extend_from_slice(&white[1..]);
    for _ in 0..reach {
        ext.push(draw(rng));
    }
    let norm = (kernel[0] * kernel[0] + 2.0 * kernel[1..].iter().map(|k| k * k).sum::<f32>())
        .sqrt()
        * std::f32::consts::SQRT_2;
    let smooth: [Vec3; N] = std::array::from_fn(|d| {
        let c = d + reach;
        let mut sum = ext[c] * kernel[0];
        for (k, w) in kernel.iter().enumerate().skip(1) {
            sum += (ext[c - k] + ext[c + k]) * *w;
        }
        sum
    });
    let root = smooth[0];
    smooth.map(|s| (s - root) * (sigma / norm))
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn independent_jitter_is_the_stream_of_normals_with_the_root_fixed() {
        let (mut a, mut b) = (SplitMix64::new(3), SplitMix64::new(3));
        let noise = tremor::<48>(0.5, 0.0, &mut a);
        assert_eq!(noise[0], Vec3::ZERO);
        for n in &noise[1..] {
            let expected = Vec3::new(b.normal(), b.normal(), b.normal()) * 0.5;
            assert_eq!(*n, expected);
        }
    }

    #[test]
    fn correlated_jitter_keeps_the_root_and_the_spread_but_is_smooth_along_the_stroke() {
        let stats = |width: f32| {
            let mut rng = SplitMix64::new(11);
            let (mut far, mut step, mut n) = (0.0f64, 0.0f64, 0usize);
            for _ in 0..2000 {
                let noise = tremor::<48>(1.0, width, &mut rng);
                assert_eq!(noise[0], Vec3::ZERO, "the root never moves");
                // Far from the root, each coordinate's variance; and the mean squared step between
                // neighbouring points.
                for p in &noise[24..] {
                    far += f64::from(p.length_squared()) / 3.0;
                    n += 1;
                }
                for w in noise[24..].windows(2) {
                    step += f64::from((w[1] - w[0]).length_squared()) / 3.0;
                }
            }
            (far / n as f64, step / (2000.0 * 23.0))
        };
        let (white_var, white_step) = stats(0.0);
        let (smooth_var, smooth_step) = stats(0.06);
        assert!((white_var - 1.0).abs() < 0.05, "{white_var}");
        assert!((smooth_var - 1.0).abs() < 0.1, "{smooth_var}");
        // White offsets step by √2 σ between neighbours; smoothed ones by a small fraction of it.
        assert!((white_step - 2.0).abs() < 0.1, "{white_step}");
        assert!(
            smooth_step < 0.1 * white_step,
            "{smooth_step} against {white_step}"
        );
    }
}
