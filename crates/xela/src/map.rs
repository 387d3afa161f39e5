//! Where each XELA sensor's taxels go in the contract's 368-taxel layout.

use std::path::Path;

use blindswitch_schemas::layout::{AXES, PATCHES, SKIN, TACTILE_VALUES, TAXELS};
use serde::Deserialize;

use crate::SensorReading;

/// One sensor's taxels, placed: its taxel `i` is layout taxel `first_taxel + i`.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSpan {
    /// The sensor's id as the server reports it.
    pub id: String,
    /// Its model (checked against the server's when the server gives one).
    #[serde(default)]
    pub model: Option<String>,
    /// Its taxel count.
    pub taxels: usize,
    /// Layout taxel of its taxel 0.
    pub first_taxel: usize,
}

/// The mapping file: every sensor of the skin and where its taxels go.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaxelMap {
    /// The sensors.
    pub sensor: Vec<SensorSpan>,
}

/// A mapping file that cannot be right.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MapError {
    /// The file cannot be read.
    #[error("cannot read the taxel map {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// What the system said.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a map.
    #[error("taxel map {origin}: {reason}")]
    Parse {
        /// The file.
        origin: String,
        /// What is wrong.
        reason: String,
    },
    /// A sensor's span does not fit, or overlaps another's.
    #[error("taxel map {origin}: sensor {id:?}: {reason}")]
    Span {
        /// The file.
        origin: String,
        /// The sensor.
        id: String,
        /// What is wrong.
        reason: String,
    },
}

impl TaxelMap {
    /// The Allegro Hand's skin as one XELA sensor of 368 taxels in layout order.
    pub const EMBEDDED: &'static str = include_str!("../../../deploy/tactile/allegro-uskin.toml");

    /// Reads a mapping file.
    pub fn load(path: &Path) -> Result<Self, MapError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| MapError::Read { path: path.display().to_string(), source })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// The built-in map.
    pub fn embedded() -> Result<Self, MapError> {
        Self::parse(Self::EMBEDDED, "embedded")
    }

    /// Parses and checks a mapping file's text.
    pub fn parse(text: &str, origin: &str) -> Result<Self, MapError> {
        let map: TaxelMap = toml::from_str(text)
            .map_err(|e| MapError::Parse { origin: origin.to_owned(), reason: e.to_string() })?;
        let mut owner: Vec<Option<&str>> = vec![None; TAXELS];
        for s in &map.sensor {
            let bad = |reason: String| MapError::Span { origin: origin.to_owned(), id: s.id.clone(), reason };
            if s.taxels == 0 || s.first_taxel + s.taxels > TAXELS {
                return Err(bad(format!(
                    "taxels {}..{} do not fit the {TAXELS}-taxel layout",
                    s.first_taxel,
                    s.first_taxel + s.taxels
                )));
            }
            for (t, slot) in owner.iter_mut().enumerate().skip(s.first_taxel).take(s.taxels) {
                if let Some(other) = slot {
                    return Err(bad(format!("layout taxel {t} is also sensor {other:?}'s")));
                }
                *slot = Some(&s.id);
            }
        }
        Ok(map)
    }

    /// Layout patches no sensor covers fully (their frames can never be fresh).
    pub fn uncovered_patches(&self) -> Vec<&'static str> {
        let covered =
            |t: usize| self.sensor.iter().any(|s| (s.first_taxel..s.first_taxel + s.taxels).contains(&t));
        SKIN.iter()
            .filter(|p| !(p.first_taxel..p.first_taxel + p.taxels).all(covered))
            .map(|p| p.name)
            .collect()
    }
}

/// What one server message did to the skin frame.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MappedFrame {
    /// Sensors of the map the message did not carry.
    pub missing: Vec<String>,
    /// Sensors the message carried that the map does not know.
    pub unknown: Vec<String>,
    /// Sensors whose taxel count or model is not the map's (not taken).
    pub mismatched: Vec<String>,
}

impl MappedFrame {
    /// True when every sensor of the map came and was taken.
    pub fn is_clean(&self) -> bool {
        self.missing.is_empty() && self.unknown.is_empty() && self.mismatched.is_empty()
    }
}

/// Builds skin frames from server messages: the newest counts of every taxel, and which
/// patches changed since the frame was last taken.
#[derive(Debug, Clone)]
pub struct Assembler {
    map: TaxelMap,
    raw: [u16; TACTILE_VALUES],
    changed: [bool; PATCHES],
    seen: [bool; PATCHES],
    patch_of: Vec<usize>,
}

impl Assembler {
    /// An assembler on `map`; until a sensor reports, its taxels read 0.
    pub fn new(map: TaxelMap) -> Self {
        let mut patch_of = vec![0; TAXELS];
        for (p, patch) in SKIN.iter().enumerate() {
            patch_of[patch.first_taxel..patch.first_taxel + patch.taxels].fill(p);
        }
        Self { map, raw: [0; TACTILE_VALUES], changed: [false; PATCHES], seen: [false; PATCHES], patch_of }
    }

    /// Takes one message's sensors.
    pub fn take(&mut self, sensors: &[SensorReading]) -> MappedFrame {
        let mut report = MappedFrame::default();
        for span in &self.map.sensor {
            let Some(reading) = sensors.iter().find(|r| r.id == span.id) else {
                report.missing.push(span.id.clone());
                continue;
            };
            let model_ok =
                span.model.as_ref().is_none_or(|m| reading.model.is_empty() || *m == reading.model);
            if reading.taxels != span.taxels || !model_ok {
                report.mismatched.push(span.id.clone());
                continue;
            }
            for i in 0..span.taxels {
                let t = span.first_taxel + i;
                let new = &reading.values[AXES * i..AXES * i + AXES];
                let old = &mut self.raw[AXES * t..AXES * t + AXES];
                let p = self.patch_of[t];
                if old != new {
                    old.copy_from_slice(new);
                    self.changed[p] = true;
                }
                self.seen[p] = true;
            }
        }
        report.unknown = sensors
            .iter()
            .filter(|r| !self.map.sensor.iter().any(|s| s.id == r.id))
            .map(|r| r.id.clone())
            .collect();
        report
    }

    /// The frame now, and which patches changed since the last call (then forgotten).
    pub fn frame(&mut self) -> ([u16; TACTILE_VALUES], [bool; PATCHES]) {
        let fresh = std::mem::take(&mut self.changed);
        (self.raw, fresh)
    }

    /// True once every patch has been reported at least once.
    pub fn complete(&self) -> bool {
        self.seen.iter().all(|s| *s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reading(id: &str, taxels: usize, value: u16) -> SensorReading {
        SensorReading { id: id.into(), model: String::new(), taxels, values: vec![value; 3 * taxels] }
    }

    #[test]
    fn the_embedded_map_covers_the_whole_skin_with_one_sensor() {
        let map = TaxelMap::embedded().unwrap();
        assert!(map.uncovered_patches().is_empty());
        assert_eq!(map.sensor.iter().map(|s| s.taxels).sum::<usize>(), TAXELS);
    }

    #[test]
    fn spans_that_overflow_or_overlap_are_refused_by_sensor() {
        let e = TaxelMap::parse("[[sensor]]\nid = \"a\"\ntaxels = 30\nfirst_taxel = 350\n", "m.toml")
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "taxel map m.toml: sensor \"a\": taxels 350..380 do not fit the 368-taxel layout"
        );
        let two = "[[sensor]]\nid = \"a\"\ntaxels = 30\nfirst_taxel = 0\n[[sensor]]\nid = \"b\"\ntaxels = 16\nfirst_taxel = 20\n";
        let e = TaxelMap::parse(two, "m.toml").unwrap_err();
        assert!(e.to_string().contains("sensor \"b\": layout taxel 20 is also sensor \"a\"'s"), "{e}");
        assert!(TaxelMap::parse("[[sensor]]\nid = 1\n", "m.toml").is_err());
    }

    #[test]
    fn modules_land_in_their_patches_and_fresh_flags_follow_changes() {
        // Two modules: the index fingertip (30 taxels, patch 0) and the first index phalanx pad.
        let map = TaxelMap::parse(
            "[[sensor]]\nid = \"1\"\ntaxels = 30\nfirst_taxel = 0\n[[sensor]]\nid = \"2\"\ntaxels = 16\nfirst_taxel = 120\n",
            "two",
        )
        .unwrap();
        assert_eq!(map.uncovered_patches().len(), PATCHES - 2);
        let mut skin = Assembler::new(map);
        let report = skin.take(&[reading("1", 30, 100), reading("2", 16, 200), reading("9", 4, 1)]);
        assert_eq!(report.unknown, vec!["9".to_owned()]);
        let (raw, fresh) = skin.frame();
        assert_eq!(raw[0], 100);
        assert_eq!(raw[3 * 120], 200);
        assert_eq!(raw[3 * 150], 0);
        let patch_120 = SKIN.iter().position(|p| p.first_taxel == 120).unwrap();
        assert!(fresh[0] && fresh[patch_120]);
        assert_eq!(fresh.iter().filter(|f| **f).count(), 2);
        // The same values again: nothing fresh. A sensor missing and one of the wrong size: named.
        let report = skin.take(&[reading("1", 30, 100), reading("2", 15, 7)]);
        assert_eq!(report.mismatched, vec!["2".to_owned()]);
        assert_eq!(skin.frame().1, [false; PATCHES]);
        let report = skin.take(&[reading("2", 16, 201)]);
        assert_eq!(report.missing, vec!["1".to_owned()]);
        assert!(!report.is_clean());
        assert!(skin.frame().1[patch_120]);
    }
}
