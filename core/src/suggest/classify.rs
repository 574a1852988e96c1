//! Hairstyle classification: the trait the strip-pair network plugs into, and the built-in
//! hand-crafted baseline (styles ranked by the summed d_SM of each guide to its nearest outer strip
//! among the style's models).

use super::index::DbIndex;
use crate::strip::{Axis, axis_length};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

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
/// Best-first branch and bound over two levels of lower bounds: every style first gets the key
/// distance to the box around all its bases ([`super::index::PreparedStyle::style_lower_bound`], one
/// box test per guide); a style whose turn comes gets the tighter distance to the nearest box of one
/// basis ([`super::index::PreparedStyle::basis_lower_bound`]) and goes back in the queue; when its
/// turn comes again it is scored exactly, the search capped by the fifth best total found so far.
/// Scoring stops once a bound reaches that total. The top five are exact; every other style is
/// ranked by a lower bound of its total that is still worse than all of them. Deterministic: the
/// queue is ordered by (bound, level, style index).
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
        // Bounds are sums of non-negative distances, so their bit patterns order like the values.
        let mut queue: BinaryHeap<Reverse<(u32, u8, usize)>> = index
            .styles
            .iter()
            .enumerate()
            .map(|(k, prepared)| {
                let bound: f32 = keys.iter().map(|key| prepared.style_lower_bound(key)).sum();
                Reverse((bound.max(0.0).to_bits(), 0, k))
            })
            .collect();
        let mut exact_totals: Vec<f32> = Vec::new();
        let mut out = Vec::with_capacity(index.styles.len());
        while let Some(Reverse((bits, level, k))) = queue.pop() {
            let bound = f32::from_bits(bits);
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
            if level == 0 {
                let tight: f32 = keys.iter().map(|key| prepared.basis_lower_bound(key)).sum();
                queue.push(Reverse((tight.max(bound).to_bits(), 1, k)));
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
