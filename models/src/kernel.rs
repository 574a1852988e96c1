//! Matrix products for inference with one summation order on every machine.
//!
//! [`matmul`] computes `x · w` for a few rows `x` (rows × k) and a weight matrix `w` (k × n,
//! row-major): every output is `Σᵢ x[r][i]·w[i][c]`, accumulated from 0.0 in the order
//! i = 0, 1, …, k − 1, each step one fused multiply-add (`x·w + acc`, rounded once). The vector
//! width only decides how many outputs are computed side by side, never the order of a sum, so the
//! AVX-512 path, the AVX2 path and the portable loop give the same bits: a prediction — and so the
//! style a suggestion picks — does not depend on the CPU it ran on. (The matrix library candle
//! uses picks its kernel and its blocking at run time, and with them the order of its sums.)
//!
//! The vector paths keep a tile of outputs in registers across the whole sum — up to 8 rows × 32
//! columns (AVX-512) or 4 rows × 16 (AVX2), a single row 128 or 64 wide: each weight vector is
//! loaded once per tile and used for every row of it.

/// An implementation of [`matmul`]; all give the same bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Path {
    /// Plain loops with `f32::mul_add` (vectorised by the compiler where the target allows).
    Portable,
    /// 8 lanes, AVX2 and FMA (x86-64).
    Avx2,
    /// 16 lanes, AVX-512F (x86-64).
    Avx512,
}

impl Path {
    /// The fastest path this CPU runs.
    pub fn best() -> Self {
        [Self::Avx512, Self::Avx2]
            .into_iter()
            .find(|p| p.runs_here())
            .unwrap_or(Self::Portable)
    }

    /// Every path this CPU runs, the portable one first.
    pub fn available() -> Vec<Self> {
        [Self::Portable, Self::Avx2, Self::Avx512]
            .into_iter()
            .filter(|p| p.runs_here())
            .collect()
    }

    /// Whether this CPU runs the path.
    pub fn runs_here(self) -> bool {
        match self {
            Self::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => {
                std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => {
                std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma")
            }
            #[cfg(not(target_arch = "x86_64"))]
            Self::Avx2 | Self::Avx512 => false,
        }
    }

    /// A short name: `portable`, `avx2` or `avx512`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Portable => "portable",
            Self::Avx2 => "avx2",
            Self::Avx512 => "avx512",
        }
    }
}

/// `x` (rows × k, row-major) times `w` (k × n, row-major): rows × n outputs, on the fastest path.
///
/// # Panics
/// When the slices' lengths are not `rows × k` and `k × n` for some `k` (a programming error:
/// the callers size them from the network's own layers).
pub fn matmul(x: &[f32], rows: usize, w: &[f32], n: usize) -> Vec<f32> {
    matmul_with(Path::best(), x, rows, w, n)
}

/// [`matmul`] on a given path; a path this CPU lacks falls back to the portable one (same bits).
///
/// # Panics
/// As [`matmul`].
pub fn matmul_with(path: Path, x: &[f32], rows: usize, w: &[f32], n: usize) -> Vec<f32> {
    let k = x.len().checked_div(rows).unwrap_or(0);
    assert_eq!(x.len(), rows * k, "x is not rows × k");
    assert_eq!(w.len(), k * n, "w is not k × n");
    let mut out = vec![0.0f32; rows * n];
    if rows == 0 || n == 0 || k == 0 {
        // Empty sums are 0 (and the kernels never offset a pointer into an empty matrix).
        return out;
    }
    let done = match path {
        #[cfg(target_arch = "x86_64")]
        Path::Avx512 if path.runs_here() => {
            // SAFETY: the CPU has AVX-512F and FMA (checked just above); the lengths were checked.
            #[allow(unsafe_code)]
            unsafe {
                x86::avx512(x, rows, k, w, n, &mut out)
            }
        }
        #[cfg(target_arch = "x86_64")]
        Path::Avx2 if path.runs_here() => {
            // SAFETY: the CPU has AVX2 and FMA (checked just above); the lengths were checked.
            #[allow(unsafe_code)]
            unsafe {
                x86::avx2(x, rows, k, w, n, &mut out)
            }
        }
        _ => 0,
    };
    portable_columns(x, rows, k, w, n, done, &mut out);
    out
}

/// Columns `from..n` of the product, in the documented order (inlined into the vector kernels
/// for their last columns, so compiled with their features there).
#[inline(always)]
fn portable_columns(
    x: &[f32],
    rows: usize,
    k: usize,
    w: &[f32],
    n: usize,
    from: usize,
    out: &mut [f32],
) {
    if from >= n {
        return;
    }
    for r in 0..rows {
        let acc = &mut out[r * n + from..(r + 1) * n];
        for (i, &xi) in x[r * k..(r + 1) * k].iter().enumerate() {
            for (a, &wi) in acc.iter_mut().zip(&w[i * n + from..(i + 1) * n]) {
                *a = xi.mul_add(wi, *a);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod x86 {
    use std::arch::x86_64::*;

    /// A kernel: `$name(x, rows, k, w, n, out)` fills `out` and returns how many columns it did
    /// (all); the columns `0..n / lanes · lanes` in tiles of ≤ `$rows` rows × ≤ 8 vectors, at most
    /// `$accumulators` vectors in all, the rest one at a time.
    macro_rules! kernel {
        ($name:ident, $tile_fn:ident, $feature:literal, $vec:ty, $lanes:literal, $rows:literal,
         $accumulators:literal,
         $zero:ident, $set1:ident, $load:ident, $store:ident, $fma:ident) => {
            /// # Safety
            /// The CPU must have the target features; `x` is rows × k, `w` is k × n, `out` is
            /// rows × n.
            #[target_feature(enable = $feature)]
            pub(super) unsafe fn $name(
                x: &[f32],
                rows: usize,
                k: usize,
                w: &[f32],
                n: usize,
                out: &mut [f32],
            ) -> usize {
                debug_assert!(x.len() == rows * k && w.len() == k * n && out.len() == rows * n);
                let full = n / $lanes * $lanes;
                // The columns past the last whole vector, here, where the scalar multiply-adds
                // compile to the FMA instruction (outside they are library calls).
                super::portable_columns(x, rows, k, w, n, full, out);
                let (x, w, out) = (x.as_ptr(), w.as_ptr(), out.as_mut_ptr());
                let mut r0 = 0;
                while r0 < rows {
                    let rr = (rows - r0).min($rows);
                    // As many vectors side by side as the registers hold for rr rows (a single
                    // row needs several to hide the latency of its chains of multiply-adds).
                    let budget = ($accumulators / rr).min(8);
                    let mut c0 = 0;
                    while c0 < full {
                        let fits = |v: usize| v <= budget && c0 + v * $lanes <= full;
                        let v = [8, 4, 2].into_iter().find(|&v| fits(v)).unwrap_or(1);
                        // SAFETY: rows r0..r0 + rr and columns c0..c0 + v · lanes lie inside x, w
                        // and out.
                        unsafe {
                            let (xr, wc, oc) = (x.add(r0 * k), w.add(c0), out.add(r0 * n + c0));
                            macro_rules! by_rows {
                                ($v:literal) => {
                                    match rr {
                                        1 => $tile_fn::<1, $v>(xr, k, wc, n, oc),
                                        2 => $tile_fn::<2, $v>(xr, k, wc, n, oc),
                                        3 => $tile_fn::<3, $v>(xr, k, wc, n, oc),
                                        4 => $tile_fn::<4, $v>(xr, k, wc, n, oc),
                                        5 => $tile_fn::<5, $v>(xr, k, wc, n, oc),
                                        6 => $tile_fn::<6, $v>(xr, k, wc, n, oc),
                                        7 => $tile_fn::<7, $v>(xr, k, wc, n, oc),
                                        _ => $tile_fn::<$rows, $v>(xr, k, wc, n, oc),
                                    }
                                };
                            }
                            match v {
                                8 => by_rows!(8),
                                4 => by_rows!(4),
                                2 => by_rows!(2),
                                _ => by_rows!(1),
                            }
                        }
                        c0 += v * $lanes;
                    }
                    r0 += rr;
                }
                n
            }

            /// R rows × V vectors of outputs, summed over all k in registers.
            ///
            /// # Safety
            /// As the kernel; `x` points at row r0, `w` at column c0 of row 0, `out` at
            /// (r0, c0); the tile lies inside the matrices.
            #[target_feature(enable = $feature)]
            #[inline]
            unsafe fn $tile_fn<const R: usize, const V: usize>(
                x: *const f32,
                k: usize,
                w: *const f32,
                n: usize,
                out: *mut f32,
            ) {
                let mut acc = [[$zero(); V]; R];
                for i in 0..k {
                    let mut wv = [$zero(); V];
                    for (v, slot) in wv.iter_mut().enumerate() {
                        // SAFETY: (i, c0 + v · lanes .. + lanes) is inside w.
                        *slot = unsafe { $load(w.add(i * n + v * $lanes)) };
                    }
                    for (r, row) in acc.iter_mut().enumerate() {
                        // SAFETY: (r0 + r, i) is inside x.
                        let xs = $set1(unsafe { *x.add(r * k + i) });
                        for (a, wi) in row.iter_mut().zip(&wv) {
                            *a = $fma(xs, *wi, *a);
                        }
                    }
                }
                for (r, row) in acc.iter().enumerate() {
                    for (v, a) in row.iter().enumerate() {
                        // SAFETY: (r0 + r, c0 + v · lanes .. + lanes) is inside out.
                        unsafe { $store(out.add(r * n + v * $lanes), *a) };
                    }
                }
            }
        };
    }

    kernel!(
        avx512,
        tile512,
        "avx512f,fma",
        __m512,
        16,
        8,
        16,
        _mm512_setzero_ps,
        _mm512_set1_ps,
        _mm512_loadu_ps,
        _mm512_storeu_ps,
        _mm512_fmadd_ps
    );
    kernel!(
        avx2,
        tile256,
        "avx2,fma",
        __m256,
        8,
        4,
        8,
        _mm256_setzero_ps,
        _mm256_set1_ps,
        _mm256_loadu_ps,
        _mm256_storeu_ps,
        _mm256_fmadd_ps
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use hairbrush_core::rng::SplitMix64;

    fn random(n: usize, rng: &mut SplitMix64) -> Vec<f32> {
        (0..n).map(|_| rng.next_f32() * 2.0 - 1.0).collect()
    }

    /// The documented sum, one output at a time.
    fn reference(x: &[f32], rows: usize, w: &[f32], n: usize) -> Vec<f32> {
        let k = x.len() / rows;
        let mut out = vec![0.0; rows * n];
        for r in 0..rows {
            for c in 0..n {
                let mut acc = 0.0f32;
                for i in 0..k {
                    acc = x[r * k + i].mul_add(w[i * n + c], acc);
                }
                out[r * n + c] = acc;
            }
        }
        out
    }

    #[test]
    fn every_path_gives_the_documented_sum_bit_for_bit() {
        let mut rng = SplitMix64::new(11);
        // The network's shapes (strips × first layer, pairs × second, the head) and awkward ones:
        // rows past a tile (4 or 8), columns past a tile and past a vector, k of 0 and 1.
        let shapes = [
            (6, 90, 512),
            (15, 256, 256),
            (1, 256, 128),
            (1, 128, 53),
            (45, 256, 256),
            (5, 7, 1),
            (7, 1, 71),
            (3, 0, 20),
            (9, 33, 150),
        ];
        let paths = Path::available();
        for (rows, k, n) in shapes {
            let x = random(rows * k, &mut rng);
            let w = random(k * n, &mut rng);
            let want = reference(&x, rows, &w, n);
            for &path in &paths {
                let got = matmul_with(path, &x, rows, &w, n);
                assert_eq!(got.len(), want.len());
                for (i, (g, e)) in got.iter().zip(&want).enumerate() {
                    assert_eq!(
                        g.to_bits(),
                        e.to_bits(),
                        "{path:?}, {rows}×{k}·{k}×{n}, output {i}: {g} vs {e}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_fused_order_is_what_is_computed() {
        // 1e8 + 1 − 1e8 in f32: summed in order from 0 with fused steps it is 0 (1e8 + 1 rounds
        // to 1e8); cancelling the large terms first (pairwise or blocked sums) gives 1.
        let x = [1.0e8f32, 1.0, -1.0e8];
        let w: Vec<f32> = (0..3).flat_map(|_| [1.0f32; 16]).collect();
        for path in Path::available() {
            let out = matmul_with(path, &x, 1, &w, 16);
            assert!(out.iter().all(|&v| v == 0.0), "{path:?}: {out:?}");
        }
    }

    #[test]
    fn empty_products_are_empty_or_zero() {
        assert!(matmul(&[], 0, &[], 4).is_empty());
        assert_eq!(matmul(&[], 2, &[], 3), vec![0.0; 6]);
    }
}
