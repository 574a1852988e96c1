//! The fuzz targets' properties on stable, in CI: seeded random bytes and mutations (bit flips,
//! truncations, splices, length-field edits) of valid messages, ops and changes never panic the
//! decoders, and what they accept round-trips. `FUZZ_CASES` sets the number of cases per target
//! (default 3,000).

use hairbrush_core::brush::{BrushKind, BrushParams, Stroke};
use hairbrush_core::glam::Vec3;
use hairbrush_core::rng::SplitMix64;
use hairbrush_core::session::{ActorId, OpBody, OpMaker, StrokeRole};
use hairbrush_sync::SessionDoc;
use hairbrush_sync::fuzz_checks;
use hairbrush_sync::protocol::{Message, Presence};

fn cases() -> usize {
    std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3000)
}

fn mutate(rng: &mut SplitMix64, seed: &[u8]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        match rng.below(5) {
            0 if !b.is_empty() => {
                let i = rng.below(b.len());
                b[i] ^= 1 << rng.below(8);
            }
            1 => b.truncate(rng.below(b.len() + 1)),
            2 if !b.is_empty() => {
                let i = rng.below(b.len());
                b[i] = [0, 0x7f, 0x80, 0xff][rng.below(4)];
            }
            3 => {
                let at = rng.below(b.len() + 1);
                let extra: Vec<u8> = (0..rng.below(16)).map(|_| rng.below(256) as u8).collect();
                b.splice(at..at, extra);
            }
            _ => {
                let at = rng.below(b.len() + 1);
                b.splice(at..at, [0xff, 0xff, 0xff, 0xff, 0x0f]);
            }
        }
    }
    b
}

/// Valid encodings to mutate: messages, ops, changes.
type Seeds = (Vec<Vec<u8>>, Vec<Vec<u8>>, Vec<Vec<u8>>);

fn seeds() -> Seeds {
    let actor = ActorId::for_name("ana");
    let mut maker = OpMaker::new(actor);
    let op = maker.op(
        "ana",
        1,
        OpBody::Stroke {
            role: StrokeRole::Guide,
            stroke: Stroke {
                brush: BrushKind::Spin,
                mirror: true,
                points: vec![Vec3::new(0.0, 8.0, 0.5), Vec3::new(0.1, 7.5, 0.7)],
                params: BrushParams::default(),
            },
        },
    );
    let undo = maker.op("ana", 2, OpBody::Undo { target: op.id });
    let mut doc = SessionDoc::new("s", actor).expect("doc");
    let change = doc.append(&[op.clone(), undo.clone()]).expect("append");
    let messages = vec![
        Message::Changes(vec![change.clone()]).encode(),
        Message::Ack(vec![[7; 32]]).encode(),
        Message::Presence(Presence {
            pose: Some([0.0, 1.0, 2.0, 0.0, 0.0, 0.0, 1.0]),
            cursor: Some([0.0, 8.0, 0.5]),
            stroke: vec![[0.0, 8.0, 0.5]; 3],
        })
        .encode(),
        Message::Welcome {
            session: "s".into(),
            user: "ana".into(),
            role: "editor".into(),
            n_ops: 3,
        }
        .encode(),
        Message::Error {
            code: 4000,
            message: "x".into(),
        }
        .encode(),
    ];
    let ops = vec![op.encode().expect("op"), undo.encode().expect("op")];
    let changes = vec![change, doc.save()];
    (messages, ops, changes)
}

#[test]
fn decoders_survive_random_and_mutated_input() {
    let (messages, ops, changes) = seeds();
    let mut rng = SplitMix64::new(0x5eed);
    for i in 0..cases() {
        let random: Vec<u8> = (0..rng.below(64)).map(|_| rng.below(256) as u8).collect();
        fuzz_checks::message(&random);
        fuzz_checks::op(&random);
        let m = mutate(&mut rng, &messages[i % messages.len()]);
        fuzz_checks::message(&m);
        let o = mutate(&mut rng, &ops[i % ops.len()]);
        fuzz_checks::op(&o);
        if i % 4 == 0 {
            // Automerge work is slower: a quarter of the cases.
            fuzz_checks::changes(&random);
            let c = mutate(&mut rng, &changes[i % changes.len()]);
            fuzz_checks::changes(&c);
        }
    }
    // Found by `cargo fuzz run message`: a presence with NaN coordinates round-trips as bytes.
    fuzz_checks::message(&[
        0x01, 0x05, 0x00, 0x01, 0x03, 0x01, 0xff, 0xe9, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff,
        0xff, 0x00,
    ]);
    // The unmutated seeds are accepted.
    for m in &messages {
        assert!(Message::decode(m).is_ok());
    }
}
