//! How far the simulated hand and skin fall short of perfect, as the real ones do.
//!
//! Every effect arises where it does on the real rig: the calibration offset, read noise and
//! count quantization in the hand's position sensor ([`crate::World`]'s `HandDevice`), the
//! gear friction, damping and backlash in the joints (the MuJoCo model), the position filter
//! in the driver (`blindswitch_drivers::PositionFilter`, not here), and baseline drift,
//! hysteresis, cross-talk and saturation in the skin's cells ([`crate::Skin`]). Nothing is
//! added to a dataset afterwards.
//!
//! [`Imperfections::IDEAL`] is the rig as it was before any of this (the `sim-ideal`
//! profile); the default `sim` profile sets the nominal real values, each with its source in
//! docs/imperfect.md. [`Imperfections::scaled`] multiplies the offset, the noises, the
//! backlash and the drift together, for the sensitivity study.

use blindswitch_drivers::PositionFilter;
use serde::Deserialize;

/// The simulated Allegro Hand's departures from a perfect hand.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandImperfections {
    /// Standard deviation of each joint's zero offset, drawn per trial from its seed (what
    /// remains after calibration), in radians.
    pub calibration_offset_rad: f64,
    /// Standard deviation of the noise on every position read, in radians.
    pub read_noise_rad: f64,
    /// Readings are whole position counts (333.3 deg / 65536 a count), as the CAN message
    /// carries them.
    pub quantize: bool,
    /// Dead band between motor and link (the gears' play), in radians; 0 = none.
    pub backlash_rad: f64,
    /// Coulomb friction of each joint's gear train (MuJoCo `frictionloss`), in N m.
    pub friction_nm: f64,
    /// Viscous damping of each joint, in N m s / rad.
    pub damping_nm_s: f64,
}

impl Default for HandImperfections {
    fn default() -> Self {
        Self::IDEAL
    }
}

impl HandImperfections {
    /// The perfect hand: exact readings, no play, no friction, the model's light damping.
    pub const IDEAL: Self = Self {
        calibration_offset_rad: 0.0,
        read_noise_rad: 0.0,
        quantize: false,
        backlash_rad: 0.0,
        friction_nm: 0.0,
        damping_nm_s: crate::mjcf::IDEAL_DAMPING_NM_S,
    };

    /// True when a position read is the joint's angle, exactly.
    pub fn exact_readings(&self) -> bool {
        self.calibration_offset_rad == 0.0 && self.read_noise_rad == 0.0 && !self.quantize
    }
}

/// The simulated uSkin's departures from a perfect force sensor.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SkinImperfections {
    /// Standard deviation of the noise on every count, in counts.
    pub noise_counts: f64,
    /// Counts per newton along the taxel's x, y (shear) and z (normal) axes.
    pub counts_per_n: [f64; 3],
    /// Largest baseline drift rate (temperature), in counts per second: each taxel and axis
    /// drifts at a rate drawn per trial, uniform in +-this; the driver re-zeroes at the start.
    pub drift_counts_per_s: f64,
    /// Hysteresis of the normal force, as a fraction: unloading reads up to this much more
    /// than loading at the same force.
    pub hysteresis: f64,
    /// Largest cross-talk between a taxel's axes, as a fraction of the force on the other
    /// axis: each taxel's coupling drawn per trial, uniform in +-this.
    pub crosstalk: f64,
    /// Normal force per cell above which the reading does not rise, in newtons; 0 = none.
    pub saturation_n: f64,
}

impl Default for SkinImperfections {
    fn default() -> Self {
        Self::IDEAL
    }
}

impl SkinImperfections {
    /// The skin as it was first simulated: 10 counts of noise, no drift, hysteresis,
    /// cross-talk or saturation.
    pub const IDEAL: Self = Self {
        noise_counts: 10.0,
        counts_per_n: [600.0, 600.0, 1200.0],
        drift_counts_per_s: 0.0,
        hysteresis: 0.0,
        crosstalk: 0.0,
        saturation_n: 0.0,
    };
}

/// Everything the simulator does not do perfectly.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Imperfections {
    /// The hand.
    pub hand: HandImperfections,
    /// The skin.
    pub skin: SkinImperfections,
}

/// A configured imperfection is out of its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("[world] {field} = {value} is outside {lo}..={hi}")]
pub struct ImperfectionError {
    /// The field of `[world]`, e.g. `imperfections.hand.backlash_rad`.
    pub field: &'static str,
    /// Its value.
    pub value: f64,
    /// The smallest allowed.
    pub lo: f64,
    /// The largest allowed.
    pub hi: f64,
}

impl Imperfections {
    /// The perfect rig (the `sim` profile).
    pub const IDEAL: Self = Self { hand: HandImperfections::IDEAL, skin: SkinImperfections::IDEAL };

    /// The same rig with the calibration offset, the read and skin noises, the backlash and
    /// the drift multiplied by `level` (0 takes them away; the rest stays).
    pub fn scaled(&self, level: f64) -> Self {
        let mut s = *self;
        s.hand.calibration_offset_rad *= level;
        s.hand.read_noise_rad *= level;
        s.hand.backlash_rad *= level;
        s.skin.noise_counts *= level;
        s.skin.drift_counts_per_s *= level;
        s
    }

    /// Checks every value against the range the model can take.
    pub fn check(&self) -> Result<(), ImperfectionError> {
        let h = &self.hand;
        let s = &self.skin;
        let checks = [
            ("imperfections.hand.calibration_offset_rad", h.calibration_offset_rad, 0.0, 0.2),
            ("imperfections.hand.read_noise_rad", h.read_noise_rad, 0.0, 0.2),
            ("imperfections.hand.backlash_rad", h.backlash_rad, 0.0, 0.1),
            ("imperfections.hand.friction_nm", h.friction_nm, 0.0, 0.2),
            ("imperfections.hand.damping_nm_s", h.damping_nm_s, 0.0, 1.0),
            ("imperfections.skin.noise_counts", s.noise_counts, 0.0, 1000.0),
            ("imperfections.skin.counts_per_n[0]", s.counts_per_n[0], 1.0, 10_000.0),
            ("imperfections.skin.counts_per_n[1]", s.counts_per_n[1], 1.0, 10_000.0),
            ("imperfections.skin.counts_per_n[2]", s.counts_per_n[2], 1.0, 10_000.0),
            ("imperfections.skin.drift_counts_per_s", s.drift_counts_per_s, 0.0, 100.0),
            ("imperfections.skin.hysteresis", s.hysteresis, 0.0, 0.5),
            ("imperfections.skin.crosstalk", s.crosstalk, 0.0, 0.5),
            ("imperfections.skin.saturation_n", s.saturation_n, 0.0, 50.0),
        ];
        match crate::first_out_of_range(checks) {
            Some((field, value, lo, hi)) => Err(ImperfectionError { field, value, lo, hi }),
            None => Ok(()),
        }
    }
}

/// How a rig profile's `[world]` section builds the simulated hand: the part of it that both
/// the world (which runs the hand) and the teacher (which fits the same scene to know where
/// the bottle opens) read. The section's other fields are the world's and are ignored here.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(default)]
pub struct HandBuild {
    /// How the hand and skin fall short of perfect.
    pub imperfections: Imperfections,
    /// Factor on the calibration offset, the noises, the backlash and the drift.
    pub imperfection_level: f64,
    /// What the world's own hand driver does to the positions it reads.
    pub position_filter: PositionFilter,
}

impl Default for HandBuild {
    fn default() -> Self {
        Self {
            imperfections: Imperfections::IDEAL,
            imperfection_level: 1.0,
            position_filter: PositionFilter::None,
        }
    }
}

impl HandBuild {
    /// The imperfections at the configured level, checked.
    pub fn imperfections(&self) -> Result<Imperfections, ImperfectionError> {
        let level = self.imperfection_level;
        if let Some((field, value, lo, hi)) =
            crate::first_out_of_range([("imperfection_level", level, 0.0, 10.0)])
        {
            return Err(ImperfectionError { field, value, lo, hi });
        }
        let scaled = self.imperfections.scaled(level);
        scaled.check()?;
        Ok(scaled)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaling_multiplies_the_four_random_effects_and_keeps_the_rest() {
        let nominal = Imperfections {
            hand: HandImperfections {
                calibration_offset_rad: 0.02,
                read_noise_rad: 0.01,
                quantize: true,
                backlash_rad: 0.01,
                friction_nm: 0.01,
                damping_nm_s: 0.015,
            },
            skin: SkinImperfections { drift_counts_per_s: 0.5, hysteresis: 0.1, ..SkinImperfections::IDEAL },
        };
        let twice = nominal.scaled(2.0);
        assert_eq!(twice.hand.calibration_offset_rad, 0.04);
        assert_eq!(twice.hand.backlash_rad, 0.02);
        assert_eq!(twice.skin.drift_counts_per_s, 1.0);
        assert_eq!(twice.skin.noise_counts, 20.0);
        assert_eq!(twice.hand.friction_nm, 0.01);
        assert_eq!(twice.skin.hysteresis, 0.1);
        assert!(!nominal.scaled(0.0).hand.exact_readings(), "quantization stays");
        assert!(nominal.check().is_ok());
        let bad = Imperfections { hand: HandImperfections { backlash_rad: 0.5, ..nominal.hand }, ..nominal };
        let e = bad.check().unwrap_err();
        assert_eq!(e.field, "imperfections.hand.backlash_rad");
        assert!(e.to_string().contains("imperfections.hand.backlash_rad = 0.5"), "{e}");
    }
}
