//! Curliness augmentation: the paper augments every hair model with up to five amounts of curliness.
//! A level displaces each strip in its own Bishop frame, ramped in from the root so that roots stay
//! put, shortens it as real curls do, resamples it to [`N_SAMPLES`] and pushes it out of the head.

use crate::head::Head;
use crate::strip::{Axis, N_SAMPLES, bishop_frames, resample_axis};
use glam::Vec3;
use std::f32::consts::TAU;

/// The five curliness levels.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Curl {
    /// No displacement.
    Straight,
    /// A gentle side-to-side wave.
    Wavy,
    /// A loose helix.
    Curly,
    /// A tight helix (spin-curl).
    SpinCurl,
    /// A plait-like figure-eight.
    Braided,
}

impl Curl {
    /// All levels, in order.
    pub const ALL: [Curl; 5] = [
        Curl::Straight,
        Curl::Wavy,
        Curl::Curly,
        Curl::SpinCurl,
        Curl::Braided,
    ];

    /// The level with index `k` (0 = straight).
    pub fn from_index(k: usize) -> Option<Curl> {
        Self::ALL.get(k).copied()
    }

    /// Index of the level.
    pub fn index(self) -> usize {
        self as usize
    }

    /// Name of the level.
    pub fn name(self) -> &'static str {
        match self {
            Curl::Straight => "straight",
            Curl::Wavy => "wavy",
            Curl::Curly => "curly",
            Curl::SpinCurl => "spin-curl",
            Curl::Braided => "braided",
        }
    }

    /// `(amplitude relative to the head radius, periods over the strip, shortening factor)`.
    fn shape(self) -> (f32, f32, f32) {
        match self {
            Curl::Straight => (0.0, 0.0, 1.0),
            Curl::Wavy => (0.05, 2.0, 0.96),
            Curl::Curly => (0.07, 3.5, 0.85),
            Curl::SpinCurl => (0.05, 5.0, 0.75),
            Curl::Braided => (0.06, 4.0, 0.85),
        }
    }
}

/// Applies a curl level to an axis. `phase` decorrelates neighbouring strips; `normal` is the root
/// normal; `clearance` is kept above the head.
pub fn apply_curl(
    head: &Head,
    axis: &Axis,
    normal: Vec3,
    curl: Curl,
    phase: f32,
    clearance: f32,
) -> Axis {
    if curl == Curl::Straight {
        return *axis;
    }
    let (amp_rel, periods, shorten) = curl.shape();
    let length = crate::strip::axis_length(axis);
    // Short strips (eyebrows, stubble) curl less.
    let amplitude = (amp_rel * head.frame().radius).min(length * 0.12);
    let frames = bishop_frames(axis, normal);
    const FINE: usize = 6;
    let n_fine = (N_SAMPLES - 1) * FINE + 1;
    let mut fine = Vec::with_capacity(n_fine);
    for f in 0..n_fine {
        let seg = (f / FINE).min(N_SAMPLES - 2);
        let t_seg = (f - seg * FINE) as f32 / FINE as f32;
        let s = f as f32 / (n_fine - 1) as f32;
        // Shortening: the strip is drawn up along itself towards the root.
        let base_s = s * shorten * (N_SAMPLES - 1) as f32;
        let bseg = (base_s.floor() as usize).min(N_SAMPLES - 2);
        let bt = base_s - bseg as f32;
        let base = axis[bseg].lerp(axis[bseg + 1], bt);
        let fr = frames[seg];
        let fr2 = frames[seg + 1];
        let r = fr.r.lerp(fr2.r, t_seg).normalize_or_zero();
        let n = fr.n.lerp(fr2.n, t_seg).normalize_or_zero();
        let ramp = crate::db::grow::smoothstep(0.0, 0.18, s);
        let angle = TAU * periods * s + phase;
        let (sa, ca) = (libm::sinf(angle), libm::cosf(angle));
        let offset = match curl {
            Curl::Straight => Vec3::ZERO,
            Curl::Wavy => r * sa,
            Curl::Curly | Curl::SpinCurl => r * sa + n * (ca - libm::cosf(phase)),
            Curl::Braided => r * sa + n * (0.5 * libm::sinf(2.0 * angle)),
        };
        fine.push(base + offset * (amplitude * ramp));
    }
    let mut out = resample_axis(&fine).unwrap_or(*axis);
    for p in out.iter_mut().skip(1) {
        *p = head.resolve_collision(*p, clearance).0;
    }
    out
}
