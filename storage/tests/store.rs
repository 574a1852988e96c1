//! The store: sessions, the change log in order, snapshots, tokens with roles, and clear errors for
//! unknown sessions and damaged database files.

use hairbrush_storage::{BatchEntry, Role, Snapshot, StorageError, Store};
use std::path::PathBuf;

fn temp_db(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hairbrush-storage-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join("hb.sqlite")
}

/// A fresh store with sessions "a" and "b", and `first` as a's first change.
async fn two_sessions(name: &str, first: &[u8]) -> (Store, String, String) {
    let store = Store::open(&temp_db(name)).await.expect("opens");
    let a = store.create_session("a").await.expect("session").id;
    let b = store.create_session("b").await.expect("session").id;
    store
        .append_changes(&a, &[(first, 1)])
        .await
        .expect("append");
    (store, a, b)
}

#[tokio::test]
async fn changes_snapshots_and_tokens_round_trip() {
    let path = temp_db("roundtrip");
    let store = Store::open(&path).await.expect("opens");
    assert_eq!(store.schema_version().await.expect("version"), 1);
    let s = store.create_session("test").await.expect("session");
    assert_eq!(s.id.len(), 32);
    let seqs = store
        .append_changes(&s.id, &[(b"one", 1), (b"two", 2)])
        .await
        .expect("append");
    assert_eq!(seqs, vec![1, 2]);
    store
        .append_changes(&s.id, &[(b"three", 3)])
        .await
        .expect("append");
    let info = store.session(&s.id).await.expect("info");
    assert_eq!((info.n_changes, info.n_ops), (3, 6));
    let after = store.changes_after(&s.id, 1).await.expect("read");
    assert_eq!(
        after.iter().map(|c| c.bytes.as_slice()).collect::<Vec<_>>(),
        [&b"two"[..], b"three"]
    );
    store
        .save_snapshot(
            &s.id,
            &Snapshot {
                upto_seq: 2,
                n_ops: 3,
                bytes: b"snap".to_vec(),
            },
        )
        .await
        .expect("snapshot");
    assert_eq!(
        store
            .latest_snapshot(&s.id)
            .await
            .expect("snap")
            .map(|s| s.upto_seq),
        Some(2)
    );

    let editor = store
        .issue_token(&s.id, "ana", Role::Editor)
        .await
        .expect("token");
    let viewer = store
        .issue_token(&s.id, "sup", Role::Viewer)
        .await
        .expect("token");
    assert_ne!(editor, viewer);
    let grant = store
        .check_token(&editor)
        .await
        .expect("check")
        .expect("valid");
    assert_eq!((grant.user.as_str(), grant.role), ("ana", Role::Editor));
    assert!(
        !store
            .check_token(&viewer)
            .await
            .expect("check")
            .expect("valid")
            .role
            .can_write()
    );
    store.revoke_token(&editor).await.expect("revoke");
    assert!(store.check_token(&editor).await.expect("check").is_none());
    assert!(store.revoke_token(&editor).await.is_err(), "revoked twice");
    assert!(
        store
            .check_token("hb_made_up")
            .await
            .expect("check")
            .is_none()
    );
    store.close().await;

    // Reopening keeps everything; tokens are stored hashed only.
    let store = Store::open(&path).await.expect("reopens");
    assert_eq!(store.changes_after(&s.id, 0).await.expect("read").len(), 3);
    store.close().await;
    let raw = std::fs::read(&path).expect("db bytes");
    let needle = viewer.as_bytes();
    assert!(
        !raw.windows(needle.len()).any(|w| w == needle),
        "a token in clear"
    );
}

#[tokio::test]
async fn unknown_sessions_and_bad_arguments_are_errors() {
    let store = Store::open(&temp_db("unknown")).await.expect("opens");
    assert!(matches!(
        store.append_changes("nope", &[(b"x", 1)]).await,
        Err(StorageError::NotFound {
            what: "session",
            ..
        })
    ));
    assert!(store.issue_token("nope", "ana", Role::Owner).await.is_err());
    assert!(store.create_session("").await.is_err());
    assert!(Role::parse("admin").is_err());
}

#[tokio::test]
async fn a_damaged_database_file_is_a_clear_error() {
    let path = temp_db("damaged");
    let store = Store::open(&path).await.expect("opens");
    let s = store.create_session("x").await.expect("session");
    let big = vec![7u8; 200_000];
    for _ in 0..5 {
        store
            .append_changes(&s.id, &[(&big, 1)])
            .await
            .expect("append");
    }
    store.close().await;
    // Truncate the file to half (no WAL left after a clean close).
    let bytes = std::fs::read(&path).expect("read");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).expect("truncate");
    let err = Store::open(&path).await.expect_err("truncated");
    assert!(err.to_string().contains("hb.sqlite"), "{err}");
    // Garbage in place of a database.
    std::fs::write(&path, b"this is not a database, just some bytes ...................................................").expect("write");
    let err = Store::open(&path).await.expect_err("garbage");
    assert!(err.to_string().contains("hb.sqlite"), "{err}");
}

#[tokio::test]
async fn a_batch_across_sessions_is_one_transaction_with_per_session_seqs() {
    let (store, a, b) = two_sessions("batch", b"a1").await;
    let first: &[(&[u8], i64)] = &[(b"a2", 1), (b"a3", 2)];
    let second: &[(&[u8], i64)] = &[(b"b1", 1)];
    let third: &[(&[u8], i64)] = &[(b"a4", 1)];
    let seqs = store
        .append_batch(&[(&a, first), (&b, second), (&a, third)])
        .await
        .expect("batch");
    assert_eq!(seqs, vec![vec![2, 3], vec![1], vec![4]]);
    let bytes = |s: &str| {
        let store = store.clone();
        let s = s.to_string();
        async move {
            store
                .changes_after(&s, 0)
                .await
                .expect("changes")
                .into_iter()
                .map(|c| (c.seq, c.bytes))
                .collect::<Vec<_>>()
        }
    };
    assert_eq!(
        bytes(&a).await,
        vec![
            (1, b"a1".to_vec()),
            (2, b"a2".to_vec()),
            (3, b"a3".to_vec()),
            (4, b"a4".to_vec())
        ]
    );
    assert_eq!(bytes(&b).await, vec![(1, b"b1".to_vec())]);
    // An unknown session anywhere in the batch: nothing of the batch is stored.
    let err = store
        .append_batch(&[(&a, third), ("nosuch", second)])
        .await
        .expect_err("refused");
    assert!(matches!(err, StorageError::NotFound { .. }), "{err}");
    assert_eq!(bytes(&a).await.len(), 4);
}

#[tokio::test]
async fn a_batch_larger_than_one_statement_numbers_every_session_on_from_its_last_seq() {
    let (store, a, b) = two_sessions("big-batch", b"a0").await;
    // 1,300 rows in three statements, the two sessions interleaved entry by entry.
    let bodies: Vec<Vec<u8>> = (0..1300).map(|k: u32| k.to_le_bytes().to_vec()).collect();
    let pairs: Vec<Vec<(&[u8], i64)>> = bodies
        .chunks(10)
        .map(|c| c.iter().map(|b| (b.as_slice(), 1)).collect())
        .collect();
    let batch: Vec<BatchEntry<'_>> = pairs
        .iter()
        .enumerate()
        .map(|(k, p)| {
            (
                if k % 2 == 0 { a.as_str() } else { b.as_str() },
                p.as_slice(),
            )
        })
        .collect();
    let seqs = store.append_batch(&batch).await.expect("batch");
    let (mut next_a, mut next_b) = (2, 1);
    for (k, s) in seqs.iter().enumerate() {
        let next = if k % 2 == 0 { &mut next_a } else { &mut next_b };
        assert_eq!(*s, (*next..*next + 10).collect::<Vec<i64>>(), "entry {k}");
        *next += 10;
    }
    let stored = store.changes_after(&a, 1).await.expect("changes");
    assert_eq!(stored.len(), 650);
    for (k, c) in stored.iter().enumerate() {
        let entry = 2 * (k / 10);
        assert_eq!(c.seq, k as i64 + 2);
        assert_eq!(c.bytes, bodies[entry * 10 + k % 10], "change {k}");
    }
    // An unknown session after the first statement's rows: the transaction stores nothing.
    let mut late = batch.clone();
    late.push(("nosuch", pairs[0].as_slice()));
    let err = store.append_batch(&late).await.expect_err("refused");
    assert!(matches!(err, StorageError::NotFound { .. }), "{err}");
    assert_eq!(
        store.changes_after(&a, 0).await.expect("changes").len(),
        651
    );
    assert_eq!(
        store.changes_after(&b, 0).await.expect("changes").len(),
        650
    );
}
