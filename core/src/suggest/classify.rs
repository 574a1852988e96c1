//! Hairstyle classification: the trait the strip-pair network plugs into, and the built-in
//! hand-crafted baseline (styles ranked by the summed d_SM of each guide to its nearest outer strip
//! among the style's models).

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
        b.score.total_cmp(&a.score).then_with(|| {
            index.db.styles[a.style]
                .id
                .cmp(&index.db.styles[b.style].id)
        })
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

/// The baseline: for each style, the sum over guides of d_SM to the nearest outer strip of any of its
/// models (base or variation); the score is the negated sum.
///
/// Best-first branch and bound: every style first gets a cheap lower bound of its total (the key
/// distance to the nearest box of a basis's keys, [`super::index::PreparedStyle::basis_lower_bound`]);
/// styles are then scored
/// exactly in increasing order of that bound, each search capped by the fifth best total found so
/// far, and scoring stops once a bound reaches it. The top five are exact; every other style is
/// ranked by a lower bound of its total that is still worse than all of them. Deterministic.
#[derive(Debug, Clone, Copy, Default)]
pub struct NearestStripBaseline;

/// How many leading styles the baseline scores exactly.
pub const EXACT_TOP: usize = 5;

impl StyleClassifier for NearestStripBaseline {
    fn name(&self) -> String {
        "baseline-nearest-strip".to_string()
    }

    fn scores(&self, guides: &[Axis], index: &DbIndex<'_>) -> Vec<StyleScore> {
        let lengths: Vec<f32> = guides.iter().map(axis_length).collect();
        let keys: Vec<[f32; 9]> = guides.iter().map(super::index::strip_key).collect();
        let mut order: Vec<(f32, usize)> = index
            .styles
            .iter()
            .enumerate()
            .map(|(k, prepared)| {
                (
                    keys.iter()
                        .map(|key| prepared.basis_lower_bound(key))
                        .sum::<f32>(),
                    k,
                )
            })
            .collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut exact_totals: Vec<f32> = Vec::new();
        let mut out = Vec::with_capacity(index.styles.len());
        for (bound, k) in order {
            let prepared = &index.styles[k];
            let threshold = if exact_totals.len() >= EXACT_TOP {
                exact_totals[EXACT_TOP - 1]
            } else {
                f32::INFINITY
            };
            if bound >= threshold {
                out.push(StyleScore {
                    style: prepared.style_index,
                    score: -bound,
                });
                continue;
            }
            let mut total = 0.0f32;
            let mut complete = true;
            for (g, &l) in guides.iter().zip(&lengths) {
                match prepared.nearest_strip_within(
                    &index.db.styles[prepared.style_index],
                    g,
                    l,
                    threshold - total,
                ) {
                    Some(m) => total += m.distance,
                    None => {
                        // Nothing under the cap: this style cannot enter the top five.
                        total = threshold.max(bound);
                        complete = false;
                        break;
                    }
                }
            }
            if complete {
                let at = exact_totals.partition_point(|t| *t <= total);
                exact_totals.insert(at, total);
            }
            out.push(StyleScore {
                style: prepared.style_index,
                score: -total,
            });
        }
        out
    }
}
