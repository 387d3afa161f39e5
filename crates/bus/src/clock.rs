//! Where a service reads the time.
//!
//! Decisions about a trial or a demonstration run on sim time: the stamps of the messages
//! themselves, or a node's [`Clock`] (on the simulated rig the newest stamp seen on the bus,
//! world being the clock master; on the real rig Unix time). The wall clock is read only
//! through this module ([`wall_instant`], [`wall_time`], [`wall_ns`]), for questions about the
//! machine: deadlines, timeouts, stalls, flush intervals, progress and dates. Everywhere else
//! `Instant::now` and `SystemTime::now` are refused by clippy (clippy.toml).
#![allow(clippy::disallowed_methods, reason = "the one module that reads the wall clock")]

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use crate::profile::ClockMode;

/// A service's clock.
#[derive(Debug, Clone)]
pub enum Clock {
    /// Unix time in nanoseconds.
    Wall,
    /// The newest message stamp observed, in nanoseconds.
    Sim(Arc<AtomicU64>),
}

impl Clock {
    /// The clock of a rig's clock mode.
    pub fn new(mode: ClockMode) -> Self {
        match mode {
            ClockMode::Wall => Clock::Wall,
            ClockMode::Sim => Clock::Sim(Arc::new(AtomicU64::new(0))),
        }
    }

    /// Now, in nanoseconds.
    pub fn now_ns(&self) -> u64 {
        match self {
            Clock::Wall => wall_ns(),
            Clock::Sim(latest) => latest.load(Ordering::Acquire),
        }
    }

    /// Feeds a received message's stamp; sim time never runs backwards.
    pub fn observe(&self, stamp_ns: u64) {
        if let Clock::Sim(latest) = self {
            latest.fetch_max(stamp_ns, Ordering::AcqRel);
        }
    }
}

/// Unix time in nanoseconds. Only for wall-clock rigs, logs and benchmarks, never for sim logic.
pub fn wall_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

/// The machine's monotonic clock now: for deadlines, timeouts and elapsed wall time.
pub fn wall_instant() -> Instant {
    Instant::now()
}

/// The date and time now: for file names, run ids and `finished_at`.
pub fn wall_time() -> SystemTime {
    SystemTime::now()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_time_follows_the_newest_stamp_and_never_goes_back() {
        let clock = Clock::new(ClockMode::Sim);
        assert_eq!(clock.now_ns(), 0);
        clock.observe(5_000);
        clock.observe(3_000);
        assert_eq!(clock.now_ns(), 5_000);
    }

    #[test]
    fn wall_time_ignores_stamps() {
        let clock = Clock::new(ClockMode::Wall);
        clock.observe(1);
        assert!(clock.now_ns() > 1_600_000_000_000_000_000);
    }
}
