//! Procedural scalp hairstyles: a fixed catalogue spanning length, parting and structure, each grown
//! as a base model and ten blendshape variations over one set of roots (outer and inner layer).

use super::grow::{Gather, StrandPlan, Tail, grow_strand, smoothstep};
use super::{Curl, Layer, StripInfo, Style, StyleKind};
use crate::error::{CoreError, Result};
use crate::head::{Head, SurfacePoint};
use crate::rng::SplitMix64;
use crate::strip::{Axis, StripStyle, resample_axis};
use glam::Vec3;

/// Length class of a scalp style.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LengthClass {
    /// Above the ears.
    Short,
    /// Chin to shoulder.
    Medium,
    /// Past the shoulders.
    Long,
}

/// Where the hair parts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Parting {
    /// On the character's left (+x).
    Left,
    /// On the character's right (−x).
    Right,
    /// In the middle.
    Middle,
    /// No parting: hair falls from the crown.
    None,
}

/// The structure of a scalp style.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Structure {
    /// Hair simply follows its parting and falls.
    Plain,
    /// A fringe over the forehead.
    Bangs,
    /// Combed back from the forehead.
    SweptBack,
    /// Short strips standing off the head.
    Spiky,
    /// A standing crest over the middle, short sides.
    Mohawk,
    /// Voluminous tight curls standing off the head.
    Afro,
    /// Loose curls that fall.
    Curls,
    /// Gathered at the back and hanging (high or low tie).
    Ponytail {
        /// Tied high on the back of the head.
        high: bool,
    },
    /// Gathered over one ear.
    SidePonytail,
    /// Gathered and coiled on the back of the head.
    Bun,
    /// Gathered at the nape and plaited.
    Braid,
    /// Two ties, one each side.
    Pigtails,
}

/// One catalogue entry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScalpSpec {
    /// Style id suffix.
    pub id: &'static str,
    /// Display name.
    pub name: &'static str,
    /// Length class.
    pub length: LengthClass,
    /// Parting.
    pub parting: Parting,
    /// Structure.
    pub structure: Structure,
}

const fn spec(
    id: &'static str,
    name: &'static str,
    length: LengthClass,
    parting: Parting,
    structure: Structure,
) -> ScalpSpec {
    ScalpSpec {
        id,
        name,
        length,
        parting,
        structure,
    }
}

/// The scalp catalogue, in database order.
pub fn specs() -> Vec<ScalpSpec> {
    use LengthClass::*;
    use Parting as P;
    use Structure as S;
    vec![
        spec(
            "short-none",
            "Short, natural fall",
            Short,
            P::None,
            S::Plain,
        ),
        spec("short-left", "Short, left part", Short, P::Left, S::Plain),
        spec(
            "short-right",
            "Short, right part",
            Short,
            P::Right,
            S::Plain,
        ),
        spec(
            "short-middle",
            "Short, middle part",
            Short,
            P::Middle,
            S::Plain,
        ),
        spec("short-bangs", "Short with fringe", Short, P::None, S::Bangs),
        spec(
            "short-swept-back",
            "Short, swept back",
            Short,
            P::None,
            S::SweptBack,
        ),
        spec("short-spiky", "Short spikes", Short, P::None, S::Spiky),
        spec("short-mohawk", "Mohawk", Short, P::None, S::Mohawk),
        spec("short-afro", "Short afro", Short, P::None, S::Afro),
        spec(
            "medium-none",
            "Medium, natural fall",
            Medium,
            P::None,
            S::Plain,
        ),
        spec(
            "medium-left",
            "Medium, left part",
            Medium,
            P::Left,
            S::Plain,
        ),
        spec(
            "medium-right",
            "Medium, right part",
            Medium,
            P::Right,
            S::Plain,
        ),
        spec(
            "medium-middle",
            "Medium bob, middle part",
            Medium,
            P::Middle,
            S::Plain,
        ),
        spec(
            "medium-bangs",
            "Medium bob with fringe",
            Medium,
            P::None,
            S::Bangs,
        ),
        spec(
            "medium-swept-back",
            "Medium, swept back",
            Medium,
            P::None,
            S::SweptBack,
        ),
        spec("medium-curls", "Medium curls", Medium, P::Middle, S::Curls),
        spec("medium-afro", "Big afro", Medium, P::None, S::Afro),
        spec(
            "medium-ponytail",
            "Medium ponytail",
            Medium,
            P::None,
            S::Ponytail { high: false },
        ),
        spec("medium-bun", "Low bun", Medium, P::Middle, S::Bun),
        spec("long-none", "Long, natural fall", Long, P::None, S::Plain),
        spec("long-left", "Long, left part", Long, P::Left, S::Plain),
        spec("long-right", "Long, right part", Long, P::Right, S::Plain),
        spec(
            "long-middle",
            "Long, middle part",
            Long,
            P::Middle,
            S::Plain,
        ),
        spec("long-bangs", "Long with fringe", Long, P::None, S::Bangs),
        spec(
            "long-swept-back",
            "Long, swept back",
            Long,
            P::None,
            S::SweptBack,
        ),
        spec("long-curls", "Long curls", Long, P::Left, S::Curls),
        spec(
            "long-ponytail-high",
            "High ponytail",
            Long,
            P::None,
            S::Ponytail { high: true },
        ),
        spec(
            "long-ponytail-low",
            "Low ponytail",
            Long,
            P::Middle,
            S::Ponytail { high: false },
        ),
        spec(
            "long-side-ponytail",
            "Side ponytail",
            Long,
            P::Right,
            S::SidePonytail,
        ),
        spec("long-bun", "High bun", Long, P::None, S::Bun),
        spec("long-braid", "Single braid", Long, P::Middle, S::Braid),
        spec("long-pigtails", "Pigtails", Long, P::Middle, S::Pigtails),
        spec(
            "long-bangs-ponytail",
            "Ponytail with fringe",
            Long,
            P::None,
            S::Ponytail { high: true },
        ),
        spec(
            "long-left-braid",
            "Braid, left part",
            Long,
            P::Left,
            S::Braid,
        ),
    ]
}

/// Global parameters of one blendshape variation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VariationParams {
    /// Multiplies every strip's length.
    pub length_scale: f32,
    /// Multiplies the volume (clearance growth).
    pub volume: f32,
    /// Rotation of the flow about the vertical axis, radians.
    pub sweep: f32,
    /// Multiplies gravity.
    pub gravity: f32,
    /// Outward lift of the tips.
    pub lift: f32,
    /// Moves the tie of gathered styles, in head-local units.
    pub tie_shift: Vec3,
}

impl VariationParams {
    /// The base model's parameters.
    pub const BASE: VariationParams = VariationParams {
        length_scale: 1.0,
        volume: 1.0,
        sweep: 0.0,
        gravity: 1.0,
        lift: 0.0,
        tie_shift: Vec3::ZERO,
    };

    /// Deterministic parameters of variation `j` (`j = 0` is the base).
    pub fn for_variation(j: usize, seed: u64) -> Self {
        if j == 0 {
            return Self::BASE;
        }
        let mut rng = SplitMix64::new(seed).fork(j as u64);
        // Alternate longer/shorter and fuller/flatter so that the set spans both sides of the base.
        let sign = if j.is_multiple_of(2) { 1.0 } else { -1.0 };
        Self {
            length_scale: 1.0 + sign * rng.range(0.12, 0.3),
            volume: if j % 4 < 2 {
                rng.range(1.2, 1.9)
            } else {
                rng.range(0.45, 0.85)
            },
            sweep: rng.range(-0.45, 0.45),
            gravity: rng.range(0.7, 1.35),
            lift: rng.range(-0.15, 0.45),
            tie_shift: Vec3::new(rng.range(-0.08, 0.08), rng.range(-0.12, 0.12), 0.0),
        }
    }
}

/// Base lengths of the classes, relative to the cranium radius.
fn base_length(class: LengthClass) -> f32 {
    match class {
        LengthClass::Short => 0.85,
        LengthClass::Medium => 2.3,
        LengthClass::Long => 4.2,
    }
}

fn root_spacing(class: LengthClass) -> f32 {
    match class {
        LengthClass::Short => 0.105,
        LengthClass::Medium => 0.115,
        LengthClass::Long => 0.12,
    }
}

/// Where a gathered style is tied, for strands on the +x side (`side` > 0) and the −x side:
/// a head-local direction and how far off the surface.
fn tie_direction(spec: &ScalpSpec, side: f32) -> (Vec3, f32) {
    match spec.structure {
        Structure::Ponytail { high: true } => (Vec3::new(0.0, 0.35, -1.0), 0.1),
        Structure::Ponytail { high: false } => (Vec3::new(0.0, -0.45, -1.0), 0.08),
        Structure::SidePonytail => (Vec3::new(-0.8, -0.55, -0.45), 0.08),
        Structure::Pigtails => (Vec3::new(0.75 * side, -0.35, -0.6), 0.08),
        Structure::Bun => (
            Vec3::new(
                0.0,
                if spec.length == LengthClass::Long {
                    0.6
                } else {
                    -0.2
                },
                -1.0,
            ),
            0.05,
        ),
        _ => (Vec3::new(0.0, -0.6, -1.0), 0.06),
    }
}

/// A tie on the head: a surface point in a head-local direction, lifted off the surface.
fn tie(head: &Head, local_dir: Vec3, lift: f32) -> SurfacePoint {
    let frame = head.frame();
    let probe = frame.to_world(local_dir.normalize_or_zero() * 2.5);
    let mut s = head.project_to_surface(probe).unwrap_or(SurfacePoint {
        position: frame.to_world(local_dir),
        normal: local_dir,
        triangle: 0,
    });
    s.position += s.normal * (lift * frame.radius);
    s
}

fn rotate_y(v: Vec3, angle: f32) -> Vec3 {
    let (s, c) = (libm::sinf(angle), libm::cosf(angle));
    Vec3::new(c * v.x + s * v.z, v.y, -s * v.x + c * v.z)
}

/// Per-strip randomness, drawn once per strip and shared by every variation.
#[derive(Debug, Clone, Copy)]
struct StrandJitter {
    length: f32,
    angle: f32,
    bundle: Vec3,
    phase: f32,
    elevation: f32,
}

fn plan_for(
    head: &Head,
    spec: &ScalpSpec,
    root: &SurfacePoint,
    layer: Layer,
    params: &VariationParams,
    jitter: &StrandJitter,
    ties: &[SurfacePoint; 2],
) -> StrandPlan {
    let frame = head.frame();
    let r = frame.radius;
    let local = frame.to_local(root.position);
    let mut length = base_length(spec.length) * r * params.length_scale * jitter.length;
    let gravity_class = match spec.length {
        LengthClass::Short => 0.45,
        LengthClass::Medium => 1.0,
        LengthClass::Long => 1.25,
    };
    let volume_class = match spec.length {
        LengthClass::Short => 0.025,
        LengthClass::Medium => 0.05,
        LengthClass::Long => 0.07,
    } * r;
    let mut flow = match spec.parting {
        Parting::None => {
            let whorl = Vec3::new(0.0, 1.0, -0.15);
            (local - whorl).normalize_or_zero() + Vec3::new(0.0, -0.4, 0.0)
        }
        p => {
            let x_part = match p {
                Parting::Left => 0.3,
                Parting::Right => -0.3,
                _ => 0.0,
            };
            let side = if local.x >= x_part { 1.0 } else { -1.0 };
            let top = smoothstep(0.1, 0.8, local.y);
            // Right at the part hair lies back more than sideways, so the part stays a thin line.
            let near_part = smoothstep(0.02, 0.3, (local.x - x_part).abs());
            Vec3::new(
                side * (0.4 + 0.9 * top) * (0.1 + 0.9 * near_part),
                -1.0,
                -0.2 - 0.8 * (1.0 - near_part),
            )
        }
    };
    let mut plan = StrandPlan {
        length,
        flow,
        gravity: gravity_class * params.gravity,
        clearance_root: if layer == Layer::Outer {
            0.014 * r
        } else {
            0.007 * r
        },
        volume: volume_class * params.volume * if layer == Layer::Outer { 1.0 } else { 0.35 },
        lift: params.lift,
        turn: 0.35,
        stand: false,
        gather: None,
        avoid_face: spec.length != LengthClass::Short,
    };
    let front = local.z > 0.25 && local.y > 0.2;
    match spec.structure {
        Structure::Plain | Structure::Curls => {}
        Structure::Bangs => {
            if front {
                flow = Vec3::new(local.x * 0.6, -0.3, 1.0);
                length = length.min(0.8 * r * params.length_scale * jitter.length);
                plan.avoid_face = false;
            }
        }
        Structure::SweptBack => {
            flow = Vec3::new(local.x * 0.5, 0.25, -1.0);
        }
        Structure::Spiky => {
            plan.stand = true;
            plan.gravity = 0.15 * params.gravity;
            flow = Vec3::new(local.x * 0.3, 0.6, -0.6);
            length *= 0.5;
        }
        Structure::Mohawk => {
            if local.x.abs() < 0.3 {
                plan.stand = true;
                plan.gravity = 0.05;
                flow = Vec3::new(0.0, 0.4, -1.0);
                length *= 0.75;
            } else {
                length *= 0.25;
                plan.volume *= 0.3;
            }
        }
        Structure::Afro => {
            plan.stand = true;
            plan.gravity = 0.35 * params.gravity;
            plan.volume *= 2.0;
            length *= if spec.length == LengthClass::Short {
                0.7
            } else {
                0.42
            };
        }
        Structure::Ponytail { .. }
        | Structure::Bun
        | Structure::Braid
        | Structure::Pigtails
        | Structure::SidePonytail => {
            let bangs_front = matches!(spec.id, "long-bangs-ponytail") && front;
            if bangs_front {
                flow = Vec3::new(local.x * 0.6, -0.3, 1.0);
                length = 0.8 * r * params.length_scale * jitter.length;
                plan.avoid_face = false;
            } else {
                let t = ties[if local.x >= 0.0 { 0 } else { 1 }];
                let tail = match spec.structure {
                    Structure::Bun => Tail::Bun {
                        axis: t.normal,
                        radius: 0.2 * r,
                        phase: jitter.phase,
                        elevation: jitter.elevation,
                    },
                    Structure::Braid => {
                        let strand = ((jitter.phase / std::f32::consts::TAU * 3.0).floor() as i32)
                            .rem_euclid(3) as u8;
                        Tail::Braid {
                            strand,
                            amplitude: 0.11 * r,
                            periods: 4.0,
                        }
                    }
                    _ => Tail::Hang {
                        out: (t.normal + Vec3::new(0.0, 0.2, 0.0)).normalize_or_zero(),
                        spread: 0.12,
                    },
                };
                let bundle = jitter.bundle * (0.07 * r);
                let bundle = bundle - t.normal * bundle.dot(t.normal);
                plan.gather = Some(Gather {
                    point: t.position + bundle,
                    tail,
                    bundle_offset: bundle,
                });
                // Gathered hair is combed towards its tie from the root on, still parted as the
                // style parts it.
                flow = (t.position - root.position).normalize_or_zero()
                    + flow.normalize_or_zero() * 0.6;
            }
        }
    }
    flow = rotate_y(flow, params.sweep + jitter.angle);
    plan.flow = flow;
    plan.length = length * if layer == Layer::Outer { 1.0 } else { 0.9 };
    plan
}

/// Grows one strip of one model: polyline, resampled, every sample outside the head.
pub(crate) fn finish_axis(head: &Head, path: &[Vec3], clearance: f32) -> Result<Axis> {
    let mut axis = resample_axis(path)?;
    for p in axis.iter_mut().skip(1) {
        *p = head.resolve_collision(*p, clearance).0;
    }
    if axis.iter().any(|p| !p.is_finite()) {
        return Err(CoreError::Head(
            "growth produced a non-finite sample".into(),
        ));
    }
    Ok(axis)
}

/// Generates one scalp style.
pub fn generate(head: &Head, spec: &ScalpSpec, seed: u64) -> Result<Style> {
    generate_sized(head, spec, seed, None)
}

/// Blue-noise roots of at least `count` points, as evenly spread as the count allows.
fn roots_at_least(head: &Head, count: usize, seed: u64) -> Vec<SurfacePoint> {
    let mut spacing = (0.6 * head.scalp_area() / count.max(1) as f32).sqrt();
    for _ in 0..12 {
        let roots = head.sample_scalp(spacing, seed);
        if roots.len() >= count {
            return roots.into_iter().take(count).collect();
        }
        spacing *= 0.85;
    }
    head.sample_scalp(spacing, seed)
}

/// Generates one scalp style; with `n_strips`, with exactly that many strips (three quarters outer),
/// for benchmarks that scale the work.
pub fn generate_sized(
    head: &Head,
    spec: &ScalpSpec,
    seed: u64,
    n_strips: Option<usize>,
) -> Result<Style> {
    generate_variations(head, spec, seed, n_strips, 0..SCALP_MODELS)
}

/// Models per scalp style in the database: the base and ten variations.
pub const SCALP_MODELS: usize = 11;

/// [`generate_sized`] with the models of `variations` (0 is the base; 1–10 those of the
/// database; every index beyond is a further variation drawn the same way, which training may use
/// to see more of a style's shapes than the database holds). Roots and strips do not depend on it.
pub fn generate_variations(
    head: &Head,
    spec: &ScalpSpec,
    seed: u64,
    n_strips: Option<usize>,
    variations: std::ops::Range<usize>,
) -> Result<Style> {
    let r = head.frame().radius;
    let mut spacing = root_spacing(spec.length) * r;
    let mut inner_spacing = 0.17 * r;
    let (outer_roots, inner_roots) = match n_strips {
        None => (
            head.sample_scalp(spacing, seed ^ 0x5EED_0001),
            head.sample_scalp(inner_spacing, seed ^ 0x5EED_0002),
        ),
        Some(n) => {
            let n_outer = (n * 3).div_ceil(4);
            let outer = roots_at_least(head, n_outer, seed ^ 0x5EED_0001);
            let inner = roots_at_least(head, n - n_outer, seed ^ 0x5EED_0002);
            spacing = (0.6 * head.scalp_area() / n_outer.max(1) as f32).sqrt();
            inner_spacing = (0.6 * head.scalp_area() / (n - n_outer).max(1) as f32).sqrt();
            (outer, inner)
        }
    };
    let mut rng = SplitMix64::new(seed);
    let mut roots: Vec<(SurfacePoint, Layer)> =
        outer_roots.into_iter().map(|s| (s, Layer::Outer)).collect();
    roots.extend(inner_roots.into_iter().map(|s| (s, Layer::Inner)));
    let frame = head.frame();
    let mut strips = Vec::with_capacity(roots.len());
    let mut jitters = Vec::with_capacity(roots.len());
    for (root, layer) in &roots {
        let local = frame.to_local(root.position);
        let j = StrandJitter {
            length: rng.range(0.88, 1.12),
            angle: rng.range(-0.12, 0.12),
            bundle: {
                let v = Vec3::new(
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                );
                v.clamp_length_max(1.0)
            },
            phase: {
                let az = libm::atan2f(local.x, -local.z);
                az + std::f32::consts::PI
            },
            elevation: rng.range(-0.3, 0.7),
        };
        jitters.push(j);
        let (w, c) = match layer {
            Layer::Outer => (spacing * 1.9, 0.3),
            Layer::Inner => (inner_spacing * 1.6, 0.2),
        };
        let clearance = if *layer == Layer::Outer {
            0.014 * r
        } else {
            0.007 * r
        };
        strips.push(StripInfo {
            root: root.position + root.normal * clearance,
            root_normal: root.normal,
            layer: *layer,
            style: StripStyle {
                width_root: w,
                width_tip: w * 0.7,
                curvature: c,
            },
            curl_phase: rng.range(0.0, std::f32::consts::TAU),
            clearance,
        });
    }
    let mut models = Vec::with_capacity(variations.len());
    for j in variations {
        let params = VariationParams::for_variation(j, seed);
        let ties = [1.0f32, -1.0].map(|side| {
            let (dir, lift) = tie_direction(spec, side);
            tie(head, dir + params.tie_shift, lift)
        });
        let mut model = Vec::with_capacity(roots.len());
        for (i, (root, layer)) in roots.iter().enumerate() {
            let plan = plan_for(head, spec, root, *layer, &params, &jitters[i], &ties);
            let path = grow_strand(head, root, &plan);
            let mut axis = finish_axis(head, &path, strips[i].clearance)?;
            if matches!(spec.structure, Structure::Afro) {
                axis = super::curl::apply_curl(
                    head,
                    &axis,
                    root.normal,
                    Curl::SpinCurl,
                    strips[i].curl_phase,
                    strips[i].clearance,
                );
            } else if matches!(spec.structure, Structure::Curls) {
                axis = super::curl::apply_curl(
                    head,
                    &axis,
                    root.normal,
                    Curl::Curly,
                    strips[i].curl_phase,
                    strips[i].clearance,
                );
            }
            axis[0] = strips[i].root;
            model.push(axis);
        }
        models.push(model);
    }
    let mut tags = vec![
        format!("{:?}", spec.length).to_lowercase(),
        format!("part-{:?}", spec.parting).to_lowercase(),
    ];
    tags.push(match spec.structure {
        Structure::Ponytail { high: true } => "ponytail-high".to_string(),
        Structure::Ponytail { high: false } => "ponytail-low".to_string(),
        s => format!("{s:?}").to_lowercase(),
    });
    Ok(Style {
        id: format!("scalp-{}", spec.id),
        name: spec.name.to_string(),
        kind: StyleKind::Scalp,
        tags,
        source: "generated".to_string(),
        strips,
        models,
        clusters: Vec::new(),
        curliness_levels: 5,
    })
}
