//! The session commands end to end: new → run-script → replay (recomputed and --trust-log, --until)
//! → export → import → replay gives the same mesh hash; bad scripts and files are clear errors that
//! lose nothing; a kill -9 during appends never loses a stored op.

mod common;
use common::{hairbrush, last_line, temp_dir};
use serde_json::Value;
use std::path::Path;

fn json_of(out: &std::process::Output) -> Value {
    serde_json::from_str(&last_line(out)).expect("one JSON line")
}

fn new_session(db: &Path) -> String {
    let db = db.to_str().expect("utf-8 path");
    last_line(&hairbrush(&["session", "new", "--db", db, "--name", "t"]))
}

/// `session run-script` of `script` into session `id` of the database `dbs`, plus `extra` flags.
fn run_script(dbs: &str, id: &str, script: &str, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "session",
        "run-script",
        "--db",
        dbs,
        "--session",
        id,
        "--script",
        script,
    ];
    args.extend_from_slice(extra);
    hairbrush(&args)
}

const DEMO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/sessions/demo.json");

#[test]
fn a_scripted_session_replays_exports_and_imports_to_the_same_meshes() {
    let dir = temp_dir("sessions");
    let db = dir.join("s.sqlite");
    let dbs = db.to_str().expect("utf-8");
    let id = new_session(&db);
    assert_eq!(id.len(), 32, "{id}");
    let played = json_of(&run_script(dbs, &id, DEMO, &["--json"]));
    let n_ops = played["n_ops"].as_u64().expect("n_ops");
    assert!(
        played["n_strips"].as_u64().expect("n_strips") > 500,
        "{played}"
    );
    let replay = |extra: &[&str]| {
        let mut args = vec!["replay", "--db", dbs, "--session", &id, "--json"];
        args.extend_from_slice(extra);
        json_of(&hairbrush(&args))
    };
    let full = replay(&[]);
    assert_eq!(full["mesh_hash"], played["mesh_hash"]);
    assert_eq!(full["n_ops"].as_u64(), Some(n_ops));
    assert_eq!(replay(&["--trust-log"])["mesh_hash"], played["mesh_hash"]);
    let early = replay(&["--until", "3"]);
    assert_eq!(early["n_ops"], 3);
    assert_ne!(early["mesh_hash"], played["mesh_hash"]);
    // Export, import into another database, replay there.
    let log = dir.join("s.automerge");
    let logs = log.to_str().expect("utf-8");
    last_line(&hairbrush(&[
        "session",
        "export",
        "--db",
        dbs,
        "--session",
        &id,
        "--out",
        logs,
    ]));
    let other = dir.join("other.sqlite");
    let others = other.to_str().expect("utf-8");
    let imported = last_line(&hairbrush(&[
        "session", "import", "--db", others, "--in", logs,
    ]));
    assert_eq!(imported, id);
    let again = json_of(&hairbrush(&[
        "replay",
        "--db",
        others,
        "--session",
        &id,
        "--json",
        "--out",
        dir.join("s.glb").to_str().expect("utf-8"),
    ]));
    assert_eq!(again["mesh_hash"], played["mesh_hash"]);
    assert!(dir.join("s.glb").exists());
    // Importing twice is refused.
    let twice = hairbrush(&["session", "import", "--db", others, "--in", logs]);
    assert!(!twice.status.success());
}

#[test]
fn bad_scripts_and_files_are_clear_errors_that_lose_nothing() {
    let dir = temp_dir("sessions-bad");
    let db = dir.join("s.sqlite");
    let dbs = db.to_str().expect("utf-8");
    let id = new_session(&db);
    let script = dir.join("bad.json");
    // Two good strokes, then a giant coordinate: the first two are stored.
    std::fs::write(
        &script,
        r#"{"users": ["ana"], "ops": [
          {"user": "ana", "op": "stroke", "points": [[0.0, 8.5, 0.6], [0.0, 8.3, 0.9], [0.0, 7.9, 1.1]]},
          {"user": "ana", "op": "stroke", "role": "manual", "points": [[0.3, 8.5, 0.5], [0.4, 8.2, 0.8]]},
          {"user": "ana", "op": "stroke", "points": [[0.0, 8.5, 0.6], [1e30, 8.3, 0.9]]},
          {"user": "ana", "op": "undo"}
        ]}"#,
    )
    .expect("write");
    let out = run_script(dbs, &id, script.to_str().expect("utf-8"), &["--json"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("script step 2") && err.contains("2 ops before it are stored"),
        "{err}"
    );
    let replay = json_of(&hairbrush(&[
        "replay",
        "--db",
        dbs,
        "--session",
        &id,
        "--json",
    ]));
    assert_eq!(
        replay["n_ops"], 4,
        "2 set-up ops and the 2 good strokes: {replay}"
    );
    assert_eq!(replay["n_strips"], 1);
    // A script that is not JSON, an unknown user, an unknown session.
    for (body, needle) in [
        ("{\"users\": [", "parsing"),
        (
            r#"{"users": ["ana"], "ops": [{"user": "bo", "op": "undo"}]}"#,
            "listed",
        ),
    ] {
        std::fs::write(&script, body).expect("write");
        let out = run_script(dbs, &id, script.to_str().expect("utf-8"), &[]);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{err}");
    }
    let out = hairbrush(&["replay", "--db", dbs, "--session", "nope", "--json"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown session"));
    // A corrupt automerge file is refused on import.
    let corrupt = dir.join("c.automerge");
    std::fs::write(&corrupt, b"\x85\x6f\x4a\x83 definitely not a document").expect("write");
    let out = hairbrush(&[
        "session",
        "import",
        "--db",
        dbs,
        "--in",
        corrupt.to_str().expect("utf-8"),
    ]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("corrupt"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Still intact.
    let replay = json_of(&hairbrush(&[
        "replay",
        "--db",
        dbs,
        "--session",
        &id,
        "--json",
    ]));
    assert_eq!(replay["n_ops"], 4);
}

#[test]
fn kill_9_during_appends_loses_no_reported_op() {
    use std::io::{BufRead, BufReader};
    use std::process::Stdio;
    let dir = temp_dir("sessions-kill");
    let db = dir.join("s.sqlite");
    let dbs = db.to_str().expect("utf-8");
    let id = new_session(&db);
    // Many cheap manual strokes: several durable batches.
    let steps: Vec<String> = (0..3000)
        .map(|k| {
            let x = (k % 50) as f32 * 0.01 - 0.25;
            format!(
                r#"{{"user": "ana", "op": "stroke", "role": "manual", "points": [[{x}, 8.6, 0.5], [{x}, 8.3, 0.8], [{x}, 7.9, 1.0]]}}"#
            )
        })
        .collect();
    let script = dir.join("long.json");
    std::fs::write(
        &script,
        format!(r#"{{"users": ["ana"], "ops": [{}]}}"#, steps.join(",")),
    )
    .expect("write");
    let mut child = common::bin()
        .args([
            "session",
            "run-script",
            "--db",
            dbs,
            "--session",
            &id,
            "--script",
            script.to_str().expect("utf-8"),
            "--classifier",
            "baseline",
        ])
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .expect("spawn");
    let stderr = child.stderr.take().expect("stderr");
    let mut reported = 0u64;
    for line in BufReader::new(stderr).lines() {
        let line = line.expect("line");
        if let Some(n) = line
            .strip_prefix("stored ")
            .and_then(|r| r.strip_suffix(" ops"))
        {
            reported = n.parse().expect("count");
            if reported >= 500 {
                break;
            }
        }
    }
    child.kill().expect("kill -9");
    let _ = child.wait();
    assert!(reported >= 500, "the script never reported a stored batch");
    let replay = json_of(&hairbrush(&[
        "replay",
        "--db",
        dbs,
        "--session",
        &id,
        "--json",
    ]));
    let n = replay["n_ops"].as_u64().expect("n_ops");
    assert!(
        n >= reported,
        "{n} ops after the crash, {reported} were reported stored"
    );
    assert!(n < 3002, "the kill came too late to test anything ({n})");
}
