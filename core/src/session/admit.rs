//! Admission: what a relay checks before an op from a peer enters a shared log, so that every log it
//! keeps still folds. These are the fold's own reference rules ([`super::fold`]), checked against the
//! ops earlier in the list: undo and redo name an earlier op of the same author that is not itself an
//! undo or redo; deletes and deforms name strips an earlier op created; an accept names earlier guide
//! strokes and carries geometry that matches its recorded hash.

use super::op::{Op, OpBody, OpId, StripId, StrokeRole};
use crate::error::{CoreError, Result};

fn refused(op: &Op, message: String) -> CoreError {
    CoreError::InvalidOp {
        op: op.id.to_string(),
        message,
    }
}

/// Whether `creator` made the strip with index `index` (a manual stroke's strips, or the strips an
/// accept kept).
pub fn creates_strip(creator: &Op, index: u32) -> bool {
    match &creator.body {
        OpBody::Accept(a) => a.strips.binary_search(&index).is_ok(),
        OpBody::Stroke {
            role: StrokeRole::Manual,
            stroke,
        } => (index as usize) < super::fold::stroke_strip_count(stroke),
        _ => false,
    }
}

/// Every op id `op` refers to: its undo/redo target, the creators of the strips it names, the
/// guides of an accept.
pub fn references(op: &Op) -> Vec<OpId> {
    let mut out: Vec<OpId> = match &op.body {
        OpBody::Undo { target } | OpBody::Redo { target } => vec![*target],
        OpBody::Delete { strips } | OpBody::Deform { strips, .. } => {
            strips.iter().map(|s| s.op).collect()
        }
        OpBody::Accept(a) => a.guides.clone(),
        _ => Vec::new(),
    };
    out.sort_unstable();
    out.dedup();
    out
}

/// Checks `op` against the ops before it in the list; `earlier(id)` finds one of them by id (`None`
/// when no earlier op has that id). Structural validity ([`Op::validate`]) is checked too.
pub fn check_op<'a>(op: &Op, earlier: impl Fn(&OpId) -> Option<&'a Op>) -> Result<()> {
    op.validate()?;
    match &op.body {
        OpBody::Undo { target } | OpBody::Redo { target } => {
            check_toggle(op, target, earlier(target))?;
        }
        OpBody::Delete { strips } | OpBody::Deform { strips, .. } => {
            for id in strips {
                if !earlier(&id.op).is_some_and(|c| creates_strip(c, id.index)) {
                    return Err(unknown_strip(op, id));
                }
            }
        }
        OpBody::Accept(a) => {
            for g in &a.guides {
                check_guide(op, g, earlier(g))?;
            }
            let hash = a.geometry.digest_hex();
            if hash != a.geometry_hash {
                return Err(refused(
                    op,
                    format!(
                        "its geometry hashes to {hash}, not the recorded {}",
                        a.geometry_hash
                    ),
                ));
            }
        }
        OpBody::Stroke { .. } | OpBody::SetHead { .. } | OpBody::SetModel { .. } => {}
    }
    Ok(())
}

/// The rule for an undo or redo `op` naming `target`, found earlier in the list as `found` (or
/// not): an op of the same author that is not itself an undo or redo.
pub fn check_toggle(op: &Op, target: &OpId, found: Option<&Op>) -> Result<()> {
    let Some(t) = found else {
        return Err(refused(
            op,
            format!(
                "{} names op {target}, which is not earlier in the log",
                op.body.kind()
            ),
        ));
    };
    if t.author != op.author {
        return Err(refused(
            op,
            format!(
                "{} by {} names op {target} of {}: users undo and redo only their own ops",
                op.body.kind(),
                op.author,
                t.author
            ),
        ));
    }
    if t.body.undo_redo_target().is_some() {
        return Err(refused(
            op,
            "undos and redos are not themselves undone".into(),
        ));
    }
    Ok(())
}

/// The rule for a guide `id` of an accept `op`, found earlier in the list as `found` (or not): a
/// guide stroke.
pub fn check_guide(op: &Op, id: &OpId, found: Option<&Op>) -> Result<()> {
    match found {
        Some(Op {
            body:
                OpBody::Stroke {
                    role: StrokeRole::Guide,
                    ..
                },
            ..
        }) => Ok(()),
        Some(_) => Err(refused(
            op,
            format!("names {id} as a guide, but it is not a guide stroke"),
        )),
        None => Err(refused(
            op,
            format!("names guide {id}, which is not earlier in the log"),
        )),
    }
}

/// The error for a strip id no earlier op created.
pub fn unknown_strip(op: &Op, id: &StripId) -> CoreError {
    refused(op, format!("names strip {id}, which no earlier op created"))
}
