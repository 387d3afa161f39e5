//! The typed messages of the data plane. Each mirrors one file under `schemas/msg/`.
//!
//! Field order is wire order: CDR has no field names, so reordering a field here or in the
//! `.msg` file changes the wire format. The contract test (`tests/contract.rs`) keeps the two
//! in step.

use serde::{Deserialize, Serialize};
use serde_big_array::BigArray;
use serde_repr::{Deserialize_repr, Serialize_repr};

use crate::layout::{JOINTS, MODALITIES, PATCHES, TACTILE_FEATURES, TACTILE_VALUES};

/// Behaviour every data-plane message shares: its ROS 2 type name, its `.msg` text and the
/// common header fields.
pub trait Message: Serialize + for<'de> Deserialize<'de> + Send + Sync + 'static {
    /// ROS 2 type name, e.g. `blindswitch_msgs/msg/HandState`. Also the MCAP schema name and the
    /// schema of the Zenoh encoding `application/cdr;<TYPE_NAME>`.
    const TYPE_NAME: &'static str;
    /// The `.msg` definition text, as stored in MCAP files (schema encoding `ros2msg`).
    const DEFINITION: &'static str;
    /// Time the message refers to, in nanoseconds.
    fn stamp_ns(&self) -> u64;
    /// Per-publisher sequence number.
    fn seq(&self) -> u32;
    /// Id of the publishing device or service.
    fn source(&self) -> &str;
    /// Sets the header fields; publishers call it so that call sites never forget one.
    fn set_header(&mut self, stamp_ns: u64, seq: u32, source: &str);
    /// What a well-formed CDR body can still get wrong for this type (a NaN joint target);
    /// [`crate::decode`] refuses such a message as [`crate::DecodeError::Invalid`], so a
    /// receiver drops and counts it as malformed. Most types have nothing to check.
    fn check(&self) -> Result<(), FieldError> {
        Ok(())
    }
}

/// A field whose value the type does not allow, found by [`Message::check`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldError {
    /// The field's path, e.g. `target_rad[3]`.
    pub field: String,
    /// What is wrong with its value.
    pub reason: String,
}

macro_rules! message {
    ($ty:ident, $file:literal $(, check = $check:path)?) => {
        impl Message for $ty {
            const TYPE_NAME: &'static str = concat!("blindswitch_msgs/msg/", stringify!($ty));
            const DEFINITION: &'static str = include_str!(concat!("../msg/", $file));
            fn stamp_ns(&self) -> u64 {
                self.stamp_ns
            }
            fn seq(&self) -> u32 {
                self.seq
            }
            fn source(&self) -> &str {
                &self.source
            }
            fn set_header(&mut self, stamp_ns: u64, seq: u32, source: &str) {
                self.stamp_ns = stamp_ns;
                self.seq = seq;
                if self.source != source {
                    self.source = source.to_owned();
                }
            }
            $(
                fn check(&self) -> Result<(), FieldError> {
                    $check(self)
                }
            )?
        }
    };
}

/// State of the 16-joint Allegro Hand, published by the hand driver at 100 Hz.
/// Joint `i` of finger `f` is index `4 * f + i` (see [`crate::layout::joint_index`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct HandState {
    /// Time the reading refers to, in nanoseconds.
    pub stamp_ns: u64,
    /// Per-publisher sequence number.
    pub seq: u32,
    /// Id of the publishing device, e.g. `sim0/hand`.
    pub source: String,
    /// Joint positions in radians.
    pub position_rad: [f64; JOINTS],
    /// Joint velocities in radians per second.
    pub velocity_rad_s: [f64; JOINTS],
    /// Applied joint torques in normalised firmware units (PWM = torque * 1200).
    pub torque: [f64; JOINTS],
}
message!(HandState, "HandState.msg");

/// How the hand driver treats a [`HandCommand`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize_repr, Deserialize_repr, Default)]
#[repr(u8)]
pub enum CommandMode {
    /// Follow `target_rad` (and add `effort`) with interpolation.
    #[default]
    Position = 0,
    /// Hold the current position; `target_rad` and `effort` are ignored.
    Hold = 1,
    /// Remove all torque; `target_rad` and `effort` are ignored.
    Relax = 2,
}

/// Joint targets for the hand, published by the policy or the teacher at 10 Hz.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct HandCommand {
    /// Time the command refers to (the tick it was computed for), in nanoseconds.
    pub stamp_ns: u64,
    /// Per-publisher sequence number.
    pub seq: u32,
    /// Id of the publishing service, e.g. `sim0/policy`.
    pub source: String,
    /// How to treat the targets.
    pub mode: CommandMode,
    /// Joint position targets in radians; the driver clamps them to the joint limits.
    pub target_rad: [f64; JOINTS],
    /// Feed-forward torque per joint, in normalised units (those of [`HandState::torque`]):
    /// the driver adds it to its PD law's output before the firmware's PWM clamp, so a policy
    /// that predicts torque commands it as torque. All zeros for pure position control, and
    /// zeros where a JSON command (`topic pub --json`) leaves it out.
    #[serde(default)]
    pub effort: [f64; JOINTS],
}
message!(HandCommand, "HandCommand.msg", check = HandCommand::check_targets);

impl HandCommand {
    /// A NaN target has no place to clamp to (a driver's `clamp(NaN)` is NaN, and the
    /// simulated hand went to about 0 rad on every joint): refused. Infinite targets are
    /// clamped to the joint limits like any other out-of-range target. An effort must be
    /// finite: an infinite torque would saturate the motor at the PWM clamp, which no
    /// policy means, and NaN would pass through the clamp as NaN.
    fn check_targets(&self) -> Result<(), FieldError> {
        if let Some(i) = self.target_rad.iter().position(|t| t.is_nan()) {
            return Err(FieldError {
                field: format!("target_rad[{i}]"),
                reason: "NaN is not a joint target".into(),
            });
        }
        match self.effort.iter().position(|e| !e.is_finite()) {
            Some(i) => Err(FieldError {
                field: format!("effort[{i}]"),
                reason: format!("{} is not a torque", self.effort[i]),
            }),
            None => Ok(()),
        }
    }
}

/// One frame of the uSkin skin: 368 taxels x 3 axes of raw 16-bit counts, at 100 Hz.
/// Values are in the patch order of [`crate::layout::SKIN`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TactileFrame {
    /// Time the frame refers to, in nanoseconds.
    pub stamp_ns: u64,
    /// Per-publisher sequence number.
    pub seq: u32,
    /// Id of the publishing device, e.g. `sim0/tactile`.
    pub source: String,
    /// True where the patch was refreshed in this frame; false where its values are held over.
    pub fresh: [bool; PATCHES],
    /// Raw counts, taxel-major, axes x, y, z.
    #[serde(with = "BigArray")]
    pub raw: [u16; TACTILE_VALUES],
}
message!(TactileFrame, "TactileFrame.msg");

impl Default for TactileFrame {
    fn default() -> Self {
        Self { stamp_ns: 0, seq: 0, source: String::new(), fresh: [false; PATCHES], raw: [0; TACTILE_VALUES] }
    }
}

/// Tactile features from the two autoencoders, one per [`TactileFrame`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct TactileFeatures {
    /// Time of the source frame, in nanoseconds.
    pub stamp_ns: u64,
    /// Per-publisher sequence number.
    pub seq: u32,
    /// Id of the publishing service, e.g. `sim0/encoder`.
    pub source: String,
    /// `seq` of the [`TactileFrame`] the features came from.
    pub frame_seq: u32,
    /// Whole-hand features (1104 -> 10).
    pub whole: [f32; TACTILE_FEATURES],
    /// Thumb-only features (186 -> 10).
    pub thumb: [f32; TACTILE_FEATURES],
    /// Id of the encoder model that produced them.
    pub encoder_model: String,
}
message!(TactileFeatures, "TactileFeatures.msg");

/// What the policy computed at one tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct PolicyOutput {
    /// Time of the tick, in nanoseconds.
    pub stamp_ns: u64,
    /// Per-publisher sequence number.
    pub seq: u32,
    /// Id of the publishing service, e.g. `sim0/policy`.
    pub source: String,
    /// Id of the running model file.
    pub model_id: String,
    /// Predicted normalised model input 0.2 s ahead (52 values with attention, 42 without).
    pub predicted: Vec<f32>,
    /// Attention weights: whole tactile, thumb tactile, joints, torques.
    pub attention: [f32; MODALITIES],
    /// LSTM hidden state after this tick.
    pub hidden: Vec<f32>,
}
message!(PolicyOutput, "PolicyOutput.msg");

/// Simulation ground truth, for the supervisor and the teacher only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct WorldState {
    /// Sim time, in nanoseconds.
    pub stamp_ns: u64,
    /// Per-publisher sequence number.
    pub seq: u32,
    /// Id of the publishing service, e.g. `sim0/world`.
    pub source: String,
    /// Catalog name of the bottle in the hand.
    pub object: String,
    /// Bottle position along its axis relative to the openable window's centre, in metres.
    pub slide_offset_m: f64,
    /// Bottle roll about its axis, in radians.
    pub roll_rad: f64,
    /// Lid hinge angle, in radians (0 = closed).
    pub lid_angle_rad: f64,
    /// True once the lid passed its detent; stays true until the next reset.
    pub opened: bool,
    /// Lockstep ticks of this episode the world stepped past without their command, on a
    /// deadline (0 in wall time): a lockstep trial with one did not repeat itself exactly.
    pub deadline_misses: u32,
    /// Running digest (64-bit FNV-1a) of the episode's tick stream since the reset: the
    /// commands the world took and the states it published. Equal at equal stamps in two runs
    /// that repeated themselves.
    pub digest: u64,
}
message!(WorldState, "WorldState.msg");

/// Kind of a [`TrialEvent`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize_repr, Deserialize_repr, Default)]
#[repr(u8)]
pub enum TrialEventKind {
    /// The world was reset for the trial.
    #[default]
    Reset = 0,
    /// The trial clock started.
    Started = 1,
    /// The cap was seen open.
    Opened = 2,
    /// The hand came to rest.
    AtRest = 3,
    /// The trial ended with an outcome.
    Finished = 4,
    /// The trial could not run; `detail` holds the reason.
    Aborted = 5,
    /// A question put to the operator; `detail` holds it.
    Asked = 6,
    /// The operator's answer; `detail` holds it.
    Answered = 7,
}

impl TrialEventKind {
    /// Lowercase name, as in transcripts: `reset`, `started`, ..., `asked`, `answered`.
    pub const fn name(self) -> &'static str {
        match self {
            TrialEventKind::Reset => "reset",
            TrialEventKind::Started => "started",
            TrialEventKind::Opened => "opened",
            TrialEventKind::AtRest => "at-rest",
            TrialEventKind::Finished => "finished",
            TrialEventKind::Aborted => "aborted",
            TrialEventKind::Asked => "asked",
            TrialEventKind::Answered => "answered",
        }
    }
}

/// Outcome of a trial, as the supervisor classifies it (docs/reference.md, the evaluation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize_repr, Deserialize_repr, Default)]
#[repr(u8)]
pub enum TrialOutcome {
    /// No outcome yet.
    #[default]
    None = 0,
    /// Cap opened and the hand came to rest.
    Complete = 1,
    /// Cap opened but the motion went on.
    Partial = 2,
    /// Cap not opened within the trial limit.
    Failure = 3,
    /// The trial could not run.
    Aborted = 4,
}

/// A step in a trial's life, published by the supervisor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct TrialEvent {
    /// Time of the event, in nanoseconds.
    pub stamp_ns: u64,
    /// Per-publisher sequence number.
    pub seq: u32,
    /// Id of the publishing service, e.g. `sim0/supervisor`.
    pub source: String,
    /// Id of the trial.
    pub trial_id: String,
    /// What happened.
    pub kind: TrialEventKind,
    /// Outcome, once known.
    pub outcome: TrialOutcome,
    /// Free text: the reason of an abort, or other detail.
    pub detail: String,
}
message!(TrialEvent, "TrialEvent.msg");

/// A sub-task of the scripted teacher's motion flow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize_repr, Deserialize_repr, Default)]
#[repr(u8)]
pub enum SubTask {
    /// Closing the fingers on the bottle.
    #[default]
    Grasp = 0,
    /// Trying to open the cap: the thumb flick.
    Open = 1,
    /// Retracting the thumb and re-grasping after a failed try.
    Retract = 2,
    /// Sliding the bottle along its axis with the finger base joints.
    Slide = 3,
    /// The cap is open: the hand stops and holds.
    Done = 4,
}

impl SubTask {
    /// Lowercase name, as in datasets and plots: `grasp`, `open`, `retract`, `slide`, `done`.
    pub const fn name(self) -> &'static str {
        match self {
            SubTask::Grasp => "grasp",
            SubTask::Open => "open",
            SubTask::Retract => "retract",
            SubTask::Slide => "slide",
            SubTask::Done => "done",
        }
    }
}

/// The teacher's sub-task, published with every command it sends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct TeacherState {
    /// Time of the policy tick the command is for, in nanoseconds.
    pub stamp_ns: u64,
    /// Per-publisher sequence number.
    pub seq: u32,
    /// Id of the publishing service, e.g. `sim0/teacher`.
    pub source: String,
    /// The sub-task under way.
    pub subtask: SubTask,
    /// Opening tries so far, counting the one under way.
    pub attempt: u32,
    /// Slide direction along the bottle axis: -1, +1, or 0 when not sliding.
    pub direction: i8,
    /// True once the demonstration is over (the cap open and held, or the teacher gave up).
    pub finished: bool,
}
message!(TeacherState, "TeacherState.msg");

/// A round-trip probe for bus diagnostics and benchmarks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Ping {
    /// Time the probe was sent, in nanoseconds (sender's clock).
    pub stamp_ns: u64,
    /// Per-publisher sequence number.
    pub seq: u32,
    /// Id of the publishing process.
    pub source: String,
    /// Opaque padding that sets the message size.
    #[serde(with = "serde_bytes")]
    pub payload: Vec<u8>,
}
message!(Ping, "Ping.msg");

/// The state of a device driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize_repr, Deserialize_repr, Default)]
#[repr(u8)]
pub enum DeviceState {
    /// Running: data flows both ways.
    #[default]
    Ok = 0,
    /// Bringing the device up.
    Starting = 1,
    /// Commands stopped arriving: the hand holds where it is.
    Holding = 2,
    /// The device stopped sending: the hand's torques are zero, the skin's data is stale.
    Stale = 3,
    /// The device reports a fault, or its link failed.
    Fault = 4,
}

/// The health of a device driver, published when it changes and once a second.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct DeviceStatus {
    /// Time of the status, in nanoseconds.
    pub stamp_ns: u64,
    /// Per-publisher sequence number.
    pub seq: u32,
    /// Id of the publishing service, e.g. `real0/hand`.
    pub source: String,
    /// The driver's state.
    pub state: DeviceState,
    /// What the driver knows about its device or the trouble.
    pub detail: String,
    /// Readings received from the device so far.
    pub readings: u64,
    /// Frames or messages from the device that were malformed and dropped.
    pub dropped: u64,
}
message!(DeviceStatus, "DeviceStatus.msg");
