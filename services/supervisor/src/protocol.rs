//! Evaluation protocols (`deploy/protocols/*.toml`) and the trials they plan.

use serde::{Deserialize, Serialize};

/// A protocol file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Protocol {
    /// Name (stored with every trial).
    pub name: String,
    /// World seed of the first trial; trial k gets `seed + k`.
    #[serde(default)]
    pub seed: u64,
    /// Time limits.
    pub limits: Limits,
    /// Outcome thresholds.
    pub classify: Thresholds,
    /// Object sets.
    pub set: Vec<ObjectSet>,
}

/// Time limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Trial time within which the cap must open, seconds (90 in the paper).
    pub trial_s: f64,
}

/// Thresholds of the outcome classification (docs/reference.md, the evaluation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Thresholds {
    /// At rest: every joint speed below this, rad/s.
    pub rest_speed_rad_s: f64,
    /// ... for at least this long, s.
    pub rest_hold_s: f64,
    /// Complete: at rest within this long after opening, s.
    pub rest_window_s: f64,
    /// Observation after opening, s.
    pub observe_s: f64,
}

/// A set of bottles tried at the same positions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSet {
    /// `trained` or `untrained` (Table I's columns).
    pub name: String,
    /// Catalog names.
    pub objects: Vec<String>,
    /// Start offsets from the openable window's centre, metres.
    pub positions_m: Vec<f64>,
    /// Trials per bottle and position.
    pub repetitions: u32,
}

/// One planned trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannedTrial {
    /// Index in the protocol.
    pub index: usize,
    /// Set name.
    pub set: String,
    /// Bottle.
    pub object: String,
    /// Start offset, metres.
    pub position_m: f64,
    /// Repetition (0-based).
    pub repetition: u32,
    /// World seed.
    pub seed: u64,
}

impl PlannedTrial {
    /// What identifies the trial across runs (with the protocol and the model): resuming skips
    /// the planned trials whose key is stored with an outcome.
    pub fn key(&self) -> String {
        format!("{}/{}/{}/{}", self.set, self.object, position_key(self.position_m), self.repetition)
    }
}

/// A start offset as trial keys print it (0.1 mm): two offsets that print alike are one slot.
pub fn position_key(m: f64) -> String {
    format!("{m:+.4}")
}

/// The most trials a protocol may plan: far beyond any evaluation (the paper's is 68), and a
/// bound on what a protocol file can make the supervisor plan and hold in memory.
pub const MAX_TRIALS: u64 = 100_000;
/// The longest time a protocol may set for a trial or a threshold, seconds (an hour).
pub const MAX_SECONDS: f64 = 3600.0;
/// The farthest start offset a protocol may name, metres (the hand holds a bottle within
/// a few centimetres of its window).
pub const MAX_OFFSET_M: f64 = 0.1;

/// A protocol could not be read.
#[derive(Debug, thiserror::Error)]
#[error("protocol {origin}: {field}: {reason}")]
pub struct ProtocolError {
    /// Where it came from.
    pub origin: String,
    /// The field (path in the TOML).
    pub field: String,
    /// What is wrong.
    pub reason: String,
}

impl Protocol {
    /// Parses a protocol; errors name the field.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ProtocolError> {
        let err = |field: String, reason: String| ProtocolError { origin: origin.to_owned(), field, reason };
        let p: Protocol = toml::from_str(text).map_err(|e| err(String::from("(file)"), e.to_string()))?;
        let c = &p.classify;
        for (field, v) in [
            ("limits.trial_s", p.limits.trial_s),
            ("classify.rest_hold_s", c.rest_hold_s),
            ("classify.rest_window_s", c.rest_window_s),
            ("classify.observe_s", c.observe_s),
        ] {
            if v.is_nan() || v <= 0.0 || v > MAX_SECONDS {
                return Err(err(field.into(), format!("{v} must be a time from above 0 to {MAX_SECONDS} s")));
            }
        }
        if !c.rest_speed_rad_s.is_finite() || c.rest_speed_rad_s <= 0.0 {
            return Err(err(
                "classify.rest_speed_rad_s".into(),
                format!("{} must be a positive speed", c.rest_speed_rad_s),
            ));
        }
        if p.set.is_empty() {
            return Err(err("set".into(), "no [[set]]: the protocol plans no trial".into()));
        }
        let mut trials: u64 = 0;
        for (i, s) in p.set.iter().enumerate() {
            if s.objects.is_empty() || s.positions_m.is_empty() || s.repetitions == 0 {
                return Err(err(
                    format!("set[{i}]"),
                    "needs objects, positions_m and repetitions > 0".into(),
                ));
            }
            // Two positions the trial key prints alike would be one trial to the store.
            let mut printed = std::collections::BTreeMap::new();
            for (j, &m) in s.positions_m.iter().enumerate() {
                if m.is_nan() || m.abs() > MAX_OFFSET_M {
                    return Err(err(
                        format!("set[{i}].positions_m[{j}]"),
                        format!("{m} m is not an offset within +-{MAX_OFFSET_M} m"),
                    ));
                }
                if let Some(k) = printed.insert(position_key(m), j) {
                    return Err(err(
                        format!("set[{i}].positions_m[{j}]"),
                        format!("{m} m is {} m at the stored precision of 0.1 mm, as positions_m[{k}] is: two trials would be one", position_key(m)),
                    ));
                }
            }
            let mut names = std::collections::BTreeSet::new();
            for (j, o) in s.objects.iter().enumerate() {
                if !names.insert(o) {
                    return Err(err(format!("set[{i}].objects[{j}]"), format!("{o:?} is listed twice")));
                }
            }
            trials = (s.objects.len() as u64)
                .saturating_mul(s.positions_m.len() as u64)
                .saturating_mul(u64::from(s.repetitions))
                .saturating_add(trials);
            if trials > MAX_TRIALS {
                return Err(err(
                    format!("set[{i}].repetitions"),
                    format!("the protocol would plan {trials} trials or more; at most {MAX_TRIALS}"),
                ));
            }
        }
        Ok(p)
    }

    /// Refuses a protocol that names a bottle the world cannot be reset to (`known`: the
    /// world's catalog), before any trial runs, naming the field, the name and the known ones.
    pub fn check_objects(&self, known: &[String], origin: &str) -> Result<(), ProtocolError> {
        for (i, s) in self.set.iter().enumerate() {
            for (j, o) in s.objects.iter().enumerate() {
                if !known.contains(o) {
                    return Err(ProtocolError {
                        origin: origin.to_owned(),
                        field: format!("set[{i}].objects[{j}]"),
                        reason: format!("{o:?} is not a bottle of this world (it has: {})", known.join(", ")),
                    });
                }
            }
        }
        Ok(())
    }

    /// Every trial, in order: set by set, bottle by bottle, position by position, repetition.
    pub fn plan(&self) -> Vec<PlannedTrial> {
        let mut out = Vec::new();
        for s in &self.set {
            for o in &s.objects {
                for &p in &s.positions_m {
                    for r in 0..s.repetitions {
                        let index = out.len();
                        out.push(PlannedTrial {
                            index,
                            set: s.name.clone(),
                            object: o.clone(),
                            position_m: p,
                            repetition: r,
                            seed: self.seed + index as u64,
                        });
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_protocol_plans_32_trained_and_36_untrained_trials() {
        let p = Protocol::parse(include_str!("../../../deploy/protocols/paper.toml"), "paper.toml").unwrap();
        let plan = p.plan();
        assert_eq!(plan.iter().filter(|t| t.set == "trained").count(), 32);
        assert_eq!(plan.iter().filter(|t| t.set == "untrained").count(), 36);
        let keys: std::collections::HashSet<_> = plan.iter().map(|t| t.key()).collect();
        assert_eq!(keys.len(), 68, "every trial has its own key");
        assert_eq!(p.limits.trial_s, 90.0);
    }

    #[test]
    fn the_validation_protocol_shares_no_bottle_offset_or_seed_with_the_paper_protocol() {
        let paper =
            Protocol::parse(include_str!("../../../deploy/protocols/paper.toml"), "paper.toml").unwrap();
        let val =
            Protocol::parse(include_str!("../../../deploy/protocols/validation.toml"), "validation.toml")
                .unwrap();
        let (paper, val) = (paper.plan(), val.plan());
        let seeds =
            |plan: &[PlannedTrial]| plan.iter().map(|t| t.seed).collect::<std::collections::HashSet<_>>();
        assert!(seeds(&paper).is_disjoint(&seeds(&val)), "seeds overlap");
        let untrained: std::collections::HashSet<_> =
            paper.iter().filter(|t| t.set == "untrained").map(|t| t.object.clone()).collect();
        let paper_slots: std::collections::HashSet<_> =
            paper.iter().map(|t| (t.object.clone(), position_key(t.position_m))).collect();
        for t in &val {
            assert!(!untrained.contains(&t.object), "{} is a reported untrained bottle", t.object);
            assert!(
                !paper_slots.contains(&(t.object.clone(), position_key(t.position_m))),
                "{} at {} m is a paper trial",
                t.object,
                t.position_m
            );
            let demos = [-0.03, -0.015, 0.0, 0.015, 0.03];
            assert!(
                demos.iter().all(|d| (d - t.position_m).abs() > 1e-3),
                "{} m is a demonstration offset",
                t.position_m
            );
        }
        assert_eq!(val.iter().filter(|t| t.set == "untrained").count(), 16);
    }

    #[test]
    fn a_bottle_the_world_does_not_have_is_named_with_the_ones_it_has() {
        let p = Protocol::parse(include_str!("../../../deploy/protocols/paper.toml"), "paper.toml").unwrap();
        let mut known: Vec<String> = p.set.iter().flat_map(|s| s.objects.clone()).collect();
        assert!(p.check_objects(&known, "paper.toml").is_ok());
        known.retain(|o| o != "untrained-f");
        let e = p.check_objects(&known, "paper.toml").unwrap_err().to_string();
        assert!(e.starts_with("protocol paper.toml: set[1].objects["), "{e}");
        assert!(e.contains("\"untrained-f\" is not a bottle") && e.contains("trained-a, "), "{e}");
    }

    #[test]
    fn protocols_that_would_exhaust_memory_never_end_or_lose_a_trial_are_refused() {
        let base = include_str!("../../../deploy/protocols/smoke.toml");
        let refused = |from: &str, to: &str, field: &str| {
            assert!(base.contains(from), "smoke.toml has no {from:?}");
            let e = Protocol::parse(&base.replacen(from, to, 1), "x.toml").unwrap_err();
            assert!(e.field.starts_with(field), "{from} -> {to}: {e}");
        };
        Protocol::parse(base, "smoke.toml").unwrap();
        refused("repetitions = 1", "repetitions = 4000000000", "set[0].repetitions");
        refused("observe_s = 5.0", "observe_s = nan", "classify.observe_s");
        refused("observe_s = 5.0", "observe_s = inf", "classify.observe_s");
        refused("trial_s = 90.0", "trial_s = 1e9", "limits.trial_s");
        refused("positions_m = [", "positions_m = [0.00001, 0.00002, ", "set[0].positions_m[1]");
        refused("positions_m = [", "positions_m = [nan, ", "set[0].positions_m[0]");
    }

    #[test]
    fn a_bad_field_is_named() {
        let e = Protocol::parse("name = \"x\"\n[limits]\ntrial_s = -1\n[classify]\nrest_speed_rad_s = 0.1\nrest_hold_s = 1\nrest_window_s = 3\nobserve_s = 5\n[[set]]\nname = \"trained\"\nobjects = [\"trained-a\"]\npositions_m = [0.0]\nrepetitions = 1\n", "x.toml").unwrap_err();
        assert!(e.to_string().contains("limits.trial_s"), "{e}");
    }
}
