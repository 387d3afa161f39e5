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
