//! Training-time noise: Gaussian noise per modality on the model's inputs, never on its
//! targets (the model learns to predict the clean next state from noisy observations).

use blindswitch_inputs::Modality;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Noise strengths per modality, in scaled units (the [0.1, 0.9] range). The training config
/// carries them as its `[noise]` section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// Standard deviation on whole-hand tactile values (or their features).
    pub tactile_whole: f32,
    /// Standard deviation on thumb tactile values (or their features).
    pub tactile_thumb: f32,
    /// Standard deviation on joint positions.
    pub joints: f32,
    /// Standard deviation on joint torques.
    pub torques: f32,
}

impl NoiseConfig {
    fn sigma(&self, m: Modality) -> f32 {
        match m {
            Modality::TactileWhole => self.tactile_whole,
            Modality::TactileThumb => self.tactile_thumb,
            Modality::Joints => self.joints,
            Modality::Torques => self.torques,
        }
    }

    /// A noisy copy of one input row laid out as `layout` (modality, channels) runs. The
    /// targets are not touched: pass them separately, unchanged.
    pub fn apply(&self, input: &[f32], layout: &[(Modality, usize)], rng: &mut ChaCha8Rng) -> Vec<f32> {
        let mut out = input.to_vec();
        let mut at = 0;
        for &(m, n) in layout {
            let sigma = self.sigma(m);
            for v in out.iter_mut().skip(at).take(n) {
                if sigma > 0.0 {
                    *v += sigma * gaussian(rng);
                }
            }
            at += n;
        }
        out
    }
}

/// A seeded generator for [`NoiseConfig::apply`]: same seed, same noise.
pub fn noise_rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn gaussian(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_has_the_configured_strength_per_modality_and_spares_the_targets() {
        let config = NoiseConfig { tactile_whole: 0.0, tactile_thumb: 0.05, joints: 0.01, torques: 0.0 };
        let layout = [
            (Modality::TactileWhole, 10),
            (Modality::TactileThumb, 10),
            (Modality::Joints, 16),
            (Modality::Torques, 16),
        ];
        let input = vec![0.5f32; 52];
        let target = input.clone();
        let mut rng = noise_rng(3);
        let mut sq = [0.0f64; 4];
        let rows = 2000;
        for _ in 0..rows {
            let noisy = config.apply(&input, &layout, &mut rng);
            for (i, v) in noisy.iter().enumerate() {
                let m = if i < 10 {
                    0
                } else if i < 20 {
                    1
                } else if i < 36 {
                    2
                } else {
                    3
                };
                sq[m] += f64::from(v - 0.5).powi(2);
            }
        }
        let std = |m: usize, n: usize| (sq[m] / (rows * n) as f64).sqrt();
        assert_eq!(std(0, 10), 0.0);
        assert!((std(1, 10) - 0.05).abs() < 0.003, "{}", std(1, 10));
        assert!((std(2, 16) - 0.01).abs() < 0.001, "{}", std(2, 16));
        assert_eq!(std(3, 16), 0.0);
        assert_eq!(target, vec![0.5f32; 52], "targets are never noised");
        assert_eq!(
            config.apply(&input, &layout, &mut noise_rng(9)),
            config.apply(&input, &layout, &mut noise_rng(9))
        );
    }
}
