//! Key-strip fitting (equations 4–6): a guide P is approximated by the blendshapes of its basis,
//! `P ≈ root + t Σ_k α_k d_k + s (B − root)` with `d_k = c_k − B`, solved with argmin's L-BFGS.
//!
//! Constraints by reparametrisation, not projection: `α = softmax(β)` lies on the simplex exactly
//! (α ∈ [0, 1], Σα = 1), `t = exp(τ)` and `s = exp(ς)` are positive. The problem is then smooth and
//! unconstrained, which is what L-BFGS with a Moré–Thuente line search handles well; a projection
//! would make the objective non-smooth at the bounds and break the curvature pairs L-BFGS relies on.
//!
//! One deliberate change from the paper: the model is written relative to the strip's root (shared
//! by every model of a style), so the scale `s` stretches the strip about its root instead of about
//! the head centre, and the blended strip stays rooted on the scalp.

use crate::strip::{Axis, N_SAMPLES};
use argmin::core::{CostFunction, Error as ArgminError, Executor, Gradient, State};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use glam::Vec3;

/// Blending coefficients of one basis.
#[derive(Debug, Clone, PartialEq)]
pub struct Coefficients {
    /// Scale of the blended displacement.
    pub t: f32,
    /// Blend weights over the style's models (on the simplex).
    pub alpha: Vec<f32>,
    /// Scale of the mean shape about the root.
    pub s: f32,
}

impl Coefficients {
    /// The coefficients that reproduce model `model` exactly: t = s = 1, α one-hot.
    pub fn of_model(n_models: usize, model: usize) -> Self {
        let mut alpha = vec![0.0; n_models];
        if let Some(a) = alpha.get_mut(model) {
            *a = 1.0;
        }
        Self {
            t: 1.0,
            alpha,
            s: 1.0,
        }
    }
}

/// Solver settings; fixed so that results are reproducible.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitConfig {
    /// L-BFGS iterations (a hard cap; the solver may stop earlier on the tolerances).
    pub max_iters: u64,
    /// L-BFGS history length.
    pub memory: usize,
    /// Gradient-norm tolerance.
    pub tol_grad: f64,
    /// Relative cost-change tolerance.
    pub tol_cost: f64,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            max_iters: 40,
            memory: 7,
            tol_grad: 1e-7,
            tol_cost: 1e-10,
        }
    }
}

/// Blends the models of one basis with coefficients: `root + t(Σ α_k c_k − B) + s(B − root)`.
pub fn blend(models: &[&Axis], mean: &Axis, root: Vec3, c: &Coefficients) -> Axis {
    // Flat f32 views of the axes: the weighted sum then vectorises.
    let mut mix = [0.0f32; 3 * N_SAMPLES];
    for (m, &a) in models.iter().zip(&c.alpha) {
        // Weights below 1e-6 change no sample by more than a micron: skip the model.
        if a < 1e-6 {
            continue;
        }
        let flat: &[f32; 3 * N_SAMPLES] = bytemuck::cast_ref(*m);
        for (x, y) in mix.iter_mut().zip(flat) {
            *x += a * y;
        }
    }
    let mixed: &[Vec3; N_SAMPLES] = bytemuck::cast_ref(&mix);
    let mut out = [root; N_SAMPLES];
    for k in 1..N_SAMPLES {
        out[k] = root + (mixed[k] - mean[k]) * c.t + (mean[k] - root) * c.s;
    }
    out
}

struct Problem<'a> {
    target: Vec<[f64; 3]>,
    displacements: Vec<Vec<[f64; 3]>>,
    mean_rel: Vec<[f64; 3]>,
    _guide: &'a Axis,
}

impl Problem<'_> {
    fn unpack(&self, x: &[f64]) -> (f64, Vec<f64>, f64) {
        let m = self.displacements.len();
        let t = x[0].clamp(-20.0, 20.0).exp();
        let s = x[m + 1].clamp(-20.0, 20.0).exp();
        let beta = &x[1..=m];
        let max = beta.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let e: Vec<f64> = beta.iter().map(|b| (b - max).exp()).collect();
        let sum: f64 = e.iter().sum();
        (t, e.into_iter().map(|v| v / sum).collect(), s)
    }

    /// Residual r_k = target_k − t Σ α d_k − s B'_k, and the blended displacement A_k = Σ α d_k
    /// (fixed-size: no allocation in the solver's inner loop).
    fn residual(
        &self,
        t: f64,
        alpha: &[f64],
        s: f64,
    ) -> ([[f64; 3]; FIT_SAMPLES], [[f64; 3]; FIT_SAMPLES]) {
        let mut r = [[0.0; 3]; FIT_SAMPLES];
        let mut a = [[0.0; 3]; FIT_SAMPLES];
        for (d, w) in self.displacements.iter().zip(alpha) {
            for k in 0..FIT_SAMPLES {
                for c in 0..3 {
                    a[k][c] += w * d[k][c];
                }
            }
        }
        for k in 0..FIT_SAMPLES {
            for c in 0..3 {
                r[k][c] = self.target[k][c] - t * a[k][c] - s * self.mean_rel[k][c];
            }
        }
        (r, a)
    }
}

/// Samples that enter the fit: all but the (fixed) root.
const FIT_SAMPLES: usize = N_SAMPLES - 1;

impl CostFunction for Problem<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, x: &Vec<f64>) -> Result<f64, ArgminError> {
        let (t, alpha, s) = self.unpack(x);
        let (r, _) = self.residual(t, &alpha, s);
        Ok(r.iter().flatten().map(|v| v * v).sum())
    }
}

impl Gradient for Problem<'_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, x: &Vec<f64>) -> Result<Vec<f64>, ArgminError> {
        let m = self.displacements.len();
        let (t, alpha, s) = self.unpack(x);
        let (r, a) = self.residual(t, &alpha, s);
        let dot = |u: &[[f64; 3]], v: &[[f64; 3]]| -> f64 {
            u.iter()
                .zip(v)
                .map(|(p, q)| p[0] * q[0] + p[1] * q[1] + p[2] * q[2])
                .sum()
        };
        let df_dt = -2.0 * dot(&r, &a);
        let df_ds = -2.0 * dot(&r, &self.mean_rel);
        let df_dalpha: Vec<f64> = self
            .displacements
            .iter()
            .map(|d| -2.0 * t * dot(&r, d))
            .collect();
        let weighted: f64 = df_dalpha.iter().zip(&alpha).map(|(g, w)| g * w).sum();
        let mut g = vec![0.0; m + 2];
        g[0] = df_dt * t;
        for j in 0..m {
            g[j + 1] = alpha[j] * (df_dalpha[j] - weighted);
        }
        g[m + 1] = df_ds * s;
        Ok(g)
    }
}

/// Fits one guide to one basis. `models[k]` is the basis strip in model k, `mean` their mean, `root`
/// their shared root; the solver starts near model `start_model` (the closest match).
pub fn fit_key_strip(
    guide: &Axis,
    models: &[&Axis],
    mean: &Axis,
    root: Vec3,
    start_model: usize,
    config: &FitConfig,
) -> Coefficients {
    let n_models = models.len();
    let fallback = Coefficients::of_model(n_models, 0);
    if n_models == 0 {
        return fallback;
    }
    let to64 = |v: Vec3| [f64::from(v.x), f64::from(v.y), f64::from(v.z)];
    // The root sample is fixed by construction; fit the other samples.
    let problem = Problem {
        target: (1..N_SAMPLES).map(|k| to64(guide[k] - root)).collect(),
        displacements: models
            .iter()
            .map(|m| (1..N_SAMPLES).map(|k| to64(m[k] - mean[k])).collect())
            .collect(),
        mean_rel: (1..N_SAMPLES).map(|k| to64(mean[k] - root)).collect(),
        _guide: guide,
    };
    // Start near the matched model (its weight e² times the others'), at unit scales: usually close
    // to the optimum, while every other model stays reachable.
    let mut init = vec![0.0f64; n_models + 2];
    if let Some(b) = init.get_mut(1 + start_model.min(n_models - 1)) {
        *b = 2.0;
    }
    let Ok(solver) = LBFGS::new(MoreThuenteLineSearch::new(), config.memory)
        .with_tolerance_grad(config.tol_grad)
        .and_then(|s| s.with_tolerance_cost(config.tol_cost))
    else {
        return fallback;
    };
    let result = Executor::new(problem, solver)
        .configure(|state| state.param(init).max_iters(config.max_iters))
        .timer(false)
        .run();
    match result {
        Ok(res) => {
            let state = res.state();
            let best = state.get_best_param().or(state.get_param());
            match best {
                Some(x) if x.iter().all(|v| v.is_finite()) => {
                    let (t, alpha, s) = res
                        .problem
                        .problem
                        .as_ref()
                        .map(|p| p.unpack(x))
                        .unwrap_or((1.0, vec![], 1.0));
                    if alpha.len() != n_models {
                        return fallback;
                    }
                    Coefficients {
                        t: t as f32,
                        alpha: alpha.into_iter().map(|a| a as f32).collect(),
                        s: s as f32,
                    }
                }
                _ => fallback,
            }
        }
        Err(_) => fallback,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bent(k_bend: f32, length: f32) -> Axis {
        std::array::from_fn(|i| {
            let u = i as f32 / (N_SAMPLES - 1) as f32;
            Vec3::new(k_bend * u * u, -length * u, 0.2 * u)
        })
    }

    #[test]
    fn recovers_a_blend_of_the_models() {
        let models: Vec<Axis> = (0..5)
            .map(|k| bent(0.2 * k as f32, 1.0 + 0.1 * k as f32))
            .collect();
        let refs: Vec<&Axis> = models.iter().collect();
        let mean: Axis = std::array::from_fn(|i| {
            models.iter().map(|m| m[i]).fold(Vec3::ZERO, |a, b| a + b) / 5.0
        });
        let truth = Coefficients {
            t: 1.0,
            alpha: vec![0.0, 0.25, 0.75, 0.0, 0.0],
            s: 1.0,
        };
        let target = blend(&refs, &mean, Vec3::ZERO, &truth);
        let fit = fit_key_strip(&target, &refs, &mean, Vec3::ZERO, 0, &FitConfig::default());
        let fitted = blend(&refs, &mean, Vec3::ZERO, &fit);
        let err: f32 = (0..N_SAMPLES)
            .map(|k| fitted[k].distance(target[k]))
            .sum::<f32>()
            / N_SAMPLES as f32;
        assert!(err < 2e-3, "mean error {err}, {fit:?}");
        assert!((fit.alpha.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        assert!(fit.alpha.iter().all(|a| (0.0..=1.0).contains(a)));
        assert!(fit.t > 0.0 && fit.s > 0.0);
        // Deterministic.
        assert_eq!(
            fit,
            fit_key_strip(&target, &refs, &mean, Vec3::ZERO, 0, &FitConfig::default())
        );
        // The base model's coefficients reproduce it.
        let base = blend(&refs, &mean, Vec3::ZERO, &Coefficients::of_model(5, 0));
        for k in 0..N_SAMPLES {
            assert!(base[k].distance(models[0][k]) < 1e-5);
        }
    }
}
