//! Training from scratch: weights initialised from the project's own seeded generator in sorted name
//! order (candle's CPU device cannot be seeded), batches of generated queries ([`crate::data`]) with
//! one strip count per batch, AdamW, cross-entropy (optionally label-smoothed), inputs whitened
//! ([`crate::whiten`]) and the whitening folded into the first layer at the end. Deterministic for
//! a seed.

use crate::data::{Split, draw_query, training_pool};
use crate::error::{ModelError, Result};
use crate::features::{Perturbation, StripInput, normalise, strips_of_axes};
use crate::net::{Config, Model, PAIR_INPUT};
use crate::whiten::Whitening;
use candle_core::{D, DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use hairbrush_core::db::Database;
use hairbrush_core::head::Head;
use hairbrush_core::rng::SplitMix64;
use std::collections::BTreeMap;

/// Training settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainConfig {
    /// Seed of initialisation and data.
    pub seed: u64,
    /// Epochs of `steps_per_epoch` batches.
    pub epochs: usize,
    /// Batches per epoch.
    pub steps_per_epoch: usize,
    /// Queries per batch.
    pub batch: usize,
    /// Peak learning rate (AdamW), decayed linearly over the last half of training.
    pub learning_rate: f64,
    /// How drawn strokes differ from database strips.
    pub perturbation: Perturbation,
    /// Further variations per generated style that training draws from besides the database's
    /// own training variations ([`training_pool`]).
    pub extra_variations: usize,
    /// Whitening of the inputs during training ([`crate::whiten`]): the variance floor, or `None`
    /// to train on plain inputs. When on, it is folded into the first layer at the end, so the
    /// returned network takes plain inputs.
    pub whiten_floor: Option<f64>,
    /// Strips sampled from the training pool to fit the whitening.
    pub whiten_samples: usize,
    /// Label smoothing ε of the cross-entropy: the target puts 1 − ε on the label and spreads ε
    /// over every style (0 = plain cross-entropy).
    pub label_smoothing: f64,
    /// Relative weights of the strip counts 1..=10 of a batch. The default, 3 for one to three
    /// strips and 1 for the others, gives the first strokes of a drawing (where a suggestion has
    /// the least to go on, and which the held-out set weighs as three of its five counts) 56 % of
    /// the batches instead of the 30 % of a uniform draw. The draw is one `below(sum)` per batch,
    /// so uniform weights (all 1) give the very stream of counts of `below(10)`.
    pub count_weights: [u32; 10],
    /// Fraction of the last steps whose weights are averaged into the returned network (0: the
    /// last step's weights).
    pub average_last: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            epochs: 960,
            steps_per_epoch: 100,
            batch: 64,
            learning_rate: 2e-3,
            perturbation: Perturbation::default(),
            extra_variations: 16,
            whiten_floor: Some(1e-2),
            whiten_samples: 20_000,
            label_smoothing: 0.0,
            count_weights: [3, 3, 3, 1, 1, 1, 1, 1, 1, 1],
            average_last: 0.0,
        }
    }
}

/// One report per step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Epoch (from 0).
    pub epoch: usize,
    /// Step within all training (from 0).
    pub step: usize,
    /// Total steps.
    pub total_steps: usize,
    /// Cross-entropy of this batch.
    pub loss: f32,
    /// Top-1 accuracy on this batch.
    pub accuracy: f32,
}

/// Cross-entropy against targets smoothed by `epsilon`: `(1 − ε)·NLL(label) + ε·mean over styles of
/// −log p` (candle's plain cross-entropy when ε = 0).
fn smoothed_cross_entropy(logits: &Tensor, targets: &Tensor, epsilon: f64) -> Result<Tensor> {
    if epsilon <= 0.0 {
        return Ok(candle_nn::loss::cross_entropy(logits, targets)?);
    }
    let log_p = candle_nn::ops::log_softmax(logits, D::Minus1)?;
    let nll = candle_nn::loss::nll(&log_p, targets)?;
    let uniform = log_p.mean(D::Minus1)?.mean_all()?.neg()?;
    Ok(((nll * (1.0 - epsilon))? + (uniform * epsilon)?)?)
}

/// The variables of `varmap`, locked (by name; iterate in sorted order where order matters).
pub(crate) fn vars_of(
    varmap: &VarMap,
) -> Result<std::sync::MutexGuard<'_, std::collections::HashMap<String, candle_core::Var>>> {
    varmap
        .data()
        .lock()
        .map_err(|_| ModelError::Weights("the variable map is poisoned".into()))
}

/// A fresh network with weights drawn from `seed` (uniform ±1/√fan_in, as PyTorch's default).
pub fn init(config: &Config, seed: u64) -> Result<(VarMap, Model)> {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let model = Model::new(config, vb)?;
    let data = vars_of(&varmap)?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut rng = SplitMix64::new(seed ^ 0x1a17_0001);
    for name in names {
        let var = &data[name];
        let dims = var.dims().to_vec();
        let fan_in = if name.ends_with(".bias") {
            let weight = name.trim_end_matches(".bias").to_string() + ".weight";
            data.get(&weight)
                .map_or(1, |w| w.dims().get(1).copied().unwrap_or(1))
        } else {
            dims.get(1).copied().unwrap_or(1)
        };
        let bound = 1.0 / (fan_in.max(1) as f32).sqrt();
        let n: usize = dims.iter().product();
        let values: Vec<f32> = (0..n).map(|_| rng.range(-bound, bound)).collect();
        var.set(&Tensor::from_vec(values, dims.as_slice(), &Device::Cpu)?)?;
    }
    drop(data);
    Ok((varmap, model))
}

/// A strip count 1..=10 drawn with `weights` (all zero draws 1).
pub fn draw_count(weights: &[u32; 10], rng: &mut SplitMix64) -> usize {
    let total: u64 = weights.iter().map(|&w| u64::from(w)).sum();
    if total == 0 {
        return 1;
    }
    let mut at = rng.below(usize::try_from(total).unwrap_or(usize::MAX)) as u64;
    for (k, &w) in weights.iter().enumerate() {
        if at < u64::from(w) {
            return k + 1;
        }
        at -= u64::from(w);
    }
    weights.len()
}

/// Trains a network on `db`; `progress` is called after every step.
pub fn train(
    db: &Database,
    head: &Head,
    config: &Config,
    settings: &TrainConfig,
    mut progress: impl FnMut(&Progress),
) -> Result<(VarMap, Model)> {
    let (varmap, model) = init(config, settings.seed)?;
    let mut optimizer = AdamW::new(
        varmap.all_vars(),
        ParamsAdamW {
            lr: settings.learning_rate,
            weight_decay: 1e-4,
            ..ParamsAdamW::default()
        },
    )?;
    let pool = training_pool(db, head, settings.extra_variations)?;
    let frame = head.frame();
    let whitening = match settings.whiten_floor {
        None => None,
        Some(floor) => {
            let mut rng = SplitMix64::new(settings.seed ^ 0x0217_0003);
            let strips: Vec<StripInput> = (0..settings.whiten_samples)
                .map(|_| {
                    let style = rng.below(pool.styles.len());
                    let q = draw_query(
                        &pool,
                        head,
                        style,
                        1,
                        Split::All,
                        &settings.perturbation,
                        &mut rng,
                    );
                    normalise(&q.axes[0], &frame)
                })
                .collect();
            Some(Whitening::fit(&strips, floor)?)
        }
    };
    let mut rng = SplitMix64::new(settings.seed ^ 0xda7a_0002);
    let total = settings.epochs * settings.steps_per_epoch;
    // The running mean of every weight over the last steps (by name: a deterministic order).
    let average_from = if settings.average_last > 0.0 {
        let kept = (settings.average_last.min(1.0) * total as f64).ceil() as usize;
        total.saturating_sub(kept.max(1))
    } else {
        usize::MAX
    };
    let mut averages: BTreeMap<String, Tensor> = BTreeMap::new();
    let mut n_averaged = 0usize;
    for step in 0..total {
        // Linear decay over the second half.
        let progress_fraction = step as f64 / total.max(1) as f64;
        let lr = if progress_fraction < 0.5 {
            settings.learning_rate
        } else {
            settings.learning_rate * (2.0 * (1.0 - progress_fraction)).max(0.02)
        };
        optimizer.set_learning_rate(lr);
        let n_strips = draw_count(&settings.count_weights, &mut rng);
        let mut rows = Vec::with_capacity(settings.batch * n_strips * PAIR_INPUT / 2);
        let mut labels = Vec::with_capacity(settings.batch);
        for _ in 0..settings.batch {
            let style = rng.below(pool.styles.len());
            let q = draw_query(
                &pool,
                head,
                style,
                n_strips,
                Split::All,
                &settings.perturbation,
                &mut rng,
            );
            rows.extend(strips_of_axes(&q.axes, &frame));
            labels.push(q.style as u32);
        }
        if let Some(w) = &whitening {
            w.apply(&mut rows);
        }
        let strips = Tensor::from_vec(
            rows,
            (settings.batch, n_strips, PAIR_INPUT / 2),
            &Device::Cpu,
        )?;
        let targets = Tensor::from_vec(labels, settings.batch, &Device::Cpu)?;
        let logits = model.forward_strip_batch(&strips)?;
        let loss = smoothed_cross_entropy(&logits, &targets, settings.label_smoothing)?;
        optimizer.backward_step(&loss)?;
        if step >= average_from {
            n_averaged += 1;
            let data = vars_of(&varmap)?;
            for (name, var) in data.iter() {
                let w = var.as_tensor();
                match averages.get_mut(name) {
                    None => {
                        averages.insert(name.clone(), w.copy()?);
                    }
                    Some(avg) => {
                        *avg = (&*avg + ((w - &*avg)? / n_averaged as f64)?)?;
                    }
                }
            }
        }
        let predicted = logits.argmax(D::Minus1)?;
        let correct = predicted
            .eq(&targets)?
            .to_dtype(DType::F32)?
            .mean_all()?
            .to_scalar::<f32>()?;
        progress(&Progress {
            epoch: step / settings.steps_per_epoch.max(1),
            step,
            total_steps: total,
            loss: loss.to_scalar::<f32>()?,
            accuracy: correct,
        });
    }
    if !averages.is_empty() {
        let data = vars_of(&varmap)?;
        for (name, avg) in &averages {
            if let Some(var) = data.get(name) {
                var.set(avg)?;
            }
        }
    }
    if let Some(w) = &whitening {
        w.fold_into(&varmap)?;
    }
    Ok((varmap, model))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_count_weights_draw_the_stream_of_below_ten_and_others_follow_their_weights() {
        let (mut a, mut b) = (SplitMix64::new(9), SplitMix64::new(9));
        for _ in 0..1000 {
            assert_eq!(draw_count(&[1; 10], &mut a), 1 + b.below(10));
        }
        let weights = [3, 3, 3, 1, 1, 1, 0, 1, 1, 1];
        let mut seen = [0usize; 10];
        let mut rng = SplitMix64::new(4);
        for _ in 0..15_000 {
            seen[draw_count(&weights, &mut rng) - 1] += 1;
        }
        assert_eq!(seen[6], 0, "a zero weight is never drawn");
        for (k, &w) in weights.iter().enumerate() {
            let want = 15_000.0 * f64::from(w) / 15.0;
            assert!(
                (seen[k] as f64 - want).abs() < 0.1 * want + 1.0,
                "{k}: {seen:?}"
            );
        }
        assert_eq!(draw_count(&[0; 10], &mut rng), 1);
        // Weights whose sum overflows 32 bits.
        let huge = [u32::MAX, 0, 0, 0, 0, 0, 0, 0, 0, u32::MAX];
        let counts: Vec<usize> = (0..100).map(|_| draw_count(&huge, &mut rng)).collect();
        assert!(counts.iter().all(|&c| c == 1 || c == 10) && counts.contains(&10));
    }

    #[test]
    fn smoothed_cross_entropy_is_the_plain_one_at_zero_and_matches_a_hand_computation() {
        let rows = [[1.0f32, 2.0, 3.0], [0.0, 0.0, 5.0]];
        let labels = [2u32, 0];
        let logits = Tensor::from_vec(rows.concat(), (2, 3), &Device::Cpu).expect("logits");
        let targets = Tensor::from_vec(labels.to_vec(), 2, &Device::Cpu).expect("targets");
        let value = |eps: f64| -> f32 {
            smoothed_cross_entropy(&logits, &targets, eps)
                .and_then(|t| Ok(t.to_scalar::<f32>()?))
                .expect("loss")
        };
        let plain = candle_nn::loss::cross_entropy(&logits, &targets)
            .and_then(|t| t.to_scalar::<f32>())
            .expect("plain");
        assert_eq!(value(0.0), plain);
        let eps = 0.1f64;
        let mut want = 0.0f64;
        for (row, &label) in rows.iter().zip(&labels) {
            let z: f64 = row.iter().map(|&l| f64::from(l).exp()).sum();
            let neg_log_p: Vec<f64> = row.iter().map(|&l| z.ln() - f64::from(l)).collect();
            let uniform = neg_log_p.iter().sum::<f64>() / neg_log_p.len() as f64;
            want += (1.0 - eps) * neg_log_p[label as usize] + eps * uniform;
        }
        want /= rows.len() as f64;
        let got = value(eps);
        assert!((f64::from(got) - want).abs() < 1e-5, "{got} vs {want}");
        assert!((got - plain).abs() > 1e-3, "smoothing changes the loss");
    }
}
