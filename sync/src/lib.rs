//! # hairbrush-sync
//!
//! The session as an automerge document, and automerge's sync protocol wrapped as a pure state
//! machine (no sockets: bytes in, bytes out). The WebSocket relay and client of the collaboration
//! issue are thin shells around [`SyncPeer`].
//!
//! ## The document
//!
//! The root map holds `schema` (the op schema version), `layout` ([`DOC_LAYOUT`]) and `ops`, a list
//! of chunk lists whose elements are encoded ops ([`hairbrush_core::session::Op::encode`]):
//! append-only, one element per op, a new chunk every [`CHUNK_OPS`] ops. The session's op order is
//! the chunks' concatenation. Chunks keep a remote insert cheap: automerge walks the list an insert
//! lands in, so one flat list made applying a change cost O(ops in the session). Every replica
//! of a session starts from the same genesis change (made by a fixed actor at time 0 from the
//! session id), so replicas that never met still share one `ops` list, and merging any two gives
//! the same list order on both. The decoded ops are kept beside the document and updated
//! incrementally from automerge's patches: appending or receiving changes decodes only new ops.
//!
//! ## The relay
//!
//! [`protocol`] is the wire format, [`relay`] the WebSocket server (one room per session, changes
//! checked and durable in storage before they are acknowledged or forwarded), [`client`] the client
//! library the headless client, the load test and the editors use, [`persist`] loading a session
//! from storage.

#![forbid(unsafe_code)]

use automerge::sync::{self, SyncDoc};
use automerge::transaction::CommitOptions;
use automerge::transaction::Transactable;
use automerge::{AutoCommit, ObjId, ObjType, PatchAction, ROOT, ReadDoc, ScalarValue, Value};
use hairbrush_core::CoreError;
use hairbrush_core::session::{ActorId, Op, SCHEMA_VERSION};
use thiserror::Error;

pub mod client;
#[doc(hidden)]
pub mod fuzz_checks;
pub mod persist;
pub mod protocol;
pub mod relay;

/// What can go wrong with a session document.
#[derive(Debug, Error)]
pub enum SyncError {
    /// Automerge refused bytes or an operation.
    #[error("automerge: {0}")]
    Automerge(String),
    /// The document is not a HairBrush session (or was modified outside the op log).
    #[error("not a HairBrush session document: {0}")]
    NotASession(String),
    /// An op in the document could not be decoded.
    #[error("op {index} of the log: {source}")]
    Op {
        /// Its index in the list.
        index: usize,
        /// Why.
        source: CoreError,
    },
    /// Storage failed.
    #[error("storage: {0}")]
    Storage(String),
}

impl From<automerge::AutomergeError> for SyncError {
    fn from(e: automerge::AutomergeError) -> Self {
        SyncError::Automerge(e.to_string())
    }
}

/// Result type of this crate.
pub type Result<T, E = SyncError> = std::result::Result<T, E>;

/// Layout of the document: 2 = `ops` is a list of chunk lists of encoded ops.
pub const DOC_LAYOUT: u64 = 2;

/// Ops per chunk list before a new chunk is started (a remote insert walks its chunk only, so
/// applying a change costs the same in a session of 100 or 100,000 ops).
pub const CHUNK_OPS: usize = 128;

/// Largest document or message accepted, in bytes.
pub const MAX_DOCUMENT_BYTES: usize = 1 << 30;

fn am_actor(actor: ActorId) -> automerge::ActorId {
    automerge::ActorId::from(actor.0)
}

/// A copy of a replica's automerge document ([`SessionDoc::copy`]), to save on another thread.
#[derive(Debug)]
pub struct DocCopy(AutoCommit);

impl DocCopy {
    /// The document, compacted: the bytes [`SessionDoc::save`] gives.
    pub fn save(mut self) -> Vec<u8> {
        self.0.save()
    }
}

/// One replica's copy of a session.
#[derive(Debug)]
pub struct SessionDoc {
    doc: AutoCommit,
    ops_obj: ObjId,
    /// The chunk lists of `ops`, in order, with their lengths.
    chunks: Vec<(ObjId, usize)>,
    ops: Vec<Op>,
    inserted: Vec<hairbrush_core::session::OpId>,
}

impl SessionDoc {
    /// The genesis document of session `session_id`, for the replica `actor`. Byte-identical genesis
    /// on every replica.
    pub fn new(session_id: &str, actor: ActorId) -> Result<Self> {
        let mut doc = AutoCommit::new().with_actor(am_actor(ActorId::for_name(&format!(
            "genesis:{session_id}"
        ))));
        doc.put(ROOT, "schema", u64::from(SCHEMA_VERSION))?;
        doc.put(ROOT, "session", session_id)?;
        doc.put(ROOT, "layout", DOC_LAYOUT)?;
        let ops_obj = doc.put_object(ROOT, "ops", ObjType::List)?;
        doc.commit_with(CommitOptions::default().with_time(0));
        doc.set_actor(am_actor(actor));
        doc.update_diff_cursor();
        Ok(Self {
            doc,
            ops_obj,
            chunks: Vec::new(),
            ops: Vec::new(),
            inserted: Vec::new(),
        })
    }

    /// Loads a saved document (or concatenated changes, genesis included) as replica `actor`.
    pub fn load(bytes: &[u8], actor: ActorId) -> Result<Self> {
        if bytes.len() > MAX_DOCUMENT_BYTES {
            return Err(SyncError::NotASession(format!(
                "{} bytes is too large",
                bytes.len()
            )));
        }
        let mut doc = AutoCommit::load(bytes)
            .map_err(|e| SyncError::Automerge(format!("corrupt session document: {e}")))?;
        doc.set_actor(am_actor(actor));
        Self::from_doc(doc)
    }

    /// Loads a snapshot, then changes saved after it (each as `save_incremental` or change bytes).
    pub fn load_with_changes<'a>(
        snapshot: Option<&[u8]>,
        changes: impl IntoIterator<Item = &'a [u8]>,
        actor: ActorId,
    ) -> Result<Self> {
        let mut doc = match snapshot {
            Some(bytes) => AutoCommit::load(bytes)
                .map_err(|e| SyncError::Automerge(format!("corrupt snapshot: {e}")))?,
            None => AutoCommit::new(),
        };
        let mut parsed = Vec::new();
        for (i, change) in changes.into_iter().enumerate() {
            parsed.extend(
                parse_changes(change)
                    .map_err(|e| SyncError::Automerge(format!("stored change {i}: {e}")))?,
            );
        }
        // One call: automerge sorts out causal order once instead of once per change.
        doc.apply_changes(parsed)?;
        doc.set_actor(am_actor(actor));
        Self::from_doc(doc)
    }

    fn from_doc(mut doc: AutoCommit) -> Result<Self> {
        match doc.get(ROOT, "schema")? {
            Some((Value::Scalar(s), _)) => match s.as_ref() {
                ScalarValue::Uint(v) if *v == u64::from(SCHEMA_VERSION) => {}
                ScalarValue::Uint(v) => {
                    return Err(SyncError::Op {
                        index: 0,
                        source: CoreError::Schema {
                            found: u32::try_from(*v).unwrap_or(u32::MAX),
                            supported: SCHEMA_VERSION,
                        },
                    });
                }
                other => {
                    return Err(SyncError::NotASession(format!("schema is {other}")));
                }
            },
            _ => return Err(SyncError::NotASession("no schema version".into())),
        }
        match doc.get(ROOT, "layout")? {
            Some((Value::Scalar(s), _)) if matches!(s.as_ref(), ScalarValue::Uint(v) if *v == DOC_LAYOUT) =>
                {}
            Some((Value::Scalar(s), _)) => {
                return Err(SyncError::NotASession(format!(
                    "document layout {s}, this build reads layout {DOC_LAYOUT}"
                )));
            }
            _ => {
                return Err(SyncError::NotASession(format!(
                    "a layout-1 document (one flat op list); this build reads layout {DOC_LAYOUT}"
                )));
            }
        }
        let ops_obj = match doc.get(ROOT, "ops")? {
            Some((Value::Object(ObjType::List), id)) => id,
            _ => return Err(SyncError::NotASession("no ops list".into())),
        };
        let mut ops = Vec::new();
        let mut chunks = Vec::new();
        for c in 0..doc.length(&ops_obj) {
            let chunk = match doc.get(&ops_obj, c)? {
                Some((Value::Object(ObjType::List), id)) => id,
                _ => {
                    return Err(SyncError::NotASession(format!(
                        "element {c} of the op list is not a chunk list"
                    )));
                }
            };
            let n = doc.length(&chunk);
            for i in 0..n {
                let index = ops.len();
                ops.push(decode_element(doc.get(&chunk, i)?, index)?);
            }
            chunks.push((chunk, n));
        }
        doc.update_diff_cursor();
        Ok(Self {
            doc,
            ops_obj,
            chunks,
            ops,
            inserted: Vec::new(),
        })
    }

    /// The session id recorded in the genesis change.
    pub fn session_id(&self) -> Option<String> {
        match self.doc.get(ROOT, "session") {
            Ok(Some((Value::Scalar(s), _))) => match s.as_ref() {
                ScalarValue::Str(s) => Some(s.to_string()),
                _ => None,
            },
            _ => None,
        }
    }

    /// The ops, in list order (the same on every replica that has the same changes).
    pub fn ops(&self) -> &[Op] {
        &self.ops
    }

    /// Appends ops as one automerge change and returns that change's bytes (what storage keeps and
    /// the relay forwards).
    pub fn append(&mut self, ops: &[Op]) -> Result<Vec<u8>> {
        Ok(self.append_change(ops)?.1)
    }

    /// [`Self::append`], returning the change's hash too (what the relay acknowledges).
    pub fn append_change(&mut self, ops: &[Op]) -> Result<(automerge::ChangeHash, Vec<u8>)> {
        let mut encoded = Vec::with_capacity(ops.len());
        for (k, op) in ops.iter().enumerate() {
            op.validate().map_err(|source| SyncError::Op {
                index: self.ops.len() + k,
                source,
            })?;
            encoded.push(op.encode().map_err(|source| SyncError::Op {
                index: self.ops.len() + k,
                source,
            })?);
        }
        let time = ops.last().map_or(0, |o| (o.time_ms / 1000) as i64);
        let change = self.commit_encoded(encoded, time)?;
        self.ops.extend(ops.iter().cloned());
        Ok(change)
    }

    /// Appends already encoded ops without checking them, as one change; returns its bytes. Only
    /// for tests of what a relay refuses: the bytes may be anything, so this replica's decoded op
    /// list no longer matches its document afterwards.
    #[doc(hidden)]
    pub fn append_unchecked(&mut self, encoded: Vec<Vec<u8>>) -> Result<Vec<u8>> {
        Ok(self.commit_encoded(encoded, 0)?.1)
    }

    /// Inserts encoded ops at the end of the last chunk (a new chunk when it is full) and commits
    /// them as one change; returns its hash and bytes.
    fn commit_encoded(
        &mut self,
        encoded: Vec<Vec<u8>>,
        time_s: i64,
    ) -> Result<(automerge::ChangeHash, Vec<u8>)> {
        // The decoded chunk lengths mirror the document's (automerge counts visible elements one
        // by one).
        if self.chunks.last().is_none_or(|c| c.1 >= CHUNK_OPS) {
            let chunk = self
                .doc
                .insert_object(&self.ops_obj, self.chunks.len(), ObjType::List)?;
            self.chunks.push((chunk, 0));
        }
        if let Some((chunk, len)) = self.chunks.last_mut() {
            for bytes in encoded {
                self.doc.insert(&*chunk, *len, ScalarValue::Bytes(bytes))?;
                *len += 1;
            }
        }
        self.doc
            .commit_with(CommitOptions::default().with_time(time_s));
        self.doc.update_diff_cursor();
        // Only this change: `save_incremental` would also carry whatever arrived since the last save.
        // Uncompressed: automerge deflates changes over 256 bytes, which every replica would then
        // inflate again; storage snapshots are compressed anyway.
        self.doc
            .get_last_local_change()
            .map(|c| (c.hash(), c.raw_bytes().to_vec()))
            .ok_or_else(|| SyncError::Automerge("the change was not recorded".into()))
    }

    /// Applies changes from elsewhere (`save_incremental` output, change bytes, a whole saved
    /// document). Only inserts of decodable ops into the list are accepted; anything else is an error
    /// (the document should then be discarded and reloaded from storage).
    pub fn apply_changes(&mut self, bytes: &[u8]) -> Result<()> {
        let changes = parse_changes(bytes)?;
        self.doc.apply_changes(changes)?;
        self.absorb_patches()
    }

    /// Takes the patches since the last look into the decoded op list.
    fn absorb_patches(&mut self) -> Result<()> {
        self.inserted.clear();
        let mut new_chunks = Vec::new();
        for patch in self.doc.diff_incremental() {
            let PatchAction::Insert { index, values } = patch.action else {
                return Err(SyncError::NotASession(format!(
                    "the op list is append-only, but a change did {}",
                    patch.action
                )));
            };
            if patch.obj == self.ops_obj {
                // New chunks (their ops follow as patches of their own).
                if index > self.chunks.len() {
                    return Err(SyncError::NotASession(format!(
                        "chunk inserted at {index} past the end ({})",
                        self.chunks.len()
                    )));
                }
                for (k, (value, id, _)) in values.iter().enumerate() {
                    if !matches!(value, Value::Object(ObjType::List)) {
                        return Err(SyncError::NotASession(format!(
                            "element {} of the op list is {value}, not a chunk list",
                            index + k
                        )));
                    }
                    self.chunks.insert(index + k, (id.clone(), 0));
                    new_chunks.push(id.clone());
                }
                continue;
            }
            let Some(c) = self.chunks.iter().rposition(|(id, _)| *id == patch.obj) else {
                return Err(SyncError::NotASession(
                    "a change modified something outside the op list".into(),
                ));
            };
            if index > self.chunks[c].1 {
                return Err(SyncError::NotASession(format!(
                    "insert at {index} past the end of chunk {c} ({})",
                    self.chunks[c].1
                )));
            }
            let flat = self.chunks[..c].iter().map(|(_, n)| n).sum::<usize>() + index;
            let mut decoded = Vec::with_capacity(values.len());
            for (k, (value, _, _)) in values.iter().enumerate() {
                decoded.push(decode_value(value, flat + k)?);
            }
            self.chunks[c].1 += decoded.len();
            self.inserted.extend(decoded.iter().map(|o| o.id));
            if flat == self.ops.len() {
                // The usual case, an append: no tail to move (`splice` collects its input into a
                // vector of its own first, then moves it).
                self.ops.extend(decoded);
            } else {
                self.ops.splice(flat..flat, decoded);
            }
        }
        for id in new_chunks {
            let have = self
                .chunks
                .iter()
                .find(|(c, _)| *c == id)
                .map_or(0, |c| c.1);
            if self.doc.length(&id) != have {
                return Err(SyncError::NotASession(
                    "a new chunk's ops did not arrive as inserts".into(),
                ));
            }
        }
        Ok(())
    }

    /// The automerge ids of the chunk lists, as (counter, actor bytes).
    pub fn chunk_ids(&self) -> Vec<(u64, Vec<u8>)> {
        self.chunks
            .iter()
            .filter_map(|(id, _)| match id {
                ObjId::Id(counter, actor, _) => Some((*counter, actor.to_bytes().to_vec())),
                ObjId::Root => None,
            })
            .collect()
    }

    /// Applies changes already parsed (and, on a relay, already checked). Same rules as
    /// [`Self::apply_changes`].
    pub fn apply_parsed(&mut self, changes: Vec<automerge::Change>) -> Result<()> {
        self.doc.apply_changes(changes)?;
        self.absorb_patches()
    }

    /// The ids of the ops the last `apply_changes`, `apply_parsed`, `merge` or sync `receive` added
    /// (in the order automerge reported them).
    pub fn last_inserted(&self) -> &[hairbrush_core::session::OpId] {
        &self.inserted
    }

    /// Whether the document holds the change with this hash.
    pub fn has_change(&mut self, hash: &automerge::ChangeHash) -> bool {
        self.doc.get_change_meta_by_hash(hash).is_some()
    }

    /// Each actor's highest change sequence number in the document, and the hashes of all its
    /// changes (a relay keeps them in a set of its own: automerge's lookup by hash costs far more
    /// than a hash set's), from one walk of the change metadata.
    pub fn change_index(
        &mut self,
    ) -> (
        std::collections::BTreeMap<Vec<u8>, u64>,
        Vec<automerge::ChangeHash>,
    ) {
        let mut seqs = std::collections::BTreeMap::new();
        let mut hashes = Vec::new();
        for meta in self.doc.get_changes_meta(&[]) {
            let e = seqs.entry(meta.actor.to_bytes().to_vec()).or_insert(0);
            *e = (*e).max(meta.seq);
            hashes.push(meta.hash);
        }
        (seqs, hashes)
    }

    /// Changes that are waiting for dependencies this document lacks.
    pub fn missing_deps(&mut self) -> Vec<automerge::ChangeHash> {
        self.doc.get_missing_deps(&[])
    }

    /// The whole document, compacted.
    pub fn save(&mut self) -> Vec<u8> {
        self.doc.save()
    }

    /// A copy of the automerge document alone, to save elsewhere while this replica goes on: a
    /// relay snapshots a room this way, off the room's task.
    pub fn copy(&self) -> DocCopy {
        DocCopy(self.doc.clone())
    }

    /// Current heads.
    pub fn heads(&mut self) -> Vec<automerge::ChangeHash> {
        self.doc.get_heads()
    }

    /// Changes this replica has that a peer at `heads` lacks, as change bytes.
    pub fn changes_since(&mut self, heads: &[automerge::ChangeHash]) -> Vec<Vec<u8>> {
        self.doc
            .get_changes(heads)
            .into_iter()
            .map(|c| c.raw_bytes().to_vec())
            .collect()
    }

    /// Every change, genesis first (causal order): what storage keeps for this session.
    pub fn all_changes(&mut self) -> Vec<Vec<u8>> {
        self.changes_since(&[])
    }

    /// Merges another replica's document into this one.
    pub fn merge(&mut self, other: &mut SessionDoc) -> Result<()> {
        self.doc.merge(&mut other.doc)?;
        self.absorb_patches()
    }
}

/// Splits bytes into automerge change chunks (magic, checksum, type, LEB128 length, body) and parses
/// each strictly: automerge's own incremental load silently drops a corrupt tail.
pub fn parse_changes(bytes: &[u8]) -> Result<Vec<automerge::Change>> {
    const MAGIC: [u8; 4] = [0x85, 0x6f, 0x4a, 0x83];
    let corrupt =
        |at: usize, why: &str| SyncError::Automerge(format!("corrupt change at byte {at}: {why}"));
    let mut out = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let rest = &bytes[at..];
        if rest.len() < 9 || rest[..4] != MAGIC {
            return Err(corrupt(at, "no chunk header"));
        }
        if rest[8] == 0 {
            return Err(corrupt(at, "a whole document where changes were expected"));
        }
        let (mut len, mut shift, mut k) = (0u64, 0u32, 9usize);
        loop {
            let Some(&b) = rest.get(k) else {
                return Err(corrupt(at, "truncated length"));
            };
            if shift > 56 {
                return Err(corrupt(at, "length overflows"));
            }
            len |= u64::from(b & 0x7f) << shift;
            shift += 7;
            k += 1;
            if b & 0x80 == 0 {
                break;
            }
        }
        let end = usize::try_from(len)
            .ok()
            .and_then(|l| k.checked_add(l))
            .filter(|&e| e <= rest.len())
            .ok_or_else(|| corrupt(at, "truncated chunk"))?;
        let change = automerge::Change::from_bytes(rest[..end].to_vec())
            .map_err(|e| corrupt(at, &e.to_string()))?;
        out.push(change);
        at += end;
    }
    Ok(out)
}

fn decode_element(element: Option<(Value<'_>, ObjId)>, index: usize) -> Result<Op> {
    match element {
        Some((value, _)) => decode_value(&value, index),
        None => Err(SyncError::NotASession(format!("op {index} is missing"))),
    }
}

fn decode_value(value: &Value<'_>, index: usize) -> Result<Op> {
    match value {
        Value::Scalar(s) => match s.as_ref() {
            ScalarValue::Bytes(b) => {
                Op::decode(b).map_err(|source| SyncError::Op { index, source })
            }
            other => Err(SyncError::NotASession(format!(
                "op {index} is {other}, not bytes"
            ))),
        },
        Value::Object(t) => Err(SyncError::NotASession(format!(
            "op {index} is a {t}, not bytes"
        ))),
    }
}

/// The sync protocol with one peer, as a pure state machine: `generate` says what to send,
/// `receive` takes what came. Run both sides until neither has anything to send.
#[derive(Debug, Default)]
pub struct SyncPeer {
    state: sync::State,
}

impl SyncPeer {
    /// A peer we know nothing about.
    pub fn new() -> Self {
        Self::default()
    }

    /// A peer whose changes in sync messages are ignored (the relay takes changes only through
    /// its checked path, never through the sync protocol).
    pub fn new_read_only() -> Self {
        Self {
            state: sync::State::new_read_only(),
        }
    }

    /// Whether the last sync message from the peer advertised heads that `doc` all has: we then
    /// have everything the peer had when it sent that message.
    pub fn have_their_heads(&self, doc: &mut SessionDoc) -> bool {
        match &self.state.their_heads {
            Some(h) => h.iter().all(|x| doc.has_change(x)),
            None => false,
        }
    }

    /// The next message for the peer, if any.
    pub fn generate(&mut self, doc: &mut SessionDoc) -> Option<Vec<u8>> {
        doc.doc
            .sync()
            .generate_sync_message(&mut self.state)
            .map(sync::Message::encode)
    }

    /// Takes a message from the peer into `doc`; returns how many ops arrived.
    pub fn receive(&mut self, doc: &mut SessionDoc, message: &[u8]) -> Result<usize> {
        if message.len() > MAX_DOCUMENT_BYTES {
            return Err(SyncError::Automerge(format!(
                "sync message of {} bytes is too large",
                message.len()
            )));
        }
        let message = sync::Message::decode(message)
            .map_err(|e| SyncError::Automerge(format!("invalid sync message: {e}")))?;
        let before = doc.ops.len();
        doc.doc
            .sync()
            .receive_sync_message(&mut self.state, message)?;
        doc.absorb_patches()?;
        Ok(doc.ops.len() - before)
    }

    /// Whether the peer is known to have everything we have and we everything it advertised.
    pub fn in_sync(&self, doc: &mut SessionDoc) -> bool {
        let ours = doc.heads();
        self.state.shared_heads == ours
            && self.state.their_heads.as_ref().is_some_and(|h| *h == ours)
    }
}
