//! The `suggest` and `bench suggest` commands: guides file in, fitted hairstyle out.

use crate::export::write_meshes;
use anyhow::{Context as _, Result};
use hairbrush_core::brush::GuidesFile;
use hairbrush_core::db::{Database, scalp};
use hairbrush_core::head::Head;
use hairbrush_core::rng::SplitMix64;
use hairbrush_core::strip::Strip;
use hairbrush_core::suggest::{Engine, StyleClassifier, SuggestConfig};
use serde_json::json;
use std::path::Path;
use std::time::Instant;

/// Largest guides file read, in bytes.
pub const MAX_GUIDES_BYTES: u64 = 64 * 1024 * 1024;

/// Reads and parses a guides file, with errors that name it.
pub fn read_guides(path: &Path) -> Result<GuidesFile> {
    let size = std::fs::metadata(path)
        .with_context(|| format!("reading {}", path.display()))?
        .len();
    if size > MAX_GUIDES_BYTES {
        anyhow::bail!(
            "{} is {size} bytes; guides files are limited to {MAX_GUIDES_BYTES}",
            path.display()
        );
    }
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    GuidesFile::from_json(&bytes).with_context(|| format!("parsing {}", path.display()))
}

/// Runs one suggestion and prints its JSON summary.
pub fn run_suggest(
    world: &crate::context::World,
    guides: &GuidesFile,
    style: Option<&str>,
    out: Option<&Path>,
    as_json: bool,
    classifier: &dyn StyleClassifier,
) -> Result<()> {
    let engine = world.engine(SuggestConfig::default());
    let t0 = Instant::now();
    let strips = guides.strips(&world.head)?;
    let suggestion = engine.suggest(&strips, &[], classifier, style)?;
    let mesh = suggestion.mesh(engine.config.n_cross)?;
    let latency_us = t0.elapsed().as_secs_f64() * 1e6;
    let top5: Vec<&str> = suggestion
        .ranking
        .iter()
        .take(5)
        .map(|s| world.db.styles[s.style].id.as_str())
        .collect();
    let summary = json!({
        "style": suggestion.style_id,
        "top5": top5,
        "n_strips": suggestion.strips.len(),
        "guide_fit": suggestion.guide_fit,
        "default_fit": suggestion.default_fit,
        "inside_head": suggestion.inside_head,
        "latency_us": latency_us,
        "n_guides": strips.len(),
        "removed_by_merge": suggestion.removed_by_merge,
        "classifier": suggestion.classifier,
        // Which engine arithmetic made it (what an accept records; see `ENGINE_VERSION`).
        "engine_version": hairbrush_core::suggest::ENGINE_VERSION,
        "mesh_hash": mesh.digest_hex(),
        // How each guide was fitted: the strip of the style it matched, that strip's closest
        // model and d_SM to it, and the fitted scales (t of the displacements, s of the mean
        // shape; the blend weights sum to 1).
        "key_fits": suggestion.key_fits.iter().map(|k| json!({
            "guide": k.guide,
            "strip": k.strip,
            "model": k.model,
            "match_distance": k.match_distance,
            "t": k.coefficients.t,
            "s": k.coefficients.s,
        })).collect::<Vec<_>>(),
    });
    if let Some(out) = out {
        let export = hairbrush_core::mesh::mesh_strips(
            &suggestion.strips,
            crate::export::EXPORT_CROSS_VERTICES,
        )?;
        write_meshes(out, &export, None)?;
    }
    if as_json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    }
    Ok(())
}

/// Guides for benchmarks: `k` outer strips of model 3 of a style, spread over its clusters, jittered.
pub fn bench_guides(style: &hairbrush_core::db::Style, k: usize, seed: u64) -> Vec<Strip> {
    let mut rng = SplitMix64::new(seed);
    let outer: Vec<usize> = (0..style.n_strips())
        .filter(|&i| style.strips[i].layer == hairbrush_core::db::Layer::Outer)
        .collect();
    let model = 3.min(style.models.len() - 1);
    (0..k)
        .map(|g| {
            let i = outer[(g * outer.len()) / k.max(1) % outer.len()];
            let mut axis = style.models[model][i];
            for p in axis.iter_mut().skip(1) {
                *p += hairbrush_core::glam::Vec3::new(
                    rng.range(-0.01, 0.01),
                    rng.range(-0.01, 0.01),
                    rng.range(-0.01, 0.01),
                );
            }
            Strip::from_axis(axis, style.strips[i].style, style.strips[i].root_normal)
        })
        .collect()
}

/// What `bench suggest` measures.
#[derive(Debug, Clone, Copy)]
pub struct BenchSpec {
    /// Strips in the fitted style.
    pub n_strips: usize,
    /// Guide strips.
    pub n_guides: usize,
    /// Timed runs.
    pub runs: usize,
    /// Whether accepted hair (every other strip of another style) is merged with.
    pub with_accepted: bool,
}

/// How fast this core runs right now, for reading a benchmark's times: these shared 2-core hosts
/// swing by 2–3× within minutes (the other tenants), and two figures tell a slow spell from a
/// slower build. `mul_chain_ns`: one step of a chain of dependent 64-bit multiply-adds (the
/// clock: four cycles, 1.3 ns at 3 GHz). `chase_8mib_ns`: one step of a random cyclic pointer chase
/// through 8 MiB (the memory a suggestion's working set lives in: the last-level cache when the
/// host is calm, main memory when it is not).
pub fn host_probe() -> serde_json::Value {
    const STEPS: u64 = 20_000_000;
    let t0 = Instant::now();
    // Squaring, so that the compiler cannot fold several steps into one as it can an affine map.
    let mut x = std::hint::black_box(3u64);
    let c = std::hint::black_box(1_442_695_040_888_963_407u64);
    for _ in 0..STEPS {
        x = x.wrapping_mul(x).wrapping_add(c);
    }
    std::hint::black_box(x);
    let mul_chain_ns = t0.elapsed().as_secs_f64() * 1e9 / STEPS as f64;
    // One cycle through every slot (Sattolo's shuffle), so that the chase visits them all.
    let n = (8 << 20) / size_of::<u32>();
    let mut next: Vec<u32> = (0..n as u32).collect();
    let mut rng = SplitMix64::new(7);
    for i in (1..n).rev() {
        let j = rng.below(i);
        next.swap(i, j);
    }
    const CHASE: usize = 1_000_000;
    let t0 = Instant::now();
    let mut p = std::hint::black_box(0usize);
    for _ in 0..CHASE {
        p = next.get(p).map_or(0, |&q| q as usize);
    }
    std::hint::black_box(p);
    let chase_8mib_ns = t0.elapsed().as_secs_f64() * 1e9 / CHASE as f64;
    json!({"mul_chain_ns": mul_chain_ns, "chase_8mib_ns": chase_8mib_ns})
}

/// `bench suggest`: the whole suggestion (classification over the database, matching, fitting,
/// propagation, deformation, merging, collision, meshes) for a style of `n_strips` strips. The
/// meshes are timed as [`Engine::strip_mesh`] makes them (the topology shared between
/// suggestions); `stages_p50_us.full_mesh` times them written out in full.
pub fn run_bench(
    head: &Head,
    db: &Database,
    bench: &BenchSpec,
    classifier: &dyn StyleClassifier,
) -> Result<serde_json::Value> {
    let BenchSpec {
        n_strips,
        n_guides,
        runs,
        with_accepted,
    } = *bench;
    let spec = scalp::specs()
        .into_iter()
        .find(|s| s.id == "medium-left")
        .context("bench style spec")?;
    let sized = scalp::generate_sized(head, &spec, 77, Some(n_strips))?;
    let mut db = db.clone();
    let id = "scalp-medium-left".to_string();
    let slot = db
        .styles
        .iter()
        .position(|s| s.id == id)
        .context("bench style")?;
    let mut sized = sized;
    sized.clusters = hairbrush_core::db::cluster::representative_clusters(&sized);
    db.styles[slot] = sized;
    let engine = Engine::new(head, &db, SuggestConfig::default());
    let guides = bench_guides(&db.styles[slot], n_guides, 5);
    // Half of the accepted hair of another style, so that merging has work to do.
    let accepted: Vec<Strip> = if with_accepted {
        db.style("scalp-short-right")?
            .strips(head, 0, hairbrush_core::db::Curl::Straight)?
            .into_iter()
            .step_by(2)
            .collect()
    } else {
        Vec::new()
    };
    // The accepted hair's occupancy grid is built when that hair changes (an accept, a delete, a
    // deformation), not at each stroke: once here, and timed on its own below.
    let accepted_hair = engine.accepted_hair(&accepted);
    let mut times = Vec::with_capacity(runs);
    let mut hash = String::new();
    for _ in 0..runs.max(1) {
        let t0 = Instant::now();
        let s = engine.suggest_over(&guides, &accepted_hair, classifier, Some(&id))?;
        // The meshes as a preview takes them: the vertices made, the topology shared.
        let mesh = engine.strip_mesh(&s)?;
        times.push(t0.elapsed().as_secs_f64() * 1e6);
        if hash.is_empty() {
            hash = mesh.digest_hex();
        }
    }
    // Where the time goes: the stages timed on their own (medians of 50 runs each).
    let median = |f: &mut dyn FnMut() -> Result<()>| -> Result<f64> {
        let mut t = Vec::with_capacity(50);
        for _ in 0..50 {
            let t0 = Instant::now();
            f()?;
            t.push(t0.elapsed().as_secs_f64() * 1e6);
        }
        t.sort_by(f64::total_cmp);
        Ok(t[t.len() / 2])
    };
    let classify_us = median(&mut || {
        engine
            .classify(&guides, classifier)
            .map(|_| ())
            .map_err(Into::into)
    })?;
    // Matching through framing (`fit_style`), with the bench's accepted hair.
    let fit_us = median(&mut || {
        engine
            .fit_style_over(slot, &guides, &accepted_hair)
            .map(|_| ())
            .map_err(Into::into)
    })?;
    let accepted_us = median(&mut || {
        std::hint::black_box(engine.accepted_hair(&accepted));
        Ok(())
    })?;
    let fitted = engine.fit_style_over(slot, &guides, &accepted_hair)?;
    let mesh_us = median(&mut || engine.strip_mesh(&fitted).map(|_| ()).map_err(Into::into))?;
    // The same meshes with their texture coordinates and triangles written out for every strip
    // (what `Suggestion::mesh` makes for export), for comparison.
    let full_mesh_us = median(&mut || {
        fitted
            .mesh(engine.config.n_cross)
            .map(|_| ())
            .map_err(Into::into)
    })?;
    times.sort_by(f64::total_cmp);
    let pick = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
    // The host's speed after the timed runs and the stages' medians (see `host_probe`).
    let host = host_probe();
    Ok(json!({
        "p50_us": pick(0.5), "p99_us": pick(0.99), "n": times.len(),
        "n_strips": n_strips, "n_guides": n_guides, "min_us": times[0], "max_us": times[times.len() - 1],
        "n_accepted": accepted.len(), "n_suggested": fitted.strips.len(),
        "removed_by_merge": fitted.removed_by_merge, "classifier": classifier.name(),
        "vector_copy": hairbrush_core::cpu::tier().name(), "host": host,
        "stages_p50_us": {"classify": classify_us, "fit_style": fit_us, "mesh": mesh_us,
            "full_mesh": full_mesh_us, "accepted_hair": accepted_us},
        "mesh_hash": hash
    }))
}
