//! `hairbrush train` and `hairbrush eval` as users meet them: a short training run writes weights and
//! their metadata (hash, database version), `eval --json` has the documented fields for the shipped
//! and a freshly trained network, damaged weights are refused clearly, and `suggest` names the
//! classifier it used.

mod common;
use common::{hairbrush, hairbrush_ok, temp_dir};

fn json_of(out: &std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

#[test]
fn eval_reports_the_documented_fields() {
    let report = json_of(&hairbrush(&["eval", "--per-count", "4", "--json"]));
    for field in [
        "top1",
        "top5",
        "baseline_top1",
        "baseline_top5",
        "inference_p50_us",
        "inference_p99_us",
    ] {
        let v = report[field].as_f64().unwrap_or(-1.0);
        assert!(v >= 0.0, "{field} in {report}");
    }
    assert_eq!(report["n_queries"].as_u64(), Some(20), "{report}");
    assert!(report["top5"].as_f64() >= report["top1"].as_f64());
    assert!(
        report["classifier"]
            .as_str()
            .unwrap_or("")
            .starts_with("pairnet-")
    );
}

/// Runs `hairbrush train` with `args`, which must succeed, and reads the metadata it wrote.
fn trained(args: &[&str], meta: &std::path::Path) -> serde_json::Value {
    let out = hairbrush(args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&std::fs::read(meta).expect("metadata")).expect("json")
}

#[test]
fn a_short_training_run_writes_weights_that_load() {
    let dir = temp_dir("train");
    let weights = dir.join("net.safetensors");
    let w = weights.display().to_string();
    // A short run (10 batches): the shipped recipe's path, end to end, in seconds.
    let short = [
        "train",
        "--epochs",
        "1",
        "--steps-per-epoch",
        "10",
        "--seed",
        "4",
    ];
    let meta = trained(
        &[&short[..], &["--out", w.as_str()]].concat(),
        &dir.join("net.json"),
    );
    assert_eq!(meta["format"], "hairbrush-pairnet");
    assert_eq!(meta["seed"], 4);
    assert_eq!(meta["steps"], 10);
    assert_eq!(meta["weights_sha256"].as_str().map(str::len), Some(64));
    assert_eq!(meta["database_digest"].as_str().map(str::len), Some(64));
    assert_eq!(
        meta["count_weights"].as_array().map(Vec::len),
        Some(10),
        "the strip counts' weights are recorded"
    );
    assert_eq!(meta["jitter_width"], 0.0, "the jitter's width is recorded");
    assert_eq!(meta["check"]["jitter_width"], 0.0, "and the check set's");
    // Training is deterministic: the same seed gives the same weights, byte for byte.
    let again = dir.join("again.safetensors");
    let out = hairbrush(&[&short[..], &["--out", again.to_string_lossy().as_ref()]].concat());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        std::fs::read(&again).expect("again"),
        std::fs::read(&weights).expect("weights")
    );
    // Averaging over the last step alone (a fraction that rounds up to one of the ten) is the
    // plain network.
    let last_only = dir.join("last-only.safetensors");
    hairbrush_ok(
        &[
            &short[..],
            &[
                "--average-last",
                "0.01",
                "--out",
                last_only.to_string_lossy().as_ref(),
            ],
        ]
        .concat(),
    );
    assert_eq!(
        std::fs::read(&last_only).expect("last-only"),
        std::fs::read(&weights).expect("weights")
    );
    let report = json_of(&hairbrush(&[
        "eval",
        "--weights",
        &w,
        "--per-count",
        "2",
        "--json",
    ]));
    assert_eq!(report["n_queries"].as_u64(), Some(10));
    // The held-out strips as the variations hold them, and with a correlated jitter; a width
    // outside 0..=1 is refused.
    for extra in [&["--undrawn"][..], &["--jitter-width", "0.06"][..]] {
        let args = [
            &["eval", "--weights", &w, "--per-count", "2", "--json"][..],
            extra,
        ]
        .concat();
        assert_eq!(json_of(&hairbrush(&args))["n_queries"].as_u64(), Some(10));
    }
    // Other widths: recorded in the metadata, and the weights load with them.
    let narrow = dir.join("narrow.safetensors");
    let n = narrow.display().to_string();
    let widths = [
        "--pair-hidden",
        "32",
        "--head-hidden",
        "16",
        "--out",
        n.as_str(),
    ];
    let meta = trained(
        &[&short[..], &widths[..]].concat(),
        &dir.join("narrow.json"),
    );
    assert_eq!(meta["config"]["pair_hidden"], 32);
    assert_eq!(meta["config"]["head_hidden"], 16);
    let args = ["eval", "--weights", &n, "--per-count", "2", "--json"];
    assert_eq!(json_of(&hairbrush(&args))["n_queries"].as_u64(), Some(10));
    for flag in ["--pair-hidden", "--head-hidden"] {
        let out = hairbrush(&["train", flag, "0", "--out", &w]);
        assert!(!out.status.success(), "{flag} 0 accepted");
        assert!(String::from_utf8_lossy(&out.stderr).contains(flag));
    }
    for cmd in [&["eval"][..], &["train", "--out", &w][..]] {
        let out = hairbrush(&[cmd, &["--jitter-width", "2"][..]].concat());
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("--jitter-width"), "{stderr}");
    }
    // Damaged weights: refused, naming the problem.
    let mut bytes = std::fs::read(&weights).expect("weights");
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&weights, bytes).expect("write");
    let out = hairbrush(&["eval", "--weights", &w, "--json"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("SHA-256"), "{stderr}");
    let out = hairbrush(&["train", "--epochs", "0", "--out", &w]);
    assert!(!out.status.success());
    let out = hairbrush(&["train", "--steps-per-epoch", "0", "--out", &w]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--steps-per-epoch"), "{stderr}");
    let out = hairbrush(&["train", "--average-last", "1.5", "--out", &w]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("--average-last"));
    for bad in ["1,2,3", "0,0,0,0,0,0,0,0,0,0", "1,1,1,1,1,1,1,1,1,1,1"] {
        let out = hairbrush(&["train", "--count-weights", bad, "--out", &w]);
        assert!(!out.status.success(), "{bad} accepted");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("--count-weights"), "{bad}: {stderr}");
    }
}

#[test]
fn suggest_names_the_classifier_it_used() {
    let guides = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/docs/guides/guides-ponytail.json"
    );
    for (flag, prefix) in [("network", "pairnet-"), ("baseline", "baseline-")] {
        let report = json_of(&hairbrush(&[
            "suggest",
            "--guides",
            guides,
            "--classifier",
            flag,
            "--json",
        ]));
        let name = report["classifier"].as_str().unwrap_or_default();
        assert!(name.starts_with(prefix), "{flag}: {report}");
        assert_eq!(report["top5"].as_array().map(Vec::len), Some(5), "{report}");
    }
}
