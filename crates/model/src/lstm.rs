//! The attention-LSTM: modality attention, one LSTM layer, a linear head predicting the input
//! two ticks ahead, the weighted MSE plus the loop constraint, and its exact gradient.
//!
//! Shapes (B sequences, T steps, I inputs, H hidden, A attention hidden, M modalities):
//! - attention: `alpha(t) = softmax(W2 tanh(W1 [h(t-1); x(t)] + b1) + b2)`, `M` weights, each
//!   multiplying its modality's inputs: `xw(t)`;
//! - LSTM: `z = [h(t-1); xw(t)] W + b`, gates `i f g o` (each `H` wide, in that order);
//! - head: `y(t) = h(t) Wy + by`, compared with the target (the input at `t + 2`).
//!
//! Every buffer is time-major (`row = t * B + b`), so a step's rows are contiguous for the
//! per-step GEMMs and all steps together form one matrix for the weight-gradient GEMMs, which
//! are done once after the time loop instead of once per step.

use blindswitch_inputs::Modality;
use serde::{Deserialize, Serialize};

use crate::kernels::{
    add_column_sums, gemm_acc, gemm_tn_acc, lstm_cell, lstm_cell_grad, tanh_in_place, transpose, vec_mat,
    PackedMat,
};
use crate::params::Params;

/// The attention-LSTM's shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LstmArch {
    /// Input runs, in order: (modality, channels). Their sum is the input size.
    pub modalities: Vec<(Modality, usize)>,
    /// LSTM hidden size.
    pub hidden: usize,
    /// Modality attention on or off.
    pub attention: bool,
    /// Width of the attention MLP's hidden layer.
    pub attention_hidden: usize,
    /// Share of each modality's weight that does not depend on the attention: the weight of
    /// modality m is `floor / M + (1 - floor) * softmax(...)_m`. 0 is the paper's attention.
    /// Without a floor the softmax can saturate on one modality, after which the others get
    /// no gradient at all and stay switched off.
    #[serde(default)]
    pub attention_floor: f32,
    /// Factor on every attention weight where it multiplies its modality. 1 is the paper's
    /// attention: the weights sum to 1, so uniform attention scales each modality down by
    /// 1/M. With M, uniform attention leaves the inputs as they are without attention. The
    /// model class is the same (the LSTM's input weights absorb a constant); what changes is
    /// the scale at which the optimiser has to find those weights.
    #[serde(default = "unit_gain")]
    pub attention_gain: f32,
}

fn unit_gain() -> f32 {
    1.0
}

impl LstmArch {
    /// The weight a modality gets from its softmax attention `a`.
    pub fn attention_weight(&self, a: f32) -> f32 {
        let m = self.modalities.len().max(1) as f32;
        self.attention_floor / m + (1.0 - self.attention_floor) * a
    }

    /// Input (and output) size.
    pub fn inputs(&self) -> usize {
        self.modalities.iter().map(|(_, n)| n).sum()
    }

    /// Which modality (index into `modalities`) each input channel belongs to.
    pub fn channel_modality(&self) -> Vec<usize> {
        self.modalities.iter().enumerate().flat_map(|(m, (_, n))| std::iter::repeat_n(m, *n)).collect()
    }

    /// The parameter tensors, in file order.
    pub fn param_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let (i, h, a, m) = (self.inputs(), self.hidden, self.attention_hidden, self.modalities.len());
        let mut out = Vec::new();
        if self.attention {
            out.push(("attn.w1.w".into(), vec![h + i, a]));
            out.push(("attn.w1.b".into(), vec![a]));
            out.push(("attn.w2.w".into(), vec![a, m]));
            out.push(("attn.w2.b".into(), vec![m]));
        }
        out.push(("lstm.w".into(), vec![h + i, 4 * h]));
        out.push(("lstm.b".into(), vec![4 * h]));
        out.push(("head.w".into(), vec![h, i]));
        out.push(("head.b".into(), vec![i]));
        out
    }

    /// Fresh parameters: uniform weights, zero biases but the forget gate's (1, so the cell
    /// remembers by default).
    pub fn init(&self, seed: u64) -> Params {
        let mut p = Params::zeros(&self.param_shapes());
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
        p.init_uniform(&mut rng);
        let b = p.range("lstm.b");
        let h = self.hidden;
        for v in &mut p.data[b.start + h..b.start + 2 * h] {
            *v = 1.0;
        }
        p
    }
}

/// Where each tensor lies in the flat buffer (resolved once, not by name per step).
#[derive(Debug, Clone)]
struct Idx {
    w1: std::ops::Range<usize>,
    b1: std::ops::Range<usize>,
    w2: std::ops::Range<usize>,
    b2: std::ops::Range<usize>,
    w: std::ops::Range<usize>,
    b: std::ops::Range<usize>,
    wy: std::ops::Range<usize>,
    by: std::ops::Range<usize>,
}

impl Idx {
    fn new(arch: &LstmArch, p: &Params) -> Self {
        let opt = |n: &str| if arch.attention { p.range(n) } else { 0..0 };
        Self {
            w1: opt("attn.w1.w"),
            b1: opt("attn.w1.b"),
            w2: opt("attn.w2.w"),
            b2: opt("attn.w2.b"),
            w: p.range("lstm.w"),
            b: p.range("lstm.b"),
            wy: p.range("head.w"),
            by: p.range("head.b"),
        }
    }
}

/// A batch of sequences, time-major, as one training shard sees it.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    /// Sequences.
    pub batch: usize,
    /// Steps (padded length).
    pub steps: usize,
    /// `[T][B][I]` inputs (noised in training).
    pub inputs: Vec<f32>,
    /// `[T][B][I]` targets (the clean input two steps later).
    pub targets: Vec<f32>,
    /// `[T][B]`: 1 where the target exists and counts, else 0.
    pub loss_mask: Vec<f32>,
    /// Per sequence, its sub-task segments as (first step, last step), for the constraint.
    pub segments: Vec<Vec<(usize, usize)>>,
}

/// How a batch's loss is formed.
#[derive(Debug, Clone)]
pub struct LossConfig {
    /// Weight of each output channel in the MSE.
    pub channel_weights: Vec<f32>,
    /// Strength of the loop constraint (0 = off).
    pub gamma: f32,
    /// The MSE is divided by this (the counted steps of the whole batch, over all shards,
    /// times the sum of the channel weights).
    pub mse_norm: f32,
    /// The constraint is divided by this (the sequences of the whole batch).
    pub constraint_norm: f32,
}

impl LossConfig {
    /// The normalisers for a batch split into `shards`.
    pub fn for_shards(channel_weights: Vec<f32>, gamma: f32, shards: &[Batch]) -> Self {
        let steps: f32 = shards.iter().map(|s| s.loss_mask.iter().sum::<f32>()).sum();
        let seqs: usize = shards.iter().map(|s| s.batch).sum();
        let wsum: f32 = channel_weights.iter().sum();
        Self {
            channel_weights,
            gamma,
            mse_norm: (steps * wsum).max(1e-12),
            constraint_norm: seqs.max(1) as f32,
        }
    }
}

/// A loss, in its parts.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LossParts {
    /// Weighted MSE.
    pub mse: f64,
    /// `gamma * sum ||h(end) - h(start)||^2`, normalised.
    pub constraint: f64,
    /// The unweighted loop gap `sum ||h(end) - h(start)||` over all segments (a diagnostic,
    /// computed whether or not the constraint is on).
    pub loop_gap: f64,
    /// Number of segments in `loop_gap`.
    pub segments: usize,
}

impl LossParts {
    /// The total loss.
    pub fn total(&self) -> f64 {
        self.mse + self.constraint
    }

    /// Adds another shard's parts.
    pub fn add(&mut self, o: &LossParts) {
        self.mse += o.mse;
        self.constraint += o.constraint;
        self.loop_gap += o.loop_gap;
        self.segments += o.segments;
    }
}

/// Reusable buffers of one shard's forward and backward pass.
#[derive(Debug, Default)]
pub struct Workspace {
    xa: Vec<f32>,
    u: Vec<f32>,
    alpha: Vec<f32>,
    xl: Vec<f32>,
    gates: Vec<f32>,
    c: Vec<f32>,
    tc: Vec<f32>,
    h: Vec<f32>,
    y: Vec<f32>,
    dy: Vec<f32>,
    dh_all: Vec<f32>,
    dz: Vec<f32>,
    dpre: Vec<f32>,
    ds: Vec<f32>,
    dxl: Vec<f32>,
    dh: Vec<f32>,
    dc: Vec<f32>,
    /// The transposed weights of the per-step products of the backward pass.
    wt: Vec<f32>,
    w1t: Vec<f32>,
    w2t: Vec<f32>,
    wyt: Vec<f32>,
}

/// `out = softmax(logits)`, shifted by the largest logit so it cannot overflow.
fn softmax(logits: &[f32], out: &mut [f32]) {
    let mx = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for (a, v) in out.iter_mut().zip(logits) {
        *a = (v - mx).exp();
        sum += *a;
    }
    for a in out.iter_mut() {
        *a /= sum;
    }
}

/// `v` as `n` zeros.
fn sized(v: &mut Vec<f32>, n: usize) {
    v.clear();
    v.resize(n, 0.0);
}

/// `v` with `n` values whatever they hold, for a buffer the pass writes in full before it
/// reads it (zeroing them all was 6% of an epoch).
fn resized(v: &mut Vec<f32>, n: usize) {
    v.resize(n, 0.0);
}

/// The attention-LSTM with its parameters.
#[derive(Debug, Clone)]
pub struct AttnLstm {
    /// Shape.
    pub arch: LstmArch,
    /// Parameters.
    pub params: Params,
    idx: Idx,
    modality_of: Vec<usize>,
}

impl AttnLstm {
    /// Wraps parameters of this shape.
    ///
    /// # Panics
    /// If `params` lacks a tensor of the shape (loaders check shapes before).
    pub fn new(arch: LstmArch, params: Params) -> Self {
        let idx = Idx::new(&arch, &params);
        let modality_of = arch.channel_modality();
        Self { arch, params, idx, modality_of }
    }

    /// Runs the forward pass over a batch, leaving every intermediate in `ws`.
    pub fn forward(&self, batch: &Batch, ws: &mut Workspace) {
        let (bn, tn) = (batch.batch, batch.steps);
        let (i_n, h_n, a_n) = (self.arch.inputs(), self.arch.hidden, self.arch.attention_hidden);
        let m_n = self.arch.modalities.len();
        let k = h_n + i_n;
        let g_n = 4 * h_n;
        let rows = bn * tn;
        assert_eq!(batch.inputs.len(), rows * i_n, "batch inputs");
        let p = &self.params.data;
        resized(&mut ws.xa, rows * k);
        resized(&mut ws.gates, rows * g_n);
        resized(&mut ws.c, rows * h_n);
        resized(&mut ws.tc, rows * h_n);
        resized(&mut ws.h, rows * h_n);
        if self.arch.attention {
            resized(&mut ws.u, rows * a_n);
            resized(&mut ws.alpha, rows * m_n);
            resized(&mut ws.xl, rows * k);
        }
        // The first step's previous hidden state is zero.
        for row in ws.xa[..bn * k].chunks_exact_mut(k) {
            row[..h_n].fill(0.0);
        }
        let mut s = vec![0.0f32; bn * m_n];
        for t in 0..tn {
            let r0 = t * bn;
            for b in 0..bn {
                let row = &mut ws.xa[(r0 + b) * k..(r0 + b + 1) * k];
                if t > 0 {
                    row[..h_n].copy_from_slice(&ws.h[(r0 - bn + b) * h_n..(r0 - bn + b + 1) * h_n]);
                }
                row[h_n..].copy_from_slice(&batch.inputs[(r0 + b) * i_n..(r0 + b + 1) * i_n]);
            }
            let xa_t = &ws.xa[r0 * k..(r0 + bn) * k];
            if self.arch.attention {
                let u_t = &mut ws.u[r0 * a_n..(r0 + bn) * a_n];
                for r in u_t.chunks_exact_mut(a_n) {
                    r.copy_from_slice(&p[self.idx.b1.clone()]);
                }
                gemm_acc(bn, k, a_n, xa_t, k, &p[self.idx.w1.clone()], a_n, u_t, a_n);
                tanh_in_place(u_t);
                for r in s.chunks_exact_mut(m_n) {
                    r.copy_from_slice(&p[self.idx.b2.clone()]);
                }
                gemm_acc(bn, a_n, m_n, u_t, a_n, &p[self.idx.w2.clone()], m_n, &mut s, m_n);
                let al = &mut ws.alpha[r0 * m_n..(r0 + bn) * m_n];
                for (srow, arow) in s.chunks_exact(m_n).zip(al.chunks_exact_mut(m_n)) {
                    softmax(srow, arow);
                }
                for b in 0..bn {
                    let src = &ws.xa[(r0 + b) * k..(r0 + b + 1) * k];
                    let dst = &mut ws.xl[(r0 + b) * k..(r0 + b + 1) * k];
                    dst[..h_n].copy_from_slice(&src[..h_n]);
                    let arow = &ws.alpha[(r0 + b) * m_n..(r0 + b + 1) * m_n];
                    for (j, (d, x)) in dst[h_n..].iter_mut().zip(&src[h_n..]).enumerate() {
                        *d = x
                            * self.arch.attention_gain
                            * self.arch.attention_weight(arow[self.modality_of[j]]);
                    }
                }
            }
            let xl_t = if self.arch.attention {
                &ws.xl[r0 * k..(r0 + bn) * k]
            } else {
                &ws.xa[r0 * k..(r0 + bn) * k]
            };
            let z = &mut ws.gates[r0 * g_n..(r0 + bn) * g_n];
            for r in z.chunks_exact_mut(g_n) {
                r.copy_from_slice(&p[self.idx.b.clone()]);
            }
            gemm_acc(bn, k, g_n, xl_t, k, &p[self.idx.w.clone()], g_n, z, g_n);
            let zero = vec![0.0f32; h_n];
            for b in 0..bn {
                let r = r0 + b;
                let zr = &mut ws.gates[r * g_n..(r + 1) * g_n];
                let (c_done, c_now) = ws.c.split_at_mut(r * h_n);
                let c_prev = if t > 0 { &c_done[(r - bn) * h_n..(r - bn + 1) * h_n] } else { &zero[..] };
                lstm_cell(
                    zr,
                    c_prev,
                    &mut c_now[..h_n],
                    &mut ws.tc[r * h_n..(r + 1) * h_n],
                    &mut ws.h[r * h_n..(r + 1) * h_n],
                );
            }
        }
        resized(&mut ws.y, rows * i_n);
        for r in ws.y.chunks_exact_mut(i_n) {
            r.copy_from_slice(&p[self.idx.by.clone()]);
        }
        gemm_acc(rows, h_n, i_n, &ws.h, h_n, &p[self.idx.wy.clone()], i_n, &mut ws.y, i_n);
    }

    /// The loss of the batch after [`AttnLstm::forward`]; with `grad`, also adds its gradient
    /// with respect to every parameter into `grad` (same layout as the parameters).
    pub fn loss(
        &self,
        batch: &Batch,
        cfg: &LossConfig,
        ws: &mut Workspace,
        grad: Option<&mut [f32]>,
    ) -> LossParts {
        let (bn, tn) = (batch.batch, batch.steps);
        let (i_n, h_n) = (self.arch.inputs(), self.arch.hidden);
        let rows = bn * tn;
        let want_grad = grad.is_some();
        let mut parts = LossParts::default();
        if want_grad {
            sized(&mut ws.dy, rows * i_n);
            sized(&mut ws.dh_all, rows * h_n);
        }
        // A row's terms are computed apart from their sum, so that the divisions vectorise and
        // only the additions, in the order of the one loop this was, stay a chain (`loss`, the
        // backward pass's glue inlined in it, fell from 3.4% to 2.6% of a `bench train` profile).
        let mut terms = vec![0.0f64; i_n];
        let weights = &cfg.channel_weights[..i_n];
        for r in 0..rows {
            let m = batch.loss_mask[r];
            if m == 0.0 {
                continue;
            }
            let (y_row, t_row) = (&ws.y[r * i_n..(r + 1) * i_n], &batch.targets[r * i_n..(r + 1) * i_n]);
            for (((term, y), t), cw) in terms.iter_mut().zip(y_row).zip(t_row).zip(weights) {
                let (e, w) = (y - t, cw * m);
                *term = f64::from(w * e * e) / f64::from(cfg.mse_norm);
            }
            if want_grad {
                let dy = &mut ws.dy[r * i_n..(r + 1) * i_n];
                for (((d, y), t), cw) in dy.iter_mut().zip(y_row).zip(t_row).zip(weights) {
                    let (e, w) = (y - t, cw * m);
                    *d = 2.0 * w * e / cfg.mse_norm;
                }
            }
            for term in &terms {
                parts.mse += term;
            }
        }
        let scale = cfg.gamma / cfg.constraint_norm;
        for (b, segs) in batch.segments.iter().enumerate() {
            for &(s, e) in segs {
                if e >= tn || s >= e {
                    continue;
                }
                let mut sq = 0.0f64;
                for j in 0..h_n {
                    let d = ws.h[(e * bn + b) * h_n + j] - ws.h[(s * bn + b) * h_n + j];
                    sq += f64::from(d * d);
                    if want_grad && cfg.gamma > 0.0 {
                        ws.dh_all[(e * bn + b) * h_n + j] += 2.0 * scale * d;
                        ws.dh_all[(s * bn + b) * h_n + j] -= 2.0 * scale * d;
                    }
                }
                parts.constraint += f64::from(scale) * sq;
                parts.loop_gap += sq.sqrt();
                parts.segments += 1;
            }
        }
        if let Some(grad) = grad {
            self.backward(batch, ws, grad);
        }
        parts
    }

    fn backward(&self, batch: &Batch, ws: &mut Workspace, grad: &mut [f32]) {
        let (bn, tn) = (batch.batch, batch.steps);
        let (i_n, h_n, a_n) = (self.arch.inputs(), self.arch.hidden, self.arch.attention_hidden);
        let m_n = self.arch.modalities.len();
        let (k, g_n, rows) = (h_n + i_n, 4 * h_n, bn * tn);
        let p = &self.params.data;
        let idx = &self.idx;
        // Head: dWy = H^T dY, dby = colsum dY, dH += dY Wy^T.
        gemm_tn_acc(h_n, rows, i_n, &ws.h, h_n, &ws.dy, i_n, &mut grad[idx.wy.clone()], i_n);
        add_column_sums(&ws.dy, rows, i_n, &mut grad[idx.by.clone()]);
        transpose(&p[idx.wy.clone()], h_n, i_n, &mut ws.wyt);
        gemm_acc(rows, i_n, h_n, &ws.dy, i_n, &ws.wyt, h_n, &mut ws.dh_all, h_n);

        resized(&mut ws.dz, rows * g_n);
        sized(&mut ws.dxl, bn * k);
        sized(&mut ws.dh, bn * h_n);
        sized(&mut ws.dc, bn * h_n);
        if self.arch.attention {
            resized(&mut ws.dpre, rows * a_n);
            resized(&mut ws.ds, rows * m_n);
        }
        // The per-step products read the weights transposed, row-major (see `gemm_acc`).
        transpose(&p[idx.w.clone()], k, g_n, &mut ws.wt);
        if self.arch.attention {
            transpose(&p[idx.w1.clone()], k, a_n, &mut ws.w1t);
            transpose(&p[idx.w2.clone()], a_n, m_n, &mut ws.w2t);
        }
        // Without attention the inputs' part of dxl feeds nothing (the inputs are not trained).
        let dxl_n = if self.arch.attention { k } else { h_n };
        let mut du = vec![0.0f32; bn * a_n];
        let zero = vec![0.0f32; h_n];
        // The modalities' gradients below sit in an array of 8 (model files allow at most 8).
        assert!(m_n <= 8, "backward: {m_n} modalities, at most 8");
        for t in (0..tn).rev() {
            let r0 = t * bn;
            for b in 0..bn {
                let r = r0 + b;
                let c_prev = if t > 0 { &ws.c[(r - bn) * h_n..(r - bn + 1) * h_n] } else { &zero[..] };
                lstm_cell_grad(
                    &ws.gates[r * g_n..(r + 1) * g_n],
                    c_prev,
                    &ws.tc[r * h_n..(r + 1) * h_n],
                    &ws.dh_all[r * h_n..(r + 1) * h_n],
                    &ws.dh[b * h_n..(b + 1) * h_n],
                    &mut ws.dc[b * h_n..(b + 1) * h_n],
                    &mut ws.dz[r * g_n..(r + 1) * g_n],
                );
            }
            let dz_t = &ws.dz[r0 * g_n..(r0 + bn) * g_n];
            ws.dxl.fill(0.0);
            gemm_acc(bn, g_n, dxl_n, dz_t, g_n, &ws.wt, k, &mut ws.dxl, k);
            for b in 0..bn {
                ws.dh[b * h_n..(b + 1) * h_n].copy_from_slice(&ws.dxl[b * k..b * k + h_n]);
            }
            if self.arch.attention {
                let ds_t = &mut ws.ds[r0 * m_n..(r0 + bn) * m_n];
                for b in 0..bn {
                    let r = r0 + b;
                    let x = &ws.xa[r * k + h_n..(r + 1) * k];
                    let dxw = &ws.dxl[b * k + h_n..(b + 1) * k];
                    let mut dalpha = [0.0f32; 8];
                    let keep = self.arch.attention_gain * (1.0 - self.arch.attention_floor);
                    // A modality's channels are one run, summed in a register: summed into
                    // `dalpha[modality_of[j]]`, every addition waited on the store before it
                    // (a third of this function's time in a profile). Same order, same bits.
                    let mut j0 = 0;
                    for (da, &(_, width)) in dalpha.iter_mut().zip(&self.arch.modalities) {
                        let run = j0..j0 + width;
                        *da =
                            dxw[run.clone()].iter().zip(&x[run]).fold(0.0, |acc, (d, v)| acc + keep * d * v);
                        j0 += width;
                    }
                    let al = &ws.alpha[r * m_n..(r + 1) * m_n];
                    let dot: f32 = (0..m_n).map(|m| al[m] * dalpha[m]).sum();
                    for m in 0..m_n {
                        ds_t[b * m_n + m] = al[m] * (dalpha[m] - dot);
                    }
                }
                du.fill(0.0);
                gemm_acc(bn, m_n, a_n, ds_t, m_n, &ws.w2t, a_n, &mut du, a_n);
                let dpre_t = &mut ws.dpre[r0 * a_n..(r0 + bn) * a_n];
                let u_t = &ws.u[r0 * a_n..(r0 + bn) * a_n];
                for ((d, g), u) in dpre_t.iter_mut().zip(&du).zip(u_t) {
                    *d = g * (1.0 - u * u);
                }
                // Only the hidden state's part of the attention's input gradient is needed.
                gemm_acc(bn, a_n, h_n, dpre_t, a_n, &ws.w1t, k, &mut ws.dh, h_n);
            }
        }
        let xl = if self.arch.attention { &ws.xl } else { &ws.xa };
        gemm_tn_acc(k, rows, g_n, xl, k, &ws.dz, g_n, &mut grad[idx.w.clone()], g_n);
        add_column_sums(&ws.dz, rows, g_n, &mut grad[idx.b.clone()]);
        if self.arch.attention {
            gemm_tn_acc(k, rows, a_n, &ws.xa, k, &ws.dpre, a_n, &mut grad[idx.w1.clone()], a_n);
            add_column_sums(&ws.dpre, rows, a_n, &mut grad[idx.b1.clone()]);
            gemm_tn_acc(a_n, rows, m_n, &ws.u, a_n, &ws.ds, m_n, &mut grad[idx.w2.clone()], m_n);
            add_column_sums(&ws.ds, rows, m_n, &mut grad[idx.b2.clone()]);
        }
    }

    /// Hidden states `[T][B][H]` of the last forward pass.
    pub fn hidden<'a>(&self, ws: &'a Workspace) -> &'a [f32] {
        &ws.h
    }

    /// Modality weights `[T][B][M]` of the last forward pass (empty without attention).
    pub fn attention(&self, ws: &Workspace) -> Vec<f32> {
        if self.arch.attention {
            ws.alpha.iter().map(|a| self.arch.attention_weight(*a)).collect()
        } else {
            Vec::new()
        }
    }

    /// Predictions `[T][B][I]` of the last forward pass.
    pub fn predictions<'a>(&self, ws: &'a Workspace) -> &'a [f32] {
        &ws.y
    }

    /// A fresh online state (zero hidden and cell state, as at the start of a trial), with
    /// the weights as they are now, packed for batch-1 products: a run steps with the model
    /// it began with, whatever happens to `params` after.
    pub fn online(&self) -> Online {
        let (i_n, h_n, a_n) = (self.arch.inputs(), self.arch.hidden, self.arch.attention_hidden);
        let m_n = self.arch.modalities.len();
        let k = h_n + i_n;
        let p = &self.params.data;
        let idx = &self.idx;
        let dense = |w: &std::ops::Range<usize>, b: &std::ops::Range<usize>, rows: usize, cols: usize| {
            Dense { w: PackedMat::pack(&p[w.clone()], rows, cols), b: p[b.clone()].to_vec() }
        };
        Online {
            attention: self
                .arch
                .attention
                .then(|| [dense(&idx.w1, &idx.b1, k, a_n), dense(&idx.w2, &idx.b2, a_n, m_n)]),
            gates: dense(&idx.w, &idx.b, k, 4 * h_n),
            head: dense(&idx.wy, &idx.by, h_n, i_n),
            h: vec![0.0; h_n],
            c: vec![0.0; h_n],
            xa: vec![0.0; k],
            xl: vec![0.0; k],
            u: vec![0.0; a_n],
            alpha: vec![1.0; m_n],
            s: vec![0.0; m_n],
            z: vec![0.0; 4 * h_n],
            c_prev: vec![0.0; h_n],
            tc: vec![0.0; h_n],
            y: vec![0.0; i_n],
        }
    }

    /// One online step, batch 1: takes `x(t)`, advances the state, and leaves the prediction
    /// of `x(t + 2)`, the attention weights and the new hidden state in `state`. The weights
    /// are the state's (see [`AttnLstm::online`]).
    pub fn step(&self, state: &mut Online, x: &[f32]) {
        let (i_n, h_n) = (self.arch.inputs(), self.arch.hidden);
        assert_eq!(x.len(), i_n, "step: input size");
        state.xa[..h_n].copy_from_slice(&state.h);
        state.xa[h_n..].copy_from_slice(x);
        let xl = if let Some([w1, w2]) = &state.attention {
            w1.apply(&state.xa, &mut state.u);
            tanh_in_place(&mut state.u);
            w2.apply(&state.u, &mut state.s);
            softmax(&state.s, &mut state.alpha);
            for a in &mut state.alpha {
                *a = self.arch.attention_weight(*a);
            }
            state.xl[..h_n].copy_from_slice(&state.h);
            for ((d, v), m) in state.xl[h_n..].iter_mut().zip(x).zip(&self.modality_of) {
                *d = v * self.arch.attention_gain * state.alpha[*m];
            }
            &state.xl
        } else {
            &state.xa
        };
        state.gates.apply(xl, &mut state.z);
        state.c_prev.copy_from_slice(&state.c);
        lstm_cell(&mut state.z, &state.c_prev, &mut state.c, &mut state.tc, &mut state.h);
        state.head.apply(&state.h, &mut state.y);
    }
}

/// A layer of the online step: its weights packed for [`vec_mat`], and its bias.
#[derive(Debug, Clone)]
struct Dense {
    w: PackedMat,
    b: Vec<f32>,
}

impl Dense {
    /// `out = b + x w`.
    fn apply(&self, x: &[f32], out: &mut [f32]) {
        vec_mat(x, &self.w, &self.b, out);
    }
}

/// The recurrent state of an online run, plus its last outputs and the weights it steps
/// with (copied and packed by [`AttnLstm::online`]).
#[derive(Debug, Clone)]
pub struct Online {
    /// Attention `W1` and `W2` (none without attention).
    attention: Option<[Dense; 2]>,
    /// The gates' `W`.
    gates: Dense,
    /// The head's `Wy`.
    head: Dense,
    /// Hidden state `h(t)`.
    pub h: Vec<f32>,
    /// Cell state `c(t)`.
    pub c: Vec<f32>,
    xa: Vec<f32>,
    xl: Vec<f32>,
    u: Vec<f32>,
    /// Attention weights of the last step (all 1 without attention).
    pub alpha: Vec<f32>,
    s: Vec<f32>,
    z: Vec<f32>,
    c_prev: Vec<f32>,
    tc: Vec<f32>,
    /// Prediction of the input two steps ahead.
    pub y: Vec<f32>,
}
