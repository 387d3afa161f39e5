//! The hand driver service: an Allegro Hand v4 on CAN.
//!
//! The control loop runs on its own thread, paced by the hand's position stream (every 3 ms):
//! when a frame from each of the four fingers is in, the `HandDriver` of `blindswitch-drivers`
//! (the same interpolation, clamping, firmware PD law and hold watchdog the simulated hand
//! runs) computes the torques, and the four torque frames go out at once. The async side
//! forwards `HandCommand`s to it and publishes `HandState` at 100 Hz on the 10 ms grid of the
//! wall clock (so the 10 Hz policy ticks fall on stamps it can recognise), and `hand/status`
//! when the driver's state changes and once a second.
//!
//! A hand that does not answer at start-up (not powered yet, or the world that emulates it
//! still building) is asked again with backoff, with a `STALE` status saying so.
//!
//! A command with a NaN or infinite target is refused and counted, never clamped into a jump.
//!
//! Safety: no command for `command_timeout_ms` and the hand holds where it is; no position
//! frames for `position_timeout_ms` and the torques go to zero, with a `STALE` status on the
//! bus and an error in the log, until the stream comes back (the driver then holds where it
//! finds the hand, it never jumps to an old target). On shutdown the torques go to zero and the
//! position stream is stopped.

mod control;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use blindswitch_bus::{ClockMode, Node, RigProfile, Setting};
use blindswitch_calibration::{Calibration, CalibrationSettings};
use blindswitch_can::BusSpec;
use blindswitch_schemas::keys::Topic;
use blindswitch_schemas::timing::FRAME_NS;
use blindswitch_schemas::{DeviceState, DeviceStatus, HandCommand, HandState};
use serde::Deserialize;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

pub use control::{LoopEvent, LoopStats};

/// The service's name on the bus.
pub const SERVICE: &str = blindswitch_schemas::keys::services::HAND;

/// What this service is on the bus: its part of the graph `blindswitch graph` draws, and
/// what its certificate may do on a secured bus.
pub const SPEC: blindswitch_bus::ServiceSpec = blindswitch_bus::ServiceSpec {
    name: SERVICE,
    role: "the Allegro Hand driver",
    publishes: &[Topic::HandState, Topic::HandStatus],
    needs: &[Topic::HandCommand],
    takes: &[],
    serves: &[],
    asks: &[],
    may_ask: &[],
    tools_ask: &[],
    // One message loop: the hand's 333 Hz cycle and the tick's command.
    workers: blindswitch_bus::cli::Workers::One,
    // On the loop's path.
    priority: blindswitch_bus::cli::Priority::Loop,
};

/// The `[hand]` section of a rig profile.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandSettings {
    /// The CAN bus: `socketcan:can0` or `cannelloni:HOST:PORT[@LOCAL_HOST:LOCAL_PORT]`.
    pub bus: String,
    /// The hand's device id on the bus.
    pub device: u8,
    /// Period of the hand's position stream, in milliseconds.
    pub position_period_ms: u16,
    /// How long to wait for each answer at start-up, in milliseconds.
    pub reply_timeout_ms: u64,
    /// With no command for this long the hand holds where it is, in milliseconds.
    pub command_timeout_ms: u64,
    /// A new target is reached by linear interpolation over this long, in milliseconds.
    pub interpolation_ms: u64,
    /// With no position frames for this long the torques go to zero, in milliseconds.
    pub position_timeout_ms: u64,
    /// What the driver does to the positions it reads: "none", or "reference" (the reference
    /// ROS driver's low-pass, which its PD loop and published states use).
    pub position_filter: blindswitch_drivers::PositionFilter,
}

impl Default for HandSettings {
    fn default() -> Self {
        Self {
            bus: "socketcan:can0".into(),
            device: 0,
            position_period_ms: 3,
            reply_timeout_ms: 1000,
            command_timeout_ms: 300,
            interpolation_ms: 100,
            position_timeout_ms: 50,
            position_filter: blindswitch_drivers::PositionFilter::None,
        }
    }
}

impl HandSettings {
    /// The setting `bench hand` gives the driver it starts: the emulated hand's CAN bus.
    pub fn override_bus(spec: &str) -> Setting {
        Setting::new(SERVICE, "bus", spec)
    }
}

/// What a run of the hand driver did.
#[derive(Debug, Clone, Default)]
pub struct HandReport {
    /// The control loop's figures.
    pub stats: LoopStats,
    /// `HandState`s published.
    pub published: u64,
    /// Commands dropped because the control thread's queue was full.
    pub commands_dropped: u64,
    /// Commands refused because a target was NaN or infinite.
    pub commands_refused: u64,
}

/// Runs the hand driver until `cancel` fires (or the hand fails).
pub async fn run(node: Node, profile: &RigProfile, cancel: CancellationToken) -> anyhow::Result<HandReport> {
    let settings: HandSettings = profile.section(SERVICE)?;
    if profile.clock != ClockMode::Wall {
        anyhow::bail!(
            "rig profile {}: the hand driver runs on a real device, in wall time; set clock = \"wall\" (it is {:?})",
            profile.origin,
            profile.clock
        );
    }
    let spec: BusSpec = settings.bus.parse().context("[hand] bus")?;
    // A hand without its zeros reads every joint off by its offset: refuse before it moves.
    let calibration: CalibrationSettings = profile.section(blindswitch_calibration::SECTION)?;
    let zeros = Calibration::hand_of(&calibration, &profile.origin)?;
    let states = node.publisher::<HandState>(Topic::HandState).await?;
    let status_out = node.publisher::<DeviceStatus>(Topic::HandStatus).await?;
    let mut commands = node.subscribe_queue::<HandCommand>(Topic::HandCommand, 256).await?;

    let (command_tx, command_rx) = std::sync::mpsc::sync_channel::<HandCommand>(64);
    let (event_tx, mut events) = mpsc::channel::<LoopEvent>(1024);
    let stop = Arc::new(AtomicBool::new(false));
    let thread = {
        let stop = stop.clone();
        let settings = settings.clone();
        std::thread::Builder::new()
            .name("hand-control".into())
            .spawn(move || control::run(&spec, &settings, &zeros, &command_rx, &event_tx, &stop))
            .context("cannot start the hand's control thread")?
    };
    tracing::info!(bus = %settings.bus, "hand driver starting");

    let mut report = HandReport::default();
    let mut status = DeviceStatus {
        state: DeviceState::Starting,
        detail: format!("starting on {}", settings.bus),
        ..Default::default()
    };
    let mut next_grid_ns = 0u64;
    let mut next_status_ns = 0u64;
    let mut ended: Option<anyhow::Error> = None;
    // The status goes out once a second even while the hand sends nothing.
    let mut heartbeat = tokio::time::interval(Duration::from_secs(1));
    // Every way out of the loop, a bus error's `?` too, goes through the stop below: the
    // control thread zeroes the torques and stops the stream before the service returns.
    let looped: anyhow::Result<()> = async {
        loop {
            tokio::select! {
                _ = cancel.cancelled() => break,
                _ = heartbeat.tick() => {
                    let now = blindswitch_bus::wall_ns();
                    if now >= next_status_ns {
                        next_status_ns = now + 1_000_000_000;
                        status_out.publish(now, &mut status).await?;
                    }
                }
                command = commands.recv() => {
                    let command = command?;
                    // The clamp would turn an infinite target into a joint limit: on a real
                    // hand, a jump. (A non-finite effort is refused where the command decodes.)
                    if command.target_rad.iter().any(|v| !v.is_finite()) {
                        report.commands_refused += 1;
                        if report.commands_refused.is_power_of_two() {
                            tracing::warn!(refused = report.commands_refused, source = %command.source, "refused a command with a non-finite target");
                        }
                        continue;
                    }
                    if command_tx.try_send(command).is_err() {
                        report.commands_dropped += 1;
                    }
                }
                event = events.recv() => {
                    let Some(event) = event else { break };
                    let now = blindswitch_bus::wall_ns();
                    let changed = match event {
                        LoopEvent::Output { output, readings, dropped } => {
                            status.readings = readings;
                            status.dropped = dropped;
                            if output.stamp_ns >= next_grid_ns {
                                let grid = output.stamp_ns - output.stamp_ns % FRAME_NS;
                                next_grid_ns = grid + FRAME_NS;
                                states.publish(grid, &mut output.to_message()).await?;
                                report.published += 1;
                            }
                            let state = if output.holding { DeviceState::Holding } else { DeviceState::Ok };
                            set_state(&mut status, state, None)
                        }
                        LoopEvent::Started { detail } => set_state(&mut status, DeviceState::Ok, Some(detail)),
                        LoopEvent::Stale { detail } => {
                            set_state(&mut status, DeviceState::Stale, Some(detail))
                        }
                        LoopEvent::Failed { detail } => {
                            tracing::error!("{detail}");
                            set_state(&mut status, DeviceState::Fault, Some(detail.clone()));
                            status_out.publish(now, &mut status).await?;
                            ended = Some(anyhow::anyhow!(detail));
                            break;
                        }
                        LoopEvent::Figures { detail } => {
                            status.detail = detail;
                            false
                        }
                    };
                    if changed || now >= next_status_ns {
                        next_status_ns = now + 1_000_000_000;
                        status_out.publish(now, &mut status).await?;
                    }
                }
            }
        }
        Ok(())
    }
    .await;
    stop.store(true, Ordering::Relaxed);
    let stats = tokio::task::spawn_blocking(move || thread.join())
        .await
        .context("hand control thread")?
        .map_err(|_| anyhow::anyhow!("the hand's control thread panicked"))?;
    report.stats = stats;
    tracing::info!(stats = %report.stats, published = report.published, "hand driver stopped");
    node.close().await;
    looped?;
    match ended {
        Some(e) => Err(e),
        None => Ok(report),
    }
}

/// Sets the state (and detail); true when the state changed.
fn set_state(status: &mut DeviceStatus, state: DeviceState, detail: Option<String>) -> bool {
    let changed = status.state != state;
    status.state = state;
    if let Some(d) = detail {
        status.detail = d;
    } else if changed && state == DeviceState::Holding {
        status.detail = "no command within command_timeout_ms: holding where it is".into();
    }
    changed
}
