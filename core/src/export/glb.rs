//! glTF 2.0 binary (.glb) writer: one node and mesh per part, positions, normals, texture coordinates
//! and 32-bit indices, the hair material with the alpha texture embedded as PNG, a skin material.

use super::{ExportPart, MaterialKind};
use crate::error::{CoreError, Result};
use serde_json::{Value, json};

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_INT: u32 = 5125;

struct Builder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Builder {
    fn align(&mut self) {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
    }

    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        self.align();
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        let mut v = json!({"buffer": 0, "byteOffset": offset, "byteLength": bytes.len()});
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.views.push(v);
        self.views.len() - 1
    }

    fn floats(&mut self, data: &[f32], components: usize, with_bounds: bool) -> usize {
        let bytes: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
        let view = self.view(&bytes, Some(ARRAY_BUFFER));
        let kind = match components {
            2 => "VEC2",
            3 => "VEC3",
            _ => "SCALAR",
        };
        let mut a = json!({"bufferView": view, "componentType": FLOAT, "count": data.len() / components, "type": kind});
        if with_bounds {
            let mut lo = vec![f32::INFINITY; components];
            let mut hi = vec![f32::NEG_INFINITY; components];
            for chunk in data.chunks_exact(components) {
                for c in 0..components {
                    lo[c] = lo[c].min(chunk[c]);
                    hi[c] = hi[c].max(chunk[c]);
                }
            }
            a["min"] = json!(lo.iter().map(|&x| f64::from(x)).collect::<Vec<_>>());
            a["max"] = json!(hi.iter().map(|&x| f64::from(x)).collect::<Vec<_>>());
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    fn indices(&mut self, data: &[u32]) -> usize {
        let bytes: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
        let view = self.view(&bytes, Some(ELEMENT_ARRAY_BUFFER));
        self.accessors
            .push(json!({"bufferView": view, "componentType": UNSIGNED_INT, "count": data.len(), "type": "SCALAR"}));
        self.accessors.len() - 1
    }
}

/// Writes parts as a .glb. Empty parts are skipped; at least one part must have triangles.
pub fn write_glb(parts: &[ExportPart<'_>], hair_png: &[u8]) -> Result<Vec<u8>> {
    let mut b = Builder {
        bin: Vec::new(),
        views: Vec::new(),
        accessors: Vec::new(),
    };
    let mut meshes = Vec::new();
    let mut nodes = Vec::new();
    let mut uses_hair = false;
    for part in parts {
        let m = part.mesh;
        if m.indices.is_empty() || m.positions.is_empty() {
            continue;
        }
        if m.normals.len() != m.positions.len() || m.indices.len() % 3 != 0 {
            return Err(CoreError::Export(format!(
                "part {} has inconsistent attribute counts",
                part.name
            )));
        }
        if let Some(bad) = m.indices.iter().find(|&&i| i as usize >= m.positions.len()) {
            return Err(CoreError::Export(format!(
                "part {} has index {bad} past its vertices",
                part.name
            )));
        }
        let pos: Vec<f32> = m.positions.iter().flat_map(|p| p.to_array()).collect();
        if pos.iter().any(|x| !x.is_finite()) {
            return Err(CoreError::Export(format!(
                "part {} has non-finite positions",
                part.name
            )));
        }
        let nrm: Vec<f32> = m.normals.iter().flat_map(|n| n.to_array()).collect();
        let position = b.floats(&pos, 3, true);
        let normal = b.floats(&nrm, 3, false);
        let mut attributes = json!({"POSITION": position, "NORMAL": normal});
        let material = match part.material {
            MaterialKind::Hair => {
                uses_hair = true;
                let uv: Vec<f32> = m.uvs.iter().flat_map(|t| t.to_array()).collect();
                if uv.len() / 2 != m.positions.len() {
                    return Err(CoreError::Export(format!(
                        "part {} lacks texture coordinates",
                        part.name
                    )));
                }
                attributes["TEXCOORD_0"] = json!(b.floats(&uv, 2, false));
                0
            }
            MaterialKind::Skin => 1,
        };
        let indices = b.indices(&m.indices);
        meshes.push(json!({"name": part.name, "primitives": [{"attributes": attributes, "indices": indices, "material": material, "mode": 4}]}));
        nodes.push(json!({"name": part.name, "mesh": meshes.len() - 1}));
    }
    if meshes.is_empty() {
        return Err(CoreError::Export(
            "nothing to export: every part is empty".into(),
        ));
    }
    let mut doc = json!({
        "asset": {"version": "2.0", "generator": concat!("HairBrush ", env!("CARGO_PKG_VERSION"))},
        "scene": 0,
        "scenes": [{"name": "hairbrush", "nodes": (0..nodes.len()).collect::<Vec<_>>()}],
        "nodes": nodes,
        "meshes": meshes,
        "materials": [
            {"name": "hair", "doubleSided": true, "alphaMode": "MASK", "alphaCutoff": 0.3,
             "pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.55}},
            {"name": "skin", "pbrMetallicRoughness": {"baseColorFactor": [0.80, 0.62, 0.52, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.7}}
        ],
    });
    if uses_hair {
        let image_view = b.view(hair_png, None);
        doc["images"] =
            json!([{"name": "hair", "bufferView": image_view, "mimeType": "image/png"}]);
        doc["samplers"] =
            json!([{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}]);
        doc["textures"] = json!([{"sampler": 0, "source": 0}]);
        doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] = json!({"index": 0});
    }
    b.align();
    doc["buffers"] = json!([{"byteLength": b.bin.len()}]);
    doc["bufferViews"] = Value::Array(b.views);
    doc["accessors"] = Value::Array(b.accessors);
    let mut json_bytes = serde_json::to_vec(&doc).map_err(|e| CoreError::Export(e.to_string()))?;
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    let total = 12 + 8 + json_bytes.len() + 8 + b.bin.len();
    let total32 = u32::try_from(total)
        .map_err(|_| CoreError::Export(format!("glb of {total} bytes exceeds 4 GiB")))?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total32.to_le_bytes());
    out.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json_bytes);
    out.extend_from_slice(&(b.bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&b.bin);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Mesh;
    use glam::{Vec2, Vec3};

    #[test]
    fn header_and_chunks_are_well_formed() {
        let mesh = Mesh {
            positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y],
            normals: vec![Vec3::Z; 3],
            uvs: vec![Vec2::ZERO, Vec2::X, Vec2::Y],
            indices: vec![0, 1, 2],
        };
        let parts = [ExportPart {
            name: "hair",
            mesh: &mesh,
            material: MaterialKind::Hair,
        }];
        let glb = write_glb(&parts, b"\x89PNG fake").expect("writes");
        assert_eq!(&glb[0..4], b"glTF");
        let total = u32::from_le_bytes([glb[8], glb[9], glb[10], glb[11]]) as usize;
        assert_eq!(total, glb.len());
        let json_len = u32::from_le_bytes([glb[12], glb[13], glb[14], glb[15]]) as usize;
        let doc: Value = serde_json::from_slice(&glb[20..20 + json_len]).expect("json chunk");
        assert_eq!(doc["accessors"][0]["max"], json!([1.0, 1.0, 0.0]));
        let empty = Mesh::default();
        let parts = [ExportPart {
            name: "none",
            mesh: &empty,
            material: MaterialKind::Skin,
        }];
        assert!(write_glb(&parts, b"").is_err());
    }
}
