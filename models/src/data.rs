//! Training and held-out queries, as the paper makes them: a random number (1–10) of strips drawn
//! from a style's five representative clusters — all from one cluster (a dense local drawing), from
//! several (spread out), or from anywhere in the outer layer — of a model at a curliness level, each
//! strip perturbed like a drawn stroke ([`crate::features::drawn`]). Half of the training queries
//! come from a new variation mixed from two training models. Deterministic from a seed.
//!
//! The split is by variation: the last two variations of every style (the last one of facial styles,
//! which have five) are held out, so evaluation sees shapes training never saw.

use crate::features::{Perturbation, drawing_transform, drawn};
use hairbrush_core::db::{Curl, Database, Layer, Style, StyleKind};
use hairbrush_core::head::Head;
use hairbrush_core::rng::SplitMix64;
use hairbrush_core::strip::Axis;

/// Which models a query may use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    /// Base and the variations training sees.
    Train,
    /// The held-out variations.
    HeldOut,
    /// Every model of the style: for a training pool ([`training_pool`]), which holds no
    /// held-out variation.
    All,
}

/// The database as training sees it: each style's training variations followed by `extra` further
/// variations drawn the way the database's own are ([`Database::extra_variations`]; none for
/// imported styles). The held-out variations are not in it. Draw from it with [`Split::All`].
pub fn training_pool(db: &Database, head: &Head, extra: usize) -> hairbrush_core::Result<Database> {
    let mut pool = db.clone();
    for (k, style) in pool.styles.iter_mut().enumerate() {
        // The training variations are the models before the held-out ones.
        let n_train = models_of(style, Split::Train).len();
        style.models.truncate(n_train);
        style.models.extend(db.extra_variations(head, k, extra)?);
    }
    Ok(pool)
}

/// How far beyond a pair of training models a mixed variation may lie (as a fraction of their
/// difference).
pub const MIX_BEYOND: f32 = 0.15;

/// Number of held-out variations of a style.
pub fn n_held_out(style: &Style) -> usize {
    if style.kind == StyleKind::Scalp { 2 } else { 1 }
}

/// The models of `style` in `split`.
pub fn models_of(style: &Style, split: Split) -> Vec<usize> {
    let n = style.models.len();
    let held = n_held_out(style).min(n.saturating_sub(1));
    match split {
        Split::Train => (0..n - held).collect(),
        Split::HeldOut => (n - held..n).collect(),
        Split::All => (0..n).collect(),
    }
}

/// One query: strip axes and the index of the style they come from.
#[derive(Debug, Clone, PartialEq)]
pub struct Query {
    /// The drawn strips.
    pub axes: Vec<Axis>,
    /// Index of the style in the database (the label).
    pub style: usize,
}

/// Draws one query of `n_strips` strips from style `style_index`.
pub fn draw_query(
    db: &Database,
    head: &Head,
    style_index: usize,
    n_strips: usize,
    split: Split,
    perturbation: &Perturbation,
    rng: &mut SplitMix64,
) -> Query {
    let style = &db.styles[style_index];
    let models = models_of(style, split);
    let model_slot = rng.below(models.len());
    let model = models[model_slot];
    let curl = Curl::from_index(rng.below(style.curliness_levels.max(1) as usize))
        .unwrap_or(Curl::Straight);
    let outer: Vec<usize> = (0..style.n_strips())
        .filter(|&i| style.strips[i].layer == Layer::Outer)
        .collect();
    let clusters: Vec<&Vec<u32>> = style.clusters.iter().filter(|c| !c.is_empty()).collect();
    let mode = rng.below(10);
    let pick = |rng: &mut SplitMix64, k: usize, local: usize| -> usize {
        if clusters.is_empty() || outer.is_empty() {
            return rng.below(style.n_strips().max(1));
        }
        match mode {
            // Dense and local: one cluster.
            0..=3 => {
                let c = clusters[local];
                c[rng.below(c.len())] as usize
            }
            // Spread out: a cluster per strip.
            4..=7 => {
                let c = clusters[(local + k + rng.below(clusters.len())) % clusters.len()];
                c[rng.below(c.len())] as usize
            }
            // Anywhere in the outer layer.
            _ => outer[rng.below(outer.len())],
        }
    };
    let local = rng.below(clusters.len().max(1));
    // Training only, half of the queries: a new variation mixed from two of the style's training
    // models. They share one topology, so a blend of them (a little beyond the pair, too) is another
    // plausible variation of the style: training then covers the space between the variations it
    // sees instead of those few shapes alone, which is where held-out variations lie.
    let mix = (split != Split::HeldOut && models.len() >= 2 && rng.below(2) == 0).then(|| {
        let other = models[(model_slot + 1 + rng.below(models.len() - 1)) % models.len()];
        (other, rng.range(-MIX_BEYOND, 1.0 + MIX_BEYOND))
    });
    let frame = head.frame();
    let (shift, rotation) = drawing_transform(&frame, perturbation, rng);
    let axes = (0..n_strips)
        .map(|k| {
            let i = pick(rng, k, local);
            let at = |m: usize| style.axis(head, m, curl, i).unwrap_or(style.models[m][i]);
            let mut axis = at(model);
            if let Some((other, w)) = mix {
                let b = at(other);
                for (p, q) in axis.iter_mut().zip(&b) {
                    *p = p.lerp(*q, w);
                }
            }
            drawn(&axis, &frame, perturbation, shift, rotation, rng)
        })
        .collect();
    Query {
        axes,
        style: style_index,
    }
}

/// `n` queries of `n_strips` strips each, styles taken in turn (a balanced set).
pub fn queries(
    db: &Database,
    head: &Head,
    n: usize,
    n_strips: impl Fn(usize, &mut SplitMix64) -> usize,
    split: Split,
    perturbation: &Perturbation,
    seed: u64,
) -> Vec<Query> {
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|q| {
            let style = q % db.styles.len();
            let k = n_strips(q, &mut rng);
            draw_query(db, head, style, k, split, perturbation, &mut rng)
        })
        .collect()
}
