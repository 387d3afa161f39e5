//! The closed loop's latency as an observer on the bus sees it: for each tick, the wall time
//! from its tactile frame to its hand command. `eval` prints it after a run; `metrics` serves
//! it as a histogram.

use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use blindswitch_schemas::keys::Topic;
use blindswitch_schemas::AnyMessage;

/// Wall arrival times, at an observer, of each tick's tactile frame, policy output and command.
#[derive(Default)]
pub struct Latency {
    frames: HashMap<u64, Instant>,
    /// Ticks whose output came before their command.
    outputs: HashSet<u64>,
    /// Ticks whose command came before their output, and when.
    commands: HashMap<u64, Instant>,
    /// Tactile frame to hand command, per tick, in microseconds (the taker drains it).
    pub samples_us: Vec<f64>,
}

impl Latency {
    fn sample(&mut self, stamp: u64, command: Instant) {
        if let Some(frame) = self.frames.remove(&stamp) {
            self.samples_us.push(command.duration_since(frame).as_secs_f64() * 1e6);
        }
    }
}

/// Subscribes to the three topics a tick crosses (tactile frame, policy output, hand command)
/// and adds each tick's frame-to-command time to `latency`; the probes last as long as the
/// returned subscribers.
pub async fn latency_probes(
    session: &zenoh::Session,
    rig: &blindswitch_schemas::keys::RigId,
    latency: Arc<Mutex<Latency>>,
) -> Result<Vec<zenoh::pubsub::Subscriber<()>>, blindswitch_bus::BusError> {
    let mut subs = Vec::new();
    for topic in [Topic::TactileRaw, Topic::PolicyOutput, Topic::HandCommand] {
        let l = latency.clone();
        let sub = session
            .declare_subscriber(rig.topic_key(topic))
            .callback(move |s| {
                let now = blindswitch_bus::clock::wall_instant();
                let Ok(message) = AnyMessage::decode(topic.message_type().name, &s.payload().to_bytes())
                else {
                    return;
                };
                let stamp = message.stamp_ns();
                if stamp % blindswitch_schemas::timing::TICK_NS != 0 {
                    return;
                }
                let mut l = l.lock().unwrap_or_else(|e| e.into_inner());
                match topic {
                    Topic::TactileRaw => {
                        l.frames.insert(stamp, now);
                    }
                    // A tick counts when the policy stepped on it (its output, which the
                    // policy sends after the command, is there too; a hold has none).
                    Topic::PolicyOutput => match l.commands.remove(&stamp) {
                        Some(command) => l.sample(stamp, command),
                        None => {
                            l.outputs.insert(stamp);
                        }
                    },
                    _ => {
                        match l.outputs.remove(&stamp) {
                            true => l.sample(stamp, now),
                            false => {
                                l.commands.insert(stamp, now);
                            }
                        }
                        if l.frames.len() > 1000 || l.commands.len() > 1000 {
                            let recent = |k: &u64| *k + 10_000_000_000 > stamp;
                            l.frames.retain(|k, _| recent(k));
                            l.commands.retain(|k, _| recent(k));
                        }
                    }
                }
            })
            .await
            .map_err(|cause| blindswitch_bus::BusError::Zenoh {
                what: format!("subscribe to {}", topic.path()),
                cause,
            })?;
        subs.push(sub);
    }
    Ok(subs)
}
