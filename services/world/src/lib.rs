//! The world service: hosts the MuJoCo world and its simulated hand and skin, publishes
//! their streams in lockstep sim time, answers resets.
//!
//! World-sim is the rig's clock master. It steps the world 2 ms at a time, ticks the hand
//! driver every 4 ms, and every 10 ms publishes `HandState`, `TactileFrame` and `WorldState`
//! stamped with sim time. In lockstep it does not step past a policy tick (every 100 ms)
//! until a `HandCommand` stamped for that tick has arrived. It waits for the episode's
//! commander (the service whose commands it has been taking since the reset: the policy, the
//! teacher) while that service's liveliness token is on the bus for up to `live_deadline_ms`
//! (5 s), far beyond what load or a slow link takes, so a trial does not depend on wall
//! time. A commander that has left (or whose
//! lease ran out behind a broken link), a command source it cannot see alive (a tool without
//! a token), and the first tick after a reset, before any command has named the commander,
//! get a wall-clock deadline instead; a tick past it counts as a missed deadline and the
//! driver's watchdog holds the hand. Whether the commander is alive is asked throughout the
//! wait, not once at its start: a token that arrives after the first command, or comes back
//! after a moment's absence, turns a deadline wait into a live one; and a commander seen
//! alive less than the live deadline ago keeps it, from when it was last seen, since a token
//! can be gone for a second while it moves from one path to another. A reset starts an
//! episode that someone drives, so from a reset on it waits at every tick, the first one
//! included; before the first command or reset, or after several missed deadlines in a row,
//! nobody is driving and it runs free.
//! With `pace = "wall"` it runs at real time instead, as the real rig does, from each reset's
//! first state on (the time a reset takes is not caught up afterwards).

use std::time::Duration;

use anyhow::Context;
use blindswitch_bus::control::Server;
use blindswitch_bus::presence::AliveWatch;
use blindswitch_bus::{Node, RigProfile};
use blindswitch_drivers::{HandDriverConfig, PositionFilter};
use blindswitch_schemas::control::{ObjectList, ResetReply, ResetRequest, WORLD_OBJECTS, WORLD_RESET};
use blindswitch_schemas::keys::{Query, ServiceName, Topic};
use blindswitch_schemas::{HandCommand, HandState, TactileFrame, WorldState};
use blindswitch_sim::{Catalog, HandBuild, Imperfections, Rig, Scene, SimError, World, WorldConfig};
use serde::Deserialize;
use tokio::sync::{mpsc, oneshot};
use tokio_util::sync::CancellationToken;

/// The service's name on the bus.
pub const SERVICE: &str = blindswitch_schemas::keys::services::WORLD;

/// What this service is on the bus: its part of the graph `blindswitch graph` draws, and
/// what its certificate may do on a secured bus.
pub const SPEC: blindswitch_bus::ServiceSpec = blindswitch_bus::ServiceSpec {
    name: SERVICE,
    role: "the simulated rig: hand state, skin frames, ground truth",
    publishes: &[Topic::HandState, Topic::TactileRaw, Topic::WorldState, Topic::WorldHand],
    needs: &[Topic::HandCommand],
    takes: &[],
    serves: &[Query::WorldReset, Query::WorldObjects],
    asks: &[],
    may_ask: &[],
    tools_ask: &[],
    // One message loop: a frame stepped and published, a tick's command taken.
    workers: blindswitch_bus::cli::Workers::One,
    // On the loop's path.
    priority: blindswitch_bus::cli::Priority::Loop,
};

mod emulated;

use blindswitch_schemas::timing::{FRAME_NS, TICK_NS};
/// Missed deadlines in a row after which world stops waiting for a command source.
const DETACH_AFTER_MISSES: u32 = 3;

/// How world keeps time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Pace {
    /// Wait at each policy tick for its command (up to the deadline); else as fast as it can.
    #[default]
    Lockstep,
    /// Real time: sim time follows the wall clock.
    Wall,
}

/// The `[world]` section of a rig profile.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorldSettings {
    /// Bottle at start.
    pub object: String,
    /// Slide offset at start, in metres.
    pub slide_offset_m: f64,
    /// Seed at start.
    pub seed: u64,
    /// Lockstep or wall pacing.
    pub pace: Pace,
    /// Wall time to wait in lockstep for a tick's command from a source that is not on the
    /// bus as a service (a live commander is waited for as long as it stays), in milliseconds.
    pub deadline_ms: u64,
    /// Wall time to wait in lockstep for a tick's command from the episode's commander while
    /// it is on the bus, in milliseconds: long enough that no load or link delay decides a
    /// trial, a backstop only against a commander that is alive but lost a message.
    pub live_deadline_ms: u64,
    /// The wait for the first tick after a reset, whoever may command it: the episode's
    /// commander is not known until its first command, and may still be preparing it (the
    /// teacher fits its bottle's scene, the supervisor starts encoder and policy), in
    /// milliseconds.
    pub first_deadline_ms: u64,
    /// Sim time without commands after which the hand holds, in milliseconds.
    pub command_timeout_ms: u64,
    /// Where the simulated hand and skin are driven from.
    pub devices: Devices,
    /// With `devices = "emulated"`: the UDP address the emulated Allegro Hand listens on for
    /// a cannelloni peer (the hand driver's `[hand] bus = "cannelloni:THIS"`).
    pub can_listen: String,
    /// With `devices = "emulated"`: where the emulated XELA server takes WebSocket clients
    /// (the tactile driver's `[tactile] url = "ws://THIS"`).
    pub xela_listen: String,
    /// The data format the emulated XELA server writes: "1.7.6" (hex), "1.7.7" (integers) or
    /// "1.8" (both).
    pub xela_format: String,
    /// How the simulated hand and skin fall short of perfect (`[world.imperfections.hand]`,
    /// `[world.imperfections.skin]`); left out, they are perfect.
    pub imperfections: Imperfections,
    /// Factor on the calibration offset, the noises, the backlash and the drift (1: as
    /// configured; 0: none of them; 2: twice): the sensitivity study's imperfection level.
    pub imperfection_level: f64,
    /// What the world's own hand driver does to the positions it reads (with
    /// `devices = "internal"`; the emulated rig's driver has `[hand] position_filter`).
    pub position_filter: PositionFilter,
}

impl WorldSettings {
    /// How the section builds the simulated hand (what the teacher reads too).
    pub fn hand(&self) -> HandBuild {
        HandBuild {
            imperfections: self.imperfections,
            imperfection_level: self.imperfection_level,
            position_filter: self.position_filter,
        }
    }
}

/// Where the simulated hand is driven from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Devices {
    /// The world runs the hand driver itself and publishes `hand/state`: the sim rig.
    #[default]
    Internal,
    /// The world exposes its hand as an Allegro Hand v4 on CAN (cannelloni over UDP) and its
    /// skin as a XELA server (WebSocket), in wall time; the real driver services (`bs-hand`,
    /// `bs-tactile`) drive and read them and publish `hand/state` and `tactile/raw`: the
    /// emulated rig, which tests the real drivers on the simulated bottle.
    Emulated,
}

impl Default for WorldSettings {
    fn default() -> Self {
        Self {
            object: "trained-a".into(),
            slide_offset_m: 0.0,
            seed: 0,
            pace: Pace::Lockstep,
            deadline_ms: 1000,
            live_deadline_ms: 5_000,
            first_deadline_ms: 10_000,
            command_timeout_ms: 300,
            devices: Devices::Internal,
            can_listen: "127.0.0.1:20000".into(),
            xela_listen: "127.0.0.1:5000".into(),
            xela_format: "1.7.7".into(),
            imperfections: Imperfections::IDEAL,
            imperfection_level: 1.0,
            position_filter: PositionFilter::None,
        }
    }
}

/// What a world run did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WorldReport {
    /// Sim time at the end, in nanoseconds.
    pub sim_ns: u64,
    /// Policy ticks whose command did not arrive before the deadline.
    pub deadline_misses: u64,
    /// Resets applied.
    pub resets: u64,
}

type ResetJob = (ResetRequest, oneshot::Sender<Result<ResetReply, ResetError>>);

/// Why a reset was refused. The caller gets the message as the query's error reply.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ResetError {
    /// The request names a bottle the catalog does not have.
    #[error("object {object:?} is not in the catalog (known: {known})")]
    UnknownObject {
        /// The name asked for.
        object: String,
        /// The catalog's names, comma-separated.
        known: String,
    },
    /// The bottle cannot be placed at the requested slide offset.
    #[error("slide_offset_m {offset_m}: {cause}")]
    Offset {
        /// The offset asked for, in metres.
        offset_m: f64,
        /// What the simulator said.
        #[source]
        cause: SimError,
    },
    /// The simulator failed to build or reset the world.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// world is stopping and takes no more resets.
    #[error("world is stopping")]
    Stopping,
}

/// The world and everything about it that a reset replaces.
struct Sim {
    catalog: Catalog,
    rig: Rig,
    request: ResetRequest,
    /// Bus stamp of the world's sim time 0: sim time on the bus never runs backwards.
    epoch_ns: u64,
    driver: HandDriverConfig,
    imperfections: Imperfections,
    /// Whether this world waits for every tick's command (`ResetReply::lockstep`).
    lockstep: bool,
}

impl Sim {
    fn new(settings: &WorldSettings, catalog: Catalog) -> anyhow::Result<Self> {
        let request = ResetRequest {
            object: settings.object.clone(),
            slide_offset_m: settings.slide_offset_m,
            seed: settings.seed,
        };
        let driver = HandDriverConfig {
            command_timeout_ns: settings.command_timeout_ms * 1_000_000,
            position_filter: settings.position_filter,
            ..HandDriverConfig::default()
        };
        let imperfections = settings.hand().imperfections().context("rig profile [world]")?;
        let rig = build_rig(&catalog, &request, driver, &imperfections).context("world")?;
        // Emulated devices run in wall time whatever the pace says (their drivers do not wait).
        let lockstep = settings.pace == Pace::Lockstep && settings.devices != Devices::Emulated;
        Ok(Self { catalog, rig, request, epoch_ns: 0, driver, imperfections, lockstep })
    }

    fn now_ns(&self) -> u64 {
        self.epoch_ns + self.rig.time_ns()
    }

    fn reset(&mut self, request: ResetRequest) -> Result<ResetReply, ResetError> {
        // The new world starts on the next tick boundary after now.
        let start_ns = (self.now_ns() / TICK_NS + 1) * TICK_NS;
        if request.object == self.request.object {
            self.rig.reset(request.slide_offset_m, request.seed)?;
        } else {
            self.rig = build_rig(&self.catalog, &request, self.driver, &self.imperfections)?;
            self.rig.prime()?;
        }
        self.epoch_ns = start_ns;
        self.request = request.clone();
        Ok(ResetReply { request, start_ns, lockstep: self.lockstep })
    }
}

fn build_rig(
    catalog: &Catalog,
    request: &ResetRequest,
    driver: HandDriverConfig,
    imperfections: &Imperfections,
) -> Result<Rig, ResetError> {
    let bottle = catalog.get(&request.object).ok_or_else(|| ResetError::UnknownObject {
        object: request.object.clone(),
        known: catalog.bottles.iter().map(|b| b.name.as_str()).collect::<Vec<_>>().join(", "),
    })?;
    let scene = Scene::for_hand(bottle, imperfections, driver.position_filter)?;
    let world = World::with_imperfections(scene, request.slide_offset_m, request.seed, imperfections)
        .map_err(|cause| ResetError::Offset { offset_m: request.slide_offset_m, cause })?;
    Ok(Rig::new(world, WorldConfig::default(), driver))
}

/// Runs world until `cancel` fires.
pub async fn run(node: Node, profile: &RigProfile, cancel: CancellationToken) -> anyhow::Result<WorldReport> {
    let settings: WorldSettings = profile.section(SERVICE)?;
    if settings.devices == Devices::Emulated {
        return emulated::run(node, profile, &settings, cancel).await;
    }
    let catalog = Catalog::of_rig(profile.catalog.as_deref())?;
    let (mut resets, serve) = serve_control(&node, &catalog, cancel.clone()).await?;
    let mut sim = Sim::new(&settings, catalog).context("cannot build the world")?;
    let out = Outputs {
        hand: Some(node.publisher::<HandState>(Topic::HandState).await?),
        tactile: Some(node.publisher::<TactileFrame>(Topic::TactileRaw).await?),
        world: node.publisher::<WorldState>(Topic::WorldState).await?,
    };
    let mut commands = node.subscribe_queue::<HandCommand>(Topic::HandCommand, 256).await?;

    let deadline = Duration::from_millis(settings.deadline_ms);
    let first_deadline = Duration::from_millis(settings.first_deadline_ms.max(settings.deadline_ms));
    let live_deadline = Duration::from_millis(settings.live_deadline_ms.max(settings.deadline_ms));
    let mut report = WorldReport::default();
    let mut attached = false;
    let mut misses_in_a_row = 0;
    // The commander and when it was last seen alive (wall clock), across ticks: a token that
    // flickers away between two ticks keeps the live deadline (see the wait below).
    let mut last_alive: Option<(ServiceName, tokio::time::Instant)> = None;
    // When the wait for the current tick began (wall clock): a wait left to republish the
    // episode's first state goes on from here, its deadline unchanged.
    let mut waiting: Option<(u64, tokio::time::Instant)> = None;
    let mut commanding = Commanding::default();
    let alive = AliveWatch::start(node.session(), node.rig()).await?;
    // The protocol at every tick t: the state at t goes out, then the command for t comes in.
    // So the state at the very start goes out before anything else.
    sim.rig.prime().map_err(|e| anyhow::anyhow!("{e}"))?;
    publish_frame(&mut sim, &out, &mut commanding).await?;
    // Wall pace: sim time since `sim_start` follows wall time since `wall_start`.
    let mut wall_start = blindswitch_bus::clock::wall_instant();
    let mut sim_start = sim.now_ns();
    tracing::info!(object = %sim.request.object, pace = ?settings.pace, "world is running");
    'run: while !cancel.is_cancelled() {
        while let Ok((request, reply)) = resets.try_recv() {
            if apply_reset(&mut sim, request, reply, &mut report, &mut commanding, &out).await? {
                (attached, misses_in_a_row) = (true, 0);
                // Real time runs from the reset's first state: the wall time the reset took
                // (building the next bottle) is not caught up in a burst of ticks that would
                // run the trial's first second before its policy has been started.
                (wall_start, sim_start) = (blindswitch_bus::clock::wall_instant(), sim.now_ns());
            }
        }
        let now = sim.now_ns();
        // Commands that arrived, in order.
        while let Some(command) = commands.try_recv() {
            take_command(&mut sim, &command, &mut commanding);
            attached = true;
        }
        if settings.pace == Pace::Lockstep
            && attached
            && now % TICK_NS == 0
            && commanding.newest_ns.is_none_or(|t| t < now)
        {
            // A commander on the bus is waited for as long as it stays there; anyone else
            // (and everyone at an episode's first tick) until the deadline.
            let first = now == sim.epoch_ns;
            let named = commanding.commander.clone().filter(|_| !first);
            let limit = if first { first_deadline } else { deadline };
            let command = async {
                loop {
                    let command = commands.recv().await?;
                    let stamp = command.stamp_ns;
                    take_command(&mut sim, &command, &mut commanding);
                    if stamp >= now {
                        return Ok::<_, blindswitch_bus::BusError>(());
                    }
                }
            };
            let wait = async {
                tokio::pin!(command);
                // A wall-clock deadline: the question is how long a source may keep the
                // world waiting, not anything about the trial.
                let since = match waiting {
                    Some((tick, since)) if tick == now => since,
                    _ => {
                        let since = wall_now_instant();
                        waiting = Some((now, since));
                        since
                    }
                };
                // At an episode's first tick the reset's state was published once, maybe before
                // a service that just joined had a route to this one: it goes out again every
                // `REPUBLISH_EVERY` until the tick is commanded (the same state and stamp, so
                // whoever had it takes it once).
                let republish_at = wall_now_instant() + REPUBLISH_EVERY;
                let mut unseen_since = since;
                // The commander's token and its commands take different paths (through the
                // hub, or a direct peer link once gossip has found one), so its first command
                // can arrive before its token, and the token can be withdrawn on one path
                // before it is declared on the other. Whichever way it flips during the wait,
                // the rule of the moment applies: seen alive, wait up to the live deadline
                // (from the start of the wait); not seen, up to the deadline (from when it was
                // last seen, or the start).
                loop {
                    match &named {
                        Some(commander) if alive.is_alive(commander) => tokio::select! {
                            got = &mut command => {
                                last_alive = Some((commander.clone(), wall_now_instant()));
                                return got.map(|()| Waited::Command);
                            }
                            () = tokio::time::sleep_until(since + live_deadline) => {
                                tracing::warn!(tick_ns = now, %commander, "the commander is on the bus but sent no command for the tick");
                                return Ok(Waited::Deadline);
                            }
                            () = alive.gone(commander) => {
                                tracing::warn!(
                                    tick_ns = now,
                                    %commander,
                                    "the commander left the bus; waiting for its tick until the deadline"
                                );
                                unseen_since = wall_now_instant();
                                last_alive = Some((commander.clone(), unseen_since));
                            }
                        },
                        _ => tokio::select! {
                            got = &mut command => return got.map(|()| Waited::Command),
                            () = tokio::time::sleep_until(republish_at), if first => return Ok(Waited::Republish),
                            () = tokio::time::sleep_until(match (&named, &last_alive) {
                                // Seen alive less than the live deadline ago: the token most
                                // likely moved paths (seen on CI: gone for over a second between
                                // two ticks, under load), so the live deadline from that moment.
                                (Some(commander), Some((seen, at)))
                                    if seen == commander && unseen_since.saturating_duration_since(*at) < live_deadline =>
                                {
                                    *at + live_deadline
                                }
                                _ => unseen_since + limit,
                            }) => return Ok(Waited::Deadline),
                            () = arrives(&alive, named.as_ref()) => tracing::info!(
                                tick_ns = now,
                                commander = ?named,
                                "the commander's token is on the bus; waiting for it up to the live deadline"
                            ),
                        },
                    }
                }
            };
            // A reset may come instead of the command (a new demonstration or trial): take it
            // at once rather than after the deadline.
            let waited = tokio::select! {
                waited = wait => waited?,
                job = resets.recv() => {
                    if let Some((request, reply)) = job {
                        if apply_reset(&mut sim, request, reply, &mut report, &mut commanding, &out).await? {
                            (attached, misses_in_a_row) = (true, 0);
                        }
                    }
                    continue 'run;
                }
                _ = cancel.cancelled() => break 'run,
            };
            match waited {
                Waited::Command => misses_in_a_row = 0,
                Waited::Republish => {
                    republish_frame(&mut sim, &out, &commanding).await?;
                    continue 'run;
                }
                Waited::Deadline => {
                    report.deadline_misses += 1;
                    commanding.deadline_misses += 1;
                    misses_in_a_row += 1;
                    tracing::warn!(
                        tick_ns = now,
                        misses_in_a_row,
                        "no command for the tick before the deadline"
                    );
                    if misses_in_a_row >= DETACH_AFTER_MISSES {
                        tracing::warn!("nobody is commanding the hand; running free until the next command");
                        attached = false;
                        misses_in_a_row = 0;
                    }
                }
            }
        }
        sim.rig.advance(FRAME_NS).map_err(|e| anyhow::anyhow!("{e}"))?;
        publish_frame(&mut sim, &out, &mut commanding).await?;
        match settings.pace {
            Pace::Wall => {
                let due = wall_start + Duration::from_nanos(sim.now_ns() - sim_start);
                tokio::time::sleep_until(due.into()).await;
            }
            // Let the bus tasks run between frames.
            Pace::Lockstep => tokio::task::yield_now().await,
        }
    }
    serve.abort();
    report.sim_ns = sim.now_ns();
    tracing::info!(?report, "world stopped");
    node.close().await;
    Ok(report)
}

/// Resolves once `commander` is on the bus; never for a source that names no service.
async fn arrives(alive: &AliveWatch, commander: Option<&ServiceName>) {
    match commander {
        Some(commander) => alive.arrives(commander).await,
        None => std::future::pending().await,
    }
}

/// Who has driven the episode since the last reset, and up to which tick.
#[derive(Debug, Default)]
struct Commanding {
    /// The newest command's stamp.
    newest_ns: Option<u64>,
    /// The service that sent it, waited for while it is on the bus.
    commander: Option<ServiceName>,
    /// Ticks of this episode stepped past on a deadline, without their command.
    deadline_misses: u32,
    /// Everything this episode's world took and published, in order.
    digest: TickDigest,
}

/// A running 64-bit FNV-1a digest of an episode's tick stream: the commands the world took and
/// the states it published, each as its time since the episode's reset and the bits of its
/// values. Two runs that
/// repeated themselves have the same digest at the same stamp; FNV because it is one line,
/// fixed by its definition and the same on every machine (std's hasher is not promised to be).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct TickDigest(u64);

impl Default for TickDigest {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl TickDigest {
    fn u64(&mut self, v: u64) {
        for byte in v.to_le_bytes() {
            self.0 = (self.0 ^ u64::from(byte)).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }

    fn f64s(&mut self, values: &[f64]) {
        for v in values {
            self.u64(v.to_bits());
        }
    }

    /// A command the world took, at its time since the episode began (`since_ns`).
    fn command(&mut self, since_ns: u64, c: &HandCommand) {
        self.u64(since_ns);
        self.u64(c.mode as u64);
        self.f64s(&c.target_rad);
        self.f64s(&c.effort);
    }

    /// A state the world published, at its time since the episode began: an episode starts at
    /// whatever sim time the world had reached, and runs the same from there.
    fn state(&mut self, since_ns: u64, hand: Option<&HandState>, world: &WorldState) {
        self.u64(since_ns);
        if let Some(h) = hand {
            self.f64s(&h.position_rad);
            self.f64s(&h.velocity_rad_s);
            self.f64s(&h.torque);
        }
        self.f64s(&[world.slide_offset_m, world.roll_rad, world.lid_angle_rad]);
        self.u64(u64::from(world.opened));
    }
}

/// How a lockstep wait for a tick's command ended.
enum Waited {
    Command,
    /// Still waiting at an episode's first tick: its state goes out again, then the wait goes on.
    Republish,
    /// Nobody seen alive on the bus commanded the tick before the deadline.
    Deadline,
}

/// What world publishes every frame.
struct Outputs {
    /// None when the hand driver is another service (emulated devices).
    hand: Option<blindswitch_bus::Publisher<HandState>>,
    /// None when the skin is read through its own driver (emulated devices).
    tactile: Option<blindswitch_bus::Publisher<TactileFrame>>,
    world: blindswitch_bus::Publisher<WorldState>,
}

async fn apply_reset(
    sim: &mut Sim,
    request: ResetRequest,
    reply: oneshot::Sender<Result<ResetReply, ResetError>>,
    report: &mut WorldReport,
    commanding: &mut Commanding,
    out: &Outputs,
) -> anyhow::Result<bool> {
    let result = sim.reset(request);
    let done = result.is_ok();
    if done {
        report.resets += 1;
        *commanding = Commanding::default();
        // The reset world's first state, for whoever commands its first tick.
        publish_frame(sim, out, commanding).await?;
    }
    let _ = reply.send(result);
    Ok(done)
}

fn take_command(sim: &mut Sim, command: &HandCommand, commanding: &mut Commanding) {
    // A command for a tick before the last reset was meant for the old world.
    if command.stamp_ns < sim.epoch_ns {
        tracing::debug!(stamp_ns = command.stamp_ns, "dropped a command from before the reset");
        return;
    }
    if command.stamp_ns != sim.now_ns() {
        // Normal while running free (before the first command, or after a source went away).
        tracing::debug!(stamp_ns = command.stamp_ns, now_ns = sim.now_ns(), "command applied off its tick");
    }
    sim.rig.command(command);
    commanding.digest.command(command.stamp_ns - sim.epoch_ns, command);
    commanding.newest_ns = Some(commanding.newest_ns.map_or(command.stamp_ns, |t| t.max(command.stamp_ns)));
    // The source is `<rig>/<service>`; one that names no service is waited for by deadline.
    commanding.commander = command.source.rsplit_once('/').and_then(|(_, s)| ServiceName::new(s).ok());
}

/// How often an episode's first state is published again while its tick waits for a command.
const REPUBLISH_EVERY: Duration = Duration::from_millis(500);

/// The wall clock as tokio's instant: the lockstep waits' deadlines are about how long a
/// source may keep the world waiting, not about the trial.
fn wall_now_instant() -> tokio::time::Instant {
    tokio::time::Instant::from_std(blindswitch_bus::clock::wall_instant())
}

/// Publishes the current hand and world state again, as they were (the digest not folded
/// twice): for a service that joined after they first went out.
async fn republish_frame(sim: &mut Sim, out: &Outputs, episode: &Commanding) -> anyhow::Result<()> {
    let stamp = sim.now_ns();
    if let (Some(publisher), Some(hand)) = (&out.hand, sim.rig.hand()) {
        publisher.publish(stamp, &mut hand.to_message()).await?;
    }
    if let Some(mut state) = world_state(sim, episode) {
        out.world.publish(stamp, &mut state).await?;
    }
    Ok(())
}

/// The bottle's state with the episode's digest and fallbacks so far; `None` without a bottle.
fn world_state(sim: &Sim, episode: &Commanding) -> Option<WorldState> {
    let b = sim.rig.world().bottle()?;
    Some(WorldState {
        object: sim.request.object.clone(),
        slide_offset_m: b.slide_offset_m,
        roll_rad: b.roll_rad,
        lid_angle_rad: b.lid_angle_rad,
        opened: b.opened,
        deadline_misses: episode.deadline_misses,
        digest: episode.digest.0,
        ..Default::default()
    })
}

/// Publishes the frame's states, folding them into the episode's digest first.
async fn publish_frame(sim: &mut Sim, out: &Outputs, episode: &mut Commanding) -> anyhow::Result<()> {
    let stamp = sim.now_ns();
    let hand = sim.rig.hand().map(|h| h.to_message());
    if let (Some(publisher), Some(mut state)) = (&out.hand, hand.clone()) {
        publisher.publish(stamp, &mut state).await?;
    }
    if let Some(tactile) = &out.tactile {
        let mut frame = sim.rig.read_skin()?;
        tactile.publish(stamp, &mut frame).await?;
    }
    if let Some(mut state) = world_state(sim, episode) {
        episode.digest.state(stamp.saturating_sub(sim.epoch_ns), hand.as_ref(), &state);
        state.digest = episode.digest.0;
        out.world.publish(stamp, &mut state).await?;
    }
    Ok(())
}

/// Declares world's control queries (`world/reset`, `world/objects`) and answers them until
/// `cancel` fires; resets go to the stepping loop, which applies them between frames.
async fn serve_control(
    node: &Node,
    catalog: &Catalog,
    cancel: CancellationToken,
) -> anyhow::Result<(mpsc::Receiver<ResetJob>, tokio::task::JoinHandle<()>)> {
    let resets = Server::declare(node, WORLD_RESET).await?;
    let objects = Server::declare(node, WORLD_OBJECTS).await?;
    let list = ObjectList { objects: catalog.bottles.iter().map(|b| b.name.clone()).collect() };
    let (jobs, rx) = mpsc::channel::<ResetJob>(8);
    let task = tokio::spawn(async move {
        loop {
            let call = tokio::select! {
                c = resets.next() => match c { Ok(c) => c, Err(_) => return },
                c = objects.next() => {
                    if let Ok(c) = c {
                        c.reply(&list).await;
                    }
                    continue;
                }
                _ = cancel.cancelled() => return,
            };
            let (tx, rx) = oneshot::channel();
            if jobs.send((call.body.clone(), tx)).await.is_err() {
                call.fail(&ResetError::Stopping).await;
                return;
            }
            match rx.await {
                Ok(Ok(reply)) => call.reply(&reply).await,
                Ok(Err(e)) => call.fail(&e).await,
                Err(_) => call.fail(&ResetError::Stopping).await,
            }
        }
    });
    Ok((rx, task))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sim_profile_carries_the_real_rigs_imperfections_and_sim_ideal_is_perfect() {
        let ideal = RigProfile::load("sim-ideal").unwrap();
        assert_eq!(ideal.catalog.as_deref(), Some(std::path::Path::new("cylinders")));
        let ideal: WorldSettings = ideal.section(SERVICE).unwrap();
        assert_eq!(ideal.hand().imperfections().unwrap(), Imperfections::IDEAL);
        assert_eq!(ideal.position_filter, PositionFilter::None);
        let sim = RigProfile::load("sim").unwrap();
        assert_eq!(sim.catalog, None, "the default catalog, with its shapes");
        let nominal: WorldSettings = sim.section(SERVICE).unwrap();
        let im = nominal.hand().imperfections().unwrap();
        assert_eq!(nominal.position_filter, PositionFilter::Reference);
        assert_eq!(im.hand.backlash_rad, 0.01);
        assert!(im.hand.quantize && im.skin.hysteresis == 0.1 && im.skin.counts_per_n[2] == 1204.0);
        // The level scales the random effects; out of range it is refused by name.
        let twice = WorldSettings { imperfection_level: 2.0, ..nominal.clone() };
        assert_eq!(twice.hand().imperfections().unwrap().hand.calibration_offset_rad, 0.04);
        let wild = WorldSettings { imperfection_level: -1.0, ..nominal };
        assert!(wild.hand().imperfections().unwrap_err().to_string().contains("imperfection_level = -1"));
    }
}
