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
    Sync(Vec<u8>),
    /// Server → client: the server has nothing more to say in the sync protocol.
    SyncDone,
    /// Automerge changes: a client's new edits, or (server → client) others' durable edits.
    Changes(Vec<Vec<u8>>),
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
