//! The numeric kernels on row-major `f32` slices: the only place in the model that is unsafe.
//!
//! Training runs on `matrixmultiply::sgemm` (it picks AVX2/FMA kernels at run time); online
//! inference, one row at a time, runs on [`vec_mat`]; both use [`lstm_cell`] and the
//! activations below, whose loops are compiled twice (portable, and AVX2/FMA picked at run
//! time, the multiversioning pattern). Every entry point checks the slice sizes first, so a
//! shape mistake is a panic with the shapes, never memory unsafety.
//!
//! The activations use a polynomial `exp` (Cephes' `expf`, within 2 ulp of the library's over
//! the range used) because the library call does not vectorise: with it, the 400 gate
//! activations were a third of an online step.
#![allow(
    unsafe_code,
    reason = "the only unsafe code: the sgemm call and the target-feature kernels, each checked against the plain loop"
)]

/// Whether an operand is used as stored or transposed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    /// As stored.
    N,
    /// Transposed.
    T,
}

/// `c = alpha * op(a) * op(b) + beta * c`, all row-major: `op(a)` is `m x k`, `op(b)` is
/// `k x n`, `c` is `m x n`. `a` is stored `m x k` (Op::N) or `k x m` (Op::T); same for `b`.
#[allow(clippy::too_many_arguments, reason = "the BLAS gemm signature, kept so it reads like one")]
pub fn gemm(
    m: usize,
    k: usize,
    n: usize,
    alpha: f32,
    a: &[f32],
    op_a: Op,
    b: &[f32],
    op_b: Op,
    beta: f32,
    c: &mut [f32],
) {
    assert!(a.len() >= m * k, "gemm: a has {} values, op(a) is {m}x{k}", a.len());
    assert!(b.len() >= k * n, "gemm: b has {} values, op(b) is {k}x{n}", b.len());
    assert!(c.len() >= m * n, "gemm: c has {} values, c is {m}x{n}", c.len());
    if m == 0 || n == 0 {
        return;
    }
    let (rsa, csa) = match op_a {
        Op::N => (k as isize, 1),
        Op::T => (1, m as isize),
    };
    let (rsb, csb) = match op_b {
        Op::N => (n as isize, 1),
        Op::T => (1, k as isize),
    };
    // SAFETY: the asserts above guarantee every index the strides reach is inside the slices
    // (the largest is (m-1)*rs + (k-1)*cs < m*k for both layouts), and `c` is borrowed mutably,
    // so it does not alias `a` or `b`.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            alpha,
            a.as_ptr(),
            rsa,
            csa,
            b.as_ptr(),
            rsb,
            csb,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// Adds each column of the `rows x cols` matrix `a` into `out` (bias gradients).
pub fn add_column_sums(a: &[f32], rows: usize, cols: usize, out: &mut [f32]) {
    assert_eq!(a.len(), rows * cols);
    assert_eq!(out.len(), cols);
    for row in a.chunks_exact(cols) {
        for (o, v) in out.iter_mut().zip(row) {
            *o += v;
        }
    }
}

/// `out = bias + x * w` for one row: `x` has `k` values, `w` is `k x n` row-major.
pub fn vec_mat(x: &[f32], w: &[f32], bias: &[f32], out: &mut [f32]) {
    let n = out.len();
    assert_eq!(bias.len(), n, "vec_mat: bias");
    assert_eq!(w.len(), x.len() * n, "vec_mat: w is not {}x{n}", x.len());
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX2 and FMA, the features the copy was compiled for.
            unsafe { vec_mat_avx2(x, w, bias, out) };
            return;
        }
    }
    vec_mat_portable(x, w, bias, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn vec_mat_avx2(x: &[f32], w: &[f32], bias: &[f32], out: &mut [f32]) {
    vec_mat_portable(x, w, bias, out);
}

/// Output blocks of 32 accumulate in registers across the whole `k` loop; the compiler
/// vectorises the fixed-size inner loop (8-wide under AVX2).
#[inline(always)]
fn vec_mat_portable(x: &[f32], w: &[f32], bias: &[f32], out: &mut [f32]) {
    const BLOCK: usize = 32;
    let n = out.len();
    let mut j = 0;
    while j + BLOCK <= n {
        let mut acc = [0.0f32; BLOCK];
        acc.copy_from_slice(&bias[j..j + BLOCK]);
        for (kk, &xv) in x.iter().enumerate() {
            let row = &w[kk * n + j..kk * n + j + BLOCK];
            for (a, wv) in acc.iter_mut().zip(row) {
                *a = xv.mul_add(*wv, *a);
            }
        }
        out[j..j + BLOCK].copy_from_slice(&acc);
        j += BLOCK;
    }
    if j < n {
        let rest = n - j;
        out[j..].copy_from_slice(&bias[j..]);
        for (kk, &xv) in x.iter().enumerate() {
            let row = &w[kk * n + j..kk * n + n];
            for (o, wv) in out[j..].iter_mut().zip(row) {
                *o = xv.mul_add(*wv, *o);
            }
        }
        debug_assert_eq!(rest, out[j..].len());
    }
}

/// Defines `$avx2`, a copy of the inline function `$portable` compiled for AVX2/FMA.
macro_rules! multiversion {
    ($avx2:ident, $portable:ident, ($($arg:ident : $ty:ty),*)) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        fn $avx2($($arg: $ty),*) {
            $portable($($arg),*)
        }
    };
}

fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `exp(x)`, Cephes' single-precision polynomial; branch-free so it vectorises.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.clamp(-87.3, 88.3);
    let n = (x * LOG2E + 0.5).floor();
    let r = x - n * LN2_HI - n * LN2_LO;
    let mut p = 1.987_569_1e-4f32;
    p = p.mul_add(r, 1.398_199_9e-3);
    p = p.mul_add(r, 8.333_452e-3);
    p = p.mul_add(r, 4.166_579_6e-2);
    p = p.mul_add(r, 1.666_666_5e-1);
    p = p.mul_add(r, 0.5);
    let y = p.mul_add(r * r, r) + 1.0;
    // 2^n through the exponent bits; n is in [-126, 127] after the clamp.
    y * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

/// Logistic sigmoid with the polynomial [`exp`].
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// tanh with the polynomial [`exp`] (`1 - 2 / (exp(2x) + 1)`).
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    1.0 - 2.0 / (exp(2.0 * x) + 1.0)
}

/// tanh of every value, in place.
pub fn tanh_in_place(v: &mut [f32]) {
    if has_avx2() {
        // SAFETY: the CPU has AVX2 and FMA, the features the copy was compiled for.
        unsafe { tanh_avx2(v) }
    } else {
        tanh_portable(v)
    }
}

/// Sigmoid of every value, in place.
pub fn sigmoid_in_place(v: &mut [f32]) {
    if has_avx2() {
        // SAFETY: as above.
        unsafe { sigmoid_avx2(v) }
    } else {
        sigmoid_portable(v)
    }
}

#[inline(always)]
fn tanh_portable(v: &mut [f32]) {
    v.iter_mut().for_each(|x| *x = tanh(*x));
}

#[inline(always)]
fn sigmoid_portable(v: &mut [f32]) {
    v.iter_mut().for_each(|x| *x = sigmoid(*x));
}

multiversion!(tanh_avx2, tanh_portable, (v: &mut [f32]));
multiversion!(sigmoid_avx2, sigmoid_portable, (v: &mut [f32]));

/// One LSTM cell for one row: `z` holds the pre-activations `i f g o` (each `c_prev.len()`
/// wide) and is overwritten with the activated gates; writes `c`, `tanh(c)` and `h`.
pub fn lstm_cell(z: &mut [f32], c_prev: &[f32], c: &mut [f32], tc: &mut [f32], h: &mut [f32]) {
    let n = c_prev.len();
    assert!(z.len() == 4 * n && c.len() == n && tc.len() == n && h.len() == n, "lstm_cell: sizes");
    if has_avx2() {
        // SAFETY: as above.
        unsafe { lstm_cell_avx2(z, c_prev, c, tc, h) }
    } else {
        lstm_cell_portable(z, c_prev, c, tc, h)
    }
}

#[inline(always)]
fn lstm_cell_portable(z: &mut [f32], c_prev: &[f32], c: &mut [f32], tc: &mut [f32], h: &mut [f32]) {
    let n = c_prev.len();
    let (zi, rest) = z.split_at_mut(n);
    let (zf, rest) = rest.split_at_mut(n);
    let (zg, zo) = rest.split_at_mut(n);
    for j in 0..n {
        let ig = sigmoid(zi[j]);
        let fg = sigmoid(zf[j]);
        let gg = tanh(zg[j]);
        let og = sigmoid(zo[j]);
        zi[j] = ig;
        zf[j] = fg;
        zg[j] = gg;
        zo[j] = og;
        let cc = fg * c_prev[j] + ig * gg;
        let t = tanh(cc);
        c[j] = cc;
        tc[j] = t;
        h[j] = og * t;
    }
}

multiversion!(lstm_cell_avx2, lstm_cell_portable, (z: &mut [f32], c_prev: &[f32], c: &mut [f32], tc: &mut [f32], h: &mut [f32]));

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, k: usize, n: usize, a: &[f32], ta: Op, b: &[f32], tb: Op) -> Vec<f32> {
        let at = |i: usize, p: usize| if ta == Op::N { a[i * k + p] } else { a[p * m + i] };
        let bt = |p: usize, j: usize| if tb == Op::N { b[p * n + j] } else { b[j * k + p] };
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| at(i, p) * bt(p, j)).sum();
            }
        }
        c
    }

    #[test]
    fn gemm_matches_the_naive_product_in_every_layout() {
        let (m, k, n) = (5, 7, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.71).cos()).collect();
        for ta in [Op::N, Op::T] {
            for tb in [Op::N, Op::T] {
                let mut c = vec![1.0; m * n];
                gemm(m, k, n, 1.0, &a, ta, &b, tb, 1.0, &mut c);
                let want = naive(m, k, n, &a, ta, &b, tb);
                for (x, y) in c.iter().zip(&want) {
                    assert!((x - (y + 1.0)).abs() < 1e-5, "{ta:?}{tb:?}: {x} vs {}", y + 1.0);
                }
            }
        }
    }

    #[test]
    fn polynomial_exp_and_activations_match_the_library() {
        let mut worst = 0.0f32;
        for i in -8000..8000 {
            let x = i as f32 * 0.01;
            let rel = ((exp(x) - x.exp()) / x.exp()).abs();
            worst = worst.max(rel);
            assert!((sigmoid(x) - 1.0 / (1.0 + (-x).exp())).abs() < 1e-6, "sigmoid({x})");
            assert!((tanh(x) - x.tanh()).abs() < 1e-6, "tanh({x})");
        }
        assert!(worst < 3e-7, "exp relative error {worst}");
        assert_eq!(sigmoid(-1000.0), sigmoid(-100.0));
        assert!(sigmoid(1000.0) == 1.0 && tanh(1000.0) == 1.0 && tanh(-1000.0) == -1.0);
        let mut v: Vec<f32> = (0..37).map(|i| i as f32 * 0.3 - 5.0).collect();
        let want: Vec<f32> = v.iter().map(|x| tanh(*x)).collect();
        tanh_in_place(&mut v);
        assert_eq!(v, want, "the AVX2 copy computes the same values");
    }

    #[test]
    fn vec_mat_matches_gemm_for_odd_widths() {
        for n in [4, 32, 45, 400] {
            let k = 19;
            let x: Vec<f32> = (0..k).map(|i| (i as f32).sin()).collect();
            let w: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.13).cos()).collect();
            let bias: Vec<f32> = (0..n).map(|i| i as f32 * 0.01).collect();
            let mut out = vec![0.0; n];
            vec_mat(&x, &w, &bias, &mut out);
            let mut want = bias.clone();
            gemm(1, k, n, 1.0, &x, Op::N, &w, Op::N, 1.0, &mut want);
            for (a, b) in out.iter().zip(&want) {
                assert!((a - b).abs() < 1e-4, "n={n}: {a} vs {b}");
            }
        }
    }
}
