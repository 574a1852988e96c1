//! Per-style data the suggestion pipeline reuses: mean shapes B_i of every blending basis (eq. 4),
//! lengths, and R*-trees over the outer strips keyed by [`strip_key`], which give exact
//! nearest-by-d_SM queries: the key distance is a lower bound of d_SM (d_SM = ΔL·d ≥ d ≥ key
//! distance), so candidates come out of the tree in an order that lets the search stop as soon as
//! the bound passes the best exact distance.

use crate::db::{Database, Layer, Style};
use crate::distance::distance_strip_strip_with_lengths;
use crate::strip::{Axis, N_SAMPLES, axis_length};
use glam::Vec3;
use rstar::{AABB, PointDistance, RTree, RTreeObject};
use std::sync::OnceLock;

/// Samples per key group: the axis is split into three runs of ten samples.
const GROUP: usize = N_SAMPLES / 3;

/// The 9-dimensional key of an axis: for each of three runs of ten samples, √10 times their mean.
/// By Cauchy–Schwarz, `Σ_{k∈run} |a_k − b_k|² ≥ 10 |mean_run(a) − mean_run(b)|²`, so the key
/// distance never exceeds the point-wise distance d of equation 3, and it is tight for smooth strips.
pub fn strip_key(axis: &Axis) -> [f32; 9] {
    let mut key = [0.0; 9];
    let scale = (GROUP as f32).sqrt() / GROUP as f32;
    for g in 0..3 {
        let mut sum = Vec3::ZERO;
        for p in &axis[g * GROUP..(g + 1) * GROUP] {
            sum += *p;
        }
        let m = sum * scale;
        key[g * 3] = m.x;
        key[g * 3 + 1] = m.y;
        key[g * 3 + 2] = m.z;
    }
    key
}

/// Squared distance between two keys.
fn key_distance2(a: &[f32; 9], b: &[f32; 9]) -> f32 {
    let mut sum = 0.0;
    for k in 0..9 {
        let d = a[k] - b[k];
        sum += d * d;
    }
    sum
}

/// Squared distance from a key to a box of keys.
fn box_distance2(b: &([f32; 9], [f32; 9]), key: &[f32; 9]) -> f32 {
    let mut sum = 0.0;
    for ((lo, hi), k) in b.0.iter().zip(&b.1).zip(key) {
        let d = (lo - k).max(0.0) + (k - hi).max(0.0);
        sum += d * d;
    }
    sum
}

/// A [`strip_key`] as a point of the key trees. rstar's point for arrays builds every point it
/// derives (the corner of a box nearest a query, differences) through `[(); N].map`, which the
/// compiler leaves as a call with a branch per coordinate; written out, the box distances of a
/// nearest-neighbour search cost a fraction. The same operations in the same order: the same
/// trees and the same distances, bit for bit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyPoint(pub [f32; 9]);

impl rstar::Point for KeyPoint {
    type Scalar = f32;
    const DIMENSIONS: usize = 9;

    #[inline(always)]
    fn generate(mut generator: impl FnMut(usize) -> f32) -> Self {
        // Left to right, as rstar's own: generator(0) first.
        Self([
            generator(0),
            generator(1),
            generator(2),
            generator(3),
            generator(4),
            generator(5),
            generator(6),
            generator(7),
            generator(8),
        ])
    }

    #[inline(always)]
    fn nth(&self, index: usize) -> f32 {
        self.0[index]
    }

    #[inline(always)]
    fn nth_mut(&mut self, index: usize) -> &mut f32 {
        &mut self.0[index]
    }
}

/// One strip of one model in a key tree.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyedStrip {
    key: [f32; 9],
    /// Model index.
    pub model: u32,
    /// Strip index.
    pub strip: u32,
}

impl RTreeObject for KeyedStrip {
    type Envelope = AABB<KeyPoint>;
    fn envelope(&self) -> Self::Envelope {
        AABB::from_point(KeyPoint(self.key))
    }
}

impl PointDistance for KeyedStrip {
    fn distance_2(&self, point: &KeyPoint) -> f32 {
        self.key
            .iter()
            .zip(&point.0)
            .map(|(a, b)| (a - b) * (a - b))
            .sum()
    }
}

/// The nearest strip to a query by d_SM.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    /// Model the strip belongs to.
    pub model: u32,
    /// Strip index (the blending basis).
    pub strip: u32,
    /// d_SM from the query.
    pub distance: f32,
}

/// A style prepared for suggestions.
#[derive(Debug, Clone)]
pub struct PreparedStyle {
    /// Index of the style in the database.
    pub style_index: usize,
    /// Mean shape B_i of each strip over the style's models.
    pub means: Vec<Axis>,
    /// Arc length of each mean shape.
    pub mean_lengths: Vec<f32>,
    /// `lengths[model][strip]`.
    pub lengths: Vec<Vec<f32>>,
    /// Outer strips of every model.
    pub outer_tree: RTree<KeyedStrip>,
    /// Outer strips of the base model only.
    pub base_tree: RTree<KeyedStrip>,
    /// The outer strips (blending bases), in index order: a linear scan of a few hundred 9-D boxes
    /// is faster than a tree walk in nine dimensions.
    pub mean_key_strips: Vec<u32>,
    /// For each outer basis (in `mean_key_strips` order), the bounding box of its models' keys: the
    /// key distance to the box bounds d_SM to every model of the basis from below.
    pub basis_boxes: Vec<([f32; 9], [f32; 9])>,
    /// The bounding box of all of `basis_boxes`: one box test bounds the whole style.
    pub style_box: ([f32; 9], [f32; 9]),
    /// `model_keys[model][strip]`: the key of every strip of every model.
    pub model_keys: Vec<Vec<[f32; 9]>>,
    /// Rows of d_SM between mean shapes (eq. 7), computed the first time a basis is a key and kept:
    /// the paper precomputes them after database construction; computing a row when first needed
    /// gives the same numbers without paying for rows no guide ever uses.
    mean_distance_rows: Vec<OnceLock<Vec<f32>>>,
    /// Every model's axis of each strip side by side (`[strip][model]`), made the first time the
    /// style is fitted: blending strip j then reads one contiguous block instead of one axis from
    /// each model's array (a dozen streams through memory, each crossing a page every few strips).
    by_strip: OnceLock<Vec<Axis>>,
}

impl PreparedStyle {
    /// Prepares one style.
    pub fn new(style_index: usize, style: &Style) -> Self {
        let n = style.n_strips();
        let n_models = style.models.len().max(1) as f32;
        let means: Vec<Axis> = (0..n)
            .map(|i| {
                std::array::from_fn(|k| {
                    let sum: Vec3 = style
                        .models
                        .iter()
                        .map(|m| m[i][k])
                        .fold(Vec3::ZERO, |a, b| a + b);
                    sum / n_models
                })
            })
            .collect();
        let mean_lengths = means.iter().map(axis_length).collect();
        let lengths = style
            .models
            .iter()
            .map(|m| m.iter().map(axis_length).collect())
            .collect();
        let keyed = |models: &mut dyn Iterator<Item = (usize, &Vec<Axis>)>| {
            let mut items = Vec::new();
            for (j, model) in models {
                for (i, axis) in model.iter().enumerate() {
                    if style.strips[i].layer == Layer::Outer {
                        items.push(KeyedStrip {
                            key: strip_key(axis),
                            model: j as u32,
                            strip: i as u32,
                        });
                    }
                }
            }
            RTree::bulk_load(items)
        };
        let outer_tree = keyed(&mut style.models.iter().enumerate());
        let base_tree = keyed(&mut style.models.iter().enumerate().take(1));
        let mean_key_strips: Vec<u32> = (0..n)
            .filter(|&i| style.strips[i].layer == Layer::Outer)
            .map(|i| i as u32)
            .collect();
        let model_keys: Vec<Vec<[f32; 9]>> = style
            .models
            .iter()
            .map(|m| m.iter().map(strip_key).collect())
            .collect();
        let basis_boxes: Vec<([f32; 9], [f32; 9])> = mean_key_strips
            .iter()
            .map(|&i| {
                let mut lo = [f32::INFINITY; 9];
                let mut hi = [f32::NEG_INFINITY; 9];
                for keys in &model_keys {
                    for c in 0..9 {
                        lo[c] = lo[c].min(keys[i as usize][c]);
                        hi[c] = hi[c].max(keys[i as usize][c]);
                    }
                }
                (lo, hi)
            })
            .collect();
        let style_box = basis_boxes.iter().fold(
            ([f32::INFINITY; 9], [f32::NEG_INFINITY; 9]),
            |(mut lo, mut hi), (blo, bhi): &([f32; 9], [f32; 9])| {
                for c in 0..9 {
                    lo[c] = lo[c].min(blo[c]);
                    hi[c] = hi[c].max(bhi[c]);
                }
                (lo, hi)
            },
        );
        Self {
            style_index,
            means,
            mean_lengths,
            lengths,
            outer_tree,
            base_tree,
            mean_key_strips,
            basis_boxes,
            style_box,
            model_keys,
            mean_distance_rows: (0..n).map(|_| OnceLock::new()).collect(),
            by_strip: OnceLock::new(),
        }
    }

    /// The axes of strip `j` in every model of `style`, in model order. `style` must be the style
    /// this was prepared from (the copy is made from the first one given): crate-private for that.
    pub(crate) fn strip_models<'a>(&'a self, style: &'a Style, j: usize) -> &'a [Axis] {
        let n_models = style.models.len();
        let all = self.by_strip.get_or_init(|| {
            let mut all = Vec::with_capacity(style.n_strips() * n_models);
            for i in 0..style.n_strips() {
                all.extend(style.models.iter().map(|m| m[i]));
            }
            all
        });
        all.get(j * n_models..(j + 1) * n_models).unwrap_or(&[])
    }

    /// d_SM from the mean shape of basis `i` to every mean shape of the style.
    pub fn mean_distances(&self, i: usize) -> &[f32] {
        self.mean_distance_rows[i].get_or_init(|| {
            (0..self.means.len())
                .map(|j| {
                    distance_strip_strip_with_lengths(
                        &self.means[i],
                        self.mean_lengths[i],
                        &self.means[j],
                        self.mean_lengths[j],
                    )
                })
                .collect()
        })
    }

    /// The smallest key distance from `key` to the boxes of the outer bases: a lower bound of d_SM
    /// from the query to any outer strip of any model.
    pub fn basis_lower_bound(&self, key: &[f32; 9]) -> f32 {
        self.basis_boxes
            .iter()
            .map(|b| box_distance2(b, key))
            .fold(f32::INFINITY, f32::min)
            .sqrt()
    }

    /// The key distance from `key` to [`PreparedStyle::style_box`]: a looser lower bound than
    /// [`PreparedStyle::basis_lower_bound`] at the cost of one box test.
    pub fn style_lower_bound(&self, key: &[f32; 9]) -> f32 {
        if self.basis_boxes.is_empty() {
            return f32::INFINITY;
        }
        box_distance2(&self.style_box, key).sqrt()
    }

    /// Exact nearest outer strip of any model by d_SM among those closer than `cap` (filter and refine:
    /// basis boxes, then model keys with ΔL, then exact distances); `None` if there is none.
    pub fn nearest_strip_within(
        &self,
        style: &Style,
        query: &Axis,
        query_length: f32,
        cap: f32,
    ) -> Option<Match> {
        let key = strip_key(query);
        let mut best: Option<Match> = None;
        let mut bound = cap;
        // Start with the basis whose box is nearest, so that the bound is tight early.
        let box_d2: Vec<f32> = self
            .basis_boxes
            .iter()
            .map(|b| box_distance2(b, &key))
            .collect();
        let first =
            (0..box_d2.len()).min_by(|&a, &b| box_d2[a].total_cmp(&box_d2[b]).then(a.cmp(&b)));
        let order = first
            .into_iter()
            .chain((0..box_d2.len()).filter(move |b| Some(*b) != first));
        for b in order {
            if box_d2[b].sqrt() >= bound {
                continue;
            }
            let i = self.mean_key_strips[b] as usize;
            for (j, keys) in self.model_keys.iter().enumerate() {
                let length = self.lengths[j][i];
                let key_d = key_distance2(&keys[i], &key).sqrt();
                if key_d * crate::distance::length_factor(query_length, length) >= bound {
                    continue;
                }
                let d = distance_strip_strip_with_lengths(
                    query,
                    query_length,
                    &style.models[j][i],
                    length,
                );
                let better = d < bound
                    || (d == bound
                        && best.is_some_and(|m| (j as u32, i as u32) < (m.model, m.strip)));
                if better && d < cap {
                    bound = d;
                    best = Some(Match {
                        model: j as u32,
                        strip: i as u32,
                        distance: d,
                    });
                }
            }
        }
        best
    }

    /// Exact nearest outer strip to `query` by d_SM in `tree` (ties broken by model, then strip).
    pub fn nearest(
        &self,
        style: &Style,
        tree: &RTree<KeyedStrip>,
        query: &Axis,
        query_length: f32,
    ) -> Option<Match> {
        self.nearest_within(style, tree, query, query_length, f32::INFINITY)
    }

    /// [`PreparedStyle::nearest`] among the strips closer than `cap`; `None` if there is none. The
    /// search stops as soon as the key distance reaches the best distance or the cap.
    pub fn nearest_within(
        &self,
        style: &Style,
        tree: &RTree<KeyedStrip>,
        query: &Axis,
        query_length: f32,
        cap: f32,
    ) -> Option<Match> {
        let mut best: Option<Match> = None;
        for (candidate, key_d2) in
            tree.nearest_neighbor_iter_with_distance_2(KeyPoint(strip_key(query)))
        {
            let key_d = key_d2.sqrt();
            if key_d >= cap || best.is_some_and(|b| key_d > b.distance) {
                break;
            }
            let (j, i) = (candidate.model as usize, candidate.strip as usize);
            let (axis, length) = (&style.models[j][i], self.lengths[j][i]);
            // d_SM ≥ ΔL · key distance: skip the exact distance when even that cannot win.
            let length_factor = crate::distance::length_factor(query_length, length);
            if key_d * length_factor > best.map_or(cap, |b| b.distance.min(cap)) {
                continue;
            }
            let d = distance_strip_strip_with_lengths(query, query_length, axis, length);
            if d >= cap {
                continue;
            }
            let better = match best {
                None => true,
                Some(b) => {
                    d < b.distance
                        || (d == b.distance
                            && (candidate.model, candidate.strip) < (b.model, b.strip))
                }
            };
            if better {
                best = Some(Match {
                    model: candidate.model,
                    strip: candidate.strip,
                    distance: d,
                });
            }
        }
        best
    }

    /// Exact nearest by brute force over the same strips as `tree` would hold (for tests and
    /// benchmarks against the tree).
    pub fn nearest_brute_force(
        &self,
        style: &Style,
        base_only: bool,
        query: &Axis,
        query_length: f32,
    ) -> Option<Match> {
        let mut best: Option<Match> = None;
        let n_models = if base_only { 1 } else { style.models.len() };
        for j in 0..n_models {
            for i in 0..style.n_strips() {
                if style.strips[i].layer != Layer::Outer {
                    continue;
                }
                let d = distance_strip_strip_with_lengths(
                    query,
                    query_length,
                    &style.models[j][i],
                    self.lengths[j][i],
                );
                if best.is_none_or(|b| d < b.distance) {
                    best = Some(Match {
                        model: j as u32,
                        strip: i as u32,
                        distance: d,
                    });
                }
            }
        }
        best
    }
}

/// Every style of a database, prepared.
#[derive(Debug, Clone)]
pub struct DbIndex<'a> {
    /// The database.
    pub db: &'a Database,
    /// One entry per style, in database order.
    pub styles: Vec<PreparedStyle>,
}

impl<'a> DbIndex<'a> {
    /// Prepares every style.
    pub fn new(db: &'a Database) -> Self {
        Self {
            db,
            styles: db
                .styles
                .iter()
                .enumerate()
                .map(|(k, s)| PreparedStyle::new(k, s))
                .collect(),
        }
    }
}
