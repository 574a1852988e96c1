//! Weights files and what is recorded beside them: the configuration, the database version and
//! digest the network was trained on, the SHA-256 of the weights (so that a session log can name the
//! exact model), the training settings and time, and the accuracy on a small fixed check set that a
//! test reproduces. The shipped network lives in `models/weights/`.

use crate::classifier::{PairNet, sha256_hex};
use crate::error::{ModelError, Result};
use crate::net::Config;
use hairbrush_core::head::HeadFrame;
use serde::{Deserialize, Serialize};

/// The accuracy on the check set (held-out queries, a fixed seed).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CheckSet {
    /// Seed of the check queries.
    pub seed: u64,
    /// Queries per strip count.
    pub per_count: usize,
    /// Correlation width of the check strokes' jitter ([`crate::features::Perturbation`]; 0, the
    /// independent jitter, in files from before it existed).
    #[serde(default)]
    pub jitter_width: f32,
    /// Top-1 on it.
    pub top1: f64,
    /// Top-5 on it.
    pub top5: f64,
}

/// The metadata file beside a weights file (`FILE.json` beside `FILE.safetensors`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WeightsMeta {
    /// Always "hairbrush-pairnet".
    pub format: String,
    /// Format version (1).
    pub version: u32,
    /// The network.
    pub config: Config,
    /// Database generator version the network was trained on.
    pub generator_version: u32,
    /// Database digest the network was trained on.
    pub database_digest: String,
    /// SHA-256 of the weights file.
    pub weights_sha256: String,
    /// Training seed.
    pub seed: u64,
    /// Epochs.
    pub epochs: usize,
    /// Batches in all.
    pub steps: usize,
    /// Queries per batch.
    pub batch: usize,
    /// Further variations per generated style training drew from (0 in files from before they
    /// existed).
    #[serde(default)]
    pub extra_variations: usize,
    /// Variance floor of the input whitening training used (folded into the first layer, so the
    /// file holds a network on plain inputs); `None` when trained on plain inputs (and in files from
    /// before whitening existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub whiten_floor: Option<f64>,
    /// Peak learning rate (absent in files from before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learning_rate: Option<f64>,
    /// Label smoothing of the loss (absent when none, and in files from before it existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_smoothing: Option<f64>,
    /// Relative weights of the strip counts 1..=10 of training batches (absent in files from before
    /// they existed, which drew the counts uniformly).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub count_weights: Option<Vec<u32>>,
    /// Correlation width of the drawn strokes' jitter training used
    /// ([`crate::features::Perturbation::jitter_width`]; 0, independent jitter, in files from
    /// before it existed).
    #[serde(default)]
    pub jitter_width: f32,
    /// Fraction of the last training steps averaged into the weights (absent when none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub average_last: Option<f64>,
    /// Wall-clock training time (s).
    pub train_seconds: f64,
    /// Accuracy on the check set.
    pub check: CheckSet,
}

/// The shipped weights.
pub const SHIPPED_WEIGHTS: &[u8] = include_bytes!("../weights/pairnet.safetensors");
/// Their metadata.
pub const SHIPPED_META: &[u8] = include_bytes!("../weights/pairnet.json");

/// Loads a network from weights bytes and metadata bytes, checking that they belong together.
pub fn load(weights: &[u8], meta: &[u8], frame: HeadFrame) -> Result<(PairNet, WeightsMeta)> {
    let meta: WeightsMeta = serde_json::from_slice(meta)
        .map_err(|e| ModelError::Metadata(format!("not a pairnet metadata file: {e}")))?;
    if meta.format != "hairbrush-pairnet" || meta.version != 1 {
        return Err(ModelError::Metadata(format!(
            "format {:?} version {} is not hairbrush-pairnet version 1",
            meta.format, meta.version
        )));
    }
    let hash = sha256_hex(weights);
    if hash != meta.weights_sha256 {
        return Err(ModelError::Weights(format!(
            "the weights' SHA-256 is {hash} but the metadata records {}: the file is damaged or \
             belongs to another model",
            meta.weights_sha256
        )));
    }
    let net = PairNet::from_safetensors(weights, meta.config.clone(), frame)?;
    Ok((net, meta))
}

/// The shipped network, for the default head.
pub fn shipped() -> Result<(PairNet, WeightsMeta)> {
    load(SHIPPED_WEIGHTS, SHIPPED_META, HeadFrame::HM08)
}
