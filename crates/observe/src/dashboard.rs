//! `dashboard`: the rig and its results in a web browser. The live trial (bottle, position,
//! trial time against the limit, phase, joints, the skin, the policy's attention), Table I as
//! trials finish, the trials with filters and a page each (plots from its recording, its
//! outcome's reason, the MCAP file to download), the services' health, and on a rig with an
//! operator the teacher's or supervisor's question (the next placement with its marker drawn,
//! the question after each flick, the collection's progress). One page of plain HTML, CSS and
//! JavaScript embedded in the binary (`dashboard/`), no CDN; read-only (it publishes nothing on
//! the bus and answers only GET) unless `--operator` adds the operator's buttons, which send
//! the word `blindswitch judge` sends.

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context as _;
use axum::extract::{Path as UrlPath, RawQuery, State as Shared};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::{open_observer_session, open_session, presence, shutdown};
use blindswitch_results::store::Store;
use blindswitch_schemas::control::{ResultsFilter, TrialRecord};
use blindswitch_schemas::keys::{RigId, Topic};
use blindswitch_schemas::layout::{JOINTS, MODALITIES};
use blindswitch_schemas::timing::TICK_NS;
use blindswitch_schemas::{AnyMessage, TrialEventKind};

use crate::client::query_results;
use crate::skin_picture;

/// Serve the rig and its results to a web browser (http://ADDRESS/).
///
/// The page shows the live trial (bottle, position, trial time against the 90 s limit, its
/// phase, joint angles, the skin as a picture laid out on the hand, the policy's attention
/// weights), Table I filling in as trials finish, every stored trial with filters and a page
/// each (plots from its recording, the reason of its outcome, its MCAP file), and which
/// services are alive with their counters, and the operator's view of a collection on the real
/// or emulated rig (the bottle and marker to place, drawn; the question after each flick; the
/// progress). Results come from the running supervisor, or from a database file with --db.
/// Read-only: it publishes nothing, and on a secured bus it presents the viewer's certificate
/// unless --identity names another. With --operator it shows the operator's buttons (placed,
/// opened, not opened, abort), which send what `blindswitch judge` sends, presenting the
/// operator's certificate; the buttons take only a JSON POST, which another site's page cannot
/// send. It serves recordings
/// only from under the rig's recordings folder, and answers only requests whose Host is an
/// IP address, localhost, or a name given with --allow-host (a web page that rebinds its own
/// name to this machine gets 421).
///
/// Examples:
///   blindswitch dashboard                               # http://127.0.0.1:8080
///   blindswitch dashboard --http 0.0.0.0:8080 --allow-host rig.lab.example   # for a browser on another machine
///   blindswitch dashboard --db results/results.sqlite   # browse stored results, no rig needed
///   blindswitch --rig real dashboard --operator         # the operator's view and buttons
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct DashboardArgs {
    /// Address the HTTP server listens on (port 0: any free one, printed).
    #[arg(long, default_value = "127.0.0.1:8080")]
    http: SocketAddr,
    /// Read the trials from this database instead of asking the supervisor (never created:
    /// a missing file is an error).
    #[arg(long)]
    db: Option<PathBuf>,
    /// The folder the trials' recordings are served from (default: the profile's
    /// `supervisor.recordings`); a record that names a file outside it is refused.
    #[arg(long)]
    recordings: Option<PathBuf>,
    /// A host name browsers reach this dashboard by, beyond IP addresses and localhost
    /// (repeatable).
    #[arg(long = "allow-host", value_name = "NAME")]
    allow_hosts: Vec<String>,
    /// Show the operator's buttons and take their answers (POST /api/judge).
    #[arg(long)]
    operator: bool,
}

/// The page and its script, embedded so the binary serves them anywhere.
const INDEX_HTML: &str = include_str!("dashboard/index.html");
const APP_JS: &str = include_str!("dashboard/app.js");
const STYLE_CSS: &str = include_str!("dashboard/style.css");

/// How long the health view waits for each service's answer.
const ASK: Duration = Duration::from_millis(500);
/// Ticks of joint history the live plot shows (10 Hz: 30 s).
const HISTORY_TICKS: usize = 300;

/// What the live view shows, updated by the bus callbacks.
#[derive(Debug, Default)]
struct Live {
    trial: Option<LiveTrial>,
    object: String,
    slide_offset_m: f64,
    lid_angle_rad: f64,
    opened: bool,
    /// Sim (or wall) time of the newest world state, ns.
    now_ns: u64,
    /// (stamp ns, joint angles) at each tick.
    joints: VecDeque<(u64, [f64; JOINTS])>,
    /// Normal (z) counts of each taxel above its baseline.
    skin: skin_picture::AboveBaseline,
    attention: Option<[f32; MODALITIES]>,
    model_id: String,
    subtask: Option<String>,
    /// Messages that did not decode (dropped).
    malformed: u64,
    /// What the operator is asked, from `teacher/events` and the supervisor's prompts.
    operator: OperatorView,
}

/// The operator's side of the live view.
#[derive(Debug, Default)]
struct OperatorView {
    /// The demonstration (or trial) the question is about.
    subject: String,
    /// The question waiting for an answer; empty once answered.
    question: String,
    /// The placement asked for, when the question is one.
    placement: Option<blindswitch_schemas::prompt::Placement>,
    /// The last answer, as the teacher took it.
    answered: String,
    /// Demonstrations that ended while the dashboard watched: finished, aborted.
    finished: u32,
    aborted: u32,
}

impl OperatorView {
    fn take(&mut self, e: &blindswitch_schemas::TrialEvent) {
        match e.kind {
            TrialEventKind::Asked => {
                self.subject = e.trial_id.clone();
                self.question = e.detail.clone();
                self.placement = blindswitch_schemas::prompt::Placement::parse(&e.detail);
            }
            TrialEventKind::Answered => {
                self.question.clear();
                self.answered = e.detail.clone();
            }
            TrialEventKind::Finished | TrialEventKind::Aborted => {
                self.question.clear();
                self.answered = e.detail.clone();
                if e.kind == TrialEventKind::Finished {
                    self.finished += 1;
                } else {
                    self.aborted += 1;
                }
            }
            _ => {}
        }
    }

    fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "subject": self.subject,
            "question": self.question,
            "placement": self.placement.as_ref().map(|p| serde_json::json!({
                "object": p.object, "marker": p.marker, "marker_mm": p.marker_mm, "number": p.number, "of": p.of,
            })),
            "answered": self.answered,
            "finished": self.finished,
            "aborted": self.aborted,
        })
    }
}

#[derive(Debug, Clone)]
struct LiveTrial {
    id: String,
    started_ns: Option<u64>,
    opened_ns: Option<u64>,
    phase: &'static str,
    outcome: String,
    detail: String,
}

struct State {
    session: zenoh::Session,
    rig: RigId,
    db: Option<PathBuf>,
    /// The recordings folder: every file served is under it.
    recordings: PathBuf,
    live: Arc<Mutex<Live>>,
    limit_s: f64,
    /// Whether the operator's buttons are served (`--operator`).
    operator: bool,
}

/// Serves the dashboard until Ctrl-C. `supervisor_recordings` is the folder the rig's
/// supervisor writes its recordings to (its `recordings` setting), served when `--recordings`
/// does not name another: the caller reads it from the profile, so this crate needs no
/// service's settings type.
pub async fn dashboard(
    bus: &BusArgs,
    args: DashboardArgs,
    supervisor_recordings: PathBuf,
) -> anyhow::Result<()> {
    let profile = bus.profile()?;
    if let Some(db) = &args.db {
        // At start, so a mistyped path is one error now rather than one per request.
        Store::open_existing(db).context("--db")?;
    }
    let recordings = args.recordings.clone().unwrap_or(supervisor_recordings);
    // The operator's buttons ask the teacher and the supervisor: the operator's identity.
    let session = match args.operator {
        true => open_session(&profile, "dashboard").await?,
        false => open_observer_session(&profile, "dashboard").await?,
    };
    let live = Arc::new(Mutex::new(Live::default()));
    let _subscribers = subscribe(&session, &profile.rig, &live).await?;
    let hosts = Arc::new(AllowedHosts(args.allow_hosts.iter().map(|h| h.to_ascii_lowercase()).collect()));
    let state = Arc::new(State {
        session,
        rig: profile.rig.clone(),
        db: args.db.clone(),
        recordings,
        live,
        limit_s: 90.0,
        operator: args.operator,
    });
    let app = axum::Router::new()
        .route("/", axum::routing::get(|| async { page("text/html; charset=utf-8", INDEX_HTML) }))
        .route("/app.js", axum::routing::get(|| async { page("text/javascript; charset=utf-8", APP_JS) }))
        .route("/style.css", axum::routing::get(|| async { page("text/css; charset=utf-8", STYLE_CSS) }))
        .route("/api/live", axum::routing::get(api_live))
        .route("/api/table", axum::routing::get(api_table))
        .route("/api/trials", axum::routing::get(api_trials))
        .route("/api/trial/{id}", axum::routing::get(api_trial))
        .route("/api/trial/{id}/recording.mcap", axum::routing::get(api_recording))
        .route("/api/health", axum::routing::get(api_health))
        .route("/api/judge", axum::routing::post(api_judge))
        .layer(axum::middleware::from_fn_with_state(hosts, check_host))
        .with_state(state);
    let listener = tokio::net::TcpListener::bind(args.http)
        .await
        .with_context(|| format!("--http {}: cannot listen there", args.http))?;
    println!("dashboard of rig {} on http://{}/", profile.rig, listener.local_addr()?);
    let cancel = shutdown::on_signals();
    axum::serve(listener, app).with_graceful_shutdown(async move { cancel.cancelled().await }).await?;
    Ok(())
}

/// The host names a request may name beyond IP addresses and localhost (lower case).
#[derive(Debug)]
pub struct AllowedHosts(pub Vec<String>);

impl AllowedHosts {
    /// Whether a `Host` header value names this server: an IP address (a browser sends the
    /// name it resolved, so a page that rebinds its own name to this machine sends that name,
    /// never an address), localhost, or an allowed name. A missing header is refused too.
    pub fn allows(&self, host: Option<&str>) -> bool {
        let Some(host) = host else { return false };
        let name = host_of(host).to_ascii_lowercase();
        name.parse::<std::net::IpAddr>().is_ok()
            || name == "localhost"
            || name.ends_with(".localhost")
            || self.0.contains(&name)
    }
}

/// The host of an HTTP authority (`host`, `host:port`, `[v6]:port`), without the port.
pub fn host_of(authority: &str) -> &str {
    match authority.strip_prefix('[') {
        Some(v6) => v6.split(']').next().unwrap_or_default(),
        None => authority.rsplit_once(':').map_or(authority, |(name, port)| {
            if port.chars().all(|c| c.is_ascii_digit()) {
                name
            } else {
                authority
            }
        }),
    }
}

async fn check_host(
    Shared(hosts): Shared<Arc<AllowedHosts>>,
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let host = request.headers().get(header::HOST).and_then(|h| h.to_str().ok());
    if hosts.allows(host) {
        return next.run(request).await;
    }
    tracing::warn!(
        host = host.unwrap_or("(none)"),
        "refused a request for another host (pass --allow-host NAME if browsers use that name)"
    );
    failed(
        StatusCode::MISDIRECTED_REQUEST,
        format!(
            "host {:?} is not this dashboard's: start it with --allow-host NAME to use that name",
            host.unwrap_or_default()
        ),
    )
}

/// The recording a record names, if it is a file under the recordings folder.
fn recording_path(state: &State, record: &TrialRecord) -> Result<PathBuf, String> {
    confined_recording(&state.recordings, &record.recording).inspect_err(|_| {
        tracing::warn!(trial = %record.trial_id, recording = %record.recording, "refused a recording outside the recordings folder");
    })
}

/// `recording` as a canonical path, if it is an MCAP file under `root` (symbolic links
/// resolved first, so a link out of the folder does not count as in it).
pub fn confined_recording(root: &Path, recording: &str) -> Result<PathBuf, String> {
    // Resolved at each request: the folder may be made after the dashboard started.
    let root =
        std::fs::canonicalize(root).map_err(|e| format!("the recordings folder {}: {e}", root.display()))?;
    let path = std::fs::canonicalize(recording).map_err(|e| format!("recording {recording}: {e}"))?;
    if !path.starts_with(&root) || !path.is_file() || path.extension().is_none_or(|e| e != "mcap") {
        return Err(format!(
            "recording {recording}: not an MCAP file under the recordings folder {}",
            root.display()
        ));
    }
    Ok(path)
}

fn page(content_type: &'static str, body: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type), (header::CACHE_CONTROL, "no-cache")], body).into_response()
}

fn json(body: String) -> Response {
    ([(header::CONTENT_TYPE, "application/json"), (header::CACHE_CONTROL, "no-store")], body).into_response()
}

fn failed(status: StatusCode, e: impl std::fmt::Display) -> Response {
    let body = serde_json::json!({ "error": e.to_string() }).to_string();
    (status, [(header::CONTENT_TYPE, "application/json")], body).into_response()
}

/// The topics the live view shows, each decoded in its callback; what does not decode is
/// counted and dropped.
async fn subscribe(
    session: &zenoh::Session,
    rig: &RigId,
    live: &Arc<Mutex<Live>>,
) -> anyhow::Result<Vec<zenoh::pubsub::Subscriber<()>>> {
    let mut subs = Vec::new();
    for topic in [
        Topic::TeacherEvents,
        Topic::TrialEvents,
        Topic::WorldState,
        Topic::HandState,
        Topic::TactileRaw,
        Topic::PolicyOutput,
        Topic::TeacherState,
    ] {
        let live = live.clone();
        let sub = session
            .declare_subscriber(rig.topic_key(topic))
            .callback(move |s| {
                let decoded = AnyMessage::decode(topic.message_type().name, &s.payload().to_bytes());
                let mut l = live.lock().unwrap_or_else(|e| e.into_inner());
                match decoded {
                    // The teacher's questions are the operator's, not a trial's.
                    Ok(AnyMessage::TrialEvent(e)) if topic == Topic::TeacherEvents => l.operator.take(&e),
                    Ok(m) => l.take(m),
                    Err(_) => l.malformed += 1,
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribe to {topic:?}: {e}"))?;
        subs.push(sub);
    }
    Ok(subs)
}

impl Live {
    fn take(&mut self, message: AnyMessage) {
        match message {
            AnyMessage::TrialEvent(e) => {
                let same = self.trial.as_ref().is_some_and(|t| t.id == e.trial_id);
                if !same {
                    self.trial = Some(LiveTrial {
                        id: e.trial_id.clone(),
                        started_ns: None,
                        opened_ns: None,
                        phase: "reset",
                        outcome: String::new(),
                        detail: String::new(),
                    });
                }
                let Some(t) = self.trial.as_mut() else { return };
                match e.kind {
                    TrialEventKind::Reset => t.phase = "reset",
                    TrialEventKind::Started => {
                        t.phase = "running";
                        t.started_ns = Some(e.stamp_ns);
                    }
                    TrialEventKind::Opened => {
                        t.phase = "opened";
                        t.opened_ns = Some(e.stamp_ns);
                    }
                    TrialEventKind::AtRest => t.phase = "at rest",
                    TrialEventKind::Finished => t.phase = "finished",
                    TrialEventKind::Aborted => t.phase = "aborted",
                    // The operator's questions and answers leave the phase as it is.
                    TrialEventKind::Asked | TrialEventKind::Answered => {}
                }
                // The supervisor's prompt of an operator's trial, answered by its start.
                if e.kind == TrialEventKind::Reset && e.detail.starts_with("place ") {
                    self.operator.subject = e.trial_id.clone();
                    self.operator.question = e.detail.clone();
                    self.operator.placement = None;
                } else if e.kind == TrialEventKind::Started && self.operator.subject == e.trial_id {
                    self.operator.question.clear();
                }
                if !e.detail.is_empty() {
                    t.detail = e.detail.clone();
                }
                let outcome = format!("{:?}", e.outcome).to_lowercase();
                if outcome != "none" {
                    t.outcome = outcome;
                }
            }
            AnyMessage::WorldState(w) => {
                self.object = w.object;
                self.slide_offset_m = w.slide_offset_m;
                self.lid_angle_rad = w.lid_angle_rad;
                self.opened = w.opened;
                // The newest, not the largest: a world started again counts from zero.
                self.now_ns = w.stamp_ns;
            }
            // One sample a tick is enough for a person (the hand state comes at 100 Hz).
            AnyMessage::HandState(h) if h.stamp_ns % TICK_NS == 0 => {
                if self.joints.back().is_some_and(|(t, _)| *t > h.stamp_ns) {
                    self.joints.clear(); // the clock went back: a new world
                }
                self.joints.push_back((h.stamp_ns, h.position_rad));
                while self.joints.len() > HISTORY_TICKS {
                    self.joints.pop_front();
                }
            }
            AnyMessage::TactileFrame(f) => {
                self.skin.update(&f.raw);
            }
            AnyMessage::PolicyOutput(p) => {
                self.attention = Some(p.attention);
                self.model_id = p.model_id;
            }
            AnyMessage::TeacherState(t) => self.subtask = Some(format!("{:?}", t.subtask).to_lowercase()),
            _ => {}
        }
    }

    fn to_json(&self, limit_s: f64) -> serde_json::Value {
        let trial = self.trial.as_ref().map(|t| {
            let since = |ns: Option<u64>| ns.map(|s| self.now_ns.saturating_sub(s) as f64 * 1e-9);
            let elapsed = match t.phase {
                "running" | "opened" | "at rest" => since(t.started_ns),
                _ => None,
            };
            serde_json::json!({
                "id": t.id,
                "phase": t.phase,
                "time_s": elapsed,
                "opened_at_s": t.opened_ns.zip(t.started_ns).map(|(o, s)| o.saturating_sub(s) as f64 * 1e-9),
                "outcome": t.outcome,
                "detail": t.detail,
            })
        });
        let t0 = self.joints.back().map_or(0, |(t, _)| *t);
        serde_json::json!({
            "trial": trial,
            "limit_s": limit_s,
            "object": self.object,
            "slide_offset_mm": self.slide_offset_m * 1e3,
            "lid_angle_deg": self.lid_angle_rad.to_degrees(),
            "opened": self.opened,
            "subtask": self.subtask,
            "joints": {
                "t_s": self.joints.iter().map(|(t, _)| -((t0 - t) as f64) * 1e-9).collect::<Vec<_>>(),
                "rad": self.joints.iter().map(|(_, q)| q.to_vec()).collect::<Vec<_>>(),
            },
            "skin": skin_picture::layout_json(self.skin.values()),
            "attention": self.attention,
            "model_id": self.model_id,
            "malformed": self.malformed,
            "operator": self.operator.to_json(),
        })
    }
}

async fn api_live(Shared(state): Shared<Arc<State>>) -> Response {
    let mut body = state.live.lock().unwrap_or_else(|e| e.into_inner()).to_json(state.limit_s);
    body["operator"]["buttons"] = state.operator.into();
    json(body.to_string())
}

/// The operator's button: `{"verdict": "placed" | "opened" | "not-opened" | "abort"}`, sent
/// as `blindswitch judge` sends it. Only JSON (a cross-site form cannot post it without the
/// browser asking this server first, which it does not answer).
async fn api_judge(
    Shared(state): Shared<Arc<State>>,
    headers: axum::http::HeaderMap,
    body: axum::body::Bytes,
) -> Response {
    if !state.operator {
        return failed(
            StatusCode::FORBIDDEN,
            "this dashboard is read-only: start it with --operator for the buttons",
        );
    }
    let content_type = headers.get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or_default();
    if !content_type.starts_with("application/json") {
        return failed(StatusCode::UNSUPPORTED_MEDIA_TYPE, "the operator's word comes as application/json");
    }
    let request: blindswitch_schemas::control::JudgeRequest = match serde_json::from_slice(&body) {
        Ok(r) => r,
        Err(e) => return failed(StatusCode::BAD_REQUEST, format!("body: {e}")),
    };
    match crate::client::send_verdict(&state.session, &state.rig, request.verdict).await {
        Ok(reply) => {
            json(serde_json::json!({ "subject": reply.trial_id, "message": reply.message }).to_string())
        }
        Err(e) => failed(StatusCode::CONFLICT, format!("{e:#}")),
    }
}

/// The query string's filters (`model`, `variant`, `set`, `outcome`, URL-decoded; empty ones
/// and other keys are no filter); an outcome that is not one is refused.
fn filters(query: Option<&str>) -> anyhow::Result<ResultsFilter> {
    let pairs: Vec<(String, String)> = form_urlencoded::parse(query.unwrap_or("").as_bytes())
        .map(|(k, v)| (k.into_owned(), v.into_owned()))
        .collect();
    ResultsFilter::from_parameters(|k| pairs.iter().find(|(key, _)| key == k).map(|(_, v)| v.clone()))
        .map_err(|e| anyhow::anyhow!("outcome: {e}"))
}

/// The stored trials matching `filter`, from the database file or the live supervisor.
async fn trials(state: &State, filter: &ResultsFilter) -> anyhow::Result<Vec<TrialRecord>> {
    match &state.db {
        Some(db) => Ok(Store::open_existing(db)?.query(filter)?),
        None => Ok(query_results(&state.session, &state.rig, filter).await?),
    }
}

async fn api_table(Shared(state): Shared<Arc<State>>) -> Response {
    let rows = match trials(&state, &ResultsFilter::default()).await {
        Ok(r) => r,
        Err(e) => return failed(StatusCode::SERVICE_UNAVAILABLE, format!("{e:#}")),
    };
    let table = blindswitch_results::table::table(&rows);
    let rows: Vec<_> = table
        .iter()
        .map(|r| {
            let cell = |set: &str| {
                let c = r.sets.get(set).copied().unwrap_or_default();
                serde_json::json!({ "trials": c.trials, "complete": c.complete, "opened": c.opened, "aborted": c.aborted })
            };
            serde_json::json!({
                "variant": r.variant,
                "model_name": r.model_name,
                "model_id": r.model_id,
                "trained": cell("trained"),
                "untrained": cell("untrained"),
                "paper": blindswitch_results::table::paper(&r.variant),
            })
        })
        .collect();
    json(serde_json::json!({ "rows": rows, "stored": rows_len(&table) }).to_string())
}

fn rows_len(table: &[blindswitch_results::table::Row]) -> usize {
    table.iter().flat_map(|r| r.sets.values()).map(|c| c.trials + c.aborted).sum()
}

async fn api_trials(Shared(state): Shared<Arc<State>>, RawQuery(query): RawQuery) -> Response {
    let filter = match filters(query.as_deref()) {
        Ok(f) => f,
        Err(e) => return failed(StatusCode::BAD_REQUEST, format!("{e:#}")),
    };
    match trials(&state, &filter).await {
        Ok(rows) => json(serde_json::to_string(&rows).unwrap_or_else(|_| "[]".into())),
        Err(e) => failed(StatusCode::SERVICE_UNAVAILABLE, format!("{e:#}")),
    }
}

async fn find(state: &State, id: &str) -> Result<TrialRecord, Response> {
    let rows = trials(state, &ResultsFilter::default())
        .await
        .map_err(|e| failed(StatusCode::SERVICE_UNAVAILABLE, format!("{e:#}")))?;
    rows.into_iter()
        .find(|r| r.trial_id == id)
        .ok_or_else(|| failed(StatusCode::NOT_FOUND, format!("no stored trial {id:?}")))
}

/// One trial: its record and, from its recording, the joint angles, the lid and the
/// attention over trial time.
async fn api_trial(Shared(state): Shared<Arc<State>>, UrlPath(id): UrlPath<String>) -> Response {
    let record = match find(&state, &id).await {
        Ok(r) => r,
        Err(response) => return response,
    };
    let series = match recording_path(&state, &record) {
        Ok(path) => match tokio::task::spawn_blocking(move || trial_series(&path)).await {
            Ok(Ok(s)) => s,
            Ok(Err(e)) => serde_json::json!({ "error": format!("{e:#}") }),
            Err(e) => serde_json::json!({ "error": e.to_string() }),
        },
        Err(e) => serde_json::json!({ "error": e }),
    };
    json(serde_json::json!({ "record": record, "series": series }).to_string())
}

/// The plots of a trial page, from its MCAP file: one sample a tick.
fn trial_series(path: &Path) -> anyhow::Result<serde_json::Value> {
    let rec = blindswitch_recording::read(path).with_context(|| format!("recording {}", path.display()))?;
    let mut start_ns = None;
    let (mut jt, mut joints, mut lt, mut lid, mut at, mut attention) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for m in &rec.messages {
        let Ok(message) = AnyMessage::decode(&m.schema_name, &m.data) else { continue };
        match message {
            AnyMessage::TrialEvent(e) if e.kind == TrialEventKind::Started => start_ns = Some(e.stamp_ns),
            AnyMessage::HandState(h) if h.stamp_ns % TICK_NS == 0 => {
                jt.push(h.stamp_ns);
                joints.push(h.position_rad.to_vec());
            }
            AnyMessage::WorldState(w) if w.stamp_ns % TICK_NS == 0 => {
                lt.push(w.stamp_ns);
                lid.push(w.lid_angle_rad.to_degrees());
            }
            AnyMessage::PolicyOutput(p) => {
                at.push(p.stamp_ns);
                attention.push(p.attention.to_vec());
            }
            _ => {}
        }
    }
    let t0 = start_ns.or_else(|| jt.first().copied()).unwrap_or(0);
    let seconds = |v: &[u64]| v.iter().map(|t| (*t as f64 - t0 as f64) * 1e-9).collect::<Vec<_>>();
    Ok(serde_json::json!({
        "joints": { "t_s": seconds(&jt), "rad": joints },
        "lid": { "t_s": seconds(&lt), "deg": lid },
        "attention": { "t_s": seconds(&at), "weights": attention },
        "complete": rec.complete,
    }))
}

async fn api_recording(Shared(state): Shared<Arc<State>>, UrlPath(id): UrlPath<String>) -> Response {
    let record = match find(&state, &id).await {
        Ok(r) => r,
        Err(response) => return response,
    };
    let path = match recording_path(&state, &record) {
        Ok(p) => p,
        Err(e) => return failed(StatusCode::FORBIDDEN, e),
    };
    match tokio::fs::read(&path).await {
        Ok(bytes) => (
            [
                (header::CONTENT_TYPE, "application/octet-stream".to_owned()),
                (header::CONTENT_DISPOSITION, format!("attachment; filename=\"{}.mcap\"", record.trial_id)),
            ],
            bytes,
        )
            .into_response(),
        Err(e) => failed(StatusCode::NOT_FOUND, format!("recording {}: {e}", record.recording)),
    }
}

async fn api_health(Shared(state): Shared<Arc<State>>) -> Response {
    let alive = match presence::alive(&state.session, &state.rig, ASK).await {
        Ok(a) => a,
        Err(e) => return failed(StatusCode::SERVICE_UNAVAILABLE, e),
    };
    let mut out = Vec::new();
    for name in &alive {
        let counters = presence::stats(&state.session, &state.rig, name, ASK).await.ok().flatten();
        out.push(serde_json::json!({
            "service": name.as_str(),
            "counters": counters.map(|c| serde_json::json!({
                "received": c.received, "published": c.published, "malformed": c.malformed, "overflow": c.overflow,
            })),
        }));
    }
    json(serde_json::json!({ "rig": state.rig.as_str(), "services": out }).to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_live_trial_clock_runs_on_world_time_from_the_start_event_and_stops_at_the_end() {
        use blindswitch_schemas::{TrialEvent, TrialOutcome, WorldState};
        let mut live = Live::default();
        let event = |kind, stamp_ns, outcome| {
            AnyMessage::TrialEvent(TrialEvent {
                trial_id: "t-000".into(),
                kind,
                stamp_ns,
                outcome,
                ..Default::default()
            })
        };
        let world = |stamp_ns| AnyMessage::WorldState(WorldState { stamp_ns, ..Default::default() });
        live.take(event(TrialEventKind::Reset, 9_000_000_000, TrialOutcome::None));
        live.take(world(9_500_000_000));
        assert_eq!(live.to_json(90.0)["trial"]["time_s"], serde_json::Value::Null, "not started");
        live.take(event(TrialEventKind::Started, 10_000_000_000, TrialOutcome::None));
        live.take(world(12_500_000_000));
        let j = live.to_json(90.0);
        assert_eq!((&j["trial"]["phase"], &j["trial"]["time_s"]), (&"running".into(), &2.5.into()));
        live.take(event(TrialEventKind::Opened, 13_000_000_000, TrialOutcome::None));
        live.take(world(14_000_000_000));
        let j = live.to_json(90.0);
        assert_eq!((&j["trial"]["phase"], &j["trial"]["time_s"]), (&"opened".into(), &4.0.into()));
        assert_eq!(j["trial"]["opened_at_s"], 3.0);
        live.take(event(TrialEventKind::Finished, 19_000_000_000, TrialOutcome::Complete));
        let j = live.to_json(90.0);
        assert_eq!((&j["trial"]["phase"], &j["trial"]["outcome"]), (&"finished".into(), &"complete".into()));
        assert_eq!(j["trial"]["time_s"], serde_json::Value::Null, "the clock stops with the trial");
        // A world started again counts from zero: the next trial's clock is not stuck at 0.
        live.take(event(TrialEventKind::Started, 1_000_000_000, TrialOutcome::None));
        live.take(world(1_700_000_000));
        let t = live.to_json(90.0)["trial"]["time_s"].as_f64().unwrap_or(f64::NAN);
        assert!((t - 0.7).abs() < 1e-9, "{t}");
    }

    #[test]
    fn only_addresses_localhost_and_allowed_names_are_this_dashboards_hosts() {
        let hosts = AllowedHosts(vec!["rig.lab.example".into()]);
        for ok in [
            "127.0.0.1:8080",
            "198.18.0.1",
            "[::1]:8080",
            "localhost:8080",
            "LOCALHOST",
            "rig.lab.example:8080",
        ] {
            assert!(hosts.allows(Some(ok)), "{ok}");
        }
        for refused in [
            "attacker.example",
            "attacker.example:8080",
            "127.0.0.1.attacker.example",
            "rig.lab.example.evil",
            "",
        ] {
            assert!(!hosts.allows(Some(refused)), "{refused}");
        }
        assert!(!hosts.allows(None));
    }

    #[test]
    fn filters_keep_the_known_keys_decoded_and_drop_the_rest() {
        let f = filters(Some("model=variant-i&set=&outcome=complete&x=1&variant=I%49")).unwrap();
        assert_eq!(
            f,
            ResultsFilter {
                model: Some("variant-i".into()),
                variant: Some("II".into()),
                set: None,
                outcome: Some(blindswitch_schemas::control::Outcome::Complete),
            }
        );
        assert_eq!(
            filters(Some("model=a%2&set=%zz+b")).unwrap(),
            ResultsFilter {
                model: Some("a%2".into()),
                set: Some("%zz b".into()),
                ..ResultsFilter::default()
            }
        );
        assert!(filters(Some("outcome=won")).unwrap_err().to_string().contains("won"));
    }
}
