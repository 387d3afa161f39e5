//! `foxglove`: the rig live in Foxglove, over its WebSocket protocol.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use anyhow::Context as _;
use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::{open_observer_session, shutdown};
use blindswitch_schemas::keys::{RigId, Topic};
use blindswitch_schemas::messages::{PolicyOutput, TactileFrame, TrialEvent};

/// Serve the rig live to Foxglove: every topic on the Foxglove WebSocket protocol
/// (ws://HOST:PORT, subprotocol `foxglove.sdk.v1`), each with its ROS 2 schema (`cdr` +
/// `ros2msg`, the `.msg` text the recorder writes into MCAP files) and its CDR bytes as they
/// arrive, so the recorded layout in dashboards/foxglove/ works live too; and, under
/// `bs/<rig>/view/`, what a person wants to look at: the skin as a picture laid out on the
/// hand (`view/skin`, foxglove.RawImage, 10 a second of wall time), the policy's attention weights
/// (`view/attention`, JSON) and the trial's state (`view/trial`, JSON). It subscribes on the
/// bus only to what a client watches, so an idle bridge costs the rig nothing. Read-only: it
/// publishes nothing on the bus.
///
/// Examples:
///   blindswitch foxglove                   # ws://127.0.0.1:8765 (Foxglove: Open connection)
///   blindswitch foxglove --host 0.0.0.0    # for a Foxglove on another machine
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct FoxgloveArgs {
    /// Address the WebSocket server listens on.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// Port (0: any free one, printed).
    #[arg(long, default_value_t = 8765)]
    port: u16,
}

pub async fn foxglove(bus: &BusArgs, args: FoxgloveArgs) -> anyhow::Result<()> {
    let profile = bus.profile()?;
    let session = open_observer_session(&profile, "foxglove").await?;
    // Its own context: the channels are this bridge's, not a process-wide default.
    let ctx = foxglove::Context::new();
    let feeds = feeds(&profile.rig, &ctx)?;
    // Room for every channel's subscribe and unsubscribe of many clients at once.
    let (tx, mut interest) = tokio::sync::mpsc::channel(4096);
    let server = foxglove::WebSocketServer::new()
        .name(format!("blindswitch rig {}", profile.rig))
        .bind(args.host.clone(), args.port)
        .context(&ctx)
        .listener(Arc::new(Interest(tx)))
        .start()
        .await
        .with_context(|| format!("cannot serve Foxglove on {}:{}", args.host, args.port))?;
    println!(
        "foxglove: rig {} on ws://{}:{} ({} topics, {} views)",
        profile.rig,
        args.host,
        server.port(),
        Topic::ALL.len(),
        feeds.len() - Topic::ALL.len(),
    );
    // Subscribers by channel topic, while at least one client watches that channel.
    let mut watching: HashMap<String, (usize, zenoh::pubsub::Subscriber<()>)> = HashMap::new();
    let cancel = shutdown::on_signals();
    loop {
        let (topic, subscribed) = tokio::select! {
            () = cancel.cancelled() => break,
            change = interest.recv() => match change {
                Some(c) => c,
                None => break,
            },
        };
        let Some(feed) = feeds.get(&topic) else { continue };
        if subscribed {
            if let Some((clients, _)) = watching.get_mut(&topic) {
                *clients += 1;
                continue;
            }
            let key = feed.bus_key.clone();
            match session.declare_subscriber(key.clone()).callback(feed.callback()).await {
                Ok(sub) => {
                    tracing::info!(channel = %topic, "a client watches");
                    watching.insert(topic, (1, sub));
                }
                Err(e) => tracing::error!(%key, "cannot subscribe: {e}"),
            }
        } else if let Some((clients, _)) = watching.get_mut(&topic) {
            *clients -= 1;
            if *clients == 0 {
                watching.remove(&topic);
                tracing::info!(channel = %topic, "no client watches");
            }
        }
    }
    drop(watching);
    server.stop().wait().await;
    Ok(())
}

/// The server's word that a client subscribed to a channel or left it, passed to the loop
/// that declares the bus subscribers (the callback must not block the server).
struct Interest(tokio::sync::mpsc::Sender<(String, bool)>);

impl Interest {
    fn tell(&self, channel: &foxglove::websocket::ChannelView, subscribed: bool) {
        if self.0.try_send((channel.topic().to_owned(), subscribed)).is_err() {
            tracing::warn!(channel = %channel.topic(), subscribed, "subscription change dropped (queue full)");
        }
    }
}

impl foxglove::websocket::ServerListener for Interest {
    fn on_subscribe(&self, _client: foxglove::websocket::Client, channel: foxglove::websocket::ChannelView) {
        self.tell(&channel, true);
    }

    fn on_unsubscribe(
        &self,
        _client: foxglove::websocket::Client,
        channel: foxglove::websocket::ChannelView,
    ) {
        self.tell(&channel, false);
    }
}

/// One Foxglove channel and the bus topic it is made from.
struct Feed {
    bus_key: String,
    kind: FeedKind,
}

#[derive(Clone)]
enum FeedKind {
    /// The bus message's CDR bytes as they are.
    Raw(Arc<foxglove::RawChannel>),
    /// The skin picture, from raw tactile frames; the baseline starts with the first frame a
    /// client sees.
    Skin(Arc<foxglove::Channel<foxglove::messages::RawImage>>),
    /// The attention weights of each policy output, as JSON.
    Attention(Arc<foxglove::RawChannel>),
    /// Each trial event with its trial time, as JSON.
    Trial(Arc<foxglove::RawChannel>),
}

impl Feed {
    /// The bus callback that feeds the channel; what does not decode is dropped.
    fn callback(&self) -> Box<dyn Fn(zenoh::sample::Sample) + Send + Sync> {
        match self.kind.clone() {
            FeedKind::Raw(channel) => Box::new(move |sample| channel.log(&sample.payload().to_bytes())),
            FeedKind::Skin(skin) => {
                let state =
                    Mutex::new((crate::skin_picture::AboveBaseline::default(), None::<std::time::Instant>));
                Box::new(move |sample| {
                    let Ok(frame) = blindswitch_schemas::decode::<TactileFrame>(&sample.payload().to_bytes())
                    else {
                        return;
                    };
                    // The baseline follows every frame; a picture goes out at most every
                    // SKIN_EVERY of wall time, what a person can follow, however fast the sim
                    // runs (in lockstep it runs several times real time).
                    let mut guard = state.lock().unwrap_or_else(|e| e.into_inner());
                    let (baseline, last) = &mut *guard;
                    let above = baseline.update(&frame.raw);
                    #[allow(
                        clippy::disallowed_methods,
                        reason = "a display rate for a person, not a decision about the trial"
                    )]
                    let now = std::time::Instant::now();
                    if last.is_some_and(|t| now.duration_since(t) < SKIN_EVERY) {
                        return;
                    }
                    *last = Some(now);
                    let (width, height, data) = crate::skin_picture::rgb8(above, SKIN_SCALE);
                    skin.log(&foxglove::messages::RawImage {
                        timestamp: Some(stamp(frame.stamp_ns)),
                        frame_id: "skin".into(),
                        width,
                        height,
                        encoding: "rgb8".into(),
                        step: 3 * width,
                        data: data.into(),
                    });
                })
            }
            FeedKind::Attention(channel) => Box::new(move |sample| {
                let Ok(p) = blindswitch_schemas::decode::<PolicyOutput>(&sample.payload().to_bytes()) else {
                    return;
                };
                let [w, t, j, q] = p.attention;
                let json = serde_json::json!({
                    "stamp_ns": p.stamp_ns, "model_id": p.model_id,
                    "whole_tactile": w, "thumb_tactile": t, "joints": j, "torques": q,
                });
                channel.log(json.to_string().as_bytes());
            }),
            FeedKind::Trial(channel) => {
                let started = Mutex::new((String::new(), 0u64));
                Box::new(move |sample| {
                    let Ok(e) = blindswitch_schemas::decode::<TrialEvent>(&sample.payload().to_bytes())
                    else {
                        return;
                    };
                    let mut s = started.lock().unwrap_or_else(|e| e.into_inner());
                    if e.kind == blindswitch_schemas::TrialEventKind::Started || s.0 != e.trial_id {
                        *s = (e.trial_id.clone(), e.stamp_ns);
                    }
                    let json = serde_json::json!({
                        "stamp_ns": e.stamp_ns,
                        "trial_id": e.trial_id,
                        "event": format!("{:?}", e.kind).to_lowercase(),
                        "time_s": e.stamp_ns.saturating_sub(s.1) as f64 * 1e-9,
                        "outcome": format!("{:?}", e.outcome).to_lowercase(),
                        "detail": e.detail,
                    });
                    channel.log(json.to_string().as_bytes());
                })
            }
        }
    }
}

/// Every channel the bridge advertises, by topic: each bus topic with its ROS 2 schema, and
/// the views.
fn feeds(rig: &RigId, ctx: &Arc<foxglove::Context>) -> anyhow::Result<HashMap<String, Feed>> {
    let mut feeds = HashMap::new();
    for topic in Topic::ALL {
        let ty = topic.message_type();
        let key = rig.topic_key(topic);
        let channel = foxglove::ChannelBuilder::new(key.clone())
            .message_encoding("cdr")
            .schema(foxglove::Schema::new(ty.name, "ros2msg", ty.definition.as_bytes()))
            .context(ctx)
            .build_raw()
            .with_context(|| format!("cannot advertise {key}"))?;
        feeds.insert(key.clone(), Feed { bus_key: key, kind: FeedKind::Raw(channel) });
    }
    // Named like the bus keys, but not on the bus: only this bridge serves them.
    let view = |name: &str| format!("bs/{}/view/{name}", rig.as_str());
    let skin = Arc::new(
        foxglove::ChannelBuilder::new(view("skin")).context(ctx).build::<foxglove::messages::RawImage>(),
    );
    feeds
        .insert(view("skin"), Feed { bus_key: rig.topic_key(Topic::TactileRaw), kind: FeedKind::Skin(skin) });
    let attention = json_channel(ctx, view("attention"), "blindswitch.view.Attention", ATTENTION_SCHEMA)?;
    feeds.insert(
        view("attention"),
        Feed { bus_key: rig.topic_key(Topic::PolicyOutput), kind: FeedKind::Attention(attention) },
    );
    let trial = json_channel(ctx, view("trial"), "blindswitch.view.Trial", TRIAL_SCHEMA)?;
    feeds.insert(
        view("trial"),
        Feed { bus_key: rig.topic_key(Topic::TrialEvents), kind: FeedKind::Trial(trial) },
    );
    Ok(feeds)
}

/// Pixels per taxel cell of the skin picture (168 x 156 pixels, 79 kB).
const SKIN_SCALE: usize = 6;
/// The skin picture's period in wall time (10 a second).
const SKIN_EVERY: std::time::Duration = std::time::Duration::from_millis(100);

/// The JSON schema of `view/attention`.
const ATTENTION_SCHEMA: &str = r#"{"type":"object","title":"blindswitch.view.Attention","properties":{
"stamp_ns":{"type":"integer","description":"tick of the policy output (sim or wall ns)"},
"model_id":{"type":"string"},
"whole_tactile":{"type":"number"},"thumb_tactile":{"type":"number"},
"joints":{"type":"number"},"torques":{"type":"number"}}}"#;

/// The JSON schema of `view/trial`.
const TRIAL_SCHEMA: &str = r#"{"type":"object","title":"blindswitch.view.Trial","properties":{
"stamp_ns":{"type":"integer"},"trial_id":{"type":"string"},
"event":{"type":"string","description":"reset, started, opened, at_rest, finished, aborted"},
"time_s":{"type":"number","description":"trial time since started, s"},
"outcome":{"type":"string"},"detail":{"type":"string"}}}"#;

fn json_channel(
    ctx: &Arc<foxglove::Context>,
    topic: String,
    schema_name: &str,
    schema: &'static str,
) -> anyhow::Result<Arc<foxglove::RawChannel>> {
    foxglove::ChannelBuilder::new(topic.clone())
        .message_encoding("json")
        .schema(foxglove::Schema::new(schema_name, "jsonschema", schema.as_bytes()))
        .context(ctx)
        .build_raw()
        .with_context(|| format!("cannot advertise {topic}"))
}

/// A message stamp (sim or wall ns) as a Foxglove timestamp.
fn stamp(ns: u64) -> foxglove::messages::Timestamp {
    foxglove::messages::Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}
