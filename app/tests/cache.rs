//! The database cache: a command reads back what an earlier one generated (the database, the
//! head's level set and coarse distance grid, the suggestion engine's clear reaches), gets the same database bit for bit (and so the same
//! suggestion), and never uses a cut or altered file; old files go.

use hairbrush_app::context::{DbCache, World};
use hairbrush_core::db::DEFAULT_SEED;
use std::process::Command;

mod common;
use common::temp_dir;

fn suggest(cache_dir: &std::path::Path) -> (serde_json::Value, String) {
    let guides = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/guides/guides-long.json");
    let out = Command::new(env!("CARGO_BIN_EXE_hairbrush"))
        .args(["suggest", "--guides", guides, "--json"])
        .env("HAIRBRUSH_CACHE_DIR", cache_dir)
        .env_remove("HAIRBRUSH_CACHE")
        .output()
        .expect("the hairbrush binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "suggest failed: {stderr}");
    let json = serde_json::from_slice(&out.stdout).expect("suggest prints JSON");
    (json, stderr)
}

fn cache_files(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    files.sort();
    files
}

#[test]
fn a_second_command_reads_the_database_back_and_suggests_the_same() {
    let dir = temp_dir("db-cache-cli");
    let (first, _) = suggest(&dir);
    let files = cache_files(&dir);
    let name = |p: &std::path::PathBuf| p.file_name().map(|n| n.to_string_lossy().into_owned());
    let names: Vec<String> = files.iter().filter_map(name).collect();
    assert_eq!(
        names.len(),
        4,
        "the database, the head's coarse distance grid and its level set, the clear reaches: \
         {names:?}"
    );
    assert!(
        names[0].starts_with("db-2019-")
            && names[1].starts_with("grid-hm08-")
            && names[2].starts_with("head-hm08-")
            && names[3].starts_with("reach-")
    );
    let (second, stderr) = suggest(&dir);
    assert_eq!(first["mesh_hash"], second["mesh_hash"]);
    assert_eq!(first["style"], second["style"]);
    assert!(!stderr.contains("not used"), "{stderr}");
    // An altered file is refused, said on stderr, and replaced; the result does not change.
    for file in &files {
        let mut bytes = std::fs::read(file).expect("cache file");
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0x40;
        std::fs::write(file, &bytes).expect("altering the cache file");
        let (third, stderr) = suggest(&dir);
        assert!(
            stderr.contains("not used") && stderr.contains("checksum"),
            "{}: {stderr}",
            file.display()
        );
        assert_eq!(first["mesh_hash"], third["mesh_hash"]);
        let (fourth, stderr) = suggest(&dir);
        assert!(
            !stderr.contains("not used"),
            "the file was rewritten: {stderr}"
        );
        assert_eq!(first["mesh_hash"], fourth["mesh_hash"]);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_cached_world_equals_the_generated_one_and_old_files_are_pruned() {
    let dir = temp_dir("db-cache-world");
    // Files of other builds, older than anything written now.
    for k in 0..6 {
        let f = dir.join(format!("db-{DEFAULT_SEED}-old{k}.bin"));
        std::fs::write(&f, b"stale").expect("stale file");
        let t = std::time::SystemTime::UNIX_EPOCH + std::time::Duration::from_secs(1_000 + k);
        std::fs::File::options()
            .write(true)
            .open(&f)
            .and_then(|h| h.set_modified(t))
            .expect("setting mtime");
    }
    let cache = DbCache::in_dir(dir.clone()).expect("this build can be identified");
    let generated = World::load_from(DEFAULT_SEED, Some(2), Some(&cache)).expect("generated");
    assert!(generated.db_cached.is_none());
    let path = cache.path(DEFAULT_SEED);
    assert!(path.exists());
    let files: Vec<_> = cache_files(&dir)
        .into_iter()
        .filter(|p| p.to_string_lossy().contains("/db-"))
        .collect();
    assert_eq!(files.len(), DbCache::KEEP, "{files:?}");
    assert!(files.contains(&path));
    assert!(cache.head_path().exists());
    assert!(cache.grid_path().exists());
    assert!(generated.head.has_distance_grid());
    let cached = World::load_from(DEFAULT_SEED, Some(2), Some(&cache)).expect("read back");
    assert!(cached.head.has_distance_grid(), "the grid is read back");
    assert_eq!(
        cached.head.distance_grid_bytes(),
        generated.head.distance_grid_bytes()
    );
    assert_eq!(cached.db_cached.as_deref(), Some(path.as_path()));
    assert!(cached.db == generated.db, "the cached database differs");
    // The clear reaches are read back, and every engine the world makes has taken them all.
    assert!(cache.reach_path(generated.digest()).exists());
    let reaches = generated
        .clear_reaches
        .as_deref()
        .expect("made for the cache");
    assert_eq!(cached.clear_reaches.as_deref(), Some(reaches));
    let engine = cached.engine(hairbrush_core::suggest::SuggestConfig::default());
    assert_eq!(engine.adopt_clear_reaches(reaches).expect("they fit"), 0);
    assert_eq!(engine.clear_reach_bytes(), reaches);
    assert_eq!(cached.digest(), generated.digest());
    assert_eq!(cached.digest(), generated.db.digest_hex());
    // A file cut short is not used either.
    let bytes = std::fs::read(&path).expect("cache file");
    std::fs::write(&path, &bytes[..bytes.len() - 100]).expect("cutting");
    let again = World::load_from(DEFAULT_SEED, Some(2), Some(&cache)).expect("generated again");
    assert!(again.db_cached.is_none());
    assert!(again.db == generated.db);
    let _ = std::fs::remove_dir_all(&dir);
}
