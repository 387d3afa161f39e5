//! The recorder service: writes every message of a rig to one MCAP file (or its parts) that
//! Foxglove opens, from its start until it is stopped. How a rig's traffic is recorded lives
//! in blindswitch-capture, which the supervisor's per-trial recordings share; this crate is the
//! service's session around it: where its file goes, and when it opens and closes.

use std::path::PathBuf;

use blindswitch_bus::{Node, RigProfile};
use tokio_util::sync::CancellationToken;

pub use blindswitch_capture::{Capture, CaptureError, RecorderReport, RecorderSettings, SECTION};

/// The service's name on the bus.
pub const SERVICE: &str = SECTION;

/// What this service is on the bus: its part of the graph `blindswitch graph` draws, and
/// what its certificate may do on a secured bus.
pub const SPEC: blindswitch_bus::ServiceSpec = blindswitch_bus::ServiceSpec {
    name: SERVICE,
    role: "the recorder (reads everything)",
    publishes: &[],
    needs: &[],
    takes: &blindswitch_schemas::keys::Topic::ALL,
    serves: &[],
    asks: &[],
    may_ask: &[],
    tools_ask: &[],
    // It writes and compresses MCAP chunks beside taking every message.
    workers: blindswitch_bus::cli::Workers::PerCore,
    // Off the loop's path.
    priority: blindswitch_bus::cli::Priority::Background,
};

/// Where this run writes: `out` if given (refused later if it exists: a recording is never
/// overwritten), else a new file in the profile's folder named for the rig and the second,
/// with `-2`, `-3`, ... where that name is taken (a recorder restarted within the second).
pub fn output_path(profile: &RigProfile, settings: &RecorderSettings, out: Option<PathBuf>) -> PathBuf {
    out.unwrap_or_else(|| {
        let time = humantime::format_rfc3339_seconds(blindswitch_bus::clock::wall_time()).to_string();
        let stem = format!("{}-{}", profile.rig, time.replace(':', "-"));
        let mut path = settings.dir.join(format!("{stem}.mcap"));
        let mut n = 1;
        while path.exists() {
            n += 1;
            path = settings.dir.join(format!("{stem}-{n}.mcap"));
        }
        path
    })
}

/// Records the rig into one file until `cancel` fires, then closes the file properly.
pub async fn run(
    node: Node,
    profile: &RigProfile,
    out: Option<PathBuf>,
    cancel: CancellationToken,
) -> anyhow::Result<RecorderReport> {
    let settings: RecorderSettings = profile.section(SECTION)?;
    let path = output_path(profile, &settings, out);
    let capture = Capture::start(&node, profile, &settings).await?;
    capture.open(&path)?;
    tracing::info!(path = %path.display(), "recording {}", node.rig().all());
    cancel.cancelled().await;
    let report = capture.close().await;
    drop(capture);
    node.close().await;
    Ok(report?)
}
