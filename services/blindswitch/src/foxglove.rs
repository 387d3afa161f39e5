//! `foxglove`: the rig live in Foxglove, over its WebSocket protocol.

use anyhow::Context as _;
use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::{open_session, shutdown};
use blindswitch_schemas::keys::Topic;

/// Serve the rig live to Foxglove: every topic on the Foxglove WebSocket protocol
/// (ws://HOST:PORT, subprotocol `foxglove.sdk.v1`), each with its ROS 2 schema (`cdr` +
/// `ros2msg`, the `.msg` text the recorder writes into MCAP files) and its CDR bytes as they
/// arrive, so the recorded layout in dashboards/foxglove/ works live too; and, under
/// `bs/<rig>/view/`, what a person wants to look at: the skin as a picture laid out on the
/// hand (`view/skin`, foxglove.RawImage, 10 a second), the policy's attention weights
/// (`view/attention`, JSON) and the trial's state (`view/trial`, JSON). Read-only: it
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
    let session = open_session(&profile, "foxglove").await?;
    // Its own context: the channels are this bridge's, not a process-wide default.
    let ctx = foxglove::Context::new();
    let server = foxglove::WebSocketServer::new()
        .name(format!("blindswitch rig {}", profile.rig))
        .bind(args.host.clone(), args.port)
        .context(&ctx)
        .start()
        .await
        .with_context(|| format!("cannot serve Foxglove on {}:{}", args.host, args.port))?;
    let mut subscribers = Vec::new();
    for topic in Topic::ALL {
        let ty = topic.message_type();
        let key = profile.rig.topic_key(topic);
        let channel = foxglove::ChannelBuilder::new(key.clone())
            .message_encoding("cdr")
            .schema(foxglove::Schema::new(ty.name, "ros2msg", ty.definition.as_bytes()))
            .context(&ctx)
            .build_raw()
            .with_context(|| format!("cannot advertise {key}"))?;
        let subscriber = session
            .declare_subscriber(key.clone())
            .callback(move |sample| channel.log(&sample.payload().to_bytes()))
            .await
            .map_err(|e| anyhow::anyhow!("subscribe to {key}: {e}"))?;
        subscribers.push(subscriber);
    }
    subscribers.extend(views(&session, &profile.rig, &ctx).await?);
    println!(
        "foxglove: rig {} on ws://{}:{} ({} topics)",
        profile.rig,
        args.host,
        server.port(),
        subscribers.len()
    );
    shutdown::on_signals().cancelled().await;
    drop(subscribers);
    server.stop().wait().await;
    Ok(())
}

/// Pixels per taxel cell of the skin picture (168 x 156 pixels).
const SKIN_SCALE: usize = 6;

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
    ctx: &std::sync::Arc<foxglove::Context>,
    topic: String,
    schema_name: &str,
    schema: &'static str,
) -> anyhow::Result<std::sync::Arc<foxglove::RawChannel>> {
    foxglove::ChannelBuilder::new(topic.clone())
        .message_encoding("json")
        .schema(foxglove::Schema::new(schema_name, "jsonschema", schema.as_bytes()))
        .context(ctx)
        .build_raw()
        .with_context(|| format!("cannot advertise {topic}"))
}

/// The derived channels and the subscribers that feed them. Each does its work only while a
/// client subscribes (a picture costs 80 kB), and drops what does not decode.
async fn views(
    session: &zenoh::Session,
    rig: &blindswitch_schemas::keys::RigId,
    ctx: &std::sync::Arc<foxglove::Context>,
) -> anyhow::Result<Vec<zenoh::pubsub::Subscriber<()>>> {
    use blindswitch_schemas::messages::{PolicyOutput, TactileFrame, TrialEvent};
    use blindswitch_schemas::timing::TICK_NS;
    // Named like the bus keys, but not on the bus: only this bridge serves them.
    let view = |name: &str| format!("bs/{}/view/{name}", rig.as_str());
    let declare = |topic: Topic, callback: Box<dyn Fn(zenoh::sample::Sample) + Send + Sync>| {
        session.declare_subscriber(rig.topic_key(topic)).callback(callback)
    };
    let mut subs = Vec::new();

    let skin =
        foxglove::ChannelBuilder::new(view("skin")).context(ctx).build::<foxglove::messages::RawImage>();
    let baseline = std::sync::Mutex::new(crate::skin_picture::AboveBaseline::default());
    subs.push(
        declare(
            Topic::TactileRaw,
            Box::new(move |sample| {
                let Ok(frame) = blindswitch_schemas::decode::<TactileFrame>(&sample.payload().to_bytes())
                else {
                    return;
                };
                // The baseline follows every frame; the picture goes out once a tick.
                let mut b = baseline.lock().unwrap_or_else(|e| e.into_inner());
                let above = b.update(&frame.raw);
                if !skin.has_sinks() || frame.stamp_ns % TICK_NS != 0 {
                    return;
                }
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
            }),
        )
        .await
        .map_err(|e| anyhow::anyhow!("subscribe to tactile/raw: {e}"))?,
    );

    let attention = json_channel(ctx, view("attention"), "blindswitch.view.Attention", ATTENTION_SCHEMA)?;
    subs.push(
        declare(
            Topic::PolicyOutput,
            Box::new(move |sample| {
                let Ok(p) = blindswitch_schemas::decode::<PolicyOutput>(&sample.payload().to_bytes()) else {
                    return;
                };
                let [w, t, j, q] = p.attention;
                let json = serde_json::json!({
                    "stamp_ns": p.stamp_ns, "model_id": p.model_id,
                    "whole_tactile": w, "thumb_tactile": t, "joints": j, "torques": q,
                });
                attention.log(json.to_string().as_bytes());
            }),
        )
        .await
        .map_err(|e| anyhow::anyhow!("subscribe to policy/output: {e}"))?,
    );

    let trial = json_channel(ctx, view("trial"), "blindswitch.view.Trial", TRIAL_SCHEMA)?;
    let started = std::sync::Mutex::new((String::new(), 0u64));
    subs.push(
        declare(
            Topic::TrialEvents,
            Box::new(move |sample| {
                let Ok(e) = blindswitch_schemas::decode::<TrialEvent>(&sample.payload().to_bytes()) else {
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
                trial.log(json.to_string().as_bytes());
            }),
        )
        .await
        .map_err(|e| anyhow::anyhow!("subscribe to supervisor/events: {e}"))?,
    );
    Ok(subs)
}

/// A message stamp (sim or wall ns) as a Foxglove timestamp.
fn stamp(ns: u64) -> foxglove::messages::Timestamp {
    foxglove::messages::Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}
