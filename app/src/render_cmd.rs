//! The `render` command: a style (or a suggestion for guides) rendered to PNG, one view or a turntable.

use crate::render::camera::{Camera, View};
use crate::render::{Renderer, Scene, encode_png};
use anyhow::{Context as _, Result, bail};
use hairbrush_core::db::{Curl, Database};
use hairbrush_core::glam::Vec3;
use hairbrush_core::head::Head;
use hairbrush_core::strip::Strip;
use hairbrush_core::suggest::{Engine, SuggestConfig};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// Style id (see `hairbrush db list`); with `--guides`, the style to force (optional).
    #[arg(long)]
    pub style: Option<String>,
    /// Model: 0 is the base, 1.. the variations.
    #[arg(long, default_value_t = 0)]
    pub variation: usize,
    /// Curliness level 0..=4.
    #[arg(long, default_value_t = 0)]
    pub curl: usize,
    /// front, back, left, right, top or three-quarter.
    #[arg(long, default_value = "three-quarter")]
    pub view: String,
    /// Image width and height in pixels.
    #[arg(long, default_value_t = 768)]
    pub size: u32,
    /// Draw the hair as a transparent suggestion hint with this opacity (0..=1).
    #[arg(long)]
    pub hint_opacity: Option<f32>,
    /// Guides file: draws the guides in green and their suggestion as a hint.
    #[arg(long)]
    pub guides: Option<PathBuf>,
    /// With `--guides`, which classifier picks the suggested style: the shipped strip-pair network
    /// (what `suggest` uses) or the nearest-strip baseline.
    #[arg(long, default_value = "network", value_parser = ["network", "baseline"])]
    pub classifier: String,
    /// Render N views around the head into the directory given by --out.
    #[arg(long)]
    pub turntable: Option<usize>,
    /// Output PNG (or directory with --turntable).
    #[arg(long)]
    pub out: PathBuf,
    /// Database seed.
    #[arg(long, default_value_t = hairbrush_core::db::DEFAULT_SEED)]
    pub seed: u64,
    /// Render strips from a strips file (`import --out FILE.json`) instead of a style.
    #[arg(long)]
    pub strips: Option<PathBuf>,
    /// Render a hair mesh (.obj, e.g. the original cards of an import), drawn solid.
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    /// Head mesh (.obj) instead of the default hm08 head.
    #[arg(long)]
    pub head: Option<PathBuf>,
}

fn bounds(strips: &[&[Strip]], head: &Head) -> (Vec3, Vec3) {
    let frame = head.frame();
    // The head above the neck, and everything drawn.
    let mut lo = frame.center - Vec3::new(1.05, 1.8, 1.1) * frame.radius;
    let mut hi = frame.center + Vec3::new(1.05, 1.1, 1.25) * frame.radius;
    for set in strips {
        for s in *set {
            for p in &s.points {
                lo = lo.min(*p);
                hi = hi.max(*p);
            }
        }
    }
    (lo, hi)
}

/// Runs `render`.
pub fn run(args: &RenderArgs) -> Result<()> {
    if !(16..=4096).contains(&args.size) {
        bail!("--size must be 16..=4096");
    }
    if let Some(a) = args.hint_opacity
        && !(0.0..=1.0).contains(&a)
    {
        bail!("--hint-opacity must be within 0..=1");
    }
    let view = View::parse(&args.view)?;
    let curl = Curl::from_index(args.curl)
        .with_context(|| format!("curl level {} does not exist (0..=4)", args.curl))?;
    let head = crate::import::load_head(args.head.as_deref())?;
    let extra = match &args.mesh {
        Some(path) => Some(read_mesh(path)?),
        None => None,
    };
    let (hair, hint, guides): (Vec<Strip>, Vec<Strip>, Vec<Strip>) =
        if let Some(path) = &args.strips {
            let strips = crate::import::StripsFile::read(path)?;
            (strips, Vec::new(), Vec::new())
        } else if let Some(path) = &args.guides {
            let file = crate::suggest::read_guides(path)?;
            let db = crate::context::World::load(args.seed)?.db;
            let strips = file.strips(&head)?;
            let engine = Engine::new(&head, &db, SuggestConfig::default());
            let classifier = crate::models_cmd::classifier_named(&args.classifier)?;
            let s = engine.suggest(&strips, &[], classifier.as_ref(), args.style.as_deref())?;
            eprintln!("suggested {} ({} strips)", s.style_id, s.strips.len());
            (Vec::new(), s.strips, strips)
        } else if let Some(id) = args.style.as_deref() {
            if !Database::style_ids().iter().any(|s| s == id) {
                bail!("unknown style {id:?}; `hairbrush db list` shows the ids");
            }
            let style = Database::generate_style(&head, args.seed, id)?;
            let strips = style.strips(&head, args.variation, curl)?;
            if args.hint_opacity.is_some() {
                (Vec::new(), strips, Vec::new())
            } else {
                (strips, Vec::new(), Vec::new())
            }
        } else if extra.is_some() {
            (Vec::new(), Vec::new(), Vec::new())
        } else {
            bail!("render needs --style, --guides, --strips or --mesh");
        };
    let renderer = Renderer::new()?;
    let (mut lo, mut hi) = bounds(&[&hair, &hint, &guides], &head);
    if let Some((a, b)) = extra.as_ref().and_then(|m| m.bounds()) {
        lo = lo.min(a);
        hi = hi.max(b);
    }
    let scene = Scene {
        head: Some(head.mesh()),
        extra: extra.as_ref(),
        hair: &hair,
        hint: &hint,
        hint_opacity: args.hint_opacity.unwrap_or(0.45),
        guides: &guides,
        hair_tint: [1.0, 1.0, 1.0],
    };
    let camera = Camera::framing(lo, hi, view.direction(), &head.frame());
    match args.turntable {
        None => {
            let t0 = Instant::now();
            let pixels = renderer.render(&scene, &camera, args.size, args.size)?;
            write_png(&args.out, &pixels, args.size)?;
            eprintln!(
                "rendered {} in {:.1} ms on {}",
                args.out.display(),
                t0.elapsed().as_secs_f64() * 1e3,
                renderer.adapter_description()
            );
        }
        Some(n) => {
            if !(1..=360).contains(&n) {
                bail!("--turntable must be 1..=360 views");
            }
            std::fs::create_dir_all(&args.out)
                .with_context(|| format!("creating {}", args.out.display()))?;
            let mut frame_ms = Vec::with_capacity(n);
            for k in 0..n {
                let cam = camera.orbit(k as f32 / n as f32 * std::f32::consts::TAU);
                let t0 = Instant::now();
                let pixels = renderer.render(&scene, &cam, args.size, args.size)?;
                frame_ms.push(t0.elapsed().as_secs_f64() * 1e3);
                write_png(
                    &args.out.join(format!("view-{k:03}.png")),
                    &pixels,
                    args.size,
                )?;
            }
            frame_ms.sort_by(f64::total_cmp);
            eprintln!(
                "rendered {n} views into {}: median {:.1} ms per frame (min {:.1}, max {:.1}) at {}x{} on {}",
                args.out.display(),
                frame_ms[n / 2],
                frame_ms[0],
                frame_ms[n - 1],
                args.size,
                args.size,
                renderer.adapter_description()
            );
        }
    }
    Ok(())
}

/// An OBJ mesh (all faces, fan-triangulated) with flat-shaded normals.
fn read_mesh(path: &Path) -> Result<hairbrush_core::mesh::Mesh> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let obj = hairbrush_core::obj::ObjMesh::parse(&bytes)
        .with_context(|| format!("{}: not a valid OBJ", path.display()))?;
    let mut mesh = hairbrush_core::mesh::Mesh {
        positions: obj.positions.clone(),
        normals: Vec::new(),
        uvs: Vec::new(),
        indices: obj.triangles(None).into_iter().flatten().collect(),
    };
    mesh.recompute_normals();
    Ok(mesh)
}

fn write_png(path: &Path, pixels: &[u8], size: u32) -> Result<()> {
    if path.extension().and_then(|e| e.to_str()) != Some("png") && path.extension().is_some() {
        bail!(
            "unsupported output {}: use a .png file name",
            path.display()
        );
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(path, encode_png(pixels, size, size)?)
        .with_context(|| format!("writing {}", path.display()))
}
