//! The shape-matching distance d_SM of the paper (equations 1–3): the point-wise distance between two
//! strips' corresponding samples, scaled up by their relative length difference.

use crate::strip::{Axis, N_SAMPLES, axis_length};

/// ω of equation 2, as in the paper.
pub const OMEGA: f32 = 3.0;

/// Equation 2: `ΔL = 1 + ω |l_a − l_b| / |l_a + l_b|`; 1 when the lengths are equal.
pub fn length_factor(length_a: f32, length_b: f32) -> f32 {
    let sum = length_a + length_b;
    if sum <= 0.0 {
        return 1.0;
    }
    1.0 + OMEGA * (length_a - length_b).abs() / sum
}

/// Equation 3: `sqrt(Σ_k |p_k^a − p_k^b|²)` over corresponding samples.
pub fn distance_points_points(a: &Axis, b: &Axis) -> f32 {
    let mut sum = 0.0f32;
    for k in 0..N_SAMPLES {
        sum += a[k].distance_squared(b[k]);
    }
    sum.sqrt()
}

/// Mean distance between corresponding samples (the fit measure of suggestions, and the wisp
/// distance of strand import).
pub fn mean_sample_distance(a: &Axis, b: &Axis) -> f32 {
    (0..N_SAMPLES).map(|k| a[k].distance(b[k])).sum::<f32>() / N_SAMPLES as f32
}

/// Equation 1: `d_SM(a, b) = ΔL · d(a, b)`.
pub fn distance_strip_strip(a: &Axis, b: &Axis) -> f32 {
    distance_strip_strip_with_lengths(a, axis_length(a), b, axis_length(b))
}

/// [`distance_strip_strip`] with the lengths already known (matching caches them).
pub fn distance_strip_strip_with_lengths(a: &Axis, length_a: f32, b: &Axis, length_b: f32) -> f32 {
    length_factor(length_a, length_b) * distance_points_points(a, b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    fn line(from: Vec3, dir: Vec3, length: f32) -> Axis {
        std::array::from_fn(|i| from + dir * (length * i as f32 / (N_SAMPLES - 1) as f32))
    }

    #[test]
    fn symmetric_zero_on_self_and_unit_length_factor() {
        let a = line(Vec3::ZERO, Vec3::NEG_Y, 1.0);
        let b = line(
            Vec3::new(0.1, 0.0, 0.0),
            Vec3::new(0.3, -1.0, 0.0).normalize(),
            1.0,
        );
        assert_eq!(distance_strip_strip(&a, &a), 0.0);
        assert_eq!(distance_strip_strip(&a, &b), distance_strip_strip(&b, &a));
        assert!((length_factor(1.0, 1.0) - 1.0).abs() < 1e-7);
        // Equal lengths: d_SM is exactly the point-wise distance.
        let equal = distance_strip_strip(&a, &b) - distance_points_points(&a, &b);
        assert!(equal.abs() < 1e-5);
    }

    #[test]
    fn grows_with_shape_and_length_differences() {
        let a = line(Vec3::ZERO, Vec3::NEG_Y, 1.0);
        let mut last = 0.0;
        for k in 1..6 {
            let dir = Vec3::new(0.1 * k as f32, -1.0, 0.0).normalize();
            let d = distance_strip_strip(&a, &line(Vec3::ZERO, dir, 1.0));
            assert!(d > last, "bending more must cost more");
            last = d;
        }
        let mut last = 0.0;
        for k in 1..6 {
            let length = 1.0 + 0.2 * k as f32;
            let b = line(Vec3::ZERO, Vec3::NEG_Y, length);
            let d = distance_strip_strip(&a, &b);
            assert!(d > last, "a longer strip must be farther");
            // The length factor penalises more than the point-wise distance alone.
            assert!(d > distance_points_points(&a, &b));
            last = d;
        }
        assert!((length_factor(1.0, 3.0) - (1.0 + OMEGA * 0.5)).abs() < 1e-6);
    }
}
