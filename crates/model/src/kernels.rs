//! The numeric kernels on row-major `f32` slices: the only place in the model that is unsafe.
//!
//! The LSTM's training runs the per-step products of the recurrence and the head on
//! [`gemm_acc`], which reads the weights in place instead of packing them on every call, and
//! the whole-sequence weight gradients on [`gemm_tn_acc`]; the autoencoders' training runs on
//! `matrixmultiply::sgemm` ([`gemm`], which picks its kernels at run time); online inference,
//! one row at a time, runs on [`vec_mat`]; all use [`lstm_cell`] and the activations below.
//! Their loops are compiled more than once (portable, AVX2/FMA and where it pays AVX-512,
//! picked at run time: the multiversioning pattern; the AVX2 copies of the two in-place
//! products are written in intrinsics, in the module `avx2`), and every copy computes the
//! same bits, so a seed trains the same model on any x86-64 machine as far as these kernels
//! go. Every entry point checks the slice sizes first, so a shape mistake is a panic with the
//! shapes, never memory unsafety.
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

/// Defines `$avx2`, a copy of the inline function `$portable` compiled for AVX2/FMA (or
/// `$copy`, compiled for `$features`).
macro_rules! multiversion {
    ($copy:ident, $features:literal, $portable:path, ($($arg:ident : $ty:ty),*)) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        #[allow(clippy::too_many_arguments, reason = "the copy has its original's arguments")]
        fn $copy($($arg: $ty),*) {
            $portable($($arg),*)
        }
    };
    ($avx2:ident, $portable:path, ($($arg:ident : $ty:ty),*)) => {
        multiversion!($avx2, "avx2,fma", $portable, ($($arg: $ty),*));
    };
}

/// For a `gemm` kernel with leading dimensions: `$avx512`, a copy of the inline function
/// `$wide` compiled for AVX-512, and `$dispatch`, which calls the copy this CPU runs: that one,
/// the AVX2 kernel `$avx2` (written with intrinsics, see [`avx2`]), or the portable `$portable`.
macro_rules! gemm_copies {
    ($dispatch:ident: $avx512:ident = $wide:path, $avx2:path, $portable:path) => {
        multiversion!($avx512, "avx512f,fma", $wide,
            (m: usize, k: usize, n: usize, a: &[f32], lda: usize, b: &[f32], ldb: usize, c: &mut [f32], ldc: usize));
        #[allow(clippy::too_many_arguments, reason = "the BLAS gemm signature with leading dimensions")]
        fn $dispatch(
            m: usize, k: usize, n: usize, a: &[f32], lda: usize, b: &[f32], ldb: usize, c: &mut [f32], ldc: usize,
        ) {
            #[cfg(target_arch = "x86_64")]
            {
                if has_avx512() {
                    // SAFETY: the CPU has AVX-512F and FMA, the features the copy was compiled for.
                    unsafe { $avx512(m, k, n, a, lda, b, ldb, c, ldc) };
                    return;
                }
                if has_avx2() {
                    // SAFETY: the CPU has AVX2 and FMA.
                    unsafe { $avx2(m, k, n, a, lda, b, ldb, c, ldc) };
                    return;
                }
            }
            $portable(m, k, n, a, lda, b, ldb, c, ldc);
        }
    };
}

/// Calls `$tile::<$rows, W>(args)` with `W` the literal equal to `$width` (1 to 15): the
/// last few columns of a product get a tile of their own width, fixed at compile time. (A
/// tile of 16 with the width's lanes copied in at run time called `memcpy` on every step of
/// `k` and spilled its accumulators around it: 30% of `gemm_acc`'s time in `bench train`.)
macro_rules! by_width {
    ($width:expr, $tile:ident::<$rows:tt>($($arg:expr),*)) => {
        match $width {
            1 => $tile::<$rows, 1>($($arg),*),
            2 => $tile::<$rows, 2>($($arg),*),
            3 => $tile::<$rows, 3>($($arg),*),
            4 => $tile::<$rows, 4>($($arg),*),
            5 => $tile::<$rows, 5>($($arg),*),
            6 => $tile::<$rows, 6>($($arg),*),
            7 => $tile::<$rows, 7>($($arg),*),
            8 => $tile::<$rows, 8>($($arg),*),
            9 => $tile::<$rows, 9>($($arg),*),
            10 => $tile::<$rows, 10>($($arg),*),
            11 => $tile::<$rows, 11>($($arg),*),
            12 => $tile::<$rows, 12>($($arg),*),
            13 => $tile::<$rows, 13>($($arg),*),
            14 => $tile::<$rows, 14>($($arg),*),
            15 => $tile::<$rows, 15>($($arg),*),
            w => unreachable!("a narrow tile is 1 to 15 columns wide, not {w}"),
        }
    };
}

fn has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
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

/// A `k x n` weight matrix laid out for [`vec_mat`], the batch-1 product of online inference:
/// the columns in blocks (see [`column_blocks`]), each block's `k` rows stored one after
/// another. Row-major, a block's rows are `n` values apart, and the product read the 152 x 400
/// gate weights at strides of 1.6 KB; packed, it reads them in one sequential stream (the
/// gate product 2.7 us against 4.3, same bits).
#[derive(Debug, Clone, PartialEq)]
pub struct PackedMat {
    k: usize,
    n: usize,
    data: Vec<f32>,
}

impl PackedMat {
    /// Packs the row-major `k x n` matrix `w`.
    ///
    /// # Panics
    /// If `w` does not have `k * n` values.
    pub fn pack(w: &[f32], k: usize, n: usize) -> Self {
        assert_eq!(w.len(), k * n, "PackedMat: w has {} values, it is {k}x{n}", w.len());
        let mut data = Vec::with_capacity(k * n.next_multiple_of(8));
        for (j, width) in column_blocks(n) {
            for row in w.chunks_exact(n) {
                data.extend_from_slice(&row[j..j + width]);
                data.resize(data.len() + stored_width(width) - width, 0.0);
            }
        }
        Self { k, n, data }
    }

    /// Rows (the length of the input).
    pub fn rows(&self) -> usize {
        self.k
    }

    /// Columns (the length of the output).
    pub fn cols(&self) -> usize {
        self.n
    }
}

/// The column blocks of a [`PackedMat`] as (first column, width), in storage order: as many
/// of 64 as fit (8 ymm accumulators, the 8 independent chains two FMA units of latency 4
/// need), then one each of 32, 16 and 8 where they fit, then the last few.
fn column_blocks(n: usize) -> impl Iterator<Item = (usize, usize)> {
    let mut j = 0;
    std::iter::from_fn(move || {
        (j < n).then(|| {
            let left = n - j;
            let width = [64, 32, 16, 8].into_iter().find(|&w| left >= w).unwrap_or(left);
            j += width;
            (j - width, width)
        })
    })
}

/// The values a block's row is stored in: the last few columns are padded with zeros to a
/// block of 8, so they run as one vector chain, not as a loop that stores and reloads its
/// outputs on every row (10% of a step for the head's last 4 columns).
fn stored_width(width: usize) -> usize {
    width.next_multiple_of(8)
}

/// `out = bias + x * w` for one row: `x` has `w.rows()` values, `out` and `bias` `w.cols()`.
pub fn vec_mat(x: &[f32], w: &PackedMat, bias: &[f32], out: &mut [f32]) {
    let n = out.len();
    assert_eq!((x.len(), n), (w.k, w.n), "vec_mat: x and out for a {}x{} matrix", w.k, w.n);
    assert_eq!(bias.len(), n, "vec_mat: bias");
    // No AVX-512 copy: a step is too short for it. The zmm units run slowly for the first
    // microseconds of a burst, and with one the step took 7.4 us against 5.2 under AVX2.
    if has_avx2() {
        // SAFETY: the CPU has AVX2 and FMA, the features the copy was compiled for.
        unsafe { vec_mat_avx2(x, w, bias, out) };
    } else {
        vec_mat_portable(x, w, bias, out);
    }
}

multiversion!(vec_mat_avx2, vec_mat_portable, (x: &[f32], w: &PackedMat, bias: &[f32], out: &mut [f32]));

/// Each block accumulates in registers across the whole `k` loop; the compiler vectorises the
/// fixed-size inner loops (8-wide under AVX2). (Blocks of 32, 4 chains, left half the FMA
/// slots empty: `bench infer` variant I 5.0-6.1 us a step, 70% of it here.) Every output is
/// one FMA chain over `k` in order, starting from its bias.
#[inline(always)]
fn vec_mat_portable(x: &[f32], w: &PackedMat, bias: &[f32], out: &mut [f32]) {
    let k = w.k;
    let mut rest = &w.data[..];
    for (j, width) in column_blocks(w.n) {
        let (block, tail) = rest.split_at(k * stored_width(width));
        rest = tail;
        let (out, bias) = (&mut out[j..j + width], &bias[j..j + width]);
        match stored_width(width) {
            64 => vec_mat_block::<64>(x, block, bias, out),
            32 => vec_mat_block::<32>(x, block, bias, out),
            16 => vec_mat_block::<16>(x, block, bias, out),
            _ => vec_mat_block::<8>(x, block, bias, out),
        }
    }
}

/// One block of [`vec_mat`]: `block` is its `k` rows of `B` values one after another, of which
/// the first `out.len()` are columns (the rest padding).
#[inline(always)]
fn vec_mat_block<const B: usize>(x: &[f32], block: &[f32], bias: &[f32], out: &mut [f32]) {
    let mut acc = [0.0f32; B];
    acc[..bias.len()].copy_from_slice(bias);
    for (&xv, row) in x.iter().zip(block.chunks_exact(B)) {
        for (a, wv) in acc.iter_mut().zip(row) {
            *a = xv.mul_add(*wv, *a);
        }
    }
    out.copy_from_slice(&acc[..out.len()]);
}

/// `c += a * b` for a few rows of `a` against a matrix `b` that stays in cache, all row-major
/// with leading dimensions (`a` is `m x k` with row stride `lda`, `b` is `k x n` with `ldb`,
/// `c` is `m x n` with `ldc`): the per-step products of a recurrent pass. A general sgemm packs
/// both operands on every call, which for 20 rows against a 152 x 400 weight matrix cost as
/// much as the arithmetic (`bench train`'s profile: 30% packing, 41% kernel); this reads `b`
/// in place, a block of columns at a time so the block stays in L1 across the row blocks.
///
/// Every `c[i][j]` is one fused multiply-add chain over `k` in order, starting from `c[i][j]`,
/// whatever the vector width: the AVX-512, AVX2 and portable copies give the same bits.
#[allow(clippy::too_many_arguments, reason = "the BLAS gemm signature with leading dimensions")]
pub fn gemm_acc(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(lda >= k && ldb >= n && ldc >= n, "gemm_acc: lda {lda} ldb {ldb} ldc {ldc} for {m}x{k}x{n}");
    assert!(a.len() >= (m - 1) * lda + k, "gemm_acc: a has {} values, it is {m}x{k} with lda {lda}", a.len());
    assert!(
        k == 0 || b.len() >= (k - 1) * ldb + n,
        "gemm_acc: b has {} values, it is {k}x{n} with ldb {ldb}",
        b.len()
    );
    assert!(c.len() >= (m - 1) * ldc + n, "gemm_acc: c has {} values, it is {m}x{n} with ldc {ldc}", c.len());
    gemm_acc_copy(m, k, n, a, lda, b, ldb, c, ldc);
}

// AVX-512: 10 rows x 2 registers of 16, 20 of the 32 zmm registers accumulate. AVX2: the
// intrinsics tiles of `avx2`. Portable: 4 rows x 16 columns (2 registers of 8 where the
// compiler vectorises it, half the 16 ymm registers, the rest for loads).
gemm_copies!(gemm_acc_copy:
    gemm_acc_avx512 = gemm_acc_blocks::<10, 32>,
    avx2::gemm_acc,
    gemm_acc_blocks::<4, 16>);

/// Column blocks of `W`, then of 16, then the last few columns as one block of their width
/// ([`by_width!`]; a column at a time would be one dependent chain per value, latency-bound:
/// it was half the kernel's time for the 152- and 4-wide products), rows `R` at a time within
/// each.
#[inline(always)]
#[allow(clippy::too_many_arguments, reason = "as gemm_acc")]
fn gemm_acc_blocks<const R: usize, const W: usize>(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
) {
    let mut j = 0;
    while j + W <= n {
        gemm_acc_column_block::<R, W>(m, k, j, a, lda, b, ldb, c, ldc);
        j += W;
    }
    while j + 16 <= n {
        gemm_acc_column_block::<R, 16>(m, k, j, a, lda, b, ldb, c, ldc);
        j += 16;
    }
    if j < n {
        gemm_acc_narrow::<R>(m, k, n, j, a, lda, b, ldb, c, ldc);
    }
}

/// Columns `j..n` (fewer than 16) of [`gemm_acc`] as one block of their width, `R` rows at a time.
#[inline(always)]
#[allow(clippy::too_many_arguments, reason = "as gemm_acc")]
fn gemm_acc_narrow<const R: usize>(
    m: usize,
    k: usize,
    n: usize,
    j: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
) {
    let mut i = 0;
    while i + R <= m {
        by_width!(n - j, gemm_acc_tile::<R>(k, i, j, a, lda, b, ldb, c, ldc));
        i += R;
    }
    while i < m {
        by_width!(n - j, gemm_acc_tile::<1>(k, i, j, a, lda, b, ldb, c, ldc));
        i += 1;
    }
}

/// Columns `j..j + W` of `c` for every row: blocks of `R` rows, then the rows left one by one.
#[inline(always)]
#[allow(clippy::too_many_arguments, reason = "as gemm_acc")]
fn gemm_acc_column_block<const R: usize, const W: usize>(
    m: usize,
    k: usize,
    j: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
) {
    let mut i = 0;
    while i + R <= m {
        gemm_acc_tile::<R, W>(k, i, j, a, lda, b, ldb, c, ldc);
        i += R;
    }
    while i < m {
        gemm_acc_tile::<1, W>(k, i, j, a, lda, b, ldb, c, ldc);
        i += 1;
    }
}

/// The `R x W` tile of `c` at (`i`, `j`), accumulated in registers over the whole `k` loop.
#[inline(always)]
#[allow(clippy::too_many_arguments, reason = "as gemm_acc")]
fn gemm_acc_tile<const R: usize, const W: usize>(
    k: usize,
    i: usize,
    j: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
) {
    let mut acc = [[0.0f32; W]; R];
    let rows: [&[f32]; R] = std::array::from_fn(|r| &a[(i + r) * lda..(i + r) * lda + k]);
    for (r, acc_r) in acc.iter_mut().enumerate() {
        acc_r.copy_from_slice(&c[(i + r) * ldc + j..(i + r) * ldc + j + W]);
    }
    for kk in 0..k {
        // A fixed-size row, so the inner loop has no length to check (the range is W long).
        // (A `[..W]` slice instead measured 5% slower per epoch: 0.095-0.097 s against 0.091.)
        #[allow(
            clippy::expect_used,
            reason = "a range of exactly W elements converts to [f32; W]; no outside input"
        )]
        let brow: &[f32; W] = b[kk * ldb + j..kk * ldb + j + W].try_into().expect("W values");
        for (acc_r, row) in acc.iter_mut().zip(&rows) {
            let av = row[kk];
            for (s, bv) in acc_r.iter_mut().zip(brow) {
                *s = av.mul_add(*bv, *s);
            }
        }
    }
    for (r, acc_r) in acc.iter().enumerate() {
        c[(i + r) * ldc + j..(i + r) * ldc + j + W].copy_from_slice(acc_r);
    }
}

/// `c += a^T * b` where the shared dimension is long, all row-major with leading dimensions:
/// `a` is stored `k x m` (row stride `lda`), `b` is `k x n` (`ldb`), `c` is `m x n` (`ldc`).
/// These are the weight gradients of a whole sequence (`dW = X^T dZ`, `k` = batch x steps,
/// 12 000 rows against a 152 x 400 result). `sgemm` packs both 12 000-row operands for them
/// (packing was 12% of an epoch beside its kernel's 19%); this reads them in place, `KC` rows
/// at a time so that a chunk of both stays in L2 while every tile of `c` passes over it.
///
/// As in [`gemm_acc`], every `c[i][j]` is one fused multiply-add chain over `k` in order,
/// starting from `c[i][j]` (a chunk boundary stores and reloads the same `f32`), so every
/// copy gives the bits of the plain loop.
#[allow(clippy::too_many_arguments, reason = "the BLAS gemm signature with leading dimensions")]
pub fn gemm_tn_acc(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
) {
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    assert!(lda >= m && ldb >= n && ldc >= n, "gemm_tn_acc: lda {lda} ldb {ldb} ldc {ldc} for {m}x{k}x{n}");
    assert!(
        a.len() >= (k - 1) * lda + m,
        "gemm_tn_acc: a has {} values, it is {k}x{m} with lda {lda}",
        a.len()
    );
    assert!(
        b.len() >= (k - 1) * ldb + n,
        "gemm_tn_acc: b has {} values, it is {k}x{n} with ldb {ldb}",
        b.len()
    );
    assert!(
        c.len() >= (m - 1) * ldc + n,
        "gemm_tn_acc: c has {} values, it is {m}x{n} with ldc {ldc}",
        c.len()
    );
    gemm_tn_acc_copy(m, k, n, a, lda, b, ldb, c, ldc);
}

gemm_copies!(gemm_tn_acc_copy:
    gemm_tn_acc_avx512 = gemm_tn_chunks::<10, 32>,
    avx2::gemm_tn_acc,
    gemm_tn_chunks::<4, 16>);

/// Rows of the shared dimension per chunk of the weight gradients (the AVX2 copies have their
/// own, `avx2::KC`): a column block of `b` (128 rows of 16, 8 KB) and the cache
/// lines of `a` one tile reads beside it (128, 8 KB) stay in a 32 KB L1 while every row block
/// passes over the column block, and the chunk's 280 KB of `a` and `b` in L2. At 256 rows the
/// two filled L1 on their own (and the chunk half of a Zen 3's 512 KB L2): `bench train`
/// variant I 0.117-0.128 s an epoch there against 0.110-0.117 at 128 (9 interleaved pairs,
/// AVX2 through these generic tiles); 64 rows, or `a` packed per row block, measured no
/// better.
const KC: usize = 128;

/// [`gemm_tn_acc`] over chunks of `KC` shared rows; within a chunk, column blocks of `W`
/// (then 16, then the last few as one block), and within a column block every row block of `R`.
#[inline(always)]
#[allow(clippy::too_many_arguments, reason = "as gemm_acc")]
fn gemm_tn_chunks<const R: usize, const W: usize>(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
) {
    let mut p0 = 0;
    while p0 < k {
        let p1 = (p0 + KC).min(k);
        let mut j = 0;
        while j + W <= n {
            gemm_tn_column_block::<R, W>(m, p0..p1, j, a, lda, b, ldb, c, ldc);
            j += W;
        }
        while j + 16 <= n {
            gemm_tn_column_block::<R, 16>(m, p0..p1, j, a, lda, b, ldb, c, ldc);
            j += 16;
        }
        if j < n {
            gemm_tn_narrow::<R>(m, p0..p1, n, j, a, lda, b, ldb, c, ldc);
        }
        p0 = p1;
    }
}

/// Columns `j..n` (fewer than 16) of [`gemm_tn_acc`] over the shared rows `p`, as one block
/// of their width, `R` rows at a time.
#[inline(always)]
#[allow(clippy::too_many_arguments, reason = "as gemm_acc")]
fn gemm_tn_narrow<const R: usize>(
    m: usize,
    p: std::ops::Range<usize>,
    n: usize,
    j: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
) {
    let mut i = 0;
    while i + R <= m {
        by_width!(n - j, gemm_tn_tile::<R>(p.clone(), i, j, a, lda, b, ldb, c, ldc));
        i += R;
    }
    while i < m {
        by_width!(n - j, gemm_tn_tile::<1>(p.clone(), i, j, a, lda, b, ldb, c, ldc));
        i += 1;
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments, reason = "as gemm_acc")]
fn gemm_tn_column_block<const R: usize, const W: usize>(
    m: usize,
    p: std::ops::Range<usize>,
    j: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
) {
    let mut i = 0;
    while i + R <= m {
        gemm_tn_tile::<R, W>(p.clone(), i, j, a, lda, b, ldb, c, ldc);
        i += R;
    }
    while i < m {
        gemm_tn_tile::<1, W>(p.clone(), i, j, a, lda, b, ldb, c, ldc);
        i += 1;
    }
}

/// The `R x W` tile of `c` at (`i`, `j`), accumulated in registers over the shared rows `p`.
#[inline(always)]
#[allow(clippy::too_many_arguments, reason = "as gemm_acc")]
#[allow(
    clippy::expect_used,
    reason = "ranges of exactly R and W elements convert to arrays; no outside input"
)]
fn gemm_tn_tile<const R: usize, const W: usize>(
    p: std::ops::Range<usize>,
    i: usize,
    j: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
) {
    let mut acc = [[0.0f32; W]; R];
    for (r, acc_r) in acc.iter_mut().enumerate() {
        acc_r.copy_from_slice(&c[(i + r) * ldc + j..(i + r) * ldc + j + W]);
    }
    for kk in p {
        let acol: &[f32; R] = a[kk * lda + i..kk * lda + i + R].try_into().expect("R values");
        let brow: &[f32; W] = b[kk * ldb + j..kk * ldb + j + W].try_into().expect("W values");
        for (acc_r, av) in acc.iter_mut().zip(acol) {
            for (s, bv) in acc_r.iter_mut().zip(brow) {
                *s = av.mul_add(*bv, *s);
            }
        }
    }
    for (r, acc_r) in acc.iter().enumerate() {
        c[(i + r) * ldc + j..(i + r) * ldc + j + W].copy_from_slice(acc_r);
    }
}

/// The AVX2 copies of the in-place kernels, with their tiles written in intrinsics.
///
/// Through the generic code, a tile of more than 4 rows of 16 columns came out with every
/// FMA reading its row of `b` from memory (three loads a cycle, the load ports' limit), so
/// the generic AVX2 copy was 4 x 16: 8 accumulators, exactly the chains that two FMA units of
/// latency 4 need, and nothing to cover a late load. Here a tile of 16 columns is [`ROWS`]
/// rows with the row of `b` loaded once per step of the shared dimension into two registers:
/// 10 accumulators, 2 of `b` and one broadcast of `a`, 13 of the 16 ymm registers. A block
/// of 8 columns left over (the 152-wide input gradient) is tiles of `2 * ROWS` rows of one
/// register, again 10 chains; rows left below a tile's height get one tile of their count,
/// the last columns below 8 the generic tiles. Both kernels work through the shared
/// dimension in chunks of [`KC`] rows, so that a column block of `b` stays in L1 while the
/// row blocks pass over it (the 400-deep input gradient's block is 25 KB whole).
///
/// Each accumulator is still one FMA chain over the shared dimension in order, starting from
/// `c` (`_mm256_fmadd_ps` rounds once, as `f32::mul_add` does, and a chunk boundary stores and
/// reloads the same `f32`), so the bits are the portable loop's.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::{
        __m256, _mm256_broadcast_ss, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_storeu_ps,
    };
    use std::ops::Range;

    /// Shared rows per chunk in both kernels here (the generic copies' [`super::KC`] is 128,
    /// measured with their tiles). With these tiles 64 rows beat 128 on the weight gradient,
    /// 18.5-19.1 ms against 19.5-20.1 (best of 30, interleaved), and matched it on the
    /// per-step products (26.7-27.5 us against 27.0-28.0 for 20 x 152 x 400).
    const KC: usize = 64;

    /// Rows of `c` per tile of 16 columns. (6 measured the same for the weight gradients,
    /// and leaves 2 of a shard's 20 rows to a smaller tile in the per-step products.)
    const ROWS: usize = 5;

    /// Calls `tile_at::<R, $v, $tn>(args)` with `R` the literal equal to `$rows` (1 to `ROWS`).
    macro_rules! by_rows {
        ($rows:expr, tile_at::<$v:ident, $tn:ident>($($arg:expr),*)) => {
            match $rows {
                1 => tile_at::<1, $v, $tn>($($arg),*),
                2 => tile_at::<2, $v, $tn>($($arg),*),
                3 => tile_at::<3, $v, $tn>($($arg),*),
                4 => tile_at::<4, $v, $tn>($($arg),*),
                5 => tile_at::<5, $v, $tn>($($arg),*),
                r => unreachable!("a tile is 1 to {ROWS} rows, not {r}"),
            }
        };
    }

    /// [`super::gemm_acc`] on AVX2 and FMA: column blocks of 16 (then one of 8), and within
    /// each, chunk after chunk of the shared dimension, every row block. (Without the chunks
    /// the 20 x 400 x 152 input gradient took 31.9-32.4 us, with them 27.4-28.3.)
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments, reason = "as gemm_acc")]
    pub(super) fn gemm_acc(
        m: usize,
        k: usize,
        n: usize,
        a: &[f32],
        lda: usize,
        b: &[f32],
        ldb: usize,
        c: &mut [f32],
        ldc: usize,
    ) {
        if k == 0 {
            return;
        }
        let mut j = 0;
        while j + 8 <= n {
            let v = if j + 16 <= n { 2 } else { 1 };
            let mut p0 = 0;
            while p0 < k {
                let p1 = (p0 + KC).min(k);
                if v == 2 {
                    column::<2, false>(m, p0..p1, j, a, lda, b, ldb, c, ldc);
                } else {
                    column::<1, false>(m, p0..p1, j, a, lda, b, ldb, c, ldc);
                }
                p0 = p1;
            }
            j += 8 * v;
        }
        if j < n {
            super::gemm_acc_narrow::<4>(m, k, n, j, a, lda, b, ldb, c, ldc);
        }
    }

    /// [`super::gemm_tn_acc`] on AVX2 and FMA: chunks of the shared dimension, and within a
    /// chunk column blocks of 16 (then one of 8), and within each every row block.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments, reason = "as gemm_acc")]
    pub(super) fn gemm_tn_acc(
        m: usize,
        k: usize,
        n: usize,
        a: &[f32],
        lda: usize,
        b: &[f32],
        ldb: usize,
        c: &mut [f32],
        ldc: usize,
    ) {
        let mut p0 = 0;
        while p0 < k {
            let p1 = (p0 + KC).min(k);
            let mut j = 0;
            while j + 16 <= n {
                column::<2, true>(m, p0..p1, j, a, lda, b, ldb, c, ldc);
                j += 16;
            }
            if j + 8 <= n {
                column::<1, true>(m, p0..p1, j, a, lda, b, ldb, c, ldc);
                j += 8;
            }
            if j < n {
                super::gemm_tn_narrow::<4>(m, p0..p1, n, j, a, lda, b, ldb, c, ldc);
            }
            p0 = p1;
        }
    }

    /// Every tile of the column block of `V` registers at `j` over the shared rows `p` (not
    /// empty): of [`gemm_acc`], or with `TN` of [`gemm_tn_acc`].
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    #[allow(clippy::too_many_arguments, reason = "as gemm_acc")]
    fn column<const V: usize, const TN: bool>(
        m: usize,
        p: Range<usize>,
        j: usize,
        a: &[f32],
        lda: usize,
        b: &[f32],
        ldb: usize,
        c: &mut [f32],
        ldc: usize,
    ) {
        let mut i = 0;
        while i < m {
            if V == 1 && m - i >= 2 * ROWS {
                tile_at::<{ 2 * ROWS }, 1, TN>(p.clone(), i, j, a, lda, b, ldb, c, ldc);
                i += 2 * ROWS;
                continue;
            }
            let r = (m - i).min(ROWS);
            by_rows!(r, tile_at::<V, TN>(p.clone(), i, j, a, lda, b, ldb, c, ldc));
            i += r;
        }
    }

    /// The `R x 8V` tile at (`i`, `j`) over the shared rows `p` (not empty): of [`gemm_acc`]
    /// (`a` is `m x k`, row `i + r` read from column `p.start`), or with `TN` of
    /// [`gemm_tn_acc`] (`a` is `k x m`, rows `p` read from column `i`).
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    #[allow(clippy::too_many_arguments, reason = "as gemm_acc")]
    fn tile_at<const R: usize, const V: usize, const TN: bool>(
        p: Range<usize>,
        i: usize,
        j: usize,
        a: &[f32],
        lda: usize,
        b: &[f32],
        ldb: usize,
        c: &mut [f32],
        ldc: usize,
    ) {
        // (first value read, one past the last, row stride, step stride) of `a`.
        let (a_start, a_end, a_row, a_step) = if TN {
            (p.start * lda + i, (p.end - 1) * lda + i + R, 1, lda)
        } else {
            (i * lda + p.start, (i + R - 1) * lda + p.end, lda, 1)
        };
        // Inside the slices by the entry checks of `gemm_acc` and `gemm_tn_acc`, checked again
        // because the tile reads and writes by pointer.
        assert!(
            a_end <= a.len()
                && (p.end - 1) * ldb + j + 8 * V <= b.len()
                && (i + R - 1) * ldc + j + 8 * V <= c.len(),
            "an AVX2 tile at ({i}, {j}) outside the slices"
        );
        let (a0, b0) = (&a[a_start..], &b[p.start * ldb + j..]);
        // SAFETY: the assert bounds every read and write of the tile; the CPU has AVX2 and FMA.
        unsafe {
            tile::<R, V>(
                p.len(),
                a0.as_ptr(),
                a_row,
                a_step,
                b0.as_ptr(),
                ldb,
                c[i * ldc + j..].as_mut_ptr(),
                ldc,
            )
        }
    }

    /// `c[r][0..8V] += sum over p of a(r, p) * b[p][0..8V]` for `r` in `0..R`, one FMA chain
    /// per value over `p` in order, where `a(r, p)` is `a[r * a_row + p * a_step]` (so `a` is
    /// read as stored, `a_step` 1, or transposed, `a_row` 1).
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA; `a`, `b` and `c` are valid for every index the loop reaches.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    #[allow(clippy::too_many_arguments, reason = "the tile's pointers and strides")]
    unsafe fn tile<const R: usize, const V: usize>(
        k: usize,
        a: *const f32,
        a_row: usize,
        a_step: usize,
        b: *const f32,
        ldb: usize,
        c: *mut f32,
        ldc: usize,
    ) {
        // SAFETY (every pointer below): inside the caller's bounds, by this function's contract.
        unsafe {
            let mut acc: [[__m256; V]; R] =
                std::array::from_fn(|r| std::array::from_fn(|v| _mm256_loadu_ps(c.add(r * ldc + 8 * v))));
            for p in 0..k {
                let br = b.add(p * ldb);
                let bv: [__m256; V] = std::array::from_fn(|v| _mm256_loadu_ps(br.add(8 * v)));
                let ap = a.add(p * a_step);
                for (r, acc_r) in acc.iter_mut().enumerate() {
                    let av = _mm256_broadcast_ss(&*ap.add(r * a_row));
                    for (s, bv) in acc_r.iter_mut().zip(&bv) {
                        *s = _mm256_fmadd_ps(av, *bv, *s);
                    }
                }
            }
            for (r, acc_r) in acc.iter().enumerate() {
                for (v, s) in acc_r.iter().enumerate() {
                    _mm256_storeu_ps(c.add(r * ldc + 8 * v), *s);
                }
            }
        }
    }
}

/// `out = a^T`: `a` is `rows x cols` row-major, `out` becomes `cols x rows`.
pub fn transpose(a: &[f32], rows: usize, cols: usize, out: &mut Vec<f32>) {
    assert_eq!(a.len(), rows * cols, "transpose: a is not {rows}x{cols}");
    out.clear();
    out.resize(rows * cols, 0.0);
    for (r, row) in a.chunks_exact(cols).enumerate() {
        for (cc, v) in row.iter().enumerate() {
            out[cc * rows + r] = *v;
        }
    }
}

/// `exp(x)`, Cephes' single-precision polynomial; branch-free so it vectorises.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // max/min rather than clamp, and the unchecked conversion below: clamp's NaN rule and the
    // saturating `as i32` kept the loop scalar (the LSTM cell was 14% of a training epoch).
    // max/min send NaN to -87.3, so the result is NaN again at the end.
    let nan = x.is_nan();
    #[allow(clippy::manual_clamp, reason = "clamp keeps NaN and does not vectorise; see above")]
    let x = x.max(-87.3).min(88.3);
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
    // SAFETY: n is an integer in [-126, 127] (x was clamped and is not NaN).
    let n = unsafe { n.to_int_unchecked::<i32>() };
    let v = y * f32::from_bits(((n + 127) as u32) << 23);
    if nan {
        f32::NAN
    } else {
        v
    }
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
    if has_avx512() {
        // SAFETY: the CPU has AVX-512F and FMA. The copies compute the same bits: each value
        // goes through the same IEEE operations whatever the vector width.
        unsafe { lstm_cell_avx512(z, c_prev, c, tc, h) }
    } else if has_avx2() {
        // SAFETY: as above.
        unsafe { lstm_cell_avx2(z, c_prev, c, tc, h) }
    } else {
        lstm_cell_portable(z, c_prev, c, tc, h)
    }
}

/// Units the cell loops' vector bodies take at once (8 under AVX2). The units past the last
/// multiple of it go through the same loop again on copies padded with zeros to exactly
/// `CELL_LANES`, which the compiler vectorises too. (As a scalar tail, the last 4 of 100 units
/// ran one unit at a time: the cell and its gradient fell from 7.5% and 4.2% of a `bench
/// train` profile to 6.3% and 3.9% with the padded block.)
const CELL_LANES: usize = 8;

#[inline(always)]
fn lstm_cell_portable(z: &mut [f32], c_prev: &[f32], c: &mut [f32], tc: &mut [f32], h: &mut [f32]) {
    let n = c_prev.len();
    let full = n - n % CELL_LANES;
    let (zi, rest) = z.split_at_mut(n);
    let (zf, rest) = rest.split_at_mut(n);
    let (zg, zo) = rest.split_at_mut(n);
    cell_units(
        [&mut zi[..full], &mut zf[..full], &mut zg[..full], &mut zo[..full]],
        &c_prev[..full],
        [&mut c[..full], &mut tc[..full], &mut h[..full]],
    );
    if full < n {
        let t = n - full;
        let pad = |src: &[f32]| {
            let mut b = [0.0f32; CELL_LANES];
            b[..t].copy_from_slice(src);
            b
        };
        let mut g = [pad(&zi[full..]), pad(&zf[full..]), pad(&zg[full..]), pad(&zo[full..])];
        let cp = pad(&c_prev[full..]);
        let mut out = [[0.0f32; CELL_LANES]; 3];
        let [gi, gf, gg, go] = &mut g;
        let [oc, ot, oh] = &mut out;
        cell_units([gi, gf, gg, go], &cp, [oc, ot, oh]);
        for (dst, b) in [&mut *zi, zf, zg, zo, c, tc, h].into_iter().zip(g.iter().chain(&out)) {
            dst[full..].copy_from_slice(&b[..t]);
        }
    }
}

/// The cell over equally long slices: `gates` (`i f g o`) activated in place, `out` = `c`,
/// `tanh(c)`, `h`. Each gate is a pass of its own, then the cell state: a pass's iterations
/// are short and independent, so the compiler interleaves several vectors of them, where one
/// loop doing a unit's four gates and its state was a dependency chain two `exp`s and two
/// divisions deep (20 rows of 100 units: 8.5 us against 10.1, the same bits).
#[inline(always)]
fn cell_units(gates: [&mut [f32]; 4], c_prev: &[f32], out: [&mut [f32]; 3]) {
    let [zi, zf, zg, zo] = gates;
    let [c, tc, h] = out;
    let n = c_prev.len();
    let (zi, zf, zg, zo, c, tc, h) =
        (&mut zi[..n], &mut zf[..n], &mut zg[..n], &mut zo[..n], &mut c[..n], &mut tc[..n], &mut h[..n]);
    for gate in [&mut *zi, &mut *zf, &mut *zo] {
        for v in gate.iter_mut() {
            *v = sigmoid(*v);
        }
    }
    for v in zg.iter_mut() {
        *v = tanh(*v);
    }
    for j in 0..n {
        let cc = zf[j] * c_prev[j] + zi[j] * zg[j];
        let t = tanh(cc);
        c[j] = cc;
        tc[j] = t;
        h[j] = zo[j] * t;
    }
}

/// The gradient through one LSTM cell for one row: from the gates (activated, `i f g o`),
/// the previous cell state, `tanh(c)`, and the hidden state's gradient in two parts (from the
/// loss at this step, and from the next step), writes the pre-activations' gradient `dz` and
/// turns `dc` (the cell state's gradient from the next step) into the previous cell's.
pub fn lstm_cell_grad(
    gates: &[f32],
    c_prev: &[f32],
    tc: &[f32],
    dh_loss: &[f32],
    dh_next: &[f32],
    dc: &mut [f32],
    dz: &mut [f32],
) {
    let n = c_prev.len();
    assert!(
        gates.len() == 4 * n
            && dz.len() == 4 * n
            && [tc.len(), dh_loss.len(), dh_next.len(), dc.len()] == [n; 4],
        "lstm_cell_grad: sizes"
    );
    if has_avx512() {
        // SAFETY: the CPU has AVX-512F and FMA.
        unsafe { lstm_cell_grad_avx512(gates, c_prev, tc, dh_loss, dh_next, dc, dz) }
    } else if has_avx2() {
        // SAFETY: the CPU has AVX2 and FMA.
        unsafe { lstm_cell_grad_avx2(gates, c_prev, tc, dh_loss, dh_next, dc, dz) }
    } else {
        lstm_cell_grad_portable(gates, c_prev, tc, dh_loss, dh_next, dc, dz)
    }
}

#[inline(always)]
fn lstm_cell_grad_portable(
    gates: &[f32],
    c_prev: &[f32],
    tc: &[f32],
    dh_loss: &[f32],
    dh_next: &[f32],
    dc: &mut [f32],
    dz: &mut [f32],
) {
    let n = c_prev.len();
    let full = n - n % CELL_LANES;
    let (gi, rest) = gates.split_at(n);
    let (gf, rest) = rest.split_at(n);
    let (gg, go) = rest.split_at(n);
    let (dzi, rest) = dz.split_at_mut(n);
    let (dzf, rest) = rest.split_at_mut(n);
    let (dzg, dzo) = rest.split_at_mut(n);
    // `cell_grad_units` takes its length from `dc`. (No `array::map` here: it was not inlined
    // into the target-feature copy, and its calls took a fifth of the gradient's time.)
    let ins = [gi, gf, gg, go, c_prev, tc, dh_loss, dh_next];
    cell_grad_units(
        ins,
        &mut dc[..full],
        [&mut dzi[..full], &mut dzf[..full], &mut dzg[..full], &mut dzo[..full]],
    );
    if full < n {
        let t = n - full;
        let mut padded = [[0.0f32; CELL_LANES]; 8];
        for (p, src) in padded.iter_mut().zip(ins) {
            p[..t].copy_from_slice(&src[full..]);
        }
        let mut dcp = [0.0f32; CELL_LANES];
        dcp[..t].copy_from_slice(&dc[full..]);
        let mut dzp = [[0.0f32; CELL_LANES]; 4];
        let [a, b, c, d, e, f, g, h] = &padded;
        let [di, df, dg, dout] = &mut dzp;
        cell_grad_units([a, b, c, d, e, f, g, h], &mut dcp, [di, df, dg, dout]);
        for (dst, b) in [dzi, dzf, dzg, dzo, dc].into_iter().zip(dzp.iter().chain([&dcp])) {
            dst[full..].copy_from_slice(&b[..t]);
        }
    }
}

/// The cell's gradient over equally long slices: `ins` = the gates `i f g o`, `c_prev`,
/// `tanh(c)`, `dh_loss`, `dh_next`; `dc` in and out; `dz` = the gates' `i f g o` gradient.
#[inline(always)]
fn cell_grad_units(ins: [&[f32]; 8], dc: &mut [f32], dz: [&mut [f32]; 4]) {
    let [gi, gf, gg, go, c_prev, tc, dh_loss, dh_next] = ins;
    let [dzi, dzf, dzg, dzo] = dz;
    let n = dc.len();
    let (gi, gf, gg, go, c_prev, tc, dh_loss, dh_next) =
        (&gi[..n], &gf[..n], &gg[..n], &go[..n], &c_prev[..n], &tc[..n], &dh_loss[..n], &dh_next[..n]);
    let (dzi, dzf, dzg, dzo) = (&mut dzi[..n], &mut dzf[..n], &mut dzg[..n], &mut dzo[..n]);
    for j in 0..n {
        let dh = dh_loss[j] + dh_next[j];
        let (ig, fg, g, og) = (gi[j], gf[j], gg[j], go[j]);
        let t = tc[j];
        let d = dc[j] + dh * og * (1.0 - t * t);
        dzi[j] = d * g * ig * (1.0 - ig);
        dzf[j] = d * c_prev[j] * fg * (1.0 - fg);
        dzg[j] = d * ig * (1.0 - g * g);
        dzo[j] = dh * t * og * (1.0 - og);
        dc[j] = d * fg;
    }
}

multiversion!(lstm_cell_avx2, lstm_cell_portable, (z: &mut [f32], c_prev: &[f32], c: &mut [f32], tc: &mut [f32], h: &mut [f32]));
multiversion!(lstm_cell_avx512, "avx512f,fma", lstm_cell_portable, (z: &mut [f32], c_prev: &[f32], c: &mut [f32], tc: &mut [f32], h: &mut [f32]));
multiversion!(lstm_cell_grad_avx2, lstm_cell_grad_portable, (gates: &[f32], c_prev: &[f32], tc: &[f32], dh_loss: &[f32], dh_next: &[f32], dc: &mut [f32], dz: &mut [f32]));
multiversion!(lstm_cell_grad_avx512, "avx512f,fma", lstm_cell_grad_portable, (gates: &[f32], c_prev: &[f32], tc: &[f32], dh_loss: &[f32], dh_next: &[f32], dc: &mut [f32], dz: &mut [f32]));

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
        assert!(exp(f32::NAN).is_nan() && sigmoid(f32::NAN).is_nan() && tanh(f32::NAN).is_nan());
        assert_eq!((exp(f32::INFINITY), exp(f32::NEG_INFINITY)), (exp(88.3), exp(-87.3)));
        assert!(sigmoid(1000.0) == 1.0 && tanh(1000.0) == 1.0 && tanh(-1000.0) == -1.0);
        let mut v: Vec<f32> = (0..37).map(|i| i as f32 * 0.3 - 5.0).collect();
        let want: Vec<f32> = v.iter().map(|x| tanh(*x)).collect();
        tanh_in_place(&mut v);
        assert_eq!(v, want, "the AVX2 copy computes the same values");
    }

    type Kernel = fn(usize, usize, usize, &[f32], usize, &[f32], usize, &mut [f32], usize);
    /// Checks an in-place kernel (`a` stored `m x k`, or `k x m` with `trans_a`) against the
    /// plain fused loop bit for bit, in its dispatched, its portable and (where the CPU has
    /// AVX2, since a CPU with AVX-512 dispatches past it) its AVX2 copy, and against sgemm.
    /// `avx2` may assume AVX2 and FMA: it is called only on a CPU with both.
    fn check_in_place_kernel(
        trans_a: bool,
        shapes: &[(usize, usize, usize)],
        dispatched: Kernel,
        portable: Kernel,
        avx2: Kernel,
    ) {
        let mut copies: Vec<(&str, Kernel)> =
            vec![("the dispatched copy", dispatched), ("the portable copy", portable)];
        if has_avx2() {
            copies.push(("the AVX2 copy", avx2));
        }
        for &(m, k, n) in shapes {
            let (lda, ldb, ldc) = (if trans_a { m + 3 } else { k + 3 }, n + 5, n + 2);
            let a_rows = if trans_a { k.max(1) } else { m };
            let a: Vec<f32> = (0..a_rows * lda).map(|i| (i as f32 * 0.37).sin()).collect();
            let b: Vec<f32> = (0..k.max(1) * ldb).map(|i| (i as f32 * 0.71).cos()).collect();
            let c0: Vec<f32> = (0..m * ldc).map(|i| (i as f32 * 0.11).sin()).collect();
            let a_at = |i: usize, p: usize| if trans_a { a[p * lda + i] } else { a[i * lda + p] };
            let mut want = c0.clone();
            for i in 0..m {
                for j in 0..n {
                    let mut s = want[i * ldc + j];
                    for p in 0..k {
                        s = a_at(i, p).mul_add(b[p * ldb + j], s);
                    }
                    want[i * ldc + j] = s;
                }
            }
            let mut c = c0.clone();
            for (name, copy) in &copies {
                c.copy_from_slice(&c0);
                copy(m, k, n, &a, lda, &b, ldb, &mut c, ldc);
                assert_eq!(c, want, "{m}x{k}x{n}: {name}");
            }
            let mut gemm_c: Vec<f32> = (0..m * n).map(|x| c0[(x / n) * ldc + x % n]).collect();
            let packed_a: Vec<f32> = if trans_a {
                (0..k * m).map(|x| a[(x / m) * lda + x % m]).collect()
            } else {
                (0..m * k).map(|x| a[(x / k.max(1)) * lda + x % k.max(1)]).collect()
            };
            let packed_b: Vec<f32> = (0..k * n).map(|x| b[(x / n) * ldb + x % n]).collect();
            let op_a = if trans_a { Op::T } else { Op::N };
            gemm(m, k, n, 1.0, &packed_a, op_a, &packed_b, Op::N, 1.0, &mut gemm_c);
            for (x, g) in gemm_c.iter().enumerate() {
                let v = c[(x / n) * ldc + x % n];
                assert!((v - g).abs() < 1e-3 * (1.0 + g.abs()), "{m}x{k}x{n}: {v} vs sgemm {g}");
            }
        }
    }

    #[test]
    fn gemm_acc_gives_the_bits_of_the_plain_fused_loop_for_every_shape_and_stride() {
        // Odd sizes reach every tail: rows beyond the blocks of 10, 5 and 4, columns beyond the
        // blocks of 32, 16 and 8; the strides read a sub-matrix, as the backward pass does.
        // (20 x 400 x 152 is the input gradient, with a block of 8 columns after the 16s.)
        let shapes = [
            (20, 152, 400),
            (20, 400, 152),
            (20, 400, 100),
            (23, 300, 9),
            (7, 19, 83),
            (1, 3, 1),
            (5, 64, 4),
            (3, 0, 5),
        ];
        // SAFETY (the call in the closure): the check calls it only on a CPU with AVX2 and FMA.
        #[cfg(target_arch = "x86_64")]
        let avx2: Kernel =
            |m, k, n, a, lda, b, ldb, c, ldc| unsafe { avx2::gemm_acc(m, k, n, a, lda, b, ldb, c, ldc) };
        #[cfg(not(target_arch = "x86_64"))]
        let avx2: Kernel = gemm_acc_blocks::<4, 16>;
        check_in_place_kernel(false, &shapes, gemm_acc, gemm_acc_blocks::<4, 16>, avx2);
    }

    #[test]
    fn gemm_tn_acc_gives_the_bits_of_the_plain_fused_loop_for_every_shape_and_stride() {
        // Shared dimensions over one chunk and not a multiple of it, and the shapes of the
        // weight gradients (152 x 400, 100 x 52, 64 x 4).
        let shapes = [
            (152, 600, 400),
            (100, 257, 52),
            (64, 300, 4),
            (23, 300, 9),
            (12, 130, 24),
            (7, 19, 83),
            (1, 3, 1),
            (3, 0, 5),
        ];
        // SAFETY (the call in the closure): the check calls it only on a CPU with AVX2 and FMA.
        #[cfg(target_arch = "x86_64")]
        let avx2: Kernel =
            |m, k, n, a, lda, b, ldb, c, ldc| unsafe { avx2::gemm_tn_acc(m, k, n, a, lda, b, ldb, c, ldc) };
        #[cfg(not(target_arch = "x86_64"))]
        let avx2: Kernel = gemm_tn_chunks::<4, 16>;
        check_in_place_kernel(true, &shapes, gemm_tn_acc, gemm_tn_chunks::<4, 16>, avx2);
    }

    #[test]
    fn lstm_cell_and_its_gradient_give_the_bits_of_one_unit_at_a_time() {
        // Widths with and without a padded last block, and one that is only that block.
        for n in [100, 8, 3, 17] {
            let z0: Vec<f32> = (0..4 * n).map(|i| (i as f32 * 0.173).sin() * 6.0).collect();
            let c_prev: Vec<f32> = (0..n).map(|i| (i as f32 * 0.41).cos() * 2.0).collect();
            let (mut gates, mut c, mut tc, mut h) = (z0.clone(), vec![0.0; n], vec![0.0; n], vec![0.0; n]);
            for j in 0..n {
                let (ig, fg) = (sigmoid(z0[j]), sigmoid(z0[n + j]));
                let (gg, og) = (tanh(z0[2 * n + j]), sigmoid(z0[3 * n + j]));
                (gates[j], gates[n + j], gates[2 * n + j], gates[3 * n + j]) = (ig, fg, gg, og);
                c[j] = fg * c_prev[j] + ig * gg;
                tc[j] = tanh(c[j]);
                h[j] = og * tc[j];
            }
            let want = (gates.clone(), c, tc.clone(), h);
            type Cell = fn(&mut [f32], &[f32], &mut [f32], &mut [f32], &mut [f32]);
            for (name, cell) in [("dispatched", lstm_cell as Cell), ("portable", lstm_cell_portable)] {
                let (mut z, mut c, mut tc, mut h) = (z0.clone(), vec![0.0; n], vec![0.0; n], vec![0.0; n]);
                cell(&mut z, &c_prev, &mut c, &mut tc, &mut h);
                assert_eq!((z, c, tc, h), want, "n={n}: the {name} cell");
            }

            let dh_loss: Vec<f32> = (0..n).map(|i| (i as f32 * 0.29).sin()).collect();
            let dh_next: Vec<f32> = (0..n).map(|i| (i as f32 * 0.53).cos()).collect();
            let dc0: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin() * 0.5).collect();
            let (mut want_dc, mut want_dz) = (dc0.clone(), vec![0.0; 4 * n]);
            for j in 0..n {
                let dh = dh_loss[j] + dh_next[j];
                let (ig, fg, g, og) = (gates[j], gates[n + j], gates[2 * n + j], gates[3 * n + j]);
                let d = dc0[j] + dh * og * (1.0 - tc[j] * tc[j]);
                want_dz[j] = d * g * ig * (1.0 - ig);
                want_dz[n + j] = d * c_prev[j] * fg * (1.0 - fg);
                want_dz[2 * n + j] = d * ig * (1.0 - g * g);
                want_dz[3 * n + j] = dh * tc[j] * og * (1.0 - og);
                want_dc[j] = d * fg;
            }
            type Grad = fn(&[f32], &[f32], &[f32], &[f32], &[f32], &mut [f32], &mut [f32]);
            for (name, grad) in
                [("dispatched", lstm_cell_grad as Grad), ("portable", lstm_cell_grad_portable)]
            {
                let (mut dc, mut dz) = (dc0.clone(), vec![0.0; 4 * n]);
                grad(&gates, &c_prev, &tc, &dh_loss, &dh_next, &mut dc, &mut dz);
                assert_eq!((dc, dz), (want_dc.clone(), want_dz.clone()), "n={n}: the {name} gradient");
            }
        }
    }

    #[test]
    fn transpose_swaps_rows_and_columns() {
        let a: Vec<f32> = (0..6).map(|i| i as f32).collect();
        let mut t = Vec::new();
        transpose(&a, 2, 3, &mut t);
        assert_eq!(t, [0.0, 3.0, 1.0, 4.0, 2.0, 5.0]);
    }

    #[test]
    fn column_blocks_cover_each_column_once_in_order() {
        for n in [0, 1, 7, 8, 15, 16, 31, 32, 48, 63, 64, 100, 127, 400] {
            let blocks: Vec<_> = column_blocks(n).collect();
            let mut next = 0;
            for &(j, width) in &blocks {
                assert_eq!(j, next, "n={n}: {blocks:?}");
                assert!(width > 0 && stored_width(width) <= 64, "n={n}: {blocks:?}");
                next += width;
            }
            assert_eq!(next, n, "n={n}: {blocks:?}");
        }
        assert_eq!(column_blocks(400).collect::<Vec<_>>().len(), 7, "6 of 64 and one of 16");
        assert_eq!(column_blocks(52).collect::<Vec<_>>(), [(0, 32), (32, 16), (48, 4)]);
    }

    #[test]
    fn vec_mat_gives_the_plain_loops_bits() {
        for n in [1, 4, 8, 10, 13, 32, 45, 52, 57, 64, 100, 128, 400] {
            let k = 19;
            let x: Vec<f32> = (0..k).map(|i| (i as f32).sin()).collect();
            let w: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.13).cos()).collect();
            let bias: Vec<f32> = (0..n).map(|i| i as f32 * 0.01).collect();
            let mut want = bias.clone();
            for (kk, &xv) in x.iter().enumerate() {
                for (o, wv) in want.iter_mut().zip(&w[kk * n..(kk + 1) * n]) {
                    *o = xv.mul_add(*wv, *o);
                }
            }
            let packed = PackedMat::pack(&w, k, n);
            assert_eq!((packed.rows(), packed.cols()), (k, n));
            type VecMat = fn(&[f32], &PackedMat, &[f32], &mut [f32]);
            for (name, vec_mat) in [("dispatched", vec_mat as VecMat), ("portable", vec_mat_portable)] {
                let mut out = vec![0.0; n];
                vec_mat(&x, &packed, &bias, &mut out);
                assert_eq!(out, want, "n={n}: the {name} copy");
            }
        }
    }
}
