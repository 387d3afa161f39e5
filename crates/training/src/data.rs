//! From dataset tensors to the policy's sequences: tactile values through the autoencoders,
//! modalities laid out as the model wants them, targets two ticks ahead, shards.

use blindswitch_dataset::{NoiseConfig, SplitTensors};
use blindswitch_inputs::Modality;
use blindswitch_model::{Autoencoder, Batch};
use blindswitch_schemas::layout::JOINTS;
use rand_chacha::ChaCha8Rng;

/// A split as model inputs: `[N][T][I]` clean inputs, plus what the loss needs.
#[derive(Debug, Clone)]
pub struct Sequences {
    /// Sequences.
    pub n: usize,
    /// Padded length.
    pub t: usize,
    /// Input size.
    pub inputs: usize,
    /// `[N][T][I]` clean inputs.
    pub x: Vec<f32>,
    /// Real length of each sequence.
    pub lengths: Vec<usize>,
    /// Segments of each sequence (first, last tick).
    pub segments: Vec<Vec<(usize, usize)>>,
    /// The modality layout.
    pub layout: Vec<(Modality, usize)>,
}

/// Encodes a split's tactile values and lays every tick out as `layout` says.
pub fn sequences(
    split: &SplitTensors,
    whole: &Autoencoder,
    thumb: &Autoencoder,
    layout: &[(Modality, usize)],
) -> Sequences {
    let rows = split.n * split.t;
    let need = |m: Modality| layout.iter().any(|(mm, _)| *mm == m);
    let wf = if need(Modality::TactileWhole) { whole.encode(&split.tactile_whole, rows) } else { Vec::new() };
    let tf = if need(Modality::TactileThumb) { thumb.encode(&split.tactile_thumb, rows) } else { Vec::new() };
    let inputs: usize = layout.iter().map(|(_, n)| n).sum();
    let mut x = Vec::with_capacity(rows * inputs);
    for r in 0..rows {
        for &(m, n) in layout {
            let (src, w) = match m {
                Modality::TactileWhole => (&wf, whole.features()),
                Modality::TactileThumb => (&tf, thumb.features()),
                Modality::Joints => (&split.joints, JOINTS),
                Modality::Torques => (&split.torques, JOINTS),
            };
            debug_assert_eq!(w, n);
            x.extend_from_slice(&src[r * w..(r + 1) * w]);
        }
    }
    Sequences {
        n: split.n,
        t: split.t,
        inputs,
        x,
        lengths: split.split.demos.iter().map(|d| d.length).collect(),
        segments: split
            .split
            .demos
            .iter()
            .map(|d| d.segments.iter().map(|s| (s.start, s.end)).collect())
            .collect(),
        layout: layout.to_vec(),
    }
}

impl Sequences {
    /// The sequences split round-robin into `shards` time-major batches, with noise on the
    /// inputs (never on the targets) when `noise` is given. Targets are the clean input
    /// `ahead` ticks later; the last `ahead` ticks of each sequence have no target and do
    /// not count.
    pub fn shards(
        &self,
        shards: usize,
        ahead: usize,
        noise: Option<(&NoiseConfig, &mut ChaCha8Rng)>,
    ) -> Vec<Batch> {
        let shards = shards.clamp(1, self.n.max(1));
        let members: Vec<Vec<usize>> = (0..shards).map(|s| (s..self.n).step_by(shards).collect()).collect();
        let (t_n, i_n) = (self.t, self.inputs);
        let mut noisy = self.x.clone();
        if let Some((cfg, rng)) = noise {
            for row in noisy.chunks_exact_mut(i_n) {
                let n = cfg.apply(row, &self.layout, rng);
                row.copy_from_slice(&n);
            }
        }
        members
            .into_iter()
            .map(|seqs| {
                let b_n = seqs.len();
                let mut batch = Batch {
                    batch: b_n,
                    steps: t_n,
                    inputs: vec![0.0; t_n * b_n * i_n],
                    targets: vec![0.0; t_n * b_n * i_n],
                    loss_mask: vec![0.0; t_n * b_n],
                    segments: seqs.iter().map(|&s| self.segments[s].clone()).collect(),
                };
                for (b, &s) in seqs.iter().enumerate() {
                    let len = self.lengths[s];
                    for t in 0..t_n {
                        let dst = (t * b_n + b) * i_n;
                        let src = (s * t_n + t) * i_n;
                        batch.inputs[dst..dst + i_n].copy_from_slice(&noisy[src..src + i_n]);
                        let tt = (t + ahead).min(t_n - 1);
                        let tsrc = (s * t_n + tt) * i_n;
                        batch.targets[dst..dst + i_n].copy_from_slice(&self.x[tsrc..tsrc + i_n]);
                        if t + ahead < len {
                            batch.loss_mask[t * b_n + b] = 1.0;
                        }
                    }
                }
                batch
            })
            .collect()
    }
}
