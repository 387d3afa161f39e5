//! `foxglove`: the rig live in Foxglove, over its WebSocket protocol.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use anyhow::Context as _;
use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::{open_observer_session, shutdown};
use blindswitch_schemas::keys::{RigId, Topic, View};
use blindswitch_schemas::messages::{PolicyOutput, TactileFrame, TrialEvent};

/// Serve the rig live to Foxglove: every topic on the Foxglove WebSocket protocol
/// (ws://HOST:PORT, subprotocol `foxglove.sdk.v1`), each with its ROS 2 schema (`cdr` +
/// `ros2msg`, the `.msg` text the recorder writes into MCAP files) and its CDR bytes as they
/// arrive, so the recorded layout in dashboards/foxglove/ works live too; and, under
/// `bs/<rig>/view/`, what a person wants to look at: the skin as a picture laid out on the
/// hand (`view/skin`, foxglove.RawImage, 10 a second of wall time), the policy's attention weights
/// (`view/attention`, JSON) and the trial's state (`view/trial`, JSON). It subscribes on the
/// bus only to what a client watches, so an idle bridge costs the rig nothing. Read-only: it
/// publishes nothing on the bus, and on a secured bus presents the viewer's certificate unless
/// --identity names another. A browser's WebSocket is accepted only from Foxglove's own web
/// app, a page on this machine (localhost, 127.0.0.1, ::1), the desktop app, or an origin
/// given with --allow-origin: any other web page the operator opens could otherwise read the
/// rig through the operator's browser (403 Forbidden). Clients that send no Origin (the
/// desktop app, scripts) are accepted.
///
/// Examples:
///   blindswitch foxglove                   # ws://127.0.0.1:8765 (Foxglove: Open connection)
///   blindswitch foxglove --host 0.0.0.0    # for a Foxglove on another machine
///   blindswitch foxglove --allow-origin https://foxglove.lab.example
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct FoxgloveArgs {
    /// Address the WebSocket server listens on.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// Port (0: any free one, printed).
    #[arg(long, default_value_t = 8765)]
    port: u16,
    /// A web origin (scheme://host[:port]) whose pages may open the bridge, beyond Foxglove's
    /// web app and pages on this machine (repeatable).
    #[arg(long = "allow-origin", value_name = "ORIGIN")]
    allow_origins: Vec<String>,
}

/// Serves the rig to Foxglove until Ctrl-C.
pub async fn foxglove(bus: &BusArgs, args: FoxgloveArgs) -> anyhow::Result<()> {
    let profile = bus.profile()?;
    let session = open_observer_session(&profile, "foxglove").await?;
    // Its own context: the channels are this bridge's, not a process-wide default.
    let ctx = foxglove::Context::new();
    let feeds = feeds(&profile.rig, &ctx)?;
    // Room for every channel's subscribe and unsubscribe of many clients at once.
    let (tx, mut interest) = tokio::sync::mpsc::channel(4096);
    // The SDK's server listens on loopback only; what faces the network is the Origin check in
    // front of it (the SDK has no hook for the upgrade request's headers).
    let front = tokio::net::TcpListener::bind((args.host.as_str(), args.port))
        .await
        .with_context(|| format!("cannot serve Foxglove on {}:{}", args.host, args.port))?;
    let server = foxglove::WebSocketServer::new()
        .name(format!("blindswitch rig {}", profile.rig))
        .bind("127.0.0.1", 0)
        .context(&ctx)
        .listener(Arc::new(Interest(tx)))
        .start()
        .await
        .with_context(|| format!("cannot serve Foxglove on {}:{}", args.host, args.port))?;
    let origins = Arc::new(Origins(
        args.allow_origins.iter().map(|o| o.trim_end_matches('/').to_ascii_lowercase()).collect(),
    ));
    let port = front.local_addr()?.port();
    let _front = tokio::spawn(serve_front(front, server.port(), origins));
    println!(
        "foxglove: rig {} on ws://{}:{} ({} topics, {} views)",
        profile.rig,
        args.host,
        port,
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

/// The web origins whose pages may open the bridge beyond the built-in ones (lower case, no
/// trailing slash).
#[derive(Debug, Default)]
pub struct Origins(pub Vec<String>);

impl Origins {
    /// Whether a request with this `Origin` header may connect: none (not a browser), the
    /// Foxglove web app, the desktop app (`file://`, or the `null` of a local page), a page
    /// served from this machine, or an allowed origin.
    pub fn allows(&self, origin: Option<&str>) -> bool {
        let Some(origin) = origin.map(|o| o.trim().trim_end_matches('/').to_ascii_lowercase()) else {
            return true;
        };
        if origin == "https://app.foxglove.dev" || origin == "null" || origin.starts_with("file:") {
            return true;
        }
        if self.0.contains(&origin) {
            return true;
        }
        let Some(rest) = origin.strip_prefix("http://").or_else(|| origin.strip_prefix("https://")) else {
            return false;
        };
        let host = crate::dashboard::host_of(rest);
        host == "localhost" || host == "127.0.0.1" || host == "::1"
    }
}

/// The `Origin` header of an HTTP request's head, if it has one.
pub fn origin_of(head: &str) -> Option<&str> {
    head.lines().skip(1).find_map(|line| {
        let (name, value) = line.split_once(':')?;
        name.trim().eq_ignore_ascii_case("origin").then_some(value.trim())
    })
}

/// Accepts connections for the bridge: reads each one's request head, refuses an origin that
/// may not connect, and splices the rest to the SDK's server on `upstream` (loopback).
async fn serve_front(front: tokio::net::TcpListener, upstream: u16, origins: Arc<Origins>) {
    loop {
        let Ok((mut client, peer)) = front.accept().await else { continue };
        let origins = origins.clone();
        tokio::spawn(async move {
            use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
            // The request head, up to its blank line (8 KiB at most, within 5 s).
            let mut head = Vec::with_capacity(1024);
            let read = tokio::time::timeout(std::time::Duration::from_secs(5), async {
                let mut buf = [0u8; 1024];
                while !head.windows(4).any(|w| w == b"\r\n\r\n") && head.len() < 8192 {
                    let n = client.read(&mut buf).await?;
                    if n == 0 {
                        break;
                    }
                    head.extend_from_slice(&buf[..n]);
                }
                Ok::<_, std::io::Error>(())
            })
            .await;
            if !matches!(read, Ok(Ok(()))) {
                return;
            }
            let text = String::from_utf8_lossy(&head);
            let origin = origin_of(&text);
            if !origins.allows(origin) {
                tracing::warn!(%peer, origin = origin.unwrap_or_default(), "refused a page of another origin (pass --allow-origin if it is yours)");
                let body = "this origin may not open the rig's Foxglove bridge (blindswitch foxglove --allow-origin)";
                let reply = format!("HTTP/1.1 403 Forbidden\r\nContent-Type: text/plain\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}", body.len());
                let _ = client.write_all(reply.as_bytes()).await;
                return;
            }
            let Ok(mut server) = tokio::net::TcpStream::connect(("127.0.0.1", upstream)).await else {
                return;
            };
            let _ = client.set_nodelay(true);
            let _ = server.set_nodelay(true);
            if server.write_all(&head).await.is_ok() {
                let _ = tokio::io::copy_bidirectional(&mut client, &mut server).await;
            }
        });
    }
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
    let view = |view: View| rig.view_key(view);
    let skin = Arc::new(
        foxglove::ChannelBuilder::new(view(View::Skin)).context(ctx).build::<foxglove::messages::RawImage>(),
    );
    feeds.insert(
        view(View::Skin),
        Feed { bus_key: rig.topic_key(Topic::TactileRaw), kind: FeedKind::Skin(skin) },
    );
    let attention = json_channel(ctx, view(View::Attention), "blindswitch.view.Attention", ATTENTION_SCHEMA)?;
    feeds.insert(
        view(View::Attention),
        Feed { bus_key: rig.topic_key(Topic::PolicyOutput), kind: FeedKind::Attention(attention) },
    );
    let trial = json_channel(ctx, view(View::Trial), "blindswitch.view.Trial", TRIAL_SCHEMA)?;
    feeds.insert(
        view(View::Trial),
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_foxglove_pages_on_this_machine_and_allowed_origins_open_the_bridge() {
        let origins = Origins(vec!["https://foxglove.lab.example".into()]);
        for ok in [
            None,
            Some("https://app.foxglove.dev"),
            Some("file://"),
            Some("null"),
            Some("http://localhost:8080"),
            Some("http://127.0.0.1:3000/"),
            Some("http://[::1]:3000"),
            Some("HTTPS://FOXGLOVE.LAB.EXAMPLE"),
        ] {
            assert!(origins.allows(ok), "{ok:?}");
        }
        for refused in [
            "https://attacker.example",
            "http://localhost.attacker.example",
            "https://app.foxglove.dev.attacker.example",
            "http://127.0.0.1.attacker.example:80",
            "",
        ] {
            assert!(!origins.allows(Some(refused)), "{refused}");
        }
        let head = "GET / HTTP/1.1\r\nHost: 127.0.0.1:8765\r\norigin: https://a.example\r\n\r\n";
        assert_eq!(origin_of(head), Some("https://a.example"));
        assert_eq!(origin_of("GET / HTTP/1.1\r\nHost: x\r\n\r\n"), None);
    }
}
