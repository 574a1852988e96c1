//! The procedural hair texture: many thin strands along v (root at v = 0, tip at v = 1) with varied
//! brightness, transparent gaps between strands, and tips that thin out; RGBA, encoded as PNG.

use crate::error::{CoreError, Result};
use crate::rng::SplitMix64;

/// An RGBA8 image.
#[derive(Debug, Clone, PartialEq)]
pub struct Rgba8Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major RGBA bytes, top row first.
    pub pixels: Vec<u8>,
}

/// Base hair colour (linear-ish sRGB bytes): a mid brown.
pub const HAIR_COLOR: [f32; 3] = [0.36, 0.24, 0.15];

/// Generates the hair texture. Rows run along the strip (v), columns across it (u).
pub fn hair_texture(width: u32, height: u32, seed: u64) -> Rgba8Image {
    let mut rng = SplitMix64::new(seed);
    let (w, h) = (width as usize, height as usize);
    let mut coverage = vec![0.0f32; w * h];
    let mut shade = vec![0.0f32; w * h];
    let n_strands = (w as f32 * 0.9) as usize;
    for _ in 0..n_strands {
        let x0 = rng.range(0.0, w as f32);
        let tip = rng.range(0.65, 1.0);
        let brightness = rng.range(0.6, 1.4);
        let wobble = rng.range(-2.0, 2.0);
        let thickness = rng.range(0.6, 1.3);
        for y in 0..h {
            let v = y as f32 / (h - 1).max(1) as f32;
            if v > tip {
                break;
            }
            // Strands thin out towards their tip.
            let taper = 1.0 - (v / tip).powi(4);
            let x = x0 + wobble * v * v;
            let radius = thickness * taper;
            let lo = (x - radius - 1.0).floor().max(0.0) as usize;
            let hi = ((x + radius + 1.0).ceil() as usize).min(w - 1);
            for px in lo..=hi {
                let d = (px as f32 + 0.5 - x).abs();
                let a = (radius + 0.5 - d).clamp(0.0, 1.0);
                let idx = y * w + px;
                if a > coverage[idx] {
                    coverage[idx] = a;
                    shade[idx] = brightness;
                }
            }
        }
    }
    let mut pixels = Vec::with_capacity(w * h * 4);
    for y in 0..h {
        let v = y as f32 / (h - 1).max(1) as f32;
        // Roots a little darker, tips a little lighter, like real hair.
        let gradient = 0.8 + 0.35 * v;
        for x in 0..w {
            let idx = y * w + x;
            let s = shade[idx] * gradient;
            for c in HAIR_COLOR {
                pixels.push(((c * s).clamp(0.0, 1.0) * 255.0) as u8);
            }
            // Edges of the card fade so that its outline does not show.
            let u = (x as f32 + 0.5) / w as f32;
            let edge = (1.0 - (2.0 * u - 1.0).abs()).min(0.12) / 0.12;
            pixels.push((coverage[idx] * edge * 255.0).clamp(0.0, 255.0) as u8);
        }
    }
    Rgba8Image {
        width,
        height,
        pixels,
    }
}

/// Encodes an image as PNG.
pub fn encode_png(image: &Rgba8Image) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut out, image.width, image.height);
        encoder.set_color(png::ColorType::Rgba);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder
            .write_header()
            .map_err(|e| CoreError::Export(format!("png header: {e}")))?;
        writer
            .write_image_data(&image.pixels)
            .map_err(|e| CoreError::Export(format!("png data: {e}")))?;
    }
    Ok(out)
}

/// The default hair texture as PNG bytes (128 × 512).
pub fn default_hair_png() -> Result<Vec<u8>> {
    encode_png(&hair_texture(128, 512, 7))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn texture_has_strands_and_gaps_and_is_deterministic() {
        let a = hair_texture(64, 128, 1);
        assert_eq!(a, hair_texture(64, 128, 1));
        let alphas: Vec<u8> = a.pixels.chunks_exact(4).map(|p| p[3]).collect();
        let opaque = alphas.iter().filter(|&&x| x > 200).count();
        let clear = alphas.iter().filter(|&&x| x < 20).count();
        assert!(opaque > alphas.len() / 10, "{opaque}");
        assert!(clear > alphas.len() / 10, "{clear}");
        let png = encode_png(&a).expect("encodes");
        assert_eq!(&png[1..4], b"PNG");
    }
}
