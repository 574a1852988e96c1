//! Strips: the paper's medial-axis representation. A strip is [`N_SAMPLES`] samples evenly spaced by
//! arc length along its medial axis, each with a position, a local frame (d, r, n), and a width; the
//! strip has one cross curvature that bends its cross-section into a U.
//!
//! Frames are Bishop (rotation-minimising) frames, built by parallel transport along the axis with the
//! double-reflection method of Wang et al. (2008), which needs no trigonometry and so stays bit-exact.

use crate::error::{CoreError, Result};
use glam::{BVec4A, Vec3, Vec4};

/// Samples per strip, as in the paper.
pub const N_SAMPLES: usize = 30;
/// Most points accepted in one input polyline (a stroke of a few seconds at VR rates has ~1,000).
pub const MAX_POLYLINE_POINTS: usize = 100_000;
/// Shortest accepted polyline, in head units (decimetres for the default head): 0.1 mm.
pub const MIN_POLYLINE_LENGTH: f32 = 1e-3;
/// Coordinates farther than this from the origin are rejected as garbage.
pub const MAX_COORDINATE: f32 = 1.0e4;

/// The medial axis of a strip: its sample positions, root first.
pub type Axis = [Vec3; N_SAMPLES];

/// A local coordinate frame at a sample: `d` along the axis (towards the tip), `r` across the strip,
/// `n` the strip's normal (away from the head). Right-handed: `d × r = n`.
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Zeroable)]
pub struct Frame {
    /// Tangent of the medial axis.
    pub d: Vec3,
    /// Direction across the strip (its width runs along it).
    pub r: Vec3,
    /// Normal of the strip surface.
    pub n: Vec3,
}

impl Frame {
    /// The frame of an axis running along +y with its normal along +z (`r = n × d`).
    pub const UNIT: Frame = Frame {
        d: Vec3::Y,
        r: Vec3::NEG_X,
        n: Vec3::Z,
    };

    /// Largest deviation of `(d, r, n)` from an orthonormal right-handed basis.
    pub fn orthonormality_error(&self) -> f32 {
        let e = [
            (self.d.length() - 1.0).abs(),
            (self.r.length() - 1.0).abs(),
            (self.n.length() - 1.0).abs(),
            self.d.dot(self.r).abs(),
            self.d.dot(self.n).abs(),
            self.r.dot(self.n).abs(),
            (self.d.cross(self.r) - self.n).length(),
        ];
        e.into_iter().fold(0.0, f32::max)
    }
}

/// A hair strip: samples, frames, widths and the cross curvature of its U shape.
#[derive(Debug, Clone, PartialEq, bytemuck::Zeroable)]
pub struct Strip {
    /// Sample positions along the medial axis, root first, evenly spaced by arc length.
    pub points: Axis,
    /// One frame per sample.
    pub frames: [Frame; N_SAMPLES],
    /// Full width of the strip at each sample.
    pub widths: [f32; N_SAMPLES],
    /// Cross curvature: 0 is a flat card; 1 raises the edges by half the width (a deep U).
    pub curvature: f32,
}

/// Width profile and cross curvature of a strip, the parts that are not geometry of the axis.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StripStyle {
    /// Width at the root.
    pub width_root: f32,
    /// Width at the tip.
    pub width_tip: f32,
    /// Cross curvature (see [`Strip::curvature`]).
    pub curvature: f32,
}

impl StripStyle {
    /// Per-sample widths, linear from root to tip.
    pub fn widths(&self) -> [f32; N_SAMPLES] {
        std::array::from_fn(|i| {
            let t = i as f32 / (N_SAMPLES - 1) as f32;
            self.width_root + (self.width_tip - self.width_root) * t
        })
    }
}

impl Default for StripStyle {
    fn default() -> Self {
        Self {
            width_root: 0.16,
            width_tip: 0.08,
            curvature: 0.25,
        }
    }
}

/// Checks that a polyline is usable as a strip: 2 to [`MAX_POLYLINE_POINTS`] points, all finite and
/// within [`MAX_COORDINATE`], and a total length of at least [`MIN_POLYLINE_LENGTH`].
pub fn validate_polyline(points: &[Vec3]) -> Result<()> {
    if points.len() < 2 || points.len() > MAX_POLYLINE_POINTS {
        return Err(CoreError::PolylineSize {
            n_points: points.len(),
            min: 2,
            max: MAX_POLYLINE_POINTS,
        });
    }
    for (index, p) in points.iter().enumerate() {
        if !p.is_finite() {
            return Err(CoreError::NonFinite {
                index,
                x: p.x,
                y: p.y,
                z: p.z,
            });
        }
        let magnitude = p.length();
        if magnitude > MAX_COORDINATE {
            return Err(CoreError::OutOfRange {
                index,
                magnitude,
                limit: MAX_COORDINATE,
            });
        }
    }
    let length = polyline_length(points);
    if length < MIN_POLYLINE_LENGTH {
        return Err(CoreError::Degenerate {
            length,
            min_length: MIN_POLYLINE_LENGTH,
        });
    }
    Ok(())
}

/// Arc length of a polyline (f64 accumulation, so long inputs do not drift).
pub fn polyline_length(points: &[Vec3]) -> f32 {
    points
        .windows(2)
        .map(|w| f64::from(w[0].distance(w[1])))
        .sum::<f64>() as f32
}

/// Resamples a validated polyline to `n_out ≥ 2` points evenly spaced by arc length. The first and
/// last points are kept exactly; zero-length segments are skipped.
pub fn resample_polyline(points: &[Vec3], n_out: usize) -> Result<Vec<Vec3>> {
    validate_polyline(points)?;
    if n_out < 2 {
        return Err(CoreError::InvalidParameter {
            name: "n_out",
            value: n_out.to_string(),
            reason: "at least 2 output points are needed",
        });
    }
    let mut cumulative = Vec::with_capacity(points.len());
    let mut total = 0.0f64;
    cumulative.push(0.0f64);
    for w in points.windows(2) {
        total += f64::from(w[0].distance(w[1]));
        cumulative.push(total);
    }
    let mut out = Vec::with_capacity(n_out);
    out.push(points[0]);
    let mut seg = 0usize;
    for k in 1..n_out - 1 {
        let target = total * k as f64 / (n_out - 1) as f64;
        while seg + 1 < points.len() - 1 && cumulative[seg + 1] < target {
            seg += 1;
        }
        let (s0, s1) = (cumulative[seg], cumulative[seg + 1]);
        let t = if s1 > s0 {
            ((target - s0) / (s1 - s0)) as f32
        } else {
            0.0
        };
        out.push(points[seg].lerp(points[seg + 1], t.clamp(0.0, 1.0)));
    }
    out.push(points[points.len() - 1]);
    Ok(out)
}

/// Resamples a polyline to a strip axis of [`N_SAMPLES`] evenly spaced points.
pub fn resample_axis(points: &[Vec3]) -> Result<Axis> {
    let v = resample_polyline(points, N_SAMPLES)?;
    let mut axis = [Vec3::ZERO; N_SAMPLES];
    axis.copy_from_slice(&v);
    Ok(axis)
}

/// Arc length of an axis.
pub fn axis_length(axis: &Axis) -> f32 {
    let mut sum = 0.0f32;
    for i in 1..N_SAMPLES {
        sum += axis[i].distance(axis[i - 1]);
    }
    sum
}

/// Unit tangents of an axis: one-sided differences at the ends, central differences inside.
pub fn axis_tangents(points: &[Vec3]) -> Vec<Vec3> {
    let n = points.len();
    (0..n)
        .map(|i| {
            let a = points[i.saturating_sub(1)];
            let b = points[(i + 1).min(n - 1)];
            let t = (b - a).normalize_or_zero();
            if t == Vec3::ZERO { Vec3::Y } else { t }
        })
        .collect()
}

/// Any unit vector perpendicular to `v` (`v` unit).
pub fn any_perpendicular(v: Vec3) -> Vec3 {
    let helper = if v.x.abs() < 0.9 { Vec3::X } else { Vec3::Y };
    v.cross(helper).normalize()
}

/// Bishop frames along `points` by parallel transport (double reflection). The root frame's normal is
/// `normal_hint` made perpendicular to the root tangent (any perpendicular if the hint is parallel).
pub fn bishop_frames(points: &[Vec3], normal_hint: Vec3) -> Vec<Frame> {
    let mut frames = vec![Frame::UNIT; points.len()];
    bishop_frames_into(points, normal_hint, &mut frames);
    frames
}

/// [`bishop_frames`] into a caller's buffer of the same length (no allocation).
pub fn bishop_frames_into(points: &[Vec3], normal_hint: Vec3, frames: &mut [Frame]) {
    let n = points.len();
    if n == 0 || frames.len() != n {
        return;
    }
    frames[0] = root_frame(points, normal_hint);
    for i in 1..n {
        frames[i] = transport(frames[i - 1], points, i);
    }
}

/// [`bishop_frames`] of `L` axes at once, in lock step: each sample's frame depends on the one
/// before it, so one strip's transport is a chain of dependent operations; interleaving independent
/// strips lets the processor overlap their chains. Every lane computes exactly what
/// [`bishop_frames_into`] computes for it, bit for bit. The suggestion now uses
/// [`bishop_frames_x8_into`]; this portable form stays as the reference it is benchmarked against.
pub fn bishop_frames_lanes<const L: usize>(
    axes: [&Axis; L],
    normal_hints: [Vec3; L],
) -> [[Frame; N_SAMPLES]; L] {
    let mut out = [[Frame::UNIT; N_SAMPLES]; L];
    for ((frames, axis), hint) in out.iter_mut().zip(axes).zip(normal_hints) {
        frames[0] = root_frame(axis, hint);
    }
    for i in 1..N_SAMPLES {
        for (frames, axis) in out.iter_mut().zip(axes) {
            frames[i] = transport(frames[i - 1], axis, i);
        }
    }
    out
}

/// One `f32` in each of `4·K` lanes, as `K` four-lane vectors (glam's `Vec4`, SSE registers):
/// every operation is the vectors' own, lane by lane, so each lane is rounded exactly as the scalar
/// operation rounds it. Two vectors (`K = 2`, eight strips) give the processor two independent
/// chains of dependent operations to overlap: the transport of one sample waits on the one before
/// it (divisions and square roots among them).
#[derive(Clone, Copy)]
struct Wide<const K: usize>([Vec4; K]);

/// One flag in each of `4·K` lanes.
type Mask<const K: usize> = [BVec4A; K];

macro_rules! wide_binary {
    ($($name:ident, $op:tt;)*) => {
        $(
            #[inline(always)]
            fn $name(self, o: Self) -> Self {
                let mut out = [Vec4::ZERO; K];
                for k in 0..K {
                    out[k] = self.0[k] $op o.0[k];
                }
                Self(out)
            }
        )*
    };
}

// Index loops over the `K` vectors: the plainest code for the compiler to inline and unroll.
#[allow(clippy::needless_range_loop)]
impl<const K: usize> Wide<K> {
    #[inline(always)]
    fn splat(v: f32) -> Self {
        Self([Vec4::splat(v); K])
    }

    wide_binary! {
        add, +;
        sub, -;
        mul, *;
        div, /;
    }

    #[inline(always)]
    fn gt(self, o: Self) -> Mask<K> {
        let mut out = [BVec4A::FALSE; K];
        for k in 0..K {
            out[k] = self.0[k].cmpgt(o.0[k]);
        }
        out
    }

    #[inline(always)]
    fn eq_zero(self) -> Mask<K> {
        let mut out = [BVec4A::FALSE; K];
        for k in 0..K {
            out[k] = self.0[k].cmpeq(Vec4::ZERO);
        }
        out
    }

    /// Square roots, four lanes at a time (`sqrtps`; glam's `Vec4::sqrt` takes them one lane at a
    /// time). Correctly rounded, so the same bits as the scalar square root.
    #[inline(always)]
    fn sqrt(self) -> Self {
        let mut out = [Vec4::ZERO; K];
        for k in 0..K {
            let [x, y, z, w] = self.0[k].to_array();
            out[k] = Vec4::from_array([x.sqrt(), y.sqrt(), z.sqrt(), w.sqrt()]);
        }
        Self(out)
    }

    #[inline(always)]
    fn abs(self) -> Self {
        let mut out = [Vec4::ZERO; K];
        for k in 0..K {
            out[k] = self.0[k].abs();
        }
        Self(out)
    }

    /// Positive and finite.
    #[inline(always)]
    fn positive_finite(self) -> Mask<K> {
        let mut out = [BVec4A::FALSE; K];
        for k in 0..K {
            out[k] = self.0[k].is_finite_mask() & self.0[k].cmpgt(Vec4::ZERO);
        }
        out
    }

    #[inline(always)]
    fn select(mask: Mask<K>, a: Self, b: Self) -> Self {
        let mut out = [Vec4::ZERO; K];
        for k in 0..K {
            out[k] = Vec4::select(mask[k], a.0[k], b.0[k]);
        }
        Self(out)
    }

    #[inline(always)]
    fn get(&self, l: usize) -> f32 {
        self.0[l / 4][l % 4]
    }

    #[inline(always)]
    fn set(&mut self, l: usize, v: f32) {
        self.0[l / 4][l % 4] = v;
    }
}

/// The mask's lane `l`.
#[inline(always)]
fn mask_lane<const K: usize>(mask: &Mask<K>, l: usize) -> bool {
    mask[l / 4].test(l % 4)
}

/// Whether any lane of the mask is set.
#[inline(always)]
fn mask_any<const K: usize>(mask: &Mask<K>) -> bool {
    mask.iter().any(|m| m.any())
}

/// Lanes set in both masks.
#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn mask_and<const K: usize>(a: Mask<K>, b: Mask<K>) -> Mask<K> {
    let mut out = a;
    for k in 0..K {
        out[k] = a[k] & b[k];
    }
    out
}

/// Lanes set in either mask.
#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn mask_or<const K: usize>(a: Mask<K>, b: Mask<K>) -> Mask<K> {
    let mut out = a;
    for k in 0..K {
        out[k] = a[k] | b[k];
    }
    out
}

/// Three coordinates of `4·K` lanes (structure of arrays): each [`Wide`] holds one coordinate of
/// `4·K` strips, so one vector operation does what four scalar ones do for [`Vec3`]s.
#[derive(Clone, Copy)]
struct Lanes3<const K: usize> {
    x: Wide<K>,
    y: Wide<K>,
    z: Wide<K>,
}

impl<const K: usize> Lanes3<K> {
    #[inline(always)]
    fn gather<const L: usize>(v: [Vec3; L]) -> Self {
        let mut out = Self {
            x: Wide::splat(0.0),
            y: Wide::splat(0.0),
            z: Wide::splat(0.0),
        };
        for (l, v) in v.iter().enumerate() {
            out.set_lane(l, *v);
        }
        out
    }

    #[inline(always)]
    fn lane(&self, l: usize) -> Vec3 {
        Vec3::new(self.x.get(l), self.y.get(l), self.z.get(l))
    }

    #[inline(always)]
    fn set_lane(&mut self, l: usize, v: Vec3) {
        self.x.set(l, v.x);
        self.y.set(l, v.y);
        self.z.set(l, v.z);
    }

    /// `(x·x' + y·y') + z·z'`, as [`Vec3::dot`] rounds it.
    #[inline(always)]
    fn dot(self, o: Self) -> Wide<K> {
        self.x.mul(o.x).add(self.y.mul(o.y)).add(self.z.mul(o.z))
    }

    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        Self {
            x: self.x.sub(o.x),
            y: self.y.sub(o.y),
            z: self.z.sub(o.z),
        }
    }

    #[inline(always)]
    fn scale(self, k: Wide<K>) -> Self {
        Self {
            x: self.x.mul(k),
            y: self.y.mul(k),
            z: self.z.mul(k),
        }
    }

    /// `self − (v · k) · w`, as `self - v * k * w` rounds it on [`Vec3`]s.
    #[inline(always)]
    fn reflect_term(self, v: Self, k: Wide<K>, w: Wide<K>) -> Self {
        self.sub(v.scale(k).scale(w))
    }

    /// [`Vec3::cross`], with its rounding.
    #[inline(always)]
    fn cross(self, o: Self) -> Self {
        Self {
            x: self.y.mul(o.z).sub(o.y.mul(self.z)),
            y: self.z.mul(o.x).sub(o.z.mul(self.x)),
            z: self.x.mul(o.y).sub(o.x.mul(self.y)),
        }
    }

    #[inline(always)]
    fn select(mask: Mask<K>, a: Self, b: Self) -> Self {
        Self {
            x: Wide::select(mask, a.x, b.x),
            y: Wide::select(mask, a.y, b.y),
            z: Wide::select(mask, a.z, b.z),
        }
    }
}

/// Strips framed together by the suggestion ([`bishop_frames_x8_into`]): two four-lane vectors.
pub const FRAME_LANES: usize = 8;

/// [`bishop_frames_lanes`] of four axes with the transport of every sample done on all of them at
/// once in vector registers (the lanes of [`Lanes3`]): the same operations, in the same order, on
/// each lane as [`bishop_frames_into`] does, so the same frames bit for bit (the rare
/// re-orthonormalised frame is computed lane by lane). Baseline code (the suggestion frames eight
/// at a time through [`bishop_frames_x8_into`]).
pub fn bishop_frames_x4(axes: [&Axis; 4], normal_hints: [Vec3; 4]) -> [[Frame; N_SAMPLES]; 4] {
    let mut out = [[Frame::UNIT; N_SAMPLES]; 4];
    bishop_frames_wide_body::<4, 1>(axes, normal_hints, out.each_mut());
    out
}

/// [`bishop_frames_x4`] of eight axes, written into `out` (e.g. the frames of strips already in
/// place, instead of a returned array copied there), through the AVX2 copy where the CPU has it.
pub fn bishop_frames_x8_into(
    axes: [&Axis; FRAME_LANES],
    normal_hints: [Vec3; FRAME_LANES],
    out: [&mut [Frame; N_SAMPLES]; FRAME_LANES],
) {
    bishop_frames_x8_dispatch(axes, normal_hints, out);
}

/// [`bishop_frames_x8_into`]'s work.
#[inline(always)]
pub(crate) fn bishop_frames_x8_body(
    axes: [&Axis; FRAME_LANES],
    normal_hints: [Vec3; FRAME_LANES],
    out: [&mut [Frame; N_SAMPLES]; FRAME_LANES],
) {
    bishop_frames_wide_body::<FRAME_LANES, 2>(axes, normal_hints, out);
}

/// The root frames, then the transport of `L = 4·K` lanes.
#[inline(always)]
fn bishop_frames_wide_body<const L: usize, const K: usize>(
    axes: [&Axis; L],
    normal_hints: [Vec3; L],
    mut out: [&mut [Frame; N_SAMPLES]; L],
) {
    for ((frames, axis), hint) in out.iter_mut().zip(axes).zip(normal_hints) {
        frames[0] = root_frame(axis, hint);
    }
    transport_wide::<L, K>(axes, &mut out);
}

crate::cpu::vector_copies! {
    /// [`bishop_frames_x8_body`], compiled for AVX-512 or AVX2 where the CPU has it (the same bits: see
    /// [`crate::cpu`]).
    pub(crate) fn bishop_frames_x8_dispatch(
        axes: [&Axis; FRAME_LANES],
        normal_hints: [Vec3; FRAME_LANES],
        out: [&mut [Frame; N_SAMPLES]; FRAME_LANES],
    ) = bishop_frames_x8_body;
}

/// The transport of [`bishop_frames_x4`] (`L = 4·K` lanes) from the root frames already in `out`.
#[inline(always)]
fn transport_wide<const L: usize, const K: usize>(
    axes: [&Axis; L],
    out: &mut [&mut [Frame; N_SAMPLES]; L],
) {
    const { assert!(L == 4 * K, "four lanes a vector") };
    let points: [Lanes3<K>; N_SAMPLES] =
        std::array::from_fn(|i| Lanes3::gather(axes.map(|axis| axis[i])));
    let mut d = Lanes3::<K>::gather(std::array::from_fn::<_, L, _>(|l| out[l][0].d));
    let mut n = Lanes3::<K>::gather(std::array::from_fn::<_, L, _>(|l| out[l][0].n));
    let tiny = Wide::splat(1e-20);
    let two = Wide::splat(2.0);
    let zero = Wide::splat(0.0);
    let one = Wide::splat(1.0);
    for i in 1..N_SAMPLES {
        // First reflection, across the plane bisecting the two samples.
        let v1 = points[i].sub(points[i - 1]);
        let c1 = v1.dot(v1);
        let k1 = two.div(c1);
        let moved = c1.gt(tiny);
        let n_l = Lanes3::select(moved, n.reflect_term(v1, k1, v1.dot(n)), n);
        let t_l = Lanes3::select(moved, d.reflect_term(v1, k1, v1.dot(d)), d);
        // The tangent (`tangent_at`): normalised, or +y where it has no direction.
        let chord = points[(i + 1).min(N_SAMPLES - 1)].sub(points[i - 1]);
        let rcp = one.div(chord.dot(chord).sqrt());
        let t = Lanes3::select(
            rcp.positive_finite(),
            chord.scale(rcp),
            Lanes3 {
                x: zero,
                y: zero,
                z: zero,
            },
        );
        let no_direction = mask_and(mask_and(t.x.eq_zero(), t.y.eq_zero()), t.z.eq_zero());
        let ti = Lanes3 {
            x: Wide::select(no_direction, zero, t.x),
            y: Wide::select(no_direction, one, t.y),
            z: Wide::select(no_direction, zero, t.z),
        };
        // Second reflection, taking the reflected tangent onto the tangent.
        let v2 = ti.sub(t_l);
        let c2 = v2.dot(v2);
        let mut ni = Lanes3::select(
            c2.gt(tiny),
            n_l.reflect_term(v2, two.div(c2), v2.dot(n_l)),
            n_l,
        );
        // `max(|n·t|, |n·n − 1|) > 1e-5` per lane, NaNs included: `f32::max` ignores a NaN, and a
        // NaN fails the comparison, so it is the either-or of the two comparisons.
        let limit = Wide::splat(1e-5);
        let drifted = mask_or(
            ni.dot(ti).abs().gt(limit),
            ni.dot(ni).sub(one).abs().gt(limit),
        );
        let r = ni.cross(ti);
        for (l, frames) in out.iter_mut().enumerate() {
            frames[i] = Frame {
                d: ti.lane(l),
                r: r.lane(l),
                n: ni.lane(l),
            };
        }
        if mask_any(&drifted) {
            for (l, frames) in out.iter_mut().enumerate() {
                if mask_lane(&drifted, l) {
                    let frame = orthonormal_frame(frames[i].d, frames[i].n);
                    ni.set_lane(l, frame.n);
                    frames[i] = frame;
                }
            }
        }
        d = ti;
        n = ni;
    }
}

/// Unit tangent at sample `i` (central differences inside, one-sided at the ends; +y where two
/// samples coincide).
#[inline(always)]
fn tangent_at(points: &[Vec3], i: usize) -> Vec3 {
    let n = points.len();
    let t = (points[(i + 1).min(n - 1)] - points[i.saturating_sub(1)]).normalize_or_zero();
    if t == Vec3::ZERO { Vec3::Y } else { t }
}

/// The root frame: the tangent, and `normal_hint` made perpendicular to it.
#[inline(always)]
fn root_frame(points: &[Vec3], normal_hint: Vec3) -> Frame {
    let d0 = tangent_at(points, 0);
    let mut n0 = normal_hint - d0 * normal_hint.dot(d0);
    n0 = if n0.length_squared() > 1e-12 {
        n0.normalize()
    } else {
        any_perpendicular(d0)
    };
    orthonormal_frame(d0, n0)
}

/// The frame at sample `i ≥ 1` from the one before it (double reflection).
#[inline(always)]
fn transport(prev: Frame, points: &[Vec3], i: usize) -> Frame {
    let v1 = points[i] - points[i - 1];
    let c1 = v1.dot(v1);
    let (n_l, t_l) = if c1 > 1e-20 {
        (
            prev.n - v1 * (2.0 / c1) * v1.dot(prev.n),
            prev.d - v1 * (2.0 / c1) * v1.dot(prev.d),
        )
    } else {
        (prev.n, prev.d)
    };
    let ti = tangent_at(points, i);
    let v2 = ti - t_l;
    let c2 = v2.dot(v2);
    let ni = if c2 > 1e-20 {
        n_l - v2 * (2.0 / c2) * v2.dot(n_l)
    } else {
        n_l
    };
    // Both reflections are orthogonal maps, so `ni` is already a unit vector perpendicular to
    // `ti` up to rounding; re-orthonormalise only if rounding has drifted (it never does over a
    // strip's samples in practice, and the test is cheaper than the square root it saves).
    let drift = ni.dot(ti).abs().max((ni.length_squared() - 1.0).abs());
    if drift > 1e-5 {
        orthonormal_frame(ti, ni)
    } else {
        Frame {
            d: ti,
            r: ni.cross(ti),
            n: ni,
        }
    }
}

/// Re-orthonormalises a frame from a tangent and an approximate normal (Gram–Schmidt).
fn orthonormal_frame(d: Vec3, n_approx: Vec3) -> Frame {
    let mut n = n_approx - d * n_approx.dot(d);
    n = if n.length_squared() > 1e-12 {
        n.normalize()
    } else {
        any_perpendicular(d)
    };
    let r = n.cross(d);
    Frame { d, r, n }
}

impl Strip {
    /// A strip from an axis and its style, with Bishop frames whose root normal follows `normal_hint`.
    pub fn from_axis(points: Axis, style: StripStyle, normal_hint: Vec3) -> Self {
        let mut frames = [Frame::UNIT; N_SAMPLES];
        bishop_frames_into(&points, normal_hint, &mut frames);
        Self::with_frames(points, frames, style)
    }

    /// A strip from an axis, its frames and its style.
    pub fn with_frames(points: Axis, frames: [Frame; N_SAMPLES], style: StripStyle) -> Self {
        Self {
            points,
            frames,
            widths: style.widths(),
            curvature: style.curvature,
        }
    }

    /// A strip from any input polyline: validated, resampled to [`N_SAMPLES`], framed.
    pub fn from_polyline(points: &[Vec3], style: StripStyle, normal_hint: Vec3) -> Result<Self> {
        if !normal_hint.is_finite() {
            return Err(CoreError::InvalidParameter {
                name: "normal_hint",
                value: format!("{normal_hint:?}"),
                reason: "must be finite",
            });
        }
        validate_style(&style)?;
        let axis = resample_axis(points)?;
        Ok(Self::from_axis(axis, style, normal_hint))
    }

    /// Arc length of the medial axis.
    pub fn length(&self) -> f32 {
        axis_length(&self.points)
    }

    /// The root sample.
    pub fn root(&self) -> Vec3 {
        self.points[0]
    }
}

/// Rejects widths and curvatures that are not finite or out of range.
pub fn validate_style(style: &StripStyle) -> Result<()> {
    for (name, value, max) in [
        ("width_root", style.width_root, 10.0),
        ("width_tip", style.width_tip, 10.0),
        ("curvature", style.curvature, 1.0),
    ] {
        if !value.is_finite() || !(0.0..=max).contains(&value) {
            return Err(CoreError::InvalidParameter {
                name,
                value: value.to_string(),
                reason: "must be finite and within its range (widths 0..=10, curvature 0..=1)",
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    #[test]
    fn lanes_and_vector_lanes_give_the_frames_of_each_axis_bit_for_bit() {
        let mut axes: Vec<Axis> = (0..9)
            .map(|seed| resample_axis(&wiggly(60, seed)).expect("valid"))
            .collect();
        // Degenerate cases: coincident samples, a straight axis along the hint, a hairpin.
        let mut stuck = axes[0];
        stuck[5] = stuck[4];
        stuck[6] = stuck[4];
        axes.push(stuck);
        axes.push(std::array::from_fn(|i| Vec3::Z * i as f32 * 0.1));
        axes.push(std::array::from_fn(|i| {
            Vec3::new(0.0, -(15.0 - (i as f32 - 15.0).abs()) * 0.1, 0.0)
        }));
        // Every sample at one point (no tangent anywhere: +y), an axis far from the origin whose
        // rounding makes frames drift (re-orthonormalised), and more ordinary ones.
        axes.push([Vec3::new(0.2, 0.3, 0.4); N_SAMPLES]);
        axes.push(std::array::from_fn(|i| {
            Vec3::new(
                9000.0,
                9000.0 + libm::sinf(i as f32) * 0.01,
                i as f32 * 0.003,
            )
        }));
        axes.extend((9..27).map(|seed| resample_axis(&wiggly(40, seed)).expect("valid")));
        let hints = [Vec3::Z, Vec3::X, Vec3::new(0.3, 0.4, -0.5), Vec3::Y];
        for (chunk, eight) in axes.chunks_exact(4).zip(axes.chunks_exact(8).cycle()) {
            let refs = std::array::from_fn(|l| &chunk[l]);
            let lanes = bishop_frames_lanes::<4>(refs, hints);
            let simd = bishop_frames_x4(refs, hints);
            // Eight lanes (two vectors, the AVX2 copy where the CPU has it).
            let mut wide = [[Frame::UNIT; N_SAMPLES]; FRAME_LANES];
            let eight_hints = std::array::from_fn(|l| hints[l % 4]);
            bishop_frames_x8_into(
                std::array::from_fn(|l| &eight[l]),
                eight_hints,
                wide.each_mut(),
            );
            for ((axis, hint), frames) in eight.iter().zip(eight_hints).zip(&wide) {
                let mut scalar = [Frame::UNIT; N_SAMPLES];
                bishop_frames_into(axis, hint, &mut scalar);
                assert_eq!(format!("{frames:?}"), format!("{scalar:?}"));
            }
            for (((axis, hint), frames), simd) in chunk.iter().zip(hints).zip(&lanes).zip(&simd) {
                let mut scalar = [Frame::UNIT; N_SAMPLES];
                bishop_frames_into(axis, hint, &mut scalar);
                for (a, b) in frames.iter().chain(simd).zip(scalar.iter().cycle()) {
                    for (u, v) in [(a.d, b.d), (a.r, b.r), (a.n, b.n)] {
                        assert_eq!(
                            u.to_array().map(f32::to_bits),
                            v.to_array().map(f32::to_bits)
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn vector_lanes_re_orthonormalise_drifted_frames_as_the_scalar_transport_does() {
        // Root frames a little off unit length drift past the tolerance at once: the lanes that do
        // are re-orthonormalised one by one, the others go on in the vector registers.
        let axes: Vec<Axis> = (30..34)
            .map(|seed| resample_axis(&wiggly(50, seed)).expect("valid"))
            .collect();
        let refs: [&Axis; 4] = std::array::from_fn(|l| &axes[l]);
        let mut out = [[Frame::UNIT; N_SAMPLES]; 4];
        for (l, frames) in out.iter_mut().enumerate() {
            let root = root_frame(refs[l], Vec3::Z);
            let scale = [1.0, 1.001, 1.0, 0.9][l];
            frames[0] = Frame {
                n: root.n * scale,
                ..root
            };
        }
        let roots = out.map(|frames| frames[0]);
        {
            let [a, b, c, d] = &mut out;
            transport_wide::<4, 1>(refs, &mut [a, b, c, d]);
        }
        for ((axis, root), frames) in refs.iter().zip(roots).zip(&out) {
            let mut scalar = [root; N_SAMPLES];
            for i in 1..N_SAMPLES {
                scalar[i] = transport(scalar[i - 1], &axis[..], i);
            }
            for (a, b) in frames.iter().zip(&scalar) {
                for (u, v) in [(a.d, b.d), (a.r, b.r), (a.n, b.n)] {
                    assert_eq!(
                        u.to_array().map(f32::to_bits),
                        v.to_array().map(f32::to_bits)
                    );
                }
            }
        }
        // The drifted lanes were renormalised; the others stayed exact unit frames.
        assert!((out[1][1].n.length() - 1.0).abs() < 1e-6);
        assert!((out[3][1].n.length() - 1.0).abs() < 1e-6);
    }

    /// A smooth curve sampled at `n` points with very uneven speed.
    fn wiggly(n: usize, seed: u64) -> Vec<Vec3> {
        let mut rng = SplitMix64::new(seed);
        let mut steps: Vec<f32> = (0..n).map(|_| rng.range(0.001, 0.05)).collect();
        let mut acc = 0.0;
        for s in &mut steps {
            acc += *s;
            *s = acc;
        }
        steps
            .iter()
            .map(|&t| {
                let u = (t - steps[0]) / (acc - steps[0]);
                Vec3::new(libm::sinf(u * 2.0), u * 2.0, libm::cosf(u * 1.5) * 0.5)
            })
            .collect()
    }

    #[test]
    fn resampling_keeps_endpoints_and_even_spacing() {
        for (n, seed) in [(2usize, 1u64), (3, 2), (57, 3), (1000, 4), (100_000, 5)] {
            let pts = if n == 2 {
                vec![Vec3::ZERO, Vec3::new(1.0, 2.0, 3.0)]
            } else {
                wiggly(n, seed)
            };
            let axis = resample_axis(&pts).expect("valid polyline");
            assert_eq!(axis[0], pts[0]);
            assert_eq!(axis[N_SAMPLES - 1], pts[n - 1]);
            assert!(axis_length(&axis) <= polyline_length(&pts) * (1.0 + 1e-5));
            if n < 10 {
                // A coarse bent input: chords across its corners are legitimately shorter.
                continue;
            }
            let spacings: Vec<f32> = axis.windows(2).map(|w| w[0].distance(w[1])).collect();
            let mean = spacings.iter().sum::<f32>() / spacings.len() as f32;
            // Chords of a curved polyline are a little shorter than arcs; on this smooth curve the
            // spacings must agree within 1 %.
            for s in &spacings {
                assert!(
                    (s - mean).abs() <= 0.01 * mean,
                    "n={n}: spacing {s} vs mean {mean}"
                );
            }
        }
    }

    #[test]
    fn bad_polylines_get_clear_errors() {
        let nan = [Vec3::ZERO, Vec3::new(f32::NAN, 0.0, 0.0)];
        let err = resample_axis(&nan).expect_err("nan rejected");
        assert!(err.to_string().contains("non-finite"), "{err}");
        let inf = [Vec3::ZERO, Vec3::new(0.0, f32::INFINITY, 0.0)];
        assert!(matches!(
            resample_axis(&inf),
            Err(CoreError::NonFinite { index: 1, .. })
        ));
        assert!(matches!(
            resample_axis(&[Vec3::ONE]),
            Err(CoreError::PolylineSize { n_points: 1, .. })
        ));
        assert!(matches!(
            resample_axis(&[]),
            Err(CoreError::PolylineSize { .. })
        ));
        let same = [Vec3::ONE; 5];
        let err = resample_axis(&same).expect_err("zero length rejected");
        assert!(err.to_string().contains("degenerate"), "{err}");
        let giant = vec![Vec3::ZERO; MAX_POLYLINE_POINTS + 1];
        assert!(matches!(
            resample_axis(&giant),
            Err(CoreError::PolylineSize { .. })
        ));
        let far = [Vec3::ZERO, Vec3::splat(1e6)];
        assert!(matches!(
            resample_axis(&far),
            Err(CoreError::OutOfRange { .. })
        ));
        let bad_style = StripStyle {
            width_root: f32::NAN,
            ..StripStyle::default()
        };
        assert!(Strip::from_polyline(&[Vec3::ZERO, Vec3::X], bad_style, Vec3::Z).is_err());
    }

    #[test]
    fn duplicate_points_are_tolerated() {
        let pts = [
            Vec3::ZERO,
            Vec3::ZERO,
            Vec3::X,
            Vec3::X,
            Vec3::new(2.0, 0.0, 0.0),
        ];
        let axis = resample_axis(&pts).expect("valid");
        assert!((axis_length(&axis) - 2.0).abs() < 1e-5);
        assert!(axis.iter().all(|p| p.is_finite()));
    }

    #[test]
    fn frames_are_orthonormal_with_minimal_twist() {
        // A helix: Bishop frames rotate about the tangent only as much as the curve's torsion forces.
        let pts: Vec<Vec3> = (0..400)
            .map(|i| {
                let t = i as f32 * 0.02;
                Vec3::new(libm::cosf(t), t * 0.3, libm::sinf(t))
            })
            .collect();
        let strip = Strip::from_polyline(&pts, StripStyle::default(), Vec3::X).expect("valid");
        for f in &strip.frames {
            assert!(f.orthonormality_error() < 1e-4, "{f:?}");
        }
        for i in 1..N_SAMPLES {
            let (a, b) = (strip.frames[i - 1], strip.frames[i]);
            // Minimal twist: the angular velocity of a rotation-minimising frame has no component along
            // the tangent, so n changes only by the amount that the tangent turns.
            let twist = (b.n - a.n).dot(a.r).abs();
            let turn = (b.d - a.d).length();
            assert!(
                twist <= turn * 0.6 + 1e-4,
                "sample {i}: twist {twist} turn {turn}"
            );
        }
        // On a straight line the frame must not rotate at all.
        let line =
            Strip::from_polyline(&[Vec3::ZERO, Vec3::Y * 3.0], StripStyle::default(), Vec3::Z)
                .expect("valid");
        for f in &line.frames {
            assert!((f.n - Vec3::Z).length() < 1e-6 && (f.d - Vec3::Y).length() < 1e-6);
        }
    }

    #[test]
    fn root_normal_follows_the_hint() {
        let s = Strip::from_polyline(
            &[Vec3::ZERO, Vec3::new(0.0, -1.0, 0.0)],
            StripStyle::default(),
            Vec3::new(0.0, 0.3, 1.0),
        )
        .expect("valid");
        assert!((s.frames[0].n - Vec3::Z).length() < 1e-5);
    }
}
