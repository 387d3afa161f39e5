use std::sync::Arc;

use blindswitch_allegro::{clamp_targets, counts_to_rad, rad_to_counts, CONTROL_HZ, JOINT_SPECS};
use blindswitch_drivers::{
    DeviceError, HandDevice, HandDriverConfig, JointReading, PositionFilter, RawTactile, TactileDevice,
};
use blindswitch_schemas::layout::JOINTS;
use blindswitch_schemas::timing::TICK_NS;
use mujoco_rs::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::catalog::Bottle;
use crate::imperfect::{HandImperfections, Imperfections};
use crate::mjcf::{imperfect_hand_model, scene_model, ROTOR_SUFFIX, TIMESTEP_S};
use crate::scene::{place, Kinematics, Placement};
use crate::skin::Skin;

/// Lid angle past which the detent has given way, in radians.
pub const DETENT_RAD: f64 = 0.3;
/// Torque that swings a released lid fully open and keeps it there, in N m.
pub const OPEN_SPRING_NM: f64 = 0.01;

/// The world could not be built.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    /// MuJoCo refused the generated model.
    #[error("MuJoCo refused the model: {0}")]
    Model(String),
    /// The model lacks a joint the world needs.
    #[error("the model has no joint `{0}`")]
    MissingJoint(&'static str),
    /// The model lacks a geom the world needs.
    #[error("the model has no geom `{0}`")]
    MissingGeom(&'static str),
    /// A simulated device failed (it cannot, but the driver's interface allows it).
    #[error("simulated device: {0}")]
    Device(String),
    /// The model lacks a body the skin needs.
    #[error("the model has no body for skin patch `{0}`")]
    MissingBody(&'static str),
    /// A configured imperfection is out of its range.
    #[error(transparent)]
    Imperfection(#[from] crate::imperfect::ImperfectionError),
    /// No flick opens the bottle near the kinematic window's centre on this hand.
    #[error("bottle {0:?}: no flick opens it within +-{max} mm of where the kinematics put the lip", max = WINDOW_SEARCH_STEPS as f64 * WINDOW_SEARCH_STEP_M * 1e3)]
    NoWindow(String),
    /// A reset asked for a slide offset outside the slide's range.
    #[error("slide offset {0} m is outside the slide range of +-{max} m", max = crate::mjcf::SLIDE_RANGE_M)]
    SlideOffset(f64),
}

/// How the world runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldConfig {
    /// Physics steps per tick of the hand driver (the step multiple nearest the firmware's
    /// 3 ms period: 2 steps of 2 ms).
    pub steps_per_control: u32,
}

impl Default for WorldConfig {
    fn default() -> Self {
        let steps = (1.0 / (CONTROL_HZ * TIMESTEP_S)).round().max(1.0) as u32;
        Self { steps_per_control: steps }
    }
}

/// Ground truth about the bottle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BottleState {
    /// Position along the axis relative to the window centre, in metres.
    pub slide_offset_m: f64,
    /// Roll about the axis, in radians.
    pub roll_rad: f64,
    /// Lid hinge angle, in radians (0 closed).
    pub lid_angle_rad: f64,
    /// True once the detent gave way; stays true until the next reset.
    pub opened: bool,
}

struct BottleJoints {
    slide_qpos: usize,
    roll_qpos: usize,
    lid_qpos: usize,
    lid_dof: usize,
    /// Detent stiffness: the lip push `lid_force_n` at lever 2r reaches DETENT_RAD.
    detent_nm_per_rad: f64,
}

/// The held bottle of a world.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The bottle.
    pub bottle: Bottle,
    /// Where it sits and how the hand holds it.
    pub placement: Placement,
}

/// The hand a scene's window is fitted on: its joints' physics (backlash, friction, damping)
/// and the driver's filter, without the sensor's random offset and noise (the mean hand of
/// the rig, the same for every trial).
#[derive(Debug, Clone, Copy, PartialEq)]
struct FitHand {
    imperfections: Imperfections,
    position_filter: PositionFilter,
}

impl Scene {
    /// Places a bottle in the perfect hand: by kinematics, then fitted to the flicks it takes.
    pub fn new(bottle: &Bottle) -> Result<Self, SimError> {
        Self::for_hand(bottle, &Imperfections::IDEAL, PositionFilter::None)
    }

    /// Places a bottle in a hand with `imperfections` whose driver filters its positions
    /// with `position_filter`: the postures by the kinematics, the window found by flicks of
    /// that hand (backlash and friction change how far the thumb pushes the lip), so that a
    /// flick at slide offset 0 opens the lid on this rig.
    pub fn for_hand(
        bottle: &Bottle,
        imperfections: &Imperfections,
        position_filter: PositionFilter,
    ) -> Result<Self, SimError> {
        let mut kin = Kinematics::new()?;
        let mut scene = Self { bottle: bottle.clone(), placement: place(bottle, &mut kin) };
        let mut mean = *imperfections;
        mean.hand.calibration_offset_rad = 0.0;
        mean.hand.read_noise_rad = 0.0;
        mean.skin = crate::imperfect::SkinImperfections::IDEAL;
        scene.fit_to_flicks(&FitHand { imperfections: mean, position_filter })?;
        Ok(scene)
    }

    /// Finds the window's edges by trying flicks (how far the thumb pushes the lip, and how
    /// far that pushes the bottle, depend on the lid's stiffness, which kinematics cannot
    /// tell), then moves the bottle along its axis so that the window found by trying is
    /// centred on slide offset 0.
    fn fit_to_flicks(&mut self, hand: &FitHand) -> Result<(), SimError> {
        let opens = self.opening_offset(hand)?;
        let inner = self.window_edge(hand, opens, self.placement.window_m[0] - 0.02)?;
        let outer = self.window_edge(hand, opens, self.placement.window_m[1] + 0.02)?;
        let edges = [0.5 * (inner[0] + inner[1]), 0.5 * (outer[0] + outer[1])];
        let centre = 0.5 * (edges[0] + edges[1]);
        self.placement.cap_y_m += centre;
        self.placement.window_m = edges.map(|e| e - centre);
        Ok(())
    }

    /// An offset where a flick opens the lid: 0 (where the kinematics put the lip in the
    /// middle of the sweep; always so on the perfect hand), else the nearest of +-2 mm steps.
    fn opening_offset(&self, hand: &FitHand) -> Result<f64, SimError> {
        for k in 0..=WINDOW_SEARCH_STEPS {
            for sign in [-1.0, 1.0] {
                let offset = sign * f64::from(k) * WINDOW_SEARCH_STEP_M;
                if self.try_flick(hand, offset)? {
                    return Ok(offset);
                }
                if k == 0 {
                    break;
                }
            }
        }
        Err(SimError::NoWindow(self.bottle.name.clone()))
    }

    /// The last offset that opens and the first that does not, between `opens_m` (where a
    /// flick opens) and `shut_m`, by bisection.
    fn window_edge(&self, hand: &FitHand, opens_m: f64, shut_m: f64) -> Result<[f64; 2], SimError> {
        let (mut opens, mut shut) = (opens_m, shut_m);
        for _ in 0..EDGE_BISECTIONS {
            let mid = 0.5 * (opens + shut);
            if self.try_flick(hand, mid)? {
                opens = mid;
            } else {
                shut = mid;
            }
        }
        Ok([opens, shut])
    }

    /// One opening attempt with the bottle at `offset_m`, grasp and return included, as the
    /// teacher makes it: whether it opened the lid.
    fn try_flick(&self, hand: &FitHand, offset_m: f64) -> Result<bool, SimError> {
        let world = World::with_imperfections(self.clone(), offset_m, 0, &hand.imperfections)?;
        let driver = HandDriverConfig { position_filter: hand.position_filter, ..Default::default() };
        let mut rig = crate::Rig::new(world, WorldConfig::default(), driver);
        let grasp = self.placement.grasp_rad;
        let [ramp, settle] = crate::scene::GRASP_TICKS;
        let keys = [(grasp, ramp), (grasp, settle)].into_iter().chain(self.placement.attempt());
        let mut from = pre_grasp(&self.placement);
        for (to, ticks) in keys {
            for i in 1..=ticks {
                let a = f64::from(i) / f64::from(ticks);
                rig.set_targets(&std::array::from_fn(|j| from[j] + a * (to[j] - from[j])));
                rig.advance(TICK_NS)?;
            }
            from = to;
        }
        Ok(rig.world().bottle().ok_or(SimError::MissingJoint("lid_hinge"))?.opened)
    }
}

/// Bisection steps for each edge of the window (0.5 mm from a 30 mm bracket).
const EDGE_BISECTIONS: usize = 6;
/// Steps of the search for an opening offset, each way from 0, when 0 does not open.
const WINDOW_SEARCH_STEPS: u32 = 8;
/// See [`WINDOW_SEARCH_STEPS`], in metres.
const WINDOW_SEARCH_STEP_M: f64 = 0.002;

/// Mixed into a trial's seed for the hand's sensor (its calibration offsets and read noise),
/// so that it draws from a stream of its own and the skin's draws stay what they were.
const HAND_STREAM: u64 = 0x6861_6e64_5f73_656e;

/// The simulated hand (and its bottle), stepped in sim time.
pub struct World {
    model: Arc<MjModel>,
    data: MjData<Arc<MjModel>>,
    /// Each hand joint's link angle.
    qpos_of: [usize; JOINTS],
    /// Each hand joint's rotor (its motor side), when the hand has backlash.
    rotor_of: Option<[usize; JOINTS]>,
    imperfections: Imperfections,
    /// This trial's calibration offsets, in radians.
    offset_rad: [f64; JOINTS],
    sensor_rng: ChaCha8Rng,
    bottle: Option<BottleJoints>,
    scene: Option<Scene>,
    torque: [f64; JOINTS],
    opened: bool,
    steps: u64,
    skin: Skin,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World").field("time_ns", &self.time_ns()).finish_non_exhaustive()
    }
}

fn joint_qpos(model: &MjModel, name: &'static str) -> Result<(usize, usize), SimError> {
    let id = model.name_to_id(MjtObjBase::mjOBJ_JOINT, name).ok_or(SimError::MissingJoint(name))?;
    Ok((model.jnt_qposadr()[id] as usize, model.jnt_dofadr()[id] as usize))
}

impl World {
    /// The perfect hand alone, every joint at the in-range angle nearest zero; `seed` fixes
    /// the skin's baselines and noise.
    pub fn new(seed: u64) -> Result<Self, SimError> {
        Self::hand_alone(seed, &Imperfections::IDEAL)
    }

    /// The hand alone with `imperfections`.
    pub fn hand_alone(seed: u64, imperfections: &Imperfections) -> Result<Self, SimError> {
        Self::build(None, &imperfect_hand_model(&imperfections.hand), seed, imperfections)
    }

    /// The perfect hand holding a bottle at `slide_offset_m` from the window centre, fingers
    /// just off it (the pre-grasp posture).
    pub fn with_scene(scene: Scene, slide_offset_m: f64, seed: u64) -> Result<Self, SimError> {
        Self::with_imperfections(scene, slide_offset_m, seed, &Imperfections::IDEAL)
    }

    /// The hand, as imperfect as `imperfections` says, holding a bottle (see [`Self::with_scene`]).
    pub fn with_imperfections(
        scene: Scene,
        slide_offset_m: f64,
        seed: u64,
        imperfections: &Imperfections,
    ) -> Result<Self, SimError> {
        let xml = scene_model(&scene.bottle, &scene.placement, &imperfections.hand);
        let mut world = Self::build(Some(scene), &xml, seed, imperfections)?;
        world.reset(slide_offset_m, seed)?;
        Ok(world)
    }

    fn build(
        scene: Option<Scene>,
        xml: &str,
        seed: u64,
        imperfections: &Imperfections,
    ) -> Result<Self, SimError> {
        imperfections.check()?;
        let model = Arc::new(MjModel::from_xml_string(xml).map_err(|e| SimError::Model(e.to_string()))?);
        let mut qpos_of = [0; JOINTS];
        for (j, spec) in JOINT_SPECS.iter().enumerate() {
            qpos_of[j] = joint_qpos(&model, spec.name)?.0;
        }
        let rotor_of = if imperfections.hand.backlash_rad > 0.0 {
            let mut rotor = [0; JOINTS];
            for (j, spec) in JOINT_SPECS.iter().enumerate() {
                let name = format!("{}{ROTOR_SUFFIX}", spec.name);
                let id = model
                    .name_to_id(MjtObjBase::mjOBJ_JOINT, &name)
                    .ok_or(SimError::MissingJoint("a hand joint's rotor"))?;
                rotor[j] = model.jnt_qposadr()[id] as usize;
            }
            Some(rotor)
        } else {
            None
        };
        let bottle = match &scene {
            None => None,
            Some(scene) => Some(BottleJoints {
                slide_qpos: joint_qpos(&model, "bottle_slide")?.0,
                roll_qpos: joint_qpos(&model, "bottle_roll")?.0,
                lid_qpos: joint_qpos(&model, "lid_hinge")?.0,
                lid_dof: joint_qpos(&model, "lid_hinge")?.1,
                detent_nm_per_rad: scene.bottle.lid_force_n * 2.0 * scene.bottle.cap_half_height()
                    / DETENT_RAD,
            }),
        };
        let data = MjData::new(model.clone());
        let skin = Skin::new(&model, seed, &imperfections.skin)?;
        let mut world = World {
            model,
            data,
            qpos_of,
            rotor_of,
            imperfections: *imperfections,
            offset_rad: [0.0; JOINTS],
            sensor_rng: ChaCha8Rng::seed_from_u64(seed ^ HAND_STREAM),
            bottle,
            scene,
            torque: [0.0; JOINTS],
            opened: false,
            steps: 0,
            skin,
        };
        world.offset_rad = draw_offsets(&world.imperfections.hand, &mut world.sensor_rng);
        world.set_posture(&clamp_targets(&[0.0; JOINTS]));
        Ok(world)
    }

    /// Puts the world back to its start, the bottle at `slide_offset_m`, lid closed, hand in
    /// the pre-grasp posture, the skin seeded with `seed`. Sim time restarts at 0.
    pub fn reset(&mut self, slide_offset_m: f64, seed: u64) -> Result<(), SimError> {
        if !(-crate::mjcf::SLIDE_RANGE_M..=crate::mjcf::SLIDE_RANGE_M).contains(&slide_offset_m) {
            return Err(SimError::SlideOffset(slide_offset_m));
        }
        self.skin = Skin::new(&self.model, seed, &self.imperfections.skin)?;
        self.sensor_rng = ChaCha8Rng::seed_from_u64(seed ^ HAND_STREAM);
        self.offset_rad = draw_offsets(&self.imperfections.hand, &mut self.sensor_rng);
        self.data.reset();
        self.steps = 0;
        self.opened = false;
        self.torque = [0.0; JOINTS];
        let posture = match &self.scene {
            Some(scene) => pre_grasp(&scene.placement),
            None => clamp_targets(&[0.0; JOINTS]),
        };
        if let Some(b) = &self.bottle {
            self.data.qpos_mut()[b.slide_qpos] = slide_offset_m;
        }
        self.set_posture(&posture);
        Ok(())
    }

    fn set_posture(&mut self, posture: &[f64; JOINTS]) {
        let posture = clamp_targets(posture);
        for (j, &q) in posture.iter().enumerate() {
            self.data.qpos_mut()[self.qpos_of[j]] = q;
            if let Some(rotor) = &self.rotor_of {
                self.data.qpos_mut()[rotor[j]] = q;
            }
        }
        self.data.forward();
    }

    /// This trial's calibration offset of each joint (sensor reading minus motor angle, before
    /// noise), in radians.
    pub fn calibration_offsets(&self) -> [f64; JOINTS] {
        self.offset_rad
    }

    /// The motor side of each joint, in radians: within half the backlash of the link's
    /// angle (the link's angle itself on a hand without backlash).
    pub fn motor_positions(&self) -> [f64; JOINTS] {
        let qpos = self.data.qpos();
        let of = self.rotor_of.as_ref().unwrap_or(&self.qpos_of);
        std::array::from_fn(|j| qpos[of[j]])
    }

    /// One read of the hand's position sensors, as the hand sends it: the motor angle with
    /// this trial's calibration offset and fresh noise, in whole counts where configured.
    pub fn read_positions(&mut self) -> [f64; JOINTS] {
        let motor = self.motor_positions();
        let hand: HandImperfections = self.imperfections.hand;
        if hand.exact_readings() {
            return motor;
        }
        std::array::from_fn(|j| {
            let mut r = motor[j] + self.offset_rad[j];
            if hand.read_noise_rad > 0.0 {
                r += hand.read_noise_rad * crate::skin::gaussian(&mut self.sensor_rng);
            }
            if hand.quantize {
                r = counts_to_rad(rad_to_counts(r));
            }
            r
        })
    }

    /// The held bottle and its placement, if any.
    pub fn scene(&self) -> Option<&Scene> {
        self.scene.as_ref()
    }

    /// The MuJoCo model (for rendering and the skin).
    pub fn model(&self) -> &MjModel {
        &self.model
    }

    /// The MuJoCo data (for rendering and the skin).
    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }

    /// Sim time since the last reset, in nanoseconds.
    pub fn time_ns(&self) -> u64 {
        (self.steps as f64 * TIMESTEP_S * 1e9).round() as u64
    }

    /// Joint (link) angles now, in radians: the truth, which no sensor reads.
    pub fn positions(&self) -> [f64; JOINTS] {
        let qpos = self.data.qpos();
        std::array::from_fn(|j| qpos[self.qpos_of[j]])
    }

    /// Sets the motor torques (normalised units = N m), held until the next call.
    pub fn set_torques(&mut self, torque: &[f64; JOINTS]) {
        self.torque = *torque;
        // Actuators are declared in joint order, one motor per joint with gear 1; MuJoCo
        // clamps to each motor's range, which is its PWM limit.
        self.data.ctrl_mut()[..JOINTS].copy_from_slice(torque);
    }

    /// The torques applied now.
    pub fn torques(&self) -> [f64; JOINTS] {
        self.torque
    }

    /// One physics step.
    pub fn step(&mut self) {
        self.apply_detent();
        self.data.step();
        self.steps += 1;
    }

    /// The lid's detent: a stiff spring holds it shut until a push on the lip bends it past
    /// DETENT_RAD; then it gives way and a light spring swings the lid open and keeps it open.
    fn apply_detent(&mut self) {
        let Some(b) = &self.bottle else { return };
        let angle = self.data.qpos()[b.lid_qpos];
        if angle >= DETENT_RAD {
            self.opened = true;
        }
        let torque = if self.opened { OPEN_SPRING_NM } else { -b.detent_nm_per_rad * angle };
        self.data.qfrc_applied_mut()[b.lid_dof] = torque;
    }

    /// The next tactile frame (call at 100 Hz): raw counts and which patches are fresh.
    pub fn tactile(
        &mut self,
    ) -> ([u16; blindswitch_schemas::layout::TACTILE_VALUES], [bool; blindswitch_schemas::layout::PATCHES])
    {
        self.skin.read(&self.model, &self.data)
    }

    /// The skin (its layout and baselines).
    pub fn skin(&self) -> &Skin {
        &self.skin
    }

    /// Ground truth about the bottle, if the world holds one.
    pub fn bottle(&self) -> Option<BottleState> {
        let b = self.bottle.as_ref()?;
        let qpos = self.data.qpos();
        Some(BottleState {
            slide_offset_m: qpos[b.slide_qpos],
            roll_rad: qpos[b.roll_qpos],
            lid_angle_rad: qpos[b.lid_qpos],
            opened: self.opened,
        })
    }
}

/// A trial's calibration offset of every joint, drawn from the sensor's stream.
fn draw_offsets(hand: &HandImperfections, rng: &mut ChaCha8Rng) -> [f64; JOINTS] {
    let sd = hand.calibration_offset_rad;
    if sd > 0.0 {
        std::array::from_fn(|_| sd * crate::skin::gaussian(rng))
    } else {
        [0.0; JOINTS]
    }
}

/// The grasp posture with the fingers lifted off the bottle.
pub fn pre_grasp(placement: &Placement) -> [f64; JOINTS] {
    let mut posture = placement.grasp_rad;
    for f in 0..3 {
        posture[4 * f + 1] -= 0.35;
    }
    clamp_targets(&posture)
}

impl HandDevice for World {
    fn read_joints(&mut self) -> Result<JointReading, DeviceError> {
        Ok(JointReading { stamp_ns: self.time_ns(), position_rad: self.read_positions() })
    }

    fn write_torques(&mut self, torque: &[f64; JOINTS]) -> Result<(), DeviceError> {
        self.set_torques(torque);
        Ok(())
    }
}

impl TactileDevice for World {
    fn read_frame(&mut self) -> Result<RawTactile, DeviceError> {
        let (raw, fresh) = self.tactile();
        Ok(RawTactile { stamp_ns: self.time_ns(), raw, fresh })
    }
}
