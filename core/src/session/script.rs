//! Scripted sessions: the JSON format that tests, the demo and headless clients play.
//!
//! `{"users": [..], "ops": [{"user": u, "op": "stroke", "role": "guide"|"manual", "brush": ..,
//! "mirror": .., "points": [[x,y,z],..]} | {"user": u, "op": "accept", "select": "all" | {"near":
//! [x,y,z], "radius": r}} | {"user": u, "op": "deform", "select": {..}, "offset": [dx,dy,dz],
//! "propagate": bool} | {"user": u, "op": "delete", "select": {..}} | {"user": u, "op": "undo"} |
//! {"user": u, "op": "redo"}]}`. Selections are resolved to strip ids when the op is made.

use super::fold::Folder;
use super::make::{self, Selection};
use super::op::{OpBody, StrokeRole};
use crate::brush::{BrushKind, BrushParams, Stroke};
use crate::error::{CoreError, Result};
use crate::suggest::StyleClassifier;
use glam::Vec3;
use serde::{Deserialize, Serialize};

/// Most steps in one script.
pub const MAX_SCRIPT_OPS: usize = 1_000_000;

/// A scripted session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Script {
    /// The users taking part.
    pub users: Vec<String>,
    /// Their actions, in order.
    pub ops: Vec<Step>,
}

/// One scripted action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Step {
    /// Who acts.
    pub user: String,
    /// What they do.
    #[serde(flatten)]
    pub action: Action,
}

fn default_role() -> StrokeRole {
    StrokeRole::Guide
}

fn default_brush() -> BrushKind {
    BrushKind::Free
}

/// A scripted action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "lowercase")]
pub enum Action {
    /// Draw a stroke.
    Stroke {
        /// Guide (default) or manual.
        #[serde(default = "default_role")]
        role: StrokeRole,
        /// Brush (free by default).
        #[serde(default = "default_brush")]
        brush: BrushKind,
        /// Mirror across the sagittal plane.
        #[serde(default)]
        mirror: bool,
        /// The polyline.
        points: Vec<Vec3>,
        /// Brush parameters.
        #[serde(default)]
        params: BrushParams,
    },
    /// Accept the current suggestion, all or a part.
    Accept {
        /// Which strips of the suggestion.
        select: Selection,
    },
    /// Deform strips of the model.
    Deform {
        /// Which strips.
        select: Selection,
        /// Displacement at the tip.
        offset: Vec3,
        /// Whether the others follow.
        #[serde(default)]
        propagate: bool,
    },
    /// Delete strips of the model.
    Delete {
        /// Which strips.
        select: Selection,
    },
    /// Undo the user's latest op in effect.
    Undo,
    /// Redo the user's latest undone op.
    Redo,
}

impl Script {
    /// Parses and checks a script: known users, at most [`MAX_SCRIPT_OPS`] steps.
    pub fn from_json(bytes: &[u8]) -> Result<Self> {
        let script: Script = serde_json::from_slice(bytes).map_err(|e| CoreError::InvalidParameter {
            name: "script",
            value: format!("line {} column {}: {e}", e.line(), e.column()),
            reason: "not a session script: expected {\"users\": [..], \"ops\": [{\"user\", \"op\", ..}]}",
        })?;
        if script.ops.len() > MAX_SCRIPT_OPS {
            return Err(CoreError::InvalidParameter {
                name: "ops",
                value: script.ops.len().to_string(),
                reason: "a script holds at most 1,000,000 steps",
            });
        }
        for (i, step) in script.ops.iter().enumerate() {
            if !script.users.contains(&step.user) {
                return Err(CoreError::InvalidParameter {
                    name: "user",
                    value: format!("step {i}: {}", step.user),
                    reason: "every step's user must be listed in \"users\"",
                });
            }
        }
        Ok(script)
    }
}

impl Action {
    /// The op body this action makes on the current state of `folder`.
    pub fn make(
        &self,
        folder: &Folder<'_>,
        classifier: &dyn StyleClassifier,
        user: &str,
    ) -> Result<OpBody> {
        match self {
            Action::Stroke {
                role,
                brush,
                mirror,
                points,
                params,
            } => make::stroke(
                folder.context().engine.head,
                *role,
                Stroke {
                    brush: *brush,
                    mirror: *mirror,
                    points: points.clone(),
                    params: *params,
                },
            ),
            Action::Accept { select } => make::accept(folder, classifier, *select),
            Action::Deform {
                select,
                offset,
                propagate,
            } => make::deform(folder, *select, *offset, *propagate),
            Action::Delete { select } => make::delete(folder, *select),
            Action::Undo => make::undo(folder, user),
            Action::Redo => make::redo(folder, user),
        }
    }
}
