//! Looking at the services of a rig from outside: who is alive, and their counters.

use std::time::Duration;

use blindswitch_schemas::keys::{RigId, ServiceName};
use zenoh::Session;

use crate::counters::CounterSnapshot;
use crate::error::BusError;

/// The services of `rig` whose liveliness tokens are alive now, sorted by name.
pub async fn alive(session: &Session, rig: &RigId, timeout: Duration) -> Result<Vec<ServiceName>, BusError> {
    let replies = session
        .liveliness()
        .get(rig.alive_selector())
        .timeout(timeout)
        .await
        .map_err(BusError::zenoh(format!("ask which services of {rig} are alive")))?;
    let mut names = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            if let Some(name) = rig.service_of_alive_key(sample.key_expr().as_str()) {
                names.push(name);
            }
        }
    }
    names.sort();
    names.dedup();
    Ok(names)
}

/// The counters of one service, or `None` if it did not answer within `timeout`.
pub async fn stats(
    session: &Session,
    rig: &RigId,
    service: &ServiceName,
    timeout: Duration,
) -> Result<Option<CounterSnapshot>, BusError> {
    let key = rig.stats_key(service);
    let replies =
        session.get(key.clone()).timeout(timeout).await.map_err(BusError::zenoh(format!("query {key}")))?;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            let bytes = sample.payload().to_bytes();
            if let Ok(snapshot) = serde_json::from_slice::<CounterSnapshot>(&bytes) {
                return Ok(Some(snapshot));
            }
        }
    }
    Ok(None)
}

/// The services of one rig that are on the bus, kept current by Zenoh's liveliness events
/// (with history, so a token declared before the watch counts). Events, not polling: a busy
/// machine cannot make a live service look dead, and a service that leaves (or whose lease
/// runs out behind a broken link) is seen gone at once.
pub struct AliveWatch {
    alive: tokio::sync::watch::Receiver<std::collections::BTreeSet<ServiceName>>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl AliveWatch {
    /// Watches every service of `rig`.
    pub async fn start(session: &Session, rig: &RigId) -> Result<Self, BusError> {
        let (tx, alive) = tokio::sync::watch::channel(std::collections::BTreeSet::new());
        let of = rig.clone();
        let subscriber = session
            .liveliness()
            .declare_subscriber(rig.alive_selector())
            .history(true)
            .callback(move |sample| {
                let Some(name) = of.service_of_alive_key(sample.key_expr().as_str()) else { return };
                let put = sample.kind() == zenoh::sample::SampleKind::Put;
                tx.send_if_modified(|set| if put { set.insert(name) } else { set.remove(&name) });
            })
            .await
            .map_err(BusError::zenoh(format!("watch the liveliness of {rig}")))?;
        Ok(Self { alive, _subscriber: subscriber })
    }

    /// True while `service`'s token is on the bus.
    pub fn is_alive(&self, service: &ServiceName) -> bool {
        self.alive.borrow().contains(service)
    }

    /// Resolves once `service` is on the bus (at once if it is now).
    pub async fn arrives(&self, service: &ServiceName) {
        let mut alive = self.alive.clone();
        // The watch gone means nobody can be seen arriving any more: never resolve.
        if alive.wait_for(|set| set.contains(service)).await.is_err() {
            std::future::pending::<()>().await;
        }
    }

    /// Resolves once `service` is not on the bus (at once if it is not now).
    pub async fn gone(&self, service: &ServiceName) {
        let mut alive = self.alive.clone();
        // An error means the watch itself is gone: nobody can be seen alive any more.
        let _ = alive.wait_for(|set| !set.contains(service)).await;
    }
}
