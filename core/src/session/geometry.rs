//! Accepted geometry, quantised: what an Accept keeps so that the log alone rebuilds the model.
//!
//! Positions are integers in units of `step` (the head radius / 4096 when made by
//! [`QuantisedStrips::of_strips`], about 0.02 mm on a real cranium): the root absolute, then one
//! delta per sample, which postcard writes as short zigzag varints. Widths use the same step, the
//! curvature 1/65535, the root normal 1/32767 per component. Frames are rebuilt from the axis and the
//! root normal. The fold always uses the dequantised geometry, recomputed or trusted, so both replay
//! modes give the same meshes.

use crate::error::{CoreError, Result};
use crate::strip::{N_SAMPLES, Strip, StripStyle};
use glam::Vec3;
use serde::{Deserialize, Serialize};

/// Quantisation steps per head radius.
pub const STEPS_PER_RADIUS: f32 = 4096.0;

/// One quantised strip.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct QuantisedStrip {
    /// Root position, in steps.
    pub root: [i32; 3],
    /// Position deltas of samples 1.. from the previous sample, in steps.
    pub deltas: Vec<[i32; 3]>,
    /// Root normal, components × 32767.
    pub normal: [i16; 3],
    /// Widths per sample, in steps.
    pub widths: Vec<u32>,
    /// Cross curvature × 65535.
    pub curvature: u16,
}

/// Quantised strips with their step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QuantisedStrips {
    /// Length of one step, in head units.
    pub step: f32,
    /// The strips.
    pub strips: Vec<QuantisedStrip>,
}

fn q(x: f32, step: f32) -> i32 {
    libm::roundf(x / step).clamp(i32::MIN as f32, i32::MAX as f32) as i32
}

impl QuantisedStrips {
    /// Quantises strips for a head of cranium radius `radius`.
    pub fn of_strips<'a>(strips: impl IntoIterator<Item = &'a Strip>, radius: f32) -> Self {
        let step = radius / STEPS_PER_RADIUS;
        let strips = strips
            .into_iter()
            .map(|s| {
                let cells: Vec<[i32; 3]> = s
                    .points
                    .iter()
                    .map(|p| [q(p.x, step), q(p.y, step), q(p.z, step)])
                    .collect();
                let deltas = cells
                    .windows(2)
                    .map(|w| {
                        [
                            w[1][0].wrapping_sub(w[0][0]),
                            w[1][1].wrapping_sub(w[0][1]),
                            w[1][2].wrapping_sub(w[0][2]),
                        ]
                    })
                    .collect();
                let n = s.frames[0].n;
                let qn = |x: f32| libm::roundf(x.clamp(-1.0, 1.0) * 32767.0) as i16;
                QuantisedStrip {
                    root: cells[0],
                    deltas,
                    normal: [qn(n.x), qn(n.y), qn(n.z)],
                    widths: s
                        .widths
                        .iter()
                        .map(|w| libm::roundf((w / step).clamp(0.0, u32::MAX as f32)) as u32)
                        .collect(),
                    curvature: libm::roundf(s.curvature.clamp(0.0, 1.0) * 65535.0) as u16,
                }
            })
            .collect();
        Self { step, strips }
    }

    /// Checks sizes and the step.
    pub fn validate(&self) -> Result<()> {
        if !self.step.is_finite() || self.step <= 0.0 || self.step > 1.0 {
            return Err(CoreError::Decode(format!(
                "quantisation step {} is not in (0, 1]",
                self.step
            )));
        }
        for (i, s) in self.strips.iter().enumerate() {
            if s.deltas.len() != N_SAMPLES - 1 || s.widths.len() != N_SAMPLES {
                return Err(CoreError::Decode(format!(
                    "quantised strip {i} has {} deltas and {} widths; expected {} and {N_SAMPLES}",
                    s.deltas.len(),
                    s.widths.len(),
                    N_SAMPLES - 1
                )));
            }
        }
        Ok(())
    }

    /// SHA-256 (hex) of the canonical bytes (postcard of the whole value).
    pub fn digest_hex(&self) -> String {
        use sha2::{Digest, Sha256};
        let bytes = postcard::to_stdvec(self).unwrap_or_default();
        crate::mesh::hex(&Sha256::digest(&bytes))
    }

    /// The strips, rebuilt. Fails when a strip is degenerate or leaves the coordinate range.
    pub fn strips(&self) -> Result<Vec<Strip>> {
        self.validate()?;
        let step = self.step;
        self.strips
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let mut cell = s.root.map(i64::from);
                let mut axis = [Vec3::ZERO; N_SAMPLES];
                let at = |c: [i64; 3]| Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32) * step;
                axis[0] = at(cell);
                for (k, d) in s.deltas.iter().enumerate() {
                    for (c, d) in cell.iter_mut().zip(d) {
                        *c += i64::from(*d);
                    }
                    axis[k + 1] = at(cell);
                }
                crate::strip::validate_polyline(&axis).map_err(|e| {
                    CoreError::Decode(format!("quantised strip {i} is not a usable strip: {e}"))
                })?;
                let normal = Vec3::new(
                    f32::from(s.normal[0]),
                    f32::from(s.normal[1]),
                    f32::from(s.normal[2]),
                ) / 32767.0;
                let normal = if normal.length_squared() > 1e-6 {
                    normal.normalize()
                } else {
                    Vec3::Y
                };
                let mut strip = Strip::from_axis(axis, StripStyle::default(), normal);
                for (w, qw) in strip.widths.iter_mut().zip(&s.widths) {
                    *w = *qw as f32 * step;
                }
                strip.curvature = f32::from(s.curvature) / 65535.0;
                Ok(strip)
            })
            .collect()
    }
}
