//! `metrics`: the rig's counters in the Prometheus text format, gathered over the bus at each
//! scrape, for a lab's Prometheus and Grafana.

use std::fmt::Write as _;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;
use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::{open_observer_session, presence, shutdown};
use blindswitch_schemas::control::ResultsFilter;
use blindswitch_schemas::keys::RigId;

use crate::client::query_results;
use crate::latency::{latency_probes, Latency};

/// Serve the rig's counters in the Prometheus text format (http://ADDRESS/metrics).
///
/// Each scrape asks every live service for its counters over the bus: received, published,
/// malformed and overflowed messages, and the step times of the services that time theirs
/// (encoder, policy); adds the frame-to-command latency of the closed loop
/// as this process sees it (a histogram) and the trials stored by the supervisor per model
/// and outcome. Read-only: it publishes nothing.
///
/// Examples:
///   blindswitch metrics                          # http://127.0.0.1:9464/metrics
///   blindswitch metrics --http 0.0.0.0:9464      # for a Prometheus on another machine
///   blindswitch metrics --once                   # one scrape to stdout
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct MetricsArgs {
    /// Address the HTTP endpoint listens on.
    #[arg(long, default_value = "127.0.0.1:9464")]
    http: SocketAddr,
    /// Print one scrape to stdout and exit instead of serving.
    #[arg(long)]
    once: bool,
}

/// How long a scrape waits for each service's answer.
const ASK: Duration = Duration::from_millis(500);
/// Upper bounds of the latency histogram's buckets, in seconds (one tick is 0.1 s).
const BUCKETS_S: [f64; 9] = [0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25];

/// The latency histogram since this process started: counts per bucket (cumulative on output).
#[derive(Debug, Default)]
struct Histogram {
    counts: [u64; BUCKETS_S.len() + 1],
    sum_s: f64,
}

impl Histogram {
    fn add(&mut self, s: f64) {
        let k = BUCKETS_S.iter().position(|b| s <= *b).unwrap_or(BUCKETS_S.len());
        self.counts[k] += 1;
        self.sum_s += s;
    }
}

struct State {
    session: zenoh::Session,
    rig: RigId,
    latency: Arc<Mutex<Latency>>,
    histogram: Mutex<Histogram>,
}

/// Serves the metrics until Ctrl-C (or prints one scrape with `--once`).
pub async fn metrics(bus: &BusArgs, args: MetricsArgs) -> anyhow::Result<()> {
    let profile = bus.profile()?;
    let session = open_observer_session(&profile, "metrics").await?;
    let latency = Arc::new(Mutex::new(Latency::default()));
    let _probes = latency_probes(&session, &profile.rig, latency.clone()).await?;
    let state = Arc::new(State {
        session,
        rig: profile.rig.clone(),
        latency,
        histogram: Mutex::new(Histogram::default()),
    });
    if args.once {
        print!("{}", scrape(&state).await?);
        return Ok(());
    }
    let listener = tokio::net::TcpListener::bind(args.http)
        .await
        .with_context(|| format!("--http {}: cannot listen there", args.http))?;
    println!("metrics of rig {} on http://{}/metrics", profile.rig, listener.local_addr()?);
    let app = axum::Router::new().route(
        "/metrics",
        axum::routing::get(move || {
            let state = state.clone();
            async move {
                match scrape(&state).await {
                    Ok(text) => (
                        axum::http::StatusCode::OK,
                        [(axum::http::header::CONTENT_TYPE, "text/plain; version=0.0.4")],
                        text,
                    ),
                    Err(e) => (
                        axum::http::StatusCode::SERVICE_UNAVAILABLE,
                        [(axum::http::header::CONTENT_TYPE, "text/plain")],
                        format!("{e:#}\n"),
                    ),
                }
            }
        }),
    );
    let cancel = shutdown::on_signals();
    axum::serve(listener, app).with_graceful_shutdown(async move { cancel.cancelled().await }).await?;
    Ok(())
}

/// One scrape's text.
async fn scrape(state: &State) -> anyhow::Result<String> {
    let rig = state.rig.as_str();
    let alive = presence::alive(&state.session, &state.rig, ASK).await?;
    let mut counters = Vec::new();
    for name in &alive {
        if let Some(c) = presence::stats(&state.session, &state.rig, name, ASK).await? {
            counters.push((name.as_str().to_owned(), c));
        }
    }
    let mut out = String::new();
    family(
        &mut out,
        "blindswitch_service_up",
        "gauge",
        "1 for each service whose liveliness token is on the bus.",
    );
    for name in &alive {
        let _ = writeln!(out, "blindswitch_service_up{{rig=\"{rig}\",service=\"{}\"}} 1", name.as_str());
    }
    type Field = fn(&blindswitch_bus::counters::CounterSnapshot) -> u64;
    let fields: [(&str, &str, Field); 4] = [
        ("received", "Messages a service decoded and took in.", |c| c.received),
        ("published", "Messages a service published.", |c| c.published),
        ("malformed", "Messages dropped because they did not decode as their topic's type.", |c| c.malformed),
        ("overflow", "Messages dropped because the service's queue was full.", |c| c.overflow),
    ];
    for (what, help, get) in fields {
        let metric = format!("blindswitch_messages_{what}_total");
        family(&mut out, &metric, "counter", help);
        for (name, c) in &counters {
            let _ = writeln!(out, "{metric}{{rig=\"{rig}\",service=\"{name}\"}} {}", get(c));
        }
    }

    let timed: Vec<_> = counters.iter().filter(|(_, c)| c.steps > 0).collect();
    family(&mut out, "blindswitch_service_steps_total", "counter", "Steps of a service's computation timed.");
    for (name, c) in &timed {
        let _ =
            writeln!(out, "blindswitch_service_steps_total{{rig=\"{rig}\",service=\"{name}\"}} {}", c.steps);
    }
    family(
        &mut out,
        "blindswitch_service_step_seconds",
        "gauge",
        "Median and 99th percentile of a service's step (the encoder: a tactile frame to its features; the policy: a tick to its command), timed inside it over its newest steps.",
    );
    for (name, c) in &timed {
        for (q, v) in [("0.5", c.step_us.median), ("0.99", c.step_us.p99)] {
            let _ = writeln!(
                out,
                "blindswitch_service_step_seconds{{rig=\"{rig}\",service=\"{name}\",quantile=\"{q}\"}} {}",
                v * 1e-6
            );
        }
    }

    // In a block: the guard is not held across the awaits below (the future must be Send).
    {
        let samples = std::mem::take(&mut state.latency.lock().unwrap_or_else(|e| e.into_inner()).samples_us);
        let mut h = state.histogram.lock().unwrap_or_else(|e| e.into_inner());
        for us in samples {
            h.add(us * 1e-6);
        }
        let metric = "blindswitch_loop_latency_seconds";
        family(
            &mut out,
            metric,
            "histogram",
            "Tactile frame to hand command of the same tick, as this process sees them arrive.",
        );
        let mut cumulative = 0;
        for (k, count) in h.counts.iter().enumerate() {
            cumulative += count;
            let le = BUCKETS_S.get(k).map_or("+Inf".to_owned(), |b| b.to_string());
            let _ = writeln!(out, "{metric}_bucket{{rig=\"{rig}\",le=\"{le}\"}} {cumulative}");
        }
        let _ = writeln!(out, "{metric}_sum{{rig=\"{rig}\"}} {}", h.sum_s);
        let _ = writeln!(out, "{metric}_count{{rig=\"{rig}\"}} {cumulative}");
    }

    // The supervisor's results, where there is one.
    if alive.iter().any(|s| s.as_str() == blindswitch_schemas::keys::services::SUPERVISOR) {
        if let Ok(rows) = query_results(&state.session, &state.rig, &ResultsFilter::default()).await {
            let mut counts: std::collections::BTreeMap<(String, &str), u64> = Default::default();
            for r in &rows {
                *counts.entry((r.model_name.clone(), r.outcome.name())).or_default() += 1;
            }
            family(
                &mut out,
                "blindswitch_trials",
                "gauge",
                "Trials stored by the supervisor, per model and outcome.",
            );
            for ((model, outcome), n) in counts {
                let _ = writeln!(
                    out,
                    "blindswitch_trials{{rig=\"{rig}\",model=\"{}\",outcome=\"{outcome}\"}} {n}",
                    escape(&model)
                );
            }
        }
    }
    Ok(out)
}

fn family(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
}

/// A label value as the text format wants it.
fn escape(v: &str) -> String {
    v.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n")
}
