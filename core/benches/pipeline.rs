//! Criterion benchmarks of the pipeline: database generation (and its cache bytes: writing and
//! reading them back; the head with a cached level set against one built), nearest-strip matching (R*-tree
//! against brute force, side by side), and the whole suggestion as the style grows from 250 to 2,000
//! strips (classification, matching, fitting, propagation, deformation, merging, collision, meshes),
//! plus the fitting stage alone, and importing the six MakeHuman card meshes. Run with `cargo bench -p hairbrush-core --bench pipeline`.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use hairbrush_core::db::{Curl, DEFAULT_SEED, Database, cache, cluster, imported, scalp};
use hairbrush_core::head::Head;
use hairbrush_core::import::cards::{CardOptions, cards_to_strips};
use hairbrush_core::levelset::LevelSet;
use hairbrush_core::obj::ObjMesh;
use hairbrush_core::strip::{FRAME_LANES, Frame, N_SAMPLES, Strip, axis_length};
use hairbrush_core::suggest::fit::fit_key_strip;
use hairbrush_core::suggest::{Engine, FitConfig, NearestStripBaseline, SuggestConfig};
use std::hint::black_box;

/// `k` outer strips of `style` spread evenly through its outer layer (where the guides lie).
fn spread_outer_strips(style: &hairbrush_core::db::Style, k: usize) -> Vec<usize> {
    let outer = style.outer_strips();
    (0..k).map(|g| outer[g * outer.len() / k]).collect()
}

fn guides_of(style: &hairbrush_core::db::Style, k: usize) -> Vec<Strip> {
    spread_outer_strips(style, k)
        .into_iter()
        .map(|i| {
            Strip::from_axis(
                style.models[3][i],
                style.strips[i].style,
                style.strips[i].root_normal,
            )
        })
        .collect()
}

/// `db` with the style at `slot` replaced by `spec` generated at `n` strips.
fn with_sized_style(
    head: &Head,
    db: &Database,
    spec: &scalp::ScalpSpec,
    slot: usize,
    n: usize,
) -> Database {
    let mut sized = scalp::generate_sized(head, spec, 77, Some(n)).expect("sized");
    sized.clusters = cluster::representative_clusters(&sized);
    let mut db = db.clone();
    db.styles[slot] = sized;
    db
}

fn benches(c: &mut Criterion) {
    let head = Head::hm08().expect("head");
    let db = Database::generate(&head, DEFAULT_SEED).expect("db");

    let mut group = c.benchmark_group("database");
    group.sample_size(10);
    group.bench_function("generate_one_style_long_middle", |b| {
        b.iter(|| {
            Database::generate_style(&head, DEFAULT_SEED, "scalp-long-middle").expect("style")
        })
    });
    // The application's cache: the whole database to bytes and back (what a command reads instead
    // of generating it).
    let key = [7u8; 32];
    let bytes = cache::encode(&db, &key, &db.digest());
    group.bench_function("cache_encode_all", |b| {
        b.iter(|| black_box(cache::encode(&db, &key, &[0; 32])))
    });
    group.bench_function("cache_decode_all", |b| {
        b.iter(|| black_box(cache::decode(&bytes, &key).expect("decodes")))
    });
    group.finish();

    // The default head built from scratch, against the same with its level set read back from
    // cache bytes (the OBJ parse and the R*-trees in both).
    let mut group = c.benchmark_group("head");
    group.sample_size(10);
    let level_set = head.level_set().to_bytes();
    group.bench_function("hm08_build", |b| {
        b.iter(|| black_box(Head::hm08().expect("head")))
    });
    group.bench_function("hm08_cached_level_set", |b| {
        b.iter(|| {
            let l = LevelSet::from_bytes(&level_set).expect("level set");
            black_box(Head::hm08_reusing(Some(l)).expect("head"))
        })
    });
    group.finish();

    let engine = Engine::new(&head, &db, SuggestConfig::default());
    let mut group = c.benchmark_group("matching");
    let style_index = db
        .styles
        .iter()
        .position(|s| s.id == "scalp-medium-left")
        .expect("style");
    let style = &db.styles[style_index];
    let prepared = &engine.index.styles[style_index];
    let queries: Vec<_> = guides_of(style, 6)
        .into_iter()
        .map(|g| (g.points, axis_length(&g.points)))
        .collect();
    group.throughput(Throughput::Elements(queries.len() as u64));
    group.bench_function("rstar_exact", |b| {
        b.iter(|| {
            for (q, l) in &queries {
                black_box(prepared.nearest(style, &prepared.outer_tree, q, *l));
            }
        })
    });
    group.bench_function("brute_force", |b| {
        b.iter(|| {
            for (q, l) in &queries {
                black_box(prepared.nearest_brute_force(style, false, q, *l));
            }
        })
    });
    group.finish();

    let spec = scalp::specs()
        .into_iter()
        .find(|s| s.id == "medium-left")
        .expect("spec");
    let accepted: Vec<Strip> = db
        .style("scalp-short-right")
        .expect("style")
        .strips(&head, 0, Curl::Straight)
        .expect("strips")
        .into_iter()
        .step_by(2)
        .collect();
    let mut group = c.benchmark_group("suggest");
    group.sample_size(30);
    for n in [250usize, 500, 1000, 2000] {
        let db_n = with_sized_style(&head, &db, &spec, style_index, n);
        let engine = Engine::new(&head, &db_n, SuggestConfig::default());
        let guides = guides_of(&db_n.styles[style_index], 6);
        // The accepted hair's grid is built when that hair changes, not at each stroke.
        let accepted_hair = engine.accepted_hair(&accepted);
        group.throughput(Throughput::Elements(n as u64));
        group.bench_with_input(BenchmarkId::new("whole", n), &n, |b, _| {
            b.iter(|| {
                let s = engine
                    .suggest_over(
                        &guides,
                        &accepted_hair,
                        &NearestStripBaseline,
                        Some("scalp-medium-left"),
                    )
                    .expect("suggests");
                black_box(engine.strip_mesh(&s).expect("mesh"))
            })
        });
        group.bench_with_input(BenchmarkId::new("fit_only", n), &n, |b, _| {
            b.iter(|| {
                black_box(
                    engine
                        .fit_style_over(style_index, &guides, &accepted_hair)
                        .expect("fits"),
                )
            })
        });
    }
    group.bench_function("accepted_hair", |b| {
        let engine = Engine::new(&head, &db, SuggestConfig::default());
        b.iter(|| black_box(engine.accepted_hair(&accepted)))
    });
    group.finish();

    // The per-strip stages on their own, at 2,000 strips: collision of unresolved axes (a
    // variation of the style, as blending gives), frames, meshes, and the whole suggestion without
    // accepted hair (the first suggestion of a session: nothing merged away).
    let mut group = c.benchmark_group("stages_2000");
    group.sample_size(30);
    let db_n = with_sized_style(&head, &db, &spec, style_index, 2000);
    let engine_n = Engine::new(&head, &db_n, SuggestConfig::default());
    let sized = &db_n.styles[style_index];
    let guides = guides_of(sized, 6);
    let axes: Vec<_> = sized.models[3]
        .iter()
        .zip(&sized.models[7])
        .map(|(a, b)| std::array::from_fn(|k| (a[k] + b[k]) * 0.5))
        .collect();
    group.throughput(Throughput::Elements(axes.len() as u64));
    group.bench_function("collision", |b| {
        b.iter(|| {
            let mut inside = 0;
            for (axis, info) in axes.iter().zip(&sized.strips) {
                let mut axis: hairbrush_core::strip::Axis = *axis;
                inside += head.resolve_axis_collision(&mut axis, info.clearance);
                black_box(&axis);
            }
            inside
        })
    });
    // The same axes collided around their strips' mean shapes, as a suggestion does
    // (`Head::resolve_axis_collision_around`, reaches from `Head::clear_reaches_squared`, made
    // before timing as the engine makes them once per style).
    let means = &engine_n.index.styles[style_index].means;
    let reaches: Vec<[f32; N_SAMPLES]> = means
        .iter()
        .zip(&sized.strips)
        .map(|(mean, info)| head.clear_reaches_squared(mean, info.clearance))
        .collect();
    group.bench_function("collision_around", |b| {
        b.iter(|| {
            let mut inside = 0;
            for (((axis, info), mean), reach) in
                axes.iter().zip(&sized.strips).zip(means).zip(&reaches)
            {
                let mut axis: hairbrush_core::strip::Axis = *axis;
                inside +=
                    head.resolve_axis_collision_around(&mut axis, info.clearance, mean, reach);
                black_box(&axis);
            }
            inside
        })
    });
    group.bench_function("frames", |b| {
        b.iter(|| {
            axes.iter()
                .zip(&sized.strips)
                .map(|(axis, info)| Strip::from_axis(*axis, info.style, info.root_normal))
                .collect::<Vec<_>>()
        })
    });
    // The same frames, four strips in lock step (what the suggestion did before `frames_x4`).
    group.bench_function("frames_lanes", |b| {
        b.iter(|| {
            let mut out = Vec::with_capacity(axes.len());
            for (chunk, infos) in axes.chunks_exact(4).zip(sized.strips.chunks_exact(4)) {
                let frames = hairbrush_core::strip::bishop_frames_lanes::<4>(
                    std::array::from_fn(|l| &chunk[l]),
                    std::array::from_fn(|l| infos[l].root_normal),
                );
                out.extend(frames);
            }
            out
        })
    });
    // The same frames with the four lanes in vector registers (what the suggestion did until
    // session 25; no AVX2 copy).
    group.bench_function("frames_x4", |b| {
        b.iter(|| {
            let mut out = Vec::with_capacity(axes.len());
            for (chunk, infos) in axes.chunks_exact(4).zip(sized.strips.chunks_exact(4)) {
                let frames = hairbrush_core::strip::bishop_frames_x4(
                    std::array::from_fn(|l| &chunk[l]),
                    std::array::from_fn(|l| infos[l].root_normal),
                );
                out.extend(frames);
            }
            out
        })
    });
    // Eight lanes, two vectors' chains overlapped, through the AVX2 copy (what the suggestion
    // does).
    group.bench_function("frames_x8", |b| {
        b.iter(|| {
            let mut out = vec![[Frame::UNIT; N_SAMPLES]; axes.len() / FRAME_LANES * FRAME_LANES];
            for ((chunk, infos), frames) in axes
                .chunks_exact(FRAME_LANES)
                .zip(sized.strips.chunks_exact(FRAME_LANES))
                .zip(out.chunks_exact_mut(FRAME_LANES))
            {
                let frames: &mut [[Frame; N_SAMPLES]; FRAME_LANES] =
                    frames.try_into().expect("eight");
                hairbrush_core::strip::bishop_frames_x8_into(
                    std::array::from_fn(|l| &chunk[l]),
                    std::array::from_fn(|l| infos[l].root_normal),
                    frames.each_mut(),
                );
            }
            out
        })
    });
    let strips: Vec<Strip> = axes
        .iter()
        .zip(&sized.strips)
        .map(|(axis, info)| Strip::from_axis(*axis, info.style, info.root_normal))
        .collect();
    group.bench_function("mesh", |b| {
        b.iter(|| hairbrush_core::mesh::mesh_strips(&strips, 3).expect("mesh"))
    });
    // The same meshes with the topology shared (what a suggestion's preview makes).
    let topology = std::sync::Arc::new(
        hairbrush_core::mesh::StripTopology::new(3, strips.len()).expect("topology"),
    );
    group.bench_function("strip_mesh", |b| {
        b.iter(|| hairbrush_core::mesh::StripMesh::new(&strips, topology.clone()).expect("mesh"))
    });
    group.bench_function("fit_style_no_accepted", |b| {
        b.iter(|| engine_n.fit_style(style_index, &guides, &[]).expect("fits"))
    });
    // Fit and meshes without accepted hair under each vector copy this CPU has, side by side
    // (`hairbrush_core::cpu`: the same bits in each).
    let no_hair = engine_n.accepted_hair(&[]);
    for cap in hairbrush_core::cpu::Tier::ALL {
        if cap > hairbrush_core::cpu::best_tier() {
            continue;
        }
        hairbrush_core::cpu::set_tier_cap(cap);
        group.bench_function(format!("fit_meshes_copy/{}", cap.name()), |b| {
            b.iter(|| {
                let s = engine_n
                    .fit_style_over(style_index, &guides, &no_hair)
                    .expect("fits");
                black_box(engine_n.strip_mesh(&s).expect("mesh"))
            })
        });
    }
    hairbrush_core::cpu::set_tier_cap(hairbrush_core::cpu::Tier::Avx512);
    group.bench_function("whole_no_accepted", |b| {
        b.iter(|| {
            let s = engine_n
                .suggest(
                    &guides,
                    &[],
                    &NearestStripBaseline,
                    Some("scalp-medium-left"),
                )
                .expect("suggests");
            black_box(engine_n.strip_mesh(&s).expect("mesh"))
        })
    });
    group.finish();

    // The six key-strip fits of a suggestion (equation 6, L-BFGS), the guides halfway between two
    // variations: solver vectors on the stack against argmin's `Vec<f64>` (the same fits).
    let mut group = c.benchmark_group("key_strip_fit");
    let prepared = &engine_n.index.styles[style_index];
    let cases: Vec<_> = spread_outer_strips(sized, 6)
        .into_iter()
        .map(|i| {
            let models: Vec<&hairbrush_core::strip::Axis> =
                sized.models.iter().map(|m| &m[i]).collect();
            (axes[i], models, &prepared.means[i], sized.strips[i].root)
        })
        .collect();
    for (name, stack_vectors) in [("stack", true), ("vec", false)] {
        let config = FitConfig {
            stack_vectors,
            ..FitConfig::default()
        };
        group.bench_function(name, |b| {
            b.iter(|| {
                for (guide, models, mean, root) in &cases {
                    black_box(fit_key_strip(guide, models, mean, *root, 3, &config));
                }
            })
        });
    }
    group.finish();

    let mut group = c.benchmark_group("suggest");
    group.bench_function("classify_baseline", |b| {
        b.iter(|| black_box(engine.classify(&guides_of(style, 6), &NearestStripBaseline)))
    });
    group.finish();

    // Importing hair cards, as the meshes grow (quads): the card walk and strips, then the style
    // with its variations.
    let mut group = c.benchmark_group("import");
    group.sample_size(10);
    for (index, (name, bytes, _)) in imported::MAKEHUMAN_HAIR.iter().enumerate() {
        let mesh = ObjMesh::parse(bytes).expect("obj");
        group.throughput(Throughput::Elements(mesh.faces.len() as u64));
        group.bench_with_input(BenchmarkId::new("cards", name), &index, |b, _| {
            b.iter(|| {
                black_box(cards_to_strips(&mesh, &head, &CardOptions::default()).expect("cards"))
            })
        });
        group.bench_with_input(BenchmarkId::new("style", name), &index, |b, &i| {
            b.iter(|| black_box(imported::generate(&head, i, DEFAULT_SEED).expect("style")))
        });
    }
    group.finish();
}

criterion_group!(pipeline, benches);
criterion_main!(pipeline);
