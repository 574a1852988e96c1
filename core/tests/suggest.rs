//! The suggestion engine on the real database: held-out variations fit far better after blending and
//! deformation than the default model, roots stay fixed, nothing ends inside the head, merging keeps
//! accepted strips and drops overlapping ones, mirror strokes mirror, results are byte-identical, the
//! R*-tree matching equals brute force, and bad input is rejected.

use hairbrush_core::brush::{BrushKind, BrushParams, Stroke, deform_strips, stroke_strips};
use hairbrush_core::db::{Database, Layer};
use hairbrush_core::glam::Vec3;
use hairbrush_core::rng::SplitMix64;
use hairbrush_core::strip::{N_SAMPLES, Strip, axis_length};
use hairbrush_core::suggest::{Engine, NearestStripBaseline, SuggestConfig};

mod common;
use common::world;

/// Guides drawn from one model of a style: the seeds of its five clusters and one more outer strip.
fn guides_from(db: &Database, style_id: &str, model: usize) -> Vec<Strip> {
    let style = db.style(style_id).expect("style");
    let mut picks: Vec<usize> = style.clusters.iter().map(|c| c[0] as usize).collect();
    picks.push(style.clusters[0][style.clusters[0].len() / 2] as usize);
    picks
        .into_iter()
        .map(|i| {
            Strip::from_axis(
                style.models[model][i],
                style.strips[i].style,
                style.strips[i].root_normal,
            )
        })
        .collect()
}

/// The database with one model of one style held out.
fn holding_out(db: &Database, style_id: &str, model: usize) -> Database {
    let mut reduced = db.clone();
    let style = reduced
        .styles
        .iter_mut()
        .find(|s| s.id == style_id)
        .expect("style");
    style.models.remove(model);
    reduced
}

#[test]
fn held_out_variations_fit_much_better_than_the_default_model() {
    let (head, db) = world();
    let mut ratios = Vec::new();
    for (style_id, model) in [
        ("scalp-medium-left", 7),
        ("scalp-long-middle", 4),
        ("scalp-short-none", 9),
        ("scalp-long-ponytail-low", 3),
        ("scalp-medium-bangs", 6),
        ("beard-full", 3),
    ] {
        let guides = guides_from(db, style_id, model);
        let reduced = holding_out(db, style_id, model);
        let engine = Engine::new(head, &reduced, SuggestConfig::default());
        let s = engine
            .suggest(&guides, &[], &NearestStripBaseline, Some(style_id))
            .expect("suggests");
        assert!(s.default_fit > 0.0);
        let ratio = s.guide_fit / s.default_fit;
        println!(
            "{style_id} held-out model {model}: guide_fit {:.4} default_fit {:.4} ratio {ratio:.3}",
            s.guide_fit, s.default_fit
        );
        ratios.push(ratio);
    }
    ratios.sort_by(f32::total_cmp);
    let median = ratios[ratios.len() / 2];
    assert!(
        median <= 0.25,
        "typical guide_fit / default_fit = {median} ({ratios:?})"
    );
    assert!(ratios.iter().all(|r| *r < 0.6), "{ratios:?}");
}

#[test]
fn roots_stay_fixed_and_nothing_is_inside_the_head() {
    let (head, db) = world();
    let engine = Engine::new(head, db, SuggestConfig::default());
    for style_id in [
        "scalp-long-left",
        "scalp-short-afro",
        "scalp-long-braid",
        "eyebrow-thick",
    ] {
        let style = db.style(style_id).expect("style");
        let guides = guides_from(db, style_id, 5);
        let s = engine
            .suggest(&guides, &[], &NearestStripBaseline, Some(style_id))
            .expect("suggests");
        assert_eq!(s.inside_head, 0, "{style_id}");
        assert_eq!(s.strips.len(), style.n_strips());
        for (strip, &j) in s.strips.iter().zip(&s.source) {
            assert_eq!(
                strip.points[0], style.strips[j as usize].root,
                "{style_id}: root of strip {j} moved"
            );
            for p in &strip.points {
                assert!(!head.is_inside(*p), "{style_id}: {p} inside the head");
            }
        }
    }
}

#[test]
fn classification_finds_the_style_of_clean_guides() {
    let (head, db) = world();
    let engine = Engine::new(head, db, SuggestConfig::default());
    let mut top1 = 0;
    let mut top5 = 0;
    let ids = [
        "scalp-long-ponytail-high",
        "scalp-short-left",
        "scalp-long-braid",
        "scalp-medium-afro",
        "beard-goatee",
        "eyebrow-arched",
    ];
    for id in ids {
        let guides = guides_from(db, id, 2);
        let ranking = engine
            .classify(&guides, &NearestStripBaseline)
            .expect("ranks");
        let pos = ranking
            .iter()
            .position(|r| db.styles[r.style].id == id)
            .expect("ranked");
        let top: Vec<&str> = ranking
            .iter()
            .take(3)
            .map(|r| db.styles[r.style].id.as_str())
            .collect();
        println!("{id}: rank {pos}, top {top:?}");
        top1 += usize::from(pos == 0);
        top5 += usize::from(pos < 5);
    }
    assert!(top5 == ids.len(), "top-5 {top5} of {}", ids.len());
    // Guides taken from a model in the database: the nearest-strip baseline should find nearly all.
    assert!(top1 + 1 >= ids.len(), "top-1 {top1} of {}", ids.len());
}

#[test]
fn merging_keeps_accepted_strips_and_drops_overlaps() {
    let (head, db) = world();
    let engine = Engine::new(head, db, SuggestConfig::default());
    let id = "scalp-medium-middle";
    let guides = guides_from(db, id, 1);
    let first = engine
        .suggest(&guides, &[], &NearestStripBaseline, Some(id))
        .expect("suggests");
    // Accept the strips on the character's left side only, then ask for the same style again.
    let accepted: Vec<Strip> = first
        .strips
        .iter()
        .filter(|s| s.points[0].x > 0.15)
        .cloned()
        .collect();
    let before = accepted.clone();
    let second = engine
        .suggest(&guides, &accepted, &NearestStripBaseline, Some(id))
        .expect("suggests");
    assert_eq!(accepted, before, "accepted strips are never modified");
    assert!(second.removed_by_merge > 0);
    // What survives lies away from the accepted side.
    let surviving_left = second.strips.iter().filter(|s| s.points[0].x > 0.3).count();
    let surviving_right = second
        .strips
        .iter()
        .filter(|s| s.points[0].x < -0.3)
        .count();
    let total_left = first.strips.iter().filter(|s| s.points[0].x > 0.3).count();
    assert!(
        surviving_left * 10 < total_left,
        "left {surviving_left} of {total_left} survive"
    );
    assert!(
        surviving_right * 10 > first.strips.iter().filter(|s| s.points[0].x < -0.3).count() * 9,
        "the other side stays"
    );
    assert_eq!(
        second.strips.len() + second.removed_by_merge,
        first.strips.len()
    );
    // A longer style over the same accepted hair keeps the strips that reach past it.
    let long = engine
        .suggest(
            &guides,
            &accepted,
            &NearestStripBaseline,
            Some("scalp-long-middle"),
        )
        .expect("suggests");
    assert!(long.strips.iter().filter(|s| s.points[0].x > 0.3).count() > 0);
}

#[test]
fn mirror_strokes_give_mirrored_guides_and_fits() {
    let (head, db) = world();
    let c = head.frame().center;
    let points: Vec<Vec3> = (0..40)
        .map(|i| {
            let t = i as f32 / 39.0;
            c + Vec3::new(0.45 + 0.5 * t, 0.7 - 1.8 * t, -0.2 - 0.3 * t)
        })
        .collect();
    let stroke = Stroke {
        brush: BrushKind::Free,
        mirror: true,
        points,
        params: BrushParams::default(),
    };
    let strips = stroke_strips(head, &stroke).expect("strips");
    assert_eq!(strips.len(), 2);
    for k in 0..N_SAMPLES {
        let (a, b) = (strips[0].points[k], strips[1].points[k]);
        assert!(
            (a.x - c.x + (b.x - c.x)).abs() < 0.02
                && (a.y - b.y).abs() < 0.02
                && (a.z - b.z).abs() < 0.02,
            "{a} vs {b}"
        );
    }
    let engine = Engine::new(head, db, SuggestConfig::default());
    let s = engine
        .suggest(
            &strips,
            &[],
            &NearestStripBaseline,
            Some("scalp-long-middle"),
        )
        .expect("suggests");
    let style = db.style("scalp-long-middle").expect("style");
    let sides: Vec<f32> = s
        .key_fits
        .iter()
        .map(|k| style.strips[k.strip as usize].root.x - c.x)
        .collect();
    assert!(
        sides.iter().any(|x| *x > 0.0) && sides.iter().any(|x| *x < 0.0),
        "{sides:?}"
    );
}

#[test]
fn suggestions_are_byte_identical() {
    let (head, db) = world();
    let engine = Engine::new(head, db, SuggestConfig::default());
    let guides = guides_from(db, "scalp-long-pigtails", 8);
    let a = engine
        .suggest(&guides, &[], &NearestStripBaseline, None)
        .expect("suggests");
    let b = engine
        .suggest(&guides, &[], &NearestStripBaseline, None)
        .expect("suggests");
    assert_eq!(a, b);
    assert_eq!(
        a.mesh(3).expect("mesh").digest_hex(),
        b.mesh(3).expect("mesh").digest_hex()
    );
    // The preview's meshes (topology shared between suggestions) are the same mesh.
    let shared = engine.strip_mesh(&a).expect("mesh");
    assert_eq!(shared.to_mesh(), a.mesh(3).expect("mesh"));
    let again = engine.strip_mesh(&b).expect("mesh");
    assert!(std::sync::Arc::ptr_eq(shared.topology(), again.topology()));
    let other = Engine::new(head, db, SuggestConfig::default());
    assert_eq!(
        a,
        other
            .suggest(&guides, &[], &NearestStripBaseline, None)
            .expect("suggests")
    );
}

#[test]
fn tree_matching_equals_brute_force() {
    let (head, db) = world();
    let engine = Engine::new(head, db, SuggestConfig::default());
    let mut rng = SplitMix64::new(11);
    for (k, prepared) in engine.index.styles.iter().enumerate().step_by(5) {
        let style = &db.styles[k];
        for _ in 0..10 {
            let i = rng.below(style.n_strips());
            let j = rng.below(style.models.len());
            let mut q = style.models[j][i];
            for p in q.iter_mut() {
                *p += Vec3::new(
                    rng.range(-0.1, 0.1),
                    rng.range(-0.1, 0.1),
                    rng.range(-0.1, 0.1),
                );
            }
            let l = axis_length(&q);
            let tree = prepared
                .nearest(style, &prepared.outer_tree, &q, l)
                .expect("match");
            let brute = prepared
                .nearest_brute_force(style, false, &q, l)
                .expect("match");
            assert_eq!(tree.distance, brute.distance, "{}", style.id);
            assert_eq!(style.strips[tree.strip as usize].layer, Layer::Outer);
        }
    }
}

#[test]
fn bad_guides_are_rejected_clearly() {
    let (head, db) = world();
    let engine = Engine::new(head, db, SuggestConfig::default());
    let err = engine
        .suggest(&[], &[], &NearestStripBaseline, None)
        .expect_err("no guides");
    assert!(err.to_string().contains("at least one guide"), "{err}");
    let nan = Stroke {
        brush: BrushKind::Free,
        mirror: false,
        points: vec![Vec3::ZERO, Vec3::NAN],
        params: BrushParams::default(),
    };
    assert!(
        stroke_strips(head, &nan)
            .expect_err("nan")
            .to_string()
            .contains("non-finite")
    );
    let empty = Stroke {
        points: vec![],
        ..nan.clone()
    };
    assert!(stroke_strips(head, &empty).is_err());
    let c = head.frame().center;
    let giant: Vec<Vec3> = (0..100_000)
        .map(|i| c + Vec3::new(0.3, 0.9 - i as f32 * 1e-5, -0.5))
        .collect();
    let ok = Stroke {
        points: giant.clone(),
        ..nan.clone()
    };
    assert_eq!(
        stroke_strips(head, &ok)
            .expect("100k points are fine")
            .len(),
        1
    );
    let mut too_big = giant;
    too_big.push(c);
    assert!(
        stroke_strips(
            head,
            &Stroke {
                points: too_big,
                ..nan.clone()
            }
        )
        .is_err()
    );
    let bad_param = Stroke {
        params: BrushParams {
            spin_radius: f32::INFINITY,
            ..BrushParams::default()
        },
        points: vec![c, c + Vec3::Y],
        ..nan
    };
    assert!(stroke_strips(head, &bad_param).is_err());
    let guides = guides_from(db, "scalp-short-left", 1);
    assert!(
        engine
            .suggest(&guides, &[], &NearestStripBaseline, Some("scalp-nope"))
            .is_err()
    );
}

#[test]
fn brushes_shape_strokes() {
    let (head, _) = world();
    let c = head.frame().center;
    let r = head.frame().radius;
    let line: Vec<Vec3> = (0..50)
        .map(|i| c + Vec3::new(0.2, 1.3 - i as f32 * 0.04, -0.9))
        .collect();
    let make = |brush| Stroke {
        brush,
        mirror: false,
        points: line.clone(),
        params: BrushParams::default(),
    };
    let free = &stroke_strips(head, &make(BrushKind::Free)).expect("free")[0];
    let attach = &stroke_strips(head, &make(BrushKind::Attach)).expect("attach")[0];
    for p in &attach.points {
        let s = head.project_to_scalp(*p).expect("finite");
        assert!(
            s.position.distance(*p) < 0.05 * r,
            "attach sample {p} is off the scalp"
        );
    }
    let root = head.project_to_surface(free.points[0]).expect("finite");
    assert!(
        root.position.distance(free.points[0]) < 0.03 * r,
        "anchored root"
    );
    let spin = &stroke_strips(head, &make(BrushKind::Spin)).expect("spin")[0];
    assert!(
        axis_length(&spin.points) > axis_length(&free.points) * 1.05,
        "a helix is longer than its axis"
    );
    let braid = stroke_strips(head, &make(BrushKind::Braid)).expect("braid");
    assert_eq!(braid.len(), 3);
    assert!(braid[0].points[N_SAMPLES / 2].distance(braid[1].points[N_SAMPLES / 2]) > 0.01);
    for s in std::iter::once(free).chain([attach, spin]).chain(&braid) {
        for p in &s.points {
            assert!(!head.is_inside(*p));
        }
    }
}

#[test]
fn manual_deformation_keeps_roots_and_propagates() {
    let (head, db) = world();
    let style = db.style("scalp-long-middle").expect("style");
    let mut strips = style
        .strips(head, 0, hairbrush_core::db::Curl::Straight)
        .expect("strips");
    let original = strips.clone();
    let chosen = style.clusters[1][0] as usize;
    let offset = Vec3::new(0.0, 0.0, -0.4);
    deform_strips(head, &mut strips, &[chosen], offset, true, 0.3).expect("deforms");
    let moved =
        |i: usize| strips[i].points[N_SAMPLES - 1].distance(original[i].points[N_SAMPLES - 1]);
    assert!(moved(chosen) > 0.2);
    let neighbour = style.clusters[1][1] as usize;
    assert!(moved(neighbour) > 0.01 && moved(neighbour) < moved(chosen) + 1e-3);
    for (a, b) in strips.iter().zip(&original) {
        assert_eq!(a.points[0], b.points[0], "roots are fixed");
    }
    let mut alone = original.clone();
    deform_strips(head, &mut alone, &[chosen], offset, false, 0.3).expect("deforms");
    assert_eq!(alone[neighbour], original[neighbour]);
    assert!(deform_strips(head, &mut alone, &[usize::MAX], offset, false, 0.3).is_err());
    assert!(deform_strips(head, &mut alone, &[chosen], Vec3::NAN, false, 0.3).is_err());
}

/// Regression: hand-drawn guides unlike every model once drove the displacement scale t to 8 and
/// more; propagated to the whole style, it threw loops in front of the face. Suggested strips must
/// stay no longer than the style's own strips (the loops made them longer).
#[test]
fn issue_unbounded_blend_scale_made_loops() {
    let (head, db) = world();
    let engine = Engine::new(head, db, SuggestConfig::default());
    let file = hairbrush_core::brush::GuidesFile::from_json(include_bytes!(
        "../../app/docs/guides/guides-ponytail.json"
    ))
    .expect("guides parse");
    let guides = file.strips(head).expect("strips");
    let s = engine
        .suggest(&guides, &[], &NearestStripBaseline, None)
        .expect("suggests");
    let style = &db.styles[s.style];
    let mut worst = 0.0f32;
    for (strip, &j) in s.strips.iter().zip(&s.source) {
        let longest = style
            .models
            .iter()
            .map(|m| axis_length(&m[j as usize]))
            .fold(0.0, f32::max);
        worst = worst.max(axis_length(&strip.points) / longest);
    }
    // Measured: 0.89 with t bounded to [0, 2]; 1.24 with t effectively unbounded.
    assert!(
        worst < 1.15,
        "a suggested strip is {worst:.2} times longer than its longest model"
    );
}

/// The collision pass of a suggestion clears the samples near their strip's mean shape without
/// reading the field (`Head::resolve_axis_collision_around`, reaches from
/// `Head::clear_reaches_squared`): the samples it clears so are clear of the head, nothing it
/// returns is inside, it agrees with the plain walk (`Head::resolve_axis_collision`) on every
/// sample but a handful, and it leaves no more samples within the clearance than the walk does. Axes: every model of every fourth strip of four styles, as they are and
/// pulled 10 % and 25 % toward the head's centre (so that many samples lie inside), with noise.
#[test]
fn collision_around_mean_shapes_clears_only_clear_samples() {
    let (head, db) = world();
    let engine = Engine::new(head, db, SuggestConfig::default());
    let centre = head.frame().center;
    // The distance to the head: exact, and under the neck cut (where the mesh is open and the
    // head continues as its bottom cross-section) the level set's.
    let distance = |p: Vec3| {
        if head.level_set().is_below(p) {
            head.level_set().signed_distance(p)
        } else {
            head.signed_distance_exact(p)
        }
    };
    let mut rng = SplitMix64::new(29);
    let (mut samples, mut cleared, mut differ, mut moved) = (0usize, 0usize, 0usize, 0usize);
    let (mut walk_close, mut around_close) = (0usize, 0usize);
    for style_id in [
        "scalp-long-middle",
        "scalp-short-afro",
        "beard-full",
        "eyebrow-thick",
    ] {
        let index = db
            .styles
            .iter()
            .position(|s| s.id == style_id)
            .expect("style");
        let style = &db.styles[index];
        let prepared = &engine.index.styles[index];
        for (j, info) in style.strips.iter().enumerate().step_by(4) {
            let mean = &prepared.means[j];
            let reach = head.clear_reaches_squared(mean, info.clearance);
            for model in &style.models {
                for pull in [0.0, 0.1, 0.25] {
                    let axis: [Vec3; N_SAMPLES] = std::array::from_fn(|k| {
                        let p = model[j][k].lerp(centre, pull);
                        if k == 0 {
                            p
                        } else {
                            p + Vec3::new(
                                rng.range(-0.003, 0.003),
                                rng.range(-0.003, 0.003),
                                rng.range(-0.003, 0.003),
                            )
                        }
                    });
                    let (mut around, mut walked) = (axis, axis);
                    head.resolve_axis_collision_around(&mut around, info.clearance, mean, &reach);
                    head.resolve_axis_collision(&mut walked, info.clearance);
                    for k in 1..N_SAMPLES {
                        samples += 1;
                        let near_mean = (axis[k] - mean[k]).length_squared() <= reach[k];
                        if near_mean {
                            cleared += 1;
                            assert_eq!(around[k], axis[k], "{style_id} strip {j}: moved");
                            let d = distance(axis[k]);
                            assert!(
                                d >= info.clearance - 1e-5,
                                "{style_id} strip {j} sample {k}: cleared at {d}, clearance {}",
                                info.clearance
                            );
                        }
                        moved += usize::from(around[k] != axis[k]);
                        // Left where they are although within the clearance (the level set's
                        // approximations near the surface), by each.
                        let close = distance(axis[k]) < info.clearance - 1e-5;
                        walk_close += usize::from(close && walked[k] == axis[k]);
                        around_close += usize::from(close && around[k] == axis[k]);
                        differ += usize::from(around[k] != walked[k]);
                        assert!(
                            !head.is_inside(around[k]),
                            "{style_id} strip {j} sample {k}: inside"
                        );
                    }
                }
            }
        }
    }
    println!(
        "{samples} samples: {cleared} cleared near the mean shapes, {moved} moved, {differ} differ \
         from the walk; left within the clearance: {around_close} (the walk: {walk_close})"
    );
    assert!(
        cleared * 4 > samples,
        "only {cleared} of {samples} cleared near the mean"
    );
    assert!(
        moved * 20 > samples,
        "only {moved} of {samples} needed pushing out"
    );
    assert!(
        differ * 5_000 <= samples,
        "{differ} of {samples} differ from the walk"
    );
    assert!(
        around_close <= walk_close,
        "{around_close} samples left within the clearance, the walk leaves {walk_close}"
    );
}

/// The clear reaches go through bytes and back: a fresh engine takes them for every style and
/// suggests what an engine that made its own suggests; bytes cut short, with more after them,
/// with a NaN, or of another engine version are refused whole, and taking them twice takes none.
#[test]
fn clear_reaches_round_trip_through_bytes() {
    let (head, db) = world();
    let engine = Engine::new(head, db, SuggestConfig::default());
    let bytes = engine.clear_reach_bytes();
    let fresh = Engine::new(head, db, SuggestConfig::default());
    let refused = |b: &[u8]| {
        fresh
            .adopt_clear_reaches(b)
            .expect_err("refused")
            .to_string()
    };
    assert!(refused(&bytes[..bytes.len() - 4]).contains("cut short"));
    let mut longer = bytes.clone();
    longer.push(0);
    assert!(refused(&longer).contains("after the last style"));
    let mut nan = bytes.clone();
    let last = nan.len() - 4;
    nan[last..].copy_from_slice(&f32::NAN.to_le_bytes());
    assert!(refused(&nan).contains("NaN"));
    let mut zero = bytes.clone();
    zero[last..].copy_from_slice(&0.0f32.to_le_bytes());
    assert!(refused(&zero).contains("reach of 0"));
    let tag = b"hairbrush clear reaches\0".len();
    let mut version = bytes.clone();
    version[tag] ^= 0x40;
    assert!(refused(&version).contains("another engine version"));
    assert_eq!(
        fresh.adopt_clear_reaches(&bytes).expect("adopts"),
        db.styles.len()
    );
    assert_eq!(fresh.adopt_clear_reaches(&bytes).expect("has them"), 0);
    assert_eq!(fresh.clear_reach_bytes(), bytes);
    for (style, model) in [("scalp-long-middle", 3), ("beard-full", 2)] {
        let guides = guides_from(db, style, model);
        let made = engine
            .suggest(&guides, &[], &NearestStripBaseline, None)
            .expect("suggests");
        let taken = fresh
            .suggest(&guides, &[], &NearestStripBaseline, None)
            .expect("suggests");
        assert_eq!(made, taken, "{style}");
    }
}
