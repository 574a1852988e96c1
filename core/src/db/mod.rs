//! The hairstyle database. The paper's artist-made database is not public, so HairBrush generates
//! its own, deterministically from a seed, with the paper's structure: scalp styles spanning length,
//! parting and structure, facial hair (beards and mustaches, eyebrows), each a base model plus
//! blendshape variations of the same topology, outer and inner layers, curliness levels, and five
//! representative clusters per style for training the classifier.

pub mod cache;
pub mod cluster;
pub mod curl;
pub mod facial;
pub mod grow;
pub mod imported;
pub mod scalp;

use crate::error::{CoreError, Result};
use crate::head::Head;
use crate::mesh::hex;
use crate::strip::{Axis, Strip, StripStyle, axis_length};
pub use curl::Curl;
use glam::Vec3;
use sha2::{Digest, Sha256};

/// Version of the generator: bump it whenever generated geometry changes on purpose, so that stored
/// sessions can name the database they were made with.
pub const GENERATOR_VERSION: u32 = 3;

/// The default seed of the shipped database.
pub const DEFAULT_SEED: u64 = 2019;

/// What a style covers.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum StyleKind {
    /// Hair on the scalp.
    Scalp,
    /// Beards and mustaches.
    Beard,
    /// Eyebrows.
    Eyebrow,
}

impl StyleKind {
    /// The name used in ids and JSON.
    pub fn name(self) -> &'static str {
        match self {
            StyleKind::Scalp => "scalp",
            StyleKind::Beard => "beard",
            StyleKind::Eyebrow => "eyebrow",
        }
    }
}

/// Outer strips dominate appearance and are what guides are matched against; inner strips fill in.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Layer {
    /// The visible outer layer.
    Outer,
    /// The layer under it.
    Inner,
}

/// Per-strip data shared by every model of a style (the topology).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StripInfo {
    /// Root position on the head, shared by every model.
    pub root: Vec3,
    /// Outward normal of the head at the root.
    pub root_normal: Vec3,
    /// Layer label.
    pub layer: Layer,
    /// Width profile and cross curvature.
    pub style: StripStyle,
    /// Curl phase, so that neighbouring strips do not curl in lockstep.
    pub curl_phase: f32,
    /// Clearance this strip keeps above the head.
    pub clearance: f32,
}

impl StripInfo {
    /// The bytes of this strip's topology (little-endian): root, root normal, layer, widths,
    /// curvature, curl phase, clearance. Part of [`Database::canonical_bytes`] and of the cache
    /// layout ([`cache`]), which reads them back.
    pub fn write_bytes(&self, out: &mut Vec<u8>) {
        for x in self
            .root
            .to_array()
            .into_iter()
            .chain(self.root_normal.to_array())
        {
            out.extend_from_slice(&x.to_bits().to_le_bytes());
        }
        out.push(self.layer as u8);
        for x in [
            self.style.width_root,
            self.style.width_tip,
            self.style.curvature,
            self.curl_phase,
            self.clearance,
        ] {
            out.extend_from_slice(&x.to_bits().to_le_bytes());
        }
    }
}

/// A hairstyle: topology, models (index 0 is the base model), clusters.
#[derive(Debug, Clone, PartialEq)]
pub struct Style {
    /// Stable id, e.g. `scalp-long-middle-ponytail`.
    pub id: String,
    /// Human-readable name.
    pub name: String,
    /// Scalp, beard or eyebrow.
    pub kind: StyleKind,
    /// Descriptive tags (length, parting, structure...).
    pub tags: Vec<String>,
    /// Where the style comes from (`generated`, or `import:NAME`).
    pub source: String,
    /// Per-strip topology.
    pub strips: Vec<StripInfo>,
    /// `models[j][i]` is the axis of strip `i` in model `j`; model 0 is the base.
    pub models: Vec<Vec<Axis>>,
    /// Five representative clusters of at most ten nearby outer strips (indices into `strips`).
    pub clusters: Vec<Vec<u32>>,
    /// How many curliness levels the style offers (1 = straight only).
    pub curliness_levels: u8,
}

impl Style {
    /// Number of blendshape variations besides the base model.
    pub fn n_variations(&self) -> usize {
        self.models.len().saturating_sub(1)
    }

    /// Number of strips.
    pub fn n_strips(&self) -> usize {
        self.strips.len()
    }

    /// Indices of the outer-layer strips (the blending bases a guide is matched to), in order.
    pub fn outer_strips(&self) -> Vec<usize> {
        (0..self.n_strips())
            .filter(|&i| self.strips[i].layer == Layer::Outer)
            .collect()
    }

    /// Number of outer-layer strips.
    pub fn n_outer(&self) -> usize {
        self.strips
            .iter()
            .filter(|s| s.layer == Layer::Outer)
            .count()
    }

    fn check(&self, variation: usize, curl: Curl) -> Result<()> {
        if variation >= self.models.len() {
            return Err(CoreError::Unknown {
                what: "variation",
                value: format!(
                    "{variation} (style {} has 0..={})",
                    self.id,
                    self.n_variations()
                ),
            });
        }
        if curl.index() >= self.curliness_levels as usize {
            return Err(CoreError::Unknown {
                what: "curl level",
                value: format!(
                    "{} (style {} has 0..{})",
                    curl.index(),
                    self.id,
                    self.curliness_levels
                ),
            });
        }
        Ok(())
    }

    /// The axis of strip `strip` in model `variation` at curl level `curl`.
    pub fn axis(&self, head: &Head, variation: usize, curl: Curl, strip: usize) -> Result<Axis> {
        self.check(variation, curl)?;
        let info = self.strips.get(strip).ok_or_else(|| CoreError::Unknown {
            what: "strip",
            value: strip.to_string(),
        })?;
        let base = &self.models[variation][strip];
        Ok(curl::apply_curl(
            head,
            base,
            info.root_normal,
            curl,
            info.curl_phase,
            info.clearance,
        ))
    }

    /// All strips of one model at one curl level, with frames, widths and curvatures.
    pub fn strips(&self, head: &Head, variation: usize, curl: Curl) -> Result<Vec<Strip>> {
        self.check(variation, curl)?;
        (0..self.strips.len())
            .map(|i| {
                let axis = self.axis(head, variation, curl, i)?;
                Ok(Strip::from_axis(
                    axis,
                    self.strips[i].style,
                    self.strips[i].root_normal,
                ))
            })
            .collect()
    }

    /// Mean strip length of the base model.
    pub fn mean_length(&self) -> f32 {
        let base = &self.models[0];
        base.iter().map(axis_length).sum::<f32>() / base.len().max(1) as f32
    }
}

/// Runs independent jobs and returns their results in job order. Core runs them one after another;
/// the application may spread them over threads.
pub trait JobRunner {
    /// Runs `job(0..n_jobs)` and returns the results indexed by job.
    fn run(
        &self,
        n_jobs: usize,
        job: &(dyn Fn(usize) -> Result<Style> + Sync),
    ) -> Vec<Result<Style>>;
}

/// Runs jobs in order on the calling thread.
#[derive(Debug, Clone, Copy, Default)]
pub struct Sequential;

impl JobRunner for Sequential {
    fn run(
        &self,
        n_jobs: usize,
        job: &(dyn Fn(usize) -> Result<Style> + Sync),
    ) -> Vec<Result<Style>> {
        (0..n_jobs).map(job).collect()
    }
}

/// The whole database.
#[derive(Debug, Clone, PartialEq)]
pub struct Database {
    /// Seed it was generated from.
    pub seed: u64,
    /// Generator version.
    pub generator_version: u32,
    /// Styles, scalp first, then beards, then eyebrows, each group in a fixed order.
    pub styles: Vec<Style>,
}

impl Database {
    /// Generates the database for `head` from `seed`: byte-identical for the same inputs.
    pub fn generate(head: &Head, seed: u64) -> Result<Self> {
        Self::generate_with(head, seed, &Sequential)
    }

    /// [`Database::generate`] with the styles generated by `runner` (for example on several threads
    /// in the application). Every style depends only on its own index and the seed, and results are
    /// collected in index order, so the database is identical whatever the runner does.
    pub fn generate_with(head: &Head, seed: u64, runner: &dyn JobRunner) -> Result<Self> {
        let n_jobs = Self::style_ids().len();
        let job = |k: usize| Self::style_job(head, seed, k);
        let results = runner.run(n_jobs, &job);
        Self::collect(seed, n_jobs, results)
    }

    /// Ids of every style the generator makes, in database order, without generating anything.
    pub fn style_ids() -> Vec<String> {
        let mut ids: Vec<String> = scalp::specs()
            .iter()
            .map(|s| format!("scalp-{}", s.id))
            .collect();
        ids.extend(
            imported::MAKEHUMAN_HAIR
                .iter()
                .map(|(name, _, _)| imported::style_id(name)),
        );
        ids.extend(
            facial::beard_specs()
                .iter()
                .map(|s| format!("beard-{}", s.id)),
        );
        ids.extend(
            facial::eyebrow_specs()
                .iter()
                .map(|s| format!("eyebrow-{}", s.id)),
        );
        ids
    }

    /// Generates one style exactly as [`Database::generate`] would (for commands that need only one).
    pub fn generate_style(head: &Head, seed: u64, id: &str) -> Result<Style> {
        let index = Self::style_ids()
            .iter()
            .position(|s| s == id)
            .ok_or_else(|| CoreError::Unknown {
                what: "style",
                value: id.to_string(),
            })?;
        Self::style_job(head, seed, index)
    }

    fn style_job(head: &Head, seed: u64, k: usize) -> Result<Style> {
        let n_scalp = scalp::specs().len();
        let n_imported = imported::MAKEHUMAN_HAIR.len();
        if (n_scalp..n_scalp + n_imported).contains(&k) {
            let i = k - n_scalp;
            return imported::generate(head, i, seed.wrapping_add(4000 + i as u64));
        }
        let n_models = if k < n_scalp {
            scalp::SCALP_MODELS
        } else {
            facial::FACIAL_MODELS
        };
        let mut style = Self::generated_style(head, seed, k, 0..n_models)?.ok_or_else(|| {
            CoreError::Unknown {
                what: "style index",
                value: k.to_string(),
            }
        })?;
        style.clusters = cluster::representative_clusters(&style);
        Ok(style)
    }

    /// Generated style `k` (in database order) with the models of `variations`, without clusters;
    /// `None` for an imported style or an index past the last style.
    fn generated_style(
        head: &Head,
        seed: u64,
        k: usize,
        variations: std::ops::Range<usize>,
    ) -> Result<Option<Style>> {
        let scalp_specs = scalp::specs();
        let beard_specs = facial::beard_specs();
        let eyebrow_specs = facial::eyebrow_specs();
        let n_imported = imported::MAKEHUMAN_HAIR.len();
        let (n_scalp, n_beard) = (scalp_specs.len(), beard_specs.len());
        Ok(Some(if k < n_scalp {
            scalp::generate_variations(
                head,
                &scalp_specs[k],
                seed.wrapping_add(1000 + k as u64),
                None,
                variations,
            )?
        } else if k < n_scalp + n_imported {
            return Ok(None);
        } else if k < n_scalp + n_imported + n_beard {
            let b = k - n_scalp - n_imported;
            facial::generate_beard(
                head,
                &beard_specs[b],
                seed.wrapping_add(2000 + b as u64),
                variations,
            )?
        } else {
            let e = k - n_scalp - n_imported - n_beard;
            let Some(spec) = eyebrow_specs.get(e) else {
                return Ok(None);
            };
            facial::generate_eyebrow(head, spec, seed.wrapping_add(3000 + e as u64), variations)?
        }))
    }

    /// `extra` further variations of style `index` of this database, drawn the way its own are
    /// (variation indices after the database's last): models only, over the same strips. Empty for
    /// an imported style, whose variations are a fixed hand-made set. Training uses them to see more
    /// of a style's shapes than the database holds; the database's own held-out variations are never
    /// among them.
    pub fn extra_variations(
        &self,
        head: &Head,
        index: usize,
        extra: usize,
    ) -> Result<Vec<Vec<Axis>>> {
        let Some(style) = self.styles.get(index) else {
            return Err(CoreError::Unknown {
                what: "style index",
                value: index.to_string(),
            });
        };
        let n = style.models.len();
        let Some(more) = Self::generated_style(head, self.seed, index, n..n + extra)? else {
            return Ok(Vec::new());
        };
        if more.strips.len() != style.strips.len() {
            return Err(CoreError::InvalidParameter {
                name: "extra variations",
                value: style.id.clone(),
                reason: "the regenerated style does not have the database's strips",
            });
        }
        Ok(more.models)
    }

    fn collect(seed: u64, n_jobs: usize, results: Vec<Result<Style>>) -> Result<Self> {
        if results.len() != n_jobs {
            return Err(CoreError::InvalidParameter {
                name: "runner",
                value: results.len().to_string(),
                reason: "a job runner must return one result per job",
            });
        }
        let styles = results.into_iter().collect::<Result<Vec<_>>>()?;
        Ok(Self {
            seed,
            generator_version: GENERATOR_VERSION,
            styles,
        })
    }

    /// Looks a style up by id.
    pub fn style(&self, id: &str) -> Result<&Style> {
        self.styles
            .iter()
            .find(|s| s.id == id)
            .ok_or_else(|| CoreError::Unknown {
                what: "style",
                value: id.to_string(),
            })
    }

    /// Canonical bytes of everything generated: ids, topology, every model's samples as raw bits.
    pub fn canonical_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        out.extend_from_slice(&self.seed.to_le_bytes());
        out.extend_from_slice(&self.generator_version.to_le_bytes());
        let push_f32 =
            |out: &mut Vec<u8>, x: f32| out.extend_from_slice(&x.to_bits().to_le_bytes());
        for style in &self.styles {
            out.extend_from_slice(style.id.as_bytes());
            out.push(0);
            out.push(style.kind as u8);
            out.push(style.curliness_levels);
            for info in &style.strips {
                info.write_bytes(&mut out);
            }
            for model in &style.models {
                for axis in model {
                    for p in axis {
                        for x in p.to_array() {
                            push_f32(&mut out, x);
                        }
                    }
                }
            }
            for cluster in &style.clusters {
                out.extend_from_slice(&(cluster.len() as u32).to_le_bytes());
                for i in cluster {
                    out.extend_from_slice(&i.to_le_bytes());
                }
            }
        }
        out
    }

    /// SHA-256 of [`Database::canonical_bytes`], lowercase hex: the database version a session names.
    pub fn digest_hex(&self) -> String {
        hex(&self.digest())
    }

    /// SHA-256 of [`Database::canonical_bytes`] (the bytes of [`Database::digest_hex`]).
    pub fn digest(&self) -> [u8; 32] {
        Sha256::digest(self.canonical_bytes()).into()
    }
}
