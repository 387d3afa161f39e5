//! The rig's device drivers, as their `DeviceStatus` says. A trial starts only once every
//! driver on the bus has its device running: a tactile driver still looking for its XELA
//! server (or a hand driver waiting for the hand's info) would otherwise give the policy no
//! skin, and the trial would be aborted as if the policy had died. A rig without drivers (the
//! simulated one, where the world publishes the readings) waits for nothing.

use std::sync::Arc;
use std::time::Duration;

use blindswitch_bus::presence::AliveWatch;
use blindswitch_bus::{Node, Subscriber};
use blindswitch_schemas::keys::{services, ServiceName, Topic};
use blindswitch_schemas::{DeviceState, DeviceStatus};
use tokio_util::sync::CancellationToken;

/// One driver: its name, its status topic, the states in which it is ready for a trial.
struct Driver {
    service: ServiceName,
    what: &'static str,
    status: Subscriber<DeviceStatus>,
    newest: Option<DeviceStatus>,
    ready: &'static [DeviceState],
}

/// The watch on the hand and tactile drivers.
pub(crate) struct Devices {
    alive: Arc<AliveWatch>,
    drivers: Vec<Driver>,
}

impl Devices {
    /// Watches the drivers of this node's rig, through the rig's liveliness watch `alive`.
    pub(crate) async fn watch(node: &Node, alive: Arc<AliveWatch>) -> anyhow::Result<Self> {
        let driver = |service: &str, what, status, ready| -> anyhow::Result<Driver> {
            Ok(Driver { service: ServiceName::new(service)?, what, status, newest: None, ready })
        };
        let drivers = vec![
            // Between trials no command comes, so a ready hand driver says Holding.
            driver(
                services::HAND,
                "the hand driver",
                node.subscribe_latest(Topic::HandStatus).await?,
                &[DeviceState::Ok, DeviceState::Holding],
            )?,
            driver(
                services::TACTILE,
                "the tactile driver",
                node.subscribe_latest(Topic::TactileStatus).await?,
                &[DeviceState::Ok],
            )?,
        ];
        Ok(Self { alive, drivers })
    }

    /// Why the rig is not ready for a trial now, or None if it is.
    pub(crate) fn not_ready(&mut self) -> Option<String> {
        for d in &mut self.drivers {
            while let Some(s) = d.status.try_recv() {
                d.newest = Some(s);
            }
            if !self.alive.is_alive(&d.service) {
                continue;
            }
            match &d.newest {
                None => return Some(format!("{} is on the bus but has not reported its device yet", d.what)),
                Some(s) if !d.ready.contains(&s.state) => {
                    return Some(format!("{} reports {:?}: {}", d.what, s.state, s.detail))
                }
                Some(_) => {}
            }
        }
        None
    }

    /// Waits until every driver on the bus has its device running, for at most `wait_s` of
    /// wall time; past it, says which driver is not and what it reports.
    pub(crate) async fn ready(&mut self, wait_s: f64, cancel: &CancellationToken) -> Result<(), String> {
        let waited = blindswitch_bus::clock::wall_instant();
        let mut said = false;
        loop {
            let Some(why) = self.not_ready() else { return Ok(()) };
            if waited.elapsed().as_secs_f64() > wait_s {
                return Err(format!("the rig was not ready after {wait_s} s: {why}"));
            }
            if !said {
                tracing::info!(%why, "waiting for the rig's devices before the trial");
                said = true;
            }
            tokio::select! {
                _ = tokio::time::sleep(Duration::from_millis(100)) => {}
                _ = cancel.cancelled() => return Err("the supervisor was stopped".into()),
            }
        }
    }
}
