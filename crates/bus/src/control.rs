//! Control-plane queries: JSON requests and replies over Zenoh queries (reset, trial control,
//! result queries). Data-plane messages are CDR; control bodies are JSON so that any tool
//! (curl through a Zenoh REST bridge, a Python script) can speak them.

use std::time::{Duration, Instant};

use blindswitch_schemas::control::ControlError;
use blindswitch_schemas::keys::Query;
use serde::de::DeserializeOwned;
use serde::Serialize;
use zenoh::Session;

use crate::error::BusError;
use crate::node::Node;

/// Pause before asking again when no service answered.
const RETRY_PAUSE: Duration = Duration::from_millis(50);

/// Sends a control request and waits for its reply (asking again while no service answers,
/// until `timeout`).
pub async fn call<Req: Serialize, Rep: DeserializeOwned>(
    session: &Session,
    key: &str,
    request: &Req,
    timeout: Duration,
) -> Result<Rep, BusError> {
    let body = serde_json::to_vec(request)
        .map_err(|e| BusError::Control { key: key.to_owned(), message: e.to_string() })?;
    // A query that no queryable matched ends at once with no reply: the service may still be
    // starting (world-sim builds its scene first), so ask again until the timeout is spent.
    let deadline = Instant::now() + timeout;
    let reply = loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let replies = session
            .get(key.to_owned())
            .payload(body.clone())
            .timeout(left)
            .await
            .map_err(BusError::zenoh(format!("query {key}")))?;
        if let Ok(reply) = replies.recv_async().await {
            break reply;
        }
        if Instant::now() + RETRY_PAUSE >= deadline {
            return Err(BusError::Control {
                key: key.to_owned(),
                message: format!("no reply within {timeout:?} (is the service running?)"),
            });
        }
        tokio::time::sleep(RETRY_PAUSE).await;
    };
    let control = |message: String| BusError::Control { key: key.to_owned(), message };
    match reply.result() {
        Ok(sample) => serde_json::from_slice(&sample.payload().to_bytes())
            .map_err(|e| control(format!("bad reply: {e}"))),
        Err(err) => {
            let bytes = err.payload().to_bytes();
            let message = serde_json::from_slice::<ControlError>(&bytes)
                .map(|e| e.error)
                .unwrap_or_else(|_| String::from_utf8_lossy(&bytes).into_owned());
            Err(control(message))
        }
    }
}

/// Incoming control requests on one query key.
pub struct ControlServer {
    queryable: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    key: String,
}

/// One request, to be answered once.
pub struct ControlCall {
    query: zenoh::query::Query,
    key: String,
}

impl ControlServer {
    /// Serves `query` for this node's rig.
    pub async fn declare(node: &Node, query: Query) -> Result<Self, BusError> {
        let key = node.rig().query_key(query);
        let queryable = node
            .session()
            .declare_queryable(key.clone())
            .await
            .map_err(BusError::zenoh(format!("declare the query {key}")))?;
        Ok(Self { queryable, key })
    }

    /// The next request.
    pub async fn next(&self) -> Result<ControlCall, BusError> {
        let query = self.queryable.recv_async().await.map_err(|_| BusError::Closed(self.key.clone()))?;
        Ok(ControlCall { query, key: self.key.clone() })
    }
}

impl ControlCall {
    /// The request body parsed as `Req`; an error names the key and what is wrong.
    pub fn parse<Req: DeserializeOwned>(&self) -> Result<Req, String> {
        let bytes = self.query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
        serde_json::from_slice(&bytes).map_err(|e| format!("{}: bad request: {e}", self.key))
    }

    /// Answers with a reply body.
    pub async fn reply<Rep: Serialize>(self, reply: &Rep) {
        let body = serde_json::to_vec(reply).unwrap_or_default();
        if let Err(e) = self.query.reply(self.key.clone(), body).await {
            tracing::warn!(key = %self.key, error = %e, "could not send a control reply");
        }
    }

    /// Answers with an error.
    pub async fn fail(self, error: String) {
        let body = serde_json::to_vec(&ControlError { error }).unwrap_or_default();
        if let Err(e) = self.query.reply_err(body).await {
            tracing::warn!(key = %self.key, error = %e, "could not send a control error");
        }
    }
}
