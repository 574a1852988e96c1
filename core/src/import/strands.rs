//! Strand grooms to strips. Strands are resampled to [`N_SAMPLES`] samples, rooted at the end nearer
//! the head, and grouped into wisps by farthest-point clustering (k-centre) under the mean
//! point-wise distance: centres are added, farthest strand first, until every strand lies within
//! the wisp radius of one. Each wisp becomes one strip: the sample-wise mean of its strands, as wide
//! as the strands spread across it and at least as wide as the gap to the nearest wisp (within one
//! to four wisp radii, so that neighbouring wisps' strips meet), lying flat on the head (its normal
//! is the head's outward normal). Deterministic: ties go to the lowest strand index.
//!
//! The strands are taken in the coordinates of the head they were groomed on; put them on another
//! head with [`Similarity::between`] (their cranium spheres matched: a uniform scale about the
//! centre, then a translation).

use super::{Imported, classify_layers, outward, strip_with_normals};
use crate::distance::mean_sample_distance;
use crate::error::{CoreError, Result};
use crate::head::{Head, HeadFrame};
use crate::strip::{N_SAMPLES, Strip, resample_axis};
use glam::Vec3;

/// Import settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StrandOptions {
    /// Wisp radius (mean point-wise distance from a wisp's centre strand), relative to the cranium.
    pub wisp_radius_relative: f32,
    /// At most this many wisps (strips).
    pub max_wisps: usize,
    /// Cross curvature of the strips.
    pub curvature: f32,
    /// Neighbourhood for layers, relative to the cranium.
    pub layer_radius_relative: f32,
}

impl Default for StrandOptions {
    fn default() -> Self {
        Self {
            wisp_radius_relative: 0.06,
            max_wisps: 2000,
            curvature: 0.15,
            layer_radius_relative: 0.1,
        }
    }
}

/// A similarity transform `p ↦ translation + scale · p`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Uniform scale.
    pub scale: f32,
    /// Translation after scaling.
    pub translation: Vec3,
}

impl Similarity {
    /// The transform taking cranium `from` onto cranium `to` (centre onto centre, radius onto radius).
    pub fn between(from: HeadFrame, to: HeadFrame) -> Self {
        let scale = to.radius / from.radius.max(f32::MIN_POSITIVE);
        Self {
            scale,
            translation: to.center - from.center * scale,
        }
    }

    /// Applies it.
    pub fn apply(&self, p: Vec3) -> Vec3 {
        self.translation + p * self.scale
    }
}

/// Groups `strands` (polylines, root first or last) into wisps and returns one strip per wisp.
/// Strands of fewer than two points or no length are skipped and counted; a non-finite coordinate
/// is an error naming the strand and the point.
pub fn strands_to_strips(
    strands: &[Vec<Vec3>],
    head: &Head,
    options: &StrandOptions,
) -> Result<Imported> {
    let level_set = head.level_set();
    let mut axes: Vec<[Vec3; N_SAMPLES]> = Vec::with_capacity(strands.len());
    let mut skipped = 0usize;
    for (s, strand) in strands.iter().enumerate() {
        if let Some(k) = strand.iter().position(|p| !p.is_finite()) {
            return Err(CoreError::Import(format!(
                "strand {s} point {k} is not finite ({:?})",
                strand[k]
            )));
        }
        if strand.len() < 2 {
            skipped += 1;
            continue;
        }
        let mut points = strand.clone();
        let (first, last) = (points[0], points[points.len() - 1]);
        if level_set.signed_distance(last) < level_set.signed_distance(first) {
            points.reverse();
        }
        match resample_axis(&points) {
            Ok(axis) => axes.push(axis),
            Err(_) => skipped += 1,
        }
    }
    if axes.is_empty() {
        return Err(CoreError::Import(format!(
            "none of the {} strands has two distinct points",
            strands.len()
        )));
    }
    let radius = options.wisp_radius_relative * head.frame().radius;
    // Farthest-point k-centre.
    let n = axes.len();
    let mut nearest_centre = vec![0usize; n];
    let mut distance: Vec<f32> = axes
        .iter()
        .map(|a| mean_sample_distance(a, &axes[0]))
        .collect();
    let mut centres = vec![0usize];
    while centres.len() < options.max_wisps.max(1) {
        let (far, d) =
            distance
                .iter()
                .enumerate()
                .fold((0usize, f32::NEG_INFINITY), |best, (i, d)| {
                    if *d > best.1 { (i, *d) } else { best }
                });
        if d <= radius {
            break;
        }
        let c = centres.len();
        centres.push(far);
        for i in 0..n {
            let di = mean_sample_distance(&axes[i], &axes[far]);
            if di < distance[i] {
                distance[i] = di;
                nearest_centre[i] = c;
            }
        }
    }
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); centres.len()];
    for (i, c) in nearest_centre.iter().enumerate() {
        members[*c].push(i);
    }
    let members: Vec<Vec<usize>> = members.into_iter().filter(|m| !m.is_empty()).collect();
    let wisp_axes: Vec<[Vec3; N_SAMPLES]> = members
        .iter()
        .map(|m| {
            let inv = 1.0 / m.len() as f32;
            std::array::from_fn(|k| {
                m.iter().map(|&i| axes[i][k]).fold(Vec3::ZERO, |a, b| a + b) * inv
            })
        })
        .collect();
    // Sparse grooms (guide strands, each standing for many hairs) leave gaps between wisps: a strip
    // is at least as wide as the distance to its nearest neighbouring wisp (within 1–4 wisp radii).
    let spacing: Vec<f32> = (0..wisp_axes.len())
        .map(|a| {
            let nearest = (0..wisp_axes.len())
                .filter(|&b| b != a)
                .map(|b| mean_sample_distance(&wisp_axes[a], &wisp_axes[b]))
                .fold(f32::INFINITY, f32::min);
            if nearest.is_finite() {
                nearest.clamp(radius, 4.0 * radius)
            } else {
                radius
            }
        })
        .collect();
    let strips: Vec<Strip> = members
        .iter()
        .zip(&wisp_axes)
        .zip(&spacing)
        .map(|((m, axis), &spacing)| {
            let axis = *axis;
            let tangents = crate::strip::axis_tangents(&axis);
            let widths: [f32; N_SAMPLES] = std::array::from_fn(|k| {
                let spread = m
                    .iter()
                    .map(|&i| {
                        let off = axes[i][k] - axis[k];
                        (off - tangents[k] * off.dot(tangents[k])).length()
                    })
                    .fold(0.0f32, f32::max);
                let taper = 1.0 - 0.4 * k as f32 / (N_SAMPLES - 1) as f32;
                (2.0 * spread).max(spacing) * taper
            });
            let normals: [Vec3; N_SAMPLES] = std::array::from_fn(|k| outward(head, axis[k]));
            strip_with_normals(axis, widths, &normals, options.curvature)
        })
        .collect();
    let layers = classify_layers(
        &strips,
        head,
        options.layer_radius_relative * head.frame().radius,
    );
    Ok(Imported {
        strips,
        layers,
        skipped,
    })
}
