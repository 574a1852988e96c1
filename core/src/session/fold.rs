//! The fold: `Scene = fold(ops)`, pure, deterministic and incremental.
//!
//! The log is walked in its (automerge) list order. Undo/redo first decides which ops are effective:
//! an op is undone when the last undo or redo naming it, in list order, is an undo; undos and redos
//! name only their author's own ops and are not themselves undoable. Every replica folds the same list,
//! so every replica agrees, whatever order concurrent undos arrived in.
//!
//! Effective ops then change the scene in order: guide strokes become pending guides, manual strokes
//! and accepts add strips, deletes remove them, deforms move them. Ops naming a strip that was
//! created earlier but is gone (deleted, or its creator undone, perhaps concurrently) skip it; a strip
//! that no earlier op created is an error.
//!
//! Incremental: appending ops applies only them. An undo of an older op, or ops merged into the middle
//! of the list, refold from the last checkpoint (a scene snapshot kept every [`CHECKPOINT_EVERY`] ops;
//! strips are shared between snapshots) before the first change. Derived geometry (stroke strips,
//! recomputed accepts) is cached per op id, so a refold does not recompute suggestions.

use super::geometry::QuantisedStrips;
use super::op::{Accept, Op, OpBody, OpId, StripId, StrokeRole};
use crate::brush::{deform_strip, propagation_weight, stroke_strips};
use crate::error::{CoreError, Result};
use crate::mesh::{Mesh, mesh_strips};
use crate::strip::Strip;
use crate::suggest::{ENGINE_VERSION, Engine};
use glam::Vec3;
use std::collections::BTreeMap;
use std::sync::Arc;

/// Ops between scene checkpoints.
pub const CHECKPOINT_EVERY: usize = 128;

/// σ of the falloff of a propagated manual deformation, relative to the cranium radius.
pub const DEFORM_SIGMA_RELATIVE: f32 = 0.2;

/// Propagation weights below this leave a strip untouched (at σ = 0.2 radii: strips whose root is
/// more than 0.74 radii from every selected root).
pub const DEFORM_MIN_WEIGHT: f32 = 1e-3;

/// How accepts are replayed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplayMode {
    /// Recompute every accepted suggestion from its recorded inputs and check it against the
    /// recorded geometry hash (regression tests, `replay`). An accept of another database is an
    /// error at once; one of another engine version is recomputed too (an engine change need not
    /// change every accept), and when it differs the error names both versions.
    Recompute,
    /// Use the geometry the accept recorded (after an upgrade of the database or the network).
    TrustLog,
}

/// What the fold runs against.
#[derive(Debug, Clone, Copy)]
pub struct FoldContext<'a> {
    /// The suggestion engine (head and database).
    pub engine: &'a Engine<'a>,
    /// Digest of the engine's database, compared with what accepts recorded.
    pub database: &'a str,
    /// How accepts are replayed.
    pub mode: ReplayMode,
}

/// Pending guides: a guide stroke and its strips.
#[derive(Debug, Clone)]
pub struct Guide {
    /// The stroke op.
    pub op: OpId,
    /// Its strips (two with mirror, three for a braid).
    pub strips: Arc<Vec<Strip>>,
}

/// The state of a session after some ops.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    /// Strips of the model (accepted and manual), by id.
    pub strips: BTreeMap<StripId, Arc<Strip>>,
    /// Guide strokes not yet consumed by an accept, in log order.
    pub guides: Vec<Guide>,
    /// The head set by the last SetHead.
    pub head: Option<String>,
    /// Database and classifier set by the last SetModel.
    pub model: Option<(String, String)>,
    /// References to strips that were gone when an op applied (skipped, not errors).
    pub skipped_refs: usize,
}

impl Scene {
    /// The model's strips in id order.
    pub fn model_strips(&self) -> Vec<Strip> {
        self.strips.values().map(|s| (**s).clone()).collect()
    }

    /// Pending guide strips in order.
    pub fn guide_strips(&self) -> Vec<Strip> {
        self.guides
            .iter()
            .flat_map(|g| g.strips.iter().cloned())
            .collect()
    }

    /// Meshes of the model's strips in id order.
    pub fn mesh(&self, n_cross: usize) -> Result<Mesh> {
        mesh_strips(self.strips.values().map(|s| &**s), n_cross)
    }

    /// Ids of the model's strips whose root lies within `radius` of `center`, in id order.
    pub fn select_near(&self, center: Vec3, radius: f32) -> Vec<StripId> {
        self.strips
            .iter()
            .filter(|(_, s)| s.points[0].distance(center) <= radius)
            .map(|(id, _)| *id)
            .collect()
    }
}

/// What an op derived once: stroke strips, or an accept's (dequantised) strips.
#[derive(Debug, Clone)]
enum Derived {
    Strips(Arc<Vec<Strip>>),
}

/// Counters of the work a fold did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FoldStats {
    /// Ops applied to a scene (an op refolded twice counts twice).
    pub applied: usize,
    /// Refolds that restarted from a checkpoint before the end.
    pub refolds: usize,
    /// Accepts recomputed through the suggestion engine.
    pub recomputed_accepts: usize,
    /// Strokes the brush could not build (they add no strips).
    pub collapsed_strokes: usize,
}

/// The incremental fold over a growing (or merged) op list.
#[derive(Debug)]
pub struct Folder<'a> {
    ctx: FoldContext<'a>,
    ops: Vec<Arc<Op>>,
    position: BTreeMap<OpId, usize>,
    /// Per op: the position of the last undo/redo naming it.
    last_toggle: Vec<Option<usize>>,
    scene: Scene,
    /// How many ops `scene` reflects.
    scene_at: usize,
    /// (ops applied, scene), ascending.
    checkpoints: Vec<(usize, Scene)>,
    derived: BTreeMap<OpId, Derived>,
    stats: FoldStats,
}

fn op_error(op: &Op, message: impl Into<String>) -> CoreError {
    CoreError::InvalidOp {
        op: op.id.to_string(),
        message: message.into(),
    }
}

impl<'a> Folder<'a> {
    /// An empty session.
    pub fn new(ctx: FoldContext<'a>) -> Self {
        Self {
            ctx,
            ops: Vec::new(),
            position: BTreeMap::new(),
            last_toggle: Vec::new(),
            scene: Scene::default(),
            scene_at: 0,
            checkpoints: Vec::new(),
            derived: BTreeMap::new(),
            stats: FoldStats::default(),
        }
    }

    /// Folds `ops` from scratch.
    pub fn fold(ctx: FoldContext<'a>, ops: &[Op]) -> Result<Self> {
        let mut folder = Self::new(ctx);
        folder.update(ops)?;
        Ok(folder)
    }

    /// The context.
    pub fn context(&self) -> FoldContext<'a> {
        self.ctx
    }

    /// The folded ops, in list order.
    pub fn ops(&self) -> &[Arc<Op>] {
        &self.ops
    }

    /// The current scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Work counters.
    pub fn stats(&self) -> FoldStats {
        self.stats
    }

    /// The op with this id, if folded.
    pub fn op(&self, id: &OpId) -> Option<&Op> {
        self.position.get(id).map(|&i| &*self.ops[i])
    }

    /// Whether the op at `index` is in effect (not undone). Undos and redos always are.
    pub fn is_effective(&self, index: usize) -> bool {
        match self.last_toggle.get(index).copied().flatten() {
            Some(t) => !matches!(self.ops[t].body, OpBody::Undo { .. }),
            None => true,
        }
    }

    /// What `user`'s next undo targets: their latest effective op that is not an undo or redo.
    pub fn undo_target(&self, user: &str) -> Option<OpId> {
        (0..self.ops.len()).rev().find_map(|i| {
            let op = &self.ops[i];
            (op.author == user && op.body.undo_redo_target().is_none() && self.is_effective(i))
                .then_some(op.id)
        })
    }

    /// What `user`'s next redo targets: the op of their most recent undo that is still undone, looking
    /// back only to their last op that is not an undo or redo (a new edit ends the redo chain).
    pub fn redo_target(&self, user: &str) -> Option<OpId> {
        for op in self.ops.iter().rev().filter(|op| op.author == user) {
            match op.body {
                OpBody::Undo { target } => {
                    let t = self.position.get(&target).copied()?;
                    if !self.is_effective(t) {
                        return Some(target);
                    }
                }
                OpBody::Redo { .. } => {}
                _ => return None,
            }
        }
        None
    }

    /// Brings the fold to `ops`: usually the folded list plus new ops at the end (applied
    /// incrementally); ops merged in earlier refold from the checkpoint before them. On error the
    /// folder keeps the longest prefix of `ops` that folded, and the error names the failing op.
    pub fn update(&mut self, ops: &[Op]) -> Result<()> {
        let common = self
            .ops
            .iter()
            .zip(ops)
            .take_while(|(a, b)| a.id == b.id)
            .count();
        let mut dirty = self.scene_at.min(common);
        if common < self.ops.len() {
            // The list changed before its end: rebuild the undo bookkeeping of the common prefix.
            let old_effective: Vec<bool> = (0..common).map(|i| self.is_effective(i)).collect();
            self.truncate_meta(common);
            self.rebuild_meta_prefix();
            if let Some(first) = (0..common).find(|&i| self.is_effective(i) != old_effective[i]) {
                dirty = dirty.min(first);
            }
        }
        for (i, op) in ops.iter().enumerate().skip(common) {
            match self.push_meta(Arc::new(op.clone())) {
                Ok(Some(toggled)) => dirty = dirty.min(toggled),
                Ok(None) => {}
                Err(e) => {
                    self.refold_from(dirty, i)?;
                    return Err(e);
                }
            }
        }
        let n = self.ops.len();
        self.refold_from(dirty, n)
    }

    /// Appends one op (the common case: a local action, or a change that arrived in order).
    pub fn push(&mut self, op: Op) -> Result<()> {
        let toggled = self.push_meta(Arc::new(op))?;
        let n = self.ops.len();
        self.refold_from(toggled.unwrap_or(n - 1).min(self.scene_at), n)
    }

    /// Drops ops at and after `len` from the bookkeeping.
    fn truncate_meta(&mut self, len: usize) {
        for op in self.ops.drain(len..) {
            self.position.remove(&op.id);
            self.derived.remove(&op.id);
        }
        self.last_toggle.truncate(len);
    }

    /// Keeps only the first `len` ops (after an op failed to apply): their undo state may change
    /// with the later undos gone, and the scene is refolded where it does.
    fn keep_prefix(&mut self, len: usize) -> Result<()> {
        let old: Vec<bool> = (0..len).map(|i| self.is_effective(i)).collect();
        self.truncate_meta(len);
        self.rebuild_meta_prefix();
        let changed = (0..len).find(|&i| self.is_effective(i) != old[i]);
        self.scene_at = self.scene_at.min(len);
        match changed {
            Some(first) => self.refold_from(first, len),
            None => Ok(()),
        }
    }

    /// Recomputes the undo/redo state of the folded ops.
    fn rebuild_meta_prefix(&mut self) {
        for t in &mut self.last_toggle {
            *t = None;
        }
        for i in 0..self.ops.len() {
            if let Some(target) = self.ops[i].body.undo_redo_target()
                && let Some(&t) = self.position.get(&target)
            {
                self.last_toggle[t] = Some(i);
            }
        }
    }

    /// Appends one op to the bookkeeping; returns the position of an op whose effect it toggled.
    fn push_meta(&mut self, op: Arc<Op>) -> Result<Option<usize>> {
        op.validate()?;
        if self.position.contains_key(&op.id) {
            return Err(op_error(&op, "an op with this id is already in the log"));
        }
        let i = self.ops.len();
        let mut toggled = None;
        if let Some(target) = op.body.undo_redo_target() {
            let found = self.position.get(&target).copied();
            super::admit::check_toggle(&op, &target, found.map(|t| &*self.ops[t]))?;
            // `check_toggle` refused a target that is not in the log.
            let Some(t) = found else {
                return Ok(None);
            };
            let before = self.is_effective(t);
            self.last_toggle[t] = Some(i);
            let after = !matches!(op.body, OpBody::Undo { .. });
            if before != after {
                toggled = Some(t);
            }
        }
        self.position.insert(op.id, i);
        self.ops.push(op);
        self.last_toggle.push(None);
        Ok(toggled)
    }

    /// Restores the scene to the last checkpoint at or before `from` ops, then applies ops up to
    /// `to`.
    fn refold_from(&mut self, from: usize, to: usize) -> Result<()> {
        if from < self.scene_at {
            self.stats.refolds += 1;
            while self.checkpoints.last().is_some_and(|(at, _)| *at > from) {
                self.checkpoints.pop();
            }
            match self.checkpoints.last() {
                Some((at, scene)) => {
                    self.scene = scene.clone();
                    self.scene_at = *at;
                }
                None => {
                    self.scene = Scene::default();
                    self.scene_at = 0;
                }
            }
        }
        let to = to.min(self.ops.len());
        while self.scene_at < to {
            let i = self.scene_at;
            if let Err(e) = self.apply(i) {
                self.keep_prefix(i)?;
                return Err(e);
            }
            self.scene_at += 1;
            self.stats.applied += 1;
            if self.scene_at.is_multiple_of(CHECKPOINT_EVERY) {
                self.checkpoints.push((self.scene_at, self.scene.clone()));
            }
        }
        Ok(())
    }

    fn apply(&mut self, i: usize) -> Result<()> {
        if !self.is_effective(i) {
            return Ok(());
        }
        let op = self.ops[i].clone();
        match &op.body {
            OpBody::Stroke { role, .. } => {
                let strips = self.stroke_strips(i)?;
                let id = op.id;
                match role {
                    StrokeRole::Guide => self.scene.guides.push(Guide { op: id, strips }),
                    StrokeRole::Manual => {
                        for (k, s) in strips.iter().enumerate() {
                            self.scene.strips.insert(
                                StripId {
                                    op: id,
                                    index: k as u32,
                                },
                                Arc::new(s.clone()),
                            );
                        }
                    }
                }
            }
            OpBody::Accept(accept) => {
                let strips = self.accept_strips(i, accept)?;
                let id = op.id;
                for (index, s) in accept.strips.iter().zip(strips.iter()) {
                    self.scene.strips.insert(
                        StripId {
                            op: id,
                            index: *index,
                        },
                        Arc::new(s.clone()),
                    );
                }
                self.scene.guides.retain(|g| !accept.guides.contains(&g.op));
            }
            OpBody::Delete { strips } => {
                for id in strips {
                    self.check_known(i, id)?;
                    if self.scene.strips.remove(id).is_none() {
                        self.scene.skipped_refs += 1;
                    }
                }
            }
            OpBody::Deform {
                strips,
                offset,
                propagate,
            } => {
                let mut selected = Vec::with_capacity(strips.len());
                for id in strips {
                    self.check_known(i, id)?;
                    match self.scene.strips.get(id) {
                        Some(s) => selected.push((*id, s.points[0])),
                        None => self.scene.skipped_refs += 1,
                    }
                }
                selected.sort_by_key(|s| s.0);
                selected.dedup_by(|a, b| a.0 == b.0);
                let roots: Vec<Vec3> = selected.iter().map(|s| s.1).collect();
                let head = self.ctx.engine.head;
                let sigma = DEFORM_SIGMA_RELATIVE * head.frame().radius;
                let (offset, propagate) = (*offset, *propagate);
                for (id, strip) in self.scene.strips.iter_mut() {
                    let weight = if selected.binary_search_by(|s| s.0.cmp(id)).is_ok() {
                        1.0
                    } else if propagate {
                        propagation_weight(&roots, strip.points[0], sigma)
                    } else {
                        continue;
                    };
                    if weight < DEFORM_MIN_WEIGHT {
                        continue;
                    }
                    deform_strip(head, Arc::make_mut(strip), offset * weight);
                }
            }
            OpBody::SetHead { head } => self.scene.head = Some(head.clone()),
            OpBody::SetModel {
                database,
                classifier,
            } => self.scene.model = Some((database.clone(), classifier.clone())),
            OpBody::Undo { .. } | OpBody::Redo { .. } => {}
        }
        Ok(())
    }

    /// A strip id is known when an earlier op created it (whether or not it still exists).
    fn check_known(&self, i: usize, id: &StripId) -> Result<()> {
        let creator = self.position.get(&id.op).filter(|&&c| c < i);
        if creator.is_some_and(|&c| super::admit::creates_strip(&self.ops[c], id.index)) {
            Ok(())
        } else {
            Err(super::admit::unknown_strip(&self.ops[i], id))
        }
    }

    fn stroke_strips(&mut self, i: usize) -> Result<Arc<Vec<Strip>>> {
        let op = &self.ops[i];
        if let Some(Derived::Strips(s)) = self.derived.get(&op.id) {
            return Ok(s.clone());
        }
        let OpBody::Stroke { stroke, .. } = &op.body else {
            return Err(op_error(op, "is not a stroke"));
        };
        // A stroke the brush cannot build (an attach stroke far from the scalp) is refused when it is
        // made (`make::stroke`); one that reaches a log anyway (from an older or foreign client)
        // adds no strips, so every log still folds, the same way everywhere.
        let strips = Arc::new(match stroke_strips(self.ctx.engine.head, stroke) {
            Ok(strips) => strips,
            Err(_) => {
                self.stats.collapsed_strokes += 1;
                Vec::new()
            }
        });
        self.derived.insert(op.id, Derived::Strips(strips.clone()));
        Ok(strips)
    }

    /// The strips of the guide strokes an accept names, in its order.
    pub fn accept_guides(&mut self, i: usize, accept: &Accept) -> Result<Vec<Strip>> {
        let mut guides = Vec::new();
        for g in &accept.guides {
            let found = self.position.get(g).copied().filter(|&c| c < i);
            super::admit::check_guide(&self.ops[i], g, found.map(|c| &*self.ops[c]))?;
            // `check_guide` refused a guide that is not earlier in the log.
            let Some(c) = found else {
                continue;
            };
            guides.extend(self.stroke_strips(c)?.iter().cloned());
        }
        Ok(guides)
    }

    fn accept_strips(&mut self, i: usize, accept: &Accept) -> Result<Arc<Vec<Strip>>> {
        let id = self.ops[i].id;
        if let Some(Derived::Strips(s)) = self.derived.get(&id) {
            return Ok(s.clone());
        }
        let stored_hash = accept.geometry.digest_hex();
        if stored_hash != accept.geometry_hash {
            return Err(op_error(
                &self.ops[i],
                format!(
                    "its stored geometry hashes to {stored_hash}, not the recorded {}: the log is corrupt",
                    accept.geometry_hash
                ),
            ));
        }
        let geometry = match self.ctx.mode {
            ReplayMode::TrustLog => accept.geometry.clone(),
            ReplayMode::Recompute => {
                if accept.database != self.ctx.database {
                    return Err(op_error(
                        &self.ops[i],
                        format!(
                            "was accepted with database {}, this build has {}: replay with --trust-log \
                             to use the stored geometry",
                            short(&accept.database),
                            short(self.ctx.database)
                        ),
                    ));
                }
                let guides = self.accept_guides(i, accept)?;
                self.stats.recomputed_accepts += 1;
                let recomputed = recompute_accept(self.ctx.engine, &guides, accept)
                    .map_err(|e| op_error(&self.ops[i], e.to_string()))?;
                let hash = recomputed.digest_hex();
                if hash != accept.geometry_hash {
                    // Another engine's arithmetic is the likely cause (an accept of schema 1
                    // did not record its engine, so it may be an older one), and the stored
                    // geometry is still there.
                    let cause = match accept.engine {
                        Some(engine) if engine != ENGINE_VERSION => format!(
                            "; it was accepted with suggestion engine version {engine}, this build \
                             has {ENGINE_VERSION}: --trust-log uses the stored geometry"
                        ),
                        Some(_) => String::new(),
                        None => "; the accept predates recorded engine versions, so it may come \
                                 from an older engine: --trust-log uses the stored geometry"
                            .to_string(),
                    };
                    return Err(op_error(
                        &self.ops[i],
                        format!(
                            "the recomputed suggestion (style {}, {} strips) hashes to {}, the accepted \
                             geometry to {}: replay differs from what was accepted{cause}",
                            accept.style,
                            accept.strips.len(),
                            short(&hash),
                            short(&accept.geometry_hash)
                        ),
                    ));
                }
                recomputed
            }
        };
        let strips = Arc::new(
            geometry
                .strips()
                .map_err(|e| op_error(&self.ops[i], e.to_string()))?,
        );
        self.derived.insert(id, Derived::Strips(strips.clone()));
        Ok(strips)
    }
}

fn short(hash: &str) -> &str {
    hash.get(..12).unwrap_or(hash)
}

/// How many strips a stroke makes, without making them.
pub fn stroke_strip_count(stroke: &crate::brush::Stroke) -> usize {
    let per = if stroke.brush == crate::brush::BrushKind::Braid {
        3
    } else {
        1
    };
    if stroke.mirror { 2 * per } else { per }
}

/// Recomputes an accept's geometry: the style fitted to the last guides (without merging, which only
/// removes strips), the recorded strips of it, quantised.
pub fn recompute_accept(
    engine: &Engine<'_>,
    guides: &[Strip],
    accept: &Accept,
) -> Result<QuantisedStrips> {
    let style = engine
        .index
        .db
        .styles
        .iter()
        .position(|s| s.id == accept.style)
        .ok_or_else(|| CoreError::Unknown {
            what: "style",
            value: accept.style.clone(),
        })?;
    let used = &guides[guides.len().saturating_sub(engine.config.max_guides.max(1))..];
    let suggestion = engine.fit_style(style, used, &[])?;
    // The suggestion lists its strips in processing order: where each style index is.
    let mut at: Vec<(u32, usize)> = suggestion
        .source
        .iter()
        .enumerate()
        .map(|(k, &index)| (index, k))
        .collect();
    at.sort_unstable();
    let mut picked = Vec::with_capacity(accept.strips.len());
    for index in &accept.strips {
        let k = at
            .binary_search_by_key(index, |&(i, _)| i)
            .map_err(|_| CoreError::Unknown {
                what: "strip of the suggestion",
                value: index.to_string(),
            })?;
        picked.push(&suggestion.strips[at[k].1]);
    }
    Ok(QuantisedStrips::of_strips(
        picked,
        engine.head.frame().radius,
    ))
}
