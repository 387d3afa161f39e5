//! Min-max scaling to [0.1, 0.9], and its inverse.

use serde::{Deserialize, Serialize};

/// Lower end of the scaled range.
pub const LOW: f32 = 0.1;
/// Upper end of the scaled range.
pub const HIGH: f32 = 0.9;
/// Baseline-subtracted tactile counts are clipped to +-this before scaling.
pub const CLIP_COUNTS: f32 = 1000.0;
/// Each tactile channel's bounds span at least +-this many counts around its baseline. A patch
/// that is never touched in the training data only sees sensor noise (sigma ~10 counts);
/// scaled min-max, that noise would fill the whole [0.1, 0.9] range and drown the features
/// the autoencoders learn. With the floor it stays within a few percent of the middle.
pub const TACTILE_MIN_SPAN: f32 = 200.0;

/// Per-channel bounds of a min-max scaling.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bounds {
    /// Smallest value of each channel in the training data.
    pub min: Vec<f32>,
    /// Largest value of each channel in the training data.
    pub max: Vec<f32>,
}

impl Bounds {
    /// Bounds of `channels` channels from samples (each sample one value per channel).
    pub fn fit<'a>(channels: usize, samples: impl IntoIterator<Item = &'a [f32]>) -> Self {
        let mut min = vec![f32::INFINITY; channels];
        let mut max = vec![f32::NEG_INFINITY; channels];
        for s in samples {
            for (c, v) in s.iter().enumerate().take(channels) {
                min[c] = min[c].min(*v);
                max[c] = max[c].max(*v);
            }
        }
        for c in 0..channels {
            if !min[c].is_finite() {
                (min[c], max[c]) = (0.0, 0.0);
            }
        }
        Self { min, max }
    }

    /// Scales channel `c`'s value to [0.1, 0.9] (a constant channel maps to 0.5).
    pub fn scale(&self, c: usize, v: f32) -> f32 {
        let (lo, hi) = (self.min[c], self.max[c]);
        if hi > lo {
            LOW + (HIGH - LOW) * (v - lo) / (hi - lo)
        } else {
            0.5 * (LOW + HIGH)
        }
    }

    /// Undoes [`Bounds::scale`].
    pub fn unscale(&self, c: usize, s: f32) -> f32 {
        let (lo, hi) = (self.min[c], self.max[c]);
        if hi > lo {
            lo + (s - LOW) * (hi - lo) / (HIGH - LOW)
        } else {
            lo
        }
    }
}

/// Baseline-subtracted, clipped tactile value.
pub fn clip_tactile(raw: f32, baseline: f32) -> f32 {
    (raw - baseline).clamp(-CLIP_COUNTS, CLIP_COUNTS)
}

/// Scales a raw tactile frame the way the dataset was scaled: baseline subtracted, clipped,
/// min-max per patch and axis with `bounds` (the dataset's `bounds.tactile`).
pub fn scale_tactile(raw: &[u16], baseline: &[f32], bounds: &Bounds, out: &mut Vec<f32>) {
    out.clear();
    out.extend(
        raw.iter()
            .zip(baseline)
            .zip(crate::tactile_channels())
            .map(|((r, b), c)| bounds.scale(*c, clip_tactile(f32::from(*r), *b))),
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaling_maps_the_bounds_to_0_1_and_0_9_and_inverts() {
        let b = Bounds::fit(2, [[0.0f32, 5.0].as_slice(), [10.0, 5.0].as_slice(), [4.0, 5.0].as_slice()]);
        assert_eq!((b.min[0], b.max[0]), (0.0, 10.0));
        assert!((b.scale(0, 0.0) - 0.1).abs() < 1e-6);
        assert!((b.scale(0, 10.0) - 0.9).abs() < 1e-6);
        assert!((b.scale(0, 5.0) - 0.5).abs() < 1e-6);
        assert_eq!(b.scale(1, 5.0), 0.5, "a constant channel maps to the middle");
        for v in [0.0f32, 2.5, 7.0, 10.0] {
            assert!((b.unscale(0, b.scale(0, v)) - v).abs() < 1e-5);
        }
    }

    #[test]
    fn clipping_happens_before_scaling() {
        assert_eq!(clip_tactile(40_000.0, 37_000.0), 1000.0);
        assert_eq!(clip_tactile(30_000.0, 32_500.0), -1000.0);
        assert_eq!(clip_tactile(37_250.0, 37_000.0), 250.0);
        // Bounds fitted on clipped values never exceed the clip.
        let clipped: Vec<[f32; 1]> =
            [50_000.0f32, 37_000.0].iter().map(|r| [clip_tactile(*r, 37_000.0)]).collect();
        let b = Bounds::fit(1, clipped.iter().map(|c| c.as_slice()));
        assert_eq!(b.max[0], 1000.0);
    }
}
