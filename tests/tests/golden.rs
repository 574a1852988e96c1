//! Golden-image tests of the renderer: a few styles rendered small and compared with reference PNGs
//! in `tests/golden/` under a perceptual tolerance. On failure `NAME-actual.png` and
//! `NAME-difference.png` are written beside the reference; `UPDATE_EXPECT=1` blesses new references.
//!
//! Tolerance, set on Mesa lavapipe (Vulkan llvmpipe, LLVM 15, Debian 12): a pixel differs when any
//! channel moves by more than 24/255; a render fails when more than 1.5 % of its pixels differ or its
//! mean absolute channel difference exceeds 2/255. Alpha-tested hair on another driver (a real GPU)
//! rasterises coverage differently and may need its own references.

use hairbrush_app::render::camera::{Camera, View};
use hairbrush_app::render::{Renderer, Scene, encode_png};
use hairbrush_core::db::{Curl, DEFAULT_SEED, Database};
use hairbrush_core::glam::Vec3;
use hairbrush_core::head::Head;
use hairbrush_tests::gltf::workspace_root;
use std::path::Path;

const SIZE: u32 = 192;
const CHANNEL_TOLERANCE: u8 = 24;
const MAX_DIFFERING: f64 = 0.015;
const MAX_MEAN_DIFFERENCE: f64 = 2.0;

fn decode_png(path: &Path) -> Option<(u32, u32, Vec<u8>)> {
    let file = std::fs::File::open(path).ok()?;
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .ok()?;
    let mut buf = vec![0; reader.output_buffer_size()?];
    let info = reader.next_frame(&mut buf).ok()?;
    if info.color_type != png::ColorType::Rgba || info.bit_depth != png::BitDepth::Eight {
        return None;
    }
    buf.truncate(info.buffer_size());
    Some((info.width, info.height, buf))
}

/// Compares with the reference; returns a failure description, writing the diagnostics images.
fn check(name: &str, pixels: &[u8]) -> Option<String> {
    let dir = workspace_root().join("tests/golden");
    let reference = dir.join(format!("{name}.png"));
    let png = encode_png(pixels, SIZE, SIZE).expect("encodes");
    if std::env::var_os("UPDATE_EXPECT").is_some() {
        std::fs::write(&reference, &png).expect("writes the reference");
        return None;
    }
    let Some((w, h, expected)) = decode_png(&reference) else {
        std::fs::write(dir.join(format!("{name}-actual.png")), &png).expect("writes");
        return Some(format!(
            "{name}: no readable reference at {} (UPDATE_EXPECT=1 creates it)",
            reference.display()
        ));
    };
    if (w, h) != (SIZE, SIZE) {
        return Some(format!(
            "{name}: reference is {w}x{h}, render is {SIZE}x{SIZE}"
        ));
    }
    let mut differing = 0usize;
    let mut total = 0u64;
    let mut difference = Vec::with_capacity(pixels.len());
    for (a, b) in pixels.chunks_exact(4).zip(expected.chunks_exact(4)) {
        let d = (0..3).map(|c| a[c].abs_diff(b[c])).max().unwrap_or(0);
        total += (0..3).map(|c| u64::from(a[c].abs_diff(b[c]))).sum::<u64>();
        if d > CHANNEL_TOLERANCE {
            differing += 1;
        }
        let v = d.saturating_mul(4);
        difference.extend_from_slice(&[v, v, v, 255]);
    }
    let n = (SIZE * SIZE) as f64;
    let fraction = differing as f64 / n;
    let mean = total as f64 / (n * 3.0);
    if fraction > MAX_DIFFERING || mean > MAX_MEAN_DIFFERENCE {
        std::fs::write(dir.join(format!("{name}-actual.png")), &png).expect("writes");
        std::fs::write(
            dir.join(format!("{name}-difference.png")),
            encode_png(&difference, SIZE, SIZE).expect("encodes"),
        )
        .expect("writes");
        return Some(format!(
            "{name}: {:.2} % of pixels differ (limit {:.1} %), mean difference {mean:.2}/255 (limit {MAX_MEAN_DIFFERENCE})",
            fraction * 100.0,
            MAX_DIFFERING * 100.0
        ));
    }
    None
}

/// Renders strips on the head from a view, framed the same way for every golden image.
fn render_strips(
    renderer: &Renderer,
    head: &Head,
    strips: &[hairbrush_core::strip::Strip],
    view: View,
) -> Vec<u8> {
    let frame = head.frame();
    let lo = frame.center - Vec3::new(1.3, 2.2, 1.3) * frame.radius;
    let hi = frame.center + Vec3::new(1.3, 1.2, 1.4) * frame.radius;
    let camera = Camera::framing(lo, hi, view.direction(), &frame);
    let scene = Scene {
        extra: None,
        head: Some(head.mesh()),
        hair: strips,
        hair_tint: [1.0; 3],
        ..Scene::default()
    };
    renderer
        .render(&scene, &camera, SIZE, SIZE)
        .expect("renders")
}

#[test]
fn renders_match_the_golden_images() {
    let renderer =
        Renderer::new().expect("a graphics adapter (install mesa-vulkan-drivers for lavapipe)");
    let head = Head::hm08().expect("head");
    let cases = [
        ("scalp-long-ponytail-high", 0, Curl::Straight, View::Left),
        ("scalp-medium-bangs", 0, Curl::Wavy, View::ThreeQuarter),
        ("beard-full", 0, Curl::Straight, View::Front),
    ];
    let mut failures = Vec::new();
    for (id, variation, curl, view) in cases {
        let style = Database::generate_style(&head, DEFAULT_SEED, id).expect("style");
        let strips = style.strips(&head, variation, curl).expect("strips");
        let pixels = render_strips(&renderer, &head, &strips, view);
        // Renders are deterministic on one driver.
        assert_eq!(
            pixels,
            render_strips(&renderer, &head, &strips, view),
            "{id}: two renders differ"
        );
        if let Some(f) = check(id, &pixels) {
            failures.push(f);
        }
    }
    assert!(
        failures.is_empty(),
        "golden images differ:\n{}",
        failures.join("\n")
    );
}

#[test]
fn the_comparison_catches_a_geometry_change() {
    // The tolerance must not be so loose that moving the hair passes: shift one style's hair and
    // compare it with the reference of the unshifted render.
    if std::env::var_os("UPDATE_EXPECT").is_some() {
        return;
    }
    let renderer = Renderer::new().expect("a graphics adapter");
    let head = Head::hm08().expect("head");
    let style = Database::generate_style(&head, DEFAULT_SEED, "scalp-medium-bangs").expect("style");
    let mut strips = style.strips(&head, 0, Curl::Wavy).expect("strips");
    for s in &mut strips {
        for p in s.points.iter_mut().skip(1) {
            *p += Vec3::new(0.0, -0.08, 0.0);
        }
    }
    let pixels = render_strips(&renderer, &head, &strips, View::ThreeQuarter);
    let failure = check("scalp-medium-bangs", &pixels);
    assert!(
        failure.is_some(),
        "a hair shift of 8 mm passed the golden comparison"
    );
    // Clean up the diagnostics this deliberate failure wrote.
    let dir = workspace_root().join("tests/golden");
    let _ = std::fs::remove_file(dir.join("scalp-medium-bangs-actual.png"));
    let _ = std::fs::remove_file(dir.join("scalp-medium-bangs-difference.png"));
}
