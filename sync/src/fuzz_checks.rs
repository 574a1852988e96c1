//! The properties the fuzz targets (`sync/fuzz`, `cargo +nightly fuzz run NAME`) check, callable on
//! stable too: `tests/decode_robustness.rs` runs them over seeded random and mutated inputs in CI.
//! Each panics only when a property fails.

use crate::protocol::Message;
use crate::{SessionDoc, parse_changes};
use hairbrush_core::session::{ActorId, Op};

/// The wire decoder never panics, and what it accepts re-encodes to the same bytes (compared as bytes:
/// a decoded presence may hold NaN, which `==` never equals; the relay refuses it afterwards).
pub fn message(data: &[u8]) {
    if let Ok(m) = Message::decode(data) {
        match Message::decode(&m.encode()) {
            Ok(again) => assert_eq!(
                again.encode(),
                m.encode(),
                "a message changed through encode/decode"
            ),
            Err(e) => panic!("an accepted message does not re-decode: {e}"),
        }
    }
}

/// The op decoder never panics; an op it accepts is valid and round-trips.
pub fn op(data: &[u8]) {
    if let Ok(op) = Op::decode(data) {
        if let Err(e) = op.validate() {
            panic!("a decoded op is invalid: {e}");
        }
        match op.encode().map(|b| Op::decode(&b)) {
            Ok(Ok(again)) => assert_eq!(again, op, "an op changed through encode/decode"),
            Ok(Err(e)) | Err(e) => panic!("an accepted op does not round-trip: {e}"),
        }
    }
}

/// Change parsing, applying and loading arbitrary bytes never panic.
pub fn changes(data: &[u8]) {
    let _ = parse_changes(data);
    if let Ok(mut doc) = SessionDoc::new("fuzz", ActorId::for_name("fuzz")) {
        let _ = doc.apply_changes(data);
    }
    let _ = SessionDoc::load(data, ActorId::for_name("fuzz"));
}
