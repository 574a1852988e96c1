//! Growing strands over the head: a strand starts at its root, follows a flow direction along the
//! scalp, drapes under gravity, keeps a clearance above the head through the level set, and may be
//! gathered to a point (ponytail, bun, braid, pigtails) where a parametric tail takes over.

use crate::head::{Head, SurfacePoint};
use glam::Vec3;

/// Growth steps for the part of a strand that lies along the head (then resampled to 30 samples).
pub const GROWTH_STEPS: usize = 40;

/// What happens after a strand reaches its gather point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Tail {
    /// Hangs from the tie under gravity, starting along `out` (a ponytail or pigtail).
    Hang {
        /// Direction the tail leaves the tie.
        out: Vec3,
        /// Fan-out of the tail per unit length.
        spread: f32,
    },
    /// Coils around a bun on the head.
    Bun {
        /// Outward axis of the bun.
        axis: Vec3,
        /// Bun radius.
        radius: f32,
        /// Starting angle of this strand around the axis.
        phase: f32,
        /// Starting elevation on the bun (radians).
        elevation: f32,
    },
    /// One of three plaited strands hanging down.
    Braid {
        /// Which of the three strands (0, 1, 2).
        strand: u8,
        /// Width of the plait.
        amplitude: f32,
        /// Number of crossings over the tail.
        periods: f32,
    },
}

/// The gather point of a gathered style and the tail beyond it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gather {
    /// Where this strand meets the tie (the tie centre plus the strand's offset in the bundle).
    pub point: Vec3,
    /// What the strand does past the tie.
    pub tail: Tail,
    /// The strand's own offset in the bundle, kept along the tail.
    pub bundle_offset: Vec3,
}

/// How one strand grows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StrandPlan {
    /// Total arc length.
    pub length: f32,
    /// Direction the strand starts along (projected onto the scalp's tangent plane).
    pub flow: Vec3,
    /// Pull towards −y, relative to the flow.
    pub gravity: f32,
    /// Clearance above the head at the root.
    pub clearance_root: f32,
    /// Extra clearance reached along the strand (volume).
    pub volume: f32,
    /// Outward lift: positive values make tips stand off the head.
    pub lift: f32,
    /// How quickly the direction may turn per step (0..1).
    pub turn: f32,
    /// Whether the strand ignores gravity and grows outwards (spikes, afro).
    pub stand: bool,
    /// Gathered styles.
    pub gather: Option<Gather>,
    /// Push away from the face (long hair in front of the ears).
    pub avoid_face: bool,
}

/// The direction of a gathered strand at head-local `local` on its way to its tie at `tie`, given
/// the straight direction `dir` to it. The straight way from the front of the head to a tie low at
/// the back or on the other side runs through the head, and the collision step then slides the
/// strand down along the surface, across the face. In front of the head below the top of the
/// forehead, then, the strand may not descend: it is combed level and back over the temple on its
/// own side, and descends only once past the face. Only high on the forehead, well above the brows,
/// may it cross to a tie on the other side (a side-swept front); lower down it goes round the back.
/// `None` outside that region.
pub fn face_detour(local: Vec3, tie: Vec3, dir: Vec3) -> Option<Vec3> {
    if local.z <= 0.2 || local.y >= 0.45 || local.x.abs() >= 0.95 {
        return None;
    }
    let own = if local.x >= 0.0 { 1.0 } else { -1.0 };
    let side = if tie.x.abs() > 0.2 && local.y > 0.3 {
        tie.x.signum()
    } else {
        own
    };
    let level = Vec3::new(dir.x, dir.y.max(0.0), dir.z);
    let detour = (level + Vec3::new(1.5 * side, 0.0, -0.8)).normalize_or_zero();
    Some(if detour == Vec3::ZERO { dir } else { detour })
}

/// Grows one strand as a polyline (root first); the caller resamples it.
pub fn grow_strand(head: &Head, root: &SurfacePoint, plan: &StrandPlan) -> Vec<Vec3> {
    let frame = head.frame();
    let level_set = head.level_set();
    let n = root.normal;
    let tangent_flow = {
        let t = plan.flow - n * plan.flow.dot(n);
        if t.length_squared() > 1e-8 {
            t.normalize()
        } else {
            crate::strip::any_perpendicular(n)
        }
    };
    let mut p = root.position + n * plan.clearance_root;
    let mut v = if plan.stand {
        (n * 1.0 + tangent_flow * 0.35).normalize()
    } else {
        (tangent_flow + n * (0.25 + plan.lift.max(0.0))).normalize()
    };
    let mut path = Vec::with_capacity(GROWTH_STEPS + 64);
    path.push(p);
    let step = plan.length / GROWTH_STEPS as f32;
    let mut travelled = 0.0f32;
    let mut gathered = false;
    let clearance = |t: f32| {
        let ramp = smoothstep(0.0, 0.35, t);
        plan.clearance_root + plan.volume * ramp
    };
    for k in 0..GROWTH_STEPS * 3 {
        if travelled >= plan.length - 1e-6 {
            break;
        }
        let t = travelled / plan.length;
        // Set where a gathered strand passes in front of the head (see `face_detour`).
        let mut level = false;
        let target = if let Some(g) = plan.gather {
            let to_g = g.point - p;
            if to_g.length() < step * 1.2 || k >= GROWTH_STEPS * 2 {
                travelled += to_g.length();
                p = g.point;
                path.push(p);
                gathered = true;
                break;
            }
            let dir = to_g.normalize();
            let detour = if plan.avoid_face {
                face_detour(frame.to_local(p), frame.to_local(g.point), dir)
            } else {
                None
            };
            level = detour.is_some();
            detour.unwrap_or(dir)
        } else if plan.stand {
            let out = level_set.sample(p).1.normalize_or_zero();
            (v * 2.0 + out + Vec3::NEG_Y * plan.gravity * t).normalize_or_zero()
        } else {
            let local = frame.to_local(p);
            let fade = (1.0 - t) * (1.0 - t);
            let mut dir =
                v * 1.2 + Vec3::NEG_Y * (plan.gravity * (0.4 + 2.5 * t)) + tangent_flow * fade;
            // Below the ears, hair hangs: damp the horizontal drift so that long hair falls onto the
            // shoulders and back instead of flaring out.
            if local.y < -0.1 {
                let damp = smoothstep(-0.1, -0.8, local.y);
                dir.x *= 1.0 - 0.6 * damp;
                dir.z *= 1.0 - 0.4 * damp;
            }
            let out = level_set.sample(p).1.normalize_or_zero();
            dir += out * plan.lift * t;
            if plan.avoid_face && local.z > 0.35 && local.y < 0.25 && local.x.abs() < 0.95 {
                dir += Vec3::new(if local.x >= 0.0 { 1.5 } else { -1.5 }, 0.0, -0.8);
            }
            dir.normalize_or_zero()
        };
        if target != Vec3::ZERO {
            v = v.lerp(target, plan.turn).normalize_or_zero();
            if level {
                // No descent at all in front of the face, not even what the turn carries over.
                v = Vec3::new(v.x, v.y.max(0.0), v.z).normalize_or_zero();
            }
            if v == Vec3::ZERO {
                v = target;
            }
        }
        let mut next = p + v * step;
        let c = clearance(t);
        let (d, g) = level_set.sample(next);
        if d < c {
            let gn = g.normalize_or_zero();
            next += gn * (c - d);
            // Slide along the head: the new direction is the corrected step.
            let moved = next - p;
            if moved.length_squared() > 1e-12 {
                v = moved.normalize();
            }
            next = p + v * step;
            next = level_set.push_out(next, c);
        }
        travelled += next.distance(p);
        p = next;
        path.push(p);
    }
    if gathered {
        let remaining = (plan.length - travelled).max(plan.length * 0.15);
        if let Some(g) = plan.gather {
            grow_tail(head, &mut path, &g, remaining, plan);
        }
    }
    path
}

fn grow_tail(head: &Head, path: &mut Vec<Vec3>, gather: &Gather, length: f32, plan: &StrandPlan) {
    let level_set = head.level_set();
    let start = gather.point;
    let steps = GROWTH_STEPS;
    let h = length / steps as f32;
    match gather.tail {
        Tail::Hang { out, spread } => {
            let mut p = start;
            let mut v = out.normalize_or_zero();
            let side = gather.bundle_offset.normalize_or_zero();
            for k in 0..steps {
                let t = k as f32 / steps as f32;
                let target = (Vec3::NEG_Y * (plan.gravity * (0.8 + 3.0 * t))
                    + out * (0.3 * (1.0 - t))
                    + side * spread)
                    .normalize_or_zero();
                v = v.lerp(target, 0.25).normalize_or_zero();
                let next = level_set.push_out(p + v * h, plan.clearance_root + plan.volume);
                path.push(next);
                p = next;
            }
        }
        Tail::Bun {
            axis,
            radius,
            phase,
            elevation,
        } => {
            let a = axis.normalize_or_zero();
            let u = crate::strip::any_perpendicular(a);
            let w = a.cross(u);
            let centre = start + a * (radius * 0.6) - gather.bundle_offset;
            for k in 1..=steps {
                let t = k as f32 / steps as f32;
                let theta = phase + t * length / radius.max(1e-3);
                let phi = elevation + (1.2 - elevation) * t * 0.6;
                let r = radius * (1.0 - 0.25 * t);
                let (st, ct) = (libm::sinf(theta), libm::cosf(theta));
                let (sp, cp) = (libm::sinf(phi), libm::cosf(phi));
                let p = centre + (u * ct + w * st) * (r * cp) + a * (r * sp);
                path.push(level_set.push_out(p, plan.clearance_root));
            }
        }
        Tail::Braid {
            strand,
            amplitude,
            periods,
        } => {
            let phase = strand as f32 * (2.0 * std::f32::consts::PI / 3.0);
            let omega = periods * 2.0 * std::f32::consts::PI / length.max(1e-3);
            let down = Vec3::new(0.0, -1.0, -0.12).normalize();
            let across = Vec3::X;
            let depth = down.cross(across).normalize();
            for k in 1..=steps {
                let s = length * k as f32 / steps as f32;
                let t = s / length;
                let taper = 1.0 - 0.45 * t;
                let x = amplitude * taper * libm::sinf(omega * s + phase);
                let z = 0.5 * amplitude * taper * libm::sinf(2.0 * (omega * s + phase));
                let p = start
                    + down * s
                    + across * x
                    + depth * z
                    + gather.bundle_offset * (taper * 0.5);
                path.push(level_set.push_out(p, plan.clearance_root));
            }
        }
    }
}

/// Hermite smoothstep of `x` between `a` and `b`.
pub fn smoothstep(a: f32, b: f32, x: f32) -> f32 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}
