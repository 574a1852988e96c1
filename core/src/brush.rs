//! Brushes and manual tools: turning a drawn stroke into guide or manual strips (free, attach, spin,
//! braid; mirror; automatic root anchoring; collision avoidance), and the manual deformation of strips
//! with optional propagation to the others.

use crate::error::{CoreError, Result};
use crate::head::Head;
use crate::strip::{
    Axis, N_SAMPLES, Strip, StripStyle, bishop_frames, resample_axis, resample_polyline,
    validate_polyline,
};
use glam::Vec3;
use std::f32::consts::TAU;

/// The brush a stroke was drawn with.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum BrushKind {
    /// The stroke as drawn.
    Free,
    /// The whole stroke projected onto the scalp.
    Attach,
    /// A helix around the stroke.
    Spin,
    /// A three-strand braid along the stroke.
    Braid,
}

/// Brush parameters, relative to the cranium radius where they are lengths.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct BrushParams {
    /// Helix radius of the spin brush.
    pub spin_radius: f32,
    /// Turns of the spin brush per cranium radius of stroke length (curliness).
    pub spin_turns: f32,
    /// Half width of the braid.
    pub braid_width: f32,
    /// Crossings of the braid per cranium radius of stroke length.
    pub braid_periods: f32,
    /// Snap the root onto the scalp when it is near it.
    pub anchor: bool,
    /// Push samples out of the head.
    pub avoid_collision: bool,
    /// Strip width, relative to the cranium radius.
    pub width: f32,
}

impl Default for BrushParams {
    fn default() -> Self {
        Self {
            spin_radius: 0.06,
            spin_turns: 1.2,
            braid_width: 0.1,
            braid_periods: 1.0,
            anchor: true,
            avoid_collision: true,
            width: 0.2,
        }
    }
}

/// A stroke as the user drew it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Stroke {
    /// Brush kind.
    pub brush: BrushKind,
    /// Also produce the mirror image across the head's sagittal plane.
    #[serde(default)]
    pub mirror: bool,
    /// The raw polyline.
    pub points: Vec<Vec3>,
    /// Brush parameters.
    #[serde(default)]
    pub params: BrushParams,
}

/// A guides file: `{"strokes": [{"brush": "free"|"attach"|"spin"|"braid", "mirror": bool,
/// "points": [[x, y, z], ...], "params": {...}}]}` in the head's coordinates.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GuidesFile {
    /// Strokes in drawing order.
    pub strokes: Vec<Stroke>,
}

/// Most strokes accepted in one guides file.
pub const MAX_STROKES: usize = 10_000;

impl GuidesFile {
    /// Parses and validates a guides file: every stroke must be a usable polyline.
    pub fn from_json(bytes: &[u8]) -> Result<Self> {
        let file: GuidesFile = serde_json::from_slice(bytes).map_err(|e| CoreError::InvalidParameter {
            name: "guides",
            value: format!("line {} column {}", e.line(), e.column()),
            reason: "not a guides file: expected {\"strokes\": [{\"brush\", \"mirror\", \"points\"}]}",
        })?;
        if file.strokes.is_empty() || file.strokes.len() > MAX_STROKES {
            return Err(CoreError::InvalidParameter {
                name: "strokes",
                value: file.strokes.len().to_string(),
                reason: "a guides file needs 1 to 10,000 strokes",
            });
        }
        for stroke in &file.strokes {
            validate_polyline(&stroke.points)?;
        }
        Ok(file)
    }

    /// The guide strips of every stroke, in order.
    pub fn strips(&self, head: &Head) -> Result<Vec<Strip>> {
        let mut out = Vec::new();
        for stroke in &self.strokes {
            out.extend(stroke_strips(head, stroke)?);
        }
        Ok(out)
    }
}

/// Mirrors a point across the head's sagittal plane (x = centre x).
pub fn mirror_point(head: &Head, p: Vec3) -> Vec3 {
    let cx = head.frame().center.x;
    Vec3::new(2.0 * cx - p.x, p.y, p.z)
}

/// Checks brush parameters: finite and within 0..=20.
pub fn validate_params(p: &BrushParams) -> Result<()> {
    for (name, v) in [
        ("spin_radius", p.spin_radius),
        ("spin_turns", p.spin_turns),
        ("braid_width", p.braid_width),
        ("braid_periods", p.braid_periods),
        ("width", p.width),
    ] {
        if !v.is_finite() || !(0.0..=20.0).contains(&v) {
            return Err(CoreError::InvalidParameter {
                name,
                value: v.to_string(),
                reason: "brush parameters must be finite and within 0..=20",
            });
        }
    }
    Ok(())
}

/// Checks a deformation offset: finite and within 100 head radii.
pub fn check_offset(head: &Head, offset: Vec3) -> Result<()> {
    if !offset.is_finite() || offset.length() > 100.0 * head.frame().radius {
        return Err(CoreError::InvalidParameter {
            name: "offset",
            value: format!("{offset:?}"),
            reason: "a deformation offset must be finite and within 100 head radii",
        });
    }
    Ok(())
}

/// The strips a stroke makes: one (three for a braid), twice that with mirror.
pub fn stroke_strips(head: &Head, stroke: &Stroke) -> Result<Vec<Strip>> {
    validate_polyline(&stroke.points)?;
    validate_params(&stroke.params)?;
    let mut out = stroke_strips_one(head, stroke, &stroke.points)?;
    if stroke.mirror {
        let mirrored: Vec<Vec3> = stroke
            .points
            .iter()
            .map(|q| mirror_point(head, *q))
            .collect();
        out.extend(stroke_strips_one(head, stroke, &mirrored)?);
    }
    Ok(out)
}

fn stroke_strips_one(head: &Head, stroke: &Stroke, points: &[Vec3]) -> Result<Vec<Strip>> {
    let r = head.frame().radius;
    let params = &stroke.params;
    let clearance = 0.014 * r;
    // Resample first: huge strokes become a fixed, fine polyline; everything below is O(1) in them.
    let fine = resample_polyline(points, 8 * N_SAMPLES)?;
    let mut fine = match stroke.brush {
        BrushKind::Attach => fine
            .iter()
            .map(|q| {
                head.project_to_scalp(*q)
                    .map(|s| s.position + s.normal * clearance)
                    .unwrap_or(*q)
            })
            .collect(),
        _ => fine,
    };
    if params.anchor {
        anchor_root(head, &mut fine);
    }
    let root_normal = head
        .project_to_surface(fine[0])
        .map(|s| s.normal)
        .unwrap_or(Vec3::Y);
    let style = StripStyle {
        width_root: params.width * r,
        width_tip: params.width * r * 0.7,
        curvature: 0.3,
    };
    let length = crate::strip::polyline_length(&fine);
    let polylines: Vec<Vec<Vec3>> = match stroke.brush {
        BrushKind::Free | BrushKind::Attach => vec![fine],
        BrushKind::Spin => {
            let turns = params.spin_turns * length / r;
            vec![around_axis(&fine, root_normal, |s| {
                let a = TAU * turns * s;
                (
                    libm::cosf(a) - 1.0,
                    libm::sinf(a),
                    params.spin_radius * r * ramp(s),
                )
            })]
        }
        BrushKind::Braid => (0..3)
            .map(|strand| {
                let phase = strand as f32 * TAU / 3.0;
                let periods = params.braid_periods * length / r;
                around_axis(&fine, root_normal, |s| {
                    let a = TAU * periods * s + phase;
                    (
                        libm::sinf(a),
                        0.5 * libm::sinf(2.0 * a),
                        params.braid_width * r * (1.0 - 0.4 * s) * ramp(s),
                    )
                })
            })
            .collect(),
    };
    polylines
        .into_iter()
        .map(|poly| {
            let mut axis = resample_axis(&poly)?;
            if params.avoid_collision {
                for q in axis.iter_mut() {
                    *q = head.push_out_fast(*q, clearance);
                }
            }
            Ok(Strip::from_axis(axis, style, root_normal))
        })
        .collect()
}

/// Amplitude ramp from the root: patterns grow in over the first 10 % of the stroke.
fn ramp(s: f32) -> f32 {
    crate::db::grow::smoothstep(0.0, 0.1, s)
}

/// Offsets a fine polyline in its own Bishop frames: `pattern(s) = (along r, along n, amplitude)`.
fn around_axis(
    points: &[Vec3],
    normal: Vec3,
    pattern: impl Fn(f32) -> (f32, f32, f32),
) -> Vec<Vec3> {
    let frames = bishop_frames(points, normal);
    let n = points.len();
    (0..n)
        .map(|i| {
            let s = i as f32 / (n - 1) as f32;
            let (a, b, amp) = pattern(s);
            points[i] + (frames[i].r * a + frames[i].n * b) * amp
        })
        .collect()
}

/// Automatic root anchoring: when the stroke starts within one cranium radius of the scalp, the stroke
/// is bent so that its root lands on the scalp, the correction fading out along the first half.
pub fn anchor_root(head: &Head, points: &mut [Vec3]) {
    let Some(first) = points.first().copied() else {
        return;
    };
    let Some(scalp) = head.project_to_surface(first) else {
        return;
    };
    let clearance = 0.014 * head.frame().radius;
    let target = scalp.position + scalp.normal * clearance;
    let shift = target - first;
    if shift.length() > head.frame().radius {
        return;
    }
    let n = points.len();
    for (i, p) in points.iter_mut().enumerate() {
        let s = i as f32 / (n.max(2) - 1) as f32;
        let w = 1.0 - crate::db::grow::smoothstep(0.0, 0.5, s);
        *p += shift * w;
    }
}

/// Weight of a propagated manual deformation on a strip whose root is at `root`: a Gaussian (σ =
/// `sigma`) of its distance to the nearest selected root; 0 when `sigma` is not positive.
pub fn propagation_weight(selected_roots: &[Vec3], root: Vec3, sigma: f32) -> f32 {
    if sigma <= 0.0 || selected_roots.is_empty() {
        return 0.0;
    }
    let d2 = selected_roots
        .iter()
        .map(|r| r.distance_squared(root))
        .fold(f32::INFINITY, f32::min);
    libm::expf(-d2 / (2.0 * sigma * sigma))
}

/// Moves one strip by `offset` at its tip, root fixed ([`root_fixed_weight`] along it), keeping its
/// samples out of the head and its widths and curvature; frames are rebuilt from the root normal.
/// Offsets under 1e-4 of the head radius leave the strip untouched.
pub fn deform_strip(head: &Head, strip: &mut Strip, offset: Vec3) {
    let radius = head.frame().radius;
    if offset.length() < 1e-4 * radius {
        return;
    }
    let clearance = 0.01 * radius;
    let mut axis: Axis = strip.points;
    for (k, p) in axis.iter_mut().enumerate().skip(1) {
        *p += offset * root_fixed_weight(k);
    }
    head.resolve_axis_collision(&mut axis, clearance);
    let normal = strip.frames[0].n;
    let widths = strip.widths;
    let curvature = strip.curvature;
    *strip = Strip::from_axis(axis, StripStyle::default(), normal);
    strip.widths = widths;
    strip.curvature = curvature;
}

/// Weight of a manual or propagated deformation at sample `k`: 0 at the root, 1 at the tip.
pub fn root_fixed_weight(k: usize) -> f32 {
    crate::db::grow::smoothstep(0.0, 1.0, k as f32 / (N_SAMPLES - 1) as f32)
}

/// Manual deformation: moves the selected strips by `offset` (root fixed, full at the tip); with
/// `propagate`, the other strips follow with a Gaussian falloff (σ = `sigma`) of their root's distance
/// to the nearest selected root. Frames are rebuilt; samples are kept out of the head.
pub fn deform_strips(
    head: &Head,
    strips: &mut [Strip],
    selected: &[usize],
    offset: Vec3,
    propagate: bool,
    sigma: f32,
) -> Result<()> {
    check_offset(head, offset)?;
    if let Some(bad) = selected.iter().find(|&&i| i >= strips.len()) {
        return Err(CoreError::Unknown {
            what: "strip",
            value: bad.to_string(),
        });
    }
    let roots: Vec<Vec3> = selected.iter().map(|&i| strips[i].points[0]).collect();
    for (i, strip) in strips.iter_mut().enumerate() {
        let weight = if selected.contains(&i) {
            1.0
        } else if propagate {
            propagation_weight(&roots, strip.points[0], sigma)
        } else {
            0.0
        };
        deform_strip(head, strip, offset * weight);
    }
    Ok(())
}
