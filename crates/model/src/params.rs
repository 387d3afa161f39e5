//! Named parameter tensors stored in one flat buffer, so Adam, gradient buffers and the model
//! file all treat a network as one `Vec<f32>`.

use std::ops::Range;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// One named tensor inside a [`Params`] buffer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Spec {
    /// Name, as in the model file (`lstm.w`, `ae.whole.0.w`, ...).
    pub name: String,
    /// Shape, row-major.
    pub shape: Vec<usize>,
    /// Where it lies in the flat buffer.
    pub range: Range<usize>,
}

/// A set of named tensors in one flat buffer.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    specs: Vec<Spec>,
    /// All values, tensor after tensor.
    pub data: Vec<f32>,
}

impl Params {
    /// Zeroed tensors of these names and shapes, in this order.
    pub fn zeros(shapes: &[(String, Vec<usize>)]) -> Self {
        let mut specs = Vec::new();
        let mut at = 0;
        for (name, shape) in shapes {
            let n: usize = shape.iter().product();
            specs.push(Spec { name: name.clone(), shape: shape.clone(), range: at..at + n });
            at += n;
        }
        Self { specs, data: vec![0.0; at] }
    }

    /// The tensors.
    pub fn specs(&self) -> &[Spec] {
        &self.specs
    }

    /// The range of a tensor by name.
    ///
    /// # Panics
    /// If the name is not one of the set's: a programming error, the sets are built in code.
    pub fn range(&self, name: &str) -> Range<usize> {
        match self.specs.iter().find(|s| s.name == name) {
            Some(s) => s.range.clone(),
            None => panic!("no parameter tensor named {name}"),
        }
    }

    /// A tensor's values.
    pub fn get(&self, name: &str) -> &[f32] {
        &self.data[self.range(name)]
    }

    /// Fills every `*.w` tensor uniformly in +-1/sqrt(fan_in) (PyTorch's default for linear
    /// and LSTM layers) and every other tensor with zeros.
    pub fn init_uniform(&mut self, rng: &mut ChaCha8Rng) {
        for spec in &self.specs {
            let fan_in = spec.shape.first().copied().unwrap_or(1).max(1);
            let bound = 1.0 / (fan_in as f32).sqrt();
            for v in &mut self.data[spec.range.clone()] {
                *v = if spec.name.ends_with(".w") { rng.random_range(-bound..bound) } else { 0.0 };
            }
        }
    }

    /// Number of values.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// No values at all.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// The first 16 hex digits of the SHA-256 of every value's little-endian bytes in order:
    /// two trainings gave the same bits exactly when their digests are equal (`bench train`
    /// prints it, so two builds or two machines can be compared).
    pub fn digest(&self) -> String {
        use sha2::Digest;
        let mut h = sha2::Sha256::new();
        for v in &self.data {
            h.update(v.to_le_bytes());
        }
        let full = format!("{:x}", h.finalize());
        full[..16].to_string()
    }
}

/// Adam (Kingma and Ba), with the usual defaults and optional global gradient-norm clipping.
#[derive(Debug, Clone)]
pub struct Adam {
    /// Learning rate.
    pub lr: f32,
    /// First-moment decay.
    pub beta1: f32,
    /// Second-moment decay.
    pub beta2: f32,
    /// Denominator guard.
    pub eps: f32,
    /// Gradients with a larger global L2 norm are scaled down to it; 0 = off.
    pub clip_norm: f32,
    /// Steps taken.
    pub step: u64,
    /// First moments.
    pub m: Vec<f32>,
    /// Second moments.
    pub v: Vec<f32>,
}

impl Adam {
    /// Fresh moments for `n` parameters.
    pub fn new(n: usize, lr: f32, clip_norm: f32) -> Self {
        Self { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, clip_norm, step: 0, m: vec![0.0; n], v: vec![0.0; n] }
    }

    /// One update of `params` with `grad`; returns the gradient norm before clipping.
    pub fn update(&mut self, params: &mut [f32], grad: &[f32]) -> f32 {
        assert_eq!(params.len(), grad.len());
        assert_eq!(params.len(), self.m.len());
        let norm = grad.iter().map(|g| f64::from(*g).powi(2)).sum::<f64>().sqrt() as f32;
        let scale = if self.clip_norm > 0.0 && norm > self.clip_norm { self.clip_norm / norm } else { 1.0 };
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        let step = self.lr * bc2.sqrt() / bc1;
        for (((p, g), m), v) in params.iter_mut().zip(grad).zip(&mut self.m).zip(&mut self.v) {
            let g = g * scale;
            *m = self.beta1 * *m + (1.0 - self.beta1) * g;
            *v = self.beta2 * *v + (1.0 - self.beta2) * g * g;
            *p -= step * *m / (v.sqrt() + self.eps);
        }
        norm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digest_tells_apart_parameters_one_ulp_apart() {
        let shapes = [("lstm.w".to_string(), vec![3, 4]), ("lstm.b".to_string(), vec![4])];
        let mut p = Params::zeros(&shapes);
        p.data.iter_mut().enumerate().for_each(|(i, v)| *v = i as f32 * 0.25);
        let q = p.clone();
        assert_eq!(p.digest(), q.digest());
        assert_eq!(p.digest().len(), 16);
        let mut r = p.clone();
        r.data[7] = f32::from_bits(r.data[7].to_bits() + 1);
        assert_ne!(p.digest(), r.digest());
    }
}
