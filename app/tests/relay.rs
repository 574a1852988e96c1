//! The collaboration commands end to end, as separate processes: `serve`, `token issue|revoke`,
//! `client` (two editors playing their parts of the demo script at once, then a viewer) and `replay`
//! agree on the mesh; a refused token or a viewer with a script exits non-zero with the reason; a
//! kill -9 of the server during a `loadtest` loses no acknowledged op (`loadtest-verify`).

mod common;
use common::{bin, hairbrush, last_line, temp_dir};
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

const DEMO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/sessions/demo.json");

/// Starts `serve` on `listen`; returns the process and its URL (from its first line).
fn serve(db: &Path, listen: &str) -> (Child, String) {
    let mut child = bin()
        .args([
            "serve",
            "--db",
            db.to_str().expect("utf-8"),
            "--listen",
            listen,
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("serve starts");
    let stdout = child.stdout.take().expect("stdout");
    let mut first = String::new();
    BufReader::new(stdout)
        .read_line(&mut first)
        .expect("first line");
    let url = first
        .trim()
        .strip_prefix("listening on ")
        .unwrap_or_else(|| panic!("first line is {first:?}"))
        .to_string();
    (child, url)
}

fn token(db: &Path, session: &str, user: &str, role: &str) -> String {
    last_line(&hairbrush(&[
        "token",
        "issue",
        "--db",
        db.to_str().expect("utf-8"),
        "--session",
        session,
        "--user",
        user,
        "--role",
        role,
    ]))
}

#[test]
fn editors_and_a_viewer_converge_with_the_replay_and_refusals_are_clear() {
    let dir = temp_dir("relay-clients");
    let db = dir.join("r.sqlite");
    let dbs = db.to_str().expect("utf-8");
    let session = last_line(&hairbrush(&["session", "new", "--db", dbs, "--name", "t"]));
    let (mut server, url) = serve(&db, "127.0.0.1:0");
    assert!(url.starts_with("ws://127.0.0.1:"), "{url}");
    let url = format!("{url}/{session}");
    let (ana, bo) = (
        token(&db, &session, "ana", "editor"),
        token(&db, &session, "bo", "editor"),
    );
    assert!(ana.starts_with("hb_") && ana.len() > 40, "{ana}");
    let play = |tok: &str, user: &str| {
        bin()
            .args([
                "client",
                "--url",
                &url,
                "--token",
                tok,
                "--user",
                user,
                "--script",
                DEMO,
                "--settle",
                "500",
                "--min-ops",
                "18",
                "--json",
            ])
            .output()
            .expect("client runs")
    };
    let (a, b) = std::thread::scope(|s| {
        let a = s.spawn(|| play(&ana, "ana"));
        let b = s.spawn(|| play(&bo, "bo"));
        (a.join().expect("ana"), b.join().expect("bo"))
    });
    let a: Value = serde_json::from_str(&last_line(&a)).expect("json");
    let b: Value = serde_json::from_str(&last_line(&b)).expect("json");
    let sup = token(&db, &session, "sup", "viewer");
    let v: Value = serde_json::from_str(&last_line(&hairbrush(&[
        "client", "--url", &url, "--token", &sup, "--settle", "200", "--json",
    ])))
    .expect("json");
    let replay: Value = serde_json::from_str(&last_line(&hairbrush(&[
        "replay",
        "--db",
        dbs,
        "--session",
        &session,
        "--json",
    ])))
    .expect("json");
    for (who, r) in [("ana", &a), ("bo", &b), ("viewer", &v)] {
        assert_eq!(
            r["mesh_hash"], replay["mesh_hash"],
            "{who}: {r} vs {replay}"
        );
        assert_eq!(r["n_ops"], replay["n_ops"], "{who}");
    }
    assert_eq!(replay["n_ops"].as_u64(), Some(18), "{replay}");
    assert_eq!(v["role"], "viewer");
    // Refusals: a viewer playing a script, a bad token, a revoked token.
    let out = hairbrush(&[
        "client", "--url", &url, "--token", &sup, "--user", "ana", "--script", DEMO, "--json",
    ]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("viewers cannot change"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = hairbrush(&["client", "--url", &url, "--token", "hb_nope", "--json"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("401"));
    last_line(&hairbrush(&[
        "token", "revoke", "--db", dbs, "--token", &sup,
    ]));
    let out = hairbrush(&["client", "--url", &url, "--token", &sup, "--json"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("invalid or revoked token"));
    let _ = server.kill();
    let _ = server.wait();
}

#[test]
fn a_kill_9_under_load_loses_no_acknowledged_op() {
    let dir = temp_dir("relay-kill9");
    let db = dir.join("r.sqlite");
    let dbs = db.to_str().expect("utf-8");
    let (mut server, url) = serve(&db, "127.0.0.1:0");
    let listen = url.trim_start_matches("ws://").to_string();
    let report = dir.join("report.json");
    let mut load = bin()
        .args([
            "loadtest",
            "--db",
            dbs,
            "--url",
            &url,
            "--sessions",
            "4",
            "--clients",
            "4",
            "--replicas",
            "2",
            "--rate",
            "10",
            "--seconds",
            "5",
            "--out",
            report.to_str().expect("utf-8"),
            "--json",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("loadtest starts");
    // Wait for the sending phase, then kill the server in the middle of it.
    let stderr = load.stderr.take().expect("stderr");
    let mut lines = BufReader::new(stderr).lines();
    let t0 = Instant::now();
    loop {
        match lines.next() {
            Some(Ok(l)) if l.contains("sending for") => break,
            Some(_) => {}
            None => panic!("the load test ended before sending"),
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "no sending phase");
    }
    std::thread::spawn(move || for _ in lines {});
    std::thread::sleep(Duration::from_millis(1500));
    server.kill().expect("kill -9");
    let _ = server.wait();
    std::thread::sleep(Duration::from_millis(300));
    let (mut server, _) = serve(&db, &listen);
    assert!(
        load.wait().expect("loadtest").success(),
        "the load test failed"
    );
    let r: Value = serde_json::from_slice(&std::fs::read(&report).expect("report")).expect("json");
    assert!(
        r["reconnects"].as_u64().unwrap_or(0) > 0,
        "clients reconnected: {r}"
    );
    assert!(r["acked"].as_u64().unwrap_or(0) > 100, "{}", r["acked"]);
    assert_eq!(
        r["acked"], r["sent"],
        "everything sent was acknowledged in the end"
    );
    let v: Value = serde_json::from_str(&last_line(&hairbrush(&[
        "loadtest-verify",
        "--db",
        dbs,
        "--report",
        report.to_str().expect("utf-8"),
        "--json",
    ])))
    .expect("json");
    assert_eq!(v["lost"], 0, "{v}");
    assert_eq!(v["checked"], r["acked"]);
    let _ = server.kill();
    let _ = server.wait();
}
