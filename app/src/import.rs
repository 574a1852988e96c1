//! The `import` command and the strand-file readers: hair-card OBJ meshes and TressFX 4 `.tfx`, Cem
//! Yuksel `.hair` and USC-HairSalon `.data` grooms become strips (`hairbrush_core::import`). Strand
//! files are streamed through a buffered reader, each value read once; errors name the file and the
//! byte offset.

use anyhow::{Context as _, Result, bail};
use hairbrush_core::db::Layer;
use hairbrush_core::glam::Vec3;
use hairbrush_core::head::{Head, HeadOptions};
use hairbrush_core::import::cards::{CardOptions, cards_to_strips};
use hairbrush_core::import::metrics::{
    Primitive, mesh_primitives, polyline_primitives, round_trip,
};
use hairbrush_core::import::strands::{StrandOptions, strands_to_strips};
use hairbrush_core::import::{Imported, strip_with_normals};
use hairbrush_core::mesh::mesh_strips;
use hairbrush_core::obj::ObjMesh;
use hairbrush_core::strip::{N_SAMPLES, Strip};
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Largest strand file accepted (bytes) and largest total of points.
pub const MAX_STRAND_FILE_BYTES: u64 = 4 << 30;
/// Largest number of points in a groom.
pub const MAX_POINTS: u64 = 200_000_000;

/// Arguments of `import`.
#[derive(Debug, clap::Args)]
pub struct ImportArgs {
    /// Hair cards (.obj with texture coordinates) or strands (.tfx, .hair, .data).
    #[arg(long = "in")]
    pub input: PathBuf,
    /// The head the hair was made on (.obj); the default hm08 head when left out.
    #[arg(long)]
    pub head: Option<PathBuf>,
    /// The strips: .glb or .obj (meshes) or .json (strips, for `render --strips`).
    #[arg(long)]
    pub out: PathBuf,
    /// Print one JSON line.
    #[arg(long)]
    pub json: bool,
    /// Wisp radius for strands, relative to the cranium radius.
    #[arg(long, default_value_t = StrandOptions::default().wisp_radius_relative)]
    pub wisp_radius: f32,
}

/// Byte reader that knows its offset, for errors that say where a file went wrong.
struct Source<R> {
    inner: R,
    offset: u64,
    name: String,
}

impl<R: Read> Source<R> {
    fn bytes<const N: usize>(&mut self, what: &str) -> Result<[u8; N]> {
        let mut buf = [0u8; N];
        self.inner.read_exact(&mut buf).map_err(|e| {
            anyhow::anyhow!(
                "{}: truncated or unreadable at byte offset {} reading {what}: {e}",
                self.name,
                self.offset
            )
        })?;
        self.offset += N as u64;
        Ok(buf)
    }

    fn u32(&mut self, what: &str) -> Result<u32> {
        Ok(u32::from_le_bytes(self.bytes::<4>(what)?))
    }

    fn i32(&mut self, what: &str) -> Result<i32> {
        Ok(i32::from_le_bytes(self.bytes::<4>(what)?))
    }

    fn u16(&mut self, what: &str) -> Result<u16> {
        Ok(u16::from_le_bytes(self.bytes::<2>(what)?))
    }

    fn f32(&mut self, what: &str) -> Result<f32> {
        Ok(f32::from_le_bytes(self.bytes::<4>(what)?))
    }

    fn point(&mut self, what: &str) -> Result<Vec3> {
        let at = self.offset;
        let p = Vec3::new(self.f32(what)?, self.f32(what)?, self.f32(what)?);
        if !p.is_finite() {
            bail!(
                "{}: non-finite coordinates {p:?} at byte offset {at} ({what})",
                self.name
            );
        }
        Ok(p)
    }

    fn skip_to(&mut self, target: u64, what: &str) -> Result<()> {
        if target < self.offset {
            bail!(
                "{}: {what} at byte offset {target} overlaps the header (which ends at {})",
                self.name,
                self.offset
            );
        }
        let n = target - self.offset;
        let copied = std::io::copy(&mut (&mut self.inner).take(n), &mut std::io::sink())
            .with_context(|| format!("{}: reading up to byte offset {target}", self.name))?;
        self.offset += copied;
        if copied != n {
            bail!(
                "{}: truncated at byte offset {} before {what} at {target}",
                self.name,
                self.offset
            );
        }
        Ok(())
    }

    fn error(&self, message: impl std::fmt::Display) -> anyhow::Error {
        anyhow::anyhow!("{}: {message} (at byte offset {})", self.name, self.offset)
    }
}

fn check_points(total: u64, source: &Source<impl Read>) -> Result<()> {
    if total > MAX_POINTS {
        return Err(source.error(format!("{total} points exceed the limit of {MAX_POINTS}")));
    }
    Ok(())
}

/// TressFX 4: a 160-byte header (f32 version, u32 strand count, u32 vertices per strand, u32
/// offsets of positions / strand UVs / vertex UVs / thickness / colour, 32 reserved u32), then float4
/// positions (w = movability) at their offset.
pub fn read_tfx(reader: impl Read, name: &str) -> Result<Vec<Vec<Vec3>>> {
    let mut s = Source {
        inner: reader,
        offset: 0,
        name: name.to_string(),
    };
    let version = s.f32("the version")?;
    let n_strands = s.u32("the strand count")?;
    let per_strand = s.u32("the vertices per strand")?;
    let positions_at = s.u32("the position offset")?;
    for what in [
        "strand UV offset",
        "vertex UV offset",
        "thickness offset",
        "colour offset",
    ] {
        s.u32(what)?;
    }
    for _ in 0..32 {
        s.u32("the reserved header words")?;
    }
    if !version.is_finite() || !(1.0..=10.0).contains(&version) {
        return Err(s.error(format!("version {version} is not a TressFX version")));
    }
    if n_strands == 0 || per_strand < 2 {
        return Err(s.error(format!(
            "{n_strands} strands of {per_strand} vertices: need at least one strand of two"
        )));
    }
    check_points(u64::from(n_strands) * u64::from(per_strand), &s)?;
    if positions_at == 0 {
        return Err(s.error("the file has no positions (offset 0)"));
    }
    s.skip_to(u64::from(positions_at), "the positions")?;
    // Capacities are capped: a header may promise more than the file holds.
    let mut strands = Vec::with_capacity((n_strands as usize).min(1 << 16));
    for k in 0..n_strands {
        let mut strand = Vec::with_capacity((per_strand as usize).min(1 << 12));
        for v in 0..per_strand {
            strand.push(s.point(&format!("strand {k} vertex {v}"))?);
            s.f32("a movability")?;
        }
        strands.push(strand);
    }
    Ok(strands)
}

/// Cem Yuksel's `.hair`: a 128-byte header ("HAIR", u32 hair count, u32 point count, u32 array
/// bits, u32 default segments, f32 default thickness, f32 default transparency, f32×3 default
/// colour, 88 bytes of text), then optional arrays: segments (u16 per hair), points (f32×3), ….
pub fn read_hair(reader: impl Read, name: &str) -> Result<Vec<Vec<Vec3>>> {
    let mut s = Source {
        inner: reader,
        offset: 0,
        name: name.to_string(),
    };
    let magic = s.bytes::<4>("the signature")?;
    if &magic != b"HAIR" {
        return Err(s.error(format!("signature {magic:?} is not \"HAIR\"")));
    }
    let n_hairs = s.u32("the hair count")?;
    let n_points = s.u32("the point count")?;
    let bits = s.u32("the array bits")?;
    let default_segments = s.u32("the default segment count")?;
    s.bytes::<{ 128 - 20 }>("the rest of the header")?;
    check_points(u64::from(n_points), &s)?;
    if bits & 2 == 0 {
        return Err(s.error("the file has no point array (bit 1 of the array bits is clear)"));
    }
    if n_hairs > n_points {
        return Err(s.error(format!(
            "{n_hairs} hairs cannot share {n_points} points (each hair has at least one)"
        )));
    }
    let segments: Vec<u32> = if bits & 1 != 0 {
        (0..n_hairs)
            .map(|h| {
                s.u16(&format!("the segment count of hair {h}"))
                    .map(u32::from)
            })
            .collect::<Result<_>>()?
    } else {
        vec![default_segments; n_hairs as usize]
    };
    let total: u64 = segments.iter().map(|&n| u64::from(n) + 1).sum();
    if total != u64::from(n_points) {
        return Err(s.error(format!(
            "the hairs' segments need {total} points but the header says {n_points}"
        )));
    }
    let mut strands = Vec::with_capacity((n_hairs as usize).min(1 << 16));
    for (h, n) in segments.iter().enumerate() {
        let strand = (0..=*n)
            .map(|v| s.point(&format!("hair {h} point {v}")))
            .collect::<Result<Vec<_>>>()?;
        strands.push(strand);
    }
    Ok(strands)
}

/// USC-HairSalon `.data`: i32 strand count, then per strand an i32 point count and that many f32
/// triples, little-endian. Strands of one point (bare scalp) are kept; the importer skips them.
pub fn read_data(reader: impl Read, name: &str) -> Result<Vec<Vec<Vec3>>> {
    let mut s = Source {
        inner: reader,
        offset: 0,
        name: name.to_string(),
    };
    let n_strands = s.i32("the strand count")?;
    if n_strands < 0 {
        return Err(s.error(format!("negative strand count {n_strands}")));
    }
    check_points(n_strands as u64, &s)?;
    let mut strands = Vec::with_capacity((n_strands as usize).min(1 << 20));
    let mut total = 0u64;
    for k in 0..n_strands {
        let n = s.i32(&format!("the point count of strand {k}"))?;
        if n < 0 {
            return Err(s.error(format!("strand {k} has a negative point count {n}")));
        }
        total += n as u64;
        check_points(total, &s)?;
        let strand = (0..n)
            .map(|v| s.point(&format!("strand {k} point {v}")))
            .collect::<Result<Vec<_>>>()?;
        strands.push(strand);
    }
    let mut rest = [0u8; 1];
    if s.inner.read(&mut rest).unwrap_or(0) != 0 {
        return Err(s.error("unexpected bytes after the last strand"));
    }
    Ok(strands)
}

/// Reads a strand file by extension.
pub fn read_strands(path: &Path) -> Result<Vec<Vec<Vec3>>> {
    let name = path.display().to_string();
    let file = File::open(path).with_context(|| format!("opening {name}"))?;
    let size = file.metadata().map(|m| m.len()).unwrap_or(0);
    if size > MAX_STRAND_FILE_BYTES {
        bail!("{name}: {size} bytes exceed the limit of {MAX_STRAND_FILE_BYTES}");
    }
    let reader = BufReader::with_capacity(1 << 20, file);
    match extension(path).as_str() {
        "tfx" => read_tfx(reader, &name),
        "hair" => read_hair(reader, &name),
        "data" => read_data(reader, &name),
        other => bail!("{name}: unknown strand format {other:?} (use .tfx, .hair or .data)"),
    }
}

fn extension(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

/// One strip in a strips file.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StripRecord {
    /// The samples, root first.
    pub points: Vec<[f32; 3]>,
    /// Width per sample.
    pub widths: Vec<f32>,
    /// Surface normal per sample.
    pub normals: Vec<[f32; 3]>,
    /// Cross curvature.
    pub curvature: f32,
    /// "outer" or "inner".
    pub layer: Layer,
}

/// A strips file (`import --out FILE.json`, `render --strips FILE.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StripsFile {
    /// Always "hairbrush-strips".
    pub format: String,
    /// Format version (1).
    pub version: u32,
    /// The strips.
    pub strips: Vec<StripRecord>,
}

impl StripsFile {
    /// The records of imported strips.
    pub fn of(imported: &Imported) -> Self {
        Self {
            format: "hairbrush-strips".into(),
            version: 1,
            strips: imported
                .strips
                .iter()
                .zip(&imported.layers)
                .map(|(s, l)| StripRecord {
                    points: s.points.iter().map(|p| p.to_array()).collect(),
                    widths: s.widths.to_vec(),
                    normals: s.frames.iter().map(|f| f.n.to_array()).collect(),
                    curvature: s.curvature,
                    layer: *l,
                })
                .collect(),
        }
    }

    /// Reads and checks a strips file.
    pub fn read(path: &Path) -> Result<Vec<Strip>> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let file: StripsFile = serde_json::from_slice(&bytes)
            .with_context(|| format!("{} is not a strips file", path.display()))?;
        if file.format != "hairbrush-strips" || file.version != 1 {
            bail!(
                "{}: format {:?} version {} is not hairbrush-strips version 1",
                path.display(),
                file.format,
                file.version
            );
        }
        file.strips
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let n = N_SAMPLES;
                if r.points.len() != n || r.widths.len() != n || r.normals.len() != n {
                    bail!("{}: strip {i} does not have {n} samples", path.display());
                }
                let finite = r
                    .points
                    .iter()
                    .chain(&r.normals)
                    .flatten()
                    .all(|v| v.is_finite())
                    && r.widths
                        .iter()
                        .all(|w| w.is_finite() && (0.0..=10.0).contains(w))
                    && (0.0..=1.0).contains(&r.curvature);
                if !finite {
                    bail!(
                        "{}: strip {i} has non-finite or out-of-range values",
                        path.display()
                    );
                }
                let points = std::array::from_fn(|k| Vec3::from(r.points[k]));
                let widths = std::array::from_fn(|k| r.widths[k]);
                let normals = std::array::from_fn(|k| Vec3::from(r.normals[k]));
                Ok(strip_with_normals(points, widths, &normals, r.curvature))
            })
            .collect()
    }
}

/// Loads a head: the default hm08, or an OBJ (its cranium fitted as a sphere).
pub fn load_head(path: Option<&Path>) -> Result<Head> {
    match path {
        None => crate::context::load_head(crate::context::DbCache::from_env().as_ref()),
        Some(p) => {
            let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
            Head::from_obj(&bytes, &HeadOptions::default())
                .with_context(|| format!("{}: not a usable head mesh", p.display()))
        }
    }
}

/// Runs `import`.
pub fn run(args: &ImportArgs) -> Result<()> {
    if !(args.wisp_radius.is_finite() && (0.001..=1.0).contains(&args.wisp_radius)) {
        bail!("--wisp-radius must be within 0.001..=1");
    }
    let out_ext = extension(&args.out);
    if !["glb", "obj", "json"].contains(&out_ext.as_str()) {
        bail!(
            "unsupported output {}: use .glb, .obj or .json",
            args.out.display()
        );
    }
    let head = load_head(args.head.as_deref())?;
    let t0 = Instant::now();
    let name = args.input.display().to_string();
    let format = extension(&args.input);
    let (imported, original, n_input): (Imported, Vec<Primitive>, usize) = match format.as_str() {
        "obj" => {
            let bytes = std::fs::read(&args.input).with_context(|| format!("reading {name}"))?;
            let mesh =
                ObjMesh::parse(&bytes).with_context(|| format!("{name}: not a valid OBJ"))?;
            let cards = cards_to_strips(&mesh, &head, &CardOptions::default())
                .with_context(|| format!("{name}: importing hair cards"))?;
            let original = mesh
                .triangles(None)
                .iter()
                .map(|t| Primitive::Triangle(t.map(|i| mesh.positions[i as usize])))
                .collect();
            (cards.imported, original, mesh.faces.len())
        }
        "tfx" | "hair" | "data" => {
            let strands = read_strands(&args.input)?;
            let options = StrandOptions {
                wisp_radius_relative: args.wisp_radius,
                ..StrandOptions::default()
            };
            let imported = strands_to_strips(&strands, &head, &options)
                .with_context(|| format!("{name}: importing strands"))?;
            (imported, polyline_primitives(&strands), strands.len())
        }
        other => bail!("{name}: unknown input format {other:?} (use .obj, .tfx, .hair or .data)"),
    };
    let import_ms = t0.elapsed().as_secs_f64() * 1e3;
    let radius = head.frame().radius;
    let mesh = mesh_strips(&imported.strips, 3)?;
    let t1 = Instant::now();
    let rt = round_trip(
        &original,
        &mesh_primitives(&mesh),
        radius,
        0.02 * radius,
        40_000,
    );
    let metrics_ms = t1.elapsed().as_secs_f64() * 1e3;
    match out_ext.as_str() {
        "json" => {
            if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)?;
            }
            std::fs::write(&args.out, serde_json::to_vec(&StripsFile::of(&imported))?)
                .with_context(|| format!("writing {}", args.out.display()))?;
        }
        _ => {
            crate::export::write_meshes(&args.out, &mesh, None)?;
        }
    }
    let report = json!({
        "n_strips": imported.strips.len(),
        "n_outer": imported.n_outer(),
        "chamfer": rt.chamfer,
        "coverage": rt.coverage,
        "ms": import_ms,
        "metrics_ms": metrics_ms,
        "input": name,
        "format": format,
        "n_input": n_input,
        "skipped": imported.skipped,
        "original_to_strips": rt.original_to_rebuilt,
        "strips_to_original": rt.rebuilt_to_original,
        "coverage_tolerance": 0.02,
        "head_radius": radius,
    });
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "{name}: {} strips ({} outer), chamfer {:.4} head radii, coverage {:.1} %, {:.0} ms → {}",
            imported.strips.len(),
            imported.n_outer(),
            rt.chamfer,
            rt.coverage * 100.0,
            import_ms,
            args.out.display()
        );
    }
    Ok(())
}
