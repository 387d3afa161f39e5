//! Message counters of a service, answered as JSON on `bs/<rig>/<service>/stats`.

use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

/// Counters of one service, shared by all its publishers and subscribers.
#[derive(Debug, Default)]
pub struct Counters {
    received: AtomicU64,
    published: AtomicU64,
    malformed: AtomicU64,
    overflow: AtomicU64,
}

/// A copy of [`Counters`] at one moment; the JSON shape of the stats query.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CounterSnapshot {
    /// Messages decoded and handed to the service.
    pub received: u64,
    /// Messages published.
    pub published: u64,
    /// Messages dropped because they did not decode as their topic's type.
    pub malformed: u64,
    /// Messages dropped because the service's queue was full.
    pub overflow: u64,
}

impl Counters {
    /// Counts one decoded message.
    pub fn add_received(&self) {
        self.received.fetch_add(1, Ordering::Relaxed);
    }
    /// Counts one published message.
    pub fn add_published(&self) {
        self.published.fetch_add(1, Ordering::Relaxed);
    }
    /// Counts one malformed message.
    pub fn add_malformed(&self) {
        self.malformed.fetch_add(1, Ordering::Relaxed);
    }
    /// Counts one message dropped for a full queue.
    pub fn add_overflow(&self) {
        self.overflow.fetch_add(1, Ordering::Relaxed);
    }
    /// The current values.
    pub fn snapshot(&self) -> CounterSnapshot {
        CounterSnapshot {
            received: self.received.load(Ordering::Relaxed),
            published: self.published.load(Ordering::Relaxed),
            malformed: self.malformed.load(Ordering::Relaxed),
            overflow: self.overflow.load(Ordering::Relaxed),
        }
    }
}

/// The newest samples of a figure a service reports about itself (a loop period, a latency),
/// bounded, for their median and 99th percentile.
#[derive(Debug, Clone, Default)]
pub struct Samples(Vec<f64>);

/// Median and 99th percentile of [`Samples`], in their unit.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// Median.
    pub median: f64,
    /// 99th percentile.
    pub p99: f64,
}

impl Samples {
    /// Samples kept; beyond it the oldest half is forgotten.
    pub const MAX: usize = 1 << 16;

    /// Adds a sample.
    pub fn push(&mut self, value: f64) {
        if self.0.len() == Self::MAX {
            self.0.drain(..Self::MAX / 2);
        }
        self.0.push(value);
    }

    /// Median and 99th percentile (zeros before the first sample).
    pub fn spread(&self) -> Spread {
        if self.0.is_empty() {
            return Spread::default();
        }
        let mut v = self.0.clone();
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Spread { median: at(0.5), p99: at(0.99) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_give_median_and_p99_and_stay_bounded() {
        let mut s = Samples::default();
        assert_eq!(s.spread(), Spread::default());
        for i in 1..=100 {
            s.push(f64::from(i));
        }
        assert_eq!(s.spread(), Spread { median: 51.0, p99: 99.0 });
        for _ in 0..Samples::MAX {
            s.push(1.0);
        }
        assert!(s.0.len() <= Samples::MAX);
        assert_eq!(s.spread().median, 1.0);
    }
}
