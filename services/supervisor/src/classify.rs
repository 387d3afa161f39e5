//! The outcome of a trial from what the supervisor sees, in trial time (docs/reference.md):
//! complete (opened, at rest within a short window and still at rest at the end), partial
//! (opened, the motion went on), failure (not opened within the limit). Pure: fed with
//! stamped observations, it gives the same verdict however fast the simulation runs.

use crate::protocol::Thresholds;

pub use blindswitch_schemas::control::Outcome;

/// The decision, once there is one.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// Outcome.
    pub outcome: Outcome,
    /// Trial time the cap opened.
    pub opened_s: Option<f64>,
    /// Trial time the hand came to rest after opening.
    pub rest_s: Option<f64>,
    /// Trial time the trial ended.
    pub duration_s: f64,
    /// Why.
    pub reason: String,
}

/// Follows one trial.
#[derive(Debug, Clone)]
pub struct Judge {
    limit_s: f64,
    th: Thresholds,
    now: f64,
    opened_at: Option<f64>,
    still_since: Option<f64>,
    rest_at: Option<f64>,
    moved_after_rest: bool,
}

impl Judge {
    /// A judge for a trial limit and thresholds.
    pub fn new(limit_s: f64, th: Thresholds) -> Self {
        Self {
            limit_s,
            th,
            now: 0.0,
            opened_at: None,
            still_since: None,
            rest_at: None,
            moved_after_rest: false,
        }
    }

    /// A world observation at trial time `t`.
    pub fn world(&mut self, t: f64, opened: bool) {
        self.now = self.now.max(t);
        if opened && self.opened_at.is_none() && t <= self.limit_s {
            self.opened_at = Some(t);
        }
    }

    /// A hand observation at trial time `t`: the largest joint speed.
    pub fn hand(&mut self, t: f64, max_speed: f64) {
        self.now = self.now.max(t);
        if self.opened_at.is_none() {
            return;
        }
        if max_speed < self.th.rest_speed_rad_s {
            let since = *self.still_since.get_or_insert(t);
            if self.rest_at.is_none() && t - since >= self.th.rest_hold_s - 1e-9 {
                self.rest_at = Some(since);
            }
        } else {
            self.still_since = None;
            if self.rest_at.is_some() {
                self.moved_after_rest = true;
            }
        }
    }

    /// The latest trial time seen.
    pub fn now(&self) -> f64 {
        self.now
    }

    /// The verdict, once the trial is decided.
    pub fn verdict(&self) -> Option<Verdict> {
        match self.opened_at {
            None if self.now >= self.limit_s - 1e-9 => Some(Verdict {
                outcome: Outcome::Failure,
                opened_s: None,
                rest_s: None,
                duration_s: self.limit_s,
                reason: format!("the cap was not open after {} s", self.limit_s),
            }),
            None => None,
            Some(o) if self.now >= o + self.th.observe_s - 1e-9 => {
                let in_window = self.rest_at.is_some_and(|r| r - o <= self.th.rest_window_s + 1e-9);
                let (outcome, reason) = match (in_window, self.moved_after_rest) {
                    (true, false) => {
                        (Outcome::Complete, "opened; the hand came to rest and stayed".to_owned())
                    }
                    (true, true) => {
                        (Outcome::Partial, "opened; the hand came to rest, then moved again".to_owned())
                    }
                    (false, _) => (
                        Outcome::Partial,
                        format!("opened; the hand was not at rest within {} s", self.th.rest_window_s),
                    ),
                };
                Some(Verdict {
                    outcome,
                    opened_s: Some(o),
                    rest_s: self.rest_at,
                    duration_s: o + self.th.observe_s,
                    reason,
                })
            }
            Some(_) => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TH: Thresholds =
        Thresholds { rest_speed_rad_s: 0.1, rest_hold_s: 1.0, rest_window_s: 3.0, observe_s: 5.0 };

    fn run(open_at: Option<f64>, speed: impl Fn(f64) -> f64) -> Verdict {
        let mut j = Judge::new(90.0, TH);
        for k in 0..=20_000 {
            let t = k as f64 * 0.01;
            j.world(t, open_at.is_some_and(|o| t >= o));
            j.hand(t, speed(t));
            if let Some(v) = j.verdict() {
                return v;
            }
        }
        unreachable!("every trial is decided by 90 s + observation")
    }

    #[test]
    fn never_opened_is_a_failure_at_exactly_the_limit() {
        let v = run(None, |_| 1.0);
        assert_eq!(v.outcome, Outcome::Failure);
        assert_eq!(v.duration_s, 90.0);
    }

    #[test]
    fn opened_then_still_is_complete_and_moving_on_is_partial() {
        let v = run(Some(20.0), |t| if t < 21.0 { 1.0 } else { 0.01 });
        assert_eq!(v.outcome, Outcome::Complete, "{v:?}");
        assert_eq!(v.opened_s, Some(20.0));
        assert!((v.rest_s.unwrap() - 21.0).abs() < 1e-9);
        assert_eq!(run(Some(20.0), |_| 1.0).outcome, Outcome::Partial);
        let v = run(Some(20.0), |t| if (21.0..23.0).contains(&t) { 0.0 } else { 1.0 });
        assert_eq!(v.outcome, Outcome::Partial);
        assert!(v.reason.contains("moved again"));
        assert_eq!(
            run(Some(20.0), |t| if t < 24.5 { 1.0 } else { 0.0 }).outcome,
            Outcome::Partial,
            "rest too late"
        );
    }
}
