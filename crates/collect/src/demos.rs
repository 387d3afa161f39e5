//! The demonstration protocol of a rig the teacher cannot see (`collect` on the real and the
//! emulated rig): which bottles go on which markers, how often. As in the paper: 4 bottles x
//! 5 markers x 2 runs. Markers are distances from the index finger, in millimetres, as they
//! are drawn on the rig's base; `window_mm` is the marker at which the bottle sits at the
//! window's centre (where the thumb opens the cap without a slide), measured once on the rig.

use std::path::Path;

use anyhow::{bail, Context};
use blindswitch_sim::Catalog;
use serde::Deserialize;

/// A demonstration protocol file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemoProtocol {
    /// Its name, for the collection's manifest.
    pub name: String,
    /// Catalog names of the bottles, in the order they are demonstrated.
    pub bottles: Vec<String>,
    /// The markers, each a distance from the index finger, in millimetres.
    pub markers_mm: Vec<f64>,
    /// The marker at the window's centre, in millimetres from the index finger.
    pub window_mm: f64,
    /// Runs of each bottle on each marker.
    pub repetitions: u32,
    /// Wall-time limit of one demonstration, in seconds.
    #[serde(default = "default_limit_s")]
    pub limit_s: f64,
}

fn default_limit_s() -> f64 {
    90.0
}

/// One demonstration of a protocol.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedDemo {
    /// Its place in the protocol, from 0.
    pub index: usize,
    /// Its id: the file stem of its recording and the `trial_id` of its events.
    pub name: String,
    /// The bottle.
    pub object: String,
    /// Whether the bottle is of the trained set.
    pub trained: bool,
    /// The marker's name, `M1`.. in protocol order.
    pub marker: String,
    /// The marker, in millimetres from the index finger.
    pub marker_mm: f64,
    /// The bottle's slide offset from the window centre there, in metres.
    pub offset_m: f64,
    /// Which run of this bottle and marker.
    pub repetition: u32,
}

impl DemoProtocol {
    /// Reads and checks a protocol file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let p: Self =
            toml::from_str(&text).with_context(|| format!("demonstration protocol {}", path.display()))?;
        let bad = |field: &str, why: String| {
            anyhow::anyhow!("demonstration protocol {}: {field}: {why}", path.display())
        };
        if p.bottles.is_empty() {
            return Err(bad("bottles", "empty".into()));
        }
        if p.markers_mm.is_empty() {
            return Err(bad("markers_mm", "empty".into()));
        }
        if p.repetitions == 0 {
            return Err(bad("repetitions", "0: no demonstration".into()));
        }
        if !(p.limit_s > 0.0 && p.limit_s <= 600.0) {
            return Err(bad("limit_s", format!("{} is outside (0, 600] s", p.limit_s)));
        }
        let range_mm = blindswitch_sim::mjcf::SLIDE_RANGE_M * 1e3;
        for (i, m) in p.markers_mm.iter().enumerate() {
            if !m.is_finite() || (m - p.window_mm).abs() > range_mm {
                return Err(bad(
                    &format!("markers_mm[{i}]"),
                    format!(
                        "{m} mm is {:.1} mm from the window (at {} mm): beyond the slide's +-{range_mm} mm",
                        m - p.window_mm,
                        p.window_mm
                    ),
                ));
            }
        }
        Ok(p)
    }

    /// The demonstrations, bottle by bottle, marker by marker, run by run.
    pub fn plan(&self, catalog: &Catalog) -> anyhow::Result<Vec<PlannedDemo>> {
        let mut plan = Vec::new();
        for object in &self.bottles {
            let Some(bottle) = catalog.get(object) else {
                bail!("demonstration protocol {}: bottles: {object:?} is not in the catalog", self.name)
            };
            for (k, mm) in self.markers_mm.iter().enumerate() {
                for repetition in 0..self.repetitions {
                    let index = plan.len();
                    plan.push(PlannedDemo {
                        index,
                        name: format!("{index:03}-{object}-m{}-r{repetition}", k + 1),
                        object: object.clone(),
                        trained: bottle.trained,
                        marker: format!("M{}", k + 1),
                        marker_mm: *mm,
                        offset_m: (mm - self.window_mm) * 1e-3,
                        repetition,
                    });
                }
            }
        }
        Ok(plan)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_protocol_plans_every_bottle_on_every_marker_and_refuses_a_marker_off_the_slide() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("demos.toml");
        std::fs::write(
            &path,
            "name = \"t\"\nbottles = [\"trained-a\", \"trained-b\"]\nmarkers_mm = [40.0, 55.0]\nwindow_mm = 55.0\nrepetitions = 2\n",
        )
        .unwrap();
        let p = DemoProtocol::load(&path).unwrap();
        let plan = p.plan(&Catalog::embedded()).unwrap();
        assert_eq!(plan.len(), 8);
        assert_eq!(plan[0].name, "000-trained-a-m1-r0");
        assert!((plan[0].offset_m + 0.015).abs() < 1e-12 && plan[3].offset_m == 0.0);
        assert_eq!(
            (plan[7].object.as_str(), plan[7].marker.as_str(), plan[7].repetition),
            ("trained-b", "M2", 1)
        );
        std::fs::write(&path, "name = \"t\"\nbottles = [\"trained-a\"]\nmarkers_mm = [0.0, 90.0]\nwindow_mm = 0.0\nrepetitions = 1\n")
            .unwrap();
        let e = DemoProtocol::load(&path).unwrap_err().to_string();
        assert!(e.contains("markers_mm[1]"), "{e}");
    }
}
