//! Export formats, as bytes: glTF 2.0 binary (.glb) and Wavefront OBJ (+ .mtl), and the procedural
//! alpha hair texture both embed or reference.

pub mod glb;
pub mod obj;
pub mod texture;

use crate::mesh::Mesh;

/// Which material a part gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MaterialKind {
    /// The alpha-textured, double-sided hair material.
    Hair,
    /// An opaque skin material for the head.
    Skin,
}

impl MaterialKind {
    /// Material name in files.
    pub fn name(self) -> &'static str {
        match self {
            MaterialKind::Hair => "hair",
            MaterialKind::Skin => "skin",
        }
    }
}

/// One named mesh to export.
#[derive(Debug, Clone, Copy)]
pub struct ExportPart<'a> {
    /// Node and object name.
    pub name: &'a str,
    /// Geometry.
    pub mesh: &'a Mesh,
    /// Material.
    pub material: MaterialKind,
}
