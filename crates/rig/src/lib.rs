//! A rig's services and their lifecycle: which services this build has ([`registry`], each as
//! its crate's `SPEC` declares it, with the function that runs it), starting a profile's hub
//! and services and keeping them up ([`up`]: one process with a task each, or a process each
//! that is restarted on failure and stopped with its parent), and the rig's certificates for a
//! secured bus ([`certs`]); evaluating models in closed loop on a protocol ([`eval`]: the rig's
//! side, then per model its encoder and policy, the trials followed to Table I; on several rigs
//! side by side with `--lanes`, [`lanes`]); and what every long command of the rig shares: its
//! progress bar ([`progress`]) and what the host took while it ran ([`host`]).
//!
//! A process per service re-runs the program it is in as `PROGRAM service NAME`
//! ([`up::spawn_service`]): the binary that calls in here routes its `service` command to
//! [`up::service`], as `blindswitch` does. `eval --lanes` runs its lanes in this process, each
//! on a bus of its own.

pub mod certs;
pub mod eval;
pub mod host;
mod lanes;
pub mod progress;
pub mod registry;
pub mod up;
