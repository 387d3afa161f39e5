//! The control plane: JSON bodies of the Zenoh queries that services answer. Their shapes are
//! part of the contract, like the messages; fields are only ever added.

use serde::{Deserialize, Serialize};

use crate::keys::Query;

/// Body of a query on `bs/<rig>/world/reset` ([`crate::keys::Query::WorldReset`]): put the
/// simulated world in a known state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResetRequest {
    /// Catalog name of the bottle, e.g. `trained-a`.
    pub object: String,
    /// Bottle position along its axis relative to the openable window's centre, in metres.
    pub slide_offset_m: f64,
    /// Seed of the sensor noise (and anything else random in the world).
    pub seed: u64,
}

/// Reply to a [`ResetRequest`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResetReply {
    /// The request as applied.
    pub request: ResetRequest,
    /// Sim time at which the reset world starts, in nanoseconds: the stamp of its first state.
    /// Sim time never runs backwards across resets; trial time is `stamp_ns - start_ns`.
    pub start_ns: u64,
    /// Whether the world waits for every tick's command (lockstep) rather than running at
    /// real time: then no tick can pass its commander by, and a policy need not watch for
    /// ticks it never saw (`TrialStart::command_gap_ns` is 0). False where a world does not
    /// say.
    #[serde(default)]
    pub lockstep: bool,
}

/// Reply to `world/objects` ([`crate::keys::Query::WorldObjects`]): the bottles a reset may
/// name. The supervisor checks a protocol against it before its first trial.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObjectList {
    /// Catalog names, in catalog order.
    pub objects: Vec<String>,
}

/// Body of a query on `bs/<rig>/teacher/start`: begin a demonstration whose first tick is
/// `start_ns` (the `start_ns` of the world's reset reply).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TeacherStart {
    /// Stamp of the demonstration's first tick, in nanoseconds.
    pub start_ns: u64,
    /// Catalog name of the bottle in the hand (the teacher's postures depend on it).
    pub object: String,
    /// On a rig where the teacher cannot see the world: the placement the operator is asked
    /// for. The demonstration then starts when the operator confirms it (`teacher/judge`),
    /// and `start_ns` is ignored.
    #[serde(default)]
    pub operator: Option<OperatorPlacement>,
}

/// Where the operator is asked to place the bottle for a demonstration (`TeacherStart`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OperatorPlacement {
    /// The demonstration's id: the `trial_id` of its `teacher/events`.
    pub demo: String,
    /// The marker's name in the demonstration protocol.
    pub marker: String,
    /// The marker's distance from the index finger, in millimetres (what the operator reads).
    pub marker_mm: f64,
    /// The bottle's slide offset from the window centre at that marker, in metres: where the
    /// teacher's motion flow starts from.
    pub slide_offset_m: f64,
    /// Its place in the collection, from 1 (0: not said).
    #[serde(default)]
    pub number: u32,
    /// Demonstrations in the collection (0: not said).
    #[serde(default)]
    pub of: u32,
}

/// Reply to `teacher/arm` and `teacher/start`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TeacherAck {
    /// True: the teacher took the request.
    pub ok: bool,
}

/// The error reply of a control query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlError {
    /// What was wrong, naming the field and value.
    pub error: String,
}

/// Body of `encoder/start` and `policy/start`: a trial whose first tick is `start_ns`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialStart {
    /// Stamp of the trial's first tick (the world's `ResetReply::start_ns`), in nanoseconds.
    pub start_ns: u64,
    /// The trial's id, for logs and outputs.
    pub trial_id: String,
    /// The supervisor's command gap, in nanoseconds: it aborts a trial that got no command
    /// for this long. A policy that answered no tick for as long, of the ticks' time or of its
    /// own wall clock (its link dropped, its process stalled), gives the trial up rather than
    /// command a hand whose trial is over with the ticks that come late or come again. 0 in
    /// lockstep (the world waits for every command) and where a caller does not say: no limit.
    #[serde(default)]
    pub command_gap_ns: u64,
}

/// Reply to `encoder/start`, `policy/start` and `policy/stop`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TrialAck {
    /// The model the service runs: `<name>@<first 12 hex digits of the file's SHA-256>`.
    pub model_id: String,
    /// The model's name (`variant-i`).
    pub model_name: String,
    /// Its paper variant (`I`..`IV`).
    pub variant: String,
}

/// Body of `supervisor/run`: run a protocol with whatever policy is on the bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunRequest {
    /// The protocol file's text (TOML), so the supervisor needs no access to the caller's files.
    pub protocol_toml: String,
    /// Where the protocol came from (for the record).
    pub protocol_origin: String,
}

/// What the operator says about the trial now running.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OperatorVerdict {
    /// The bottle is where the prompt asked: start the trial.
    Placed,
    /// The cap is open (now).
    Opened,
    /// The cap did not open: end the trial as a failure now.
    NotOpened,
    /// Something went wrong on the rig: store the trial as aborted.
    Abort,
}

impl OperatorVerdict {
    /// The word as `blindswitch judge` takes it: `placed`, `opened`, `not-opened`, `abort`.
    pub const fn name(self) -> &'static str {
        match self {
            OperatorVerdict::Placed => "placed",
            OperatorVerdict::Opened => "opened",
            OperatorVerdict::NotOpened => "not-opened",
            OperatorVerdict::Abort => "abort",
        }
    }
}

/// Body of `supervisor/judge`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JudgeRequest {
    /// The operator's word.
    pub verdict: OperatorVerdict,
}

/// Reply to `supervisor/judge`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct JudgeReply {
    /// The trial it was taken for.
    pub trial_id: String,
    /// What the supervisor did with it.
    pub message: String,
}

/// Reply to `supervisor/run`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReply {
    /// The run's id; every `TrialEvent` of it has a `trial_id` starting with it.
    pub run_id: String,
    /// The model the trials run with.
    pub model_id: String,
    /// Trials in the protocol.
    pub planned: usize,
    /// Their ids, in order, of the trials that will run (those not stored yet).
    pub to_run: Vec<String>,
}

/// How a trial ended: the one outcome type of the supervisor's judge, the results store and
/// query, and Table I. Written as its lowercase name, in JSON and in the results database.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    /// The cap opened and the hand came to rest (and stayed).
    Complete,
    /// The cap opened but the motion went on.
    Partial,
    /// The cap was not open within the trial limit.
    Failure,
    /// The trial could not run to an outcome (its reason says why); not counted in Table I.
    Aborted,
}

impl Outcome {
    /// Every outcome.
    pub const ALL: [Outcome; 4] = [Outcome::Complete, Outcome::Partial, Outcome::Failure, Outcome::Aborted];

    /// The name as stored and sent: `complete`, `partial`, `failure`, `aborted`.
    pub const fn name(self) -> &'static str {
        match self {
            Outcome::Complete => "complete",
            Outcome::Partial => "partial",
            Outcome::Failure => "failure",
            Outcome::Aborted => "aborted",
        }
    }

    /// The cap opened (complete or partial): the paper's partial-success column.
    pub const fn opened(self) -> bool {
        matches!(self, Outcome::Complete | Outcome::Partial)
    }

    /// The same outcome in a `TrialEvent` (whose enum also has "none yet").
    pub const fn as_event(self) -> crate::TrialOutcome {
        match self {
            Outcome::Complete => crate::TrialOutcome::Complete,
            Outcome::Partial => crate::TrialOutcome::Partial,
            Outcome::Failure => crate::TrialOutcome::Failure,
            Outcome::Aborted => crate::TrialOutcome::Aborted,
        }
    }
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not an [`Outcome`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown outcome {0:?}: one of complete, partial, failure, aborted")]
pub struct UnknownOutcome(pub String);

impl std::str::FromStr for Outcome {
    type Err = UnknownOutcome;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Outcome::ALL.into_iter().find(|o| o.name() == s).ok_or_else(|| UnknownOutcome(s.to_owned()))
    }
}

/// One stored trial, as `supervisor/results` returns it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    /// Unique id of this attempt.
    pub trial_id: String,
    /// Protocol name.
    pub protocol: String,
    /// `<name>@<hash>` of the model.
    pub model_id: String,
    /// Model name.
    pub model_name: String,
    /// Paper variant.
    pub variant: String,
    /// Bottle.
    pub object: String,
    /// `trained` or `untrained`.
    pub object_set: String,
    /// Start offset from the openable window's centre, metres.
    pub position_m: f64,
    /// Repetition index (0-based).
    pub repetition: u32,
    /// World seed.
    pub seed: u64,
    /// How it ended.
    pub outcome: Outcome,
    /// Trial time at which the cap opened, seconds.
    pub opened_s: Option<f64>,
    /// Trial time at which the hand came to rest after opening, seconds.
    pub rest_s: Option<f64>,
    /// Trial time when the trial ended, seconds.
    pub duration_s: f64,
    /// Why it ended so (always set for aborted trials).
    pub reason: String,
    /// The trial's MCAP recording.
    pub recording: String,
    /// Software that ran it.
    pub software: String,
    /// Wall-clock time it ended, RFC 3339.
    pub finished_at: String,
    /// `WorldState` and `HandState` samples of the trial the judge saw.
    #[serde(default)]
    pub samples: u64,
    /// Samples of the trial's 10 ms grid that never reached the judge (lost on the way, or
    /// dropped by its full queue), counted from the gaps in their stamps. In lockstep a trial
    /// with any is aborted: its verdict might rest on a sample the judge did not see.
    #[serde(default)]
    pub samples_lost: u64,
    /// Why the trial's recording is missing or cut short (e.g. `No space left on device`);
    /// empty when it was written whole or recording was off. The outcome stands either way:
    /// the judge reads the bus, not the file.
    #[serde(default)]
    pub recording_error: String,
    /// The world's digest of the trial's tick stream at its end (16 hex digits of
    /// `WorldState.digest`; empty where no world state came, e.g. an operator-judged rig).
    /// Two lockstep runs of a trial that repeated itself store the same digest.
    #[serde(default)]
    pub digest: String,
    /// Ticks of the trial the world stepped past on a deadline, without their command. A
    /// lockstep trial with any is stored as aborted: it did not repeat itself.
    #[serde(default)]
    pub deadline_misses: u32,
}

/// The filters of a results query (`supervisor/results`), all optional, all must match. On the
/// bus they are the selector's parameters (`?model=variant-i;outcome=complete`), so a
/// `zenoh get` from any language can ask; in Rust code they are this type, written and read
/// only by [`ResultsFilter::to_parameters`] and [`ResultsFilter::from_parameters`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ResultsFilter {
    /// Model name or id (`variant-i`, or `variant-i@3f00a84f1f9f`).
    pub model: Option<String>,
    /// Paper variant (`I` .. `IV`).
    pub variant: Option<String>,
    /// Object set (`trained`, `untrained`).
    pub set: Option<String>,
    /// Outcome.
    pub outcome: Option<Outcome>,
}

impl ResultsFilter {
    /// Only the trials of this model (name or id).
    pub fn model(model: impl Into<String>) -> Self {
        Self { model: Some(model.into()), ..Self::default() }
    }

    /// The selector parameters, `key=value` joined by `;`, of the filters that are set; empty
    /// for none.
    pub fn to_parameters(&self) -> String {
        let outcome = self.outcome.map(|o| o.name().to_owned());
        [("model", &self.model), ("variant", &self.variant), ("set", &self.set), ("outcome", &outcome)]
            .iter()
            .filter_map(|(k, v)| v.as_ref().map(|v| format!("{k}={v}")))
            .collect::<Vec<_>>()
            .join(";")
    }

    /// Reads the filters from parameters, `get` giving a parameter's value; an empty value
    /// is no filter, and an outcome that is not one is refused with its name.
    pub fn from_parameters(get: impl Fn(&str) -> Option<String>) -> Result<Self, UnknownOutcome> {
        let get = |k: &str| get(k).filter(|v| !v.is_empty());
        Ok(Self {
            model: get("model"),
            variant: get("variant"),
            set: get("set"),
            outcome: get("outcome").map(|o| o.parse()).transpose()?,
        })
    }
}

/// A control query together with its request and reply types: the one description the
/// service that answers it and every caller share, so a body of the wrong shape does not
/// compile. The bus serves and calls these (`blindswitch_bus::control`).
pub struct Endpoint<Req, Rep> {
    /// Which query.
    pub query: Query,
    types: std::marker::PhantomData<fn(Req) -> Rep>,
}

impl<Req, Rep> Endpoint<Req, Rep> {
    /// The endpoint of `query`, whose bodies are `Req` and `Rep`.
    pub const fn new(query: Query) -> Self {
        Self { query, types: std::marker::PhantomData }
    }
}

impl<Req, Rep> Clone for Endpoint<Req, Rep> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<Req, Rep> Copy for Endpoint<Req, Rep> {}

impl<Req, Rep> std::fmt::Debug for Endpoint<Req, Rep> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Endpoint({})", self.query.path())
    }
}

/// `world/reset`: put the simulated world in a known state.
pub const WORLD_RESET: Endpoint<ResetRequest, ResetReply> = Endpoint::new(Query::WorldReset);
/// `world/objects`: (empty) -> [`ObjectList`].
pub const WORLD_OBJECTS: Endpoint<(), ObjectList> = Endpoint::new(Query::WorldObjects);
/// `teacher/arm`: the teacher stops answering ticks until the next start.
pub const TEACHER_ARM: Endpoint<(), TeacherAck> = Endpoint::new(Query::TeacherArm);
/// `teacher/start`: begin a demonstration at a reset's tick.
pub const TEACHER_START: Endpoint<TeacherStart, TeacherAck> = Endpoint::new(Query::TeacherStart);
/// `encoder/start`: take a new baseline from the trial's start.
pub const ENCODER_START: Endpoint<TrialStart, TrialAck> = Endpoint::new(Query::EncoderStart);
/// `policy/start`: reset the recurrent state and answer the trial's ticks.
pub const POLICY_START: Endpoint<TrialStart, TrialAck> = Endpoint::new(Query::PolicyStart);
/// `policy/stop`: stop answering ticks.
pub const POLICY_STOP: Endpoint<(), TrialAck> = Endpoint::new(Query::PolicyStop);
/// `supervisor/judge`: the operator's word on the trial now running.
pub const SUPERVISOR_JUDGE: Endpoint<JudgeRequest, JudgeReply> = Endpoint::new(Query::SupervisorJudge);
/// `teacher/judge`: the operator's word on the demonstration under way.
pub const TEACHER_JUDGE: Endpoint<JudgeRequest, JudgeReply> = Endpoint::new(Query::TeacherJudge);
/// `supervisor/run`: run a protocol's trials not yet stored.
pub const SUPERVISOR_RUN: Endpoint<RunRequest, RunReply> = Endpoint::new(Query::SupervisorRun);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_results_filter_reads_back_from_its_parameters() {
        let params = |f: &ResultsFilter| {
            let text = f.to_parameters();
            let pairs: Vec<(String, String)> = text
                .split(';')
                .filter(|p| !p.is_empty())
                .map(|p| {
                    let (k, v) = p.split_once('=').unwrap();
                    (k.to_owned(), v.to_owned())
                })
                .collect();
            (text, pairs)
        };
        let none = ResultsFilter::default();
        assert_eq!(none.to_parameters(), "");
        let all = ResultsFilter {
            model: Some("variant-i@3f00a84f1f9f".into()),
            variant: Some("I".into()),
            set: Some("untrained".into()),
            outcome: Some(Outcome::Partial),
        };
        for f in [none, all, ResultsFilter::model("variant-ii")] {
            let (text, pairs) = params(&f);
            let back = ResultsFilter::from_parameters(|k| {
                pairs.iter().find(|(key, _)| key == k).map(|(_, v)| v.clone())
            });
            assert_eq!(back.unwrap(), f, "{text}");
        }
        assert_eq!(
            ResultsFilter::model("variant-i").to_parameters() + ";outcome=complete",
            ResultsFilter { outcome: Some(Outcome::Complete), ..ResultsFilter::model("variant-i") }
                .to_parameters()
        );
        let bad = ResultsFilter::from_parameters(|k| (k == "outcome").then(|| "won".to_owned()));
        assert_eq!(bad.unwrap_err(), UnknownOutcome("won".into()));
        let empty = ResultsFilter::from_parameters(|_| Some(String::new())).unwrap();
        assert_eq!(empty, ResultsFilter::default(), "an empty value is no filter");
    }
}
