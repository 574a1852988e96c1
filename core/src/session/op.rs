//! The op schema: what one entry of a session's log says, and its exact binary encoding.
//!
//! Every op carries an id (the replica's actor and a counter), its author, a wall-clock time (for
//! replay timelines only, never for logic), and a body. Floats are stored as their f32 bits
//! (postcard writes them little-endian), so the log is the truth, byte for byte. An encoded op starts
//! with the schema version as a varint, so a newer log is refused with a clear error instead of being
//! misread. Version 2 added the engine version to an accept ([`Accept::engine`]); ops of version 1
//! still decode (with no engine version), so older logs open and replay.

use super::geometry::QuantisedStrips;
use crate::brush::Stroke;
use crate::error::{CoreError, Result};
use glam::Vec3;
use serde::{Deserialize, Serialize};
use std::fmt;

/// Version of the op encoding this build writes; it reads this one and every one back to
/// [`OLDEST_SCHEMA_VERSION`].
pub const SCHEMA_VERSION: u32 = 2;

/// The oldest op encoding this build still reads.
pub const OLDEST_SCHEMA_VERSION: u32 = 1;

/// Largest encoded op accepted (a giant accept of many thousand strips stays well under it).
pub const MAX_OP_BYTES: usize = 16 << 20;

/// Most strip ids one delete or deform may name.
pub const MAX_SELECTION: usize = 200_000;

/// A replica's identity: 16 bytes, the automerge actor id of the replica that made the op.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct ActorId(pub [u8; 16]);

impl ActorId {
    /// A deterministic actor for a name (scripted sessions, tests): the first 16 bytes of
    /// SHA-256("hairbrush actor:" + name).
    pub fn for_name(name: &str) -> Self {
        use sha2::{Digest, Sha256};
        let mut h = Sha256::new();
        h.update(b"hairbrush actor:");
        h.update(name.as_bytes());
        let d = h.finalize();
        let mut a = [0u8; 16];
        a.copy_from_slice(&d[..16]);
        Self(a)
    }
}

impl fmt::Display for ActorId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for b in &self.0[..4] {
            write!(f, "{b:02x}")?;
        }
        Ok(())
    }
}

impl fmt::Debug for ActorId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "ActorId({self})")
    }
}

/// The id of an op: the actor that made it and that actor's counter (from 1).
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct OpId {
    /// Replica that made the op.
    pub actor: ActorId,
    /// Its counter on that replica.
    pub seq: u64,
}

impl fmt::Display for OpId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.actor, self.seq)
    }
}

impl fmt::Debug for OpId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "OpId({self})")
    }
}

/// A strip of the model: the op that created it and its index there (the strip index in the style
/// for an accept, the strip of the stroke for a manual stroke).
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct StripId {
    /// The creating op.
    pub op: OpId,
    /// Index within what that op created.
    pub index: u32,
}

impl fmt::Display for StripId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}#{}", self.op, self.index)
    }
}

impl fmt::Debug for StripId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "StripId({self})")
    }
}

/// What a stroke is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StrokeRole {
    /// A guide: feeds the suggestion, is not part of the model.
    Guide,
    /// A manual strip: part of the model as drawn.
    Manual,
}

/// Accepting (part of) the current suggestion.
///
/// Replay recomputes the accepted strips from what is recorded here, all of it immutable: the guide
/// strokes, the style, and which strips of the style were kept (the user's selection after merging
/// with the hair accepted then). The fit does not depend on the accepted hair (merging only removes
/// strips), so the recomputation is exact even when other users edited concurrently.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Accept {
    /// The guide strokes the suggestion was computed from, in drawing order (their last
    /// `max_guides` strips fed it).
    pub guides: Vec<OpId>,
    /// The chosen style's id.
    pub style: String,
    /// Digest of the database the suggestion came from.
    pub database: String,
    /// Name of the classifier that ranked the styles (the network's weights hash).
    pub classifier: String,
    /// Version of the suggestion engine that computed the geometry
    /// ([`crate::suggest::ENGINE_VERSION`]); `None` in ops of schema 1, which did not record it.
    pub engine: Option<u32>,
    /// Strip indices in the style that were accepted, ascending.
    pub strips: Vec<u32>,
    /// SHA-256 (hex) of the quantised geometry's canonical bytes.
    pub geometry_hash: String,
    /// The accepted geometry itself, quantised, so a log still opens after the database changed.
    pub geometry: QuantisedStrips,
}

/// The body of an op.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum OpBody {
    /// A drawn stroke.
    Stroke {
        /// Guide or manual.
        role: StrokeRole,
        /// Brush, mirror, raw points, brush parameters.
        stroke: Stroke,
    },
    /// Accept all or part of the suggestion.
    Accept(Accept),
    /// Delete strips of the model.
    Delete {
        /// The strips.
        strips: Vec<StripId>,
    },
    /// Move strips of the model, root fixed; with `propagate`, the others follow with a falloff.
    Deform {
        /// The strips.
        strips: Vec<StripId>,
        /// Displacement at the tip.
        offset: Vec3,
        /// Whether the other strips follow.
        propagate: bool,
    },
    /// Which head the session models on.
    SetHead {
        /// Its name (`hm08` for the bundled MakeHuman head).
        head: String,
    },
    /// Which database and classifier the session uses.
    SetModel {
        /// Database digest.
        database: String,
        /// Classifier name.
        classifier: String,
    },
    /// Undo one of the author's own ops.
    Undo {
        /// The op undone.
        target: OpId,
    },
    /// Redo one of the author's own undone ops.
    Redo {
        /// The op redone.
        target: OpId,
    },
}

impl OpBody {
    /// A guide stroke drawn with the free brush, no mirror, default parameters.
    pub fn free_guide(points: Vec<Vec3>) -> Self {
        OpBody::Stroke {
            role: StrokeRole::Guide,
            stroke: Stroke {
                brush: crate::brush::BrushKind::Free,
                mirror: false,
                points,
                params: crate::brush::BrushParams::default(),
            },
        }
    }

    /// The kind's name, as the script format spells it.
    pub fn kind(&self) -> &'static str {
        match self {
            OpBody::Stroke { .. } => "stroke",
            OpBody::Accept(_) => "accept",
            OpBody::Delete { .. } => "delete",
            OpBody::Deform { .. } => "deform",
            OpBody::SetHead { .. } => "set_head",
            OpBody::SetModel { .. } => "set_model",
            OpBody::Undo { .. } => "undo",
            OpBody::Redo { .. } => "redo",
        }
    }

    /// The op an undo or redo names.
    pub fn undo_redo_target(&self) -> Option<OpId> {
        match self {
            OpBody::Undo { target } | OpBody::Redo { target } => Some(*target),
            _ => None,
        }
    }
}

/// One entry of the log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Op {
    /// Its id.
    pub id: OpId,
    /// The user who made it.
    pub author: String,
    /// Wall-clock time in milliseconds since the Unix epoch; for timelines only.
    pub time_ms: u64,
    /// What it does.
    pub body: OpBody,
}

impl Op {
    /// The exact encoding: schema version (varint), then the op (postcard).
    pub fn encode(&self) -> Result<Vec<u8>> {
        let mut out = postcard::to_stdvec(&SCHEMA_VERSION).map_err(encode_error)?;
        out.extend(postcard::to_stdvec(self).map_err(encode_error)?);
        Ok(out)
    }

    /// Decodes and validates an op; every failure names what is wrong.
    pub fn decode(bytes: &[u8]) -> Result<Self> {
        if bytes.len() > MAX_OP_BYTES {
            return Err(CoreError::Decode(format!(
                "op of {} bytes exceeds the limit of {MAX_OP_BYTES}",
                bytes.len()
            )));
        }
        let (version, rest): (u32, &[u8]) = postcard::take_from_bytes(bytes)
            .map_err(|e| CoreError::Decode(format!("op without a schema version: {e}")))?;
        let malformed = |e: postcard::Error| CoreError::Decode(format!("malformed op: {e}"));
        let (op, rest): (Op, &[u8]) = match version {
            SCHEMA_VERSION => postcard::take_from_bytes(rest).map_err(malformed)?,
            1 => {
                let (op, rest): (v1::Op, &[u8]) =
                    postcard::take_from_bytes(rest).map_err(malformed)?;
                (op.into(), rest)
            }
            found => {
                return Err(CoreError::Schema {
                    found,
                    supported: SCHEMA_VERSION,
                });
            }
        };
        if !rest.is_empty() {
            return Err(CoreError::Decode(format!(
                "{} trailing bytes after op {}",
                rest.len(),
                op.id
            )));
        }
        op.validate()?;
        Ok(op)
    }

    /// Checks what the fold must be able to trust: finite, bounded numbers and sizes.
    pub fn validate(&self) -> Result<()> {
        let bad = |message: String| CoreError::InvalidOp {
            op: self.id.to_string(),
            message,
        };
        if self.author.is_empty() || self.author.len() > 256 {
            return Err(bad("an author name needs 1 to 256 bytes".into()));
        }
        match &self.body {
            OpBody::Stroke { stroke, .. } => {
                crate::strip::validate_polyline(&stroke.points).map_err(|e| bad(e.to_string()))?;
                crate::brush::validate_params(&stroke.params).map_err(|e| bad(e.to_string()))?;
            }
            OpBody::Accept(a) => {
                if a.guides.is_empty() {
                    return Err(bad("an accept names no guide".into()));
                }
                if a.strips.windows(2).any(|w| w[0] >= w[1]) {
                    return Err(bad(
                        "accepted strip indices must be strictly ascending".into()
                    ));
                }
                if a.strips.len() != a.geometry.strips.len() {
                    return Err(bad(format!(
                        "{} strip indices but {} quantised strips",
                        a.strips.len(),
                        a.geometry.strips.len()
                    )));
                }
                a.geometry.validate().map_err(|e| bad(e.to_string()))?;
            }
            OpBody::Delete { strips } | OpBody::Deform { strips, .. } => {
                if strips.len() > MAX_SELECTION {
                    return Err(bad(format!("{} strips selected", strips.len())));
                }
                if let OpBody::Deform { offset, .. } = &self.body
                    && (!offset.is_finite() || offset.length() > 1e4)
                {
                    return Err(bad(format!("deformation offset {offset:?} is not finite")));
                }
            }
            OpBody::SetHead { head } => {
                if head.is_empty() || head.len() > 256 {
                    return Err(bad("a head name needs 1 to 256 bytes".into()));
                }
            }
            OpBody::SetModel { .. } | OpBody::Undo { .. } | OpBody::Redo { .. } => {}
        }
        Ok(())
    }
}

/// The ops of schema version 1, read into this version's types: the same encoding but for an
/// accept, which had no engine version. The types it shares with this version (ids, strokes,
/// quantised strips) are encoded as they were in version 1; a later schema that changes one of
/// them needs a frozen copy of it here.
mod v1 {
    use super::{OpId, QuantisedStrips, StripId, Stroke, StrokeRole, Vec3};
    use serde::Deserialize;

    #[derive(Deserialize)]
    pub(super) struct Op {
        id: OpId,
        author: String,
        time_ms: u64,
        body: OpBody,
    }

    #[derive(Deserialize)]
    struct Accept {
        guides: Vec<OpId>,
        style: String,
        database: String,
        classifier: String,
        strips: Vec<u32>,
        geometry_hash: String,
        geometry: QuantisedStrips,
    }

    /// Variant for variant [`super::OpBody`] as it was (postcard numbers the variants in order).
    #[derive(Deserialize)]
    enum OpBody {
        Stroke {
            role: StrokeRole,
            stroke: Stroke,
        },
        Accept(Accept),
        Delete {
            strips: Vec<StripId>,
        },
        Deform {
            strips: Vec<StripId>,
            offset: Vec3,
            propagate: bool,
        },
        SetHead {
            head: String,
        },
        SetModel {
            database: String,
            classifier: String,
        },
        Undo {
            target: OpId,
        },
        Redo {
            target: OpId,
        },
    }

    impl From<Op> for super::Op {
        fn from(op: Op) -> Self {
            use super::OpBody as Now;
            let body = match op.body {
                OpBody::Stroke { role, stroke } => Now::Stroke { role, stroke },
                OpBody::Accept(a) => Now::Accept(super::Accept {
                    guides: a.guides,
                    style: a.style,
                    database: a.database,
                    classifier: a.classifier,
                    engine: None,
                    strips: a.strips,
                    geometry_hash: a.geometry_hash,
                    geometry: a.geometry,
                }),
                OpBody::Delete { strips } => Now::Delete { strips },
                OpBody::Deform {
                    strips,
                    offset,
                    propagate,
                } => Now::Deform {
                    strips,
                    offset,
                    propagate,
                },
                OpBody::SetHead { head } => Now::SetHead { head },
                OpBody::SetModel {
                    database,
                    classifier,
                } => Now::SetModel {
                    database,
                    classifier,
                },
                OpBody::Undo { target } => Now::Undo { target },
                OpBody::Redo { target } => Now::Redo { target },
            };
            Self {
                id: op.id,
                author: op.author,
                time_ms: op.time_ms,
                body,
            }
        }
    }
}

fn encode_error(e: postcard::Error) -> CoreError {
    CoreError::Decode(format!("op could not be encoded: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::strip::{Strip, StripStyle};

    /// An accept as schema 1 wrote it: the same fields but the engine version.
    #[derive(Serialize)]
    struct AcceptV1<'a> {
        guides: &'a [OpId],
        style: &'a str,
        database: &'a str,
        classifier: &'a str,
        strips: &'a [u32],
        geometry_hash: &'a str,
        geometry: &'a QuantisedStrips,
    }

    /// Schema 1's op bodies up to the accept (postcard numbers the variants in order).
    #[derive(Serialize)]
    enum BodyV1<'a> {
        _Stroke,
        Accept(AcceptV1<'a>),
    }

    #[derive(Serialize)]
    struct OpV1<'a> {
        id: OpId,
        author: &'a str,
        time_ms: u64,
        body: BodyV1<'a>,
    }

    fn accept_op(engine: Option<u32>) -> Op {
        let points: Vec<Vec3> = (0..40)
            .map(|i| Vec3::new(0.01 * i as f32, 1.0 - 0.02 * i as f32, 0.3))
            .collect();
        let strip = Strip::from_polyline(&points, StripStyle::default(), Vec3::Z).expect("strip");
        let geometry = QuantisedStrips::of_strips([&strip], 1.0);
        let actor = ActorId::for_name("ana");
        Op {
            id: OpId { actor, seq: 2 },
            author: "ana".into(),
            time_ms: 77,
            body: OpBody::Accept(Accept {
                guides: vec![OpId { actor, seq: 1 }],
                style: "scalp-medium-left".into(),
                database: "ab".repeat(32),
                classifier: "pairnet".into(),
                engine,
                strips: vec![5],
                geometry_hash: geometry.digest_hex(),
                geometry,
            }),
        }
    }

    #[test]
    fn accepts_of_schema_1_decode_without_an_engine_version() {
        let op = accept_op(None);
        let OpBody::Accept(a) = &op.body else {
            unreachable!("an accept")
        };
        let mut bytes = postcard::to_stdvec(&1u32).expect("version");
        bytes.extend(
            postcard::to_stdvec(&OpV1 {
                id: op.id,
                author: &op.author,
                time_ms: op.time_ms,
                body: BodyV1::Accept(AcceptV1 {
                    guides: &a.guides,
                    style: &a.style,
                    database: &a.database,
                    classifier: &a.classifier,
                    strips: &a.strips,
                    geometry_hash: &a.geometry_hash,
                    geometry: &a.geometry,
                }),
            })
            .expect("encodes"),
        );
        assert_eq!(Op::decode(&bytes).expect("a schema-1 accept decodes"), op);
        // This build writes schema 2, with the engine version, and reads it back.
        let current = accept_op(Some(crate::suggest::ENGINE_VERSION));
        let encoded = current.encode().expect("encodes");
        assert_eq!(encoded[0], SCHEMA_VERSION as u8);
        assert_eq!(Op::decode(&encoded).expect("decodes"), current);
        // Schema-1 bytes labelled 2 (the engine version missing) are malformed, not misread.
        let mut mislabelled = bytes.clone();
        mislabelled[0] = 2;
        assert!(matches!(
            Op::decode(&mislabelled),
            Err(CoreError::Decode(_))
        ));
    }
}
