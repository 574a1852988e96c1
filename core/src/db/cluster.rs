//! The five representative clusters per style that the classifier's training samples are drawn
//! from (the paper had participants segment each style into five regions; we pick five well-spread
//! outer strips by farthest-point sampling of their roots and take each one's nearest outer strips by
//! d_SM on the base model).

use super::Style;
use crate::distance::distance_strip_strip;

/// Number of clusters per style.
pub const N_CLUSTERS: usize = 5;
/// Largest cluster.
pub const CLUSTER_SIZE: usize = 10;

/// Computes the clusters of a style (indices into `style.strips`), deterministically.
pub fn representative_clusters(style: &Style) -> Vec<Vec<u32>> {
    let outer = style.outer_strips();
    if outer.is_empty() {
        return Vec::new();
    }
    let base = &style.models[0];
    // First seed: the highest root (ties by index), then farthest-point sampling.
    let mut seeds = vec![
        *outer
            .iter()
            .max_by(|&&a, &&b| {
                style.strips[a]
                    .root
                    .y
                    .total_cmp(&style.strips[b].root.y)
                    .then(b.cmp(&a))
            })
            .unwrap_or(&outer[0]),
    ];
    let mut nearest_seed: Vec<f32> = outer
        .iter()
        .map(|&i| style.strips[i].root.distance(style.strips[seeds[0]].root))
        .collect();
    while seeds.len() < N_CLUSTERS.min(outer.len()) {
        let (k, _) = nearest_seed.iter().enumerate().fold(
            (0usize, f32::NEG_INFINITY),
            |(bk, bd), (k, &d)| {
                if d > bd { (k, d) } else { (bk, bd) }
            },
        );
        let s = outer[k];
        seeds.push(s);
        for (k, &i) in outer.iter().enumerate() {
            nearest_seed[k] =
                nearest_seed[k].min(style.strips[i].root.distance(style.strips[s].root));
        }
    }
    seeds
        .iter()
        .map(|&s| {
            let mut by_distance: Vec<(f32, usize)> = outer
                .iter()
                .map(|&i| (distance_strip_strip(&base[s], &base[i]), i))
                .collect();
            by_distance.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            by_distance
                .iter()
                .take(CLUSTER_SIZE)
                .map(|&(_, i)| i as u32)
                .collect()
        })
        .collect()
}
