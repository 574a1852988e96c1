//! Key-strip fitting (equations 4–6): a guide P is approximated by the blendshapes of its basis,
//! `P ≈ root + t Σ_k α_k d_k + s (B − root)` with `d_k = c_k − B`, solved with argmin's L-BFGS.
//!
//! Constraints by reparametrisation, not projection: `α = softmax(β)` lies on the simplex exactly
//! (α ∈ [0, 1], Σα = 1); `t` and `s` are positive and bounded ([`T_RANGE`], [`S_RANGE`]) through
//! scaled sigmoids. The problem is then smooth and
//! unconstrained, which is what L-BFGS with a Moré–Thuente line search handles well; a projection
//! would make the objective non-smooth at the bounds and break the curvature pairs L-BFGS relies on.
//!
//! One deliberate change from the paper: the model is written relative to the strip's root (shared
//! by every model of a style), so the scale `s` stretches the strip about its root instead of about
//! the head centre, and the blended strip stays rooted on the scalp.

use super::params::{self, Params};
use crate::strip::{Axis, N_SAMPLES};
use argmin::core::{CostFunction, Error as ArgminError, Executor, Gradient, State};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use argmin_math::{
    ArgminAdd, ArgminDot, ArgminL1Norm, ArgminL2Norm, ArgminMinMax, ArgminMul, ArgminSignum,
    ArgminSub, ArgminZeroLike,
};
use glam::Vec3;
use std::cell::RefCell;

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
    /// L-BFGS iterations (a hard cap; the solver may stop earlier on the tolerances). 20: the
    /// guide's fit has converged by then (its mean distance after blending and deformation within
    /// 0.0001 radii of 40, 80 or 200 iterations on the bench's guides), and what more iterations move
    /// is the blend weights along the objective's flat valley — the strips propagated from them
    /// differ between 40 and 80 iterations as much as between 20 and 40.
    pub max_iters: u64,
    /// L-BFGS history length.
    pub memory: usize,
    /// Gradient-norm tolerance.
    pub tol_grad: f64,
    /// Relative cost-change tolerance.
    pub tol_cost: f64,
    /// Solver vectors on the stack ([`Params`]) when the fit has few enough values; `false` always
    /// uses argmin's `Vec<f64>`. The same fit bit for bit either way: this only exists to compare
    /// the two (`cargo bench -p hairbrush-core --bench pipeline -- key_strip_fit`).
    pub stack_vectors: bool,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            max_iters: 20,
            memory: 7,
            tol_grad: 1e-7,
            tol_cost: 1e-10,
            stack_vectors: true,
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
    let flat_mean: &[f32; 3 * N_SAMPLES] = bytemuck::cast_ref(mean);
    for (m, mu) in mix.iter_mut().zip(flat_mean) {
        *m -= mu;
    }
    place(root, mean, &mix, c)
}

/// `root + deviation · t + (mean − root) · s` per coordinate, the last step of a blend, with the
/// deviation `Σ α_k c_k − B` of the blended models from the mean shape given flat. On flat views
/// (`out` starts as the root repeated); the root sample is computed with the others (one loop over
/// the whole array vectorises) and then set back to the root, its value by construction.
#[inline(always)]
pub(crate) fn place(
    root: Vec3,
    mean: &Axis,
    deviation: &[f32; 3 * N_SAMPLES],
    c: &Coefficients,
) -> Axis {
    let mut out = [root; N_SAMPLES];
    let flat: &mut [f32; 3 * N_SAMPLES] = bytemuck::cast_mut(&mut out);
    let mean: &[f32; 3 * N_SAMPLES] = bytemuck::cast_ref(mean);
    for ((o, d), mu) in flat.iter_mut().zip(deviation).zip(mean) {
        let r = *o;
        *o = r + d * c.t + (mu - r) * c.s;
    }
    out[0] = root;
    out
}

/// Range of the displacement scale t. The paper keeps α in [0, 1] "to avoid unstable
/// extrapolations"; an unbounded t would bring them back (a guide unlike every model drives t to 8 or
/// more, and propagation spreads that to every strip), so t is bounded too, and what blending cannot
/// reach is left to the deformation step, as the paper intends.
pub const T_RANGE: (f64, f64) = (0.0, 2.0);
/// Range of the mean-shape scale s about the root.
pub const S_RANGE: (f64, f64) = (0.6, 1.5);

/// `lo + (hi − lo)·sigmoid(x)` and its derivative: a smooth map of the real line onto the range.
fn bounded(x: f64, (lo, hi): (f64, f64)) -> (f64, f64) {
    let sig = 1.0 / (1.0 + (-x.clamp(-40.0, 40.0)).exp());
    (lo + (hi - lo) * sig, (hi - lo) * sig * (1.0 - sig))
}

/// The parameter that `bounded` maps to `value` (inside the range).
fn unbounded(value: f64, (lo, hi): (f64, f64)) -> f64 {
    let sig = ((value - lo) / (hi - lo)).clamp(1e-6, 1.0 - 1e-6);
    (sig / (1.0 - sig)).ln()
}

/// The least-squares objective of equation 6 in closed form. With `P'` the guide and `B'` the mean
/// relative to the root and `d_k` the displacements, the residual `r = P' − t Σ α_k d_k − s B'` gives
///
/// `f = |P'|² − 2t αᵀg − 2s p + t² αᵀGα + 2ts αᵀh + s² q`
///
/// with the Gram matrix `G_kl = ⟨d_k, d_l⟩`, `g_k = ⟨P', d_k⟩`, `h_k = ⟨d_k, B'⟩`, `p = ⟨P', B'⟩` and
/// `q = |B'|²`, all computed once per fit: each solver evaluation is then O(models²) instead of
/// O(samples × models).
///
/// The line search asks for the cost and then the gradient at each point it tries, and L-BFGS asks
/// for the gradient at the point it accepts once more: both come from one evaluation, kept for the
/// last point (the same operations as apart, so the same bits).
///
/// `P` is the solver's vector type: [`Params`] on the stack, or `Vec<f64>` for fits with more
/// values than it holds (the same operations, so the same bits).
struct Problem<P> {
    gram: Vec<Vec<f64>>,
    g: Vec<f64>,
    h: Vec<f64>,
    c0: f64,
    p: f64,
    q: f64,
    last: RefCell<Option<Evaluation<P>>>,
}

/// The cost and gradient at one point.
struct Evaluation<P> {
    x: P,
    cost: f64,
    gradient: P,
}

/// What a fit needs of the solver's vector type besides argmin's arithmetic.
trait FitVector: Clone + AsRef<[f64]> + AsMut<[f64]> {
    /// `len` zeros; `None` when the type cannot hold that many.
    fn zeros(len: usize) -> Option<Self>;

    /// The vector of these values.
    fn from_values(v: &[f64]) -> Option<Self> {
        let mut out = Self::zeros(v.len())?;
        out.as_mut().copy_from_slice(v);
        Some(out)
    }
}

impl FitVector for Vec<f64> {
    fn zeros(len: usize) -> Option<Self> {
        Some(vec![0.0; len])
    }
}

impl FitVector for Params {
    fn zeros(len: usize) -> Option<Self> {
        Params::zeros(len)
    }
}

impl<P: FitVector> Problem<P> {
    fn new(target: &[[f64; 3]], displacements: &[Vec<[f64; 3]>], mean_rel: &[[f64; 3]]) -> Self {
        let dot = |u: &[[f64; 3]], v: &[[f64; 3]]| -> f64 {
            u.iter()
                .zip(v)
                .map(|(a, b)| a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
                .sum()
        };
        Self {
            gram: displacements
                .iter()
                .map(|dk| displacements.iter().map(|dl| dot(dk, dl)).collect())
                .collect(),
            g: displacements.iter().map(|d| dot(target, d)).collect(),
            h: displacements.iter().map(|d| dot(d, mean_rel)).collect(),
            c0: dot(target, target),
            p: dot(target, mean_rel),
            q: dot(mean_rel, mean_rel),
            last: RefCell::new(None),
        }
    }

    /// The cost and the gradient at `x`, from the last evaluation when it was at `x` (bit for bit).
    fn evaluate<R>(&self, x: &P, pick: impl FnOnce(&Evaluation<P>) -> R) -> Result<R, ArgminError> {
        let mut last = self.last.borrow_mut();
        let values = x.as_ref();
        let same = |e: &&Evaluation<P>| {
            let held = e.x.as_ref();
            held.len() == values.len()
                && held
                    .iter()
                    .zip(values)
                    .all(|(a, b)| a.to_bits() == b.to_bits())
        };
        if let Some(e) = last.as_ref().filter(same) {
            return Ok(pick(e));
        }
        let mut gradient = P::zeros(values.len())
            .ok_or_else(|| ArgminError::msg("too many parameters for the vector type"))?;
        let cost = self.cost_and_gradient(values, gradient.as_mut());
        Ok(pick(last.insert(Evaluation {
            x: x.clone(),
            cost,
            gradient,
        })))
    }

    /// Equation 6's cost (clamped at zero: rounding can take a perfect fit a hair below it) and its
    /// gradient in the solver's parameters.
    /// The gradient is written to `grad` (m + 2 values).
    fn cost_and_gradient(&self, x: &[f64], grad: &mut [f64]) -> f64 {
        let m = self.g.len();
        let f = with_scratch(m, |alpha, g_alpha, df_dalpha| {
            let (t, s) = self.unpack_into(x, alpha);
            let (ag, ah, aga) = self.terms(alpha, g_alpha);
            let df_dt = -2.0 * ag + 2.0 * t * aga + 2.0 * s * ah;
            let df_ds = -2.0 * self.p + 2.0 * t * ah + 2.0 * s * self.q;
            for (k, out) in df_dalpha.iter_mut().enumerate() {
                *out = -2.0 * t * self.g[k] + 2.0 * t * t * g_alpha[k] + 2.0 * t * s * self.h[k];
            }
            let weighted: f64 = df_dalpha.iter().zip(alpha.iter()).map(|(g, w)| g * w).sum();
            grad[0] = df_dt * bounded(x[0], T_RANGE).1;
            for j in 0..m {
                grad[j + 1] = alpha[j] * (df_dalpha[j] - weighted);
            }
            grad[m + 1] = df_ds * bounded(x[m + 1], S_RANGE).1;
            self.c0 - 2.0 * t * ag - 2.0 * s * self.p
                + t * t * aga
                + 2.0 * t * s * ah
                + s * s * self.q
        });
        f.max(0.0)
    }

    fn unpack(&self, x: &[f64]) -> (f64, Vec<f64>, f64) {
        let mut alpha = vec![0.0; self.g.len()];
        let (t, s) = self.unpack_into(x, &mut alpha);
        (t, alpha, s)
    }

    /// `(t, s)`, with the blend weights α (the softmax of the middle parameters) written to `alpha`.
    fn unpack_into(&self, x: &[f64], alpha: &mut [f64]) -> (f64, f64) {
        let m = self.g.len();
        let t = bounded(x[0], T_RANGE).0;
        let s = bounded(x[m + 1], S_RANGE).0;
        let beta = &x[1..=m];
        let max = beta.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        for (a, b) in alpha.iter_mut().zip(beta) {
            *a = (b - max).exp();
        }
        let sum: f64 = alpha.iter().sum();
        for a in alpha.iter_mut() {
            *a /= sum;
        }
        (t, s)
    }

    /// `(αᵀg, αᵀh, αᵀGα)`, with `Gα` written to `g_alpha`.
    fn terms(&self, alpha: &[f64], g_alpha: &mut [f64]) -> (f64, f64, f64) {
        let ag: f64 = alpha.iter().zip(&self.g).map(|(a, b)| a * b).sum();
        let ah: f64 = alpha.iter().zip(&self.h).map(|(a, b)| a * b).sum();
        for (out, row) in g_alpha.iter_mut().zip(&self.gram) {
            *out = row.iter().zip(alpha).map(|(a, b)| a * b).sum();
        }
        let aga: f64 = alpha.iter().zip(g_alpha.iter()).map(|(a, b)| a * b).sum();
        (ag, ah, aga)
    }
}

/// Runs `f` on three zeroed scratch slices of `m` values: on the stack for the usual model counts
/// (the solver evaluates the objective hundreds of times per fit), on the heap beyond.
fn with_scratch<R>(m: usize, f: impl FnOnce(&mut [f64], &mut [f64], &mut [f64]) -> R) -> R {
    const STACK: usize = 32;
    if m <= STACK {
        let mut buf = [[0.0f64; STACK]; 3];
        let [a, b, c] = &mut buf;
        f(&mut a[..m], &mut b[..m], &mut c[..m])
    } else {
        let mut buf = vec![0.0f64; 3 * m];
        let (a, rest) = buf.split_at_mut(m);
        let (b, c) = rest.split_at_mut(m);
        f(a, b, c)
    }
}

impl<P: FitVector> CostFunction for Problem<P> {
    type Param = P;
    type Output = f64;
    fn cost(&self, x: &P) -> Result<f64, ArgminError> {
        self.evaluate(x, |e| e.cost)
    }
}

impl<P: FitVector> Gradient for Problem<P> {
    type Param = P;
    type Gradient = P;
    fn gradient(&self, x: &P) -> Result<P, ArgminError> {
        self.evaluate(x, |e| e.gradient.clone())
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
    let target: Vec<[f64; 3]> = (1..N_SAMPLES).map(|k| to64(guide[k] - root)).collect();
    let displacements: Vec<Vec<[f64; 3]>> = models
        .iter()
        .map(|m| (1..N_SAMPLES).map(|k| to64(m[k] - mean[k])).collect())
        .collect();
    let mean_rel: Vec<[f64; 3]> = (1..N_SAMPLES).map(|k| to64(mean[k] - root)).collect();
    // Start near the matched model (its weight e² times the others'), at unit scales: usually close
    // to the optimum, while every other model stays reachable.
    let mut init = vec![0.0f64; n_models + 2];
    init[0] = unbounded(1.0, T_RANGE);
    init[n_models + 1] = unbounded(1.0, S_RANGE);
    if let Some(b) = init.get_mut(1 + start_model.min(n_models - 1)) {
        *b = 2.0;
    }
    let solved = if config.stack_vectors && init.len() <= params::CAPACITY {
        solve::<Params>(&target, &displacements, &mean_rel, &init, config)
    } else {
        solve::<Vec<f64>>(&target, &displacements, &mean_rel, &init, config)
    };
    match solved {
        Some((t, alpha, s)) if alpha.len() == n_models => Coefficients {
            t: t as f32,
            alpha: alpha.into_iter().map(|a| a as f32).collect(),
            s: s as f32,
        },
        _ => fallback,
    }
}

/// Runs L-BFGS on equation 6 from `init` with vectors of type `P`; returns the best point's
/// `(t, α, s)`, or `None` when the solver failed or ended on a non-finite point.
fn solve<P>(
    target: &[[f64; 3]],
    displacements: &[Vec<[f64; 3]>],
    mean_rel: &[[f64; 3]],
    init: &[f64],
    config: &FitConfig,
) -> Option<(f64, Vec<f64>, f64)>
where
    P: FitVector
        + ArgminSub<P, P>
        + ArgminSub<f64, P>
        + ArgminAdd<P, P>
        + ArgminAdd<f64, P>
        + ArgminDot<P, f64>
        + ArgminMul<f64, P>
        + ArgminMul<P, P>
        + ArgminL1Norm<f64>
        + ArgminL2Norm<f64>
        + ArgminSignum
        + ArgminZeroLike
        + ArgminMinMax,
    f64: ArgminMul<P, P>,
{
    let problem = Problem::<P>::new(target, displacements, mean_rel);
    let solver = LBFGS::new(MoreThuenteLineSearch::new(), config.memory)
        .with_tolerance_grad(config.tol_grad)
        .and_then(|s| s.with_tolerance_cost(config.tol_cost))
        .ok()?;
    let init = P::from_values(init)?;
    let res = Executor::new(problem, solver)
        .configure(|state| state.param(init).max_iters(config.max_iters))
        .timer(false)
        .run()
        .ok()?;
    let state = res.state();
    let best = state.get_best_param().or(state.get_param())?;
    let x = best.as_ref();
    if !x.iter().all(|v| v.is_finite()) {
        return None;
    }
    res.problem.problem.as_ref().map(|p| p.unpack(x))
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

    /// The solver on stack vectors and on argmin's `Vec<f64>` gives the same bits; fits with more
    /// models than [`Params`] holds go through `Vec<f64>` and still recover their blend.
    #[test]
    fn both_vector_types_give_the_same_fit() {
        for n in [2usize, 5, 12, 13, 20] {
            let models: Vec<Axis> = (0..n)
                .map(|k| bent(0.1 * k as f32, 1.0 + 0.05 * k as f32))
                .collect();
            let mean: Axis = std::array::from_fn(|i| {
                models.iter().map(|m| m[i]).fold(Vec3::ZERO, |a, b| a + b) / n as f32
            });
            let refs: Vec<&Axis> = models.iter().collect();
            let mut alpha = vec![0.0; n];
            alpha[(n - 1) / 2] = 0.6;
            alpha[n - 1] = 0.4;
            let truth = Coefficients {
                t: 1.0,
                alpha,
                s: 1.0,
            };
            let target = blend(&refs, &mean, Vec3::ZERO, &truth);
            let to64 = |v: Vec3| [f64::from(v.x), f64::from(v.y), f64::from(v.z)];
            let t: Vec<[f64; 3]> = (1..N_SAMPLES).map(|k| to64(target[k])).collect();
            let d: Vec<Vec<[f64; 3]>> = models
                .iter()
                .map(|m| (1..N_SAMPLES).map(|k| to64(m[k] - mean[k])).collect())
                .collect();
            let b: Vec<[f64; 3]> = (1..N_SAMPLES).map(|k| to64(mean[k])).collect();
            let mut init = vec![0.0; n + 2];
            init[1] = 2.0;
            let config = FitConfig::default();
            let on_vec = solve::<Vec<f64>>(&t, &d, &b, &init, &config).expect("solved");
            if n + 2 <= params::CAPACITY {
                let on_stack = solve::<Params>(&t, &d, &b, &init, &config).expect("solved");
                let bits = |(t, a, s): &(f64, Vec<f64>, f64)| {
                    let mut v = vec![t.to_bits(), s.to_bits()];
                    v.extend(a.iter().map(|x| x.to_bits()));
                    v
                };
                assert_eq!(bits(&on_stack), bits(&on_vec), "{n} models");
            } else {
                assert!(solve::<Params>(&t, &d, &b, &init, &config).is_none());
            }
            let fit = fit_key_strip(&target, &refs, &mean, Vec3::ZERO, 0, &config);
            let fitted = blend(&refs, &mean, Vec3::ZERO, &fit);
            let err = (0..N_SAMPLES)
                .map(|k| fitted[k].distance(target[k]))
                .sum::<f32>()
                / N_SAMPLES as f32;
            assert!(err < 5e-3, "{n} models: mean error {err}");
        }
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
