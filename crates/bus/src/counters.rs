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
