//! The network behind core's [`StyleClassifier`] trait: weights loaded from safetensors bytes, checked
//! against their recorded hash, run on the CPU. The last ≤ 6 guides come in (the engine keeps that
//! limit); probabilities go out, and core rounds them before ranking, ties broken by style id.

use crate::error::{ModelError, Result};
use crate::features::strips_of_axes;
use crate::net::{Config, Model, Prepared};
use candle_core::{DType, Device};
use candle_nn::VarBuilder;
use hairbrush_core::head::HeadFrame;
use hairbrush_core::strip::Axis;
use hairbrush_core::suggest::{DbIndex, StyleClassifier, StyleScore};
use sha2::{Digest, Sha256};

/// Hex SHA-256 of bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// `exp(lᵢ − max) / Σ exp(l − max)`, with the project's own `expf` (the same bits on every
/// platform).
fn softmax(logits: &[f32]) -> Vec<f32> {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut out: Vec<f32> = logits.iter().map(|l| libm::expf(l - max)).collect();
    let total: f32 = out.iter().sum();
    for p in &mut out {
        *p /= total;
    }
    out
}

/// The strip-pair network, ready for inference.
#[derive(Debug, Clone)]
pub struct PairNet {
    prepared: Prepared,
    config: Config,
    frame: HeadFrame,
    weights_sha256: String,
}

impl PairNet {
    /// The network from safetensors bytes and its configuration; the head frame normalises inputs.
    pub fn from_safetensors(bytes: &[u8], config: Config, frame: HeadFrame) -> Result<Self> {
        let device = Device::Cpu;
        let hash = sha256_hex(bytes);
        let vb = VarBuilder::from_buffered_safetensors(bytes.to_vec(), DType::F32, &device)
            .map_err(|e| ModelError::Weights(format!("not a safetensors file: {e}")))?;
        let model = Model::new(&config, vb).map_err(|e| {
            ModelError::Weights(format!(
                "the weights do not fit the configuration ({} styles, pair width {}, head width {}): {e}",
                config.n_styles(),
                config.pair_hidden,
                config.head_hidden
            ))
        })?;
        Ok(Self {
            prepared: model.prepared()?,
            config,
            frame,
            weights_sha256: hash,
        })
    }

    /// A network from its layers (trained weights in a var map); takes their current values.
    pub fn from_model(
        model: Model,
        config: Config,
        frame: HeadFrame,
        hash: String,
    ) -> Result<Self> {
        Ok(Self {
            prepared: model.prepared()?,
            config,
            frame,
            weights_sha256: hash,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// SHA-256 of the weights file.
    pub fn weights_sha256(&self) -> &str {
        &self.weights_sha256
    }

    /// Style probabilities (in [`Config::style_ids`] order) for strips in any order.
    pub fn probabilities(&self, axes: &[Axis]) -> Result<Vec<f32>> {
        if axes.is_empty() {
            return Err(ModelError::Input(
                "a prediction needs at least one strip".into(),
            ));
        }
        if axes.iter().flatten().any(|p| !p.is_finite()) {
            return Err(ModelError::Input(
                "a strip has non-finite coordinates".into(),
            ));
        }
        let flat = strips_of_axes(axes, &self.frame);
        Ok(softmax(&self.prepared.logits_of(&flat)?))
    }
}

impl StyleClassifier for PairNet {
    fn name(&self) -> String {
        format!(
            "pairnet-{}",
            &self.weights_sha256[..12.min(self.weights_sha256.len())]
        )
    }

    fn scores(&self, guides: &[Axis], index: &DbIndex<'_>) -> Vec<StyleScore> {
        let Ok(probs) = self.probabilities(guides) else {
            return Vec::new();
        };
        // Styles by id: the network names its outputs, the database its order.
        self.config
            .style_ids
            .iter()
            .zip(probs)
            .filter_map(|(id, p)| {
                index
                    .db
                    .styles
                    .iter()
                    .position(|s| &s.id == id)
                    .map(|style| StyleScore { style, score: p })
            })
            .collect()
    }
}
