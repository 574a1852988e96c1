//! Per-style data the suggestion pipeline reuses: mean shapes B_i of every blending basis (eq. 4),
//! lengths, and R*-trees over the outer strips keyed by [`strip_key`], which give exact
//! nearest-by-d_SM queries: the key distance is a lower bound of d_SM (d_SM = ΔL·d ≥ d ≥ key
//! distance), so candidates come out of the tree in an order that lets the search stop as soon as
//! the bound passes the best exact distance.

use crate::db::{Database, Layer, StripInfo, Style};
use crate::distance::distance_strip_strip_with_lengths;
use crate::strip::{Axis, N_SAMPLES, axis_length};
use glam::Vec3;
use rstar::{AABB, PointDistance, RTree, RTreeObject};
use std::borrow::Cow;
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
    /// Eq. 7's kernel rows made from those, in processing order, with the σ they were made for
    /// (see [`PreparedStyle::kernel_row`]).
    kernel_rows: Vec<OnceLock<(f32, Vec<f32>)>>,
    /// The order in which a suggestion blends, deforms, collides and frames the strips (and lists
    /// them): nearby strips one after another (see [`processing_order`]).
    pub order: Vec<u32>,
    /// The style's per-strip topology in that order: `ordered_strips[p]` is `style.strips[order[p]]`.
    pub ordered_strips: Vec<StripInfo>,
    /// Every model's axis of each strip side by side, made the first time the style is fitted (see
    /// [`BlendTable`]).
    blend_table: OnceLock<BlendTable>,
}

/// The strips of a style ordered along a Z-order (Morton) curve through a point a sixth of the
/// way down each base-model strip (ties by index): consecutive strips then lie side by side, so
/// the collision pass, which reads the head's distance field around every sample, finds most of
/// what it reads in the processor's cache from the strip before (styles list their strips in the
/// shuffled order of their roots' blue-noise sampling, which sends every strip to cold memory).
/// Measured on the 2,000-strip style of `examples/profile_suggest.rs` (callgrind's cache model, a
/// 512 KiB last level): the collision pass's misses 72 k → 11 k a suggestion, with its bounds read
/// on demand (`Head::resolve_axis_collision_body`). A function of the
/// style alone, so deterministic.
fn processing_order(style: &Style) -> Vec<u32> {
    const PROBE: usize = N_SAMPLES / 6;
    let probes: Vec<Vec3> = match style.models.first() {
        Some(base) => base.iter().map(|axis| axis[PROBE]).collect(),
        None => vec![Vec3::ZERO; style.n_strips()],
    };
    let (lo, hi) = probes.iter().filter(|p| p.is_finite()).fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(lo, hi), p| (lo.min(*p), hi.max(*p)),
    );
    let extent = (hi - lo).max_element();
    let scale = if extent > 0.0 && extent.is_finite() {
        1023.0 / extent
    } else {
        0.0
    };
    // Ten bits per axis, interleaved x, y, z from the lowest bit up.
    let morton = |p: Vec3| -> u32 {
        let q = ((p - lo) * scale).clamp(Vec3::ZERO, Vec3::splat(1023.0));
        let (x, y, z) = (q.x as u32, q.y as u32, q.z as u32);
        let mut code = 0u32;
        for bit in 0..10 {
            code |= ((x >> bit) & 1) << (3 * bit)
                | ((y >> bit) & 1) << (3 * bit + 1)
                | ((z >> bit) & 1) << (3 * bit + 2);
        }
        code
    };
    let mut keyed: Vec<(u32, u32)> = probes
        .iter()
        .enumerate()
        .map(|(j, p)| (if p.is_finite() { morton(*p) } else { u32::MAX }, j as u32))
        .collect();
    keyed.sort_unstable();
    keyed.into_iter().map(|(_, j)| j).collect()
}

/// The models of every strip for blending, strip-major (in [`PreparedStyle::order`], beside each
/// strip's mean shape, so that a suggestion reads the table from start to end) and in 16 bits:
/// for strip j and model k,
/// the offsets from the mean shape `c_kj − B_j` as integers `q` with `c_kj ≈ B_j + scale_j · q`.
/// Blending strip j then reads one contiguous block (instead of one axis from each model's array:
/// a dozen streams through memory, each crossing a page every few strips), and half as many
/// bytes as f32 axes: a 2,000-strip style's models are 8 MB in f32, more than the processor's
/// cache, and blending every strip is bound by reading them. `scale_j` is the strip's largest
/// offset over 32,767, so a model is kept to 1/65,534 of the strip's spread over its models
/// (1.5 µm for a decimetre of spread): far below anything the fit or a mesh can show.
#[derive(Debug, Clone)]
struct BlendTable {
    n_models: usize,
    /// `[position][model][sample × 3]`, strip `order[position]`.
    offsets: Vec<i16>,
    /// Per position.
    scales: Vec<f32>,
    /// Per position, the mean shape.
    means: Vec<Axis>,
    /// Per strip, its position.
    position: Vec<u32>,
}

impl BlendTable {
    fn new(style: &Style, means: &[Axis], order: &[u32]) -> Self {
        let n_models = style.models.len();
        let width = 3 * N_SAMPLES;
        let mut offsets = Vec::with_capacity(means.len() * n_models * width);
        let mut scales = Vec::with_capacity(means.len());
        let mut ordered_means = Vec::with_capacity(means.len());
        let mut position = vec![0u32; means.len()];
        let mut deltas = vec![0.0f32; n_models * width];
        for (p, &j) in order.iter().enumerate() {
            let j = j as usize;
            let Some(mean) = means.get(j) else {
                continue;
            };
            position[j] = p as u32;
            ordered_means.push(*mean);
            let mean: &[f32; 3 * N_SAMPLES] = bytemuck::cast_ref(mean);
            for (model, out) in style.models.iter().zip(deltas.chunks_exact_mut(width)) {
                let axis: &[f32; 3 * N_SAMPLES] = bytemuck::cast_ref(&model[j]);
                for ((d, c), m) in out.iter_mut().zip(axis).zip(mean) {
                    *d = c - m;
                }
            }
            // (A compare-and-select, which vectorises where `f32::max` does not.)
            let largest = deltas.iter().fold(0.0f32, |m, d| {
                let a = d.abs();
                if a > m { a } else { m }
            });
            let scale = if largest > 0.0 && largest.is_finite() {
                largest / f32::from(i16::MAX)
            } else {
                0.0
            };
            let inv = if scale > 0.0 { 1.0 / scale } else { 0.0 };
            // Rounded half away from zero; `as` saturates (|d · inv| ≤ 32,767 anyway).
            offsets.extend(
                deltas
                    .iter()
                    .map(|d| (d * inv + 0.5f32.copysign(*d)) as i16),
            );
            scales.push(scale);
        }
        Self {
            n_models,
            offsets,
            scales,
            means: ordered_means,
            position,
        }
    }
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
        let mean_key_strips: Vec<u32> =
            style.outer_strips().into_iter().map(|i| i as u32).collect();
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
        let order = processing_order(style);
        Self {
            ordered_strips: order.iter().map(|&j| style.strips[j as usize]).collect(),
            order,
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
            kernel_rows: (0..n).map(|_| OnceLock::new()).collect(),
            blend_table: OnceLock::new(),
        }
    }

    /// Strip `j` blended with `c`, `root + t(Σ α_k c_k − B) + s(B − root)` as [`super::fit::blend`]
    /// computes it, from the 16-bit models of [`BlendTable`]: `Σ α_k c_k − B` is
    /// `scale · Σ α_k q_k + (Σ α_k − 1) B`. `style` must be the style this was prepared from (the
    /// table is made from the first one given): crate-private for that.
    pub(crate) fn blend_strip(
        &self,
        style: &Style,
        j: usize,
        root: Vec3,
        c: &super::fit::Coefficients,
    ) -> Axis {
        let position = self
            .blend_table(style)
            .position
            .get(j)
            .map_or(usize::MAX, |&p| p as usize);
        self.blend_at(style, position, root, c)
    }

    /// [`PreparedStyle::blend_strip`] of the strip at `position` in [`PreparedStyle::order`]
    /// (what the per-strip pass, which walks that order, already knows).
    pub(crate) fn blend_at(
        &self,
        style: &Style,
        position: usize,
        root: Vec3,
        c: &super::fit::Coefficients,
    ) -> Axis {
        blend_strip_dispatch(self, style, position, root, c)
    }

    /// The mean shapes in [`PreparedStyle::order`] (the blend table's copy, which blending each
    /// strip has just read), made from `style` the first time as the table is.
    pub(crate) fn ordered_means(&self, style: &Style) -> &[Axis] {
        &self.blend_table(style).means
    }

    /// The blend table, made from `style` the first time.
    fn blend_table(&self, style: &Style) -> &BlendTable {
        self.blend_table
            .get_or_init(|| BlendTable::new(style, &self.means, &self.order))
    }

    /// [`PreparedStyle::blend_at`] inlined where it is called: baseline code (see [`crate::cpu`]).
    #[inline(always)]
    pub(crate) fn blend_strip_body(
        &self,
        style: &Style,
        p: usize,
        root: Vec3,
        c: &super::fit::Coefficients,
    ) -> Axis {
        const WIDTH: usize = 3 * N_SAMPLES;
        let table = self.blend_table(style);
        let (Some(mean), Some(&scale)) = (table.means.get(p), table.scales.get(p)) else {
            return [root; N_SAMPLES];
        };
        let block_len = table.n_models * WIDTH;
        let block = table
            .offsets
            .get(p * block_len..(p + 1) * block_len)
            .unwrap_or(&[]);
        // The per-strip pass blends the strips in table order: ask for the offsets of the strip
        // two ahead now (see `crate::cpu::prefetch`).
        crate::cpu::prefetch(
            block.as_ptr().wrapping_add(2 * block_len),
            size_of_val(block),
        );
        // The weighted sum in integers' units, on flat arrays so that it vectorises.
        let mut mix = [0.0f32; WIDTH];
        let mut total = 0.0f32;
        for (q, &a) in block.chunks_exact(WIDTH).zip(&c.alpha) {
            // Weights below 1e-6 change no sample by more than a micron: skip the model.
            if a < 1e-6 {
                continue;
            }
            total += a;
            for (x, &y) in mix.iter_mut().zip(q) {
                *x += a * f32::from(y);
            }
        }
        let flat_mean: &[f32; WIDTH] = bytemuck::cast_ref(mean);
        let rest = total - 1.0;
        for (m, mu) in mix.iter_mut().zip(flat_mean) {
            *m = *m * scale + rest * mu;
        }
        super::fit::place(root, mean, &mix, c)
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

    /// Eq. 7's kernel `exp(−d_SM / σ)` from the mean shape of basis `i` to every mean shape, in
    /// [`PreparedStyle::order`]. Kept the first time it is made, for that `σ` (an engine's is fixed
    /// by its settings): the latest guides change one at a time, so most keys of a suggestion were
    /// keys of the one before (12,000 `expf` a 2,000-strip suggestion otherwise). Made afresh, the
    /// same numbers, for any other `σ`; empty for a basis the style does not have.
    pub fn kernel_row(&self, i: usize, sigma: f32) -> Cow<'_, [f32]> {
        let Some(cell) = self.kernel_rows.get(i) else {
            return Cow::Owned(Vec::new());
        };
        let make = || -> Vec<f32> {
            let row = self.mean_distances(i);
            self.order
                .iter()
                .map(|&j| libm::expf(-row[j as usize] / sigma))
                .collect()
        };
        let (made_for, row) = cell.get_or_init(|| (sigma, make()));
        if made_for.to_bits() == sigma.to_bits() {
            Cow::Borrowed(row)
        } else {
            Cow::Owned(make())
        }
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

crate::cpu::vector_copies! {
    /// [`PreparedStyle::blend_strip_body`], compiled for AVX-512 or AVX2 where the CPU has it.
    pub(crate) fn blend_strip_dispatch(
        prepared: &PreparedStyle,
        style: &Style,
        position: usize,
        root: Vec3,
        c: &super::fit::Coefficients,
    ) -> Axis = PreparedStyle::blend_strip_body;
}

#[cfg(test)]
mod tests {
    use super::super::fit::{Coefficients, blend};
    use super::*;
    use crate::db::DEFAULT_SEED;
    use crate::head::Head;

    /// The default head and its scalp style `id`, generated as the database generates it.
    fn generated(id: &str) -> (Head, Style) {
        let head = Head::hm08().expect("head");
        let style =
            Database::generate_style(&head, DEFAULT_SEED, &format!("scalp-{id}")).expect("style");
        (head, style)
    }

    /// The 16-bit blend gives the f32 blend of the models to within its quantisation step, a few
    /// microns on a real head, for one-hot, mixed and sparse weights and any t and s.
    #[test]
    fn the_16_bit_blend_matches_the_f32_blend() {
        let (head, style) = generated("long-left-braid");
        let prepared = PreparedStyle::new(0, &style);
        let n_models = style.models.len();
        let mut worst = 0.0f32;
        for j in (0..style.n_strips()).step_by(7) {
            let models: Vec<&Axis> = style.models.iter().map(|m| &m[j]).collect();
            let root = style.strips[j].root;
            for case in 0..4 {
                let alpha: Vec<f32> = match case {
                    0 => Coefficients::of_model(n_models, j % n_models).alpha,
                    1 => vec![1.0 / n_models as f32; n_models],
                    2 => (0..n_models)
                        .map(|k| if k % 3 == 0 { 0.5 } else { 0.0 })
                        .collect(),
                    _ => (0..n_models).map(|k| (k + 1) as f32).collect(),
                };
                let total: f32 = alpha.iter().sum();
                let c = Coefficients {
                    t: 0.3 + 0.4 * case as f32,
                    alpha: alpha.iter().map(|a| a / total).collect(),
                    s: 1.2 - 0.15 * case as f32,
                };
                let exact = blend(&models, &prepared.means[j], root, &c);
                let table = prepared.blend_strip(&style, j, root, &c);
                assert_eq!(table[0], root);
                // Half a quantisation step per coordinate, times t, and f32 rounding.
                let scale = prepared.blend_table.get().expect("made").scales[j];
                let allowed = scale * c.t + 4e-6;
                for (k, (a, b)) in exact.iter().zip(&table).enumerate() {
                    let diff = a.distance(*b);
                    assert!(diff <= allowed, "strip {j} sample {k}: {diff} > {allowed}");
                    worst = worst.max(diff);
                }
            }
        }
        // At most 5e-5 of the cranium radius: under 5 µm on a real 9.5 cm cranium.
        let radius = head.frame().radius;
        assert!(worst < 5e-5 * radius, "worst difference {worst}");
    }

    /// A kept kernel row is the row made afresh, in processing order; another σ gets its own
    /// numbers, not the kept ones; a basis the style does not have gets an empty row.
    #[test]
    fn kernel_rows_are_kept_for_their_sigma_only() {
        let (_, style) = generated("short-right");
        let prepared = PreparedStyle::new(0, &style);
        let fresh = |i: usize, sigma: f32| -> Vec<u32> {
            let row = prepared.mean_distances(i);
            prepared
                .order
                .iter()
                .map(|&j| libm::expf(-row[j as usize] / sigma).to_bits())
                .collect()
        };
        let bits = |row: &[f32]| -> Vec<u32> { row.iter().map(|x| x.to_bits()).collect() };
        let i = style.n_strips() / 3;
        let first = prepared.kernel_row(i, 0.5);
        assert!(matches!(first, Cow::Borrowed(_)));
        assert_eq!(bits(&first), fresh(i, 0.5));
        assert_eq!(first.len(), style.n_strips());
        let kept = prepared.kernel_row(i, 0.5);
        assert_eq!(
            kept.as_ptr(),
            first.as_ptr(),
            "the same row, not made again"
        );
        let other = prepared.kernel_row(i, 0.25);
        assert!(matches!(other, Cow::Owned(_)));
        assert_eq!(bits(&other), fresh(i, 0.25));
        assert_ne!(bits(&other), bits(&first));
        assert!(prepared.kernel_row(style.n_strips(), 0.5).is_empty());
    }
}
