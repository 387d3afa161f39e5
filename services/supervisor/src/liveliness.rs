//! Whether a service is on the bus, from its liveliness token. The flag is set and cleared by
//! Zenoh's liveliness events (with history, so a token declared before the watch counts), not
//! by polling, so a busy machine cannot make a live service look dead.

use blindswitch_bus::services::AliveWatch;
use blindswitch_bus::Node;
use blindswitch_schemas::keys::{RigId, ServiceName};

/// A watch on one service's liveliness token.
pub struct Liveliness {
    service: ServiceName,
    watch: AliveWatch,
}

impl Liveliness {
    /// Watches `service` on this node's rig.
    pub async fn watch(node: &Node, service: &str) -> anyhow::Result<Self> {
        Self::watch_on(node.session(), node.rig(), service).await
    }

    /// Watches `service` of `rig` from any session (a tool's, e.g. `eval --external`).
    pub async fn watch_on(session: &zenoh::Session, rig: &RigId, service: &str) -> anyhow::Result<Self> {
        Ok(Self { service: ServiceName::new(service)?, watch: AliveWatch::start(session, rig).await? })
    }

    /// True while the service's token is on the bus.
    pub fn alive(&self) -> bool {
        self.watch.is_alive(&self.service)
    }
}
