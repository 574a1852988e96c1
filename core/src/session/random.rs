//! Seeded random sessions: realistic mixes of strokes, accepts, deforms, deletes and undo/redo by
//! several users, for benchmarks, the randomized convergence test and fixtures.

use super::fold::Folder;
use super::make::Selection;
use super::op::StrokeRole;
use super::script::Action;
use crate::brush::{BrushKind, BrushParams};
use crate::db::Database;
use crate::rng::SplitMix64;
use glam::Vec3;

/// Relative frequencies of the actions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mix {
    /// Guide strokes.
    pub guide: u32,
    /// Manual strokes.
    pub manual: u32,
    /// Accepts.
    pub accept: u32,
    /// Deforms (half of them propagating).
    pub deform: u32,
    /// Deletes.
    pub delete: u32,
    /// Undos.
    pub undo: u32,
    /// Redos.
    pub redo: u32,
}

impl Default for Mix {
    /// Mostly drawing: 45 % guide strokes, 12 % manual strokes, 3 % accepts, 14 % deforms,
    /// 6 % deletes, 13 % undos, 7 % redos.
    fn default() -> Self {
        Self {
            guide: 45,
            manual: 12,
            accept: 3,
            deform: 14,
            delete: 6,
            undo: 13,
            redo: 7,
        }
    }
}

/// A stroke drawn like an outer strip of some scalp style's model, with hand jitter.
pub fn random_stroke(db: &Database, rng: &mut SplitMix64, radius: f32) -> Vec<Vec3> {
    let scalp: Vec<_> = db
        .styles
        .iter()
        .filter(|s| s.id.starts_with("scalp-"))
        .collect();
    let style = scalp[rng.below(scalp.len())];
    let outer = style.outer_strips();
    let i = if outer.is_empty() {
        rng.below(style.n_strips())
    } else {
        outer[rng.below(outer.len())]
    };
    let model = &style.models[rng.below(style.models.len())];
    let n = 8 + rng.below(25);
    let axis = &model[i];
    (0..n)
        .map(|k| {
            let t = k as f32 / (n - 1) as f32 * (axis.len() - 1) as f32;
            let a = t.floor() as usize;
            let b = (a + 1).min(axis.len() - 1);
            let p = axis[a].lerp(axis[b], t - a as f32);
            p + Vec3::new(rng.normal(), rng.normal(), rng.normal()) * (0.004 * radius)
        })
        .collect()
}

/// The next action of `user` on the folder's state: one the state allows (an accept only with
/// pending guides, a deform or delete only of existing strips, undo and redo only when there is
/// something to undo or redo).
pub fn random_action(
    folder: &Folder<'_>,
    db: &Database,
    rng: &mut SplitMix64,
    user: &str,
    mix: &Mix,
) -> Action {
    let radius = folder.context().engine.head.frame().radius;
    let scene = folder.scene();
    let weights = [
        mix.guide,
        mix.manual,
        if scene.guides.is_empty() {
            0
        } else {
            mix.accept
        },
        if scene.strips.is_empty() {
            0
        } else {
            mix.deform
        },
        if scene.strips.is_empty() {
            0
        } else {
            mix.delete
        },
        if folder.undo_target(user).is_some() {
            mix.undo
        } else {
            0
        },
        if folder.redo_target(user).is_some() {
            mix.redo
        } else {
            0
        },
    ];
    let total: u32 = weights.iter().sum();
    let mut pick = if total == 0 {
        0
    } else {
        (rng.next_u64() % u64::from(total)) as u32
    };
    let mut kind = 0;
    for (k, w) in weights.iter().enumerate() {
        if pick < *w {
            kind = k;
            break;
        }
        pick -= w;
    }
    let near_strip = |rng: &mut SplitMix64| {
        let k = rng.below(scene.strips.len().max(1));
        let root = scene
            .strips
            .values()
            .nth(k)
            .map_or(Vec3::ZERO, |s| s.points[0]);
        Selection::Near {
            near: root,
            radius: rng.range(0.05, 0.25) * radius,
        }
    };
    match kind {
        0 | 1 => Action::Stroke {
            role: if kind == 0 {
                StrokeRole::Guide
            } else {
                StrokeRole::Manual
            },
            brush: match rng.below(10) {
                0 => BrushKind::Spin,
                1 => BrushKind::Attach,
                _ => BrushKind::Free,
            },
            mirror: rng.below(6) == 0,
            points: random_stroke(db, rng, radius),
            params: BrushParams::default(),
        },
        2 => Action::Accept {
            // Near one guide's first strip; a guide can have none (a stroke its brush cannot
            // build, such as an attach stroke pointing away from the head): then all of it.
            select: if rng.below(4) == 0 {
                let g = scene.guides.get(rng.below(scene.guides.len()));
                match g.and_then(|g| g.strips.first()) {
                    Some(strip) => Selection::Near {
                        near: strip.points[0],
                        radius: 0.8 * radius,
                    },
                    None => Selection::ALL,
                }
            } else {
                Selection::ALL
            },
        },
        3 => Action::Deform {
            select: near_strip(rng),
            offset: Vec3::new(rng.normal(), rng.normal(), rng.normal()) * (0.1 * radius),
            propagate: rng.below(2) == 0,
        },
        4 => Action::Delete {
            select: near_strip(rng),
        },
        5 => Action::Undo,
        _ => Action::Redo,
    }
}
