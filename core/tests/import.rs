//! Importing real hair: the six MakeHuman card meshes round-trip through strips; the card walk
//! follows the texture's direction on shells and separate cards; strands group into wisps; imported
//! strips become database styles with variations.

use hairbrush_core::db::imported::{MAKEHUMAN_HAIR, import_cards};
use hairbrush_core::db::{Layer, StyleKind};
use hairbrush_core::glam::Vec3;
use hairbrush_core::head::HeadFrame;
use hairbrush_core::import::cards::{CardOptions, cards_to_strips};
use hairbrush_core::import::metrics::{Primitive, mesh_primitives, round_trip};
use hairbrush_core::import::strands::{Similarity, StrandOptions, strands_to_strips};
use hairbrush_core::import::variations::{ImportedStyleSpec, N_VARIATIONS, style_from_import};
use hairbrush_core::mesh::mesh_strips;
use hairbrush_core::obj::ObjMesh;
use hairbrush_core::rng::SplitMix64;
use hairbrush_core::strip::N_SAMPLES;

mod common;
use common::head;

#[test]
fn makehuman_cards_round_trip_within_the_targets() {
    let head = head();
    let r = head.frame().radius;
    for (index, (name, _, _)) in MAKEHUMAN_HAIR.iter().enumerate() {
        let (cards, obj) = import_cards(head, index).expect("import");
        let original: Vec<Primitive> = obj
            .triangles(None)
            .iter()
            .map(|t| Primitive::Triangle(t.map(|i| obj.positions[i as usize])))
            .collect();
        let mesh = mesh_strips(&cards.imported.strips, 3).expect("mesh");
        let rt = round_trip(&original, &mesh_primitives(&mesh), r, 0.02 * r, 40_000);
        let curved = cards
            .imported
            .strips
            .iter()
            .filter(|s| s.curvature > 0.0)
            .count();
        let mean_curvature = cards
            .imported
            .strips
            .iter()
            .map(|s| s.curvature)
            .sum::<f32>()
            / cards.imported.strips.len() as f32;
        println!(
            "{name}: {} strips ({} outer) from {} pieces, chamfer {:.4}, coverage {:.3}, \
             {curved} curved across (mean curvature {mean_curvature:.3})",
            cards.imported.strips.len(),
            cards.imported.n_outer(),
            cards.n_pieces,
            rt.chamfer,
            rt.coverage
        );
        assert!(rt.chamfer <= 0.03, "{name}: chamfer {}", rt.chamfer);
        assert!(rt.coverage >= 0.95, "{name}: coverage {}", rt.coverage);
        assert!(cards.imported.n_outer() > 0, "{name}: no outer layer");
        // Roots are the ends nearer the head.
        let level_set = head.level_set();
        let nearer = cards
            .imported
            .strips
            .iter()
            .filter(|s| {
                level_set.signed_distance(s.points[0])
                    <= level_set.signed_distance(s.points[N_SAMPLES - 1]) + 0.05 * r
            })
            .count();
        assert_eq!(nearer, cards.imported.strips.len(), "{name}");
        for s in &cards.imported.strips {
            for f in &s.frames {
                assert!(f.orthonormality_error() < 1e-4, "{name}");
            }
        }
    }
}

#[test]
fn the_short02_shell_splits_into_columns_from_the_crown_down() {
    let (cards, _) = import_cards(head(), 1).expect("short02");
    assert_eq!(cards.n_pieces, 1, "short02 is one connected shell");
    assert_eq!(cards.imported.strips.len(), 44);
    let frame = head().frame();
    let downward = cards
        .imported
        .strips
        .iter()
        .filter(|s| frame.to_local(s.points[0]).y > frame.to_local(s.points[N_SAMPLES - 1]).y)
        .count();
    assert!(downward >= 40, "{downward} of 44 strips run downwards");
}

/// A grid of `cols × rows` quads on a sphere cap above the head, with texture v along `rows` (or
/// along `cols` when `swap_uv`).
fn grid_obj(cols: usize, rows: usize, swap_uv: bool) -> ObjMesh {
    let frame = HeadFrame::HM08;
    let mut text = String::new();
    for j in 0..=rows {
        for i in 0..=cols {
            // Columns around the head, rows from the crown down the back.
            let azimuth = -0.6 + 1.2 * i as f32 / cols as f32;
            let polar = 0.3 + 1.2 * j as f32 / rows as f32;
            let dir = Vec3::new(
                polar.sin() * azimuth.sin(),
                polar.cos(),
                -polar.sin() * azimuth.cos(),
            );
            // Leaving the head: close to it at the crown, farther at the nape.
            let p = frame.center + dir * frame.radius * (1.03 + 0.2 * j as f32 / rows as f32);
            text += &format!("v {} {} {}\n", p.x, p.y, p.z);
            let (u, v) = (i as f32 / cols as f32, 1.0 - j as f32 / rows as f32);
            let (u, v) = if swap_uv { (v, u) } else { (u, v) };
            text += &format!("vt {u} {v}\n");
        }
    }
    let id = |i: usize, j: usize| j * (cols + 1) + i + 1;
    for j in 0..rows {
        for i in 0..cols {
            let c = [id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)];
            text += &format!(
                "f {0}/{0} {1}/{1} {2}/{2} {3}/{3}\n",
                c[0], c[1], c[2], c[3]
            );
        }
    }
    ObjMesh::parse(text.as_bytes()).expect("grid obj")
}

#[test]
fn the_texture_decides_which_way_a_shell_is_split() {
    let head = head();
    let along =
        cards_to_strips(&grid_obj(3, 8, false), head, &CardOptions::default()).expect("import");
    assert_eq!(along.n_pieces, 1);
    assert_eq!(along.conflicts, 0);
    assert_eq!(along.imported.strips.len(), 3, "one strip per column");
    // Each strip spans the eight rows: from the crown to the nape.
    let frame = head.frame();
    for s in &along.imported.strips {
        let (root, tip) = (
            frame.to_local(s.points[0]),
            frame.to_local(s.points[N_SAMPLES - 1]),
        );
        assert!(root.y > tip.y + 0.5 * frame.radius, "{root} {tip}");
    }
    let across =
        cards_to_strips(&grid_obj(3, 8, true), head, &CardOptions::default()).expect("import");
    assert_eq!(
        across.imported.strips.len(),
        8,
        "with u and v swapped, one strip per row"
    );
}

#[test]
fn separate_cards_give_one_strip_each_and_bad_meshes_are_refused() {
    let head = head();
    // Two separate one-column cards and a stray triangle.
    let text = "v 0 8.6 0.5\nv 0.1 8.6 0.5\nv 0.1 8.0 -0.4\nv 0 8.0 -0.4\n\
                v 0.5 8.5 0.5\nv 0.6 8.5 0.5\nv 0.6 7.9 -0.4\nv 0.5 7.9 -0.4\n\
                vt 0 1\nvt 1 1\nvt 1 0\nvt 0 0\n\
                f 1/1 2/2 3/3 4/4\nf 5/1 6/2 7/3 8/4\nf 1/1 2/2 5/3\n";
    let cards = cards_to_strips(
        &ObjMesh::parse(text.as_bytes()).expect("obj"),
        head,
        &CardOptions::default(),
    )
    .expect("import");
    assert_eq!(cards.n_pieces, 2);
    assert_eq!(cards.imported.strips.len(), 2);
    assert_eq!(cards.imported.skipped, 1, "the triangle is skipped");
    for s in &cards.imported.strips {
        assert!((s.widths[0] - 0.1).abs() < 1e-4, "width {}", s.widths[0]);
        assert!(
            s.points[0].y > s.points[N_SAMPLES - 1].y,
            "rooted at the top"
        );
    }
    let triangles_only = ObjMesh::parse(b"v 0 8 0\nv 1 8 0\nv 0 9 0\nf 1 2 3\n").expect("obj");
    let err =
        cards_to_strips(&triangles_only, head, &CardOptions::default()).expect_err("no quads");
    assert!(err.to_string().contains("no quad faces"), "{err}");
}

/// Bundles of strands hanging from the crown: `n_bundles` tight bundles of `per_bundle` strands.
fn bundles(n_bundles: usize, per_bundle: usize, seed: u64) -> Vec<Vec<Vec3>> {
    let frame = HeadFrame::HM08;
    let mut rng = SplitMix64::new(seed);
    let mut out = Vec::new();
    for b in 0..n_bundles {
        let azimuth = std::f32::consts::TAU * b as f32 / n_bundles as f32;
        let dir = Vec3::new(azimuth.sin() * 0.6, 0.8, azimuth.cos() * 0.6).normalize();
        let root = frame.center + dir * frame.radius * 1.03;
        for _ in 0..per_bundle {
            let jitter = Vec3::new(rng.range(-1.0, 1.0), 0.0, rng.range(-1.0, 1.0)) * 0.01;
            let out_dir = Vec3::new(dir.x, 0.0, dir.z).normalize();
            let strand: Vec<Vec3> = (0..12)
                .map(|k| {
                    let t = k as f32 / 11.0;
                    root + jitter + out_dir * (0.7 * t) + Vec3::new(0.0, -0.9 * t, 0.0)
                })
                .collect();
            out.push(strand);
        }
    }
    out
}

#[test]
fn strands_group_into_wisps() {
    let head = head();
    let strands = bundles(6, 8, 3);
    let imported = strands_to_strips(&strands, head, &StrandOptions::default()).expect("import");
    assert_eq!(imported.strips.len(), 6, "one strip per bundle");
    for s in &imported.strips {
        assert!(
            s.widths[0]
                >= StrandOptions::default().wisp_radius_relative * head.frame().radius * 0.99
        );
        assert!(s.points[0].y > s.points[N_SAMPLES - 1].y);
    }
    // Reversed strands (tip first) give the same wisps, rooted at the head.
    let reversed: Vec<Vec<Vec3>> = strands
        .iter()
        .map(|s| s.iter().rev().copied().collect())
        .collect();
    let again = strands_to_strips(&reversed, head, &StrandOptions::default()).expect("import");
    assert_eq!(again.strips.len(), 6);
    for (a, b) in imported.strips.iter().zip(&again.strips) {
        assert!(a.points[0].distance(b.points[0]) < 1e-4);
    }
    // Bad strands.
    let mut bad = strands.clone();
    bad[3][5].x = f32::NAN;
    let err = strands_to_strips(&bad, head, &StrandOptions::default()).expect_err("NaN");
    assert!(err.to_string().contains("strand 3 point 5"), "{err}");
    let short = vec![vec![Vec3::ZERO]];
    assert!(strands_to_strips(&short, head, &StrandOptions::default()).is_err());
}

#[test]
fn imported_strips_become_a_style_with_variations() {
    let head = head();
    let strands = bundles(12, 4, 9);
    let imported = strands_to_strips(&strands, head, &StrandOptions::default()).expect("import");
    let spec = ImportedStyleSpec {
        id: "scalp-import-test".into(),
        name: "test".into(),
        kind: StyleKind::Scalp,
        source: "import:test".into(),
        tags: vec!["imported".into()],
        seed: 5,
    };
    let style = style_from_import(&spec, &imported, head).expect("style");
    assert_eq!(style.models.len(), 1 + N_VARIATIONS);
    assert_eq!(style.n_strips(), imported.strips.len());
    for model in &style.models {
        for (i, axis) in model.iter().enumerate() {
            assert_eq!(axis[0], style.strips[i].root, "roots are shared");
            for p in axis {
                assert!(!head.is_inside(*p));
            }
        }
    }
    for j in 1..style.models.len() {
        let moved: f32 = (0..style.n_strips())
            .map(|i| style.models[j][i][N_SAMPLES - 1].distance(style.models[0][i][N_SAMPLES - 1]))
            .sum::<f32>()
            / style.n_strips() as f32;
        assert!(
            moved > 0.01,
            "variation {j} barely moves the tips ({moved})"
        );
    }
    assert!(!style.clusters.is_empty());
    assert!(style.strips.iter().any(|s| s.layer == Layer::Outer));
}

#[test]
fn similarity_maps_one_cranium_onto_another() {
    let from = HeadFrame {
        center: Vec3::new(0.0, 30.0, 1.0),
        radius: 9.5,
    };
    let to = HeadFrame::HM08;
    let t = Similarity::between(from, to);
    assert!(t.apply(from.center).distance(to.center) < 1e-5);
    let top = t.apply(from.center + Vec3::Y * from.radius);
    assert!((top.distance(to.center) - to.radius).abs() < 1e-5);
}

#[test]
fn a_card_bent_away_from_the_head_gets_its_cross_curvature() {
    // Three columns across x above the crown, running from the front to the back, bent into a U that
    // opens upwards (away from the head): y = 8.8 + a·x². The middle column's U section c·hw·u² with
    // half-width hw = 0.05 is that parabola when c = a·hw.
    let a = 4.0f32;
    let xs = [-0.15f32, -0.05, 0.05, 0.15];
    let rows = 6;
    let mut text = String::new();
    for j in 0..=rows {
        let z = 0.6 - 1.2 * j as f32 / rows as f32;
        for x in xs {
            text += &format!("v {x} {} {z}\n", 8.8 + a * x * x - 0.05 * j as f32);
            text += &format!("vt {} {}\n", (x + 0.15) / 0.3, 1.0 - j as f32 / rows as f32);
        }
    }
    for j in 0..rows {
        for i in 0..3 {
            let c = [
                j * 4 + i + 1,
                j * 4 + i + 2,
                (j + 1) * 4 + i + 2,
                (j + 1) * 4 + i + 1,
            ];
            text += &format!(
                "f {0}/{0} {1}/{1} {2}/{2} {3}/{3}\n",
                c[0], c[1], c[2], c[3]
            );
        }
    }
    let mesh = ObjMesh::parse(text.as_bytes()).expect("obj");
    let cards = cards_to_strips(&mesh, head(), &CardOptions::default()).expect("import");
    assert_eq!(cards.imported.strips.len(), 3);
    let middle = cards
        .imported
        .strips
        .iter()
        .find(|s| s.points[0].x.abs() < 1e-3)
        .expect("middle strip");
    let expected = a * 0.05;
    assert!(
        (middle.curvature - expected).abs() < 0.05,
        "curvature {} (expected about {expected})",
        middle.curvature
    );
    // The same card bent the other way (toward the head) stays flat.
    let flipped = text
        .lines()
        .map(|l| {
            let t: Vec<&str> = l.split(' ').collect();
            if t[0] == "v" {
                let (x, y, z): (f32, f32, f32) = (
                    t[1].parse().expect("x"),
                    t[2].parse().expect("y"),
                    t[3].parse().expect("z"),
                );
                format!("v {x} {} {z}\n", y - 2.0 * a * x * x)
            } else {
                format!("{l}\n")
            }
        })
        .collect::<String>();
    let flat = cards_to_strips(
        &ObjMesh::parse(flipped.as_bytes()).expect("obj"),
        head(),
        &CardOptions::default(),
    )
    .expect("import");
    for s in &flat.imported.strips {
        assert_eq!(s.curvature, 0.0);
    }
}
