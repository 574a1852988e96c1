//! Wavefront OBJ + MTL writer: one object per part, `v/vt/vn` faces, the hair material referencing
//! the texture file for colour and alpha.

use super::{ExportPart, MaterialKind};
use std::fmt::Write;

/// Writes `(obj text, mtl text)`. The OBJ names `mtl_file`; the MTL names `texture_file`.
pub fn write_obj(parts: &[ExportPart<'_>], mtl_file: &str, texture_file: &str) -> (String, String) {
    let mut obj = String::new();
    let _ = writeln!(
        obj,
        "# HairBrush {} strip hair export",
        env!("CARGO_PKG_VERSION")
    );
    let _ = writeln!(obj, "mtllib {mtl_file}");
    let mut base = 1usize;
    for part in parts {
        let m = part.mesh;
        if m.indices.is_empty() {
            continue;
        }
        let _ = writeln!(obj, "o {}", part.name);
        for p in &m.positions {
            let _ = writeln!(obj, "v {:.6} {:.6} {:.6}", p.x, p.y, p.z);
        }
        let has_uv = m.uvs.len() == m.positions.len();
        for i in 0..m.positions.len() {
            let uv = if has_uv { m.uvs[i] } else { glam::Vec2::ZERO };
            // OBJ's v axis points up the image; ours runs down it (root at the top row).
            let _ = writeln!(obj, "vt {:.6} {:.6}", uv.x, 1.0 - uv.y);
        }
        for n in &m.normals {
            let _ = writeln!(obj, "vn {:.6} {:.6} {:.6}", n.x, n.y, n.z);
        }
        let _ = writeln!(obj, "usemtl {}", part.material.name());
        for tri in m.indices.chunks_exact(3) {
            let [a, b, c] = [tri[0], tri[1], tri[2]].map(|i| i as usize + base);
            let _ = writeln!(obj, "f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}");
        }
        base += m.positions.len();
    }
    let mut mtl = String::new();
    let _ = writeln!(mtl, "# HairBrush materials");
    for kind in [MaterialKind::Hair, MaterialKind::Skin] {
        let _ = writeln!(mtl, "newmtl {}", kind.name());
        match kind {
            MaterialKind::Hair => {
                let _ = writeln!(
                    mtl,
                    "Kd 1.000 1.000 1.000\nKs 0.100 0.100 0.100\nNs 40\nd 1.0\nmap_Kd {texture_file}\nmap_d {texture_file}"
                );
            }
            MaterialKind::Skin => {
                let _ = writeln!(
                    mtl,
                    "Kd 0.800 0.620 0.520\nKs 0.050 0.050 0.050\nNs 10\nd 1.0"
                );
            }
        }
    }
    (obj, mtl)
}
