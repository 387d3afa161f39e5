//! `foxglove`: the rig live in Foxglove, over its WebSocket protocol.

use anyhow::Context as _;
use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::{open_session, shutdown};
use blindswitch_schemas::keys::Topic;

/// Serve the rig live to Foxglove: every topic on the Foxglove WebSocket protocol
/// (ws://HOST:PORT, subprotocol `foxglove.sdk.v1`), each with its ROS 2 schema (`cdr` +
/// `ros2msg`, the `.msg` text the recorder writes into MCAP files) and its CDR bytes as they
/// arrive, so the recorded layout in dashboards/foxglove/ works live too. Read-only: it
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
