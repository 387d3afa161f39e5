//! Service settings that Rust code sets on the services it starts (a model file, a results
//! database), held as values. They become `--set` text only where they cross to a child
//! process (`BS_SET`), written there as TOML that any path survives: quotes and backslashes
//! escaped, and no `;`, the delimiter of `BS_SET`, left bare.
//!
//! Each service crate builds the settings others may set on it next to its settings struct
//! (e.g. `SupervisorSettings::override_db`), so a key is spelt once, beside the field it
//! names, and a test there reads it back through the struct.

use std::fmt::Write as _;
use std::path::Path;

/// One setting of a service's section of the rig profile, e.g. `[supervisor] db`, with its
/// value.
#[derive(Debug, Clone, PartialEq)]
pub struct Setting {
    /// The profile's section: the service's name.
    pub section: &'static str,
    /// The key in that section: a field of the service's settings struct.
    pub key: &'static str,
    /// The value, as the profile file would hold it.
    pub value: toml::Value,
}

impl Setting {
    /// A setting of any TOML value (`true`, `2.0`, `"wall"`).
    pub fn new(section: &'static str, key: &'static str, value: impl Into<toml::Value>) -> Self {
        Self { section, key, value: value.into() }
    }

    /// A setting whose value is a file or folder. A path that is not UTF-8 is written with
    /// its invalid bytes replaced, as the profile's own TOML could not hold it either.
    pub fn path(section: &'static str, key: &'static str, path: &Path) -> Self {
        Self::new(section, key, path.to_string_lossy().into_owned())
    }

    /// The `--set` form, `SECTION.KEY=VALUE`, that [`RigProfile::set`](crate::RigProfile::set)
    /// reads back to this setting.
    pub fn to_assignment(&self) -> String {
        format!("{}.{}={}", self.section, self.key, toml_text(&self.value))
    }
}

/// A TOML value as inline text without a bare `;`: strings are written as basic strings with
/// `;` as `\u003B`, which `toml` reads back as `;`.
fn toml_text(value: &toml::Value) -> String {
    match value {
        toml::Value::String(s) => {
            let mut out = String::with_capacity(s.len() + 2);
            out.push('"');
            for c in s.chars() {
                match c {
                    '"' => out.push_str("\\\""),
                    '\\' => out.push_str("\\\\"),
                    ';' => out.push_str("\\u003B"),
                    c if c.is_control() => {
                        let _ = write!(out, "\\u{:04X}", u32::from(c));
                    }
                    c => out.push(c),
                }
            }
            out.push('"');
            out
        }
        toml::Value::Array(items) => {
            format!("[{}]", items.iter().map(toml_text).collect::<Vec<_>>().join(", "))
        }
        toml::Value::Table(table) => format!(
            "{{ {} }}",
            table
                .iter()
                .map(|(k, v)| format!("{} = {}", toml_text(&toml::Value::String(k.clone())), toml_text(v)))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        scalar => scalar.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RigProfile;

    fn read_back(setting: &Setting) -> toml::Value {
        let mut profile = RigProfile::load("sim").expect("the sim profile loads");
        profile.set(&setting.to_assignment()).expect("an assignment it wrote is read");
        let section: toml::Table = profile.section(setting.section).expect("the section reads");
        section.get(setting.key).cloned().expect("the key is set")
    }

    #[test]
    fn any_path_survives_the_trip_through_set_text() {
        for path in [
            "/tmp/results.sqlite",
            "/tmp/a;b/results.sqlite",
            "C:\\runs\\\"quoted\"\\db.sqlite",
            "/tmp/with 'single' quotes and = signs/x",
            "/tmp/tab\there/ünïcode",
        ] {
            let setting = Setting::path("supervisor", "db", Path::new(path));
            assert!(!setting.to_assignment().contains(';'), "{}", setting.to_assignment());
            assert_eq!(read_back(&setting), toml::Value::String(path.into()), "{path}");
        }
    }

    #[test]
    fn scalars_arrays_and_tables_read_back_as_themselves() {
        let mut table = toml::Table::new();
        table.insert("a;b".into(), toml::Value::Integer(3));
        for value in [
            toml::Value::Boolean(false),
            toml::Value::Float(2.5),
            toml::Value::Integer(-7),
            toml::Value::Array(vec!["tactile/raw".into(), "x;y".into()]),
            toml::Value::Table(table),
        ] {
            assert_eq!(read_back(&Setting::new("world", "k", value.clone())), value);
        }
    }
}
