//! Making ops from what a user does: a replica's op factory, and the resolution of geometric
//! selections to strip ids (so the log holds ids, never geometry queries).

use super::fold::Folder;
use super::geometry::QuantisedStrips;
use super::op::{Accept, ActorId, Op, OpBody, OpId, StripId, StrokeRole};
use crate::brush::Stroke;
use crate::error::{CoreError, Result};
use crate::strip::Strip;
use crate::suggest::StyleClassifier;
use glam::Vec3;
use serde::{Deserialize, Serialize};

/// Which strips an accept, delete or deform applies to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Selection {
    /// `"all"`.
    All(AllTag),
    /// Strips whose root lies within `radius` of `near`.
    Near {
        /// Centre.
        near: Vec3,
        /// Radius, in head units.
        radius: f32,
    },
}

/// The literal `"all"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AllTag {
    /// Everything.
    All,
}

impl Selection {
    /// Everything.
    pub const ALL: Selection = Selection::All(AllTag::All);

    fn check(&self) -> Result<()> {
        if let Selection::Near { near, radius } = self
            && (!near.is_finite() || !radius.is_finite() || *radius < 0.0)
        {
            return Err(CoreError::InvalidParameter {
                name: "select",
                value: format!("near {near:?} radius {radius}"),
                reason: "a selection needs a finite centre and a finite, non-negative radius",
            });
        }
        Ok(())
    }

    fn picks(&self, root: Vec3) -> bool {
        match self {
            Selection::All(_) => true,
            Selection::Near { near, radius } => root.distance(*near) <= *radius,
        }
    }
}

/// Makes one replica's ops: ids from its actor and a counter.
#[derive(Debug, Clone)]
pub struct OpMaker {
    /// The replica's actor.
    pub actor: ActorId,
    /// The next counter value.
    pub next_seq: u64,
}

impl OpMaker {
    /// A replica whose first op gets counter 1.
    pub fn new(actor: ActorId) -> Self {
        Self { actor, next_seq: 1 }
    }

    /// Continues an actor's counter after the ops it already made in `ops`.
    pub fn resume(actor: ActorId, ops: &[Op]) -> Self {
        let next_seq = ops
            .iter()
            .filter(|o| o.id.actor == actor)
            .map(|o| o.id.seq + 1)
            .max()
            .unwrap_or(1);
        Self { actor, next_seq }
    }

    /// Wraps a body into an op.
    pub fn op(&mut self, author: &str, time_ms: u64, body: OpBody) -> Op {
        let id = OpId {
            actor: self.actor,
            seq: self.next_seq,
        };
        self.next_seq += 1;
        Op {
            id,
            author: author.to_string(),
            time_ms,
            body,
        }
    }
}

/// A stroke body, validated: the points, and that the brush makes usable strips of them on `head`
/// (an attach stroke far from the scalp, say, collapses and is refused here, before it enters the
/// log).
pub fn stroke(head: &crate::head::Head, role: StrokeRole, stroke: Stroke) -> Result<OpBody> {
    crate::strip::validate_polyline(&stroke.points)?;
    crate::brush::stroke_strips(head, &stroke)?;
    Ok(OpBody::Stroke { role, stroke })
}

/// Accepts (part of) the suggestion for the pending guides: classifies, fits, merges with the model
/// as the scene holds it, selects, and records everything replay needs.
pub fn accept(
    folder: &Folder<'_>,
    classifier: &dyn StyleClassifier,
    select: Selection,
) -> Result<OpBody> {
    select.check()?;
    let ctx = folder.context();
    let scene = folder.scene();
    let guides = scene.guide_strips();
    if guides.is_empty() {
        return Err(CoreError::InvalidParameter {
            name: "accept",
            value: "no pending guides".into(),
            reason: "draw guide strokes before accepting a suggestion",
        });
    }
    let model = scene.model_strips();
    let suggestion = ctx.engine.suggest(&guides, &model, classifier, None)?;
    // The op lists the picked strips by their index in the style, ascending.
    let mut chosen: Vec<(u32, &Strip)> = suggestion
        .source
        .iter()
        .zip(&suggestion.strips)
        .filter(|(_, s)| select.picks(s.points[0]))
        .map(|(&src, s)| (src, s))
        .collect();
    chosen.sort_unstable_by_key(|&(src, _)| src);
    let (strips, picked): (Vec<u32>, Vec<&Strip>) = chosen.into_iter().unzip();
    if strips.is_empty() {
        return Err(CoreError::InvalidParameter {
            name: "select",
            value: format!("{select:?}"),
            reason: "the selection picks no strip of the suggestion",
        });
    }
    let geometry = QuantisedStrips::of_strips(picked, ctx.engine.head.frame().radius);
    Ok(OpBody::Accept(Accept {
        guides: scene.guides.iter().map(|g| g.op).collect(),
        style: suggestion.style_id,
        database: ctx.database.to_string(),
        classifier: suggestion.classifier,
        engine: Some(crate::suggest::ENGINE_VERSION),
        strips,
        geometry_hash: geometry.digest_hex(),
        geometry,
    }))
}

/// The model's strips a selection picks, in id order; an error when it picks none.
pub fn select_strips(folder: &Folder<'_>, select: Selection) -> Result<Vec<StripId>> {
    select.check()?;
    let ids: Vec<StripId> = folder
        .scene()
        .strips
        .iter()
        .filter(|(_, s)| select.picks(s.points[0]))
        .map(|(id, _)| *id)
        .collect();
    if ids.is_empty() {
        return Err(CoreError::InvalidParameter {
            name: "select",
            value: format!("{select:?}"),
            reason: "the selection picks no strip of the model",
        });
    }
    Ok(ids)
}

/// A delete of the selected strips.
pub fn delete(folder: &Folder<'_>, select: Selection) -> Result<OpBody> {
    Ok(OpBody::Delete {
        strips: select_strips(folder, select)?,
    })
}

/// A deform of the selected strips.
pub fn deform(
    folder: &Folder<'_>,
    select: Selection,
    offset: Vec3,
    propagate: bool,
) -> Result<OpBody> {
    crate::brush::check_offset(folder.context().engine.head, offset)?;
    Ok(OpBody::Deform {
        strips: select_strips(folder, select)?,
        offset,
        propagate,
    })
}

/// `user`'s undo; an error when they have nothing to undo.
pub fn undo(folder: &Folder<'_>, user: &str) -> Result<OpBody> {
    folder
        .undo_target(user)
        .map(|target| OpBody::Undo { target })
        .ok_or_else(|| CoreError::InvalidParameter {
            name: "undo",
            value: user.to_string(),
            reason: "this user has no op in effect to undo",
        })
}

/// `user`'s redo; an error when they have nothing to redo.
pub fn redo(folder: &Folder<'_>, user: &str) -> Result<OpBody> {
    folder
        .redo_target(user)
        .map(|target| OpBody::Redo { target })
        .ok_or_else(|| CoreError::InvalidParameter {
            name: "redo",
            value: user.to_string(),
            reason: "this user has no undone op to redo",
        })
}
