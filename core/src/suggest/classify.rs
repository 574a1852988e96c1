//! Hairstyle classification: the trait the strip-pair network plugs into, and the built-in
//! hand-crafted baseline (styles ranked by the summed d_SM of each guide to its nearest outer strip of
//! the style's base model).

use super::index::DbIndex;
use crate::strip::{Axis, axis_length};

/// A style and its score (higher is better: a probability, or a negated distance).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StyleScore {
    /// Index into the database's styles.
    pub style: usize,
    /// Score; only its order matters to the pipeline.
    pub score: f32,
}

/// Ranks the database's styles for a set of guides.
pub trait StyleClassifier {
    /// A short name for logs and session records (e.g. `baseline-nearest-strip`, or the network's
    /// weights hash).
    fn name(&self) -> String;

    /// Scores for the styles (any subset, any order); [`rank_styles`] turns them into a decision.
    fn scores(&self, guides: &[Axis], index: &DbIndex<'_>) -> Vec<StyleScore>;
}

/// Rounds scores to six significant decimals and sorts best first, ties broken by style id, so that
/// float noise never changes a decision.
pub fn rank_styles(mut scores: Vec<StyleScore>, index: &DbIndex<'_>) -> Vec<StyleScore> {
    for s in &mut scores {
        s.score = round_score(s.score);
    }
    scores.sort_by(|a, b| {
        b.score
            .total_cmp(&a.score)
            .then_with(|| index.db.styles[a.style].id.cmp(&index.db.styles[b.style].id))
    });
    scores
}

fn round_score(x: f32) -> f32 {
    if !x.is_finite() || x == 0.0 {
        return if x.is_nan() { f32::NEG_INFINITY } else { x };
    }
    let magnitude = libm::floorf(libm::log10f(x.abs()));
    let scale = libm::powf(10.0, 5.0 - magnitude);
    libm::roundf(x * scale) / scale
}

/// The baseline: for each style, the sum over guides of d_SM to the nearest outer strip of its base
/// model; the score is the negated sum.
#[derive(Debug, Clone, Copy, Default)]
pub struct NearestStripBaseline;

impl StyleClassifier for NearestStripBaseline {
    fn name(&self) -> String {
        "baseline-nearest-strip".to_string()
    }

    fn scores(&self, guides: &[Axis], index: &DbIndex<'_>) -> Vec<StyleScore> {
        let lengths: Vec<f32> = guides.iter().map(axis_length).collect();
        index
            .styles
            .iter()
            .map(|prepared| {
                let style = &index.db.styles[prepared.style_index];
                let total: f32 = guides
                    .iter()
                    .zip(&lengths)
                    .map(|(g, &l)| {
                        prepared
                            .nearest(style, &prepared.base_tree, g, l)
                            .map(|m| m.distance)
                            .unwrap_or(f32::INFINITY)
                    })
                    .sum();
                StyleScore {
                    style: prepared.style_index,
                    score: -total,
                }
            })
            .collect()
    }
}
