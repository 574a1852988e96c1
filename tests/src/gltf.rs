//! Test support: runs the Khronos glTF-Validator (`tests/gltf`, installed with
//! `npm ci --prefix tests/gltf`) over files and fails with its report when any has errors. Shared by
//! the end-to-end tests here and the CLI tests of the app (included there by path).

use std::path::{Path, PathBuf};
use std::process::Command;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Validates `files`; panics with the validator's output when any has an error. Returns the number
/// of warnings over all files.
pub fn validate_gltf(files: &[PathBuf]) -> u64 {
    let root = workspace_root();
    let script = root.join("tests/gltf/validate.cjs");
    let module = root.join("tests/gltf/node_modules/gltf-validator");
    assert!(
        module.exists(),
        "the Khronos glTF-Validator is not installed: run `npm ci --prefix tests/gltf` (.ci/test.sh does)"
    );
    let out = Command::new("node")
        .arg(&script)
        .args(files)
        .output()
        .expect("node runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "glTF-Validator found errors:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut warnings = 0;
    for line in stdout.lines() {
        let report: serde_json::Value = serde_json::from_str(line).expect("validator prints json");
        assert_eq!(report["errors"], 0, "{line}");
        warnings += report["warnings"].as_u64().unwrap_or(0);
    }
    assert_eq!(stdout.lines().count(), files.len(), "one report per file");
    warnings
}
