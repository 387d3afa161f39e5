//! Whether a service is on the bus, from its liveliness token. The flag is set and cleared by
//! Zenoh's liveliness events (with history, so a token declared before the watch counts), not
//! by polling, so a busy machine cannot make a live service look dead.

use std::sync::Arc;

use blindswitch_bus::presence::AliveWatch;
use blindswitch_bus::Node;
use blindswitch_schemas::keys::{RigId, ServiceName};

/// A watch on one service's liveliness token.
pub struct Liveliness {
    service: ServiceName,
    watch: Arc<AliveWatch>,
    /// When the token was first seen gone (for [`Liveliness::gone_for`]).
    gone_since: std::sync::Mutex<Option<std::time::Instant>>,
}

impl Liveliness {
    /// Watches `service` on this node's rig.
    pub async fn watch(node: &Node, service: &str) -> anyhow::Result<Self> {
        Self::watch_on(node.session(), node.rig(), service).await
    }

    /// Watches `service` of `rig` from any session (a tool's, e.g. `eval --external`).
    pub async fn watch_on(session: &zenoh::Session, rig: &RigId, service: &str) -> anyhow::Result<Self> {
        Self::of(Arc::new(AliveWatch::start(session, rig).await?), service)
    }

    /// Watches `service` through a rig-wide watch that others share (one Zenoh subscriber
    /// for every service a supervisor follows).
    pub fn of(watch: Arc<AliveWatch>, service: &str) -> anyhow::Result<Self> {
        Ok(Self { service: ServiceName::new(service)?, watch, gone_since: std::sync::Mutex::new(None) })
    }

    /// True while the service's token is on the bus.
    pub fn alive(&self) -> bool {
        self.watch.is_alive(&self.service)
    }

    /// True once the token has been gone, at every call since, for longer than `grace`. On
    /// the secured bus a live service's token was seen to drop out for a moment (a trial was
    /// aborted as "the encoder died" while the encoder ran on); a dead one stays gone.
    pub fn gone_for(&self, grace: std::time::Duration) -> bool {
        let mut since = self.gone_since.lock().unwrap_or_else(|e| e.into_inner());
        if self.alive() {
            *since = None;
            return false;
        }
        since.get_or_insert_with(blindswitch_bus::clock::wall_instant).elapsed() > grace
    }
}
