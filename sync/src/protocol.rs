//! The relay's wire format: one binary WebSocket message is one [`Message`], a version byte and then
//! the message in postcard. Decoding never panics and refuses anything malformed with an error that
//! says what was wrong (the fuzz target `message` runs [`Message::decode`] on arbitrary bytes).
//!
//! A session's changes travel two ways. Catch-up (joining, reconnecting) runs automerge's sync
//! protocol ([`Message::Sync`]); live edits travel as the automerge changes themselves
//! ([`Message::Changes`]): a client sends each change it makes, the server stores it durably, then
//! acknowledges it to the sender ([`Message::Ack`]) and forwards it to everyone else.

use serde::{Deserialize, Serialize};

/// Version of the wire format (the first byte of every message).
pub const PROTOCOL_VERSION: u8 = 1;

/// Largest WebSocket message either side accepts (catch-up of a big session is the largest).
pub const MAX_MESSAGE_BYTES: usize = 16 << 20;

/// Largest WebSocket frame either side accepts.
pub const MAX_FRAME_BYTES: usize = 1 << 20;

/// Most points of a stroke in progress relayed as presence.
pub const MAX_PRESENCE_POINTS: usize = 4096;

/// The WebSocket settings both sides use: bounded message, frame and write-buffer sizes, and small
/// read buffers (tungstenite zeroes its read buffer as it grows; 128 KiB per read across hundreds of
/// connections was a tenth of the relay's CPU).
pub fn ws_config() -> tokio_tungstenite::tungstenite::protocol::WebSocketConfig {
    tokio_tungstenite::tungstenite::protocol::WebSocketConfig::default()
        .max_message_size(Some(MAX_MESSAGE_BYTES))
        .max_frame_size(Some(MAX_FRAME_BYTES))
        .read_buffer_size(16 * 1024)
        .write_buffer_size(16 * 1024)
        .max_write_buffer_size(2 * MAX_MESSAGE_BYTES + (1 << 20))
}

/// Close codes the server uses (besides the standard 1000, 1001, 1009, 1011).
pub mod close {
    /// The peer sent something that is not a valid message.
    pub const INVALID_MESSAGE: u16 = 4000;
    /// The connection's token was revoked.
    pub const REVOKED: u16 = 4001;
    /// The peer's role does not allow what it tried (a viewer writing).
    pub const FORBIDDEN: u16 = 4003;
    /// The peer sent more than its rate limit allows.
    pub const RATE_LIMITED: u16 = 4029;
    /// The peer did not keep up with what the server sends: reconnect and catch up.
    pub const TOO_SLOW: u16 = 4013;
    /// The peer was silent for longer than the idle timeout.
    pub const IDLE: u16 = 4008;
    /// A change the peer sent was refused (invalid or forged op).
    pub const REFUSED: u16 = 4022;
}

/// A user's ephemeral state, relayed to the others of the room and never stored.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Presence {
    /// Controller or camera pose: position (x, y, z) then rotation quaternion (x, y, z, w).
    pub pose: Option<[f32; 7]>,
    /// Where the user points on the head.
    pub cursor: Option<[f32; 3]>,
    /// The points of the stroke being drawn, if any.
    pub stroke: Vec<[f32; 3]>,
}

impl Presence {
    /// Refuses NaN/infinite coordinates and oversized strokes.
    pub fn validate(&self) -> Result<(), String> {
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite() && x.abs() < 1e6);
        if self.pose.as_ref().is_some_and(|p| !finite(p))
            || self.cursor.as_ref().is_some_and(|c| !finite(c))
            || !self.stroke.iter().all(|p| finite(p))
        {
            return Err("presence has NaN, infinite or huge coordinates".into());
        }
        if self.stroke.len() > MAX_PRESENCE_POINTS {
            return Err(format!(
                "presence stroke has {} points (at most {MAX_PRESENCE_POINTS})",
                self.stroke.len()
            ));
        }
        Ok(())
    }
}

/// One message, either direction (the server refuses server-only kinds from clients).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Message {
    /// Server → client, first message after the handshake.
    Welcome {
        /// Session id.
        session: String,
        /// The user the token belongs to.
        user: String,
        /// "owner", "editor" or "viewer".
        role: String,
        /// Ops the server holds.
        n_ops: u64,
    },
    /// An automerge sync-protocol message (catch-up), either direction.
    Sync(#[serde(with = "byte_fields::one")] Vec<u8>),
    /// Server → client: the server has nothing more to say in the sync protocol.
    SyncDone,
    /// Automerge changes: a client's new edits, or (server → client) others' durable edits.
    Changes(#[serde(with = "byte_fields::many")] Vec<Vec<u8>>),
    /// Server → client: these changes of yours are durable (SHA-256 change hashes).
    Ack(Vec<[u8; 32]>),
    /// Client → server: my presence.
    Presence(Presence),
    /// Server → client: a user's presence.
    PeerPresence {
        /// Who.
        user: String,
        /// Connection number (a user may be connected twice).
        peer: u64,
        /// Their state.
        presence: Presence,
    },
    /// Server → client: a peer left.
    PeerLeft {
        /// Who.
        user: String,
        /// Connection number.
        peer: u64,
    },
    /// Server → client: something the client sent was refused; the connection may stay open.
    Error {
        /// A close code of [`close`] saying what kind of refusal.
        code: u16,
        /// Human-readable reason.
        message: String,
    },
    /// Keep-alive with a nonce; answered by `Pong`.
    Ping(u64),
    /// Answer to `Ping`.
    Pong(u64),
}

/// Byte strings as serde bytes instead of sequences of `u8`: postcard writes both as a varint
/// length and the raw bytes, so the wire format is the same, but a byte string is copied in one go
/// where a sequence went through serde one element at a time (a tenth of a loaded relay's and of a
/// client's CPU went there).
mod byte_fields {
    use serde::de::{Error, Visitor};
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use std::fmt;

    /// One byte string, borrowed (serialising).
    struct Borrowed<'a>(&'a [u8]);

    impl Serialize for Borrowed<'_> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            s.serialize_bytes(self.0)
        }
    }

    /// One byte string, owned (deserialising).
    struct Owned(Vec<u8>);

    impl<'de> Deserialize<'de> for Owned {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            struct OwnedVisitor;
            impl Visitor<'_> for OwnedVisitor {
                type Value = Vec<u8>;

                fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                    f.write_str("a byte string")
                }

                fn visit_bytes<E: Error>(self, v: &[u8]) -> Result<Vec<u8>, E> {
                    Ok(v.to_vec())
                }

                fn visit_byte_buf<E: Error>(self, v: Vec<u8>) -> Result<Vec<u8>, E> {
                    Ok(v)
                }
            }
            d.deserialize_byte_buf(OwnedVisitor).map(Owned)
        }
    }

    pub mod one {
        use super::*;

        pub fn serialize<S: Serializer>(v: &[u8], s: S) -> Result<S::Ok, S::Error> {
            Borrowed(v).serialize(s)
        }

        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
            Owned::deserialize(d).map(|o| o.0)
        }
    }

    pub mod many {
        use super::*;

        pub fn serialize<S: Serializer>(v: &[Vec<u8>], s: S) -> Result<S::Ok, S::Error> {
            s.collect_seq(v.iter().map(|b| Borrowed(b)))
        }

        /// serde's `Vec` bounds what a peer's length claims may allocate up front.
        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<Vec<u8>>, D::Error> {
            Vec::<Owned>::deserialize(d).map(|v| v.into_iter().map(|o| o.0).collect())
        }
    }
}

impl Message {
    /// Encodes: version byte, then postcard.
    pub fn encode(&self) -> Vec<u8> {
        let out = vec![PROTOCOL_VERSION];
        // postcard into a Vec cannot fail for these types (no maps with non-string keys, no
        // unsupported serde features); an error would be a bug, answered with an empty payload that
        // the peer refuses.
        match postcard::to_extend(self, out) {
            Ok(v) => v,
            Err(_) => vec![PROTOCOL_VERSION],
        }
    }

    /// Decodes one message; refuses other versions, truncated or trailing bytes, oversized input.
    pub fn decode(bytes: &[u8]) -> Result<Self, String> {
        if bytes.len() > MAX_MESSAGE_BYTES {
            return Err(format!(
                "message of {} bytes exceeds {MAX_MESSAGE_BYTES}",
                bytes.len()
            ));
        }
        let Some((&version, body)) = bytes.split_first() else {
            return Err("empty message".into());
        };
        if version != PROTOCOL_VERSION {
            return Err(format!(
                "protocol version {version}, this build speaks {PROTOCOL_VERSION}"
            ));
        }
        let (msg, rest) = postcard::take_from_bytes::<Message>(body)
            .map_err(|e| format!("malformed message: {e}"))?;
        if !rest.is_empty() {
            return Err(format!("{} trailing bytes after the message", rest.len()));
        }
        Ok(msg)
    }

    /// Short name for logs and errors.
    pub fn kind(&self) -> &'static str {
        match self {
            Message::Welcome { .. } => "welcome",
            Message::Sync(_) => "sync",
            Message::SyncDone => "sync-done",
            Message::Changes(_) => "changes",
            Message::Ack(_) => "ack",
            Message::Presence(_) => "presence",
            Message::PeerPresence { .. } => "peer-presence",
            Message::PeerLeft { .. } => "peer-left",
            Message::Error { .. } => "error",
            Message::Ping(_) => "ping",
            Message::Pong(_) => "pong",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn long(n: usize, salt: u8) -> Vec<u8> {
        (0..n).map(|i| (i as u8).wrapping_mul(31) ^ salt).collect()
    }

    #[test]
    fn byte_strings_keep_the_wire_format_of_byte_sequences() {
        // What the messages encoded to when the fields were plain sequences of u8: postcard's
        // encoding of the Vec itself, after the version byte and the variant index.
        let changes = vec![long(3, 1), Vec::new(), long(300, 7)];
        let sync = long(200, 9);
        let mut want_changes = vec![PROTOCOL_VERSION, 3];
        want_changes.extend(postcard::to_allocvec(&changes).expect("postcard"));
        let mut want_sync = vec![PROTOCOL_VERSION, 1];
        want_sync.extend(postcard::to_allocvec(&sync).expect("postcard"));
        let got_changes = Message::Changes(changes.clone()).encode();
        let got_sync = Message::Sync(sync.clone()).encode();
        assert_eq!(got_changes, want_changes);
        assert_eq!(got_sync, want_sync);
        assert_eq!(
            Message::decode(&want_changes),
            Ok(Message::Changes(changes))
        );
        assert_eq!(Message::decode(&want_sync), Ok(Message::Sync(sync)));
    }

    #[test]
    fn truncated_or_oversized_byte_strings_are_refused() {
        let bytes = Message::Changes(vec![long(40, 2), long(5, 3)]).encode();
        for cut in 1..bytes.len() {
            assert!(Message::decode(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        // A length far beyond the input: an error, not an allocation of that size.
        let mut huge = vec![PROTOCOL_VERSION, 3, 1];
        huge.extend([0xff, 0xff, 0xff, 0xff, 0x0f]);
        assert!(Message::decode(&huge).is_err());
        let mut many = vec![PROTOCOL_VERSION, 3];
        many.extend([0xff, 0xff, 0xff, 0xff, 0x0f]);
        assert!(Message::decode(&many).is_err());
    }
}
