//! Tidy checks of the workspace's architecture invariants (see ARCHITECTURE.md): `core` stays pure,
//! crates depend on each other only as layered, and every Rust file opens with its `//!` doc.

use hairbrush_tests::gltf::workspace_root;
use std::path::{Path, PathBuf};

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut entries: Vec<_> = entries.filter_map(|e| e.ok()).map(|e| e.path()).collect();
    entries.sort();
    for path in entries {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if path.is_dir() {
            if !["target", "node_modules", ".git", "fuzz"].contains(&name) && !name.starts_with('.')
            {
                rust_files(&path, out);
            }
        } else if name.ends_with(".rs") {
            out.push(path);
        }
    }
}

/// Dependency names listed in a `[dependencies]`-like table of a manifest.
fn dependencies(manifest: &str, table: &str) -> Vec<String> {
    let mut in_table = false;
    let mut out = Vec::new();
    for line in manifest.lines() {
        let line = line.trim();
        if line.starts_with('[') {
            in_table = line == format!("[{table}]");
            continue;
        }
        if in_table
            && !line.starts_with('#')
            && let Some((name, _)) = line.split_once('=')
        {
            // `name = ...` or `name.workspace = true`.
            let name = name.trim().split('.').next().unwrap_or("");
            out.push(name.trim_matches('"').to_string());
        }
    }
    out
}

fn manifest(krate: &str) -> String {
    std::fs::read_to_string(workspace_root().join(krate).join("Cargo.toml"))
        .expect("manifest reads")
}

#[test]
fn core_has_no_io_async_or_heavy_dependencies() {
    let allowed = [
        "glam",
        "libm",
        "rstar",
        "argmin",
        "argmin-math",
        "serde",
        "serde_json",
        "thiserror",
        "png",
        "sha2",
        "bytemuck",
        "postcard",
    ];
    for dep in dependencies(&manifest("core"), "dependencies") {
        assert!(
            allowed.contains(&dep.as_str()),
            "core depends on {dep}; core may use only small pure crates ({allowed:?}): move I/O, async, GPU \
             and ML code to the crates that own it"
        );
    }
    let mut files = Vec::new();
    rust_files(&workspace_root().join("core/src"), &mut files);
    let forbidden = [
        "std::fs",
        "std::net",
        "std::thread",
        "std::process",
        "tokio",
        "async fn",
        "std::env",
        "File::open",
    ];
    for file in files {
        let text = std::fs::read_to_string(&file).expect("reads");
        for word in forbidden {
            assert!(
                !text.contains(word),
                "{} uses {word}: core does no I/O, threads or async",
                file.display()
            );
        }
    }
}

#[test]
fn crates_are_layered() {
    for krate in ["models", "storage", "sync"] {
        let deps = dependencies(&manifest(krate), "dependencies");
        for other in [
            "hairbrush",
            "hairbrush-models",
            "hairbrush-storage",
            "hairbrush-sync",
            "hairbrush-tests",
        ] {
            assert!(
                !deps.iter().any(|d| d == other),
                "{krate} must not depend on {other}"
            );
        }
    }
    let core_deps = dependencies(&manifest("core"), "dependencies");
    assert!(
        !core_deps.iter().any(|d| d.starts_with("hairbrush")),
        "core depends on no other crate of ours"
    );
}

#[test]
fn every_rust_file_has_a_module_doc() {
    let mut files = Vec::new();
    rust_files(&workspace_root(), &mut files);
    assert!(files.len() > 20, "found only {} files", files.len());
    for file in files {
        let text = std::fs::read_to_string(&file).expect("reads");
        let first = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
        assert!(
            first.starts_with("//!"),
            "{} does not open with a `//!` module doc",
            file.display()
        );
    }
}

#[test]
fn top_level_is_the_product_layout() {
    let allowed = [
        "Cargo.toml",
        "Cargo.lock",
        "core",
        "sync",
        "app",
        "storage",
        "models",
        "tests",
        "README.md",
        ".ci",
        "ARCHITECTURE.md",
        "LICENSE",
        ".gitignore",
        ".git",
        "target",
    ];
    let mut names: Vec<String> = std::fs::read_dir(workspace_root())
        .expect("root lists")
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().to_string()))
        .collect();
    names.sort();
    for name in names {
        assert!(
            allowed.contains(&name.as_str()),
            "unexpected top-level entry {name}: the layout is fixed (see README)"
        );
    }
}
