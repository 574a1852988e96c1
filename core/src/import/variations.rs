//! An imported hairstyle as a database style: the imported strips (pushed out of the head where
//! they dip into it) are the base model, and ten
//! blendshape variations are made from it by smooth non-rigid deformations that keep every root and
//! the topology — shorter and longer, more volume, a swirl about the head's axis, swept back, forward, to either side,
//! hanging lower, and a seeded mix — so that matching, fitting, the network and the hint rendering
//! treat imported styles exactly like generated ones.

use super::{Imported, outward};
use crate::db::{StripInfo, Style, StyleKind, cluster::representative_clusters};
use crate::error::{CoreError, Result};
use crate::head::Head;
use crate::rng::SplitMix64;
use crate::strip::{Axis, N_SAMPLES, StripStyle, axis_length, axis_tangents, resample_axis};
use glam::Vec3;

/// Roots farther than this from the head (relative to the cranium) are extended down to it.
pub const ROOT_GAP_RELATIVE: f32 = 0.05;

/// Number of variations made for an imported style.
pub const N_VARIATIONS: usize = 10;

/// Describes the style to make.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportedStyleSpec {
    /// Database id, e.g. `scalp-import-short02`.
    pub id: String,
    /// Human-readable name.
    pub name: String,
    /// Scalp, beard or eyebrow.
    pub kind: StyleKind,
    /// Where it comes from, e.g. `import:short02`.
    pub source: String,
    /// Tags.
    pub tags: Vec<String>,
    /// Seed of the mixed variation.
    pub seed: u64,
}

/// The least-squares line through per-sample widths, as root and tip widths (never negative).
fn fit_widths(widths: &[f32; N_SAMPLES]) -> (f32, f32) {
    let n = N_SAMPLES as f32;
    let ts: Vec<f32> = (0..N_SAMPLES)
        .map(|k| k as f32 / (N_SAMPLES - 1) as f32)
        .collect();
    let mean_t = ts.iter().sum::<f32>() / n;
    let mean_w = widths.iter().sum::<f32>() / n;
    let (mut num, mut den) = (0.0, 0.0);
    for (t, w) in ts.iter().zip(widths) {
        num += (t - mean_t) * (w - mean_w);
        den += (t - mean_t) * (t - mean_t);
    }
    let slope = if den > 0.0 { num / den } else { 0.0 };
    // Never narrower than a fifth of the mean width at either end (a card pointed at its root
    // still shows at its root).
    let floor = 0.2 * mean_w.max(0.0);
    let root = (mean_w - slope * mean_t).max(floor);
    let tip = (mean_w + slope * (1.0 - mean_t)).max(floor);
    (root.min(10.0), tip.min(10.0))
}

/// The part of `axis` from the root to `fraction` of its length, or the axis extended past its tip
/// (along the last direction, bending down a little) when `fraction > 1`; resampled.
fn change_length(axis: &Axis, fraction: f32) -> Axis {
    let length = axis_length(axis);
    let mut points: Vec<Vec3> = Vec::with_capacity(N_SAMPLES + 8);
    if fraction <= 1.0 {
        let target = length * fraction;
        let mut walked = 0.0;
        points.push(axis[0]);
        for w in axis.windows(2) {
            let step = w[0].distance(w[1]);
            if walked + step >= target {
                let t = if step > 0.0 {
                    (target - walked) / step
                } else {
                    0.0
                };
                points.push(w[0].lerp(w[1], t));
                break;
            }
            walked += step;
            points.push(w[1]);
        }
    } else {
        points.extend_from_slice(axis);
        let tangents = axis_tangents(axis);
        let mut dir = tangents[N_SAMPLES - 1];
        let extra = length * (fraction - 1.0);
        let steps = 8;
        let mut p = axis[N_SAMPLES - 1];
        for _ in 0..steps {
            dir = (dir + Vec3::new(0.0, -0.15, 0.0)).normalize_or_zero();
            p += dir * (extra / steps as f32);
            points.push(p);
        }
    }
    resample_axis(&points).unwrap_or(*axis)
}

/// Displaces every sample by `offset(k, s)` where `s` is its arc fraction; the root stays.
fn displace(axis: &Axis, offset: impl Fn(usize, f32, Vec3) -> Vec3) -> Axis {
    std::array::from_fn(|k| {
        if k == 0 {
            axis[0]
        } else {
            let s = k as f32 / (N_SAMPLES - 1) as f32;
            axis[k] + offset(k, s, axis[k])
        }
    })
}

/// Builds the style: base model = the imported strips' axes, then [`N_VARIATIONS`] deformations, each
/// pushed out of the head.
pub fn style_from_import(
    spec: &ImportedStyleSpec,
    imported: &Imported,
    head: &Head,
) -> Result<Style> {
    if imported.strips.is_empty() {
        return Err(CoreError::Import(format!(
            "style {} has no strips",
            spec.id
        )));
    }
    let frame = head.frame();
    let r = frame.radius;
    let level_set = head.level_set();
    let mut infos = Vec::with_capacity(imported.strips.len());
    let mut base: Vec<Axis> = Vec::with_capacity(imported.strips.len());
    for (i, (strip, layer)) in imported.strips.iter().zip(&imported.layers).enumerate() {
        let min_distance = strip
            .points
            .iter()
            .skip(1)
            .map(|p| level_set.signed_distance(*p))
            .fold(f32::INFINITY, f32::min);
        let clearance = min_distance.clamp(0.005 * r, 0.03 * r);
        // Cards and strands may dip into the head (roots under the scalp, tips through an ear):
        // the database holds hair outside it, like every generated style.
        let mut axis = strip.points;
        // Layered cards may start well above the scalp; database strips grow from the head, so such
        // a strip is extended down to the surface below its root (hidden under the card itself).
        if level_set.signed_distance(axis[0]) > ROOT_GAP_RELATIVE * r
            && let Some(surface) = head.project_to_surface(axis[0])
        {
            let mut points = Vec::with_capacity(N_SAMPLES + 1);
            points.push(surface.position + surface.normal * clearance);
            points.extend_from_slice(&axis);
            axis = resample_axis(&points).unwrap_or(axis);
        }
        axis[0] = head.push_out_fast(axis[0], clearance);
        head.resolve_axis_collision(&mut axis, clearance);
        let (width_root, width_tip) = fit_widths(&strip.widths);
        infos.push(StripInfo {
            root: axis[0],
            root_normal: outward(head, axis[0]),
            layer: *layer,
            style: StripStyle {
                width_root,
                width_tip,
                curvature: strip.curvature.clamp(0.0, 1.0),
            },
            // Golden-angle phases: neighbouring strips never curl in step.
            curl_phase: (i as f32 * 2.399_963) % std::f32::consts::TAU,
            clearance,
        });
        base.push(axis);
    }
    let back = frame.to_world(Vec3::new(0.0, 0.0, -1.0)) - frame.to_world(Vec3::ZERO);
    let side = frame.to_world(Vec3::new(1.0, 0.0, 0.0)) - frame.to_world(Vec3::ZERO);
    let down = -Vec3::Y;
    let centre = frame.center;
    let radial = move |p: Vec3| (p - centre).normalize_or_zero();
    let mut rng = SplitMix64::new(spec.seed);
    let mix: Vec<Vec3> = (0..base.len())
        .map(|_| {
            Vec3::new(
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 0.2),
                rng.range(-1.0, 1.0),
            )
        })
        .collect();
    let variation = |v: usize, i: usize, axis: &Axis| -> Axis {
        let length = axis_length(axis);
        let bend = |dir: Vec3, amount: f32| {
            displace(axis, move |_, s, _| {
                dir.normalize_or_zero() * (amount * length * s * s)
            })
        };
        match v {
            1 => change_length(axis, 0.8),
            2 => change_length(axis, 1.2),
            3 => displace(axis, |_, s, p| radial(p) * (0.12 * r * s.sqrt())),
            4 => {
                // A swirl about the head's vertical axis: hair lying on the head moves along it.
                let up = frame.to_world(Vec3::Y) - frame.to_world(Vec3::ZERO);
                displace(axis, |_, s, p| {
                    let rotation = glam::Quat::from_axis_angle(up.normalize_or_zero(), 0.35 * s);
                    centre + rotation * (p - centre) - p
                })
            }
            5 => bend(back, 0.3),
            6 => bend(-back, 0.25),
            7 => bend(side, 0.3),
            8 => bend(-side, 0.3),
            9 => bend(down, 0.3),
            _ => {
                let longer = change_length(axis, 1.1);
                let dir = mix[i];
                displace(&longer, |_, s, p| {
                    dir * (0.2 * length * s * s) + radial(p) * (0.05 * r * s)
                })
            }
        }
    };
    let mut models = vec![base.clone()];
    for v in 1..=N_VARIATIONS {
        let model: Vec<Axis> = base
            .iter()
            .enumerate()
            .map(|(i, axis)| {
                let mut out = variation(v, i, axis);
                out[0] = axis[0];
                head.resolve_axis_collision(&mut out, infos[i].clearance);
                out
            })
            .collect();
        models.push(model);
    }
    let mut style = Style {
        id: spec.id.clone(),
        name: spec.name.clone(),
        kind: spec.kind,
        tags: spec.tags.clone(),
        source: spec.source.clone(),
        strips: infos,
        models,
        clusters: Vec::new(),
        curliness_levels: if spec.kind == StyleKind::Scalp { 5 } else { 1 },
    };
    style.clusters = representative_clusters(&style);
    Ok(style)
}
