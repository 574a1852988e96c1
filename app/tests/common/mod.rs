//! Shared helpers of the app's integration tests: running the `hairbrush` binary and scratch
//! directories. Each test binary uses a part of it.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output};

/// The binary, with the tests' own database cache (under the target folder: the tests neither
/// read nor fill the user's cache, and share one among themselves).
pub fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_hairbrush"));
    c.env(
        "HAIRBRUSH_CACHE_DIR",
        concat!(env!("CARGO_TARGET_TMPDIR"), "/hairbrush-cache"),
    )
    .env_remove("HAIRBRUSH_CACHE");
    c
}

/// Runs the binary with `args`.
pub fn hairbrush(args: &[&str]) -> Output {
    bin()
        .args(args)
        .output()
        .expect("the hairbrush binary runs")
}

/// Runs the binary with `args` and fails the test, showing its stderr, unless it succeeds.
pub fn hairbrush_ok(args: &[&str]) -> Output {
    let out = hairbrush(args);
    assert!(
        out.status.success(),
        "hairbrush {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// An empty scratch directory for one test (per process, so parallel runs do not collide).
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hairbrush-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// The last line of a successful command's stdout (panics with its stderr when it failed).
pub fn last_line(out: &Output) -> String {
    assert!(
        out.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .last()
        .unwrap_or_default()
        .to_string()
}
