//! Looking at a rig from outside: `services`, `topic`, `record` and `inspect`.

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context};
use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::{open_session, presence, shutdown, wall_ns, Node};
use blindswitch_schemas::keys::Topic;
use blindswitch_schemas::{zenoh_encoding, AnyMessage};
use zenoh::sample::SampleKind;

/// How long a query waits for answers.
const QUERY_TIMEOUT: Duration = Duration::from_secs(2);

/// List the live services of a rig, from their liveliness tokens, with their counters and,
/// for the encoder and the policy, the time of their steps (timed inside each).
///
/// Examples:
///   blindswitch services
///   blindswitch services --json
///   blindswitch services --watch        # print services as they come and go
///   blindswitch services --require world # exit 1 unless world is alive (a health check)
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct ServicesArgs {
    /// Print JSON instead of a table (one object per line with --watch).
    #[arg(long)]
    json: bool,
    /// Keep running and print each service as it appears (+) or disappears (-).
    #[arg(long)]
    watch: bool,
    /// Exit with an error unless these services are alive (repeatable; a container's health
    /// check). Prints nothing when they are.
    #[arg(long, value_name = "SERVICE")]
    require: Vec<String>,
}

pub async fn services(bus: &BusArgs, args: ServicesArgs) -> anyhow::Result<()> {
    let profile = bus.profile()?;
    let session = open_session(&profile, "services").await?;
    let rig = profile.rig.clone();
    if args.watch {
        let cancel = shutdown::on_signals();
        let sub = session
            .liveliness()
            .declare_subscriber(rig.alive_selector())
            .history(true)
            .await
            .map_err(|e| anyhow::anyhow!("cannot watch liveliness: {e}"))?;
        loop {
            let sample = tokio::select! {
                s = sub.recv_async() => s.map_err(|e| anyhow::anyhow!("liveliness watch ended: {e}"))?,
                _ = cancel.cancelled() => break,
            };
            let Some(name) = rig.service_of_alive_key(sample.key_expr().as_str()) else { continue };
            let alive = sample.kind() == SampleKind::Put;
            if args.json {
                let event = if alive { "alive" } else { "gone" };
                println!(
                    "{}",
                    serde_json::json!({"event": event, "service": name.as_str(), "wall_ns": wall_ns()})
                );
            } else {
                println!("{} {name}", if alive { "+" } else { "-" });
            }
        }
        return Ok(());
    }
    let names = presence::alive(&session, &rig, QUERY_TIMEOUT).await?;
    if !args.require.is_empty() {
        let missing: Vec<&str> = args
            .require
            .iter()
            .map(String::as_str)
            .filter(|r| !names.iter().any(|n| n.as_str() == *r))
            .collect();
        if missing.is_empty() {
            return Ok(());
        }
        bail!("not alive on rig {rig}: {}", missing.join(", "));
    }
    let mut rows = Vec::new();
    for name in &names {
        rows.push((name.clone(), presence::stats(&session, &rig, name, QUERY_TIMEOUT).await?));
    }
    if args.json {
        let list: Vec<_> = rows
            .iter()
            .map(|(name, stats)| serde_json::json!({"service": name.as_str(), "stats": stats}))
            .collect();
        println!("{}", serde_json::Value::Array(list));
    } else if rows.is_empty() {
        println!(
            "no live services on rig {rig} (is `blindswitch up` running, and its hub at {}?)",
            profile.zenoh.connect.join(",")
        );
    } else {
        println!(
            "{:<14} {:>10} {:>10} {:>10} {:>10}  STEP us median/p99",
            "SERVICE", "RECEIVED", "PUBLISHED", "MALFORMED", "OVERFLOW"
        );
        for (name, stats) in rows {
            match stats {
                Some(s) => println!(
                    "{:<14} {:>10} {:>10} {:>10} {:>10}  {}",
                    name.as_str(),
                    s.received,
                    s.published,
                    s.malformed,
                    s.overflow,
                    if s.steps > 0 {
                        format!("{:.1}/{:.1} ({} steps)", s.step_us.median, s.step_us.p99, s.steps)
                    } else {
                        "-".to_owned()
                    }
                ),
                None => println!("{:<14} {:>10}", name.as_str(), "(no stats)"),
            }
        }
    }
    let _ = session.close().await;
    Ok(())
}

/// List, print or publish the messages of a topic (like `ros2 topic`).
///
/// Topics are named by their path under the rig: hand/state, hand/command, tactile/raw,
/// tactile/features, policy/output, world/state, supervisor/events.
///
/// Examples:
///   blindswitch topic list
///   blindswitch topic list --json                 # every key of the rig, for other languages
///   blindswitch topic echo hand/state --count 5
///   blindswitch topic pub hand/command --rate 10 --count 50 \
///     --json '{"stamp_ns":0,"seq":0,"source":"","mode":1,"target_rad":[0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0]}'
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct TopicArgs {
    #[command(subcommand)]
    command: TopicCommand,
}

#[derive(Debug, clap::Subcommand)]
enum TopicCommand {
    /// List every topic with its key and message type.
    List {
        /// Print the rig's keys as one JSON object: every topic (path, key, type), every
        /// control query (path, key) and each service's liveliness and stats keys, for tools
        /// in other languages to check their key rules against (the Python package's test).
        #[arg(long)]
        json: bool,
    },
    /// Print messages as JSON lines; malformed ones are reported on stderr and skipped.
    Echo {
        /// Topic path, e.g. hand/state.
        topic: String,
        /// Stop after this many messages.
        #[arg(long)]
        count: Option<u64>,
        /// Print only the header (stamp, seq, source) of each message.
        #[arg(long)]
        header_only: bool,
    },
    /// Publish a message given as JSON, or raw bytes given as hex (for testing error paths).
    Pub {
        /// Topic path, e.g. hand/command.
        topic: String,
        /// The message as JSON (header fields are set by the publisher).
        #[arg(long, conflicts_with = "raw_hex", required_unless_present = "raw_hex")]
        json: Option<String>,
        /// Raw payload bytes as hex, sent as they are.
        #[arg(long)]
        raw_hex: Option<String>,
        /// Messages per second.
        #[arg(long, default_value_t = 10.0)]
        rate: f64,
        /// Number of messages to publish.
        #[arg(long, default_value_t = 1)]
        count: u64,
        /// Wait this long for subscribers to be discovered before the first message.
        #[arg(long, default_value = "500ms", value_parser = humantime::parse_duration)]
        settle: Duration,
    },
}

/// Every key of `rig` as JSON (`topic list --json`).
fn keys_json(rig: &blindswitch_schemas::keys::RigId) -> anyhow::Result<String> {
    use blindswitch_schemas::keys::{Query, ServiceName};
    let topics: Vec<_> = Topic::ALL
        .iter()
        .map(|t| serde_json::json!({"path": t.path(), "key": rig.topic_key(*t), "type": t.message_type().name}))
        .collect();
    let queries: Vec<_> = Query::ALL
        .iter()
        .map(|q| serde_json::json!({"path": q.path(), "key": rig.query_key(*q), "tree": rig.query_tree(*q)}))
        .collect();
    let mut services = Vec::new();
    for spec in blindswitch_rig::registry::SPECS {
        let name = ServiceName::new(spec.name)?;
        services.push(serde_json::json!({
            "name": spec.name, "alive": rig.alive_key(&name), "stats": rig.stats_key(&name)
        }));
    }
    let all = serde_json::json!({
        "rig": rig.as_str(),
        "all": rig.all(),
        "alive_selector": rig.alive_selector(),
        "topics": topics,
        "queries": queries,
        "services": services,
    });
    Ok(serde_json::to_string_pretty(&all)?)
}

fn topic_by_path(path: &str) -> anyhow::Result<Topic> {
    Topic::from_path(path).with_context(|| format!("`{path}` is not a topic (known: {})", Topic::paths()))
}

pub async fn topic(bus: &BusArgs, args: TopicArgs) -> anyhow::Result<()> {
    let profile = bus.profile()?;
    match args.command {
        TopicCommand::List { json: false } => {
            for topic in Topic::ALL {
                println!("{:<40} {}", profile.rig.topic_key(topic), topic.message_type().name);
            }
            Ok(())
        }
        TopicCommand::List { json: true } => {
            println!("{}", keys_json(&profile.rig)?);
            Ok(())
        }
        TopicCommand::Echo { topic, count, header_only } => {
            let topic = topic_by_path(&topic)?;
            let ty = topic.message_type();
            let session = open_session(&profile, "topic echo").await?;
            let (tx, mut rx) = tokio::sync::mpsc::channel(4096);
            let _sub = session
                .declare_subscriber(profile.rig.topic_key(topic))
                .callback(move |s| {
                    let _ = tx.try_send((s.encoding().to_string(), s.payload().to_bytes().into_owned()));
                })
                .await
                .map_err(|e| anyhow::anyhow!("cannot subscribe: {e}"))?;
            let cancel = shutdown::on_signals();
            let mut printed = 0;
            while count.is_none_or(|c| printed < c) {
                let (encoding, payload) = tokio::select! {
                    s = rx.recv() => s.context("subscription ended")?,
                    _ = cancel.cancelled() => break,
                };
                let decoded = match blindswitch_bus::declared_type(&encoding) {
                    Some(declared) if declared != ty.name => {
                        Err(format!("the sender declared {declared}, the topic carries {}", ty.name))
                    }
                    _ => AnyMessage::decode(ty.name, &payload).map_err(|e| e.to_string()),
                };
                match decoded {
                    Ok(message) if header_only => {
                        let v = serde_json::to_value(&message)?;
                        println!(
                            "{}",
                            serde_json::json!({"stamp_ns": v["stamp_ns"], "seq": v["seq"], "source": v["source"]})
                        );
                    }
                    Ok(message) => println!("{}", serde_json::to_string(&message)?),
                    Err(e) => eprintln!("dropped a malformed message: {e}"),
                }
                printed += 1;
            }
            let _ = session.close().await;
            Ok(())
        }
        TopicCommand::Pub { topic, json, raw_hex, rate, count, settle } => {
            let topic = topic_by_path(&topic)?;
            let ty = topic.message_type();
            if !(rate > 0.0 && rate.is_finite()) {
                bail!("--rate {rate}: must be a positive number of messages per second");
            }
            let mut message = match &json {
                Some(text) => Some(AnyMessage::from_json(ty.name, text)?),
                None => None,
            };
            let raw = match &raw_hex {
                Some(hex) => Some(parse_hex(hex)?),
                None => None,
            };
            let session = open_session(&profile, "topic pub").await?;
            let publisher = session
                .declare_publisher(profile.rig.topic_key(topic))
                .encoding(zenoh::bytes::Encoding::from(zenoh_encoding(ty.name)))
                .await
                .map_err(|e| anyhow::anyhow!("cannot declare a publisher: {e}"))?;
            tokio::time::sleep(settle).await;
            let source = format!("{}/cli", profile.rig);
            let period = Duration::from_secs_f64(1.0 / rate);
            let start = blindswitch_bus::clock::wall_instant();
            for seq in 0..count {
                let bytes = match (&mut message, &raw) {
                    (Some(m), _) => {
                        m.set_header(wall_ns(), seq as u32, &source);
                        m.encode()?
                    }
                    (None, Some(raw)) => raw.clone(),
                    (None, None) => unreachable!("clap requires --json or --raw-hex"),
                };
                publisher.put(bytes).await.map_err(|e| anyhow::anyhow!("cannot publish: {e}"))?;
                tokio::time::sleep_until((start + period * (seq as u32 + 1)).into()).await;
            }
            let _ = session.close().await;
            // The hub drops a denied put without telling the sender, so the table it enforces
            // says whether these arrived anywhere.
            if let Some(denied) = denied_publish(&profile, topic)? {
                bail!("{denied}");
            }
            Ok(())
        }
    }
}

/// On a secured bus, why the hub's access control drops what this tool publishes on `topic`
/// (its identity does not own the topic); `None` where it is delivered.
fn denied_publish(profile: &blindswitch_bus::RigProfile, topic: Topic) -> anyhow::Result<Option<String>> {
    use blindswitch_bus::config::{identity_for, Role};
    let Some(tls) = &profile.zenoh.tls else { return Ok(None) };
    let name = identity_for(tls, Role::Tool, "topic pub")?;
    let allowed = blindswitch_rig::registry::access_table()
        .identity(&name)
        .is_some_and(|i| i.publishes.contains(&topic));
    Ok((!allowed).then(|| {
        format!(
            "denied: identity `{name}` may not publish {} on this secured bus, so the hub dropped every message (`blindswitch certs list` says who may)",
            topic.path()
        )
    }))
}

fn parse_hex(hex: &str) -> anyhow::Result<Vec<u8>> {
    let clean: String = hex.chars().filter(|c| !c.is_whitespace()).collect();
    if clean.len() % 2 != 0 {
        bail!("--raw-hex: odd number of hex digits ({})", clean.len());
    }
    (0..clean.len())
        .step_by(2)
        .map(|i| {
            u8::from_str_radix(&clean[i..i + 2], 16)
                .with_context(|| format!("--raw-hex: `{}` at digit {i} is not hex", &clean[i..i + 2]))
        })
        .collect()
}

/// Record every message of the rig to an MCAP file (runs the recorder service alone).
///
/// Examples:
///   blindswitch record --out run1.mcap
///   blindswitch record --for 90s
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct RecordArgs {
    /// The file to write (default: a new file in the profile's recorder folder).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Stop after this long; default: until Ctrl-C.
    #[arg(long = "for", value_parser = humantime::parse_duration)]
    run_for: Option<Duration>,
}

pub async fn record(bus: &BusArgs, args: RecordArgs) -> anyhow::Result<()> {
    let profile = bus.profile()?;
    let cancel = shutdown::on_signals();
    if let Some(limit) = args.run_for {
        shutdown::cancel_after(&cancel, limit);
    }
    let node = Node::start(&profile, blindswitch_recorder::SERVICE).await.context("cannot join the bus")?;
    let report = blindswitch_recorder::run(node, &profile, args.out, cancel).await?;
    println!("{}", report.path.display());
    for (key, n) in &report.written {
        println!("  {key:<40} {n:>8}");
    }
    if report.malformed > 0 {
        println!("  dropped {} malformed messages", report.malformed);
    }
    Ok(())
}

/// Summarise a recording: topics, message counts, time span, and whether it is complete.
///
/// With --echo, print the messages of one topic instead, one JSON object per line (log time
/// in ns and the decoded message), for jq or a notebook.
///
/// Examples:
///   blindswitch inspect recordings/sim0-2026-12-12T10-00-00Z.mcap
///   blindswitch inspect recordings/trials/X.mcap --echo world/state | jq .msg.lid_angle_rad
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct InspectArgs {
    /// The MCAP file.
    file: PathBuf,
    /// Print this topic's messages as JSON lines: a key (`bs/sim0/world/state`) or its end
    /// (`world/state`).
    #[arg(long, value_name = "TOPIC")]
    echo: Option<String>,
}

pub fn inspect(args: InspectArgs) -> anyhow::Result<()> {
    let recording = blindswitch_recording::read(&args.file)?;
    if let Some(topic) = &args.echo {
        return echo_recorded(&recording, topic);
    }
    println!("{}", recording.path.display());
    for (k, v) in &recording.metadata {
        println!("  {k}: {v}");
    }
    match &recording.cut_off {
        None if recording.complete => println!("  complete: yes"),
        None => println!("  complete: no (no summary; the writer did not finish)"),
        Some(why) => println!("  complete: no, cut off after the last readable chunk ({why})"),
    }
    println!("  {:<40} {:<40} {:>8} {:>10}", "TOPIC", "TYPE", "MESSAGES", "SPAN_S");
    for (topic, t) in recording.topics() {
        let span_s = (t.last_ns - t.first_ns) as f64 / 1e9;
        println!("  {topic:<40} {:<40} {:>8} {span_s:>10.3}", t.schema_name, t.messages);
    }
    Ok(())
}

fn echo_recorded(recording: &blindswitch_recording::Recording, topic: &str) -> anyhow::Result<()> {
    let wanted = |t: &str| t == topic || t.ends_with(&format!("/{}", topic.trim_start_matches('/')));
    let topics = recording.topics();
    let Some(key) = topics.keys().find(|t| wanted(t)) else {
        let names: Vec<&str> = topics.keys().map(String::as_str).collect();
        anyhow::bail!(
            "{}: no topic {topic:?} in the recording; it has {}",
            recording.path.display(),
            names.join(", ")
        );
    };
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let mut undecodable = 0u64;
    for m in recording.messages.iter().filter(|m| &m.topic == key) {
        match AnyMessage::decode(&m.schema_name, &m.data) {
            Ok(msg) => {
                let line = serde_json::json!({ "log_time_ns": m.log_time_ns, "msg": msg });
                if writeln!(out, "{line}").is_err() {
                    // The reader went away (`| head`): nothing more to say.
                    return Ok(());
                }
            }
            Err(_) => undecodable += 1,
        }
    }
    if undecodable > 0 {
        tracing::warn!(topic = %key, undecodable, "messages that do not decode as their schema were skipped");
    }
    Ok(())
}
