//! # hairbrush-sync
//!
//! Home of the session document (automerge), its sans-I/O sync state machine, and the WebSocket relay
//! and client (tokio, tokio-tungstenite). Nothing is implemented here yet; the sessions and live
//! collaboration issues fill this crate, and until then it exposes no API.
