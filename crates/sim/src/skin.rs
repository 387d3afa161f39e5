//! The simulated uSkin: 368 taxels on the hand's links, each reading the 3-axis force of the
//! contacts near it, as raw 16-bit counts with baseline, noise and per-patch refresh.
//!
//! A contact's force (normal and friction, from MuJoCo) is shared among the taxels of the
//! touching link by a Gaussian kernel of their distance to the contact point. Each taxel
//! reports it in its own frame: z along the outward normal (pressing in is positive), x and y
//! tangential. Patches refresh in turn, two or so per 100 Hz frame, so the whole skin is new
//! every 10 frames, as the real skin over the XELA server is.
//!
//! A cell is not a perfect force sensor ([`SkinImperfections`]): the normal force saturates,
//! reads low while loading and high while unloading (hysteresis), leaks into the other axes
//! (cross-talk), and the baseline drifts through a trial, as the real uSkin's do.

use blindswitch_allegro::FINGER_GEOMETRY;
use blindswitch_schemas::layout::{PatchSite, AXES, PATCHES, SKIN, TACTILE_VALUES, TAXELS};
use mujoco_rs::prelude::*;
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::imperfect::SkinImperfections;
use crate::mjcf::LINK_RADIUS_M;
use crate::world::SimError;

/// Taxel pitch on the flat patches, in metres.
pub const PITCH_M: f64 = 0.004667;
/// Width of the kernel that shares a contact's force among nearby taxels, in metres.
pub const KERNEL_SIGMA_M: f64 = 0.004;
/// Mixed into a trial's seed for the cells' drift rates and cross-talk, so that they draw
/// from a stream of their own and the baselines and noise stay what they were.
const CELL_STREAM: u64 = 0x736b_696e_6365_6c6c;
/// Time between two frames, in seconds.
const FRAME_S: f64 = blindswitch_schemas::timing::FRAME_NS as f64 * 1e-9;
/// Frames it takes to refresh every patch once (100 Hz frames, a 10 Hz whole-skin refresh).
pub const REFRESH_FRAMES: usize = 10;
/// Nominal no-contact baselines (x, y, z), in counts; each taxel deviates from them a little.
pub const BASELINE_COUNTS: [f64; 3] = [32_500.0, 32_500.0, 37_000.0];

/// One taxel: where it sits on its link, and its frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Taxel {
    /// Body (link) id it sits on.
    pub body: usize,
    /// Position in the body frame.
    pub pos_m: Vector3<f64>,
    /// Outward normal (the taxel's z axis) in the body frame.
    pub normal: Vector3<f64>,
    /// First tangent (the taxel's x axis) in the body frame.
    pub tangent: Vector3<f64>,
}

/// A body's rotation from MuJoCo's `xmat` (row-major 3x3).
pub(crate) fn rotation(xmat: &[f64; 9]) -> Matrix3<f64> {
    Matrix3::from_row_slice(xmat)
}

const FINGER_NAMES: [&str; 4] = ["index", "middle", "ring", "thumb"];

/// A taxel's position, normal and first tangent in its link's frame.
type TaxelFrame = (Vector3<f64>, Vector3<f64>, Vector3<f64>);

/// A taxel near a contact: its index, kernel weight, and its axes in the world frame.
struct Near {
    index: usize,
    weight: f64,
    normal: Vector3<f64>,
    x_axis: Vector3<f64>,
    y_axis: Vector3<f64>,
}

/// The link body name and taxel frames of a patch.
fn patch_taxels(site: PatchSite) -> (String, Vec<TaxelFrame>) {
    match site {
        PatchSite::Fingertip { finger } => {
            let g = &FINGER_GEOMETRY[finger];
            let centre = Vector3::from(g.links_m[3]);
            let r = g.tip_radius_m;
            let mut taxels = Vec::new();
            // 5 rows of elevation x 6 columns of azimuth on the pad (+x) side of the sphere.
            for row in 0..5 {
                let el = (-30.0 + 20.0 * f64::from(row)).to_radians();
                for col in 0..6 {
                    let az = (-62.5 + 25.0 * f64::from(col)).to_radians();
                    let n = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
                    let t = Vector3::z().cross(&n);
                    taxels.push((centre + n * r, n, t));
                }
            }
            (format!("{}_link3", FINGER_NAMES[finger]), taxels)
        }
        PatchSite::Phalanx { finger, segment } => {
            // Fingers carry patches on links 1-3, the thumb on links 2-3; all on the pad side.
            let link = if finger == 3 { segment + 2 } else { segment + 1 };
            let length = FINGER_GEOMETRY[finger].links_m[link][2];
            let mid = if link == 3 { 0.5 * length.min(0.02) } else { 0.5 * length };
            let mut taxels = Vec::new();
            for row in 0..4 {
                for col in 0..4 {
                    let z = mid + (f64::from(row) - 1.5) * PITCH_M;
                    let y = (f64::from(col) - 1.5) * PITCH_M;
                    taxels.push((Vector3::new(LINK_RADIUS_M, y, z), Vector3::x(), Vector3::y()));
                }
            }
            (format!("{}_link{link}", FINGER_NAMES[finger]), taxels)
        }
        PatchSite::Palm { patch } => {
            let y0 = (f64::from(patch as u8) - 1.0) * 0.035;
            let mut taxels = Vec::new();
            for row in 0..6 {
                for col in 0..4 {
                    let z = -0.04 + (f64::from(row) - 2.5) * PITCH_M;
                    let y = y0 + (f64::from(col) - 1.5) * PITCH_M;
                    taxels.push((Vector3::new(0.0111, y, z), Vector3::x(), Vector3::y()));
                }
            }
            ("palm".to_owned(), taxels)
        }
    }
}

/// The simulated skin of one world.
#[derive(Debug, Clone)]
pub struct Skin {
    taxels: Vec<Taxel>,
    baseline: Vec<[f64; 3]>,
    values: [u16; TACTILE_VALUES],
    rng: ChaCha8Rng,
    frame: usize,
    imperfections: SkinImperfections,
    /// Each taxel's drift rate per axis, in counts per second (empty without drift).
    drift: Vec<[f64; 3]>,
    /// Each taxel's cross-talk: what axis `a` reads of the force on the other two (empty
    /// without cross-talk).
    coupling: Vec<[[f64; 2]; 3]>,
    /// Each taxel's last normal force as read (the hysteresis's memory), in newtons.
    normal_read: Vec<f64>,
}

impl Skin {
    /// Lays the taxels on the model's links; `seed` fixes baselines, noise, drift and
    /// cross-talk.
    pub fn new(model: &MjModel, seed: u64, imperfections: &SkinImperfections) -> Result<Self, SimError> {
        let mut taxels = Vec::with_capacity(TAXELS);
        for patch in SKIN {
            let (body_name, list) = patch_taxels(patch.site);
            let body = model
                .name_to_id(MjtObjBase::mjOBJ_BODY, &body_name)
                .ok_or(SimError::MissingBody(patch.name))?;
            debug_assert_eq!(list.len(), patch.taxels, "{}", patch.name);
            taxels.extend(list.into_iter().map(|(pos_m, normal, tangent)| Taxel {
                body,
                pos_m,
                normal,
                tangent,
            }));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let baseline = (0..TAXELS)
            .map(|_| {
                let mut b = BASELINE_COUNTS;
                b[0] += rng.random_range(-500.0..500.0);
                b[1] += rng.random_range(-500.0..500.0);
                b[2] += rng.random_range(-300.0..300.0);
                b
            })
            .collect::<Vec<_>>();
        let mut cells = ChaCha8Rng::seed_from_u64(seed ^ CELL_STREAM);
        let d = imperfections.drift_counts_per_s;
        let drift = if d > 0.0 {
            (0..TAXELS).map(|_| std::array::from_fn(|_| cells.random_range(-d..=d))).collect()
        } else {
            Vec::new()
        };
        let c = imperfections.crosstalk;
        let coupling = if c > 0.0 {
            (0..TAXELS)
                .map(|_| std::array::from_fn(|_| std::array::from_fn(|_| cells.random_range(-c..=c))))
                .collect()
        } else {
            Vec::new()
        };
        let mut skin = Self {
            taxels,
            baseline,
            values: [0; TACTILE_VALUES],
            rng,
            frame: 0,
            imperfections: *imperfections,
            drift,
            coupling,
            normal_read: vec![0.0; TAXELS],
        };
        let forces = vec![[0.0; 3]; TAXELS];
        for p in 0..PATCHES {
            skin.write_patch(p, &forces);
        }
        Ok(skin)
    }

    /// The taxels, in frame order.
    pub fn taxels(&self) -> &[Taxel] {
        &self.taxels
    }

    /// The no-contact baseline of a value of the frame (taxel-major, x y z).
    pub fn baseline(&self, value: usize) -> f64 {
        self.baseline[value / AXES][value % AXES]
    }

    /// Reads the next frame: refreshes this frame's patches from the contacts now, holds the
    /// others. Returns the raw counts and which patches are fresh.
    pub fn read(
        &mut self,
        model: &MjModel,
        data: &MjData<std::sync::Arc<MjModel>>,
    ) -> ([u16; TACTILE_VALUES], [bool; PATCHES]) {
        let fresh: [bool; PATCHES] =
            std::array::from_fn(|p| p % REFRESH_FRAMES == self.frame % REFRESH_FRAMES);
        self.frame += 1;
        let forces = self.taxel_forces(model, data, &fresh);
        for (p, is_fresh) in fresh.iter().enumerate() {
            if *is_fresh {
                self.write_patch(p, &forces);
            }
        }
        (self.values, fresh)
    }

    fn write_patch(&mut self, patch: usize, forces: &[[f64; 3]]) {
        let p = &SKIN[patch];
        let im = self.imperfections;
        let since_reset_s = self.frame as f64 * FRAME_S;
        #[allow(clippy::needless_range_loop, reason = "t indexes forces, baselines and values alike")]
        for t in p.first_taxel..p.first_taxel + p.taxels {
            let f = self.cell_force(t, forces[t]);
            let scale = im.counts_per_n;
            for axis in 0..AXES {
                let noise = gaussian(&mut self.rng) * im.noise_counts;
                let mut counts = self.baseline[t][axis] + scale[axis] * f[axis] + noise;
                if let Some(rate) = self.drift.get(t) {
                    counts += rate[axis] * since_reset_s;
                }
                self.values[t * AXES + axis] = counts.round().clamp(0.0, 65_535.0) as u16;
            }
        }
    }

    /// The force a cell reports for the force `f` on it (x, y shear, z normal): saturated,
    /// with the normal's hysteresis and the axes' cross-talk. The perfect skin reports `f`.
    fn cell_force(&mut self, t: usize, mut f: [f64; 3]) -> [f64; 3] {
        let im = self.imperfections;
        if im.saturation_n > 0.0 {
            f[2] = f[2].min(im.saturation_n);
        }
        if im.hysteresis > 0.0 {
            // A rate-independent play on the normal force: loading reads up to `hysteresis`
            // low, and unloading holds the reading until the force falls below it, so the
            // unloading branch lies above the loading one (the elastomer recovers late).
            let z =
                if f[2] > 0.0 { self.normal_read[t].clamp((1.0 - im.hysteresis) * f[2], f[2]) } else { f[2] };
            self.normal_read[t] = z;
            f[2] = z;
        }
        if let Some(c) = self.coupling.get(t) {
            let base = f;
            f = [
                base[0] + c[0][0] * base[1] + c[0][1] * base[2],
                base[1] + c[1][0] * base[0] + c[1][1] * base[2],
                base[2] + c[2][0] * base[0] + c[2][1] * base[1],
            ];
        }
        f
    }

    /// Force on every taxel of the fresh patches, in its own frame (x, y shear; z pressing in).
    fn taxel_forces(
        &self,
        model: &MjModel,
        data: &MjData<std::sync::Arc<MjModel>>,
        fresh: &[bool; PATCHES],
    ) -> Vec<[f64; 3]> {
        let mut forces = vec![[0.0; 3]; TAXELS];
        let geom_body = model.geom_bodyid();
        let xpos = data.xpos();
        let xmat = data.xmat();
        let patch_of =
            |t: usize| SKIN.iter().position(|p| (p.first_taxel..p.first_taxel + p.taxels).contains(&t));
        for (c, contact) in data.contact().iter().enumerate() {
            let f = data.contact_force(c);
            let frame = &contact.frame;
            let n = Vector3::new(frame[0], frame[1], frame[2]);
            let t1 = Vector3::new(frame[3], frame[4], frame[5]);
            let t2 = Vector3::new(frame[6], frame[7], frame[8]);
            let at = Vector3::from(contact.pos);
            // Force of geom1 on geom2, in the world frame.
            let world = n * f[0] + t1 * f[1] + t2 * f[2];
            for (geom, sign) in [(contact.geom1, -1.0), (contact.geom2, 1.0)] {
                let Ok(geom) = usize::try_from(geom) else { continue };
                let body = geom_body[geom] as usize;
                let on_body = world * sign;
                let rot = rotation(&xmat[body]);
                let origin = Vector3::from(xpos[body]);
                let near: Vec<Near> = self
                    .taxels
                    .iter()
                    .enumerate()
                    .filter(|(_, tx)| tx.body == body)
                    .filter_map(|(i, tx)| {
                        let d2 = (rot * tx.pos_m + origin - at).norm_squared();
                        let w = (-d2 / (2.0 * KERNEL_SIGMA_M * KERNEL_SIGMA_M)).exp();
                        (d2 < (3.0 * KERNEL_SIGMA_M).powi(2)).then(|| {
                            let normal = rot * tx.normal;
                            let tangent = rot * tx.tangent;
                            Near {
                                index: i,
                                weight: w,
                                normal,
                                x_axis: tangent,
                                y_axis: normal.cross(&tangent),
                            }
                        })
                    })
                    .collect();
                let total: f64 = near.iter().map(|n| n.weight).sum();
                if total <= 0.0 {
                    continue;
                }
                for n in near {
                    if !patch_of(n.index).is_some_and(|p| fresh[p]) {
                        continue;
                    }
                    let share = on_body * n.weight / total;
                    forces[n.index][0] += share.dot(&n.x_axis);
                    forces[n.index][1] += share.dot(&n.y_axis);
                    forces[n.index][2] += -share.dot(&n.normal);
                }
            }
        }
        forces
    }
}

/// A standard normal sample (Box-Muller).
pub(crate) fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn skin(imperfections: SkinImperfections) -> Skin {
        let model = MjModel::from_xml_string(&crate::mjcf::hand_model()).unwrap();
        Skin::new(&model, 3, &imperfections).unwrap()
    }

    #[test]
    fn normal_force_reads_low_while_loading_and_high_while_unloading() {
        let mut s = skin(SkinImperfections { hysteresis: 0.1, ..SkinImperfections::IDEAL });
        // Load 0 -> 3 N and unload to 0 in 0.1 N steps; read the same force on both branches.
        let steps: Vec<f64> = (0..=30).map(|i| 0.1 * f64::from(i)).collect();
        let loading: Vec<f64> = steps.iter().map(|&f| s.cell_force(0, [0.0, 0.0, f])[2]).collect();
        let unloading: Vec<f64> = steps.iter().rev().map(|&f| s.cell_force(0, [0.0, 0.0, f])[2]).collect();
        let unloading: Vec<f64> = unloading.into_iter().rev().collect();
        for (i, f) in steps.iter().enumerate() {
            assert!(loading[i] <= *f + 1e-12 && loading[i] >= 0.9 * f - 1e-12, "loading {f}: {}", loading[i]);
            assert!(unloading[i] >= loading[i] - 1e-12, "unloading below loading at {f}");
        }
        // The widest gap between the branches is about 10% of the range (at 2.7 N: 2.7 - 2.43).
        let gap = steps.iter().enumerate().map(|(i, _)| unloading[i] - loading[i]).fold(0.0, f64::max);
        assert!((gap / 3.0 - 0.09).abs() < 0.01, "widest gap {gap} N of 3 N");
        // Fully unloaded it reads zero again.
        assert_eq!(s.cell_force(0, [0.0, 0.0, 0.0])[2], 0.0);
    }

    #[test]
    fn a_cell_saturates_and_its_axes_leak_into_each_other() {
        let mut s =
            skin(SkinImperfections { saturation_n: 3.0, crosstalk: 0.05, ..SkinImperfections::IDEAL });
        let f = s.cell_force(7, [0.0, 0.0, 5.0]);
        assert_eq!(f[2], 3.0, "the normal saturates (no shear to leak into it)");
        assert!(f[0].abs() <= 0.05 * 3.0 && f[0] != 0.0, "x leak {}", f[0]);
        assert!(f[1].abs() <= 0.05 * 3.0 && f[1] != 0.0, "y leak {}", f[1]);
        // The perfect cell reports the force as it is.
        let mut ideal = skin(SkinImperfections::IDEAL);
        assert_eq!(ideal.cell_force(7, [0.2, -0.1, 5.0]), [0.2, -0.1, 5.0]);
    }

    #[test]
    fn the_baseline_drifts_from_the_reset_on() {
        let model = std::sync::Arc::new(MjModel::from_xml_string(&crate::mjcf::hand_model()).unwrap());
        let data = MjData::new(model.clone());
        let im = SkinImperfections { drift_counts_per_s: 2.0, noise_counts: 0.0, ..SkinImperfections::IDEAL };
        let mut s = Skin::new(&model, 9, &im).unwrap();
        let (start, _) = s.read(&model, &data);
        // 60 s of frames without contact: each value moved by its rate x 60 s, within +-120.
        let mut last = start;
        for _ in 0..6000 {
            last = s.read(&model, &data).0;
        }
        let moved: Vec<f64> = start.iter().zip(&last).map(|(a, b)| f64::from(*b) - f64::from(*a)).collect();
        assert!(
            moved.iter().all(|d| d.abs() <= 121.0),
            "{:?}",
            moved.iter().fold(0.0f64, |m, d| m.max(d.abs()))
        );
        assert!(moved.iter().filter(|d| d.abs() > 30.0).count() > moved.len() / 2, "most values drifted");
    }

    /// The skin's geometry moved from hand-written arithmetic to nalgebra. The recorded
    /// demonstrations (and so the dataset's content hash and every trained model) depend on
    /// these values to the bit, so the library must do the same operations in the same order.
    #[test]
    fn nalgebra_geometry_is_bit_identical_to_the_arithmetic_it_replaced() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut v = || -> [f64; 3] { std::array::from_fn(|_| rng.random_range(-1.0..1.0)) };
        for _ in 0..1000 {
            let (a, b, c) = (v(), v(), v());
            let (m0, m1, m2) = (v(), v(), v());
            let mat = [m0[0], m0[1], m0[2], m1[0], m1[1], m1[2], m2[0], m2[1], m2[2]];
            let rotated = rotation(&mat) * Vector3::from(a) + Vector3::from(b);
            let by_hand: [f64; 3] = std::array::from_fn(|i| {
                mat[3 * i] * a[0] + mat[3 * i + 1] * a[1] + mat[3 * i + 2] * a[2] + b[i]
            });
            assert_eq!(<[f64; 3]>::from(rotated), by_hand);
            let cross = Vector3::from(a).cross(&Vector3::from(b));
            let cross_by_hand =
                [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
            assert_eq!(<[f64; 3]>::from(cross), cross_by_hand);
            assert_eq!(Vector3::from(a).dot(&Vector3::from(c)), a[0] * c[0] + a[1] * c[1] + a[2] * c[2]);
            let d = Vector3::from(a) - Vector3::from(c);
            assert_eq!(d.norm_squared(), (0..3).map(|k| (a[k] - c[k]).powi(2)).sum::<f64>());
            let s = Vector3::from(a) * c[0] + Vector3::from(b) * c[1] + Vector3::from(c) * c[2];
            let s_by_hand: [f64; 3] = std::array::from_fn(|i| c[0] * a[i] + c[1] * b[i] + c[2] * c[i]);
            assert_eq!(<[f64; 3]>::from(s), s_by_hand);
        }
    }
}
