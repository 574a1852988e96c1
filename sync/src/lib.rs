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
//! the same list order on both. The decoded ops are kept beside the document: a change that
//! arrives is placed in them at once, where automerge's list rule puts it (`order.rs`), and handed
//! to automerge later with others in one call; what automerge applies itself (the sync protocol,
//! merges) updates them from its patches. Either way only new ops are decoded.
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
use hairbrush_core::session::{ActorId, OLDEST_SCHEMA_VERSION, Op, SCHEMA_VERSION};
use order::{Actors, Elem};
use thiserror::Error;

pub mod client;
#[doc(hidden)]
pub mod fuzz_checks;
mod order;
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

/// A chunk list of the op list: its object, its element in the op list, its elements.
#[derive(Debug, Clone)]
struct Chunk {
    obj: ObjId,
    elem: Elem,
    ops: Vec<Elem>,
}

/// Changes applied to automerge together once this many have been placed ([`SessionDoc`]).
pub const DEFER_CHANGES: usize = 64;

/// One replica's copy of a session.
///
/// Changes that arrive are placed in the decoded op list at once (the `order` module computes
/// where automerge puts them) and handed to automerge later, up to [`DEFER_CHANGES`] in one call:
/// automerge's cost per call dominates its cost per change (`cargo bench -p hairbrush-sync --bench
/// doc`). Whatever reads or writes the automerge document itself (a local change, the sync
/// protocol, saving, heads) applies the waiting changes first, and checks that automerge's lists
/// have the lengths placed.
#[derive(Debug)]
pub struct SessionDoc {
    doc: AutoCommit,
    ops_obj: ObjId,
    /// The op list as an automerge op id (what a change's ops name it by).
    ops_list: automerge::legacy::OpId,
    /// The chunk lists of `ops`, in order.
    chunks: Vec<Chunk>,
    actors: Actors,
    ops: Vec<Op>,
    inserted: Vec<hairbrush_core::session::OpId>,
    /// Changes whose ops are in `ops` already, not yet applied to `doc`.
    pending: Vec<automerge::Change>,
    pending_hashes: std::collections::HashSet<automerge::ChangeHash>,
    /// The chunks those changes make or insert into.
    pending_chunks: Vec<Elem>,
    /// Known after a change made through automerge, until automerge applies changes itself.
    local: Option<LocalClock>,
    /// Times the placed ops disagreed with automerge and were rebuilt from its document.
    repairs: u64,
}

/// What a local change needs from the document, kept up to date with the changes placed in it:
/// the heads, the largest op counter, this replica's actor's last seq ([`SessionDoc`]).
#[derive(Debug, Clone)]
struct LocalClock {
    heads: Vec<automerge::ChangeHash>,
    max_op: u64,
    seq: u64,
    /// The actor's last change (a transaction depends on it even when it is no head).
    last: automerge::ChangeHash,
}

/// One insert of a change into the op list: a new chunk list, or an encoded op into a chunk.
#[derive(Debug, Clone)]
pub struct ListInsert {
    /// Its op counter (its actor is the change's).
    pub counter: u64,
    /// The chunk it goes into (counter, actor); `None`: it is a new chunk of the op list.
    pub chunk: Option<(u64, automerge::ActorId)>,
    /// The element it is inserted after; `None`: the list's head.
    pub after: Option<(u64, automerge::ActorId)>,
    /// The op it carries (`None` for a new chunk).
    pub op: Option<Op>,
}

/// The inserts of `change`, if it does nothing but insert chunk lists into the op list `ops_list`
/// and encoded ops into lists (which lists, the caller checks); otherwise why not.
pub fn list_inserts(
    change: &automerge::Change,
    ops_list: &automerge::legacy::OpId,
) -> std::result::Result<Vec<ListInsert>, String> {
    use automerge::legacy::{ElementId, Key, ObjectId, OpType};
    let expanded = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| change.decode()))
        .map_err(|_| "automerge could not expand it".to_string())?;
    if expanded.operations.len() > MAX_CHANGE_OPS {
        return Err(format!(
            "{} ops in one change (at most {MAX_CHANGE_OPS})",
            expanded.operations.len()
        ));
    }
    let mut out = Vec::with_capacity(expanded.operations.len());
    for (j, o) in expanded.operations.iter().enumerate() {
        let after = match (&o.key, o.insert, o.pred.is_empty()) {
            (Key::Seq(ElementId::Head), true, true) => None,
            (Key::Seq(ElementId::Id(e)), true, true) => Some((e.0, e.1.clone())),
            _ => {
                return Err(format!(
                    "automerge op {j} is not an insert into the op list"
                ));
            }
        };
        let counter = expanded.start_op.get() + j as u64;
        let chunk = match &o.obj {
            ObjectId::Id(id) if id == ops_list => {
                if !matches!(o.action, OpType::Make(ObjType::List)) {
                    return Err(format!(
                        "automerge op {j} puts something other than a chunk into the op list"
                    ));
                }
                out.push(ListInsert {
                    counter,
                    chunk: None,
                    after,
                    op: None,
                });
                continue;
            }
            ObjectId::Id(id) => (id.0, id.1.clone()),
            ObjectId::Root => return Err(format!("automerge op {j} writes outside the op list")),
        };
        let OpType::Put(ScalarValue::Bytes(b)) = &o.action else {
            return Err(format!("automerge op {j} does not insert bytes"));
        };
        let op = Op::decode(b).map_err(|e| e.to_string())?;
        out.push(ListInsert {
            counter,
            chunk: Some(chunk),
            after,
            op: Some(op),
        });
    }
    Ok(out)
}

/// Most automerge ops one change may carry.
pub const MAX_CHANGE_OPS: usize = 4096;

fn elem_of(actors: &mut Actors, id: &ObjId) -> Option<Elem> {
    match id {
        ObjId::Id(counter, actor, _) => Some(actors.elem(*counter, actor.to_bytes())),
        ObjId::Root => None,
    }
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
        Self::with_parts(doc, ops_obj, Vec::new(), Actors::default(), Vec::new())
    }

    fn with_parts(
        doc: AutoCommit,
        ops_obj: ObjId,
        chunks: Vec<Chunk>,
        actors: Actors,
        ops: Vec<Op>,
    ) -> Result<Self> {
        let ops_list = match &ops_obj {
            ObjId::Id(counter, actor, _) => automerge::legacy::OpId(*counter, actor.clone()),
            ObjId::Root => return Err(SyncError::NotASession("the op list is the root".into())),
        };
        Ok(Self {
            doc,
            ops_obj,
            ops_list,
            chunks,
            actors,
            ops,
            inserted: Vec::new(),
            pending: Vec::new(),
            pending_hashes: Default::default(),
            pending_chunks: Vec::new(),
            local: None,
            repairs: 0,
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
                // Documents made by older builds (their ops decode too, see `Op::decode`).
                ScalarValue::Uint(v)
                    if (u64::from(OLDEST_SCHEMA_VERSION)..=u64::from(SCHEMA_VERSION))
                        .contains(v) => {}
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
        let (chunks, actors, ops) = read_op_list(&doc, &ops_obj)?;
        doc.update_diff_cursor();
        Self::with_parts(doc, ops_obj, chunks, actors, ops)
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
        if let Some(made) = self.commit_placed(ops, &encoded, time) {
            return Ok(made);
        }
        let change = self.commit_encoded(encoded, time)?;
        self.ops.extend(ops.iter().cloned());
        Ok(change)
    }

    /// A local change made without automerge's transaction, when this replica knows its heads,
    /// its largest op counter and its actor's last seq (the [`LocalClock`]): the change is built
    /// with automerge's own encoder from the inserts a transaction would make (after the last
    /// element of the last chunk, a new chunk when it is full), so its bytes are those a
    /// transaction gives, and placed like a change that arrived. A transaction would first hand
    /// every placed change to automerge (its inserts go by index), which costs most of a local
    /// change. `None`: not possible now (the caller commits through automerge).
    fn commit_placed(
        &mut self,
        ops: &[Op],
        encoded: &[Vec<u8>],
        time_s: i64,
    ) -> Option<(automerge::ChangeHash, Vec<u8>)> {
        use automerge::legacy::{ElementId, Key, ObjectId, OpId as AmOpId, OpType, SortedVec};
        let clock = self.local.clone()?;
        if ops.is_empty() {
            return None;
        }
        let actor = self.doc.get_actor().clone();
        let id_of = |actors: &Actors, e: Elem| {
            actors
                .bytes(e)
                .map(|b| AmOpId(e.counter, automerge::ActorId::from(b)))
        };
        let start_op = clock.max_op.checked_add(1)?;
        let new_chunk = self.chunks.last().is_none_or(|c| c.ops.len() >= CHUNK_OPS);
        let mut operations = Vec::with_capacity(encoded.len() + 1);
        let mut inserts = Vec::with_capacity(encoded.len() + 1);
        let (chunk, mut after) = if new_chunk {
            let after = match self.chunks.last() {
                Some(c) => Some(id_of(&self.actors, c.elem)?),
                None => None,
            };
            operations.push(automerge::legacy::Op {
                action: OpType::Make(ObjType::List),
                obj: ObjectId::Id(self.ops_list.clone()),
                key: Key::Seq(after.clone().map_or(ElementId::Head, ElementId::Id)),
                pred: SortedVec::new(),
                insert: true,
            });
            inserts.push(ListInsert {
                counter: start_op,
                chunk: None,
                after: after.map(|a| (a.0, a.1)),
                op: None,
            });
            (AmOpId(start_op, actor.clone()), None)
        } else {
            let last = self.chunks.last()?;
            let after = match last.ops.last() {
                Some(e) => Some(id_of(&self.actors, *e)?),
                None => None,
            };
            (id_of(&self.actors, last.elem)?, after)
        };
        for (k, (bytes, op)) in encoded.iter().zip(ops).enumerate() {
            let counter = start_op + u64::from(new_chunk) + k as u64;
            operations.push(automerge::legacy::Op {
                action: OpType::Put(ScalarValue::Bytes(bytes.clone())),
                obj: ObjectId::Id(chunk.clone()),
                key: Key::Seq(after.clone().map_or(ElementId::Head, ElementId::Id)),
                pred: SortedVec::new(),
                insert: true,
            });
            inserts.push(ListInsert {
                counter,
                chunk: Some((chunk.0, chunk.1.clone())),
                after: after.map(|a| (a.0, a.1)),
                op: Some(op.clone()),
            });
            after = Some(AmOpId(counter, actor.clone()));
        }
        let expanded = automerge::ExpandedChange {
            operations,
            actor_id: actor.clone(),
            hash: None,
            seq: clock.seq + 1,
            start_op: std::num::NonZeroU64::new(start_op)?,
            time: time_s,
            message: None,
            // As a transaction does: the heads, and the actor's last change.
            deps: if clock.heads.contains(&clock.last) {
                clock.heads
            } else {
                clock.heads.into_iter().chain([clock.last]).collect()
            },
            extra_bytes: Vec::new(),
            author: None,
        };
        let change = std::panic::catch_unwind(|| automerge::Change::from(expanded)).ok()?;
        let made = (change.hash(), change.raw_bytes().to_vec());
        // Not an arrival: the placed ops are not `last_inserted`.
        let inserted = std::mem::take(&mut self.inserted);
        self.place(change, inserts);
        self.inserted = inserted;
        if self.pending.len() >= DEFER_CHANGES {
            self.flush();
        }
        Some(made)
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
        // Local inserts go by index: the document must hold everything placed.
        self.flush();
        let n = encoded.len();
        // The decoded chunk lengths mirror the document's (automerge counts visible elements one
        // by one).
        let new_chunk = self.chunks.last().is_none_or(|c| c.ops.len() >= CHUNK_OPS);
        if new_chunk {
            let obj = self
                .doc
                .insert_object(&self.ops_obj, self.chunks.len(), ObjType::List)?;
            let elem = elem_of(&mut self.actors, &obj)
                .ok_or_else(|| SyncError::Automerge("a new chunk is the root".into()))?;
            self.chunks.push(Chunk {
                obj,
                elem,
                ops: Vec::new(),
            });
        }
        if let Some(chunk) = self.chunks.last() {
            let (obj, mut len) = (chunk.obj.clone(), chunk.ops.len());
            for bytes in encoded {
                self.doc.insert(&obj, len, ScalarValue::Bytes(bytes))?;
                len += 1;
            }
        }
        self.doc
            .commit_with(CommitOptions::default().with_time(time_s));
        self.doc.update_diff_cursor();
        // Only this change: `save_incremental` would also carry whatever arrived since the last save.
        // Uncompressed: automerge deflates changes over 256 bytes, which every replica would then
        // inflate again; storage snapshots are compressed anyway.
        let change = self
            .doc
            .get_last_local_change()
            .ok_or_else(|| SyncError::Automerge("the change was not recorded".into()))?;
        let (hash, bytes) = (change.hash(), change.raw_bytes().to_vec());
        self.local = Some(LocalClock {
            heads: vec![hash],
            max_op: change.max_op(),
            seq: change.seq(),
            last: hash,
        });
        // The new elements are the change's ops after its chunk, by counter: they land at the end
        // (the newest ids, after the last element).
        let first = change.start_op().get() + u64::from(new_chunk);
        let actor = change.actor_id().to_bytes().to_vec();
        let elems: Vec<Elem> = (0..n as u64)
            .map(|k| self.actors.elem(first + k, &actor))
            .collect();
        if let Some(chunk) = self.chunks.last_mut() {
            chunk.ops.extend(elems);
        }
        Ok((hash, bytes))
    }

    /// Applies changes from elsewhere (`save_incremental` output, change bytes, a whole saved
    /// document). Only inserts of decodable ops into the list are accepted; anything else is an error
    /// (the document should then be discarded and reloaded from storage).
    pub fn apply_changes(&mut self, bytes: &[u8]) -> Result<()> {
        let changes = parse_changes(bytes)?;
        self.apply_parsed(changes)
    }

    /// Applies changes already parsed. Same rules as [`Self::apply_changes`]. A change whose
    /// dependencies this replica has and which only inserts ops at places it knows is placed in the
    /// op list at once and handed to automerge later ([`SessionDoc`]); anything else goes through
    /// automerge now, with the changes after it.
    pub fn apply_parsed(&mut self, changes: Vec<automerge::Change>) -> Result<()> {
        self.inserted.clear();
        // Changes automerge holds back for missing dependencies may follow from any arrival: while
        // there are any, everything goes through automerge.
        let queued = !self.doc.get_missing_deps(&[]).is_empty();
        let mut changes = changes.into_iter();
        while let Some(change) = changes.next() {
            if !queued && self.has_change(&change.hash()) {
                continue;
            }
            let inserts = if !queued && change.deps().iter().all(|d| self.has_change(d)) {
                list_inserts(&change, &self.ops_list)
                    .ok()
                    .filter(|i| self.can_place(change.actor_id(), i))
            } else {
                None
            };
            match inserts {
                Some(inserts) => self.place(change, inserts),
                None => {
                    let rest: Vec<_> = std::iter::once(change).chain(changes).collect();
                    self.flush();
                    self.local = None;
                    self.doc.apply_changes(rest)?;
                    return self.absorb_patches();
                }
            }
        }
        if self.pending.len() >= DEFER_CHANGES {
            self.flush();
        }
        Ok(())
    }

    /// Applies changes a relay has checked, with their inserts ([`list_inserts`]): each must be
    /// new, its dependencies here, and its inserts at places this replica knows; otherwise an
    /// error, and nothing of that change or those after it is applied.
    pub fn apply_checked(
        &mut self,
        changes: Vec<(automerge::Change, Vec<ListInsert>)>,
    ) -> Result<()> {
        self.inserted.clear();
        for (change, inserts) in changes {
            if self.has_change(&change.hash()) {
                return Err(SyncError::Automerge("a change arrived twice".into()));
            }
            if let Some(d) = change.deps().iter().find(|d| !self.has_change(d)) {
                return Err(SyncError::Automerge(format!(
                    "it depends on change {d}, which is not here"
                )));
            }
            if !self.can_place(change.actor_id(), &inserts) {
                return Err(SyncError::NotASession(
                    "an insert names a chunk or an element that is not in the op list".into(),
                ));
            }
            self.place(change, inserts);
        }
        if self.pending.len() >= DEFER_CHANGES {
            self.flush();
        }
        Ok(())
    }

    /// Whether every insert of a change by `actor` names a chunk and a reference element this
    /// replica has, or that an earlier insert of the same change makes.
    fn can_place(&self, actor: &automerge::ActorId, inserts: &[ListInsert]) -> bool {
        let own = |k: usize, id: &(u64, automerge::ActorId), chunk: bool| {
            id.1 == *actor
                && inserts[..k]
                    .iter()
                    .any(|e| e.counter == id.0 && e.chunk.is_none() == chunk)
        };
        inserts.iter().enumerate().all(|(k, ins)| match &ins.chunk {
            None => ins
                .after
                .as_ref()
                .is_none_or(|a| own(k, a, true) || self.find_chunk(a).is_some()),
            Some(c) => {
                let chunk = (!own(k, c, true)).then(|| self.find_chunk(c));
                match (chunk, &ins.after) {
                    // A chunk of this change: its elements come from this change too.
                    (None, after) => after.as_ref().is_none_or(|a| own(k, a, false)),
                    (Some(None), _) => false,
                    (Some(Some(ci)), after) => after.as_ref().is_none_or(|a| {
                        own(k, a, false)
                            || self
                                .actors
                                .find(a.0, a.1.to_bytes())
                                .is_some_and(|e| self.chunks[ci].ops.iter().rev().any(|x| *x == e))
                    }),
                }
            }
        })
    }

    /// The index of the chunk with element id `id`, looked for from the end.
    fn find_chunk(&self, id: &(u64, automerge::ActorId)) -> Option<usize> {
        let e = self.actors.find(id.0, id.1.to_bytes())?;
        self.chunks.iter().rposition(|c| c.elem == e)
    }

    /// Places the inserts of a change [`Self::can_place`] accepted and keeps the change for
    /// automerge.
    fn place(&mut self, change: automerge::Change, inserts: Vec<ListInsert>) {
        let actor = change.actor_id().clone();
        let actor_bytes = actor.to_bytes().to_vec();
        for ins in inserts {
            let new = self.actors.elem(ins.counter, &actor_bytes);
            let after = ins
                .after
                .as_ref()
                .map(|(c, a)| self.actors.elem(*c, a.to_bytes()));
            match (ins.chunk, ins.op) {
                (None, _) => {
                    let chunks = &self.chunks;
                    let at =
                        order::place(chunks.len(), |i| chunks[i].elem, after, new, &self.actors)
                            .unwrap_or(chunks.len());
                    self.chunks.insert(
                        at,
                        Chunk {
                            obj: ObjId::Id(ins.counter, actor.clone(), usize::MAX),
                            elem: new,
                            ops: Vec::new(),
                        },
                    );
                }
                (Some(c), Some(op)) => {
                    let Some(ci) = self.find_chunk(&c) else {
                        continue;
                    };
                    let elems = &self.chunks[ci].ops;
                    let at = order::place(elems.len(), |i| elems[i], after, new, &self.actors)
                        .unwrap_or(elems.len());
                    self.chunks[ci].ops.insert(at, new);
                    let chunk = self.chunks[ci].elem;
                    if !self.pending_chunks.contains(&chunk) {
                        self.pending_chunks.push(chunk);
                    }
                    let flat = self.chunks[..ci].iter().map(|c| c.ops.len()).sum::<usize>() + at;
                    self.inserted.push(op.id);
                    if flat == self.ops.len() {
                        self.ops.push(op);
                    } else {
                        self.ops.insert(flat, op);
                    }
                }
                (Some(_), None) => {}
            }
        }
        let ours = change.actor_id() == self.doc.get_actor();
        if let Some(clock) = &mut self.local {
            if ours && change.seq() != clock.seq + 1 {
                self.local = None;
            } else {
                clock.heads.retain(|h| !change.deps().contains(h));
                clock.heads.push(change.hash());
                clock.heads.sort_unstable();
                clock.max_op = clock.max_op.max(change.max_op());
                if ours {
                    clock.seq = change.seq();
                    clock.last = change.hash();
                }
            }
        }
        self.pending_hashes.insert(change.hash());
        self.pending.push(change);
    }

    /// Hands the placed changes to automerge in one call, and checks that its lists have the
    /// lengths placed; when they do not (which would be a bug), rebuilds the op list from
    /// automerge's document.
    fn flush(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        let changes = std::mem::take(&mut self.pending);
        let touched = std::mem::take(&mut self.pending_chunks);
        self.pending_hashes.clear();
        // The ops are placed already: automerge need not log patches for them.
        self.doc.reset_diff_cursor();
        let applied = self.doc.apply_changes(changes);
        self.doc.update_diff_cursor();
        let agrees = applied.is_ok()
            && self.doc.get_missing_deps(&[]).is_empty()
            && self.doc.length(&self.ops_obj) == self.chunks.len()
            && touched.iter().all(|e| {
                self.chunks
                    .iter()
                    .rfind(|c| c.elem == *e)
                    .is_some_and(|c| self.doc.length(&c.obj) == c.ops.len())
            });
        if !agrees {
            self.repair();
        } else if self.local.as_ref().is_some_and(|c| {
            let mut heads = self.doc.get_heads();
            heads.sort_unstable();
            c.heads != heads
        }) {
            self.local = None;
        }
    }

    /// Rebuilds the chunks and ops from automerge's document.
    fn repair(&mut self) {
        self.repairs += 1;
        self.local = None;
        if let Ok((chunks, actors, ops)) = read_op_list(&self.doc, &self.ops_obj) {
            let known: std::collections::HashSet<_> = self.ops.iter().map(|o| o.id).collect();
            self.inserted = ops
                .iter()
                .map(|o| o.id)
                .filter(|id| !known.contains(id))
                .collect();
            self.chunks = chunks;
            self.actors = actors;
            self.ops = ops;
        }
    }

    /// How often this replica's placed ops disagreed with automerge's document and were rebuilt
    /// from it (0 unless something is wrong).
    pub fn repairs(&self) -> u64 {
        self.repairs
    }

    /// Changes placed in the op list and not yet handed to automerge.
    pub fn deferred(&self) -> usize {
        self.pending.len()
    }

    /// Takes the patches since the last look into the decoded op list.
    fn absorb_patches(&mut self) -> Result<()> {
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
                    let elem = match (value, elem_of(&mut self.actors, id)) {
                        (Value::Object(ObjType::List), Some(e)) => e,
                        _ => {
                            return Err(SyncError::NotASession(format!(
                                "element {} of the op list is {value}, not a chunk list",
                                index + k
                            )));
                        }
                    };
                    self.chunks.insert(
                        index + k,
                        Chunk {
                            obj: id.clone(),
                            elem,
                            ops: Vec::new(),
                        },
                    );
                    new_chunks.push(id.clone());
                }
                continue;
            }
            let Some(c) = self.chunks.iter().rposition(|ch| ch.obj == patch.obj) else {
                return Err(SyncError::NotASession(
                    "a change modified something outside the op list".into(),
                ));
            };
            if index > self.chunks[c].ops.len() {
                return Err(SyncError::NotASession(format!(
                    "insert at {index} past the end of chunk {c} ({})",
                    self.chunks[c].ops.len()
                )));
            }
            let flat = self.chunks[..c]
                .iter()
                .map(|ch| ch.ops.len())
                .sum::<usize>()
                + index;
            let mut decoded = Vec::with_capacity(values.len());
            let mut elems = Vec::with_capacity(values.len());
            for (k, (value, id, _)) in values.iter().enumerate() {
                decoded.push(decode_value(value, flat + k)?);
                elems.push(elem_of(&mut self.actors, id).ok_or_else(|| {
                    SyncError::NotASession(format!("op {} is the root", flat + k))
                })?);
            }
            self.chunks[c].ops.splice(index..index, elems);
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
                .find(|c| c.obj == id)
                .map_or(0, |c| c.ops.len());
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
            .filter_map(|c| match &c.obj {
                ObjId::Id(counter, actor, _) => Some((*counter, actor.to_bytes().to_vec())),
                ObjId::Root => None,
            })
            .collect()
    }

    /// The ids of the ops the last `apply_changes`, `apply_parsed`, `apply_checked`, `merge` or
    /// sync `receive` added (in the order they were placed or automerge reported them).
    pub fn last_inserted(&self) -> &[hairbrush_core::session::OpId] {
        &self.inserted
    }

    /// Whether the document holds the change with this hash (placed or applied).
    pub fn has_change(&mut self, hash: &automerge::ChangeHash) -> bool {
        self.pending_hashes.contains(hash) || self.doc.get_change_meta_by_hash(hash).is_some()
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
        self.flush();
        let mut seqs = std::collections::BTreeMap::new();
        let mut hashes = Vec::new();
        for meta in self.doc.get_changes_meta(&[]) {
            let e = seqs.entry(meta.actor.to_bytes().to_vec()).or_insert(0);
            *e = (*e).max(meta.seq);
            hashes.push(meta.hash);
        }
        (seqs, hashes)
    }

    /// Changes that are waiting for dependencies this document lacks (a placed change never is:
    /// its dependencies were here).
    pub fn missing_deps(&mut self) -> Vec<automerge::ChangeHash> {
        self.doc.get_missing_deps(&[])
    }

    /// The whole document, compacted.
    pub fn save(&mut self) -> Vec<u8> {
        self.flush();
        self.doc.save()
    }

    /// A copy of the automerge document alone, to save elsewhere while this replica goes on: a
    /// relay snapshots a room this way, off the room's task.
    pub fn copy(&mut self) -> DocCopy {
        self.flush();
        DocCopy(self.doc.clone())
    }

    /// Current heads.
    pub fn heads(&mut self) -> Vec<automerge::ChangeHash> {
        self.flush();
        self.doc.get_heads()
    }

    /// Changes this replica has that a peer at `heads` lacks, as change bytes.
    pub fn changes_since(&mut self, heads: &[automerge::ChangeHash]) -> Vec<Vec<u8>> {
        self.flush();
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
        self.flush();
        other.flush();
        self.inserted.clear();
        self.local = None;
        self.doc.merge(&mut other.doc)?;
        self.absorb_patches()
    }
}

/// The chunks, their elements and the decoded ops of the op list `ops_obj` of `doc`.
fn read_op_list(doc: &AutoCommit, ops_obj: &ObjId) -> Result<(Vec<Chunk>, Actors, Vec<Op>)> {
    let mut ops = Vec::new();
    let mut chunks = Vec::new();
    let mut actors = Actors::default();
    for c in 0..doc.length(ops_obj) {
        let (obj, elem) = match doc.get(ops_obj, c)? {
            Some((Value::Object(ObjType::List), id)) => match elem_of(&mut actors, &id) {
                Some(e) => (id, e),
                None => return Err(SyncError::NotASession("a chunk is the root".into())),
            },
            _ => {
                return Err(SyncError::NotASession(format!(
                    "element {c} of the op list is not a chunk list"
                )));
            }
        };
        let n = doc.length(&obj);
        let mut elems = Vec::with_capacity(n);
        for i in 0..n {
            let index = ops.len();
            let element = doc.get(&obj, i)?;
            if let Some(e) = element
                .as_ref()
                .and_then(|(_, id)| elem_of(&mut actors, id))
            {
                elems.push(e);
            }
            ops.push(decode_element(element, index)?);
        }
        chunks.push(Chunk {
            obj,
            elem,
            ops: elems,
        });
    }
    Ok((chunks, actors, ops))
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
        doc.flush();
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
        doc.flush();
        doc.inserted.clear();
        doc.local = None;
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
