//! The tactile driver service: uSkin through the XELA server.
//!
//! A WebSocket client of the XELA server (`ws://127.0.0.1:5000` by default). Every server
//! version's message format is read (`blindswitch-xela`), the welcome skipped, and each
//! sensor's taxels placed in the 368-taxel layout by the mapping file. A `TactileFrame` goes
//! out on every 10 ms of the wall clock's grid, whatever the server's pace, so every 100 ms
//! policy tick has its frame; a patch is `fresh` when its counts changed since the last frame.
//!
//! Bad input never stops it: a non-JSON message, a sensor with the wrong taxel count, a sensor
//! missing or one the map does not know is logged (the first and then every 2^n-th time) and
//! counted in `tactile/status`. No message for `stale_ms` and the status says `STALE` (the
//! frames go on, with nothing fresh); a lost connection is retried with backoff.

use std::time::Duration;

use anyhow::Context;
use blindswitch_bus::{ClockMode, Node, RigProfile, Samples, Spread};
use blindswitch_calibration::{Calibration, CalibrationSettings};
use blindswitch_drivers::{DeviceError, RawTactile, TactileDevice, TactileDriver};
use blindswitch_schemas::keys::Topic;
use blindswitch_schemas::timing::FRAME_NS;
use blindswitch_schemas::{DeviceState, DeviceStatus, TactileFrame};
use blindswitch_xela::{Assembler, ServerMessage, TaxelMap};
use futures_util::StreamExt;
use serde::Deserialize;
use tokio_tungstenite::tungstenite::Message as WsMessage;
use tokio_util::sync::CancellationToken;

/// The service's name on the bus.
pub const SERVICE: &str = blindswitch_schemas::keys::services::TACTILE;

/// What this service is on the bus: its part of the graph `blindswitch graph` draws, and
/// what its certificate may do on a secured bus.
pub const SPEC: blindswitch_bus::ServiceSpec = blindswitch_bus::ServiceSpec {
    name: SERVICE,
    role: "the uSkin driver",
    publishes: &[Topic::TactileRaw, Topic::TactileStatus],
    needs: &[],
    takes: &[],
    serves: &[],
    asks: &[],
    may_ask: &[],
    tools_ask: &[],
    // One message loop: a XELA frame in, a `TactileFrame` out.
    workers: blindswitch_bus::cli::Workers::One,
    // On the loop's path.
    priority: blindswitch_bus::cli::Priority::Loop,
};

/// The `[tactile]` section of a rig profile.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TactileSettings {
    /// The XELA server's WebSocket.
    pub url: String,
    /// The taxel map file; empty for the built-in one (one 368-taxel Allegro sensor).
    pub map: String,
    /// No message for this long and the data are stale, in milliseconds.
    pub stale_ms: u64,
}

impl Default for TactileSettings {
    fn default() -> Self {
        Self { url: "ws://127.0.0.1:5000".into(), map: String::new(), stale_ms: 100 }
    }
}

/// What a run of the tactile driver did.
#[derive(Debug, Clone, Default)]
pub struct TactileReport {
    /// Server messages taken.
    pub messages: u64,
    /// Messages or sensors dropped as malformed.
    pub dropped: u64,
    /// Frames published.
    pub frames: u64,
    /// Connections made.
    pub connections: u64,
    /// From the server's time stamp of the newest data to its frame on the bus, in ms.
    pub latency_ms: Spread,
}

/// Runs the tactile driver until `cancel` fires.
pub async fn run(
    node: Node,
    profile: &RigProfile,
    cancel: CancellationToken,
) -> anyhow::Result<TactileReport> {
    let settings: TactileSettings = profile.section(SERVICE)?;
    if profile.clock != ClockMode::Wall {
        anyhow::bail!(
            "rig profile {}: the tactile driver reads a real server, in wall time; set clock = \"wall\"",
            profile.origin
        );
    }
    // The skin's no-contact baselines are part of the rig: refuse to run without them, or on
    // ones read through another taxel map (every recording carries them).
    let calibration: CalibrationSettings = profile.section(blindswitch_calibration::SECTION)?;
    let (baseline, _, baseline_path) = Calibration::skin_of(&calibration, &profile.origin)?;
    baseline.check_map(&baseline_path, &settings.map)?;
    let map = taxel_map(&settings)?;
    let uncovered = map.uncovered_patches();
    if !uncovered.is_empty() {
        tracing::warn!(?uncovered, "the taxel map leaves patches without a sensor: they are never fresh");
    }
    let frames_out = node.publisher::<TactileFrame>(Topic::TactileRaw).await?;
    let status_out = node.publisher::<DeviceStatus>(Topic::TactileStatus).await?;
    let mut driver = Driver {
        skin: XelaSkin { assembler: Assembler::new(map), grid_ns: 0 },
        reader: TactileDriver::new(),
        status: DeviceStatus {
            state: DeviceState::Starting,
            detail: format!("connecting to {}", settings.url),
            ..Default::default()
        },
        report: TactileReport::default(),
        latency: Samples::default(),
        newest_server_ns: None,
        last_message: None,
        stale: std::time::Duration::from_millis(settings.stale_ms),
        next_status_ns: 0,
    };
    let mut backoff = Duration::from_millis(200);
    // Frames on the 10 ms grid, one for every grid stamp (a late tick is caught up, not skipped).
    let first_grid = (blindswitch_bus::wall_ns() / FRAME_NS + 1) * FRAME_NS;
    let mut grid_ns = first_grid;
    let mut ticks = tokio::time::interval_at(
        tokio::time::Instant::from_std(blindswitch_bus::clock::wall_instant())
            + Duration::from_nanos(first_grid.saturating_sub(blindswitch_bus::wall_ns())),
        Duration::from_nanos(FRAME_NS),
    );
    ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    'connect: while !cancel.is_cancelled() {
        let connect = tokio::time::timeout(
            Duration::from_secs(2),
            tokio_tungstenite::connect_async(settings.url.as_str()),
        );
        let socket = tokio::select! {
            r = connect => r,
            _ = cancel.cancelled() => break,
        };
        let mut socket = match socket {
            Ok(Ok((socket, _))) => socket,
            Ok(Err(e)) => {
                driver
                    .trouble(
                        &status_out,
                        DeviceState::Fault,
                        format!(
                            "cannot reach the XELA server at {}: {e}; retrying in {} ms",
                            settings.url,
                            backoff.as_millis()
                        ),
                    )
                    .await?;
                wait(&cancel, backoff).await;
                backoff = (backoff * 2).min(Duration::from_secs(5));
                continue;
            }
            Err(_) => {
                driver
                    .trouble(
                        &status_out,
                        DeviceState::Fault,
                        format!("the XELA server at {} did not answer in 2 s; retrying", settings.url),
                    )
                    .await?;
                continue;
            }
        };
        backoff = Duration::from_millis(200);
        driver.report.connections += 1;
        tracing::info!(url = %settings.url, "connected to the XELA server");
        loop {
            tokio::select! {
                message = socket.next() => match message {
                    Some(Ok(WsMessage::Text(text))) => driver.take(text.as_str()),
                    Some(Ok(WsMessage::Close(_))) | None => {
                        driver.trouble(&status_out, DeviceState::Stale, format!("the XELA server at {} closed the connection; reconnecting", settings.url)).await?;
                        continue 'connect;
                    }
                    Some(Ok(_)) => {}
                    Some(Err(e)) => {
                        driver.trouble(&status_out, DeviceState::Stale, format!("the XELA server connection failed: {e}; reconnecting")).await?;
                        continue 'connect;
                    }
                },
                _ = ticks.tick() => {
                    driver.publish(grid_ns, &frames_out, &status_out).await?;
                    grid_ns += FRAME_NS;
                }
                _ = cancel.cancelled() => break 'connect,
            }
        }
    }
    driver.report.latency_ms = driver.latency.spread();
    let report = driver.report;
    tracing::info!(?report, "tactile driver stopped");
    node.close().await;
    Ok(report)
}

async fn wait(cancel: &CancellationToken, d: Duration) {
    tokio::select! {
        _ = tokio::time::sleep(d) => {}
        _ = cancel.cancelled() => {}
    }
}

/// The skin as the XELA server shows it, sampled on the frame grid: the same
/// [`TactileDevice`] the simulated skin is, so the same [`TactileDriver`] makes the frames of
/// both rigs.
struct XelaSkin {
    assembler: Assembler,
    /// The grid stamp of the next frame.
    grid_ns: u64,
}

impl TactileDevice for XelaSkin {
    fn read_frame(&mut self) -> Result<RawTactile, DeviceError> {
        // The newest counts of every sensor; a patch is fresh when they changed since the
        // last frame. Never fails: a server gone quiet shows as STALE in the status.
        let (raw, fresh) = self.assembler.frame();
        Ok(RawTactile { stamp_ns: self.grid_ns, raw, fresh })
    }
}

struct Driver {
    skin: XelaSkin,
    reader: TactileDriver,
    status: DeviceStatus,
    report: TactileReport,
    latency: Samples,
    /// Server time of the newest data, in Unix nanoseconds.
    newest_server_ns: Option<u64>,
    last_message: Option<std::time::Instant>,
    stale: Duration,
    next_status_ns: u64,
}

impl Driver {
    fn drop_one(&mut self, what: std::fmt::Arguments<'_>) {
        self.report.dropped += 1;
        if self.report.dropped.is_power_of_two() {
            tracing::warn!(dropped = self.report.dropped, "{what}");
        }
    }

    fn take(&mut self, text: &str) {
        match blindswitch_xela::parse(text) {
            Ok(ServerMessage::Welcome) => {}
            Ok(ServerMessage::Data { time_s, sensors, .. }) => {
                let mapped = self.skin.assembler.take(&sensors);
                if !mapped.is_clean() {
                    self.drop_one(format_args!(
                        "XELA message: sensors missing {:?}, unknown {:?}, of the wrong size or model {:?}",
                        mapped.missing, mapped.unknown, mapped.mismatched
                    ));
                }
                self.report.messages += 1;
                self.newest_server_ns = Some((time_s * 1e9) as u64);
                self.last_message = Some(blindswitch_bus::clock::wall_instant());
            }
            Err(e) => self.drop_one(format_args!("dropped a XELA message: {e}")),
        }
    }

    async fn trouble(
        &mut self,
        status_out: &blindswitch_bus::Publisher<DeviceStatus>,
        state: DeviceState,
        detail: String,
    ) -> anyhow::Result<()> {
        if self.status.state != state || self.status.detail != detail {
            tracing::warn!("{detail}");
        }
        self.status.state = state;
        self.status.detail = detail;
        status_out.publish(blindswitch_bus::wall_ns(), &mut self.status).await?;
        Ok(())
    }

    /// The status from the age at `now` of the newest server message, `last`: STALE past
    /// `stale_ms` (the frames keep coming, with the old counts, so the supervisor sees why),
    /// OK once messages come again. True when the state changed.
    fn age_status(&mut self, last: std::time::Instant, now: std::time::Instant) -> bool {
        let state = if now.saturating_duration_since(last) > self.stale {
            DeviceState::Stale
        } else {
            DeviceState::Ok
        };
        let changed = state != self.status.state;
        if changed && state == DeviceState::Stale {
            self.status.detail =
                format!("no XELA message for {} ms: the skin's data are stale", self.stale.as_millis());
            tracing::error!("{}", self.status.detail);
        }
        self.status.state = state;
        self.status.readings = self.report.messages;
        self.status.dropped = self.report.dropped;
        changed
    }

    async fn publish(
        &mut self,
        grid_ns: u64,
        frames_out: &blindswitch_bus::Publisher<TactileFrame>,
        status_out: &blindswitch_bus::Publisher<DeviceStatus>,
    ) -> anyhow::Result<()> {
        let Some(last) = self.last_message else { return Ok(()) };
        self.skin.grid_ns = grid_ns;
        let mut frame = self.reader.read(&mut self.skin)?;
        frames_out.publish(grid_ns, &mut frame).await?;
        self.report.frames += 1;
        let now = blindswitch_bus::wall_ns();
        if let Some(server_ns) = self.newest_server_ns {
            self.latency.push(now.saturating_sub(server_ns) as f64 * 1e-6);
        }
        let changed = self.age_status(last, blindswitch_bus::clock::wall_instant());
        if changed || now >= self.next_status_ns {
            self.next_status_ns = now + 1_000_000_000;
            if self.status.state == DeviceState::Ok {
                let l = self.latency.spread();
                self.status.detail = format!(
                    "{} messages, {} frames; server to bus median {:.2} ms, p99 {:.2} ms{}",
                    self.report.messages,
                    self.report.frames,
                    l.median,
                    l.p99,
                    if self.skin.assembler.complete() { "" } else { "; some patches not reported yet" }
                );
            }
            status_out.publish(now, &mut self.status).await?;
        }
        Ok(())
    }
}

/// The taxel map `[tactile] map` names, or the built-in one.
fn taxel_map(settings: &TactileSettings) -> anyhow::Result<TaxelMap> {
    Ok(match settings.map.is_empty() {
        true => TaxelMap::embedded()?,
        false => TaxelMap::load(std::path::Path::new(&settings.map)).context("[tactile] map")?,
    })
}

/// Reads the XELA server of a rig's `[tactile]` section for `seconds` through the rig's taxel
/// map and returns each value's mean and spread: the skin's no-contact baselines (the hand
/// open, nothing touching the skin). Refuses a server that never reported every patch.
pub async fn record_baseline(
    profile: &RigProfile,
    seconds: f64,
) -> anyhow::Result<blindswitch_calibration::SkinBaseline> {
    use blindswitch_schemas::layout::TACTILE_VALUES;
    let settings: TactileSettings = profile.section(SERVICE)?;
    let mut skin = Assembler::new(taxel_map(&settings)?);
    let (mut socket, _) =
        tokio::time::timeout(Duration::from_secs(5), tokio_tungstenite::connect_async(settings.url.as_str()))
            .await
            .with_context(|| format!("the XELA server at {} did not answer in 5 s", settings.url))?
            .with_context(|| format!("cannot reach the XELA server at {}", settings.url))?;
    let mut sum = vec![0.0f64; TACTILE_VALUES];
    let mut sum_sq = vec![0.0f64; TACTILE_VALUES];
    let mut frames = 0u32;
    let end = tokio::time::Instant::from_std(blindswitch_bus::clock::wall_instant())
        + Duration::from_secs_f64(seconds.max(0.1));
    loop {
        let message = tokio::select! {
            m = socket.next() => m,
            _ = tokio::time::sleep_until(end) => break,
        };
        let text = match message {
            Some(Ok(WsMessage::Text(text))) => text,
            Some(Ok(_)) => continue,
            Some(Err(e)) => anyhow::bail!("the XELA server connection failed: {e}"),
            None => anyhow::bail!("the XELA server at {} closed the connection", settings.url),
        };
        let Ok(ServerMessage::Data { sensors, .. }) = blindswitch_xela::parse(text.as_str()) else {
            continue;
        };
        skin.take(&sensors);
        if !skin.complete() {
            continue;
        }
        let (raw, _) = skin.frame();
        for (i, v) in raw.iter().enumerate() {
            let v = f64::from(*v);
            sum[i] += v;
            sum_sq[i] += v * v;
        }
        frames += 1;
    }
    if frames == 0 {
        anyhow::bail!(
            "the XELA server at {} reported no complete skin in {seconds} s: is every sensor connected?",
            settings.url
        );
    }
    let n = f64::from(frames);
    let mean_counts: Vec<f64> = sum.iter().map(|s| s / n).collect();
    let std_counts =
        sum_sq.iter().zip(&mean_counts).map(|(sq, m)| (sq / n - m * m).max(0.0).sqrt()).collect();
    Ok(blindswitch_calibration::SkinBaseline {
        format: blindswitch_calibration::SkinBaseline::FORMAT.into(),
        rig: profile.rig.to_string(),
        url: settings.url,
        map: settings.map,
        recorded_unix_s: blindswitch_bus::wall_ns() as f64 * 1e-9,
        frames,
        mean_counts,
        std_counts,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use blindswitch_xela::{encode, Format, SensorReading};

    fn driver(map: TaxelMap) -> Driver {
        Driver {
            skin: XelaSkin { assembler: Assembler::new(map), grid_ns: 0 },
            reader: TactileDriver::new(),
            status: DeviceStatus::default(),
            report: TactileReport::default(),
            latency: Samples::default(),
            newest_server_ns: None,
            last_message: None,
            stale: Duration::from_millis(500),
            next_status_ns: 0,
        }
    }

    /// One reading per sensor of `map`, every count `count`.
    fn readings(map: &TaxelMap, count: u16) -> Vec<SensorReading> {
        map.sensor
            .iter()
            .map(|s| SensorReading {
                id: s.id.clone(),
                model: s.model.clone().unwrap_or_else(|| blindswitch_xela::ALLEGRO_MODEL.to_owned()),
                taxels: s.taxels,
                values: vec![count; 3 * s.taxels],
            })
            .collect()
    }

    #[test]
    fn bad_server_messages_are_counted_and_skipped_and_the_next_good_one_is_taken() {
        let map = TaxelMap::embedded().unwrap();
        let mut d = driver(map.clone());
        let good = readings(&map, 1234);
        d.take(&blindswitch_xela::welcome());
        d.take("not json at all {");
        d.take(r#"{"message": 1, "time": 1.0, "1": {"data": "zz"}}"#);
        let mut short = good.clone();
        short[0].values.truncate(6);
        short[0].taxels = 2;
        d.take(&encode(2, 2.0, &short, Format::Integers));
        assert_eq!(d.report.dropped, 3, "the non-JSON text, the bad hex and the short sensor");
        assert!(d.last_message.is_some(), "a message with a bad sensor still shows the server alive");
        d.take(&encode(3, 3.0, &good, Format::Hex));
        assert_eq!(d.report.dropped, 3);
        d.skin.grid_ns = 7_000_000_000;
        let frame = d.reader.read(&mut d.skin).expect("the XELA skin always has a frame");
        let (raw, fresh) = (frame.raw, frame.fresh);
        assert_eq!((frame.stamp_ns, d.reader.frames()), (7_000_000_000, 1), "stamped on the grid");
        assert!(raw.iter().all(|&c| c == 1234), "the good message's counts are the frame's");
        assert!(fresh.iter().all(|&f| f));
        assert_eq!(d.newest_server_ns, Some(3_000_000_000));
    }

    #[test]
    fn a_server_that_goes_quiet_for_stale_ms_makes_the_skin_stale_until_it_speaks_again() {
        let map = TaxelMap::embedded().unwrap();
        let mut d = driver(map.clone());
        d.status.state = DeviceState::Ok;
        d.take(&encode(1, 1.0, &readings(&map, 900), Format::Hex));
        let last = d.last_message.expect("a data message marks the server alive");
        let ms = |n| last + Duration::from_millis(n);
        assert!(!d.age_status(last, ms(499)), "younger than stale_ms (500): still OK");
        assert_eq!(d.status.state, DeviceState::Ok);
        assert!(d.age_status(last, ms(501)), "older: the state changes");
        assert_eq!(d.status.state, DeviceState::Stale);
        assert_eq!(d.status.detail, "no XELA message for 500 ms: the skin's data are stale");
        assert_eq!(d.status.readings, 1);
        assert!(!d.age_status(last, ms(5000)), "STALE is said once, not at every frame");
        d.take(&encode(2, 6.0, &readings(&map, 901), Format::Hex));
        let again = d.last_message.expect("alive again");
        assert!(d.age_status(again, again), "a new message makes it OK again");
        assert_eq!((d.status.state, d.status.readings), (DeviceState::Ok, 2));
    }
}
