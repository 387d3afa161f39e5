//! Fixed sizes of the hand and the skin, and the order of values inside messages.
//!
//! These numbers are part of the wire contract: changing one changes every `.msg` file that
//! uses it, and the contract test fails until both sides agree.

/// Fingers of the Allegro Hand, in index order.
pub const FINGERS: usize = 4;
/// Joints per finger, base to tip.
pub const JOINTS_PER_FINGER: usize = 4;
/// Joints of the hand. Joint `i` of finger `f` is index `4 * f + i`.
pub const JOINTS: usize = FINGERS * JOINTS_PER_FINGER;
/// Finger index of the thumb.
pub const THUMB: usize = 3;

/// Index of joint `joint` (0 = base) of finger `finger` (0 index, 1 middle, 2 ring, 3 thumb).
pub const fn joint_index(finger: usize, joint: usize) -> usize {
    finger * JOINTS_PER_FINGER + joint
}

/// Force axes per taxel (x, y, z).
pub const AXES: usize = 3;
/// Taxels on the whole hand.
pub const TAXELS: usize = 368;
/// Values in one whole-hand tactile frame.
pub const TACTILE_VALUES: usize = TAXELS * AXES;
/// Values in the thumb-only tactile vector (fingertip + two phalanx patches).
pub const THUMB_TACTILE_VALUES: usize = 62 * AXES;
/// Features each tactile autoencoder compresses its input to.
pub const TACTILE_FEATURES: usize = 10;
/// Input modalities the policy weighs with attention: whole tactile, thumb tactile, joints, torques.
pub const MODALITIES: usize = 4;

/// Where a uSkin patch sits on the hand.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PatchSite {
    /// Curved fingertip sensor of a finger.
    Fingertip {
        /// Finger index (0 index .. 3 thumb).
        finger: usize,
    },
    /// Flat 4x4 patch on a phalanx, `segment` 0 nearest the palm.
    Phalanx {
        /// Finger index (0 index .. 3 thumb).
        finger: usize,
        /// Segment along the finger, 0 nearest the palm.
        segment: usize,
    },
    /// 4x6 patch on the palm.
    Palm {
        /// Palm patch number.
        patch: usize,
    },
}

/// One uSkin patch: where it is, and which taxels of the frame are its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Patch {
    /// Short stable name, e.g. `index_tip`, `thumb_phalanx1`, `palm2`.
    pub name: &'static str,
    /// Where the patch sits.
    pub site: PatchSite,
    /// Index of the patch's first taxel in the frame.
    pub first_taxel: usize,
    /// Number of taxels on the patch.
    pub taxels: usize,
}

impl Patch {
    /// Range of this patch's values in a `TactileFrame::raw` array (taxel-major, x y z).
    pub const fn value_range(&self) -> std::ops::Range<usize> {
        self.first_taxel * AXES..(self.first_taxel + self.taxels) * AXES
    }

    /// True for the patches whose taxels make up the thumb-only tactile vector.
    pub const fn is_thumb(&self) -> bool {
        matches!(self.site, PatchSite::Fingertip { finger: THUMB } | PatchSite::Phalanx { finger: THUMB, .. })
    }
}

const fn tip(name: &'static str, finger: usize, first_taxel: usize) -> Patch {
    Patch { name, site: PatchSite::Fingertip { finger }, first_taxel, taxels: 30 }
}
const fn phalanx(name: &'static str, finger: usize, segment: usize, first_taxel: usize) -> Patch {
    Patch { name, site: PatchSite::Phalanx { finger, segment }, first_taxel, taxels: 16 }
}
const fn palm(name: &'static str, patch: usize, first_taxel: usize) -> Patch {
    Patch { name, site: PatchSite::Palm { patch }, first_taxel, taxels: 24 }
}

/// Number of uSkin patches.
pub const PATCHES: usize = 18;

/// The uSkin patches in frame order (see `TactileFrame.msg`).
pub const SKIN: [Patch; PATCHES] = [
    tip("index_tip", 0, 0),
    tip("middle_tip", 1, 30),
    tip("ring_tip", 2, 60),
    tip("thumb_tip", 3, 90),
    phalanx("index_phalanx0", 0, 0, 120),
    phalanx("index_phalanx1", 0, 1, 136),
    phalanx("index_phalanx2", 0, 2, 152),
    phalanx("middle_phalanx0", 1, 0, 168),
    phalanx("middle_phalanx1", 1, 1, 184),
    phalanx("middle_phalanx2", 1, 2, 200),
    phalanx("ring_phalanx0", 2, 0, 216),
    phalanx("ring_phalanx1", 2, 1, 232),
    phalanx("ring_phalanx2", 2, 2, 248),
    phalanx("thumb_phalanx0", 3, 0, 264),
    phalanx("thumb_phalanx1", 3, 1, 280),
    palm("palm0", 0, 296),
    palm("palm1", 1, 320),
    palm("palm2", 2, 344),
];

/// Picks the thumb-only tactile vector (186 values) out of a whole-hand frame.
pub fn thumb_values<T: Copy>(raw: &[T; TACTILE_VALUES]) -> Vec<T> {
    SKIN.iter().filter(|p| p.is_thumb()).flat_map(|p| raw[p.value_range()].iter().copied()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patches_tile_the_frame_without_gaps() {
        let mut next = 0;
        for p in SKIN {
            assert_eq!(p.first_taxel, next, "patch {} starts at the wrong taxel", p.name);
            next += p.taxels;
        }
        assert_eq!(next, TAXELS);
    }

    #[test]
    fn thumb_vector_has_186_values_in_patch_order() {
        let raw: [u16; TACTILE_VALUES] = std::array::from_fn(|i| i as u16);
        let thumb = thumb_values(&raw);
        assert_eq!(thumb.len(), THUMB_TACTILE_VALUES);
        assert_eq!(thumb[0], 270); // thumb_tip starts at taxel 90
        assert_eq!(thumb[90], 792); // thumb_phalanx0 starts at taxel 264
    }
}
