//! Fully connected autoencoders that compress a tactile vector (whole hand 1104, thumb 186) to
//! 10 features, and the dense layers they are made of.

use serde::{Deserialize, Serialize};

use crate::kernels::{add_column_sums, gemm, sigmoid_in_place, tanh_in_place, vec_mat, Op, PackedMat};
use crate::params::Params;

/// A layer's nonlinearity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Act {
    /// tanh.
    Tanh,
    /// Logistic sigmoid: keeps features and reconstructions in (0, 1) like the scaled data.
    Sigmoid,
}

impl Act {
    fn apply(self, v: &mut [f32]) {
        match self {
            Act::Tanh => tanh_in_place(v),
            Act::Sigmoid => sigmoid_in_place(v),
        }
    }

    /// Derivative from the activation's output.
    fn grad(self, y: f32) -> f32 {
        match self {
            Act::Tanh => 1.0 - y * y,
            Act::Sigmoid => y * (1.0 - y),
        }
    }
}

/// An autoencoder's shape: `input -> hidden... -> features` and back, mirrored.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AeArch {
    /// Input values.
    pub input: usize,
    /// Hidden layer widths of the encoder (the decoder mirrors them).
    pub hidden: Vec<usize>,
    /// Latent features.
    pub features: usize,
}

impl AeArch {
    /// Encoder layers as (in, out, activation): tanh inside, sigmoid on the features.
    pub fn encoder_layers(&self) -> Vec<(usize, usize, Act)> {
        let mut widths = vec![self.input];
        widths.extend(&self.hidden);
        widths.push(self.features);
        layers(&widths)
    }

    /// Decoder layers, the encoder mirrored.
    pub fn decoder_layers(&self) -> Vec<(usize, usize, Act)> {
        let mut widths = vec![self.features];
        widths.extend(self.hidden.iter().rev());
        widths.push(self.input);
        layers(&widths)
    }

    /// Tensors of the encoder (`{prefix}.enc.{l}.w|b`), and with `decoder` of the decoder.
    pub fn param_shapes(&self, prefix: &str, decoder: bool) -> Vec<(String, Vec<usize>)> {
        let mut out = Vec::new();
        let mut push = |part: &str, ls: Vec<(usize, usize, Act)>| {
            for (l, (i, o, _)) in ls.into_iter().enumerate() {
                out.push((format!("{prefix}.{part}.{l}.w"), vec![i, o]));
                out.push((format!("{prefix}.{part}.{l}.b"), vec![o]));
            }
        };
        push("enc", self.encoder_layers());
        if decoder {
            push("dec", self.decoder_layers());
        }
        out
    }
}

fn layers(widths: &[usize]) -> Vec<(usize, usize, Act)> {
    let n = widths.len() - 1;
    (0..n).map(|l| (widths[l], widths[l + 1], if l + 1 == n { Act::Sigmoid } else { Act::Tanh })).collect()
}

/// A stack of dense layers whose tensors live in a [`Params`] buffer.
#[derive(Debug, Clone)]
pub struct Mlp {
    layers: Vec<Layer>,
}

#[derive(Debug, Clone)]
struct Layer {
    inputs: usize,
    outputs: usize,
    act: Act,
    w: std::ops::Range<usize>,
    b: std::ops::Range<usize>,
}

impl Mlp {
    /// The layers `{prefix}.{l}.w|b` of `params`.
    pub fn new(params: &Params, prefix: &str, shape: &[(usize, usize, Act)]) -> Self {
        let layers = shape
            .iter()
            .enumerate()
            .map(|(l, &(inputs, outputs, act))| Layer {
                inputs,
                outputs,
                act,
                w: params.range(&format!("{prefix}.{l}.w")),
                b: params.range(&format!("{prefix}.{l}.b")),
            })
            .collect();
        Self { layers }
    }

    /// Output width.
    pub fn outputs(&self) -> usize {
        self.layers.last().map_or(0, |l| l.outputs)
    }

    /// Forward over `rows` rows; returns every layer's output (the last is the result).
    pub fn forward(&self, p: &[f32], x: &[f32], rows: usize) -> Vec<Vec<f32>> {
        let mut acts: Vec<Vec<f32>> = Vec::with_capacity(self.layers.len());
        for l in &self.layers {
            let input = acts.last().map_or(x, |v| v.as_slice());
            let mut out = vec![0.0; rows * l.outputs];
            for r in out.chunks_exact_mut(l.outputs) {
                r.copy_from_slice(&p[l.b.clone()]);
            }
            gemm(rows, l.inputs, l.outputs, 1.0, input, Op::N, &p[l.w.clone()], Op::N, 1.0, &mut out);
            l.act.apply(&mut out);
            acts.push(out);
        }
        acts
    }

    /// Backward from `dout` (gradient at the last output); adds parameter gradients into
    /// `grad` and returns the gradient at the input.
    pub fn backward(
        &self,
        p: &[f32],
        x: &[f32],
        rows: usize,
        acts: &[Vec<f32>],
        mut dout: Vec<f32>,
        grad: &mut [f32],
    ) -> Vec<f32> {
        for (li, l) in self.layers.iter().enumerate().rev() {
            for (d, y) in dout.iter_mut().zip(&acts[li]) {
                *d *= l.act.grad(*y);
            }
            let input = if li == 0 { x } else { &acts[li - 1] };
            gemm(l.inputs, rows, l.outputs, 1.0, input, Op::T, &dout, Op::N, 1.0, &mut grad[l.w.clone()]);
            add_column_sums(&dout, rows, l.outputs, &mut grad[l.b.clone()]);
            let mut din = vec![0.0; rows * l.inputs];
            gemm(rows, l.outputs, l.inputs, 1.0, &dout, Op::N, &p[l.w.clone()], Op::T, 0.0, &mut din);
            dout = din;
        }
        dout
    }

    /// The layers packed for one row at a time.
    fn online(&self, p: &[f32]) -> OnlineEncoder {
        let layers = self
            .layers
            .iter()
            .map(|l| (PackedMat::pack(&p[l.w.clone()], l.inputs, l.outputs), p[l.b.clone()].to_vec(), l.act))
            .collect();
        OnlineEncoder { layers }
    }
}

/// An encoder laid out for one row at a time, the encoder service's per-frame path (see
/// [`PackedMat`]), made by [`Autoencoder::online`]: it encodes with the weights as they were
/// then.
#[derive(Debug, Clone)]
pub struct OnlineEncoder {
    /// Per layer: weights, bias, activation.
    layers: Vec<(PackedMat, Vec<f32>, Act)>,
}

impl OnlineEncoder {
    /// Features of one row.
    ///
    /// # Panics
    /// If `x` is not as wide as the encoder's input.
    pub fn encode(&self, x: &[f32], out: &mut Vec<f32>) {
        let mut cur = x.to_vec();
        for (w, b, act) in &self.layers {
            let mut next = vec![0.0; w.cols()];
            vec_mat(&cur, w, b, &mut next);
            act.apply(&mut next);
            cur = next;
        }
        *out = cur;
    }
}

/// A reconstruction was asked of an autoencoder loaded without its decoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "this autoencoder has no decoder (model files carry only the encoder): train from an autoencoders file"
)]
pub struct NoDecoder;

/// An autoencoder with its parameters.
#[derive(Debug, Clone)]
pub struct Autoencoder {
    /// Shape.
    pub arch: AeArch,
    /// Parameters (encoder, and decoder where trained).
    pub params: Params,
    encoder: Mlp,
    decoder: Option<Mlp>,
}

impl Autoencoder {
    /// Fresh encoder and decoder named `{prefix}.enc.*`, `{prefix}.dec.*`.
    pub fn init(arch: AeArch, prefix: &str, seed: u64) -> Self {
        let mut params = Params::zeros(&arch.param_shapes(prefix, true));
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
        params.init_uniform(&mut rng);
        Self::new(arch, params, prefix)
    }

    /// Wraps parameters named `{prefix}.*` (the decoder is optional: model files carry only
    /// the encoder).
    pub fn new(arch: AeArch, params: Params, prefix: &str) -> Self {
        let encoder = Mlp::new(&params, &format!("{prefix}.enc"), &arch.encoder_layers());
        let has_decoder = params.specs().iter().any(|s| s.name.starts_with(&format!("{prefix}.dec.")));
        let decoder =
            has_decoder.then(|| Mlp::new(&params, &format!("{prefix}.dec"), &arch.decoder_layers()));
        Self { arch, params, encoder, decoder }
    }

    /// Features of `rows` rows.
    pub fn encode(&self, x: &[f32], rows: usize) -> Vec<f32> {
        self.encoder.forward(&self.params.data, x, rows).pop().unwrap_or_default()
    }

    /// The encoder for one row at a time, with the weights as they are now.
    pub fn online(&self) -> OnlineEncoder {
        self.encoder.online(&self.params.data)
    }

    /// Reconstruction MSE (mean over values) of `rows` rows and, with `grad`, its gradient.
    /// An encoder-only autoencoder (as model files carry) cannot reconstruct.
    pub fn loss(&self, x: &[f32], rows: usize, grad: Option<&mut [f32]>) -> Result<f64, NoDecoder> {
        let dec = self.decoder.as_ref().ok_or(NoDecoder)?;
        let p = &self.params.data;
        let enc_acts = self.encoder.forward(p, x, rows);
        let z = enc_acts.last().map_or(&[][..], |v| v.as_slice());
        let dec_acts = dec.forward(p, z, rows);
        let y = dec_acts.last().map_or(&[][..], |v| v.as_slice());
        let n = (rows * self.arch.input) as f64;
        let loss = y.iter().zip(x).map(|(a, b)| f64::from(a - b).powi(2)).sum::<f64>() / n;
        if let Some(grad) = grad {
            let dy: Vec<f32> = y.iter().zip(x).map(|(a, b)| (2.0 * f64::from(a - b) / n) as f32).collect();
            let dz = dec.backward(p, z, rows, &dec_acts, dy, grad);
            self.encoder.backward(p, x, rows, &enc_acts, dz, grad);
        }
        Ok(loss)
    }

    /// Feature width.
    pub fn features(&self) -> usize {
        self.encoder.outputs()
    }

    /// Only the encoder's tensors (what a model file ships).
    pub fn encoder_only(&self, prefix: &str) -> Autoencoder {
        let shapes = self.arch.param_shapes(prefix, false);
        let mut params = Params::zeros(&shapes);
        for spec in params.specs().to_vec() {
            params.data[spec.range.clone()].copy_from_slice(self.params.get(&spec.name));
        }
        Self::new(self.arch.clone(), params, prefix)
    }
}
