//! Procedural facial hair: beards and mustaches on the jaw, chin and upper lip, and eyebrows on the
//! brow ridge; each a base model and five variations over one set of roots.

use super::grow::{StrandPlan, grow_strand};
use super::scalp::{VariationParams, finish_axis};
use super::{Layer, StripInfo, Style, StyleKind};
use crate::error::{CoreError, Result};
use crate::head::Head;
use crate::rng::SplitMix64;
use crate::strip::StripStyle;
use glam::Vec3;

/// Models per facial style: the base and five variations.
pub const FACIAL_MODELS: usize = 6;

/// Regions of the face, in head-local coordinates (cranium centre at 0, radius 1, +z the face).
fn in_full_beard(q: Vec3) -> bool {
    let ax = q.x.abs();
    let t = ((ax - 0.3) / 0.55).clamp(0.0, 1.0);
    let top = -0.95 + 0.33 * t * t * (3.0 - 2.0 * t);
    let lips = ax < 0.33 && (-1.34..=-1.04).contains(&q.y) && q.z > 0.85;
    let nose = ax < 0.22 && q.y > -0.98;
    q.y < top && q.y > -1.92 && q.z > 0.12 && !lips && !nose
}

fn in_mustache(q: Vec3) -> bool {
    q.x.abs() < 0.36 && (-1.07..=-0.93).contains(&q.y) && q.z > 0.85
}

fn in_goatee(q: Vec3) -> bool {
    in_full_beard(q) && q.x.abs() < 0.34 && q.y < -1.28 && q.y > -1.85
}

/// A beard catalogue entry.
#[derive(Debug, Clone, Copy)]
pub struct BeardSpec {
    /// Id suffix.
    pub id: &'static str,
    /// Display name.
    pub name: &'static str,
    /// Length relative to the cranium radius.
    pub length: f32,
    /// Root spacing relative to the cranium radius.
    pub spacing: f32,
    /// Region predicate on head-local coordinates.
    pub region: fn(Vec3) -> bool,
}

/// The beard and mustache catalogue.
pub fn beard_specs() -> Vec<BeardSpec> {
    vec![
        BeardSpec {
            id: "full",
            name: "Full beard",
            length: 0.42,
            spacing: 0.062,
            region: in_full_beard,
        },
        BeardSpec {
            id: "long",
            name: "Long beard",
            length: 1.15,
            spacing: 0.066,
            region: in_full_beard,
        },
        BeardSpec {
            id: "stubble",
            name: "Boxed stubble",
            length: 0.14,
            spacing: 0.052,
            region: in_full_beard,
        },
        BeardSpec {
            id: "goatee",
            name: "Goatee",
            length: 0.36,
            spacing: 0.052,
            region: in_goatee,
        },
        BeardSpec {
            id: "mustache",
            name: "Mustache",
            length: 0.22,
            spacing: 0.04,
            region: in_mustache,
        },
        BeardSpec {
            id: "van-dyke",
            name: "Van Dyke",
            length: 0.3,
            spacing: 0.048,
            region: |q| in_mustache(q) || in_goatee(q),
        },
        BeardSpec {
            id: "chin-strap",
            name: "Chin strap",
            length: 0.2,
            spacing: 0.05,
            region: |q| in_full_beard(q) && (q.x.abs() > 0.52 || q.y < -1.58),
        },
    ]
}

/// An eyebrow catalogue entry.
#[derive(Debug, Clone, Copy)]
pub struct EyebrowSpec {
    /// Id suffix.
    pub id: &'static str,
    /// Display name.
    pub name: &'static str,
    /// Height of the arch (head-local units).
    pub arch: f32,
    /// Where along the brow the arch peaks (0 inner end, 1 outer end).
    pub peak: f32,
    /// Band thickness at the inner end.
    pub thickness: f32,
    /// Hair length relative to the cranium radius.
    pub length: f32,
}

/// The eyebrow catalogue.
pub fn eyebrow_specs() -> Vec<EyebrowSpec> {
    vec![
        EyebrowSpec {
            id: "straight",
            name: "Straight brows",
            arch: 0.012,
            peak: 0.5,
            thickness: 0.05,
            length: 0.12,
        },
        EyebrowSpec {
            id: "arched",
            name: "Arched brows",
            arch: 0.075,
            peak: 0.55,
            thickness: 0.045,
            length: 0.11,
        },
        EyebrowSpec {
            id: "thick",
            name: "Thick brows",
            arch: 0.03,
            peak: 0.5,
            thickness: 0.085,
            length: 0.14,
        },
        EyebrowSpec {
            id: "thin",
            name: "Thin brows",
            arch: 0.05,
            peak: 0.5,
            thickness: 0.026,
            length: 0.085,
        },
        EyebrowSpec {
            id: "angled",
            name: "Angled brows",
            arch: 0.065,
            peak: 0.75,
            thickness: 0.045,
            length: 0.11,
        },
        EyebrowSpec {
            id: "bushy",
            name: "Bushy brows",
            arch: 0.025,
            peak: 0.45,
            thickness: 0.09,
            length: 0.2,
        },
    ]
}

/// Position along a brow (0 inner, 1 outer) of a head-local point.
fn brow_t(q: Vec3) -> f32 {
    (q.x.abs() - 0.13) / 0.52
}

fn brow_centre(spec: &EyebrowSpec, t: f32) -> f32 {
    let s = if t <= spec.peak {
        t / spec.peak.max(1e-3)
    } else {
        (1.0 - t) / (1.0 - spec.peak).max(1e-3)
    };
    let arch = spec.arch * libm::sinf(std::f32::consts::FRAC_PI_2 * s.clamp(0.0, 1.0));
    -0.285 + arch - 0.02 * t
}

fn in_brow(spec: &EyebrowSpec, q: Vec3) -> bool {
    let t = brow_t(q);
    if !(0.0..=1.0).contains(&t) || q.z < 0.5 {
        return false;
    }
    let half = 0.5 * spec.thickness * (1.0 - 0.55 * t);
    (q.y - brow_centre(spec, t)).abs() <= half
}

#[allow(clippy::too_many_arguments)]
fn generate_facial(
    head: &Head,
    id: String,
    name: &str,
    kind: StyleKind,
    tags: Vec<String>,
    region: &dyn Fn(Vec3) -> bool,
    spacing: f32,
    width: f32,
    plan_at: &dyn Fn(Vec3, &VariationParams) -> StrandPlan,
    seed: u64,
    curliness_levels: u8,
    variations: std::ops::Range<usize>,
) -> Result<Style> {
    let frame = head.frame();
    let roots = head.sample_surface(
        |q, n, _| region(q) && n.dot(frame.to_world(q) - frame.center) > -0.2,
        spacing,
        seed ^ 0xFACE,
    );
    if roots.is_empty() {
        return Err(CoreError::Head(format!(
            "style {id}: its region holds no surface on this head"
        )));
    }
    let mut rng = SplitMix64::new(seed);
    let clearance = 0.008 * frame.radius;
    let strips: Vec<StripInfo> = roots
        .iter()
        .map(|s| StripInfo {
            root: s.position + s.normal * clearance,
            root_normal: s.normal,
            layer: Layer::Outer,
            style: StripStyle {
                width_root: width,
                width_tip: width * 0.55,
                curvature: 0.15,
            },
            curl_phase: rng.range(0.0, std::f32::consts::TAU),
            clearance,
        })
        .collect();
    let mut models = Vec::with_capacity(variations.len());
    for j in variations {
        let mut params = VariationParams::for_variation(j, seed);
        // Facial hair varies less in direction than scalp hair.
        params.sweep *= 0.4;
        let mut model = Vec::with_capacity(roots.len());
        for (i, root) in roots.iter().enumerate() {
            let mut plan = plan_at(frame.to_local(root.position), &params);
            plan.clearance_root = clearance;
            let path = grow_strand(head, root, &plan);
            let mut axis = finish_axis(head, &path, clearance)?;
            axis[0] = strips[i].root;
            model.push(axis);
        }
        models.push(model);
    }
    Ok(Style {
        id,
        name: name.to_string(),
        kind,
        tags,
        source: "generated".to_string(),
        strips,
        models,
        clusters: Vec::new(),
        curliness_levels,
    })
}

/// Generates one beard or mustache style;
/// `variations` are the model indices: `0..FACIAL_MODELS` for the database's style (see
/// [`super::scalp::generate_variations`]).
pub fn generate_beard(
    head: &Head,
    spec: &BeardSpec,
    seed: u64,
    variations: std::ops::Range<usize>,
) -> Result<Style> {
    let r = head.frame().radius;
    let length = spec.length * r;
    let plan_at = |q: Vec3, p: &VariationParams| {
        let mustache = in_mustache(q);
        let flow = if mustache {
            Vec3::new(if q.x >= 0.0 { 0.9 } else { -0.9 }, -1.0, 0.15)
        } else {
            Vec3::new(q.x * 0.2, -1.0, 0.3)
        };
        StrandPlan {
            length: length * p.length_scale,
            flow: Vec3::new(
                libm::cosf(p.sweep) * flow.x + libm::sinf(p.sweep) * flow.z,
                flow.y,
                -libm::sinf(p.sweep) * flow.x + libm::cosf(p.sweep) * flow.z,
            ),
            gravity: 0.8 * p.gravity,
            clearance_root: 0.0,
            volume: (0.012 + 0.03 * spec.length) * r * p.volume,
            lift: p.lift * 0.5,
            turn: 0.35,
            stand: false,
            gather: None,
            avoid_face: false,
        }
    };
    generate_facial(
        head,
        format!("beard-{}", spec.id),
        spec.name,
        StyleKind::Beard,
        vec!["beard".into(), spec.id.into()],
        &spec.region,
        spec.spacing * r,
        spec.spacing * r * 1.7,
        &plan_at,
        seed,
        3,
        variations,
    )
}

/// Generates one eyebrow style;
/// `variations` are the model indices: `0..FACIAL_MODELS` for the database's style (see
/// [`super::scalp::generate_variations`]).
pub fn generate_eyebrow(
    head: &Head,
    spec: &EyebrowSpec,
    seed: u64,
    variations: std::ops::Range<usize>,
) -> Result<Style> {
    let r = head.frame().radius;
    let spec_copy = *spec;
    let region = move |q: Vec3| in_brow(&spec_copy, q);
    let plan_at = move |q: Vec3, p: &VariationParams| {
        let t = brow_t(q).clamp(0.0, 1.0);
        let side = if q.x >= 0.0 { 1.0 } else { -1.0 };
        // Inner hairs point up, the rest run outwards and a little down at the tail.
        let up = (1.0 - t / 0.25).clamp(0.0, 1.0);
        let flow = Vec3::new(side * (1.0 - 0.7 * up), 0.25 + 0.9 * up - 0.35 * t, 0.0);
        StrandPlan {
            length: spec_copy.length * r * p.length_scale * (1.0 - 0.3 * t),
            flow,
            gravity: 0.05 * p.gravity,
            clearance_root: 0.0,
            volume: 0.004 * r * p.volume,
            lift: p.lift * 0.2,
            turn: 0.5,
            stand: false,
            gather: None,
            avoid_face: false,
        }
    };
    generate_facial(
        head,
        format!("eyebrow-{}", spec.id),
        spec.name,
        StyleKind::Eyebrow,
        vec!["eyebrow".into(), spec.id.into()],
        &region,
        0.03 * r,
        0.05 * r,
        &plan_at,
        seed,
        1,
        variations,
    )
}
