//! The one place that builds key expressions: `bs/<rig>/<service>/<topic>`.
//!
//! Call sites never spell a key; they name a [`Topic`] and a [`RigId`]. The tests at the end
//! pin the shapes, because other tools (Foxglove layouts, zenoh-bridge-ros2dds configs, remote
//! hosts) depend on them.

use std::fmt;

use crate::any::MessageType;
use crate::messages::*;

/// Root of every key of the project.
pub const ROOT: &str = "bs";

/// Selector matching every key of every rig: `bs/**`.
pub fn every_rig() -> String {
    format!("{ROOT}/**")
}

/// A rig's id, e.g. `sim0`: one chunk of lowercase letters, digits, `_` and `-`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RigId(String);

/// A name that is not a valid key chunk.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what} `{value}` is not valid: use 1-64 characters of a-z, 0-9, `_` and `-`")]
pub struct NameError {
    /// What the name is for (`rig id`, `service name`).
    pub what: &'static str,
    /// The rejected value.
    pub value: String,
}

fn check_chunk(what: &'static str, value: &str) -> Result<(), NameError> {
    let ok = !value.is_empty()
        && value.len() <= 64
        && value.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(NameError { what, value: value.to_owned() })
    }
}

impl RigId {
    /// Validates a rig id.
    pub fn new(id: &str) -> Result<Self, NameError> {
        check_chunk("rig id", id)?;
        Ok(Self(id.to_owned()))
    }

    /// The id as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// Key of a data topic on this rig.
    pub fn topic_key(&self, topic: Topic) -> String {
        format!("{ROOT}/{}/{}/{}", self.0, topic.service(), topic.name())
    }

    /// Selector matching every key of this rig: `bs/<rig>/**`.
    pub fn all(&self) -> String {
        format!("{ROOT}/{}/**", self.0)
    }

    /// Liveliness token of a running service: `bs/<rig>/<service>/alive`.
    pub fn alive_key(&self, service: &ServiceName) -> String {
        format!("{ROOT}/{}/{}/alive", self.0, service.as_str())
    }

    /// Selector matching the liveliness tokens of every service of this rig.
    pub fn alive_selector(&self) -> String {
        format!("{ROOT}/{}/*/alive", self.0)
    }

    /// Key of a service's counters query (JSON reply): `bs/<rig>/<service>/stats`.
    pub fn stats_key(&self, service: &ServiceName) -> String {
        format!("{ROOT}/{}/{}/stats", self.0, service.as_str())
    }

    /// Key of a control-plane query of this rig.
    pub fn query_key(&self, query: Query) -> String {
        format!("{ROOT}/{}/{}", self.0, query.path())
    }

    /// Selector of everything under a query's key, `bs/<rig>/<query>/**`: the results query
    /// takes its filters as key chunks under it.
    pub fn query_tree(&self, query: Query) -> String {
        format!("{}/**", self.query_key(query))
    }

    /// Key of a topic's untyped twin, `bs/<rig>/<service>/<topic>/raw`: raw bytes that
    /// `blindswitch-dev bench bus` sends beside the typed messages to time Zenoh alone.
    pub fn untyped_key(&self, topic: Topic) -> String {
        format!("{}/raw", self.topic_key(topic))
    }

    /// Key of a view the Foxglove bridge serves, `bs/<rig>/view/<name>`: named like the bus
    /// keys so a layout finds it beside them, but never published on the bus.
    pub fn view_key(&self, view: View) -> String {
        format!("{ROOT}/{}/view/{}", self.0, view.name())
    }

    /// The service name in a liveliness key of this rig, if it is one.
    pub fn service_of_alive_key(&self, key: &str) -> Option<ServiceName> {
        let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?.strip_prefix(self.0.as_str())?;
        let service = rest.strip_prefix('/')?.strip_suffix("/alive")?;
        ServiceName::new(service).ok()
    }
}

impl fmt::Display for RigId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// A service's name, e.g. `recorder`: one key chunk.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ServiceName(String);

impl ServiceName {
    /// Validates a service name.
    pub fn new(name: &str) -> Result<Self, NameError> {
        check_chunk("service name", name)?;
        Ok(Self(name.to_owned()))
    }

    /// The name as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for ServiceName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// A channel the Foxglove bridge makes for a person to look at, from the bus's topics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum View {
    /// `view/skin`: the skin as a picture laid out on the hand (`foxglove.RawImage`).
    Skin,
    /// `view/attention`: the policy's attention weights (JSON).
    Attention,
    /// `view/trial`: the trial's state (JSON).
    Trial,
}

impl View {
    /// The name chunk of the view's key.
    pub const fn name(self) -> &'static str {
        match self {
            View::Skin => "skin",
            View::Attention => "attention",
            View::Trial => "trial",
        }
    }
}

/// Every data topic of a rig, with its key chunks and message type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// `hand/state`: [`HandState`] at 100 Hz from the hand driver.
    HandState,
    /// `hand/command`: [`HandCommand`] at 10 Hz to the hand driver.
    HandCommand,
    /// `tactile/raw`: [`TactileFrame`] at 100 Hz from the tactile driver.
    TactileRaw,
    /// `tactile/features`: [`TactileFeatures`] from the encoder.
    TactileFeatures,
    /// `policy/output`: [`PolicyOutput`] at 10 Hz from the policy.
    PolicyOutput,
    /// `world/state`: [`WorldState`] ground truth from world.
    WorldState,
    /// `supervisor/events`: [`TrialEvent`]s from the supervisor.
    TrialEvents,
    /// `teacher/state`: [`TeacherState`] from the scripted teacher, with each of its commands.
    TeacherState,
    /// `teacher/events`: [`TrialEvent`]s of a demonstration on a rig the teacher cannot see:
    /// each question put to the operator (`ASKED`) and each answer (`ANSWERED`), so they are
    /// in the demonstration's recording.
    TeacherEvents,
    /// `world/hand`: [`HandState`], the simulated hand's true joints and applied torques, from
    /// a world whose hand another service drives (the emulated rig), to check that driver.
    WorldHand,
    /// `hand/status`: [`DeviceStatus`] of the hand driver, on change and once a second.
    HandStatus,
    /// `tactile/status`: [`DeviceStatus`] of the tactile driver, on change and once a second.
    TactileStatus,
    /// `bench/ping`: [`Ping`] probes of `blindswitch-dev bench bus`.
    BenchPing,
    /// `bench/pong`: [`Ping`] echoes of `blindswitch-dev bench bus`.
    BenchPong,
}

/// A topic in a settings file is its path (`tactile/raw`); one that names no topic is refused
/// with the list of those that exist.
impl serde::Serialize for Topic {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(&self.path())
    }
}

impl<'de> serde::Deserialize<'de> for Topic {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let path = String::deserialize(deserializer)?;
        Topic::from_path(&path).ok_or_else(|| {
            serde::de::Error::custom(format!("`{path}` is no topic; the topics are {}", Topic::paths()))
        })
    }
}

impl Topic {
    /// Every topic.
    pub const ALL: [Topic; 14] = [
        Topic::HandState,
        Topic::HandCommand,
        Topic::TactileRaw,
        Topic::TactileFeatures,
        Topic::PolicyOutput,
        Topic::WorldState,
        Topic::TrialEvents,
        Topic::TeacherState,
        Topic::TeacherEvents,
        Topic::WorldHand,
        Topic::HandStatus,
        Topic::TactileStatus,
        Topic::BenchPing,
        Topic::BenchPong,
    ];

    /// The service chunk of the key (the namespace the topic lives under).
    pub const fn service(self) -> &'static str {
        match self {
            Topic::HandState | Topic::HandCommand | Topic::HandStatus => "hand",
            Topic::TactileRaw | Topic::TactileFeatures | Topic::TactileStatus => "tactile",
            Topic::PolicyOutput => "policy",
            Topic::WorldState | Topic::WorldHand => "world",
            Topic::TrialEvents => "supervisor",
            Topic::TeacherState | Topic::TeacherEvents => "teacher",
            Topic::BenchPing | Topic::BenchPong => "bench",
        }
    }

    /// The topic chunk of the key.
    pub const fn name(self) -> &'static str {
        match self {
            Topic::HandState | Topic::WorldState | Topic::TeacherState => "state",
            Topic::HandCommand => "command",
            Topic::HandStatus | Topic::TactileStatus => "status",
            Topic::WorldHand => "hand",
            Topic::TactileRaw => "raw",
            Topic::TactileFeatures => "features",
            Topic::PolicyOutput => "output",
            Topic::TrialEvents | Topic::TeacherEvents => "events",
            Topic::BenchPing => "ping",
            Topic::BenchPong => "pong",
        }
    }

    /// `<service>/<topic>`, e.g. `hand/state`.
    pub fn path(self) -> String {
        format!("{}/{}", self.service(), self.name())
    }

    /// The message type carried on the topic.
    pub const fn message_type(self) -> MessageType {
        match self {
            Topic::HandState | Topic::WorldHand => MessageType::of::<HandState>(),
            Topic::HandCommand => MessageType::of::<HandCommand>(),
            Topic::TactileRaw => MessageType::of::<TactileFrame>(),
            Topic::TactileFeatures => MessageType::of::<TactileFeatures>(),
            Topic::PolicyOutput => MessageType::of::<PolicyOutput>(),
            Topic::WorldState => MessageType::of::<WorldState>(),
            Topic::TrialEvents | Topic::TeacherEvents => MessageType::of::<TrialEvent>(),
            Topic::TeacherState => MessageType::of::<TeacherState>(),
            Topic::HandStatus | Topic::TactileStatus => MessageType::of::<DeviceStatus>(),
            Topic::BenchPing | Topic::BenchPong => MessageType::of::<Ping>(),
        }
    }

    /// Finds a topic by its `<service>/<topic>` path.
    pub fn from_path(path: &str) -> Option<Topic> {
        let path = path.trim_matches('/');
        Topic::ALL.into_iter().find(|t| t.path() == path)
    }

    /// Every topic's path, for an error that lists what a misspelt one could have been.
    pub fn paths() -> String {
        Topic::ALL.iter().map(|t| t.path()).collect::<Vec<_>>().join(", ")
    }

    /// Splits a full key `bs/<rig>/<service>/<topic>` into rig and topic.
    pub fn from_key(key: &str) -> Option<(RigId, Topic)> {
        let mut chunks = key.split('/');
        if chunks.next()? != ROOT {
            return None;
        }
        let rig = RigId::new(chunks.next()?).ok()?;
        let service = chunks.next()?;
        let name = chunks.next()?;
        if chunks.next().is_some() {
            return None;
        }
        Topic::ALL.into_iter().find(|t| t.service() == service && t.name() == name).map(|t| (rig, t))
    }
}

/// The services' names on the bus: the third chunk of their keys, their liveliness token, and
/// the section of a rig profile that configures them.
pub mod services {
    /// The simulated world (hand, skin, bottle): `world`.
    pub const WORLD: &str = "world";
    /// The hand driver of the real rig (the Allegro Hand on CAN).
    pub const HAND: &str = "hand";
    /// The tactile driver of the real rig (uSkin through the XELA server).
    pub const TACTILE: &str = "tactile";
    /// The scripted teacher of the demonstrations.
    pub const TEACHER: &str = "teacher";
    /// The recorder (the whole rig to MCAP).
    pub const RECORDER: &str = "recorder";
    /// The tactile feature encoder.
    pub const ENCODER: &str = "encoder";
    /// The attention-LSTM policy.
    pub const POLICY: &str = "policy";
    /// The experiment supervisor.
    pub const SUPERVISOR: &str = "supervisor";
}

/// Control-plane queries (JSON bodies, see [`crate::control`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Query {
    /// `world/reset`: [`crate::control::ResetRequest`] -> [`crate::control::ResetReply`].
    WorldReset,
    /// `world/objects`: (empty) -> [`crate::control::ObjectList`]: the bottles the world's
    /// catalog has.
    WorldObjects,
    /// `teacher/arm`: (empty) -> [`crate::control::TeacherAck`]. The teacher stops answering
    /// ticks, so that world waits for the next demonstration's first command.
    TeacherArm,
    /// `teacher/start`: [`crate::control::TeacherStart`] -> [`crate::control::TeacherAck`].
    TeacherStart,
    /// `encoder/start`: [`crate::control::TrialStart`] -> [`crate::control::TrialAck`]. The
    /// encoder takes a new no-contact baseline from the frames stamped from `start_ns` on.
    EncoderStart,
    /// `policy/start`: [`crate::control::TrialStart`] -> [`crate::control::TrialAck`]. The
    /// policy resets its recurrent state and answers the ticks from `start_ns` on.
    PolicyStart,
    /// `policy/stop`: (empty) -> [`crate::control::TrialAck`]. The policy stops answering
    /// ticks (the trial is over), so world waits for the next trial.
    PolicyStop,
    /// `supervisor/run`: [`crate::control::RunRequest`] -> [`crate::control::RunReply`]. The
    /// supervisor queues the trials of a protocol not yet stored and runs them one by one;
    /// progress comes as `TrialEvent`s.
    SupervisorRun,
    /// `supervisor/results`: selector parameters `model`, `variant`, `set`, `outcome` (all
    /// optional) -> a JSON array of [`crate::control::TrialRecord`]. The supervisor answers
    /// on `supervisor/results/**`.
    SupervisorResults,
    /// `supervisor/judge`: [`crate::control::JudgeRequest`] -> [`crate::control::JudgeReply`].
    /// On a rig where the supervisor cannot see the lid (`judge = "operator"`), the operator
    /// confirms the bottle is placed and says whether the cap opened.
    SupervisorJudge,
    /// `teacher/judge`: [`crate::control::JudgeRequest`] -> [`crate::control::JudgeReply`].
    /// On a rig where the teacher cannot see the world (`[teacher] judge = "operator"`), the
    /// operator confirms the bottle is placed and says after each flick whether the cap opened.
    TeacherJudge,
}

impl Query {
    /// Every query.
    pub const ALL: [Query; 11] = [
        Query::WorldReset,
        Query::WorldObjects,
        Query::TeacherArm,
        Query::TeacherStart,
        Query::EncoderStart,
        Query::PolicyStart,
        Query::PolicyStop,
        Query::SupervisorRun,
        Query::SupervisorResults,
        Query::SupervisorJudge,
        Query::TeacherJudge,
    ];

    /// `<service>/<name>`, e.g. `world/reset`.
    pub const fn path(self) -> &'static str {
        match self {
            Query::WorldReset => "world/reset",
            Query::WorldObjects => "world/objects",
            Query::TeacherArm => "teacher/arm",
            Query::TeacherStart => "teacher/start",
            Query::EncoderStart => "encoder/start",
            Query::PolicyStart => "policy/start",
            Query::PolicyStop => "policy/stop",
            Query::SupervisorRun => "supervisor/run",
            Query::SupervisorResults => "supervisor/results",
            Query::SupervisorJudge => "supervisor/judge",
            Query::TeacherJudge => "teacher/judge",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_shapes_are_pinned() {
        let rig = RigId::new("sim0").unwrap();
        assert_eq!(rig.topic_key(Topic::HandState), "bs/sim0/hand/state");
        assert_eq!(rig.topic_key(Topic::HandCommand), "bs/sim0/hand/command");
        assert_eq!(rig.topic_key(Topic::TactileRaw), "bs/sim0/tactile/raw");
        assert_eq!(rig.topic_key(Topic::TactileFeatures), "bs/sim0/tactile/features");
        assert_eq!(rig.topic_key(Topic::PolicyOutput), "bs/sim0/policy/output");
        assert_eq!(rig.topic_key(Topic::WorldState), "bs/sim0/world/state");
        assert_eq!(rig.topic_key(Topic::TrialEvents), "bs/sim0/supervisor/events");
        assert_eq!(rig.topic_key(Topic::TeacherState), "bs/sim0/teacher/state");
        assert_eq!(rig.all(), "bs/sim0/**");
        assert_eq!(every_rig(), "bs/**");
        let recorder = ServiceName::new("recorder").unwrap();
        assert_eq!(rig.alive_key(&recorder), "bs/sim0/recorder/alive");
        assert_eq!(rig.stats_key(&recorder), "bs/sim0/recorder/stats");
        assert_eq!(rig.alive_selector(), "bs/sim0/*/alive");
        assert_eq!(rig.query_key(Query::WorldReset), "bs/sim0/world/reset");
        assert_eq!(rig.query_tree(Query::SupervisorResults), "bs/sim0/supervisor/results/**");
        assert_eq!(rig.untyped_key(Topic::BenchPing), "bs/sim0/bench/ping/raw");
        assert_eq!(rig.view_key(View::Skin), "bs/sim0/view/skin");
        assert_eq!(rig.view_key(View::Attention), "bs/sim0/view/attention");
        assert_eq!(rig.view_key(View::Trial), "bs/sim0/view/trial");
        // Every query lives under the service that answers it.
        for (q, service) in [
            (Query::WorldReset, services::WORLD),
            (Query::TeacherArm, services::TEACHER),
            (Query::TeacherStart, services::TEACHER),
            (Query::EncoderStart, services::ENCODER),
            (Query::PolicyStart, services::POLICY),
            (Query::PolicyStop, services::POLICY),
            (Query::SupervisorRun, services::SUPERVISOR),
            (Query::SupervisorResults, services::SUPERVISOR),
            (Query::SupervisorJudge, services::SUPERVISOR),
            (Query::TeacherJudge, services::TEACHER),
        ] {
            assert_eq!(q.path().split('/').next(), Some(service), "{q:?}");
            assert!(ServiceName::new(service).is_ok());
        }
        assert_eq!(rig.query_key(Query::PolicyStart), "bs/sim0/policy/start");
        assert_eq!(rig.query_key(Query::SupervisorResults), "bs/sim0/supervisor/results");
    }

    #[test]
    fn keys_parse_back_to_their_topic() {
        let rig = RigId::new("lab-2").unwrap();
        for topic in Topic::ALL {
            assert_eq!(Topic::from_key(&rig.topic_key(topic)), Some((rig.clone(), topic)));
            assert_eq!(Topic::from_path(&topic.path()), Some(topic));
        }
        assert_eq!(Topic::from_key("bs/sim0/hand/state/extra"), None);
        assert_eq!(Topic::from_key("ros/sim0/hand/state"), None);
        let recorder = ServiceName::new("recorder").unwrap();
        assert_eq!(rig.service_of_alive_key(&rig.alive_key(&recorder)), Some(recorder));
    }

    #[test]
    fn names_that_are_not_one_key_chunk_are_refused() {
        for bad in ["", "Sim0", "a/b", "a*", "x".repeat(65).as_str(), "a b"] {
            assert!(RigId::new(bad).is_err(), "{bad:?} accepted");
        }
        assert!(ServiceName::new("world-sim").is_ok());
    }
}
