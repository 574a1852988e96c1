//! Input whitening for training: strip inputs are strongly correlated along the strip (30 samples of
//! one smooth curve), so plain coordinates leave the first layer badly conditioned and the fine
//! shape that tells similar styles apart buried under the big directions (where on the head). The
//! training network sees `M·(s − μ)` instead of `s` (ZCA whitening of the training strips, with a
//! floor on the variances so that hand jitter is not blown up), and at the end the map is folded
//! into the first layer: `A·M·(s − μ) = (A·M)·s − A·M·μ`. The weights file then holds the paper's
//! network on plain inputs, exactly the shape of [`crate::net::Model`]; whitening is a change of
//! coordinates for the optimiser, not a change of the model.

use crate::error::{ModelError, Result};
use crate::features::StripInput;
use crate::net::PAIR_INPUT;
use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;

/// Values per strip.
const W: usize = PAIR_INPUT / 2;

/// The whitening map `s ↦ M·(s − μ)` of one strip.
#[derive(Debug, Clone, PartialEq)]
pub struct Whitening {
    /// μ (90).
    pub mean: Vec<f32>,
    /// M (90 × 90, row-major).
    pub matrix: Vec<f32>,
}

/// Symmetric eigen-decomposition by cyclic Jacobi rotations (fixed sweep limit, deterministic):
/// eigenvalues and the eigenvectors as the columns of a row-major `n × n` matrix.
fn jacobi_eigen(mut a: Vec<f64>, n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut v = vec![0.0; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    let scale: f64 = a.iter().map(|x| x * x).sum::<f64>().max(f64::MIN_POSITIVE);
    for _sweep in 0..60 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i * n + j] * a[i * n + j])
            .sum();
        if off <= scale * 1e-26 {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq.abs() <= f64::MIN_POSITIVE {
                    continue;
                }
                let theta = (a[q * n + q] - a[p * n + p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let akp = a[k * n + p];
                    let akq = a[k * n + q];
                    a[k * n + p] = c * akp - s * akq;
                    a[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let apk = a[p * n + k];
                    let aqk = a[q * n + k];
                    a[p * n + k] = c * apk - s * aqk;
                    a[q * n + k] = s * apk + c * aqk;
                }
                for k in 0..n {
                    let vkp = v[k * n + p];
                    let vkq = v[k * n + q];
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ((0..n).map(|i| a[i * n + i]).collect(), v)
}

impl Whitening {
    /// ZCA whitening of `strips`: `M = U·diag(1/√(λ + floor))·Uᵀ`, `floor` a variance in the
    /// inputs' units (radius-normalised coordinates, squared).
    pub fn fit(strips: &[StripInput], floor: f64) -> Result<Self> {
        if strips.len() < 2 {
            return Err(ModelError::Input(
                "whitening needs at least two strips".into(),
            ));
        }
        let n = strips.len() as f64;
        let mut mean = vec![0.0f64; W];
        for s in strips {
            for (m, x) in mean.iter_mut().zip(s) {
                *m += f64::from(*x);
            }
        }
        for m in &mut mean {
            *m /= n;
        }
        let mut cov = vec![0.0f64; W * W];
        for s in strips {
            let d: Vec<f64> = s
                .iter()
                .zip(&mean)
                .map(|(x, m)| f64::from(*x) - m)
                .collect();
            for i in 0..W {
                for j in i..W {
                    cov[i * W + j] += d[i] * d[j];
                }
            }
        }
        for i in 0..W {
            for j in i..W {
                let c = cov[i * W + j] / (n - 1.0);
                cov[i * W + j] = c;
                cov[j * W + i] = c;
            }
        }
        let (values, vectors) = jacobi_eigen(cov, W);
        let inv: Vec<f64> = values
            .iter()
            .map(|l| 1.0 / (l.max(0.0) + floor.max(f64::MIN_POSITIVE)).sqrt())
            .collect();
        let mut matrix = vec![0.0f32; W * W];
        for i in 0..W {
            for j in 0..W {
                let m: f64 = (0..W)
                    .map(|k| vectors[i * W + k] * inv[k] * vectors[j * W + k])
                    .sum();
                matrix[i * W + j] = m as f32;
            }
        }
        Ok(Self {
            mean: mean.iter().map(|&m| m as f32).collect(),
            matrix,
        })
    }

    /// `M·(s − μ)` of every strip in `rows` (strips of 90 values, back to back), in place.
    pub fn apply(&self, rows: &mut [f32]) {
        let mut d = [0.0f32; W];
        for strip in rows.chunks_exact_mut(W) {
            for ((d, x), m) in d.iter_mut().zip(strip.iter()).zip(&self.mean) {
                *d = x - m;
            }
            for (out, row) in strip.iter_mut().zip(self.matrix.chunks_exact(W)) {
                *out = row.iter().zip(&d).map(|(a, b)| a * b).sum();
            }
        }
    }

    /// Folds the map into the first layer of a network trained on whitened inputs, so that the
    /// network takes plain strips: each half `A` of `pair.fc1.weight` becomes `A·M` and the bias
    /// `b − (A + B)·M·μ`.
    pub fn fold_into(&self, varmap: &VarMap) -> Result<()> {
        let data = crate::train::vars_of(varmap)?;
        let missing = |name: &str| ModelError::Weights(format!("no {name} to fold whitening into"));
        let weight = data
            .get("pair.fc1.weight")
            .ok_or_else(|| missing("pair.fc1.weight"))?;
        let bias = data
            .get("pair.fc1.bias")
            .ok_or_else(|| missing("pair.fc1.bias"))?;
        let device = Device::Cpu;
        let m = Tensor::from_vec(self.matrix.clone(), (W, W), &device)?;
        let mu = Tensor::from_vec(self.mean.clone(), (W, 1), &device)?;
        let w = weight.as_tensor().to_dtype(DType::F32)?;
        let a = w.narrow(1, 0, W)?.matmul(&m)?;
        let b = w.narrow(1, W, W)?.matmul(&m)?;
        let shift = (a.matmul(&mu)? + b.matmul(&mu)?)?.squeeze(1)?;
        let new_bias = (bias.as_tensor() - shift)?;
        weight.set(&Tensor::cat(&[&a, &b], 1)?)?;
        bias.set(&new_bias)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hairbrush_core::rng::SplitMix64;

    #[test]
    fn jacobi_diagonalises_a_symmetric_matrix() {
        let n = 6;
        let mut rng = SplitMix64::new(3);
        let mut a = vec![0.0f64; n * n];
        for i in 0..n {
            for j in i..n {
                let x = f64::from(rng.range(-1.0, 1.0));
                a[i * n + j] = x;
                a[j * n + i] = x;
            }
        }
        let (values, v) = jacobi_eigen(a.clone(), n);
        // A·v_k = λ_k·v_k for every column k.
        for k in 0..n {
            for i in 0..n {
                let av: f64 = (0..n).map(|j| a[i * n + j] * v[j * n + k]).sum();
                assert!((av - values[k] * v[i * n + k]).abs() < 1e-10, "{av}");
            }
        }
    }

    #[test]
    fn whitened_training_strips_have_unit_covariance_where_they_vary() {
        let mut rng = SplitMix64::new(9);
        // Correlated strips: a random root and direction, samples along a line.
        let strips: Vec<StripInput> = (0..4000)
            .map(|_| {
                let root = [rng.normal(), rng.normal(), rng.normal()];
                let dir = [rng.normal(), rng.normal(), rng.normal()];
                let mut s = [0.0f32; W];
                for k in 0..W / 3 {
                    for c in 0..3 {
                        s[3 * k + c] = root[c] + dir[c] * 0.1 * k as f32 + 0.01 * rng.normal();
                    }
                }
                s
            })
            .collect();
        let w = Whitening::fit(&strips, 1e-6).expect("fits");
        let mut rows: Vec<f32> = strips.iter().flatten().copied().collect();
        w.apply(&mut rows);
        // The variance of the first coordinate (a root coordinate, plus noise) is about 1.
        let n = strips.len() as f32;
        let var: f32 = rows.chunks_exact(W).map(|s| s[0] * s[0]).sum::<f32>() / n;
        assert!((var - 1.0).abs() < 0.05, "variance {var}");
    }

    #[test]
    fn folding_the_whitening_gives_the_same_network_on_plain_inputs() {
        let config = crate::net::Config {
            pair_hidden: 16,
            head_hidden: 8,
            style_ids: (0..5).map(|i| format!("s{i}")).collect(),
        };
        let (varmap, model) = crate::train::init(&config, 4).expect("init");
        let mut rng = SplitMix64::new(12);
        let strips: Vec<StripInput> = (0..500)
            .map(|_| std::array::from_fn(|k| (k as f32 * 0.01 + 0.3) * rng.normal() + 0.5))
            .collect();
        let w = Whitening::fit(&strips, 1e-4).expect("fits");
        let plain: Vec<f32> = strips[..4].iter().flatten().copied().collect();
        let mut white = plain.clone();
        w.apply(&mut white);
        let run = |rows: Vec<f32>| {
            let t = Tensor::from_vec(rows, (4, W), &Device::Cpu).expect("tensor");
            model
                .forward_strips(&t)
                .and_then(|l| l.flatten_all())
                .and_then(|l| l.to_vec1::<f32>())
                .expect("forward")
        };
        let before = run(white);
        // Before the fold the network on plain inputs is another function (so the check below is
        // not trivially true).
        let unfolded = run(plain.clone());
        let gap = before
            .iter()
            .zip(&unfolded)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(gap > 1e-2, "whitening changed nothing: {gap}");
        w.fold_into(&varmap).expect("folds");
        let after = run(plain);
        for (a, b) in before.iter().zip(&after) {
            assert!((a - b).abs() < 1e-3 * (1.0 + a.abs()), "{a} vs {b}");
        }
    }
}
