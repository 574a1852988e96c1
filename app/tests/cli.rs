//! The command-line interface as users and other tools meet it: `db list --json`, `export` to .glb
//! (checked by the Khronos glTF-Validator) and .obj (loaded by a standard OBJ reader), the demo, and
//! clear errors for bad arguments.

use std::path::{Path, PathBuf};

mod common;
use common::{hairbrush, hairbrush_ok, temp_dir};

#[path = "../../tests/src/gltf.rs"]
mod gltf;
use gltf::validate_gltf;

#[test]
fn db_list_json_has_the_documented_fields_and_counts() {
    let out = hairbrush(&["db", "list", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let styles: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).expect("a JSON array");
    let mut counts = std::collections::BTreeMap::new();
    for s in &styles {
        for field in ["id", "name", "kind", "source"] {
            assert!(s[field].is_string(), "{field} in {s}");
        }
        let source = s["source"].as_str().unwrap_or_default();
        assert!(
            source == "generated" || source.starts_with("import:"),
            "{s}"
        );
        for field in ["n_variations", "n_strips", "n_outer", "curliness_levels"] {
            assert!(s[field].is_u64(), "{field} in {s}");
        }
        let kind = s["kind"].as_str().unwrap_or_default().to_string();
        assert!(["scalp", "beard", "eyebrow"].contains(&kind.as_str()));
        if kind == "scalp" {
            assert!(s["n_variations"].as_u64() >= Some(10), "{s}");
        }
        assert!(s["n_outer"].as_u64() <= s["n_strips"].as_u64());
        *counts.entry(kind).or_insert(0) += 1;
    }
    assert!(
        counts["scalp"] >= 30 && counts["beard"] >= 5 && counts["eyebrow"] >= 5,
        "{counts:?}"
    );
    // The six MakeHuman styles ship in the default database.
    let imported: Vec<&str> = styles
        .iter()
        .filter_map(|s| s["source"].as_str())
        .filter(|s| s.starts_with("import:"))
        .collect();
    assert_eq!(
        imported,
        [
            "import:short01",
            "import:short02",
            "import:short04",
            "import:bob01",
            "import:bob02",
            "import:afro01"
        ]
    );
}

#[test]
fn exported_glb_files_pass_the_validator() {
    let dir = temp_dir("glb");
    let cases: [&[&str]; 4] = [
        &["--style", "scalp-long-ponytail-high", "--with-head"],
        &[
            "--style",
            "scalp-medium-bangs",
            "--variation",
            "7",
            "--curl",
            "2",
        ],
        &["--style", "beard-full", "--with-head", "--curl", "1"],
        &["--style", "eyebrow-arched"],
    ];
    let mut files = Vec::new();
    for (k, case) in cases.iter().enumerate() {
        let path = dir.join(format!("case{k}.glb"));
        let path_str = path.to_string_lossy().to_string();
        let mut args = vec!["export"];
        args.extend_from_slice(case);
        args.extend_from_slice(&["--out", &path_str]);
        let out = hairbrush(&args);
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            std::fs::metadata(&path)
                .map(|m| m.len() > 10_000)
                .unwrap_or(false)
        );
        files.push(path);
    }
    validate_gltf(&files);
}

#[test]
fn exported_obj_loads_in_a_standard_reader() {
    let dir = temp_dir("obj");
    let path = dir.join("bob.obj");
    let out = hairbrush(&[
        "export",
        "--style",
        "scalp-medium-middle",
        "--with-head",
        "--out",
        &path.to_string_lossy(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (models, materials) = tobj::load_obj(
        &path,
        &tobj::LoadOptions {
            triangulate: true,
            single_index: true,
            ..Default::default()
        },
    )
    .expect("tobj reads the obj");
    let materials = materials.expect("tobj reads the mtl");
    assert_eq!(models.len(), 2, "hair and head objects");
    let hair = models
        .iter()
        .find(|m| m.name == "hair")
        .expect("hair object");
    assert!(hair.mesh.positions.len() > 3 * 10_000);
    assert_eq!(hair.mesh.texcoords.len() / 2, hair.mesh.positions.len() / 3);
    assert_eq!(hair.mesh.normals.len(), hair.mesh.positions.len());
    let hair_material = &materials[hair.mesh.material_id.expect("hair has a material")];
    assert_eq!(hair_material.name, "hair");
    let texture = hair_material
        .diffuse_texture
        .as_deref()
        .expect("hair texture referenced");
    assert!(
        dir.join(texture).exists(),
        "texture {texture} written beside the obj"
    );
}

#[test]
fn bad_arguments_fail_clearly() {
    let dir = temp_dir("bad");
    let out_path = dir.join("x.glb").to_string_lossy().to_string();
    let cases: [(&[&str], &str); 5] = [
        (
            &["export", "--style", "scalp-nope", "--out", &out_path],
            "unknown style",
        ),
        (
            &["export", "--style", "scalp-short-left", "--out", "x.fbx"],
            "unsupported output",
        ),
        (
            &[
                "export",
                "--style",
                "scalp-short-left",
                "--curl",
                "9",
                "--out",
                &out_path,
            ],
            "curl level 9",
        ),
        (
            &[
                "export",
                "--style",
                "scalp-short-left",
                "--variation",
                "99",
                "--out",
                &out_path,
            ],
            "unknown variation",
        ),
        (
            &[
                "export",
                "--style",
                "eyebrow-thin",
                "--curl",
                "2",
                "--out",
                &out_path,
            ],
            "unknown curl level",
        ),
    ];
    for (args, needle) in cases {
        let out = hairbrush(args);
        assert!(!out.status.success(), "{args:?} should fail");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }
    assert!(
        !Path::new(&out_path).exists(),
        "nothing is written on error"
    );
}

#[test]
fn demo_writes_valid_files() {
    let dir = temp_dir("demo");
    let out = hairbrush(&["demo", "--out", &dir.to_string_lossy()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut glbs: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("demo dir")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "glb"))
        .collect();
    glbs.sort();
    assert!(glbs.len() >= 8, "{glbs:?}");
    validate_gltf(&glbs);
    assert!(dir.join("scalp-medium-middle.obj").exists());
}

/// A guides file drawn from one model of a style (a few outer strips), as JSON.
fn guides_json(style_id: &str, model: usize, n: usize) -> String {
    let head = hairbrush_core::head::Head::hm08().expect("head");
    let style = hairbrush_core::db::Database::generate_style(
        &head,
        hairbrush_core::db::DEFAULT_SEED,
        style_id,
    )
    .expect("style");
    let strokes: Vec<serde_json::Value> = style
        .clusters
        .iter()
        .take(n)
        .map(|c| {
            let axis = style.models[model][c[0] as usize];
            let points: Vec<[f32; 3]> = axis.iter().map(|p| p.to_array()).collect();
            serde_json::json!({"brush": "free", "mirror": false, "points": points})
        })
        .collect();
    serde_json::json!({ "strokes": strokes }).to_string()
}

#[test]
fn suggest_prints_the_documented_json_and_writes_valid_meshes() {
    let dir = temp_dir("suggest");
    let guides = dir.join("guides.json");
    std::fs::write(&guides, guides_json("scalp-long-ponytail-high", 6, 4)).expect("write guides");
    let out_glb = dir.join("suggestion.glb");
    let args = [
        "suggest",
        "--guides",
        &guides.to_string_lossy(),
        "--out",
        &out_glb.to_string_lossy(),
        "--json",
    ];
    let run = hairbrush(&args);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&run.stdout).expect("one JSON object");
    assert!(report["style"].is_string());
    let top5 = report["top5"].as_array().expect("top5");
    assert_eq!(top5.len(), 5);
    assert!(
        top5.iter().any(|s| s == "scalp-long-ponytail-high"),
        "{report}"
    );
    assert!(report["n_strips"].as_u64() > Some(100));
    assert_eq!(report["inside_head"], 0);
    assert_eq!(
        report["engine_version"],
        hairbrush_core::suggest::ENGINE_VERSION
    );
    // One fit per matched strip (six guides from one style may share a few), t and s in their
    // ranges.
    let fits = report["key_fits"].as_array().expect("key_fits");
    assert!((1..=6).contains(&fits.len()), "{report}");
    for k in fits {
        let (t, s) = (
            k["t"].as_f64().unwrap_or(-1.0),
            k["s"].as_f64().unwrap_or(-1.0),
        );
        assert!((0.0..=2.0).contains(&t) && (0.6..=1.5).contains(&s), "{k}");
        assert!(k["guide"].as_u64() < Some(6), "{k}");
    }
    let (fit, default) = (
        report["guide_fit"].as_f64().unwrap_or(1.0),
        report["default_fit"].as_f64().unwrap_or(0.0),
    );
    assert!(fit < default, "{report}");
    assert!(report["latency_us"].as_f64() > Some(0.0));
    validate_gltf(std::slice::from_ref(&out_glb));
    // Deterministic: the same guides give the same meshes.
    let again = hairbrush(&args);
    let again: serde_json::Value = serde_json::from_slice(&again.stdout).expect("json");
    assert_eq!(report["mesh_hash"], again["mesh_hash"]);
    // A forced style is used as given.
    let forced = hairbrush(&[
        "suggest",
        "--guides",
        &guides.to_string_lossy(),
        "--style",
        "scalp-long-braid",
        "--json",
    ]);
    let forced: serde_json::Value = serde_json::from_slice(&forced.stdout).expect("json");
    assert_eq!(forced["style"], "scalp-long-braid");
}

#[test]
fn suggest_rejects_bad_guides_clearly() {
    let dir = temp_dir("bad-guides");
    let cases = [
        ("garbage", "{ not json", "not a guides file"),
        ("empty", r#"{"strokes": []}"#, "1 to 10,000 strokes"),
        (
            "overflow",
            r#"{"strokes": [{"brush": "free", "mirror": false, "points": [[0,8,0],[1e999,8,0]]}]}"#,
            "not a guides file",
        ),
        (
            "one point",
            r#"{"strokes": [{"brush": "free", "mirror": false, "points": [[0,8,0]]}]}"#,
            "between 2 and",
        ),
        (
            "zero length",
            r#"{"strokes": [{"brush": "free", "mirror": false, "points": [[0,8,0],[0,8,0]]}]}"#,
            "degenerate",
        ),
        (
            "far away",
            r#"{"strokes": [{"brush": "free", "mirror": false, "points": [[0,8,0],[1e7,8,0]]}]}"#,
            "rejected",
        ),
        (
            "unknown brush",
            r#"{"strokes": [{"brush": "paint", "mirror": false, "points": [[0,8,0],[0,7,0]]}]}"#,
            "not a guides file",
        ),
    ];
    for (name, text, needle) in cases {
        let path = dir.join(format!("{}.json", name.replace(' ', "-")));
        std::fs::write(&path, text).expect("write");
        let out = hairbrush(&["suggest", "--guides", &path.to_string_lossy(), "--json"]);
        assert!(!out.status.success(), "{name} should fail");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains(needle) && stderr.contains(&*path.to_string_lossy()),
            "{name}: {stderr}"
        );
    }
    let missing = hairbrush(&["suggest", "--guides", "/nonexistent/guides.json"]);
    assert!(!missing.status.success());
}

#[test]
fn bench_suggest_reports_percentiles() {
    let out = hairbrush(&[
        "bench", "suggest", "--strips", "250", "--guides", "3", "--runs", "5", "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(report["n"], 5);
    let (p50, p99) = (
        report["p50_us"].as_f64().unwrap_or(-1.0),
        report["p99_us"].as_f64().unwrap_or(-1.0),
    );
    assert!(p50 > 0.0 && p99 >= p50, "{report}");
    assert_eq!(report["n_strips"], 250);
    // The product's classifier by default; merging with half of another style drops strips.
    assert!(
        report["classifier"]
            .as_str()
            .is_some_and(|c| c.starts_with("pairnet-")),
        "{report}"
    );
    assert!(
        report["removed_by_merge"].as_u64().unwrap_or(0) > 0,
        "{report}"
    );
    // Which vector copy ran, and how fast the host was (a clock step of a few cycles, a chase
    // step of at least a cache hit and far under a millisecond).
    assert!(
        ["baseline", "avx2", "avx512"].contains(&report["vector_copy"].as_str().unwrap_or("")),
        "{report}"
    );
    let host = |k: &str| report["host"][k].as_f64().unwrap_or(-1.0);
    assert!(
        host("mul_chain_ns") > 0.05 && host("mul_chain_ns") < 1e3,
        "{report}"
    );
    assert!(
        host("chase_8mib_ns") > 0.1 && host("chase_8mib_ns") < 1e6,
        "{report}"
    );
    let none = hairbrush(&[
        "bench",
        "suggest",
        "--strips",
        "250",
        "--guides",
        "3",
        "--runs",
        "5",
        "--accepted",
        "none",
        "--classifier",
        "baseline",
        "--json",
    ]);
    assert!(
        none.status.success(),
        "{}",
        String::from_utf8_lossy(&none.stderr)
    );
    let none: serde_json::Value = serde_json::from_slice(&none.stdout).expect("json");
    assert_eq!(none["n_accepted"], 0);
    assert_eq!(none["removed_by_merge"], 0);
    assert_eq!(none["n_suggested"], 250);
    assert_eq!(none["classifier"], "baseline-nearest-strip");
    // No runs is an error naming the flag, not a report of one run.
    let zero = hairbrush(&["bench", "suggest", "--runs", "0", "--json"]);
    assert!(!zero.status.success());
    assert!(
        String::from_utf8_lossy(&zero.stderr).contains("--runs"),
        "{}",
        String::from_utf8_lossy(&zero.stderr)
    );
    assert!(zero.stdout.is_empty());
}

#[test]
fn render_writes_pngs_and_turntables() {
    let dir = temp_dir("render");
    let png = dir.join("ponytail.png");
    let out = hairbrush(&[
        "render",
        "--style",
        "scalp-long-ponytail-high",
        "--view",
        "left",
        "--size",
        "96",
        "--out",
        &png.to_string_lossy(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&png).expect("png written");
    assert_eq!(&bytes[1..4], b"PNG");
    // Width and height from the IHDR chunk.
    let w = u32::from_be_bytes([bytes[16], bytes[17], bytes[18], bytes[19]]);
    let h = u32::from_be_bytes([bytes[20], bytes[21], bytes[22], bytes[23]]);
    assert_eq!((w, h), (96, 96));
    let turntable = dir.join("turn");
    let out = hairbrush(&[
        "render",
        "--style",
        "beard-goatee",
        "--turntable",
        "3",
        "--size",
        "64",
        "--out",
        &turntable.to_string_lossy(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(std::fs::read_dir(&turntable).expect("dir").count(), 3);
    let bad = hairbrush(&[
        "render",
        "--style",
        "beard-goatee",
        "--view",
        "sideways",
        "--out",
        &png.to_string_lossy(),
    ]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown view"));
    let bad = hairbrush(&[
        "render",
        "--style",
        "beard-goatee",
        "--hint-opacity",
        "3",
        "--out",
        &png.to_string_lossy(),
    ]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--hint-opacity"));
}

#[test]
fn render_with_guides_shows_the_style_suggest_picks() {
    let dir = temp_dir("render-guides");
    let png = dir.join("suggested.png");
    let guides = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/docs/guides/guides-ponytail.json"
    );
    for classifier in ["network", "baseline"] {
        let out = hairbrush_ok(&[
            "suggest",
            "--guides",
            guides,
            "--classifier",
            classifier,
            "--json",
        ]);
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
        let style = report["style"].as_str().expect("style").to_string();
        let out = hairbrush_ok(&[
            "render",
            "--guides",
            guides,
            "--classifier",
            classifier,
            "--size",
            "64",
            "--out",
            &png.to_string_lossy(),
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains(&format!("suggested {style} (")),
            "{classifier}: suggest picked {style}, render said {stderr}"
        );
    }
}
