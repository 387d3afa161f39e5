//! The world with emulated devices, in wall time: its MuJoCo hand behind an Allegro Hand v4
//! CAN interface (cannelloni over UDP), its skin behind a XELA server (WebSocket).
//!
//! Every 2 ms physics step it takes the frames the hand driver sent (system on, periods,
//! torques, requests) through [`blindswitch_allegro_can::Emulator`], streams the joint
//! positions when their period is up, and applies the torques the driver last sent, as the
//! motors would. Every 10 ms it publishes `world/state` as the sim rig does and sends the
//! skin's frame to the XELA server's clients, but publishes neither `hand/state` nor
//! `tactile/raw`: those are the drivers'. Its own truth of the joints goes out as
//! `world/hand`, to hold the driver's readings against. Stamps are the wall clock's (Unix
//! time), so the driver's stamps and the world's agree; resets land on the next 100 ms tick
//! (the world waits for the wall clock to catch up, so the driver sees a gap in the position
//! stream there, as it would if the hand were unplugged and plugged back in).

use std::time::Duration;

use anyhow::Context;
use blindswitch_allegro_can::Emulator;
use blindswitch_bus::{ClockMode, Node, RigProfile};
use blindswitch_can::{CanBus, Cannelloni};
use blindswitch_schemas::keys::Topic;
use blindswitch_schemas::layout::TAXELS;
use blindswitch_schemas::timing::FRAME_NS;
use blindswitch_schemas::{HandState, WorldState};
use blindswitch_sim::mjcf::TIMESTEP_S;
use blindswitch_xela::{Format, SensorReading, ALLEGRO_MODEL};
use tokio_util::sync::CancellationToken;

use crate::{apply_reset, publish_frame, serve_control, Outputs, Pace, Sim, WorldReport, WorldSettings};

/// Runs the world with its hand on emulated CAN and its skin behind an emulated XELA server
/// until `cancel` fires.
pub(crate) async fn run(
    node: Node,
    profile: &RigProfile,
    settings: &WorldSettings,
    cancel: CancellationToken,
) -> anyhow::Result<WorldReport> {
    if settings.pace != Pace::Wall || profile.clock != ClockMode::Wall {
        anyhow::bail!(
            "rig profile {}: [world] devices = \"emulated\" runs in wall time, as a real hand does: \
             set clock = \"wall\" and [world] pace = \"wall\"",
            profile.origin
        );
    }
    let listen = settings
        .can_listen
        .parse()
        .with_context(|| format!("[world] can_listen = {:?} is not HOST:PORT", settings.can_listen))?;
    let mut can = Cannelloni::listen(listen).context("the emulated hand's CAN port")?;
    let mut hand = Emulator::new(0);
    let catalog = blindswitch_sim::Catalog::of_rig(profile.catalog.as_deref())?;
    let (mut resets, serve) = serve_control(&node, &catalog, cancel.clone()).await?;
    let mut sim = Sim::new(settings, catalog).context("cannot build the world")?;
    let out =
        Outputs { hand: None, tactile: None, world: node.publisher::<WorldState>(Topic::WorldState).await? };
    let format = match settings.xela_format.as_str() {
        "1.7.6" => Format::Hex,
        "1.7.7" => Format::Integers,
        "1.8" | "1.8.0" | "1.8.0b" => Format::HexAndIntegers,
        other => anyhow::bail!("[world] xela_format = {other:?}: expected \"1.7.6\", \"1.7.7\" or \"1.8\""),
    };
    let xela = XelaServer::start(&settings.xela_listen, cancel.clone()).await?;
    let truth = node.publisher::<HandState>(Topic::WorldHand).await?;

    // Sim time 0 on the wall clock's next frame boundary.
    let wall = blindswitch_bus::wall_ns();
    sim.epoch_ns = (wall / FRAME_NS + 1) * FRAME_NS;
    sim.rig.prime().map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut report = WorldReport::default();
    // No commands come here (the hand driver takes them); the episode digests its states.
    let mut unused = super::Commanding::default();
    let mut previous = None;
    let mut seq = 0u64;
    let steps_per_frame = (FRAME_NS as f64 * 1e-9 / TIMESTEP_S).round() as u64;
    tracing::info!(object = %sim.request.object, %listen, "world is running; its hand is on emulated CAN");
    'run: while !cancel.is_cancelled() {
        while let Ok((request, reply)) = resets.try_recv() {
            apply_reset(&mut sim, request, reply, &mut report, &mut unused, &out).await?;
        }
        for _ in 0..steps_per_frame {
            let now = sim.now_ns();
            // Not before its time: the driver must see the hand move in real time.
            let wall = blindswitch_bus::wall_ns();
            if now > wall {
                tokio::select! {
                    _ = tokio::time::sleep(Duration::from_nanos(now - wall)) => {}
                    _ = cancel.cancelled() => break 'run,
                }
            }
            let world = sim.rig.world_mut();
            let read = world.read_positions();
            hand.serve(&mut can, now, &read)?;
            world.set_torques(&hand.torques());
            world.step();
        }
        publish_frame(&mut sim, &out, &mut unused).await?;
        let skin = sim.rig.read_skin()?;
        let sensor = SensorReading {
            id: "1".into(),
            model: ALLEGRO_MODEL.into(),
            taxels: TAXELS,
            values: skin.raw.to_vec(),
        };
        xela.send(blindswitch_xela::encode(seq, sim.now_ns() as f64 * 1e-9, &[sensor], format));
        seq += 1;
        let world = sim.rig.world();
        let position_rad = world.positions();
        let dt_s = FRAME_NS as f64 * 1e-9;
        let velocity_rad_s =
            std::array::from_fn(|j| previous.map_or(0.0, |p: [f64; 16]| (position_rad[j] - p[j]) / dt_s));
        previous = Some(position_rad);
        let mut state =
            HandState { position_rad, velocity_rad_s, torque: world.torques(), ..Default::default() };
        truth.publish(sim.now_ns(), &mut state).await?;
    }
    serve.abort();
    report.sim_ns = sim.rig.time_ns();
    tracing::info!(
        ?report,
        refused = hand.refused(),
        malformed = can.malformed(),
        xela_clients = xela.clients(),
        "world stopped"
    );
    node.close().await;
    Ok(report)
}

/// The emulated XELA server: a WebSocket listener that sends every client the welcome, then
/// each frame of the skin as the server does (about 100 Hz).
struct XelaServer {
    frames: tokio::sync::broadcast::Sender<std::sync::Arc<str>>,
    clients: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

impl XelaServer {
    async fn start(listen: &str, cancel: CancellationToken) -> anyhow::Result<Self> {
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .with_context(|| format!("[world] xela_listen = {listen:?}: cannot listen there"))?;
        // A client more than a second behind loses frames (counted by its lag), never the world.
        let (frames, _) = tokio::sync::broadcast::channel::<std::sync::Arc<str>>(100);
        let clients = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let (tx, count) = (frames.clone(), clients.clone());
        tokio::spawn(async move {
            loop {
                let accepted = tokio::select! {
                    a = listener.accept() => a,
                    _ = cancel.cancelled() => return,
                };
                let Ok((stream, peer)) = accepted else { continue };
                count.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let rx = tx.subscribe();
                tokio::spawn(serve_client(stream, peer, rx, cancel.clone()));
            }
        });
        tracing::info!(%listen, "emulated XELA server listening");
        Ok(Self { frames, clients })
    }

    fn send(&self, message: String) {
        // No client yet is fine: a real server streams whether anyone listens or not.
        let _ = self.frames.send(message.into());
    }

    fn clients(&self) -> u64 {
        self.clients.load(std::sync::atomic::Ordering::Relaxed)
    }
}

async fn serve_client(
    stream: tokio::net::TcpStream,
    peer: std::net::SocketAddr,
    mut frames: tokio::sync::broadcast::Receiver<std::sync::Arc<str>>,
    cancel: CancellationToken,
) {
    use futures_util::SinkExt;
    use tokio_tungstenite::tungstenite::Message;
    let Ok(mut socket) = tokio_tungstenite::accept_async(stream).await else {
        tracing::warn!(%peer, "a XELA client failed the WebSocket handshake");
        return;
    };
    if socket.send(Message::text(blindswitch_xela::welcome())).await.is_err() {
        return;
    }
    loop {
        let frame = tokio::select! {
            f = frames.recv() => f,
            _ = cancel.cancelled() => return,
        };
        match frame {
            Ok(text) => {
                if socket.send(Message::text(text.as_ref())).await.is_err() {
                    tracing::info!(%peer, "a XELA client left");
                    return;
                }
            }
            Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                tracing::warn!(%peer, skipped = n, "a XELA client fell behind");
            }
            Err(tokio::sync::broadcast::error::RecvError::Closed) => return,
        }
    }
}
