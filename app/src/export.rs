//! Writing a style (or any strips) to .glb or .obj files.

use anyhow::{Context as _, Result, bail};
use hairbrush_core::db::{Curl, Style};
use hairbrush_core::export::{
    ExportPart, MaterialKind, glb::write_glb, obj::write_obj, texture::default_hair_png,
};
use hairbrush_core::head::Head;
use hairbrush_core::mesh::{Mesh, mesh_strips};
use std::path::{Path, PathBuf};

/// Vertices across each strip in exported meshes.
pub const EXPORT_CROSS_VERTICES: usize = 5;

/// Output formats, chosen by file extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// glTF 2.0 binary.
    Glb,
    /// Wavefront OBJ with an MTL and a PNG texture beside it.
    Obj,
}

impl Format {
    /// The format of a path, by its extension.
    pub fn of(path: &Path) -> Result<Self> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("glb") => Ok(Format::Glb),
            Some("obj") => Ok(Format::Obj),
            _ => bail!(
                "unsupported output {}: use a .glb or .obj file name",
                path.display()
            ),
        }
    }
}

/// The hair mesh of one model of a style.
pub fn style_mesh(head: &Head, style: &Style, variation: usize, curl: Curl) -> Result<Mesh> {
    let strips = style.strips(head, variation, curl)?;
    Ok(mesh_strips(&strips, EXPORT_CROSS_VERTICES)?)
}

/// Writes hair (and optionally the head) to `out`; returns the files written.
pub fn write_meshes(out: &Path, hair: &Mesh, head: Option<&Mesh>) -> Result<Vec<PathBuf>> {
    let mut parts = vec![ExportPart {
        name: "hair",
        mesh: hair,
        material: MaterialKind::Hair,
    }];
    if let Some(h) = head {
        parts.push(ExportPart {
            name: "head",
            mesh: h,
            material: MaterialKind::Skin,
        });
    }
    let png = default_hair_png()?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    match Format::of(out)? {
        Format::Glb => {
            let bytes = write_glb(&parts, &png)?;
            std::fs::write(out, bytes).with_context(|| format!("writing {}", out.display()))?;
            Ok(vec![out.to_path_buf()])
        }
        Format::Obj => {
            let stem = out.file_stem().and_then(|s| s.to_str()).unwrap_or("hair");
            let mtl_path = out.with_extension("mtl");
            let tex_path = out.with_file_name(format!("{stem}_hair.png"));
            let mtl_name = mtl_path
                .file_name()
                .and_then(|s| s.to_str())
                .unwrap_or("hair.mtl")
                .to_string();
            let tex_name = tex_path
                .file_name()
                .and_then(|s| s.to_str())
                .unwrap_or("hair.png")
                .to_string();
            let (obj, mtl) = write_obj(&parts, &mtl_name, &tex_name);
            std::fs::write(out, obj).with_context(|| format!("writing {}", out.display()))?;
            std::fs::write(&mtl_path, mtl)
                .with_context(|| format!("writing {}", mtl_path.display()))?;
            std::fs::write(&tex_path, png)
                .with_context(|| format!("writing {}", tex_path.display()))?;
            Ok(vec![out.to_path_buf(), mtl_path, tex_path])
        }
    }
}
