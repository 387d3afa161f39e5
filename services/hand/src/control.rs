//! The control thread: the hand's position stream in, the PD law, torque frames out.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Receiver;
use std::time::Duration;

use blindswitch_allegro_can::{AllegroHand, HandError, StartConfig};
use blindswitch_bus::{Samples, Spread};
use blindswitch_calibration::JointZeros;
use blindswitch_can::BusSpec;
use blindswitch_drivers::{DeviceError, HandDevice, HandDriver, HandDriverConfig, HandOutput, JointReading};
use blindswitch_schemas::layout::JOINTS;
use blindswitch_schemas::HandCommand;
use tokio::sync::mpsc::Sender;

use crate::HandSettings;

/// How long the driver waits for the first position frames after start-up.
const FIRST_POSITIONS: Duration = Duration::from_secs(1);

/// What the control thread tells the service.
#[derive(Debug, Clone)]
#[allow(
    clippy::large_enum_variant,
    reason = "Output is the common event, 333 a second; boxing it would allocate every cycle to shrink the rare ones"
)]
pub enum LoopEvent {
    /// The hand is up; what it said about itself.
    Started {
        /// Versions, handedness, serial.
        detail: String,
    },
    /// One control cycle.
    Output {
        /// Positions read, velocities, torques sent.
        output: HandOutput,
        /// Position sets received so far.
        readings: u64,
        /// Frames dropped so far.
        dropped: u64,
    },
    /// The position stream stopped: torques are zero.
    Stale {
        /// What happened.
        detail: String,
    },
    /// The loop's timing, once a second.
    Figures {
        /// The figures, as text.
        detail: String,
    },
    /// The hand or its bus failed; the loop has stopped.
    Failed {
        /// What happened.
        detail: String,
    },
}

/// The control loop's timing: the period between position sets, and the processing time from
/// a set complete to its torque frames sent.
#[derive(Debug, Clone, Default)]
pub struct LoopStats {
    /// Control cycles run.
    pub cycles: u64,
    /// Period between complete position sets, in microseconds.
    pub period_us: Spread,
    /// Positions in to torques out, in microseconds.
    pub processing_us: Spread,
    /// Times the position stream went silent for longer than the timeout.
    pub stalls: u64,
}

impl std::fmt::Display for LoopStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} cycles; period median {:.0} us, p99 {:.0} us; positions in -> torques out median {:.0} us, p99 {:.0} us; {} stalls",
            self.cycles,
            self.period_us.median,
            self.period_us.p99,
            self.processing_us.median,
            self.processing_us.p99,
            self.stalls
        )
    }
}

/// The hand as the driver law sees it for one cycle: the positions just read, torques to CAN.
struct CanCycle<'a> {
    hand: &'a mut AllegroHand,
    zeros: &'a JointZeros,
    reading: JointReading,
}

impl HandDevice for CanCycle<'_> {
    fn read_joints(&mut self) -> Result<JointReading, DeviceError> {
        Ok(self.reading)
    }

    fn write_torques(&mut self, torque: &[f64; JOINTS]) -> Result<(), DeviceError> {
        let torque: [f64; JOINTS] = std::array::from_fn(|j| self.zeros.motor_torque(j, torque[j]));
        self.hand
            .send_torques(&torque)
            .map_err(|e| DeviceError::Io { device: "allegro".into(), reason: e.to_string() })
    }
}

/// Runs the loop until `stop` is set or the hand fails; returns its figures.
pub(crate) fn run(
    spec: &BusSpec,
    settings: &HandSettings,
    zeros: &JointZeros,
    commands: &Receiver<HandCommand>,
    events: &Sender<LoopEvent>,
    stop: &AtomicBool,
) -> LoopStats {
    let mut stats = LoopStats::default();
    let result = drive(spec, settings, zeros, commands, events, stop, &mut stats);
    if let Err(e) = result {
        let _ = events.blocking_send(LoopEvent::Failed { detail: format!("hand driver stopped: {e:#}") });
    }
    stats
}

fn drive(
    spec: &BusSpec,
    settings: &HandSettings,
    zeros: &JointZeros,
    commands: &Receiver<HandCommand>,
    events: &Sender<LoopEvent>,
    stop: &AtomicBool,
    stats: &mut LoopStats,
) -> anyhow::Result<()> {
    let config = StartConfig {
        device: settings.device,
        position_period_ms: settings.position_period_ms,
        reply_timeout: Duration::from_millis(settings.reply_timeout_ms),
    };
    // A hand that does not answer may not be powered yet: say so and ask again, with backoff.
    let mut backoff = Duration::from_millis(200);
    let mut hand = loop {
        let bus = blindswitch_can::open(spec)?;
        match AllegroHand::start(bus, config) {
            Ok(hand) => break hand,
            Err(e @ HandError::NoReply { .. }) => {
                let detail = format!("{e}; asking again in {} ms", backoff.as_millis());
                tracing::warn!("{detail}");
                let _ = events.try_send(LoopEvent::Stale { detail });
                // In short naps, so a shutdown does not wait out a long backoff.
                for _ in 0..backoff.as_millis() / 50 {
                    if stop.load(Ordering::Relaxed) {
                        return Ok(());
                    }
                    std::thread::sleep(Duration::from_millis(50));
                }
                backoff = (backoff * 2).min(Duration::from_secs(5));
            }
            Err(e) => return Err(e.into()),
        }
    };
    // Zeros made for another hand would read every joint wrong: stop before the first torque.
    if let Err(e) = zeros.check_serial(hand.serial().unwrap_or("?")) {
        let _ = hand.stop();
        return Err(e.into());
    }
    let info = hand.info();
    let detail = format!(
        "Allegro v4 on {spec}: serial {}, {}",
        hand.serial().unwrap_or("?"),
        info.map(|i| format!(
            "hardware {:#06x}, firmware {:#06x}, {:?} hand, {} degC{}",
            i.hardware_version,
            i.firmware_version,
            i.handedness,
            i.temperature_c,
            if i.faults().is_empty() {
                String::new()
            } else {
                format!(", FAULTS: {}", i.faults().join(", "))
            }
        ))
        .unwrap_or_default()
    );
    tracing::info!("{detail}");
    let _ = events.try_send(LoopEvent::Started { detail });

    let mut driver = HandDriver::new(HandDriverConfig {
        interpolation_ns: settings.interpolation_ms * 1_000_000,
        command_timeout_ns: settings.command_timeout_ms * 1_000_000,
        position_filter: settings.position_filter,
    });
    let timeout = Duration::from_millis(settings.position_timeout_ms);
    let (mut periods, mut processing) = (Samples::default(), Samples::default());
    let mut last_set: Option<std::time::Instant> = None;
    let mut stale = false;
    let mut first = true;
    let mut next_figures = blindswitch_bus::clock::wall_instant() + Duration::from_secs(1);
    let mut drive_loop = || -> anyhow::Result<()> {
        while !stop.load(Ordering::Relaxed) {
            let wait = if first { FIRST_POSITIONS.max(timeout) } else { timeout };
            let Some(positions) = hand.next_positions(wait)? else {
                if !stale {
                    stale = true;
                    stats.stalls += 1;
                    hand.send_torques(&[0.0; JOINTS])?;
                    // When the stream comes back the driver starts afresh: it holds where it finds
                    // the hand rather than resuming an interpolation from before the gap.
                    driver.reset();
                    let detail = format!(
                        "no position frames from the hand on {spec} for {} ms: torques set to zero",
                        settings.position_timeout_ms
                    );
                    tracing::error!("{detail}");
                    let _ = events.try_send(LoopEvent::Stale { detail });
                }
                continue;
            };
            let arrived = blindswitch_bus::clock::wall_instant();
            let now_ns = blindswitch_bus::wall_ns();
            first = false;
            stale = false;
            while let Ok(command) = commands.try_recv() {
                driver.command(&command, now_ns);
            }
            let position_rad = std::array::from_fn(|j| zeros.angle_rad(j, positions[j]));
            let mut cycle =
                CanCycle { hand: &mut hand, zeros, reading: JointReading { stamp_ns: now_ns, position_rad } };
            let output = driver.tick(&mut cycle)?;
            let done = blindswitch_bus::clock::wall_instant();
            processing.push((done - arrived).as_secs_f64() * 1e6);
            if let Some(last) = last_set {
                periods.push(arrived.duration_since(last).as_secs_f64() * 1e6);
            }
            last_set = Some(arrived);
            stats.cycles += 1;
            let _ = events.try_send(LoopEvent::Output {
                output,
                readings: hand.cycles(),
                dropped: hand.dropped(),
            });
            if done >= next_figures {
                next_figures = done + Duration::from_secs(1);
                stats.period_us = periods.spread();
                stats.processing_us = processing.spread();
                let _ = events.try_send(LoopEvent::Figures { detail: stats.to_string() });
            }
        }
        Ok(())
    };
    let looped = drive_loop();
    stats.period_us = periods.spread();
    stats.processing_us = processing.spread();
    // Torques to zero and the stream stopped on every way out, a failed read or send too: a
    // hand must not keep the last torque it was given while nobody drives it.
    let stopped = hand.stop();
    looped?;
    stopped?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use blindswitch_allegro_can::Emulator;
    use blindswitch_can::{CanBus, Cannelloni};

    use super::*;

    /// The hand side: an emulated Allegro on cannelloni UDP, stepped every millisecond. While
    /// `muted` it takes and answers frames but streams no positions, as a hand whose position
    /// stream stopped. Each step leaves the torques it holds in `torques`.
    struct EmulatedHand {
        at: std::net::SocketAddr,
        positions: Arc<Mutex<[f64; JOINTS]>>,
        muted: Arc<AtomicBool>,
        torques: Arc<Mutex<[f64; JOINTS]>>,
        stop: Arc<AtomicBool>,
        thread: std::thread::JoinHandle<()>,
    }

    fn emulated_hand(start: [f64; JOINTS]) -> EmulatedHand {
        let mut bus = Cannelloni::listen("127.0.0.1:0".parse().unwrap()).unwrap();
        let at = bus.local_addr().unwrap();
        let positions = Arc::new(Mutex::new(start));
        let muted = Arc::new(AtomicBool::new(false));
        let torques = Arc::new(Mutex::new([0.0; JOINTS]));
        let stop = Arc::new(AtomicBool::new(false));
        let (p, m, t, s) = (positions.clone(), muted.clone(), torques.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let mut hand = Emulator::new(0);
            let mut now_ns = 0u64;
            while !s.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(1));
                now_ns += 1_000_000;
                while let Some(frame) = bus.recv(Duration::ZERO).unwrap() {
                    let replies = hand.on_frame(&frame, now_ns).unwrap();
                    bus.send_all(&replies).unwrap();
                }
                hand.set_positions(&p.lock().unwrap());
                if !m.load(Ordering::Relaxed) {
                    let frames = hand.stream(now_ns).unwrap();
                    bus.send_all(&frames).unwrap();
                }
                *t.lock().unwrap() = hand.torques();
            }
        });
        EmulatedHand { at, positions, muted, torques, stop, thread }
    }

    fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
        for _ in 0..400 {
            if done() {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        panic!("timed out waiting for {what}");
    }

    #[test]
    fn a_hand_whose_position_stream_stops_gets_zero_torque_and_then_holds_where_it_is_found() {
        // Inside every joint's range, also 0.1 rad lower (the thumb's base stops at 0.263 rad,
        // and a hold target is clamped to the range).
        let start: [f64; JOINTS] = std::array::from_fn(|j| 0.4 + 0.002 * j as f64);
        let hand = emulated_hand(start);
        let settings = HandSettings {
            bus: format!("cannelloni:{}", hand.at),
            command_timeout_ms: 60_000,
            interpolation_ms: 10,
            position_timeout_ms: 50,
            ..HandSettings::default()
        };
        let spec: BusSpec = settings.bus.parse().unwrap();
        let (command_tx, command_rx) = std::sync::mpsc::sync_channel(8);
        let (event_tx, mut events) = tokio::sync::mpsc::channel(4096);
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = stop.clone();
        let zeros = blindswitch_calibration::JointZeros::parse(
            "hand_info:\n serial: SIM00000\n",
            std::path::Path::new("zero.yaml"),
        )
        .unwrap();
        let driver =
            std::thread::spawn(move || run(&spec, &settings, &zeros, &command_rx, &event_tx, &stop2));
        let max_torque =
            |t: &Arc<Mutex<[f64; JOINTS]>>| t.lock().unwrap().iter().fold(0.0f64, |m, v| m.max(v.abs()));

        // Driven away from where the hand is: it pushes.
        command_tx
            .send(HandCommand {
                target_rad: std::array::from_fn(|j| start[j] + 0.3),
                effort: [0.05; JOINTS],
                ..HandCommand::default()
            })
            .unwrap();
        wait_for("torque toward the target", || max_torque(&hand.torques) > 0.05);

        // The stream stops: within the timeout the torques are zero and the service is told.
        hand.muted.store(true, Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(50 + 100));
        assert_eq!(*hand.torques.lock().unwrap(), [0.0; JOINTS], "torques zeroed while the stream is silent");
        let mut told = false;
        while let Ok(e) = events.try_recv() {
            told |= matches!(e, LoopEvent::Stale { ref detail } if detail.contains("torques set to zero"));
        }
        assert!(told, "the service hears that the stream stopped");

        // It comes back with the hand elsewhere (it sagged while unpowered): the driver holds
        // there, it does not resume pushing toward the old target.
        let sagged: [f64; JOINTS] = std::array::from_fn(|j| start[j] - 0.1);
        *hand.positions.lock().unwrap() = sagged;
        hand.muted.store(false, Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(100));
        let hold = max_torque(&hand.torques);
        assert!(
            // Two of the firmware's PWM counts, at 1200 counts a newton metre.
            hold <= 2.0 / 1200.0,
            "holding where it was found takes no torque, got {hold} N m: {:?}",
            hand.torques.lock().unwrap()
        );

        stop.store(true, Ordering::Relaxed);
        let stats = driver.join().unwrap();
        assert_eq!(stats.stalls, 1);
        std::thread::sleep(Duration::from_millis(20));
        assert_eq!(*hand.torques.lock().unwrap(), [0.0; JOINTS], "stopping the driver leaves no torque");
        hand.stop.store(true, Ordering::Relaxed);
        hand.thread.join().unwrap();
    }
}
