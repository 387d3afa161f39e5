//! Where the bottle sits in the hand, and the postures that hold, slide and open it.
//!
//! Everything is derived from the hand's kinematics (forward kinematics of the hand model), so
//! a bottle of another size or cross-section gets a posture that fits it: the thumb's flick
//! sweeps its tip along the bottle axis just under the body, and the lid's lip is placed in
//! the middle of that sweep at slide offset 0. The openable window is therefore where the lip lies inside
//! the sweep; outside it the thumb starts beyond the lip or cannot push it far enough.
//!
//! An attempt ends with the thumb feeling for the lid from outside: it drops below the lip,
//! passes outward beyond where a shut lip can be, rises to lip height and comes back inward
//! along the bottle. A shut lid, wherever the bottle sits and however the flick failed,
//! stops it on the lip's outer face; after an opening nothing is there. So the lid's state is
//! in the touch at the attempt's last tick, where the policy decides, and where the thumb
//! stopped (its joint angle) says where the lip is (docs/lid.md has the forces).

use std::sync::Arc;

use blindswitch_schemas::layout::JOINTS;
use mujoco_rs::prelude::*;

use crate::catalog::{Bottle, Shape};
use crate::mjcf::hand_model;
use crate::world::SimError;

/// Thumb abduction (joint 12) where the flick starts and ends: decreasing it sweeps the tip
/// outward along +y, the bottle axis.
pub const FLICK_FROM_RAD: f64 = 1.0;
/// See [`FLICK_FROM_RAD`].
pub const FLICK_TO_RAD: f64 = 0.5;
/// How much the thumb's distal joints straighten to drop the tip below the lip, in radians.
pub const THUMB_DROP_RAD: f64 = 0.4;
/// How far the lip must be pushed past first contact to break the detent (2 r x detent angle
/// for r = 25 mm), plus the fingertip radius: the margins of the openable window, in metres.
const PUSH_M: f64 = 0.024;
/// Thumb abduction while it waits clear of the lid.
pub const THUMB_PARKED_RAD: f64 = 1.35;
/// Thumb abduction where the confirming pass rises to lip height, outward of the sweep's end
/// (0.5): the tip comes up there beyond a shut lip for every slide offset the evaluation
/// uses; further out (toward the joint's limit, 0.263) it would come back to the lip from
/// beside it rather than from outside and graze it (docs/lid.md has the measured range).
pub const CONFIRM_FROM_RAD: f64 = 0.40;
/// How far inward of the sweep's end the tip comes down when it drops below the lip, in
/// metres.
const DROP_INWARD_M: f64 = 0.005;
/// How far past the sweep's start the thumb comes back after the flick, at lip height, in
/// metres: it confirms by touch where the closed lid would be (see [`Placement::flick`]).
pub const RETURN_PAST_START_M: f64 = 0.025;
/// Gap left between the thumb tip's path at lip height and the body's underside, in metres.
const PATH_CLEARANCE_M: f64 = 0.001;
/// Ticks (10 Hz) of the ramp from the pre-grasp posture to the grasp, and of the settling there.
pub const GRASP_TICKS: [u32; 2] = [5, 3];
/// Ticks (10 Hz) of each step of an opening attempt: the ramps to key postures 0-3 of
/// [`Placement::flick`], a hold at the end of the sweep (a learned copy of the motion cuts
/// the corner without it and falls short of the lip), the drop below the lip, the pass
/// outward, the rise there, the ramp back inward to the confirming return
/// ([`FLICK_CONFIRM`]), and the rest there that ends the attempt (long enough that the
/// touch, or its absence, lasts over the ticks before the decision).
pub const FLICK_TICKS: [u32; 10] = [3, 3, 3, 5, 4, 2, 3, 2, 5, 6];
/// Ticks of the ramps from the confirming return back to the grasp when the lid stayed shut.
pub const RETRACT_TICKS: [u32; 4] = [3, 3, 3, 2];
/// How far the fingertips press into the bottle surface in the grasp posture, in metres.
pub const GRASP_PRESS_M: f64 = 0.006;

/// Where a bottle sits and how the hand holds it.
#[derive(Debug, Clone, PartialEq)]
pub struct Placement {
    /// Bottle axis position (x, z) in the palm frame, in metres.
    pub axis_xz_m: [f64; 2],
    /// y of the lid face (the cap end of the body) at slide offset 0, in metres.
    pub cap_y_m: f64,
    /// Grasp posture: fingers pressing on the bottle top, thumb parked below the lip.
    pub grasp_rad: [f64; JOINTS],
    /// Thumb joints 1-3 for the flick (joint 0 runs from FLICK_FROM_RAD to FLICK_TO_RAD).
    pub thumb_flex_rad: [f64; 3],
    /// y range of the thumb tip over the flick, in metres.
    pub sweep_y_m: [f64; 2],
    /// Slide offsets between which a flick opens the lid, in metres: from kinematics in
    /// [`place`], then as found by trying flicks in [`crate::Scene::new`], which also moves
    /// the cap so that the window is centred on 0.
    pub window_m: [f64; 2],
    /// Thumb abduction where the tip drops below the lip after the sweep: straightening the
    /// distal joints swings the tip outward, so it drops at a larger abduction that brings it
    /// down and a little inward, off the lip instead of pushing it on (which would be a second
    /// flick and widen the window).
    pub drop_rad: f64,
    /// Thumb abduction at the end of the flick's return, where the tip confirms the lid.
    pub return_rad: f64,
    /// y of the thumb tip's centre at the end of the return, in metres.
    pub return_tip_y_m: f64,
}

/// Index into [`Placement::flick`] of the posture that ends an opening attempt: the thumb
/// come back inward at lip height from beyond the lip, resting against the shut lid's outer
/// face, or free if the lid opened.
pub const FLICK_CONFIRM: usize = 7;

/// Forward kinematics of the hand model.
pub struct Kinematics {
    model: Arc<MjModel>,
    data: MjData<Arc<MjModel>>,
    tips: [usize; 4],
}

impl Kinematics {
    /// The hand's kinematics.
    pub fn new() -> Result<Self, SimError> {
        let model =
            Arc::new(MjModel::from_xml_string(&hand_model()).map_err(|e| SimError::Model(e.to_string()))?);
        let mut tips = [0; 4];
        for (i, name) in ["index_tip", "middle_tip", "ring_tip", "thumb_tip"].into_iter().enumerate() {
            tips[i] = model.name_to_id(MjtObjBase::mjOBJ_GEOM, name).ok_or(SimError::MissingGeom(name))?;
        }
        let data = MjData::new(model.clone());
        Ok(Self { model, data, tips })
    }

    /// Fingertip centres (index, middle, ring, thumb) in the palm frame for a posture.
    pub fn tips(&mut self, posture: &[f64; JOINTS]) -> [[f64; 3]; 4] {
        self.data.qpos_mut()[..JOINTS].copy_from_slice(posture);
        self.data.kinematics();
        let xpos = self.data.geom_xpos();
        self.tips.map(|g| [xpos[g][0], xpos[g][1], xpos[g][2] - crate::mjcf::PALM_HEIGHT_M])
    }

    /// The model, for callers that need its sizes.
    pub fn model(&self) -> &MjModel {
        &self.model
    }
}

fn thumb(posture: &mut [f64; JOINTS], j0: f64, flex: [f64; 3]) {
    posture[12] = j0;
    posture[13..16].copy_from_slice(&flex);
}

/// Thumb joints 1-3 with the tip dropped below the lip.
fn low(flex: [f64; 3]) -> [f64; 3] {
    [flex[0], flex[1] - THUMB_DROP_RAD, flex[2] - THUMB_DROP_RAD]
}

/// Finds the placement of a bottle.
pub fn place(bottle: &Bottle, kin: &mut Kinematics) -> Placement {
    let r_tip = blindswitch_allegro::FINGER_GEOMETRY[3].tip_radius_m;
    let r = bottle.radius_m;

    // 1. The thumb: the highest tip path in front of the palm, at mid-flick.
    let mid = 0.5 * (FLICK_FROM_RAD + FLICK_TO_RAD);
    let mut best: Option<(f64, [f64; 3], [f64; 3])> = None;
    for a in 0..=16 {
        for b in 0..=16 {
            let flex = [0.05 * f64::from(a), 0.3 + 0.05 * f64::from(b), 0.3 + 0.05 * f64::from(b)];
            let mut posture = [0.0; JOINTS];
            thumb(&mut posture, mid, flex);
            let tip = kin.tips(&posture)[3];
            if tip[0] >= 0.085 && best.is_none_or(|(z, _, _)| tip[2] > z) {
                best = Some((tip[2], flex, tip));
            }
        }
    }
    let (_, thumb_flex, thumb_tip) = best.unwrap_or((0.0, [0.4, 0.6, 0.6], [0.09, 0.06, -0.01]));

    // 2. The flick's sweep, and the lip in its middle (the thumb's tip depends on the thumb's
    // joints only, so the fingers can be found after it).
    let mut posture = [0.0; JOINTS];
    thumb(&mut posture, FLICK_FROM_RAD, thumb_flex);
    let from_y = kin.tips(&posture)[3][1];
    thumb(&mut posture, FLICK_TO_RAD, thumb_flex);
    let to_y = kin.tips(&posture)[3][1];
    // The lip opens if the tip meets it from the inside (lip beyond from_y + r_tip) and can
    // still push it PUSH_M further before the sweep ends.
    let lo = from_y + r_tip;
    let hi = to_y + r_tip - PUSH_M;
    let cap_y = 0.5 * (lo + hi);

    // 3. The bottle: its bottom just above the thumb path, the path a little in front of the
    // axis. A tapered body is deepest over the sweep at one of its ends.
    let dx = 0.3 * bottle.half_width();
    let depth = bottle.depth_at(dx, 0.0).max(bottle.depth_at(dx, cap_y - from_y));
    let axis_x = thumb_tip[0] - dx;
    // The tip swings outward in x as the thumb abducts: where it comes back at lip height
    // (down to CONFIRM_FROM_RAD) it passes under the flat bottom of a box, or the wide one of
    // an oval, where a round body curves away. For every section but the round one the whole
    // path at lip height, to where the return ends, must clear the body too (with the
    // mid-flick rule alone a box pressed 1.7 N on the thumb after its lid had opened). A round
    // body keeps the first catalog's rule (clear at mid-flick; the tip grazes it where the
    // sweep starts), on which the ideal rig's results were measured.
    let upper = blindswitch_allegro::JOINT_SPECS[12].upper_rad;
    let mut path = [0.0; JOINTS];
    let return_rad = nearest_j0(kin, &path, thumb_flex, FLICK_FROM_RAD, upper, from_y - RETURN_PAST_START_M);
    let steps = ((return_rad - CONFIRM_FROM_RAD) / 0.01).floor() as u32;
    let path_z = (0..=steps)
        .map(|k| {
            thumb(&mut path, CONFIRM_FROM_RAD + 0.01 * f64::from(k), thumb_flex);
            let tip = kin.tips(&path)[3];
            tip[2] + axis_above(bottle, tip, axis_x, cap_y, r_tip) + PATH_CLEARANCE_M
        })
        .fold(f64::NEG_INFINITY, f64::max);
    let axis_z = thumb_tip[2] + r_tip + depth + 0.001;
    let axis_z = if bottle.shape == Shape::Cylinder { axis_z } else { axis_z.max(path_z) };

    // 4. The fingers: the posture whose middle tip presses on the bottle top, where that tip
    // meets the body (a tapered body's top slopes).
    let mut grasp = [0.0; JOINTS];
    let mut best_err = f64::INFINITY;
    for a in 0..=32 {
        for b in 0..=34 {
            let (j1, j2) = (0.05 * f64::from(a), 0.05 * f64::from(b));
            let mut posture = [0.0; JOINTS];
            for f in 0..3 {
                posture[4 * f + 1] = j1;
                posture[4 * f + 2] = j2;
                posture[4 * f + 3] = 0.6 * j2;
            }
            let tip = kin.tips(&posture)[1];
            let top = r * bottle.scale_at(cap_y - tip[1]);
            let want = [axis_x, axis_z + top + r_tip - GRASP_PRESS_M];
            let err = (tip[0] - want[0]).hypot(tip[2] - want[1]);
            if err < best_err {
                best_err = err;
                grasp = posture;
            }
        }
    }
    // The thumb waits dropped, below the lip, so a slide carries the lip past it.
    thumb(&mut grasp, THUMB_PARKED_RAD, low(thumb_flex));

    // 5. The return: from beyond the lip the tip comes back at lip height to
    // RETURN_PAST_START_M inward of where the sweep began. A shut lid is met by the tip's pad
    // (the thumb stops against its outer face) wherever the lip lies in that span; an open
    // lid is not there.
    let mut posture = grasp;
    thumb(&mut posture, return_rad, thumb_flex);
    let return_y = kin.tips(&posture)[3][1];
    let drop_rad = nearest_j0(kin, &grasp, low(thumb_flex), FLICK_TO_RAD, upper, to_y - DROP_INWARD_M);
    Placement {
        axis_xz_m: [axis_x, axis_z],
        cap_y_m: cap_y,
        grasp_rad: grasp,
        thumb_flex_rad: thumb_flex,
        sweep_y_m: [from_y, to_y],
        window_m: [lo - cap_y, hi - cap_y],
        drop_rad,
        return_rad,
        return_tip_y_m: return_y,
    }
}

/// How far above a thumb tip centred at `tip` the axis of a bottle at `axis_x` must lie for
/// the tip's sphere to touch the body's underside: the most, over the tip's width, of the
/// body's depth there and the sphere's height above its centre. Nothing beyond the cap face.
fn axis_above(bottle: &Bottle, tip: [f64; 3], axis_x: f64, cap_y: f64, r_tip: f64) -> f64 {
    if tip[1] - r_tip > cap_y {
        return f64::NEG_INFINITY;
    }
    let d = (cap_y - tip[1]).max(0.0);
    (0..=20)
        .map(|k| {
            let u = 0.1 * f64::from(k) - 1.0;
            let depth = bottle.depth_at(tip[0] + u * r_tip - axis_x, d);
            if depth > 0.0 {
                depth + r_tip * (1.0 - u * u).sqrt()
            } else {
                f64::NEG_INFINITY
            }
        })
        .fold(f64::NEG_INFINITY, f64::max)
}

/// The thumb abduction in `[from, to]` (2 mrad steps) that puts the tip nearest `want_y`
/// along the bottle axis, the other thumb joints at `flex`.
fn nearest_j0(
    kin: &mut Kinematics,
    grasp: &[f64; JOINTS],
    flex: [f64; 3],
    from: f64,
    to: f64,
    want_y: f64,
) -> f64 {
    let mut posture = *grasp;
    let (mut best, mut best_err) = (from, f64::INFINITY);
    let steps = ((to - from) / 0.002).floor() as u32;
    for k in 0..=steps {
        let j0 = from + 0.002 * f64::from(k);
        thumb(&mut posture, j0, flex);
        let err = (kin.tips(&posture)[3][1] - want_y).abs();
        if err < best_err {
            best_err = err;
            best = j0;
        }
    }
    best
}

impl Placement {
    /// The grasp posture with the thumb at abduction `thumb_j0`, tip at lip height.
    pub fn with_thumb(&self, thumb_j0: f64) -> [f64; JOINTS] {
        let mut posture = self.grasp_rad;
        thumb(&mut posture, thumb_j0, self.thumb_flex_rad);
        posture
    }

    /// The grasp posture with the thumb at abduction `thumb_j0`, tip dropped below the lip.
    pub fn with_thumb_low(&self, thumb_j0: f64) -> [f64; JOINTS] {
        let mut posture = self.grasp_rad;
        thumb(&mut posture, thumb_j0, low(self.thumb_flex_rad));
        posture
    }

    /// Key postures of one opening attempt, from the grasp and back to it: drop the thumb, move
    /// it under the lip, raise it, sweep it outward (the flick), drop it below the lip, pass
    /// outward beyond it, rise, come back inward at lip height to feel for the shut lid's
    /// outer face (`FLICK_CONFIRM`, where the attempt ends), drop it, and bring it back.
    pub fn flick(&self) -> [[f64; JOINTS]; 11] {
        [
            self.with_thumb_low(THUMB_PARKED_RAD),
            self.with_thumb_low(FLICK_FROM_RAD),
            self.with_thumb(FLICK_FROM_RAD),
            self.with_thumb(FLICK_TO_RAD),
            self.with_thumb_low(self.drop_rad),
            self.with_thumb_low(CONFIRM_FROM_RAD),
            self.with_thumb(CONFIRM_FROM_RAD),
            self.with_thumb(self.return_rad),
            self.with_thumb_low(self.return_rad),
            self.with_thumb_low(THUMB_PARKED_RAD),
            self.grasp_rad,
        ]
    }

    /// An opening attempt as (key posture, ticks to it) steps, from the grasp to its end
    /// resting at the confirming return: the teacher's `open` sub-task.
    pub fn attempt(&self) -> [([f64; JOINTS], u32); 10] {
        let f = self.flick();
        let t = FLICK_TICKS;
        [
            (f[0], t[0]),
            (f[1], t[1]),
            (f[2], t[2]),
            (f[3], t[3]),
            (f[3], t[4]),
            (f[4], t[5]),
            (f[5], t[6]),
            (f[6], t[7]),
            (f[FLICK_CONFIRM], t[8]),
            (f[FLICK_CONFIRM], t[9]),
        ]
    }

    /// The grasp posture with the finger base joints (index, middle, ring j0) at `j0`.
    pub fn with_base(&self, j0: f64) -> [f64; JOINTS] {
        let mut posture = self.grasp_rad;
        for f in 0..3 {
            posture[4 * f] = j0;
        }
        posture
    }
}
