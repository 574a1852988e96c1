//! Stored-log regression tests: every fixture in `tests/fixtures/` replays (recomputing each accept,
//! and again from the stored geometry) to its expected mesh hash and summary.

use hairbrush_tests::sessions::{FIXTURES, check};

#[test]
fn stored_logs_replay_to_their_expected_meshes() {
    let mut failures = Vec::new();
    for name in FIXTURES {
        if let Err(e) = check(name) {
            failures.push(format!("{name}: {e:#}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

#[test]
fn every_fixture_file_is_known() {
    let dir = hairbrush_tests::sessions::fixtures_dir();
    for entry in std::fs::read_dir(&dir).expect("fixtures dir") {
        let name = entry
            .expect("entry")
            .file_name()
            .to_string_lossy()
            .into_owned();
        let Some(stem) = name.strip_suffix(".automerge") else {
            continue;
        };
        assert!(
            FIXTURES.contains(&stem) || stem.starts_with("random-seed-"),
            "{name} is not in FIXTURES"
        );
    }
}
