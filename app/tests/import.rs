//! `hairbrush import` as users meet it: the MakeHuman cards and the Sintel groom through the CLI
//! (documented JSON fields, .glb checked by the glTF validator, .json strips rendered back), the three
//! strand formats written here and read back, and malformed files of every format refused with the
//! file and the byte offset named.

use hairbrush_app::import::{read_data, read_hair, read_tfx};
use hairbrush_core::glam::Vec3;
use std::path::Path;

mod common;
use common::{hairbrush, temp_dir};

fn repo(path: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(path)
        .display()
        .to_string()
}

#[path = "../../tests/src/gltf.rs"]
mod gltf;
use gltf::validate_gltf;

fn import_json(args: &[&str]) -> serde_json::Value {
    let out = hairbrush(args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

#[test]
fn makehuman_cards_import_through_the_cli() {
    let dir = temp_dir("cards");
    let glb = dir.join("short04.glb");
    let report = import_json(&[
        "import",
        "--in",
        &repo("core/assets/makehuman/hair/short04.obj"),
        "--out",
        &glb.display().to_string(),
        "--json",
    ]);
    for field in ["n_strips", "n_outer"] {
        assert!(report[field].is_u64(), "{field} in {report}");
    }
    for field in ["chamfer", "coverage", "ms"] {
        assert!(report[field].is_f64(), "{field} in {report}");
    }
    assert!(report["n_strips"].as_u64() >= Some(40), "{report}");
    assert!(report["chamfer"].as_f64() <= Some(0.03), "{report}");
    assert!(report["coverage"].as_f64() >= Some(0.95), "{report}");
    assert_eq!(
        validate_gltf(std::slice::from_ref(&glb)),
        0,
        "warnings in {}",
        glb.display()
    );
}

#[test]
fn the_sintel_groom_imports_on_its_own_bust_and_renders() {
    let dir = temp_dir("sintel");
    let json = dir.join("sintel.json");
    let report = import_json(&[
        "import",
        "--in",
        &repo("tests/data/tressfx/sintel_hair.tfx"),
        "--head",
        &repo("tests/data/tressfx/sintel.obj"),
        "--out",
        &json.display().to_string(),
        "--json",
    ]);
    assert_eq!(report["n_input"].as_u64(), Some(228), "{report}");
    assert!(report["n_strips"].as_u64() >= Some(100), "{report}");
    assert!(report["coverage"].as_f64() >= Some(0.95), "{report}");
    assert!(report["chamfer"].as_f64() <= Some(0.05), "{report}");
    // The bust's cranium (fitted) is about 9.5 units: the groom is in centimetres.
    let r = report["head_radius"].as_f64().unwrap_or(0.0);
    assert!((8.0..11.0).contains(&r), "{report}");
    let png = dir.join("sintel.png");
    let out = hairbrush(&[
        "render",
        "--head",
        &repo("tests/data/tressfx/sintel.obj"),
        "--strips",
        &json.display().to_string(),
        "--size",
        "64",
        "--out",
        &png.display().to_string(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(&png).expect("png written"),
    ));
    let mut reader = decoder.read_info().expect("a png");
    let mut pixels = vec![0; reader.output_buffer_size().unwrap_or(0)];
    reader.next_frame(&mut pixels).expect("pixels");
    // Hair is drawn: some pixels are the brown of the hair texture (red well above blue).
    let brown = pixels
        .chunks_exact(4)
        .filter(|p| p[0] as i32 - p[2] as i32 > 40 && p[0] < 200)
        .count();
    assert!(brown > 100, "{brown} hair pixels");
}

fn strands() -> Vec<Vec<Vec3>> {
    (0..5)
        .map(|s| {
            (0..4)
                .map(|k| Vec3::new(s as f32 * 0.1, 8.5 - k as f32 * 0.3, -0.2 - k as f32 * 0.2))
                .collect()
        })
        .collect()
}

fn tfx_bytes(strands: &[Vec<Vec3>]) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend(4.0f32.to_le_bytes());
    b.extend((strands.len() as u32).to_le_bytes());
    b.extend((strands[0].len() as u32).to_le_bytes());
    for offset in [160u32, 0, 0, 0, 0] {
        b.extend(offset.to_le_bytes());
    }
    b.extend([0u8; 128]);
    for s in strands {
        for (k, p) in s.iter().enumerate() {
            for v in [p.x, p.y, p.z, if k == 0 { 0.0 } else { 1.0 }] {
                b.extend(v.to_le_bytes());
            }
        }
    }
    b
}

fn hair_bytes(strands: &[Vec<Vec3>]) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend(b"HAIR");
    b.extend((strands.len() as u32).to_le_bytes());
    let n_points: usize = strands.iter().map(Vec::len).sum();
    b.extend((n_points as u32).to_le_bytes());
    b.extend(3u32.to_le_bytes()); // segments and points
    b.extend(0u32.to_le_bytes());
    b.extend([0u8; 108]);
    for s in strands {
        b.extend(((s.len() - 1) as u16).to_le_bytes());
    }
    for s in strands {
        for p in s {
            for v in [p.x, p.y, p.z] {
                b.extend(v.to_le_bytes());
            }
        }
    }
    b
}

fn data_bytes(strands: &[Vec<Vec3>]) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend((strands.len() as i32).to_le_bytes());
    for s in strands {
        b.extend((s.len() as i32).to_le_bytes());
        for p in s {
            for v in [p.x, p.y, p.z] {
                b.extend(v.to_le_bytes());
            }
        }
    }
    b
}

type Reader = fn(&[u8], &str) -> anyhow::Result<Vec<Vec<Vec3>>>;
type Writer = fn(&[Vec<Vec3>]) -> Vec<u8>;

fn readers() -> [(&'static str, Writer, Reader); 3] {
    [
        ("tfx", tfx_bytes, |b, n| read_tfx(b, n)),
        ("hair", hair_bytes, |b, n| read_hair(b, n)),
        ("data", data_bytes, |b, n| read_data(b, n)),
    ]
}

#[test]
fn every_strand_format_reads_back_what_was_written() {
    let strands = strands();
    for (ext, write, read) in readers() {
        let back = read(&write(&strands), ext).expect(ext);
        assert_eq!(back, strands, "{ext}");
    }
    // And through the CLI, onto the default head.
    let dir = temp_dir("formats");
    for (ext, write, _) in readers() {
        let path = dir.join(format!("groom.{ext}"));
        std::fs::write(&path, write(&strands)).expect("write");
        let report = import_json(&[
            "import",
            "--in",
            &path.display().to_string(),
            "--out",
            &dir.join(format!("{ext}.obj")).display().to_string(),
            "--json",
        ]);
        assert_eq!(report["n_input"].as_u64(), Some(5), "{ext}: {report}");
        assert!(report["n_strips"].as_u64() >= Some(1), "{ext}: {report}");
    }
}

#[test]
fn malformed_strand_files_name_the_file_and_the_offset() {
    let strands = strands();
    for (ext, write, read) in readers() {
        let good = write(&strands);
        // Every truncation is refused, never a panic or a silently shorter groom.
        for cut in [0, 3, 17, good.len() / 2, good.len() - 1] {
            let err = read(&good[..cut], "groom.x").expect_err(ext);
            let text = format!("{err:#}");
            assert!(
                text.contains("groom.x") && text.contains("offset"),
                "{ext} cut {cut}: {text}"
            );
        }
        // Non-finite coordinates.
        let mut bad = strands.clone();
        bad[2][1].y = f32::INFINITY;
        let err = read(&write(&bad), "groom.x").expect_err(ext);
        assert!(format!("{err:#}").contains("non-finite"), "{ext}: {err:#}");
    }
    // Format-specific garbage.
    let mut tfx = tfx_bytes(&strands);
    tfx[4..8].copy_from_slice(&0u32.to_le_bytes());
    assert!(
        format!("{:#}", read_tfx(&tfx[..], "a.tfx").expect_err("no strands")).contains("strands")
    );
    // A header promising far more than the file holds is refused without allocating for it.
    let mut tfx = tfx_bytes(&strands);
    tfx[4..8].copy_from_slice(&50_000_000u32.to_le_bytes());
    assert!(format!("{:#}", read_tfx(&tfx[..], "a.tfx").expect_err("short")).contains("offset"));
    let mut hair = hair_bytes(&strands);
    hair[4..8].copy_from_slice(&4_000_000_000u32.to_le_bytes());
    assert!(format!("{:#}", read_hair(&hair[..], "a.hair").expect_err("hairs")).contains("hairs"));
    let mut hair = hair_bytes(&strands);
    hair[0] = b'X';
    assert!(format!("{:#}", read_hair(&hair[..], "a.hair").expect_err("magic")).contains("HAIR"));
    let mut hair = hair_bytes(&strands);
    hair[8..12].copy_from_slice(&7u32.to_le_bytes());
    assert!(format!("{:#}", read_hair(&hair[..], "a.hair").expect_err("count")).contains("points"));
    let mut data = data_bytes(&strands);
    data[0..4].copy_from_slice(&(-3i32).to_le_bytes());
    assert!(
        format!(
            "{:#}",
            read_data(&data[..], "a.data").expect_err("negative")
        )
        .contains("negative")
    );
    let mut data = data_bytes(&strands);
    data.push(0);
    assert!(read_data(&data[..], "a.data").is_err(), "trailing bytes");
    // Through the CLI: a clear message and a non-zero exit.
    let dir = temp_dir("garbage");
    let path = dir.join("garbage.tfx");
    std::fs::write(&path, b"not a groom").expect("write");
    let out = hairbrush(&[
        "import",
        "--in",
        &path.display().to_string(),
        "--out",
        &dir.join("x.glb").display().to_string(),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("garbage.tfx") && stderr.contains("offset"),
        "{stderr}"
    );
    let obj = dir.join("broken.obj");
    std::fs::write(&obj, b"v 0 0 0\nv 1 0 nan_please\n").expect("write");
    let out = hairbrush(&[
        "import",
        "--in",
        &obj.display().to_string(),
        "--out",
        &dir.join("x.glb").display().to_string(),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("broken.obj") && stderr.contains("line 2"),
        "{stderr}"
    );
}
