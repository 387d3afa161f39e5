//! A running service's presence on the bus: its Zenoh session, liveliness token, counters,
//! clock, and its typed publishers and subscribers.

use std::marker::PhantomData;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;

use blindswitch_schemas::keys::{RigId, ServiceName, Topic};
use blindswitch_schemas::{decode, encode, zenoh_encoding, DecodeError, Message};
use tokio::sync::mpsc;
use tracing::Instrument;
use zenoh::bytes::Encoding;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::liveliness::LivelinessToken;
use zenoh::sample::Sample;
use zenoh::Session;

use crate::clock::Clock;
use crate::config::{session_config, Role};
use crate::counters::Counters;
use crate::error::BusError;
use crate::profile::RigProfile;

/// A service on the bus. Dropping it (or [`Node::close`]) withdraws its liveliness token.
pub struct Node {
    session: Session,
    rig: RigId,
    service: ServiceName,
    source: String,
    counters: Arc<Counters>,
    clock: Clock,
    _token: LivelinessToken,
    stats_task: tokio::task::JoinHandle<()>,
}

impl std::fmt::Debug for Node {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Node").field("source", &self.source).finish_non_exhaustive()
    }
}

/// The services a rig has one of: two supervisors would both reset the world, start the policy
/// and store every trial (seen when an orphaned supervisor joined the next `eval`'s hub).
pub const SOLE_SERVICES: &[&str] = &[blindswitch_schemas::keys::services::SUPERVISOR];

impl Node {
    /// Opens a session for `service` on the profile's rig, announces it with a liveliness token
    /// and answers its stats query.
    ///
    /// A service a rig has one of ([`SOLE_SERVICES`]) fails with [`BusError::AlreadyOnRig`] if
    /// its liveliness token is on the bus already. The hub answers that liveliness query from
    /// its table, so a fresh session sees every token; two processes started in the same
    /// instant may still both pass.
    pub async fn start(profile: &RigProfile, service: &str) -> Result<Node, BusError> {
        let sole = SOLE_SERVICES.contains(&service);
        let service = ServiceName::new(service)
            .map_err(|e| BusError::Zenoh { what: "name a service".into(), cause: Box::new(e) })?;
        let rig = profile.rig.clone();
        let config = session_config(&profile.zenoh, Role::Service, service.as_str())?;
        let session = zenoh::open(config)
            .await
            .map_err(BusError::zenoh(format!("open a session for {service} on rig {rig}")))?;
        if sole {
            // A peer connects in the background: ask once the hub is there, or the question
            // would go nowhere and find nothing.
            let waited = crate::clock::wall_instant();
            while session.info().routers_zid().await.next().is_none() {
                if waited.elapsed() > std::time::Duration::from_secs(5) {
                    tracing::warn!(%service, "no hub after 5 s: cannot check that no other {service} is on the rig");
                    break;
                }
                tokio::time::sleep(std::time::Duration::from_millis(20)).await;
            }
            // Asked again for a second: on a loaded machine the first answers after connecting
            // came back empty now and then (a second supervisor started beside the first).
            let asking = crate::clock::wall_instant();
            while asking.elapsed() < std::time::Duration::from_secs(1) {
                let replies = session
                    .liveliness()
                    .get(rig.alive_key(&service))
                    .timeout(std::time::Duration::from_millis(250))
                    .await
                    .map_err(BusError::zenoh(format!("ask whether {service} is on rig {rig} already")))?;
                if replies.recv_async().await.is_ok_and(|r| r.result().is_ok()) {
                    let _ = session.close().await;
                    return Err(BusError::AlreadyOnRig {
                        service: service.to_string(),
                        rig: rig.to_string(),
                    });
                }
                tokio::time::sleep(std::time::Duration::from_millis(50)).await;
            }
        }
        let token = session
            .liveliness()
            .declare_token(rig.alive_key(&service))
            .await
            .map_err(BusError::zenoh(format!("declare the liveliness token of {service}")))?;
        let counters = Arc::new(Counters::default());
        let stats_task = spawn_stats(&session, &rig, &service, counters.clone()).await?;
        tracing::info!(rig = %rig, service = %service, zid = %session.zid(), "on the bus");
        Ok(Node {
            source: format!("{rig}/{service}"),
            session,
            rig,
            service,
            counters,
            clock: Clock::new(profile.clock),
            _token: token,
            stats_task,
        })
    }

    /// [`Node::start`], unless `cancel` fires first: a client service waits for its hub as
    /// long as it takes, and a stop request must end that wait.
    pub async fn start_cancellable(
        profile: &RigProfile,
        service: &str,
        cancel: &tokio_util::sync::CancellationToken,
    ) -> Result<Node, BusError> {
        tokio::select! {
            node = Node::start(profile, service) => node,
            _ = cancel.cancelled() => Err(BusError::StoppedBeforeHub { service: service.to_owned() }),
        }
    }

    /// The rig this node is on.
    pub fn rig(&self) -> &RigId {
        &self.rig
    }

    /// The service's name.
    pub fn service(&self) -> &ServiceName {
        &self.service
    }

    /// The source id stamped on published messages: `<rig>/<service>`.
    pub fn source(&self) -> &str {
        &self.source
    }

    /// The node's counters.
    pub fn counters(&self) -> &Arc<Counters> {
        &self.counters
    }

    /// The node's clock (sim time from stamps, or the wall).
    pub fn clock(&self) -> &Clock {
        &self.clock
    }

    /// The underlying Zenoh session, for queries and tools that go beyond typed topics.
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// A typed publisher on one of the rig's topics.
    pub async fn publisher<M: Message>(&self, topic: Topic) -> Result<Publisher<M>, BusError> {
        check_type::<M>(topic)?;
        let key = self.rig.topic_key(topic);
        let publisher = self
            .session
            .declare_publisher(key.clone())
            .encoding(Encoding::from(zenoh_encoding(M::TYPE_NAME)))
            // Control-loop traffic: send at once rather than batch.
            .express(true)
            // Lossless: recordings and datasets must hold every frame. A subscriber that cannot
            // keep up slows the publisher (in sim, the world) instead of losing messages;
            // latest-value subscribers still never block, they skip.
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .map_err(BusError::zenoh(format!("declare a publisher on {key}")))?;
        Ok(Publisher {
            inner: publisher,
            seq: AtomicU32::new(0),
            source: self.source.clone(),
            counters: self.counters.clone(),
            _m: PhantomData,
        })
    }

    /// A typed subscriber that keeps only the newest message (for state topics): a slow
    /// consumer skips stale values and never blocks Zenoh's receive path.
    pub async fn subscribe_latest<M: Message>(&self, topic: Topic) -> Result<Subscriber<M>, BusError> {
        check_type::<M>(topic)?;
        let key = self.rig.topic_key(topic);
        let sub = self
            .session
            .declare_subscriber(key.clone())
            .with(RingChannel::new(1))
            .await
            .map_err(BusError::zenoh(format!("subscribe to {key}")))?;
        Ok(self.typed(key, Rx::Latest(sub)))
    }

    /// A typed subscriber that delivers every message through a bounded queue (for events and
    /// commands). When the queue is full the newest message is dropped and counted as overflow.
    pub async fn subscribe_queue<M: Message>(
        &self,
        topic: Topic,
        capacity: usize,
    ) -> Result<Subscriber<M>, BusError> {
        check_type::<M>(topic)?;
        let key = self.rig.topic_key(topic);
        let (tx, rx) = mpsc::channel(capacity.max(1));
        let counters = self.counters.clone();
        let sub = self
            .session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                if tx.try_send(sample).is_err() {
                    counters.add_overflow();
                }
            })
            .await
            .map_err(BusError::zenoh(format!("subscribe to {key}")))?;
        Ok(self.typed(key, Rx::Queue { _sub: sub, rx }))
    }

    /// A typed subscriber that hands every well-formed message to `handle` on Zenoh's receive
    /// thread, as it arrives: no queue and no wakeup of another thread in between, for a
    /// service whose whole work on a message is short (the encoder). `handle` must not wait
    /// on anything slow: while it runs, this session reads nothing more. Malformed messages
    /// are dropped and counted, as for every subscriber.
    pub async fn subscribe_callback<M: Message>(
        &self,
        topic: Topic,
        handle: impl Fn(M) + Send + Sync + 'static,
    ) -> Result<CallbackSubscriber, BusError> {
        check_type::<M>(topic)?;
        let key = self.rig.topic_key(topic);
        let (counters, clock, k) = (self.counters.clone(), self.clock.clone(), key.clone());
        // The callback runs on Zenoh's thread: what it logs carries the subscriber's span
        // (the service, in `up` several in one process).
        let span = tracing::Span::current();
        let sub = self
            .session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let _in = span.enter();
                if let Some(message) = accept::<M>(&sample, &k, &counters, &clock) {
                    handle(message);
                }
            })
            .await
            .map_err(BusError::zenoh(format!("subscribe to {key}")))?;
        Ok(CallbackSubscriber { _sub: sub })
    }

    /// Every sample on any of `selectors` (e.g. the whole rig, or a list of topic keys),
    /// undecoded, through one bounded queue that a plain thread can drain. Full queue: the
    /// sample is dropped and counted.
    pub async fn subscribe_raw(&self, selectors: &[String], capacity: usize) -> Result<RawQueue, BusError> {
        let (tx, rx) = std::sync::mpsc::sync_channel(capacity.max(1));
        let mut subs = Vec::with_capacity(selectors.len());
        for selector in selectors {
            let (tx, counters) = (tx.clone(), self.counters.clone());
            let sub = self
                .session
                .declare_subscriber(selector.clone())
                .callback(move |sample: Sample| {
                    let raw = RawSample {
                        key: sample.key_expr().as_str().to_owned(),
                        encoding: sample.encoding().to_string(),
                        payload: sample.payload().to_bytes().into_owned(),
                    };
                    if tx.try_send(RawItem::Sample(raw)).is_err() {
                        counters.add_overflow();
                    }
                })
                .await
                .map_err(BusError::zenoh(format!("subscribe to {selector}")))?;
            subs.push(sub);
        }
        Ok(RawQueue { _subs: subs, rx, tx })
    }

    fn typed<M: Message>(&self, key: String, rx: Rx) -> Subscriber<M> {
        Subscriber { rx, key, counters: self.counters.clone(), clock: self.clock.clone(), _m: PhantomData }
    }

    /// Withdraws the liveliness token and closes the session.
    ///
    /// Call it rather than dropping the node inside a future driven by `block_on`: Zenoh closes
    /// a dropped session with a nested `block_on` on the same thread, which can swallow a wakeup
    /// meant for the rest of the outer future (ARCHITECTURE.md, the bus).
    pub async fn close(self) {
        self.stats_task.abort();
        let snapshot = self.counters.snapshot();
        tracing::info!(service = %self.service, %snapshot, "leaving the bus");
        if let Err(e) = self.session.close().await {
            tracing::warn!(service = %self.service, error = %e, "session did not close cleanly");
        }
    }
}

/// Opens a plain Zenoh session on the profile's bus for a tool that is not a service (no
/// liveliness token, no counters): a client of the hub. Fails if no hub answers.
pub async fn open_session(profile: &RigProfile, purpose: &str) -> Result<Session, BusError> {
    open_session_as(profile, Role::Tool, purpose).await
}

/// [`open_session`] for a read-only observer (dashboard, Foxglove bridge, metrics): on a
/// secured bus it presents the `viewer` identity unless `--identity` names another.
pub async fn open_observer_session(profile: &RigProfile, purpose: &str) -> Result<Session, BusError> {
    open_session_as(profile, Role::Observer, purpose).await
}

async fn open_session_as(profile: &RigProfile, role: Role, purpose: &str) -> Result<Session, BusError> {
    let config = session_config(&profile.zenoh, role, purpose)?;
    zenoh::open(config).await.map_err(BusError::zenoh(format!(
        "open a session for {purpose} on rig {}: no hub answered at {} (is `blindswitch up` or `blindswitch hub` running?)",
        profile.rig,
        profile.zenoh.connect.join(",")
    )))
}

fn check_type<M: Message>(topic: Topic) -> Result<(), BusError> {
    let expected = topic.message_type().name;
    if expected == M::TYPE_NAME {
        Ok(())
    } else {
        Err(BusError::TopicType { topic: topic.path(), expected, requested: M::TYPE_NAME })
    }
}

async fn spawn_stats(
    session: &Session,
    rig: &RigId,
    service: &ServiceName,
    counters: Arc<Counters>,
) -> Result<tokio::task::JoinHandle<()>, BusError> {
    let key = rig.stats_key(service);
    let queryable = session
        .declare_queryable(key.clone())
        .await
        .map_err(BusError::zenoh(format!("declare the stats query {key}")))?;
    let span = tracing::info_span!("stats", service = %service);
    Ok(tokio::spawn(
        async move {
            while let Ok(query) = queryable.recv_async().await {
                let body = serde_json::to_string(&counters.snapshot()).unwrap_or_default();
                if let Err(e) = query.reply(key.clone(), body).await {
                    tracing::debug!(error = %e, "stats reply failed");
                }
            }
        }
        .instrument(span),
    ))
}

/// Publishes one message type on one topic; stamps the header of every message.
pub struct Publisher<M> {
    inner: zenoh::pubsub::Publisher<'static>,
    seq: AtomicU32,
    source: String,
    counters: Arc<Counters>,
    _m: PhantomData<fn(M)>,
}

impl<M: Message> Publisher<M> {
    /// Sets the header (`stamp_ns`, the next `seq`, this node's `source`) and publishes.
    pub async fn publish(&self, stamp_ns: u64, message: &mut M) -> Result<(), BusError> {
        self.stamp(stamp_ns, message);
        self.put(message).await
    }

    /// [`Publisher::publish`] from a thread that may not await: a callback of
    /// [`Node::subscribe_callback`]. It blocks while the transmit queue is full.
    pub fn publish_blocking(&self, stamp_ns: u64, message: &mut M) -> Result<(), BusError> {
        use zenoh::Wait;
        self.stamp(stamp_ns, message);
        self.inner
            .put(encode(message)?)
            .wait()
            .map_err(BusError::zenoh(format!("publish on {}", self.inner.key_expr())))?;
        self.counters.add_published();
        Ok(())
    }

    /// The header every published message gets: its stamp, the next `seq`, this node's source.
    fn stamp(&self, stamp_ns: u64, message: &mut M) {
        let seq = self.seq.fetch_add(1, Ordering::Relaxed);
        message.set_header(stamp_ns, seq, &self.source);
    }

    /// Publishes the message as it is, header included (for forwarding and echoing).
    pub async fn put(&self, message: &M) -> Result<(), BusError> {
        let bytes = encode(message)?;
        self.inner
            .put(bytes)
            .await
            .map_err(BusError::zenoh(format!("publish on {}", self.inner.key_expr())))?;
        self.counters.add_published();
        Ok(())
    }
}

enum Rx {
    Latest(zenoh::pubsub::Subscriber<RingChannelHandler<Sample>>),
    Queue { _sub: zenoh::pubsub::Subscriber<()>, rx: mpsc::Receiver<Sample> },
}

/// Receives one message type from one topic. Malformed payloads are dropped, counted and
/// logged; `recv` then waits for the next message.
pub struct Subscriber<M> {
    rx: Rx,
    key: String,
    counters: Arc<Counters>,
    clock: Clock,
    _m: PhantomData<fn() -> M>,
}

impl<M: Message> Subscriber<M> {
    /// Waits for the next well-formed message.
    pub async fn recv(&mut self) -> Result<M, BusError> {
        loop {
            let sample = match &mut self.rx {
                Rx::Latest(sub) => sub.recv_async().await.ok(),
                Rx::Queue { rx, .. } => rx.recv().await,
            };
            let sample = sample.ok_or_else(|| BusError::Closed(format!("subscription to {}", self.key)))?;
            if let Some(message) = self.accept(&sample) {
                return Ok(message);
            }
        }
    }

    /// The newest well-formed message waiting, if any, without blocking.
    pub fn try_recv(&mut self) -> Option<M> {
        loop {
            let sample = match &mut self.rx {
                Rx::Latest(sub) => sub.try_recv().ok().flatten(),
                Rx::Queue { rx, .. } => rx.try_recv().ok(),
            }?;
            if let Some(message) = self.accept(&sample) {
                return Some(message);
            }
        }
    }

    fn accept(&self, sample: &Sample) -> Option<M> {
        accept(sample, &self.key, &self.counters, &self.clock)
    }
}

/// A sample decoded as `M` and counted as received (the clock sees its stamp), or counted and
/// logged as malformed and dropped.
fn accept<M: Message>(sample: &Sample, key: &str, counters: &Counters, clock: &Clock) -> Option<M> {
    match decode_sample::<M>(&sample.encoding().to_string(), &sample.payload().to_bytes()) {
        Ok(message) => {
            counters.add_received();
            clock.observe(message.stamp_ns());
            Some(message)
        }
        Err(error) => {
            counters.add_malformed();
            tracing::warn!(%key, %error, "dropped a malformed message");
            None
        }
    }
}

/// A subscription whose messages go to a callback on Zenoh's receive thread; undeclared when
/// dropped.
pub struct CallbackSubscriber {
    _sub: zenoh::pubsub::Subscriber<()>,
}

/// Decodes a sample as `M`, refusing one whose declared encoding names another type.
pub fn decode_sample<M: Message>(encoding: &str, payload: &[u8]) -> Result<M, DecodeError> {
    if let Some(declared) = declared_type(encoding) {
        if declared != M::TYPE_NAME {
            return Err(DecodeError::WrongType { expected: M::TYPE_NAME, found: declared.to_owned() });
        }
    }
    decode(payload)
}

/// The message type a sample's encoding declares (`application/cdr;<type>`), if any.
pub fn declared_type(encoding: &str) -> Option<&str> {
    let (_, schema) = encoding.split_once(';')?;
    (!schema.is_empty()).then_some(schema)
}

/// A sample as it came off the bus.
#[derive(Debug, Clone)]
pub struct RawSample {
    /// Its key.
    pub key: String,
    /// Its Zenoh encoding, e.g. `application/cdr;blindswitch_msgs/msg/HandState`.
    pub encoding: String,
    /// The payload bytes.
    pub payload: Vec<u8>,
}

enum RawItem {
    Sample(RawSample),
    /// From a [`RawWaker`]: ends a wait, in its place among the samples.
    Wake,
}

/// A bounded queue of raw samples, drained by a plain thread.
pub struct RawQueue {
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
    rx: std::sync::mpsc::Receiver<RawItem>,
    tx: std::sync::mpsc::SyncSender<RawItem>,
}

impl RawQueue {
    /// Waits up to `timeout` for the next sample; `None` when the timeout passed or a
    /// [`RawWaker`] woke it. (The queue holds a sender for its wakers, so the channel does
    /// not close while it lives.)
    pub fn recv_timeout(&self, timeout: std::time::Duration) -> Option<RawSample> {
        match self.rx.recv_timeout(timeout) {
            Ok(RawItem::Sample(sample)) => Some(sample),
            Ok(RawItem::Wake) | Err(_) => None,
        }
    }

    /// A handle that ends the drainer's wait from another thread, queued behind the samples
    /// already in: whatever the drainer finds to do on waking (a file to open or close) then
    /// falls exactly between the samples that came before the wake and those after.
    pub fn waker(&self) -> RawWaker {
        RawWaker { tx: self.tx.clone() }
    }
}

/// Wakes the thread waiting on a [`RawQueue`] ([`RawQueue::waker`]).
#[derive(Clone)]
pub struct RawWaker {
    tx: std::sync::mpsc::SyncSender<RawItem>,
}

impl RawWaker {
    /// Queues the wake; false if the queue is full (the drainer then sees it at its timeout).
    pub fn wake(&self) -> bool {
        self.tx.try_send(RawItem::Wake).is_ok()
    }
}
