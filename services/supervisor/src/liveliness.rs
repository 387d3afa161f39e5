//! Whether a service is on the bus, from its liveliness token. The flag is set and cleared by
//! Zenoh's liveliness events (with history, so a token declared before the watch counts), not
//! by polling, so a busy machine cannot make a live service look dead.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use blindswitch_bus::Node;
use blindswitch_schemas::keys::{RigId, ServiceName};

/// A watch on one service's liveliness token.
pub struct Liveliness {
    alive: Arc<AtomicBool>,
    _watch: zenoh::pubsub::Subscriber<()>,
}

impl Liveliness {
    /// Watches `service` on this node's rig.
    pub async fn watch(node: &Node, service: &str) -> anyhow::Result<Self> {
        Self::watch_on(node.session(), node.rig(), service).await
    }

    /// Watches `service` of `rig` from any session (a tool's, e.g. `eval --external`).
    pub async fn watch_on(session: &zenoh::Session, rig: &RigId, service: &str) -> anyhow::Result<Self> {
        let key = rig.alive_key(&ServiceName::new(service)?);
        let alive = Arc::new(AtomicBool::new(false));
        let flag = alive.clone();
        let watch = session
            .liveliness()
            .declare_subscriber(key.clone())
            .history(true)
            .callback(move |sample| {
                flag.store(sample.kind() == zenoh::sample::SampleKind::Put, Ordering::Release);
            })
            .await
            .map_err(|e| anyhow::anyhow!("watch {key}: {e}"))?;
        Ok(Self { alive, _watch: watch })
    }

    /// True while the service's token is on the bus.
    pub fn alive(&self) -> bool {
        self.alive.load(Ordering::Acquire)
    }
}
