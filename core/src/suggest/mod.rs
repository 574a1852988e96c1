//! The suggestion engine: from sparse guide strips to a complete fitted hairstyle (the paper's
//! "Full-scale hair generation"). Pure and deterministic: the same guides, accepted strips, database
//! and classifier give byte-identical strips.
//!
//! Pipeline: classify the last guides (a [`StyleClassifier`]) → match each guide to its closest outer
//! strip by d_SM among the chosen style's models (an exact R*-tree search, [`index`]) → fit t, α, s
//! per key strip with L-BFGS ([`fit`], eq. 4–6) → propagate coefficients to every other basis by the
//! d_SM between mean shapes (eq. 7) → blend → deform toward the guides, root fixed, and propagate the
//! displacements the same way (eq. 8) → drop strips that overlap accepted hair ([`merge`]) → push
//! samples out of the head → rebuild frames (and meshes).

pub mod classify;
pub mod fit;
pub mod index;
pub mod merge;
pub mod params;

use crate::brush::root_fixed_weight;
use crate::db::{StripInfo, Style};
use crate::distance::mean_sample_distance;
use crate::error::{CoreError, Result};
use crate::head::Head;
use crate::mesh::{Mesh, StripMesh, StripTopology, mesh_strips};
use crate::strip::{
    Axis, FRAME_LANES, N_SAMPLES, Strip, axis_length, bishop_frames_into, bishop_frames_x8_into,
};
pub use classify::{NearestStripBaseline, StyleClassifier, StyleScore, rank_styles};
pub use fit::{Coefficients, FitConfig};
use glam::Vec3;
pub use index::DbIndex;
use std::sync::{Arc, OnceLock};

/// Version of the suggestion engine's arithmetic, recorded in every accept
/// ([`crate::session::op::Accept::engine`]). Raise it with any change that can alter a
/// suggestion's output (a strip's bits) for the same head, database, classifier and guides — a new
/// iteration count, a tighter collision bound, a different summation order — so that a replay whose
/// recomputed geometry differs from an accept's can say that another engine made it. Changes that
/// keep every bit (the prefetches and bricks of session 27, say) keep it.
///
/// - 1: the engine until session 28.
/// - 2: the collision pass also clears samples near their strip's mean shape
///   ([`Head::resolve_axis_collision_around`]). Such a sample is clear of the head, but version 1
///   could have sent it to the near-surface test, whose trilinear field can still move a clear
///   sample by a little; and the walk's anchors differ. No output changed on the replay fixtures,
///   the benchmarks' styles or the tests: the same digests.
pub const ENGINE_VERSION: u32 = 2;

/// Frames the last [`FRAME_LANES`] strips of `strips` together, in place (their axes are set, their
/// frames not yet); `positions` are theirs in `infos` (the prepared style's strips in processing
/// order). The same frames as [`Strip::from_axis`] of each.
#[inline(always)]
fn frame_last(strips: &mut [Strip], positions: &[usize; FRAME_LANES], infos: &[StripInfo]) {
    let start = strips.len().saturating_sub(FRAME_LANES);
    if let Ok(batch) = <&mut [Strip; FRAME_LANES]>::try_from(&mut strips[start..]) {
        let parts = batch.each_mut().map(|strip| {
            let Strip { points, frames, .. } = strip;
            (&*points, frames)
        });
        let axes = parts.each_ref().map(|(points, _)| *points);
        bishop_frames_x8_into(
            axes,
            positions.map(|p| infos[p].root_normal),
            parts.map(|(_, frames)| frames),
        );
    }
}

crate::cpu::vector_copies! {
    /// [`Engine::fit_style_body`], compiled for AVX-512 or AVX2 where the CPU has it.
    pub(crate) fn fit_style_dispatch(
        engine: &Engine<'_>,
        style_index: usize,
        guides: &[Strip],
        accepted: &AcceptedHair,
    ) -> Result<Suggestion> = Engine::fit_style_body;
}

/// Settings of the pipeline. All fixed numbers, so results are reproducible.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SuggestConfig {
    /// How many of the latest guides feed the prediction (6, as the paper).
    pub max_guides: usize,
    /// σ of equation 7, relative to the cranium radius. The paper's 0.08 (metres) on a real cranium
    /// of about 9.5 cm is 0.84 cranium radii.
    pub sigma_relative: f32,
    /// Distance (in σ) at which a basis weighs as much toward the base model (and no deformation) as
    /// toward a key strip: far from every guide the suggestion falls back to the default model.
    pub default_distance_sigmas: f32,
    /// The same for deformation: displacements are local corrections, so they fade out much closer
    /// to the keys than the blend coefficients do (a strip far from every guide keeps its blended
    /// shape instead of inheriting a distant guide's displacement).
    pub deform_default_distance_sigmas: f32,
    /// L-BFGS settings.
    pub fit: FitConfig,
    /// Occupancy grid cell, relative to the cranium radius.
    pub merge_cell_relative: f32,
    /// Fraction of a strip's samples in occupied cells above which it is dropped (0.6, as the paper).
    pub merge_threshold: f32,
    /// Vertices across each strip of suggestion meshes.
    pub n_cross: usize,
}

impl Default for SuggestConfig {
    fn default() -> Self {
        Self {
            max_guides: 6,
            sigma_relative: 0.84,
            default_distance_sigmas: 8.0,
            deform_default_distance_sigmas: 2.0,
            fit: FitConfig::default(),
            merge_cell_relative: 0.12,
            merge_threshold: 0.6,
            n_cross: 3,
        }
    }
}

/// How one guide was fitted.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyFit {
    /// Index of the guide among those used.
    pub guide: usize,
    /// Blending basis (strip index in the style) it matched.
    pub strip: u32,
    /// Model of the closest strip.
    pub model: u32,
    /// d_SM to it.
    pub match_distance: f32,
    /// Fitted coefficients.
    pub coefficients: Coefficients,
}

/// A suggested hairstyle.
#[derive(Debug, Clone, PartialEq)]
pub struct Suggestion {
    /// Index of the chosen style.
    pub style: usize,
    /// Its id.
    pub style_id: String,
    /// The classifier's ranking, best first.
    pub ranking: Vec<StyleScore>,
    /// The classifier's name.
    pub classifier: String,
    /// The suggested strips (after merging and collision), in the order the pipeline made them:
    /// the prepared style's processing order (nearby strips one after another, see
    /// `index::PreparedStyle::order`), not the style's index order.
    pub strips: Vec<Strip>,
    /// For each suggested strip, its index in the style (each index at most once).
    pub source: Vec<u32>,
    /// Strips dropped because they overlap accepted hair.
    pub removed_by_merge: usize,
    /// Key-strip fits.
    pub key_fits: Vec<KeyFit>,
    /// Mean distance per sample from each guide to its fitted strip (after blending and deformation).
    pub guide_fit: f32,
    /// The same for the closest strip of the style's unfitted base model.
    pub default_fit: f32,
    /// Samples of the output still inside the head (0 unless collision failed).
    pub inside_head: usize,
}

impl Suggestion {
    /// Meshes of the suggested strips, every array written out (for export; a preview of each
    /// suggestion makes the same mesh with its topology shared, [`Engine::strip_mesh`]).
    pub fn mesh(&self, n_cross: usize) -> Result<Mesh> {
        mesh_strips(&self.strips, n_cross)
    }
}

/// Hair already accepted, as merging sees it: the occupancy grid of its strips
/// ([`merge::Occupancy`]). It depends only on the accepted strips, so it is built once when they
/// change ([`Engine::accepted_hair`]) and reused by every suggestion until then; it belongs to the
/// engine (head and settings) that built it. `AcceptedHair::default()` is no accepted hair.
#[derive(Debug, Clone, Default)]
pub struct AcceptedHair {
    occupancy: Option<merge::Occupancy>,
}

/// The engine over one head and database.
#[derive(Debug)]
pub struct Engine<'a> {
    /// The head.
    pub head: &'a Head,
    /// The prepared database.
    pub index: DbIndex<'a>,
    /// Settings.
    pub config: SuggestConfig,
    /// The mesh topology of as many strips as the largest style has, `config.n_cross` across:
    /// made the first time a suggestion is meshed ([`Engine::strip_mesh`]), then shared.
    topology: OnceLock<Arc<StripTopology>>,
    /// Per style, made the first time it is fitted: the squared clear reach of every sample of
    /// every mean shape, in processing order (see [`Engine::clear_reach`]).
    clear_reach: Vec<OnceLock<Vec<[f32; N_SAMPLES]>>>,
}

impl<'a> Engine<'a> {
    /// Prepares every style of `db`.
    pub fn new(head: &'a Head, db: &'a crate::db::Database, config: SuggestConfig) -> Self {
        Self {
            head,
            index: DbIndex::new(db),
            config,
            topology: OnceLock::new(),
            clear_reach: db.styles.iter().map(|_| OnceLock::new()).collect(),
        }
    }

    /// For the style at `style_index` (`style` and `prepared` are it), per strip in processing
    /// order and per sample, the square of how far from the sample of the strip's mean shape a
    /// sample is clear of the head by the strip's clearance ([`Head::clear_reaches_squared`]):
    /// what [`Head::resolve_axis_collision_around`] takes. Made the first time the style is fitted
    /// (60,000 bounds for 2,000 strips, about 9,000 of them near the surface, where the exact
    /// distance is searched from the level set's candidate triangles unless one of them is within
    /// the clearance: 35 ms on these hosts, against 60 ms for a tree search of each; and the head's
    /// coarse grid of exact distances the first time any style is, about 0.1 s), then kept.
    pub(crate) fn clear_reach(
        &self,
        style_index: usize,
        style: &Style,
        prepared: &index::PreparedStyle,
    ) -> &[[f32; N_SAMPLES]] {
        let Some(slot) = self.clear_reach.get(style_index) else {
            return &[];
        };
        slot.get_or_init(|| {
            prepared
                .ordered_means(style)
                .iter()
                .zip(&prepared.ordered_strips)
                .map(|(mean, info)| self.head.clear_reaches_squared(mean, info.clearance))
                .collect()
        })
    }

    /// Every style's reaches ([`Engine::clear_reach`], each made if it is not yet: about 35 ms per
    /// 2,000 strips) as bytes, for a cache: [`Engine::adopt_clear_reaches`] takes them back, so
    /// that the first suggestion of a style need not make them. They hold the engine version, the
    /// head's level-set grid and each style's strip count, which adoption checks; what they do not
    /// hold is which database they were made from, which the cache's key must (its digest).
    pub fn clear_reach_bytes(&self) -> Vec<u8> {
        let styles = &self.index.db.styles;
        let tables: Vec<&[[f32; N_SAMPLES]]> = (0..styles.len())
            .map(|k| self.clear_reach(k, &styles[k], &self.index.styles[k]))
            .collect();
        let mut out = self.reach_header(styles.len());
        for table in tables {
            out.extend_from_slice(&(table.len() as u32).to_le_bytes());
            for value in table.iter().flatten() {
                out.extend_from_slice(&value.to_le_bytes());
            }
        }
        out
    }

    /// Takes the reaches [`Engine::clear_reach_bytes`] wrote for this head and database (a
    /// cache's copy) for every style that has none yet, and says how many it took. Refused whole,
    /// taking none, for bytes of another engine version, head grid or database shape, cut short
    /// or with more after them, or holding a value no reach has (a squared reach is positive and
    /// finite, or −1).
    pub fn adopt_clear_reaches(&self, bytes: &[u8]) -> Result<usize> {
        let bad = |why: String| CoreError::Decode(format!("clear reaches: {why}"));
        let styles = &self.index.db.styles;
        let header = self.reach_header(styles.len());
        let Some(mut rest) = bytes.strip_prefix(header.as_slice()) else {
            return Err(bad(
                "made by another engine version, for another head or database".into(),
            ));
        };
        let mut tables = Vec::with_capacity(styles.len());
        for style in styles {
            let count = rest
                .get(..4)
                .map(|w| u32::from_le_bytes([w[0], w[1], w[2], w[3]]) as usize);
            if count != Some(style.n_strips()) {
                return Err(bad(format!(
                    "style {} has {} strips, the bytes {}",
                    style.id,
                    style.n_strips(),
                    count.map_or("end first".into(), |c| format!("hold {c}"))
                )));
            }
            let size = 4 * N_SAMPLES * style.n_strips();
            let Some(body) = rest.get(4..4 + size) else {
                return Err(bad(format!("cut short in style {}", style.id)));
            };
            rest = &rest[4 + size..];
            let values = crate::db::cache::f32s_le(body);
            if let Some(v) = values
                .iter()
                .find(|v| !(v.is_finite() && **v > 0.0) && **v != -1.0)
            {
                return Err(bad(format!("style {} holds a reach of {v}", style.id)));
            }
            let table: Vec<[f32; N_SAMPLES]> = values
                .chunks_exact(N_SAMPLES)
                .map(|c| std::array::from_fn(|k| c[k]))
                .collect();
            tables.push(table);
        }
        if !rest.is_empty() {
            return Err(bad(format!("{} bytes after the last style", rest.len())));
        }
        Ok(self
            .clear_reach
            .iter()
            .zip(tables)
            .map(|(slot, table)| usize::from(slot.set(table).is_ok()))
            .sum())
    }

    /// What [`Engine::clear_reach_bytes`] starts with: a tag, the engine version, the level set's
    /// grid (origin, cell and size, bit for bit) and the number of styles.
    fn reach_header(&self, n_styles: usize) -> Vec<u8> {
        let level_set = self.head.level_set();
        let mut out = b"hairbrush clear reaches\0".to_vec();
        let words = [ENGINE_VERSION, N_SAMPLES as u32]
            .into_iter()
            .chain(level_set.origin().to_array().map(f32::to_bits))
            .chain([level_set.cell().to_bits()])
            .chain(level_set.dims().map(|d| d as u32))
            .chain([n_styles as u32]);
        for w in words {
            out.extend_from_slice(&w.to_le_bytes());
        }
        out
    }

    /// The meshes of a suggestion's strips, `config.n_cross` vertices across, with the texture
    /// coordinates and triangles shared from one [`StripTopology`] kept for every suggestion (see
    /// [`StripMesh`]): the same mesh, and digest, as [`Suggestion::mesh`] gives, for half of its
    /// bytes written. What a preview of each suggestion needs.
    pub fn strip_mesh(&self, suggestion: &Suggestion) -> Result<StripMesh> {
        let n = suggestion.strips.len();
        let topology = match self.topology.get() {
            Some(shared) if n <= shared.capacity() => shared.clone(),
            // A suggestion has at most as many strips as its style (each strip of the style once),
            // so this is only for a style the engine was not made with.
            Some(_) => Arc::new(StripTopology::new(self.config.n_cross, n)?),
            None => {
                let largest = self.index.db.styles.iter().map(Style::n_strips).max();
                let made = Arc::new(StripTopology::new(
                    self.config.n_cross,
                    largest.unwrap_or(0).max(n),
                )?);
                self.topology.get_or_init(|| made).clone()
            }
        };
        StripMesh::new(&suggestion.strips, topology)
    }

    /// Classifies the latest guides.
    pub fn classify(
        &self,
        guides: &[Strip],
        classifier: &dyn StyleClassifier,
    ) -> Result<Vec<StyleScore>> {
        let used = self.latest(guides)?;
        let axes: Vec<Axis> = used.iter().map(|g| g.points).collect();
        Ok(rank_styles(
            classifier.scores(&axes, &self.index),
            &self.index,
        ))
    }

    fn latest<'g>(&self, guides: &'g [Strip]) -> Result<&'g [Strip]> {
        if guides.is_empty() {
            return Err(CoreError::InvalidParameter {
                name: "guides",
                value: "0".into(),
                reason: "a suggestion needs at least one guide strip",
            });
        }
        for (i, g) in guides.iter().enumerate() {
            if let Some(k) = g.points.iter().position(|p| !p.is_finite()) {
                let p = g.points[k];
                return Err(CoreError::NonFinite {
                    index: i * N_SAMPLES + k,
                    x: p.x,
                    y: p.y,
                    z: p.z,
                });
            }
        }
        Ok(&guides[guides.len().saturating_sub(self.config.max_guides.max(1))..])
    }

    /// Hair already accepted as merging sees it (see [`AcceptedHair`]).
    pub fn accepted_hair(&self, accepted: &[Strip]) -> AcceptedHair {
        let frame = self.head.frame();
        AcceptedHair {
            occupancy: (!accepted.is_empty()).then(|| {
                merge::Occupancy::of_axes(
                    &frame,
                    self.config.merge_cell_relative * frame.radius,
                    accepted.iter().map(|s| &s.points),
                )
            }),
        }
    }

    /// Suggests a hairstyle for `guides` around the `accepted` strips. With `forced_style` the
    /// classifier still ranks, but the named style is used. The same as [`Engine::suggest_over`]
    /// with [`Engine::accepted_hair`] of `accepted`.
    pub fn suggest(
        &self,
        guides: &[Strip],
        accepted: &[Strip],
        classifier: &dyn StyleClassifier,
        forced_style: Option<&str>,
    ) -> Result<Suggestion> {
        self.suggest_over(
            guides,
            &self.accepted_hair(accepted),
            classifier,
            forced_style,
        )
    }

    /// [`Engine::suggest`] around accepted hair prepared once (what an editor does: the accepted
    /// hair changes on an accept, a delete or a deformation, a suggestion follows every stroke).
    pub fn suggest_over(
        &self,
        guides: &[Strip],
        accepted: &AcceptedHair,
        classifier: &dyn StyleClassifier,
        forced_style: Option<&str>,
    ) -> Result<Suggestion> {
        let used = self.latest(guides)?;
        let ranking = self.classify(guides, classifier)?;
        let style_index = match forced_style {
            Some(id) => self
                .index
                .db
                .styles
                .iter()
                .position(|s| s.id == id)
                .ok_or_else(|| CoreError::Unknown {
                    what: "style",
                    value: id.to_string(),
                })?,
            None => ranking
                .first()
                .map(|s| s.style)
                .ok_or_else(|| CoreError::Unknown {
                    what: "style",
                    value: "the classifier ranked no style".into(),
                })?,
        };
        let mut suggestion = self.fit_style_over(style_index, used, accepted)?;
        suggestion.ranking = ranking;
        suggestion.classifier = classifier.name();
        Ok(suggestion)
    }

    /// Matching, fitting, propagation, deformation, merging and collision for one style.
    pub fn fit_style(
        &self,
        style_index: usize,
        guides: &[Strip],
        accepted: &[Strip],
    ) -> Result<Suggestion> {
        self.fit_style_over(style_index, guides, &self.accepted_hair(accepted))
    }

    /// [`Engine::fit_style`] around accepted hair prepared once.
    pub fn fit_style_over(
        &self,
        style_index: usize,
        guides: &[Strip],
        accepted: &AcceptedHair,
    ) -> Result<Suggestion> {
        // The per-strip loops compiled for AVX-512 or AVX2 where the CPU has it (the same bits: see
        // `crate::cpu`).
        fit_style_dispatch(self, style_index, guides, accepted)
    }

    /// [`Engine::fit_style_over`]'s work, baseline code where it is called directly.
    #[inline(always)]
    pub(crate) fn fit_style_body(
        &self,
        style_index: usize,
        guides: &[Strip],
        accepted: &AcceptedHair,
    ) -> Result<Suggestion> {
        let style: &Style =
            self.index
                .db
                .styles
                .get(style_index)
                .ok_or_else(|| CoreError::Unknown {
                    what: "style index",
                    value: style_index.to_string(),
                })?;
        let prepared = &self.index.styles[style_index];
        let n = style.n_strips();
        let n_models = style.models.len();
        let sigma = self.config.sigma_relative * self.head.frame().radius;

        // Strip matching, then key-strip fitting. Two guides on one basis: the closer one keeps it.
        let mut key_fits: Vec<KeyFit> = Vec::new();
        let mut default_fit = 0.0;
        for (g, guide) in guides.iter().enumerate() {
            let length = axis_length(&guide.points);
            let Some(m) = prepared.nearest(style, &prepared.outer_tree, &guide.points, length)
            else {
                return Err(CoreError::Unknown {
                    what: "outer strip",
                    value: format!("style {} has none", style.id),
                });
            };
            if let Some(base) = prepared.nearest(style, &prepared.base_tree, &guide.points, length)
            {
                default_fit +=
                    mean_sample_distance(&guide.points, &style.models[0][base.strip as usize]);
            }
            if let Some(existing) = key_fits.iter_mut().find(|k| k.strip == m.strip) {
                if m.distance < existing.match_distance {
                    existing.guide = g;
                    existing.model = m.model;
                    existing.match_distance = m.distance;
                }
                continue;
            }
            key_fits.push(KeyFit {
                guide: g,
                strip: m.strip,
                model: m.model,
                match_distance: m.distance,
                coefficients: Coefficients::of_model(n_models, 0),
            });
        }
        default_fit /= guides.len() as f32;
        let basis_models =
            |i: usize| -> Vec<&Axis> { style.models.iter().map(|m| &m[i]).collect() };
        for key in &mut key_fits {
            let i = key.strip as usize;
            key.coefficients = fit::fit_key_strip(
                &guides[key.guide].points,
                &basis_models(i),
                &prepared.means[i],
                style.strips[i].root,
                key.model as usize,
                &self.config.fit,
            );
        }

        // Kernel weights of every basis to every key (eq. 7), from d_SM between mean shapes.
        let default_weight = libm::expf(-self.config.default_distance_sigmas);
        let deform_default_weight = libm::expf(-self.config.deform_default_distance_sigmas);
        // Both per strip in the prepared style's processing order (see below), so that the
        // per-strip pass reads them from start to end.
        let kernels: Vec<_> = key_fits
            .iter()
            .map(|key| prepared.kernel_row(key.strip as usize, sigma))
            .collect();
        let key_of: Vec<Option<usize>> = prepared
            .order
            .iter()
            .map(|&j| key_fits.iter().position(|k| k.strip == j))
            .collect();

        // Coefficient propagation (eq. 7), blending and deformation (eq. 8) in one pass per strip.
        // The key strips are blended first: their deformation toward the guides is what every
        // other strip's propagated displacement is made of.
        let base = Coefficients::of_model(n_models, 0);
        let blend_strip = |j: usize, c: &Coefficients| -> Axis {
            prepared.blend_strip(style, j, style.strips[j].root, c)
        };
        let displacements: Vec<[Vec3; N_SAMPLES]> = key_fits
            .iter()
            .map(|key| {
                let guide = &guides[key.guide].points;
                let v = blend_strip(key.strip as usize, &key.coefficients);
                std::array::from_fn(|k| (guide[k] - v[k]) * root_fixed_weight(k))
            })
            .collect();
        let mut coefficients = Coefficients {
            t: 0.0,
            alpha: vec![0.0; n_models],
            s: 0.0,
        };
        let occupancy = accepted.occupancy.as_ref();
        // Then, strip by strip while its axis is hot: propagate and deform it, test it against the
        // accepted hair, push it out of the head and frame it.
        let mut strips: Vec<Strip> = Vec::with_capacity(n);
        let mut source = Vec::with_capacity(n);
        let mut inside_head = 0usize;
        let mut removed_by_merge = 0usize;
        let mut guide_fit = 0.0;
        let mut resolved_keys = vec![None; key_fits.len()];
        // Positions of the strips at the end of `strips` not framed yet.
        let mut unframed = [0usize; FRAME_LANES];
        let mut n_unframed = 0usize;
        // In the prepared style's order (nearby strips one after another: see
        // `index::PreparedStyle::order`), which is the order of the suggested strips; `p` is the
        // position in that order, `j` the strip's index in the style.
        let infos = &prepared.ordered_strips;
        let means = prepared.ordered_means(style);
        let reach = self.clear_reach(style_index, style, prepared);
        for (p, &j) in prepared.order.iter().enumerate() {
            let j = j as usize;
            let key = &key_of[p];
            let info = &infos[p];
            // The strip's final axis before merging and collision: a key strip's own blend plus its
            // displacement to the guide; any other strip's propagated coefficients (eq. 7), blend,
            // and propagated displacements (eq. 8). Written out here, not in a closure, so that the
            // AVX2 copy of this function compiles it too (see `crate::cpu`).
            let mut axis = if let Some(k) = *key {
                let mut axis = blend_strip(j, &key_fits[k].coefficients);
                for (p, d) in axis.iter_mut().zip(&displacements[k]) {
                    *p += *d;
                }
                axis
            } else {
                let mut total = default_weight;
                coefficients.t = default_weight * base.t;
                coefficients.s = default_weight * base.s;
                for (a, b) in coefficients.alpha.iter_mut().zip(&base.alpha) {
                    *a = default_weight * b;
                }
                for (key, kernel) in key_fits.iter().zip(&kernels) {
                    let w = kernel[p];
                    total += w;
                    coefficients.t += w * key.coefficients.t;
                    coefficients.s += w * key.coefficients.s;
                    for (a, b) in coefficients.alpha.iter_mut().zip(&key.coefficients.alpha) {
                        *a += w * b;
                    }
                }
                coefficients.t /= total;
                coefficients.s /= total;
                // Drop blend weights under 1 % and renormalise: the blend then touches only the
                // few models that matter.
                let mut kept = 0.0;
                for a in &mut coefficients.alpha {
                    *a /= total;
                    if *a < 0.01 {
                        *a = 0.0;
                    }
                    kept += *a;
                }
                if kept > 0.0 {
                    for a in &mut coefficients.alpha {
                        *a /= kept;
                    }
                }
                let mut axis = prepared.blend_at(style, p, info.root, &coefficients);
                let deform_total = total - default_weight + deform_default_weight;
                // On flat f32 views the weighted sums vectorise (the same operations, in the same
                // order, as on the Vec3s).
                let flat: &mut [f32; 3 * N_SAMPLES] = bytemuck::cast_mut(&mut axis);
                for (kern, disp) in kernels.iter().zip(&displacements) {
                    let w = kern[p] / deform_total;
                    if w < 1e-6 {
                        continue;
                    }
                    let disp: &[f32; 3 * N_SAMPLES] = bytemuck::cast_ref(disp);
                    for (p, d) in flat.iter_mut().zip(disp) {
                        *p += *d * w;
                    }
                }
                axis
            };
            let keep = occupancy.is_none_or(|o| !o.overlaps(&axis, self.config.merge_threshold));
            removed_by_merge += usize::from(!keep);
            if !keep && key.is_none() {
                continue;
            }
            inside_head += match (means.get(p), reach.get(p)) {
                (Some(mean), Some(reach)) => {
                    self.head
                        .resolve_axis_collision_around(&mut axis, info.clearance, mean, reach)
                }
                _ => self.head.resolve_axis_collision(&mut axis, info.clearance),
            };
            if let Some(k) = *key {
                resolved_keys[k] = Some(axis);
                if !keep {
                    continue;
                }
            }
            // Into the output at once, made where it belongs, and framed with the next seven (see
            // `bishop_frames_x8_into`). `resize_with` writes the new strip in place: 2-7 % faster
            // fit + meshes, alternated in one process, than keeping the axis aside and pushing the
            // strip once framed, which copied it twice. The slot is zeroed (a `memset` there) and
            // then given its axis, widths and curvature, its frames left to the framing: until
            // session 30 a whole strip with unit frames was made on the stack and copied in (1.3 M
            // instructions of `memcpy` a suggestion; fit + meshes 1–3 % slower at the median).
            // The slot two strips ahead, written soon (see `crate::cpu::prefetch`).
            crate::cpu::prefetch(
                strips.as_ptr().wrapping_add(strips.len() + 2),
                size_of::<Strip>(),
            );
            strips.resize_with(strips.len() + 1, bytemuck::Zeroable::zeroed);
            if let Some(strip) = strips.last_mut() {
                strip.points = axis;
                strip.widths = info.style.widths();
                strip.curvature = info.style.curvature;
            }
            unframed[n_unframed] = p;
            n_unframed += 1;
            if n_unframed == FRAME_LANES {
                frame_last(&mut strips, &unframed, infos);
                n_unframed = 0;
            }
            source.push(j as u32);
        }
        // The last few, one by one.
        let start = strips.len() - n_unframed;
        for (strip, &p) in strips[start..].iter_mut().zip(&unframed) {
            let Strip { points, frames, .. } = strip;
            bishop_frames_into(points, infos[p].root_normal, frames);
        }
        for (key, axis) in key_fits.iter().zip(&resolved_keys) {
            if let Some(axis) = axis {
                guide_fit += mean_sample_distance(&guides[key.guide].points, axis);
            }
        }
        guide_fit /= key_fits.len().max(1) as f32;
        // Guides sharing a basis were fitted once: count them with the fit of the basis they share.
        Ok(Suggestion {
            style: style_index,
            style_id: style.id.clone(),
            ranking: Vec::new(),
            classifier: String::new(),
            strips,
            source,
            removed_by_merge,
            key_fits,
            guide_fit,
            default_fit,
            inside_head,
        })
    }
}
