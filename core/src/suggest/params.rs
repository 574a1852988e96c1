//! The L-BFGS parameter vector of a key-strip fit on the stack.
//!
//! argmin's vector arithmetic for `Vec<f64>` allocates a new vector for every operation (a dozen
//! per iteration, plus the clones its state keeps of the parameters and gradients): for a fit of
//! 13 values, allocating and freeing was about a quarter of the solver's instructions (the fits
//! take ~15 % fewer on the stack: argmin moves its state by value, and a larger vector type makes
//! those moves dearer, so part of the saving goes back). [`Params`] holds up to [`CAPACITY`]
//! values inline and is `Copy`; each operation is the one of argmin's `Vec<f64>` implementation, on
//! the same values in the same order (sums folded from the first element), so a fit gives the same
//! bits with either type. Fits with more parameters use `Vec<f64>`.

use argmin_math::{
    ArgminAdd, ArgminDot, ArgminL1Norm, ArgminL2Norm, ArgminMinMax, ArgminMul, ArgminSignum,
    ArgminSub, ArgminZeroLike,
};

/// Most values a [`Params`] holds: t, s and up to 12 blend weights.
pub const CAPACITY: usize = 14;

/// Up to [`CAPACITY`] values; those past `len` stay zero and take part in nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    len: usize,
    values: [f64; CAPACITY],
}

impl Params {
    /// `len` zeros, or `None` when `len` is over [`CAPACITY`].
    pub fn zeros(len: usize) -> Option<Self> {
        (len <= CAPACITY).then_some(Self {
            len,
            values: [0.0; CAPACITY],
        })
    }

    /// The values of `v`, or `None` when there are more than [`CAPACITY`].
    pub fn from_slice(v: &[f64]) -> Option<Self> {
        let mut out = Self::zeros(v.len())?;
        out.values[..v.len()].copy_from_slice(v);
        Some(out)
    }

    fn map(&self, f: impl Fn(f64) -> f64) -> Self {
        let mut out = Self {
            len: self.len,
            values: [0.0; CAPACITY],
        };
        for (o, &a) in out.values.iter_mut().zip(self.as_ref()) {
            *o = f(a);
        }
        out
    }

    /// Element by element; argmin's implementations panic on lengths that differ, so does this.
    fn zip(&self, other: &Self, f: impl Fn(f64, f64) -> f64) -> Self {
        assert_eq!(
            self.len, other.len,
            "parameter vectors of different lengths"
        );
        let mut out = Self {
            len: self.len,
            values: [0.0; CAPACITY],
        };
        for ((o, &a), &b) in out.values.iter_mut().zip(self.as_ref()).zip(other.as_ref()) {
            *o = f(a, b);
        }
        out
    }
}

impl AsRef<[f64]> for Params {
    fn as_ref(&self) -> &[f64] {
        &self.values[..self.len]
    }
}

impl AsMut<[f64]> for Params {
    fn as_mut(&mut self) -> &mut [f64] {
        &mut self.values[..self.len]
    }
}

impl ArgminAdd<Params, Params> for Params {
    fn add(&self, other: &Params) -> Params {
        self.zip(other, |a, b| a + b)
    }
}

impl ArgminAdd<f64, Params> for Params {
    fn add(&self, other: &f64) -> Params {
        self.map(|a| a + other)
    }
}

impl ArgminSub<Params, Params> for Params {
    fn sub(&self, other: &Params) -> Params {
        self.zip(other, |a, b| a - b)
    }
}

impl ArgminSub<f64, Params> for Params {
    fn sub(&self, other: &f64) -> Params {
        self.map(|a| a - other)
    }
}

impl ArgminMul<Params, Params> for Params {
    fn mul(&self, other: &Params) -> Params {
        self.zip(other, |a, b| a * b)
    }
}

impl ArgminMul<f64, Params> for Params {
    fn mul(&self, other: &f64) -> Params {
        self.map(|a| a * other)
    }
}

impl ArgminDot<Params, f64> for Params {
    fn dot(&self, other: &Params) -> f64 {
        assert_eq!(
            self.len, other.len,
            "parameter vectors of different lengths"
        );
        self.as_ref()
            .iter()
            .zip(other.as_ref())
            .map(|(a, b)| a * b)
            .sum()
    }
}

/// With the two above, this gives argmin's blanket `scaled_add` (`self + factor · vec`), which the
/// line search uses.
impl ArgminMul<Params, Params> for f64 {
    fn mul(&self, other: &Params) -> Params {
        other.map(|a| a * self)
    }
}

impl ArgminL1Norm<f64> for Params {
    fn l1_norm(&self) -> f64 {
        self.as_ref().iter().map(|a| a.abs()).sum()
    }
}

impl ArgminL2Norm<f64> for Params {
    fn l2_norm(&self) -> f64 {
        self.as_ref().iter().map(|a| a.powi(2)).sum::<f64>().sqrt()
    }
}

impl ArgminSignum for Params {
    fn signum(self) -> Self {
        self.map(f64::signum)
    }
}

impl ArgminZeroLike for Params {
    fn zero_like(&self) -> Self {
        self.map(|_| 0.0)
    }
}

impl ArgminMinMax for Params {
    fn min(x: &Self, y: &Self) -> Self {
        x.zip(y, |a, b| if a < b { a } else { b })
    }
    fn max(x: &Self, y: &Self) -> Self {
        x.zip(y, |a, b| if a > b { a } else { b })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use argmin_math::ArgminScaledAdd;

    /// Every operation gives the bits argmin's `Vec<f64>` version gives.
    #[test]
    fn operations_match_argmins_vec_bit_for_bit() {
        let a = vec![0.1, -2.5, 3.25e-9, 7.0, -0.0, 1e300, 0.3];
        let b = vec![1.0 / 3.0, 4.0, -1e-12, -7.0, 2.0, 1e-300, 0.7];
        let (pa, pb) = (
            Params::from_slice(&a).expect("fits"),
            Params::from_slice(&b).expect("fits"),
        );
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let same = |p: Params, v: Vec<f64>| assert_eq!(bits(p.as_ref()), bits(&v));
        let f = 0.37;
        same(pa.add(&pb), a.add(&b));
        same(pa.add(&f), a.add(&f));
        same(pa.sub(&pb), a.sub(&b));
        same(pa.sub(&f), a.sub(&f));
        same(pa.mul(&pb), a.mul(&b));
        same(pa.mul(&f), a.mul(&f));
        same(
            ArgminScaledAdd::scaled_add(&pa, &f, &pb),
            ArgminScaledAdd::scaled_add(&a, &f, &b),
        );
        same(pa.signum(), a.clone().signum());
        same(pa.zero_like(), a.zero_like());
        same(
            Params::min(&pa, &pb),
            <Vec<f64> as ArgminMinMax>::min(&a, &b),
        );
        same(
            Params::max(&pa, &pb),
            <Vec<f64> as ArgminMinMax>::max(&a, &b),
        );
        let dot: f64 = a.dot(&b);
        assert_eq!(pa.dot(&pb).to_bits(), dot.to_bits());
        let l1: f64 = a.l1_norm();
        assert_eq!(pa.l1_norm().to_bits(), l1.to_bits());
        let l2: f64 = a.l2_norm();
        assert_eq!(pa.l2_norm().to_bits(), l2.to_bits());
    }

    #[test]
    fn too_many_values_do_not_fit() {
        assert!(Params::from_slice(&[0.0; CAPACITY]).is_some());
        assert!(Params::from_slice(&[0.0; CAPACITY + 1]).is_none());
    }
}
