//! Properties of the generated hairstyle database on the default head: catalogue coverage, topology
//! shared by variations, roots on the scalp, nothing inside the head, coverage without bald patches,
//! clusters, curliness levels, and byte-identical generation for a seed.

use hairbrush_core::db::{Curl, DEFAULT_SEED, Database, Layer, StyleKind};
use hairbrush_core::strip::{N_SAMPLES, axis_length};

mod common;
use common::world;

#[test]
fn catalogue_spans_the_papers_structure() {
    let (_, db) = world();
    for name in ["short01", "short02", "short04", "bob01", "bob02", "afro01"] {
        let s = db
            .style(&format!("scalp-import-{name}"))
            .expect("shipped import");
        assert_eq!(s.source, format!("import:{name}"));
    }
    assert!(
        db.styles
            .iter()
            .filter(|s| !s.source.starts_with("import:"))
            .all(|s| s.source == "generated")
    );
    let count = |k| db.styles.iter().filter(|s| s.kind == k).count();
    assert!(count(StyleKind::Scalp) >= 30, "{}", count(StyleKind::Scalp));
    assert!(count(StyleKind::Beard) >= 5);
    assert!(count(StyleKind::Eyebrow) >= 5);
    let mut ids: Vec<&str> = db.styles.iter().map(|s| s.id.as_str()).collect();
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), db.styles.len(), "style ids are unique");
    for tag in [
        "short",
        "medium",
        "long",
        "part-left",
        "part-right",
        "part-middle",
        "part-none",
        "ponytail-high",
        "bun",
        "braid",
        "bangs",
        "afro",
        "curls",
    ] {
        assert!(
            db.styles.iter().any(|s| s.tags.iter().any(|t| t == tag)),
            "no style tagged {tag}"
        );
    }
    for s in &db.styles {
        match s.kind {
            StyleKind::Scalp if s.source.starts_with("import:") => {
                // Artist-made cards: as many strips as the artist made cards, one layer or two.
                assert!(s.n_variations() >= 10, "{}", s.id);
                assert_eq!(s.curliness_levels, 5, "{}", s.id);
                assert!(s.n_strips() >= 40, "{}: {} strips", s.id, s.n_strips());
                assert!(s.n_outer() * 2 > s.n_strips(), "{}", s.id);
                assert!(s.tags.iter().any(|t| t == "imported"), "{}", s.id);
            }
            StyleKind::Scalp => {
                assert!(s.n_variations() >= 10, "{}", s.id);
                assert_eq!(s.curliness_levels, 5, "{}", s.id);
                // Hundreds of strips, most of them outer.
                assert!(
                    (150..=1200).contains(&s.n_strips()),
                    "{}: {} strips",
                    s.id,
                    s.n_strips()
                );
                assert!(s.n_outer() * 2 > s.n_strips(), "{}", s.id);
                assert!(s.n_outer() < s.n_strips(), "{} has no inner layer", s.id);
            }
            _ => {
                assert!(s.n_variations() >= 5, "{}", s.id);
                assert!(s.n_strips() >= 20, "{}: {} strips", s.id, s.n_strips());
            }
        }
        let min_width = if s.source.starts_with("import:") {
            0.002
        } else {
            0.02
        };
        // Imported cards can be narrow (a few millimetres) or wide (the afro's tufts).
        let max_width = if s.source.starts_with("import:") {
            1.0
        } else {
            0.5
        };
        for info in &s.strips {
            assert!(
                (min_width..=max_width).contains(&info.style.width_root),
                "{}: width {}",
                s.id,
                info.style.width_root
            );
        }
    }
}

#[test]
fn variations_share_topology_and_roots() {
    let (_, db) = world();
    for s in &db.styles {
        for (j, model) in s.models.iter().enumerate() {
            assert_eq!(model.len(), s.n_strips(), "{} model {j}", s.id);
            for (i, axis) in model.iter().enumerate() {
                assert_eq!(
                    axis[0], s.strips[i].root,
                    "{} model {j} strip {i}: root moved",
                    s.id
                );
                assert!(
                    axis_length(axis) > 0.01,
                    "{} model {j} strip {i} degenerate",
                    s.id
                );
            }
        }
        // Variations really differ from the base: mean sample displacement of the least different one,
        // relative to the mean strip length.
        let moved: f32 = (1..s.models.len())
            .map(|j| {
                (0..s.n_strips())
                    .flat_map(|i| (1..N_SAMPLES).map(move |k| (i, k)))
                    .map(|(i, k)| s.models[j][i][k].distance(s.models[0][i][k]))
                    .sum::<f32>()
                    / (s.n_strips() * (N_SAMPLES - 1)) as f32
            })
            .fold(f32::INFINITY, f32::min);
        let relative = moved / s.mean_length();
        assert!(
            relative > 0.02,
            "{}: a variation is nearly identical to the base ({relative})",
            s.id
        );
    }
}

#[test]
fn roots_lie_on_the_scalp_or_face() {
    let (head, db) = world();
    // Roots sit `clearance` above the surface; the tolerance covers that lift (imported strips that
    // started higher were extended down to the head).
    for s in &db.styles {
        let tolerance = if s.source.starts_with("import:") {
            0.06
        } else {
            0.02
        } * head.frame().radius;
        for info in &s.strips {
            // Artists' cards may also grow on the neck or past the hairline: imported roots are
            // checked against the whole head surface.
            let imported = s.source.starts_with("import:");
            let surface = match s.kind {
                StyleKind::Scalp if !imported => head.project_to_scalp(info.root),
                _ => head.project_to_surface(info.root),
            }
            .expect("finite root");
            let d = surface.position.distance(info.root);
            assert!(
                d <= tolerance,
                "{}: root {} is {d} from the {:?} surface",
                s.id,
                info.root,
                s.kind
            );
            if s.kind == StyleKind::Scalp && !imported {
                assert!(head.is_scalp_triangle(surface.triangle));
            }
            assert!(
                !head.is_inside(info.root),
                "{}: root {} inside the head",
                s.id,
                info.root
            );
        }
    }
}

#[test]
fn no_sample_inside_the_head_in_any_model() {
    let (head, db) = world();
    let mut checked = 0usize;
    for s in &db.styles {
        for (j, model) in s.models.iter().enumerate() {
            for (i, axis) in model.iter().enumerate() {
                for (k, p) in axis.iter().enumerate() {
                    assert!(
                        !head.is_inside(*p),
                        "{} model {j} strip {i} sample {k} at {p} is inside the head",
                        s.id
                    );
                    checked += 1;
                }
            }
        }
    }
    assert!(checked > 1_000_000, "{checked}");
}

/// Gathered hair (ponytails, buns, braids, pigtails) is combed to its tie around the face, never
/// across it: no sample of any model lies in front of the face below the brows (head-local: nearer
/// the midline than the eyes' outer corners, in the front half, between the eyes and the chin).
#[test]
fn gathered_hair_never_falls_across_the_face() {
    let (head, db) = world();
    let frame = head.frame();
    let gathered = [
        "ponytail-high",
        "ponytail-low",
        "bun",
        "braid",
        "pigtails",
        "sideponytail",
    ];
    let mut styles = 0;
    for s in &db.styles {
        if !s.tags.iter().any(|t| gathered.contains(&t.as_str())) || s.id.contains("bangs") {
            continue;
        }
        styles += 1;
        for (j, model) in s.models.iter().enumerate() {
            for (i, axis) in model.iter().enumerate() {
                for (k, p) in axis.iter().enumerate() {
                    let l = frame.to_local(*p);
                    assert!(
                        !(l.z > 0.5 && l.x.abs() < 0.5 && l.y < -0.25 && l.y > -1.7),
                        "{} model {j} strip {i} sample {k} at local {l} is in front of the face",
                        s.id
                    );
                }
            }
        }
    }
    assert!(styles >= 8, "{styles} gathered styles");
}

#[test]
fn curliness_levels_keep_roots_and_stay_outside() {
    let (head, db) = world();
    for id in [
        "scalp-long-middle",
        "scalp-short-left",
        "scalp-medium-ponytail",
        "beard-full",
    ] {
        let s = db.style(id).expect("style exists");
        let straight = s.strips(head, 0, Curl::Straight).expect("strips");
        for level in 1..s.curliness_levels as usize {
            let curl = Curl::from_index(level).expect("level");
            let strips = s.strips(head, 0, curl).expect("strips");
            let mut displacement = 0.0;
            for (a, b) in strips.iter().zip(&straight) {
                assert_eq!(a.points[0], b.points[0], "{id} {curl:?}: root moved");
                for p in &a.points {
                    assert!(!head.is_inside(*p), "{id} {curl:?}: {p} inside");
                }
                displacement += a.points[N_SAMPLES / 2].distance(b.points[N_SAMPLES / 2]);
            }
            assert!(
                displacement / strips.len() as f32 > 0.005,
                "{id} {curl:?} does not change the shape"
            );
        }
        assert!(Curl::from_index(5).is_none());
        assert!(s.strips(head, s.models.len(), Curl::Straight).is_err());
    }
    let brow = db.style("eyebrow-arched").expect("style");
    assert!(
        brow.strips(head, 0, Curl::Wavy).is_err(),
        "eyebrows offer no curls"
    );
}

#[test]
fn outer_layer_covers_the_scalp() {
    let (head, db) = world();
    // Probe the scalp with blue-noise points and require every style's outer strips (base model) to
    // pass close over nearly all of them: no bald patches.
    let probes = head.sample_scalp(0.08 * head.frame().radius, 99);
    for s in db.styles.iter().filter(|s| s.kind == StyleKind::Scalp) {
        let samples: Vec<_> = (0..s.n_strips())
            .filter(|&i| s.strips[i].layer == Layer::Outer)
            .flat_map(|i| s.models[0][i].iter().copied())
            .collect();
        // A probe is covered when hair passes over it: within `reach` of the line along its normal,
        // from the surface out to `height` (voluminous styles float well above the scalp).
        let r = head.frame().radius;
        let (reach, height) = (0.16 * r, 0.8 * r);
        let covered = probes
            .iter()
            .filter(|p| {
                samples.iter().any(|q| {
                    let v = *q - p.position;
                    let up = v.dot(p.normal);
                    (-0.05 * r..=height).contains(&up)
                        && (v - p.normal * up).length_squared() < reach * reach
                })
            })
            .count();
        let fraction = covered as f32 / probes.len() as f32;
        // The shipped imports cover what their artists covered, inside their own hairlines (short02
        // stops above the nape and the sideburns that the generated scalp includes).
        let needed = if s.source.starts_with("import:") {
            0.8
        } else {
            0.97
        };
        assert!(
            fraction >= needed,
            "{}: only {:.1} % of the scalp is covered",
            s.id,
            fraction * 100.0
        );
    }
}

#[test]
fn clusters_are_five_groups_of_near_outer_strips() {
    let (_, db) = world();
    for s in &db.styles {
        assert_eq!(s.clusters.len(), 5, "{}", s.id);
        for c in &s.clusters {
            assert!(!c.is_empty() && c.len() <= 10, "{}", s.id);
            for &i in c {
                assert_eq!(s.strips[i as usize].layer, Layer::Outer, "{}", s.id);
            }
            let mut sorted = c.clone();
            sorted.sort();
            sorted.dedup();
            assert_eq!(sorted.len(), c.len());
        }
        // Seeds are spread out: the first strips of the clusters are distinct.
        let mut seeds: Vec<u32> = s.clusters.iter().map(|c| c[0]).collect();
        seeds.sort();
        seeds.dedup();
        assert_eq!(seeds.len(), 5, "{}", s.id);
    }
}

#[test]
fn same_seed_gives_byte_identical_databases() {
    let (head, db) = world();
    let again = Database::generate(head, DEFAULT_SEED).expect("generates");
    assert_eq!(db.canonical_bytes(), again.canonical_bytes());
    assert_eq!(db.digest_hex(), again.digest_hex());
    let other = Database::generate(head, DEFAULT_SEED + 1).expect("generates");
    assert_ne!(db.digest_hex(), other.digest_hex());
}

#[test]
fn one_style_alone_equals_its_place_in_the_database() {
    let (head, db) = world();
    assert_eq!(
        Database::style_ids(),
        db.styles.iter().map(|s| s.id.clone()).collect::<Vec<_>>()
    );
    for id in ["scalp-long-braid", "beard-goatee", "eyebrow-thin"] {
        let alone = Database::generate_style(head, DEFAULT_SEED, id).expect("generates");
        assert_eq!(&alone, db.style(id).expect("exists"));
    }
    assert!(Database::generate_style(head, DEFAULT_SEED, "scalp-nope").is_err());
}

#[test]
fn extra_variations_are_new_shapes_over_the_same_strips() {
    let (head, db) = world();
    for id in ["scalp-short-bangs", "beard-goatee", "eyebrow-arched"] {
        let k = db.styles.iter().position(|s| s.id == id).expect("exists");
        let style = &db.styles[k];
        let extra = db.extra_variations(head, k, 3).expect("generates");
        assert_eq!(extra.len(), 3, "{id}");
        assert_eq!(extra, db.extra_variations(head, k, 3).expect("again"));
        for model in &extra {
            assert_eq!(model.len(), style.n_strips(), "{id}");
            // Same roots as every model of the style, and a shape none of them has.
            for (axis, info) in model.iter().zip(&style.strips) {
                assert_eq!(axis[0], info.root, "{id}");
                assert!(axis.iter().all(|p| p.is_finite()));
            }
            assert!(style.models.iter().all(|m| m != model), "{id}");
        }
        assert_ne!(extra[0], extra[1], "{id}");
    }
    // Imported styles have a fixed hand-made set of variations: no extras.
    let k = db
        .styles
        .iter()
        .position(|s| s.id == "scalp-import-bob01")
        .expect("exists");
    assert!(db.extra_variations(head, k, 3).expect("answers").is_empty());
    assert!(db.extra_variations(head, db.styles.len(), 1).is_err());
}
