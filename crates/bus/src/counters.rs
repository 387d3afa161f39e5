//! Message counters (and step times) of a service, answered as JSON on `bs/<rig>/<service>/stats`.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Duration;

use serde::{Deserialize, Serialize};

/// Counters of one service, shared by all its publishers and subscribers.
#[derive(Debug, Default)]
pub struct Counters {
    received: AtomicU64,
    published: AtomicU64,
    malformed: AtomicU64,
    overflow: AtomicU64,
    steps: AtomicU64,
    step_us: Mutex<Samples>,
}

/// A copy of [`Counters`] at one moment; the JSON shape of the stats query.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CounterSnapshot {
    /// Messages decoded and handed to the service.
    pub received: u64,
    /// Messages published.
    pub published: u64,
    /// Messages dropped because they did not decode as their topic's type.
    pub malformed: u64,
    /// Messages dropped because the service's queue was full.
    pub overflow: u64,
    /// Steps of the service's computation timed (the encoder: a tactile frame to its
    /// features; the policy: a tick's inputs to its command); 0 for a service that times none.
    #[serde(default)]
    pub steps: u64,
    /// Median and 99th percentile of those steps' wall time, in microseconds, over the newest
    /// [`Samples::MAX`] of them.
    #[serde(default)]
    pub step_us: Spread,
}

/// One line for logs: the message counts, and the step times where the service times any.
impl std::fmt::Display for CounterSnapshot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "received {}, published {}, malformed {}, overflow {}",
            self.received, self.published, self.malformed, self.overflow
        )?;
        if self.steps > 0 {
            write!(
                f,
                ", {} steps of median {:.1} us, p99 {:.1} us",
                self.steps, self.step_us.median, self.step_us.p99
            )?;
        }
        Ok(())
    }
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
    /// Times one step of the service's computation (what [`CounterSnapshot::steps`] says).
    pub fn add_step(&self, took: Duration) {
        self.steps.fetch_add(1, Ordering::Relaxed);
        self.step_us.lock().unwrap_or_else(|e| e.into_inner()).push(took.as_secs_f64() * 1e6);
    }
    /// The current values.
    pub fn snapshot(&self) -> CounterSnapshot {
        CounterSnapshot {
            received: self.received.load(Ordering::Relaxed),
            published: self.published.load(Ordering::Relaxed),
            malformed: self.malformed.load(Ordering::Relaxed),
            overflow: self.overflow.load(Ordering::Relaxed),
            steps: self.steps.load(Ordering::Relaxed),
            step_us: self.step_us.lock().unwrap_or_else(|e| e.into_inner()).spread(),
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
    fn timed_steps_show_in_the_snapshot_and_its_json() {
        let c = Counters::default();
        assert_eq!((c.snapshot().steps, c.snapshot().step_us), (0, Spread::default()));
        for us in 1..=100 {
            c.add_step(Duration::from_micros(us));
        }
        let s = c.snapshot();
        assert_eq!(s.steps, 100);
        assert_eq!(
            s.to_string(),
            "received 0, published 0, malformed 0, overflow 0, 100 steps of median 51.0 us, p99 99.0 us"
        );
        assert!(!Counters::default().snapshot().to_string().contains("steps"));
        assert!((s.step_us.median - 51.0).abs() < 1e-6 && (s.step_us.p99 - 99.0).abs() < 1e-6, "{s:?}");
        let back: CounterSnapshot = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
        assert_eq!(back, s);
        // A service of before the step times answers without them.
        let old: CounterSnapshot =
            serde_json::from_str(r#"{"received":1,"published":2,"malformed":0,"overflow":0}"#).unwrap();
        assert_eq!((old.published, old.steps), (2, 0));
    }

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
