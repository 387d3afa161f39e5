//! Watching a rig: the web dashboard, the Foxglove bridge, the Prometheus metrics and the skin
//! picture they share, with the two queries they ask of the rig (the stored trials, the
//! operator's word) and the loop-latency probe.
//!
//! Each viewer is a read-only client of the rig's bus (on a secured bus, the `viewer`
//! identity): it subscribes and asks, and publishes nothing; the dashboard's operator buttons,
//! off by default, are the one exception and present the operator's identity. The
//! `blindswitch` command line parses the arguments and calls in here.

pub mod client;
pub mod dashboard;
pub mod foxglove;
pub mod latency;
pub mod metrics;
pub mod skin_picture;
