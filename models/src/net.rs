//! The strip-pair network of the paper's Figure 8: every pair of input strips (2 × 30 samples × 3
//! coordinates = 180 values) through two shared fully connected layers, max-pooled over the pairs
//! into a global feature, then two fully connected layers to one logit per style. candle's shape:
//! [`Config`] (serde) + [`Model::new`]`(&cfg, vb)` + [`Model::forward`]; tensor names
//! (`pair.fc1`, `pair.fc2`, `head.fc1`, `head.fc2`, each `.weight`/`.bias`) are the names in the
//! weights file.

use crate::kernel;
use candle_core::{Module, Result, Tensor};
use candle_nn::{Linear, VarBuilder, linear};
use hairbrush_core::strip::N_SAMPLES;
use serde::{Deserialize, Serialize};

/// Values per input pair.
pub const PAIR_INPUT: usize = 2 * N_SAMPLES * 3;

/// The pairs of `n` strips the network sees: every `(i, j)` with `i < j`, or a single strip with
/// itself.
fn strip_pairs(n: usize) -> Vec<(u32, u32)> {
    if n == 1 {
        vec![(0, 0)]
    } else {
        (0..n as u32)
            .flat_map(|i| (i + 1..n as u32).map(move |j| (i, j)))
            .collect()
    }
}

/// Network settings, and the styles its outputs stand for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// Width of the two shared pair layers.
    pub pair_hidden: usize,
    /// Width of the hidden layer after pooling.
    pub head_hidden: usize,
    /// Style ids, in output order (scalp, beard and eyebrow styles in one network).
    pub style_ids: Vec<String>,
}

impl Config {
    /// The paper-sized network for `style_ids`.
    pub fn paper(style_ids: Vec<String>) -> Self {
        Self {
            pair_hidden: 256,
            head_hidden: 128,
            style_ids,
        }
    }

    /// Number of outputs.
    pub fn n_styles(&self) -> usize {
        self.style_ids.len()
    }
}

/// The network.
#[derive(Debug, Clone)]
pub struct Model {
    pair_fc1: Linear,
    pair_fc2: Linear,
    head_fc1: Linear,
    head_fc2: Linear,
}

impl Model {
    /// The layers, with weights from `vb`.
    pub fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        let pair = vb.pp("pair");
        let head = vb.pp("head");
        Ok(Self {
            pair_fc1: linear(PAIR_INPUT, cfg.pair_hidden, pair.pp("fc1"))?,
            pair_fc2: linear(cfg.pair_hidden, cfg.pair_hidden, pair.pp("fc2"))?,
            head_fc1: linear(cfg.pair_hidden, cfg.head_hidden, head.pp("fc1"))?,
            head_fc2: linear(cfg.head_hidden, cfg.n_styles(), head.pp("fc2"))?,
        })
    }

    /// Logits (1, n_styles) for `strips` of shape (n, 90) in canonical order — the same network as
    /// [`Model::forward`] on their pairs, cheaper: the first layer is linear in each half of a pair,
    /// so it is applied once per strip (`W₁ = [A B]`, `A·sᵢ + B·sⱼ + b`) and only summed per pair.
    pub fn forward_strips(&self, strips: &Tensor) -> Result<Tensor> {
        let (n, width) = strips.dims2()?;
        self.forward_strip_batch(&strips.reshape((1, n, width))?)
    }

    /// Logits (batch, n_styles) for `strips` of shape (batch, n, 90), each query's strips in
    /// canonical order: [`Model::forward_strips`] of a whole batch (what training runs).
    pub fn forward_strip_batch(&self, strips: &Tensor) -> Result<Tensor> {
        let (batch, n, width) = strips.dims3()?;
        let half = PAIR_INPUT / 2;
        let flat = strips.reshape((batch * n, width))?;
        let w1 = self.pair_fc1.weight();
        let first = flat.matmul(&w1.narrow(1, 0, half)?.t()?)?;
        let second = flat.matmul(&w1.narrow(1, half, half)?.t()?)?;
        let pairs = strip_pairs(n);
        let n_pairs = pairs.len();
        let (left, right): (Vec<u32>, Vec<u32>) = (0..batch as u32)
            .flat_map(|b| {
                pairs
                    .iter()
                    .map(move |&(i, j)| (b * n as u32 + i, b * n as u32 + j))
            })
            .unzip();
        let device = strips.device();
        let left = Tensor::from_vec(left, batch * n_pairs, device)?;
        let right = Tensor::from_vec(right, batch * n_pairs, device)?;
        let mut x = (first.index_select(&left, 0)? + second.index_select(&right, 0)?)?;
        if let Some(b) = self.pair_fc1.bias() {
            x = x.broadcast_add(b)?;
        }
        let x = self.pair_fc2.forward(&x.relu()?)?.relu()?;
        let hidden = x.dim(1)?;
        let pooled = x.reshape((batch, n_pairs, hidden))?.max(1)?;
        let x = self.head_fc1.forward(&pooled)?.relu()?;
        self.head_fc2.forward(&x)
    }

    /// The layers laid out for one prediction at a time ([`Prepared`]).
    pub fn prepared(&self) -> Result<Prepared> {
        let flat = |t: Tensor| -> Result<Vec<f32>> { t.flatten_all()?.to_vec1::<f32>() };
        let transposed = |l: &Linear| flat(l.weight().t()?.contiguous()?);
        let bias = |l: &Linear| -> Result<Vec<f32>> {
            match l.bias() {
                Some(b) => b.to_vec1::<f32>(),
                None => Ok(vec![0.0; l.weight().dim(0)?]),
            }
        };
        let w1 = self.pair_fc1.weight();
        let half = PAIR_INPUT / 2;
        let first = Tensor::cat(&[w1.narrow(1, 0, half)?, w1.narrow(1, half, half)?], 0)?;
        Ok(Prepared {
            first: flat(first.t()?.contiguous()?)?,
            b1: bias(&self.pair_fc1)?,
            w2: transposed(&self.pair_fc2)?,
            b2: bias(&self.pair_fc2)?,
            w3: transposed(&self.head_fc1)?,
            b3: bias(&self.head_fc1)?,
            w4: transposed(&self.head_fc2)?,
            b4: bias(&self.head_fc2)?,
        })
    }

    /// `pairs` of shape (batch, n_pairs, 180) → logits (batch, n_styles).
    pub fn forward(&self, pairs: &Tensor) -> Result<Tensor> {
        let (batch, n_pairs, width) = pairs.dims3()?;
        let x = pairs.reshape((batch * n_pairs, width))?;
        let x = self.pair_fc1.forward(&x)?.relu()?;
        let x = self.pair_fc2.forward(&x)?.relu()?;
        let hidden = x.dim(1)?;
        let pooled = x.reshape((batch, n_pairs, hidden))?.max(1)?;
        let x = self.head_fc1.forward(&pooled)?.relu()?;
        self.head_fc2.forward(&x)
    }
}

/// The network's weights transposed into contiguous (input × output) matrices, for inference: the
/// same network as [`Model::forward_strips`], its products through [`crate::kernel`] — one
/// summation order on every CPU, so a prediction's bits (and the style it ranks first) do not
/// depend on the machine — and everything between them (the pair sums, biases, ReLUs and the max
/// over pairs) on plain slices. Built once when a network is loaded.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// Both halves of the first layer side by side: (90, 2 × pair_hidden).
    first: Vec<f32>,
    b1: Vec<f32>,
    /// (pair_hidden in × pair_hidden out).
    w2: Vec<f32>,
    b2: Vec<f32>,
    /// (pair_hidden × head_hidden).
    w3: Vec<f32>,
    b3: Vec<f32>,
    /// (head_hidden × n_styles).
    w4: Vec<f32>,
    b4: Vec<f32>,
}

impl Prepared {
    /// Logits (1, n_styles) for `strips` of shape (n, 90) in canonical order.
    pub fn forward_strips(&self, strips: &Tensor) -> Result<Tensor> {
        let logits = self.logits(strips)?;
        let n = logits.len();
        Tensor::from_vec(logits, (1, n), strips.device())
    }

    /// The logits of [`Prepared::forward_strips`], as a vector.
    pub fn logits(&self, strips: &Tensor) -> Result<Vec<f32>> {
        let (_, width) = strips.dims2()?;
        if width != PAIR_INPUT / 2 {
            candle_core::bail!("a strip has {} values, not {width}", PAIR_INPUT / 2);
        }
        self.logits_of(&strips.flatten_all()?.to_vec1::<f32>()?)
    }

    /// The logits for `strips`: n rows of 90 values (the strips in canonical order), row-major.
    pub fn logits_of(&self, strips: &[f32]) -> Result<Vec<f32>> {
        self.logits_on(kernel::Path::best(), strips)
    }

    /// [`Prepared::logits_of`] with the products on a given kernel path (every path gives the
    /// same bits; this lets tests and benchmarks compare them).
    pub fn logits_on(&self, path: kernel::Path, strips: &[f32]) -> Result<Vec<f32>> {
        let width = PAIR_INPUT / 2;
        let n = strips.len() / width;
        if n == 0 || strips.len() != n * width {
            candle_core::bail!(
                "a prediction needs whole strips of {width} values, at least one (got {} values)",
                strips.len()
            );
        }
        let hidden = self.b1.len();
        // Row i is strip i through both halves of the layer: [A·sᵢ | B·sᵢ].
        let halves = kernel::matmul_with(path, strips, n, &self.first, 2 * hidden);
        let pairs = strip_pairs(n);
        let mut x = Vec::with_capacity(pairs.len() * hidden);
        for &(i, j) in &pairs {
            let a = &halves[2 * hidden * i as usize..][..hidden];
            let b = &halves[2 * hidden * j as usize + hidden..][..hidden];
            x.extend(
                a.iter()
                    .zip(b)
                    .zip(&self.b1)
                    .map(|((a, b), c)| (a + b + c).max(0.0)),
            );
        }
        let second = kernel::matmul_with(path, &x, pairs.len(), &self.w2, hidden);
        // Bias and ReLU commute with the max over pairs (both are monotone per feature).
        let mut pooled = vec![f32::NEG_INFINITY; hidden];
        for row in second.chunks_exact(hidden) {
            for (p, v) in pooled.iter_mut().zip(row) {
                *p = p.max(*v);
            }
        }
        add_bias(&mut pooled, &self.b2, true);
        let mut head = kernel::matmul_with(path, &pooled, 1, &self.w3, self.b3.len());
        add_bias(&mut head, &self.b3, true);
        let mut logits = kernel::matmul_with(path, &head, 1, &self.w4, self.b4.len());
        add_bias(&mut logits, &self.b4, false);
        Ok(logits)
    }
}

/// `v += bias`, then ReLU when `relu`.
fn add_bias(v: &mut [f32], bias: &[f32], relu: bool) {
    for (x, b) in v.iter_mut().zip(bias) {
        *x += b;
        if relu {
            *x = x.max(0.0);
        }
    }
}
