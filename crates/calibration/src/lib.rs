//! A rig's calibration, kept in files the rig profile names (`[calibration]`):
//!
//! - the Allegro Hand's joint zeros: the reference ROS driver's `zero.yaml` (`hand_info` with
//!   the hand's serial, and for hands that keep their zeros off the firmware a `zero` section
//!   of per-joint `encoder_offset` counts and `encoder_direction` / `motor_direction` signs,
//!   set up as in Wonik's "Joint Zeros and Directions" guide);
//! - the uSkin's no-contact baselines, recorded by `blindswitch tactile zero` with the hand
//!   open and nothing touching the skin.
//!
//! The drivers refuse to run on a missing file or on one made for another hand or taxel
//! map, each with one line naming the file and what is wrong; every recording carries both
//! files in its metadata and demonstrations carry [`Calibration::id`], so a dataset never
//! mixes calibrations unknowingly.

use std::path::{Path, PathBuf};

use blindswitch_allegro::RAD_PER_COUNT;
use blindswitch_schemas::layout::{JOINTS, TACTILE_VALUES};
use serde::{Deserialize, Serialize};
use sha2::Digest;

/// The `[calibration]` section of a rig profile: where the rig's calibration files are
/// (relative paths are taken from the working directory). The sim rig has none.
#[derive(Debug, Clone, Default, PartialEq, Eq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationSettings {
    /// The hand's joint zero file (`zero.yaml`).
    pub hand: Option<PathBuf>,
    /// The skin's no-contact baseline file (`blindswitch tactile zero` writes it).
    pub skin: Option<PathBuf>,
}

/// The profile section this crate reads.
pub const SECTION: &str = "calibration";

/// A calibration file that cannot be used. Each names the file; the message is one line.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CalibrationError {
    /// The profile names no file.
    #[error("rig profile {origin}: [calibration] {field} names no file; {hint}")]
    NotConfigured {
        /// The profile.
        origin: String,
        /// `hand` or `skin`.
        field: &'static str,
        /// How to make one.
        hint: &'static str,
    },
    /// The file could not be read.
    #[error("calibration file {path}: {cause}; {hint}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
        /// How to make one.
        hint: &'static str,
    },
    /// The file is not what it should be.
    #[error("calibration file {path}: {field}: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The field.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The file was made for another device.
    #[error("calibration file {path} is for {expected}, but {found}: calibrate this one ({hint})")]
    Mismatch {
        /// The file.
        path: PathBuf,
        /// What the file is for.
        expected: String,
        /// What is there.
        found: String,
        /// How to calibrate.
        hint: &'static str,
    },
}

const HAND_HINT: &str =
    "copy the zero file of this hand's serial from Wonik's allegro_hand_parameters/zero_files (docs/real-rig.md)";
const SKIN_HINT: &str =
    "record one with `blindswitch tactile zero`, the hand open and nothing touching the skin";

/// The hand's joint zeros, from the reference driver's `zero.yaml`.
#[derive(Debug, Clone, PartialEq)]
pub struct JointZeros {
    /// Where it was read from.
    pub path: PathBuf,
    /// The hand's serial number (`hand_info.serial`): the driver checks it against the serial
    /// the hand reports on CAN.
    pub serial: String,
    /// `Right` or `Left` (`hand_info.which_hand`).
    pub which_hand: String,
    /// Per joint, in encoder counts, subtracted from each reading (`zero.encoder_offset`).
    pub encoder_offset: [i32; JOINTS],
    /// Per joint, +1 or -1: the sign of a reading (`zero.encoder_direction`).
    pub encoder_direction: [i8; JOINTS],
    /// Per joint, +1 or -1: the sign of a torque command (`zero.motor_direction`).
    pub motor_direction: [i8; JOINTS],
    /// The file as it is, for recordings' metadata.
    pub text: String,
}

/// The reference files' joint names: `j<finger><joint>`.
fn joint_name(j: usize) -> String {
    format!("j{}{}", j / 4, j % 4)
}

impl JointZeros {
    /// Reads and checks a zero file.
    pub fn load(path: &Path) -> Result<Self, CalibrationError> {
        let text = std::fs::read_to_string(path).map_err(|cause| CalibrationError::Read {
            path: path.to_owned(),
            cause,
            hint: HAND_HINT,
        })?;
        Self::parse(&text, path)
    }

    /// Parses a zero file's text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, CalibrationError> {
        let invalid = |field: &str, reason: String| CalibrationError::Invalid {
            path: path.to_owned(),
            field: field.to_owned(),
            reason,
        };
        let doc: serde_yaml::Value =
            serde_yaml::from_str(text).map_err(|e| invalid("(file)", e.to_string()))?;
        let info = doc.get("hand_info").ok_or_else(|| invalid("hand_info", "missing".into()))?;
        let text_of = |v: &serde_yaml::Value| match v {
            serde_yaml::Value::String(s) => Some(s.clone()),
            serde_yaml::Value::Number(n) => Some(n.to_string()),
            _ => None,
        };
        let serial = info
            .get("serial")
            .and_then(text_of)
            .filter(|s| !s.trim().is_empty())
            .ok_or_else(|| invalid("hand_info.serial", "missing or empty".into()))?;
        let which_hand = info.get("which_hand").and_then(text_of).unwrap_or_else(|| "Right".into());
        if !["Right", "Left"].contains(&which_hand.as_str()) {
            return Err(invalid(
                "hand_info.which_hand",
                format!("{which_hand:?} is neither 'Right' nor 'Left'"),
            ));
        }
        let mut zeros = Self {
            path: path.to_owned(),
            serial,
            which_hand,
            encoder_offset: [0; JOINTS],
            encoder_direction: [1; JOINTS],
            motor_direction: [1; JOINTS],
            text: text.to_owned(),
        };
        // A v4 hand keeps its zeros in firmware: its file has no `zero` section.
        let Some(zero) = doc.get("zero") else { return Ok(zeros) };
        let per_joint = |table: &str| -> Result<[i64; JOINTS], CalibrationError> {
            let t = zero.get(table).ok_or_else(|| invalid(&format!("zero.{table}"), "missing".into()))?;
            let mut out = [0i64; JOINTS];
            for (j, v) in out.iter_mut().enumerate() {
                let field = format!("zero.{table}.{}", joint_name(j));
                *v = t
                    .get(joint_name(j))
                    .and_then(serde_yaml::Value::as_i64)
                    .ok_or_else(|| invalid(&field, "missing or not an integer".into()))?;
            }
            Ok(out)
        };
        let signs = |table: &str| -> Result<[i8; JOINTS], CalibrationError> {
            let v = per_joint(table)?;
            let mut out = [1i8; JOINTS];
            for j in 0..JOINTS {
                out[j] = match v[j] {
                    1 => 1,
                    -1 => -1,
                    other => {
                        return Err(invalid(
                            &format!("zero.{table}.{}", joint_name(j)),
                            format!("{other} is neither +1 nor -1"),
                        ))
                    }
                };
            }
            Ok(out)
        };
        let offsets = per_joint("encoder_offset")?;
        for (j, (offset, read)) in zeros.encoder_offset.iter_mut().zip(offsets).enumerate() {
            *offset = i32::try_from(read).ok().filter(|o| o.abs() <= 32768).ok_or_else(|| {
                invalid(
                    &format!("zero.encoder_offset.{}", joint_name(j)),
                    format!("{read} counts is beyond the encoder's range"),
                )
            })?;
        }
        zeros.encoder_direction = signs("encoder_direction")?;
        zeros.motor_direction = signs("motor_direction")?;
        Ok(zeros)
    }

    /// Refuses a hand whose serial is not the file's.
    pub fn check_serial(&self, serial: &str) -> Result<(), CalibrationError> {
        if serial.trim() == self.serial.trim() {
            return Ok(());
        }
        Err(CalibrationError::Mismatch {
            path: self.path.clone(),
            expected: format!("hand {}", self.serial),
            found: format!("the hand on the bus reports serial {serial}"),
            hint: HAND_HINT,
        })
    }

    /// A joint's angle from the hand's reading: the offset removed, the sign applied.
    pub fn angle_rad(&self, joint: usize, read_rad: f64) -> f64 {
        f64::from(self.encoder_direction[joint])
            * (read_rad - f64::from(self.encoder_offset[joint]) * RAD_PER_COUNT)
    }

    /// A joint's torque as the hand takes it: the motor's sign applied.
    pub fn motor_torque(&self, joint: usize, torque: f64) -> f64 {
        f64::from(self.motor_direction[joint]) * torque
    }
}

/// The skin's no-contact baselines, as `blindswitch tactile zero` records them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SkinBaseline {
    /// Always [`SkinBaseline::FORMAT`].
    pub format: String,
    /// The rig it was recorded on.
    pub rig: String,
    /// The XELA server it was read from.
    pub url: String,
    /// The taxel map it was read through (`[tactile] map`; empty: the built-in one).
    pub map: String,
    /// When, in Unix seconds.
    pub recorded_unix_s: f64,
    /// Frames averaged.
    pub frames: u32,
    /// Per value (taxel-major, x y z), the mean count.
    pub mean_counts: Vec<f64>,
    /// Per value, the standard deviation of the counts over the frames.
    pub std_counts: Vec<f64>,
}

impl SkinBaseline {
    /// The format tag of this version of the file.
    pub const FORMAT: &'static str = "blindswitch skin baseline 1";

    /// Reads and checks a baseline file.
    pub fn load(path: &Path) -> Result<(Self, String), CalibrationError> {
        let text = std::fs::read_to_string(path).map_err(|cause| CalibrationError::Read {
            path: path.to_owned(),
            cause,
            hint: SKIN_HINT,
        })?;
        let invalid = |field: &str, reason: String| CalibrationError::Invalid {
            path: path.to_owned(),
            field: field.to_owned(),
            reason,
        };
        let b: Self = serde_json::from_str(&text).map_err(|e| invalid("(file)", e.to_string()))?;
        if b.format != Self::FORMAT {
            return Err(invalid("format", format!("{:?}, expected {:?}", b.format, Self::FORMAT)));
        }
        for (field, v) in [("mean_counts", &b.mean_counts), ("std_counts", &b.std_counts)] {
            if v.len() != TACTILE_VALUES {
                return Err(invalid(field, format!("{} values, expected {TACTILE_VALUES}", v.len())));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite() || *x < 0.0) {
                return Err(invalid(&format!("{field}[{i}]"), format!("{} is not a count", v[i])));
            }
        }
        Ok((b, text))
    }

    /// Refuses a baseline read through another taxel map than the driver's.
    pub fn check_map(&self, path: &Path, map: &str) -> Result<(), CalibrationError> {
        if self.map == map {
            return Ok(());
        }
        let name = |m: &str| {
            if m.is_empty() {
                "the built-in taxel map".to_owned()
            } else {
                format!("taxel map {m}")
            }
        };
        Err(CalibrationError::Mismatch {
            path: path.to_owned(),
            expected: name(&self.map),
            found: format!("[tactile] map is {}", name(map)),
            hint: SKIN_HINT,
        })
    }
}

/// Both files of a rig, loaded and checked for form (the devices check the rest).
#[derive(Debug, Clone)]
pub struct Calibration {
    /// The hand's joint zeros.
    pub hand: JointZeros,
    /// The skin's baselines.
    pub skin: SkinBaseline,
    /// The skin file's text.
    pub skin_text: String,
    /// The skin file.
    pub skin_path: PathBuf,
}

impl Calibration {
    /// The hand's file of a profile's `[calibration]`, or why there is none.
    pub fn hand_of(settings: &CalibrationSettings, origin: &str) -> Result<JointZeros, CalibrationError> {
        let path = settings.hand.as_ref().ok_or_else(|| CalibrationError::NotConfigured {
            origin: origin.to_owned(),
            field: "hand",
            hint: HAND_HINT,
        })?;
        JointZeros::load(path)
    }

    /// The skin's file of a profile's `[calibration]`, or why there is none.
    pub fn skin_of(
        settings: &CalibrationSettings,
        origin: &str,
    ) -> Result<(SkinBaseline, String, PathBuf), CalibrationError> {
        let path = Self::skin_path(settings, origin)?;
        let (b, text) = SkinBaseline::load(&path)?;
        Ok((b, text, path))
    }

    /// Where a profile's `[calibration]` keeps the skin's file, or why it names none.
    pub fn skin_path(settings: &CalibrationSettings, origin: &str) -> Result<PathBuf, CalibrationError> {
        settings.skin.clone().ok_or_else(|| CalibrationError::NotConfigured {
            origin: origin.to_owned(),
            field: "skin",
            hint: SKIN_HINT,
        })
    }

    /// Both files of a profile's `[calibration]`.
    pub fn load(settings: &CalibrationSettings, origin: &str) -> Result<Self, CalibrationError> {
        let hand = Self::hand_of(settings, origin)?;
        let (skin, skin_text, skin_path) = Self::skin_of(settings, origin)?;
        Ok(Self { hand, skin, skin_text, skin_path })
    }

    /// A short digest of both files' bytes: the same id, the same calibration.
    pub fn id(&self) -> String {
        let mut h = sha2::Sha256::new();
        h.update(self.hand.text.as_bytes());
        h.update([0u8]);
        h.update(self.skin_text.as_bytes());
        h.finalize().iter().take(6).map(|b| format!("{b:02x}")).collect()
    }

    /// What a recording's metadata carries of it.
    pub fn metadata(&self) -> Vec<(String, String)> {
        vec![
            ("calibration".into(), self.id()),
            ("calibration.hand".into(), self.hand.text.clone()),
            ("calibration.hand.path".into(), self.hand.path.display().to_string()),
            ("calibration.skin".into(), self.skin_text.clone()),
            ("calibration.skin.path".into(), self.skin_path.display().to_string()),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEAD: &str = "hand_info:\n serial: 'SAH030C034R'\n which_hand: 'Right'\n version: 3.0\nzero:\n";

    /// A `zero` table of the reference format: joint 0 and 1 as given, the others `rest`.
    fn table(name: &str, first: [&str; 2], rest: &str) -> String {
        let mut t = format!(" {name}:\n");
        for j in 0..JOINTS {
            t.push_str(&format!("  {}: {}\n", joint_name(j), first.get(j).unwrap_or(&rest)));
        }
        t
    }

    fn v3(enc: &str) -> String {
        format!(
            "{HEAD}{}{}{}",
            table("encoder_offset", ["867", "-106"], "0"),
            table("encoder_direction", [enc, "+1"], "+1"),
            table("motor_direction", ["+1", "+1"], "+1")
        )
    }

    #[test]
    fn a_v3_zero_file_gives_offsets_and_directions_and_a_v4_one_only_the_serial() {
        let z = JointZeros::parse(&v3("-1"), Path::new("zero.yaml")).unwrap();
        assert_eq!(z.serial, "SAH030C034R");
        assert_eq!((z.encoder_offset[0], z.encoder_offset[1]), (867, -106));
        assert_eq!((z.encoder_direction[0], z.motor_direction[0]), (-1, 1));
        // The offset comes off the reading before the sign: 867 counts read is the zero.
        assert!(z.angle_rad(0, 867.0 * RAD_PER_COUNT).abs() < 1e-12);
        assert!((z.angle_rad(0, 0.1 + 867.0 * RAD_PER_COUNT) + 0.1).abs() < 1e-12);
        assert_eq!(z.motor_torque(0, 0.3), 0.3);
        let v4 =
            JointZeros::parse("hand_info:\n serial: 'SAH040A080R'\n version: 4.0\n", Path::new("v4.yaml"))
                .unwrap();
        assert_eq!((v4.encoder_offset, v4.encoder_direction), ([0; JOINTS], [1; JOINTS]));
        assert_eq!(v4.angle_rad(5, 0.25), 0.25);
    }

    #[test]
    fn a_bad_zero_file_is_refused_naming_the_field_and_another_hand_naming_both_serials() {
        let err = |text: &str| JointZeros::parse(text, Path::new("z.yaml")).unwrap_err().to_string();
        assert!(err("hand_info:\n which_hand: 'Right'\n").contains("hand_info.serial: missing"));
        assert!(err(&v3("2")).contains("zero.encoder_direction.j00: 2 is neither +1 nor -1"));
        assert!(err(&v3("+1").replacen("  j13: 0\n", "", 1)).contains("zero.encoder_offset.j13"));
        let z = JointZeros::parse("hand_info:\n serial: 'SAH040A080R'\n", Path::new("z.yaml")).unwrap();
        assert!(z.check_serial("SAH040A080R").is_ok());
        let line = z.check_serial("SIM00000").unwrap_err().to_string();
        assert!(
            line.contains("is for hand SAH040A080R") && line.contains("reports serial SIM00000"),
            "{line}"
        );
        assert!(!line.contains('\n'));
    }

    #[test]
    fn a_skin_baseline_reads_back_and_is_refused_for_the_wrong_size_or_map() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("skin.json");
        let mut b = SkinBaseline {
            format: SkinBaseline::FORMAT.into(),
            rig: "emu0".into(),
            url: "ws://127.0.0.1:5000".into(),
            map: String::new(),
            recorded_unix_s: 1.0,
            frames: 100,
            mean_counts: vec![33000.0; TACTILE_VALUES],
            std_counts: vec![1.0; TACTILE_VALUES],
        };
        std::fs::write(&path, serde_json::to_string(&b).unwrap()).unwrap();
        let (back, _) = SkinBaseline::load(&path).unwrap();
        assert_eq!(back, b);
        assert!(back.check_map(&path, "").is_ok());
        assert!(back.check_map(&path, "lab.toml").unwrap_err().to_string().contains("taxel map lab.toml"));
        b.mean_counts.pop();
        std::fs::write(&path, serde_json::to_string(&b).unwrap()).unwrap();
        let e = SkinBaseline::load(&path).unwrap_err().to_string();
        assert!(e.contains("mean_counts: 1103 values, expected 1104"), "{e}");
        let missing = SkinBaseline::load(&dir.path().join("none.json")).unwrap_err().to_string();
        assert!(missing.contains("blindswitch tactile zero"), "{missing}");
    }
}
