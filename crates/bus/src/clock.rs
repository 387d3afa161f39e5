//! Where a service reads the time.
//!
//! Logic never reads the wall directly: it asks its node's [`Clock`]. On the simulated rig
//! the clock is the newest stamp seen on the bus (world-sim is the clock master), so timeouts
//! run in sim time and a 90 s trial can take a few wall seconds; on the real rig it is Unix time.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};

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
