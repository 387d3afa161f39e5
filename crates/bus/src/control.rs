//! Control-plane queries: JSON requests and replies over Zenoh queries (reset, trial control,
//! result queries). Data-plane messages are CDR; control bodies are JSON so that any tool
//! (curl through a Zenoh REST bridge, a Python script) can speak them.
//!
//! Every query but the results query is an [`Endpoint`] of `blindswitch_schemas::control`,
//! which names its request and reply types: callers use [`ask`], services serve it with a
//! [`Server`], and a body of the wrong shape is a compile error on either side.

use std::marker::PhantomData;
use std::time::Duration;

use blindswitch_schemas::control::{ControlError, Endpoint};
use blindswitch_schemas::keys::{Query, RigId};
use serde::de::DeserializeOwned;
use serde::Serialize;
use zenoh::Session;

use crate::error::BusError;
use crate::node::Node;

/// Pause before asking again when no service answered.
const RETRY_PAUSE: Duration = Duration::from_millis(50);

/// Asks `endpoint` of `rig` and waits for its reply (asking again while no service answers,
/// until `timeout`).
pub async fn ask<Req: Serialize, Rep: DeserializeOwned>(
    session: &Session,
    rig: &RigId,
    endpoint: Endpoint<Req, Rep>,
    request: &Req,
    timeout: Duration,
) -> Result<Rep, BusError> {
    call(session, &rig.query_key(endpoint.query), request, timeout).await
}

/// [`ask`], unless `cancel` fires first: a service that is told to stop does not wait out the
/// timeout of a query whose server is gone.
pub async fn ask_cancellable<Req: Serialize, Rep: DeserializeOwned>(
    session: &Session,
    rig: &RigId,
    endpoint: Endpoint<Req, Rep>,
    request: &Req,
    timeout: Duration,
    cancel: &tokio_util::sync::CancellationToken,
) -> Result<Rep, BusError> {
    tokio::select! {
        reply = ask(session, rig, endpoint, request, timeout) => reply,
        _ = cancel.cancelled() => Err(BusError::Cancelled { key: rig.query_key(endpoint.query) }),
    }
}

/// Sends a control request to a key and waits for its reply (asking again while no service
/// answers, until `timeout`). Prefer [`ask`], which takes the types from the endpoint.
pub async fn call<Req: Serialize, Rep: DeserializeOwned>(
    session: &Session,
    key: &str,
    request: &Req,
    timeout: Duration,
) -> Result<Rep, BusError> {
    let body = serde_json::to_vec(request).map_err(|cause| BusError::BadBody {
        key: key.to_owned(),
        what: "request",
        field: ".".to_owned(),
        cause,
    })?;
    // A query that no queryable matched ends at once with no reply: the service may still be
    // starting (world builds its scene first), so ask again until the timeout is spent.
    let deadline = crate::clock::wall_instant() + timeout;
    let reply = loop {
        let left = deadline.saturating_duration_since(crate::clock::wall_instant());
        let replies = session
            .get(key.to_owned())
            .payload(body.clone())
            .timeout(left)
            .await
            .map_err(BusError::zenoh(format!("query {key}")))?;
        if let Ok(reply) = replies.recv_async().await {
            break reply;
        }
        if crate::clock::wall_instant() + RETRY_PAUSE >= deadline {
            return Err(BusError::NoReply { key: key.to_owned(), timeout });
        }
        tokio::time::sleep(RETRY_PAUSE).await;
    };
    match reply.result() {
        Ok(sample) => parse_body(key, "reply", &sample.payload().to_bytes()),
        Err(err) => {
            let bytes = err.payload().to_bytes();
            let reason = serde_json::from_slice::<ControlError>(&bytes)
                .map(|e| e.error)
                .unwrap_or_else(|_| String::from_utf8_lossy(&bytes).into_owned());
            Err(BusError::Refused { key: key.to_owned(), reason })
        }
    }
}

/// Parses a JSON body; the error names the field where it went wrong.
fn parse_body<T: DeserializeOwned>(key: &str, what: &'static str, bytes: &[u8]) -> Result<T, BusError> {
    let de = &mut serde_json::Deserializer::from_slice(bytes);
    serde_path_to_error::deserialize(de).map_err(|e| BusError::BadBody {
        key: key.to_owned(),
        what,
        field: e.path().to_string(),
        cause: e.into_inner(),
    })
}

/// The requests of one endpoint, parsed: a service's side of [`ask`].
pub struct Server<Req, Rep> {
    inner: ControlServer,
    types: PhantomData<fn(Req) -> Rep>,
}

/// One parsed request, to be answered once.
pub struct Request<Req, Rep> {
    /// The request body.
    pub body: Req,
    call: ControlCall,
    types: PhantomData<fn() -> Rep>,
}

impl<Req: DeserializeOwned, Rep: Serialize> Server<Req, Rep> {
    /// Serves `endpoint` for this node's rig.
    pub async fn declare(node: &Node, endpoint: Endpoint<Req, Rep>) -> Result<Self, BusError> {
        Ok(Self { inner: ControlServer::declare(node, endpoint.query).await?, types: PhantomData })
    }

    /// The next well-formed request. One whose body is not a `Req` is answered with the
    /// parse error (naming the key and the field) and logged; the server goes on.
    pub async fn next(&self) -> Result<Request<Req, Rep>, BusError> {
        loop {
            let call = self.inner.next().await?;
            match call.parse::<Req>() {
                Ok(body) => return Ok(Request { body, call, types: PhantomData }),
                Err(e) => {
                    tracing::warn!(error = %e, "refused a malformed control request");
                    call.fail(&e).await;
                }
            }
        }
    }
}

impl<Req, Rep: Serialize> Request<Req, Rep> {
    /// Answers with the reply.
    pub async fn reply(self, reply: &Rep) {
        self.call.reply(reply).await;
    }

    /// Answers with an error; the caller gets it as [`BusError::Refused`].
    pub fn fail(self, error: &dyn std::fmt::Display) -> impl std::future::Future<Output = ()> + Send {
        self.call.fail(error)
    }
}

/// Incoming control requests on one query key, unparsed: what a [`Server`] parses.
struct ControlServer {
    queryable: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    key: String,
}

/// One unparsed request, to be answered once.
struct ControlCall {
    query: zenoh::query::Query,
    key: String,
}

impl ControlServer {
    async fn declare(node: &Node, query: Query) -> Result<Self, BusError> {
        let key = node.rig().query_key(query);
        let queryable = node
            .session()
            .declare_queryable(key.clone())
            .await
            .map_err(BusError::zenoh(format!("declare the query {key}")))?;
        Ok(Self { queryable, key })
    }

    async fn next(&self) -> Result<ControlCall, BusError> {
        let query = self.queryable.recv_async().await.map_err(|_| BusError::Closed(self.key.clone()))?;
        Ok(ControlCall { query, key: self.key.clone() })
    }
}

impl ControlCall {
    fn parse<Req: DeserializeOwned>(&self) -> Result<Req, BusError> {
        let bytes = self.query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
        parse_body(&self.key, "request", &bytes)
    }

    async fn reply<Rep: Serialize>(self, reply: &Rep) {
        let body = serde_json::to_vec(reply).unwrap_or_default();
        if let Err(e) = self.query.reply(self.key.clone(), body).await {
            tracing::warn!(key = %self.key, error = %e, "could not send a control reply");
        }
    }

    /// The message is taken at once, so the future does not hold the error (which need not
    /// be `Send`).
    fn fail(self, error: &dyn std::fmt::Display) -> impl std::future::Future<Output = ()> + Send {
        let body = serde_json::to_vec(&ControlError { error: error.to_string() }).unwrap_or_default();
        async move {
            if let Err(e) = self.query.reply_err(body).await {
                tracing::warn!(key = %self.key, error = %e, "could not send a control error");
            }
        }
    }
}
