//! The object catalog: the bottles the rig can hold (`deploy/objects/catalog.toml`).

use serde::Deserialize;

/// The catalog compiled into the binary.
pub const EMBEDDED: &str = include_str!("../../../deploy/objects/catalog.toml");

/// One bottle.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bottle {
    /// Catalog name.
    pub name: String,
    /// True for the bottles the demonstrations use.
    pub trained: bool,
    /// Radius of the body and the lid, in metres.
    pub radius_m: f64,
    /// Length of the body, in metres.
    pub length_m: f64,
    /// How far the lid's lip hangs below the body, in metres.
    pub lid_tab_m: f64,
    /// Mass of the body, in kilograms.
    pub mass_kg: f64,
    /// Sliding friction coefficient of its surface.
    pub friction: f64,
    /// Push on the lid lip, along its opening direction, that breaks the detent, in newtons.
    pub lid_force_n: f64,
    /// Force it takes to slide the bottle along its axis, in newtons.
    pub slide_friction_n: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CatalogFile {
    /// `"built-in"`: the file's bottles come after the built-in catalog's.
    #[serde(default)]
    extends: Option<String>,
    bottle: Vec<Bottle>,
}

/// The value of `extends` that adds a file's bottles to the built-in catalog.
pub const EXTENDS_BUILT_IN: &str = "built-in";

/// The catalog could not be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("object catalog {origin}: {reason}")]
pub struct CatalogError {
    /// The file, or `embedded`.
    pub origin: String,
    /// What is wrong.
    pub reason: String,
}

/// The bottles of a catalog.
#[derive(Debug, Clone, PartialEq)]
pub struct Catalog {
    /// Every bottle, in file order.
    pub bottles: Vec<Bottle>,
}

impl Catalog {
    /// The catalog compiled into the binary.
    pub fn embedded() -> Self {
        // The embedded text is checked by a unit test, so this cannot fail in a release.
        Self::parse("embedded", EMBEDDED).unwrap_or_else(|e| unreachable!("{e}"))
    }

    /// Reads a catalog file.
    pub fn load(path: &std::path::Path) -> Result<Self, CatalogError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| CatalogError { origin: origin.clone(), reason: format!("cannot read it: {e}") })?;
        Self::parse(&origin, &text)
    }

    /// The catalog a rig profile names, or the built-in one.
    pub fn of_rig(path: Option<&std::path::Path>) -> Result<Self, CatalogError> {
        path.map_or_else(|| Ok(Self::embedded()), Self::load)
    }

    /// Parses catalog text; `origin` names it in errors.
    pub fn parse(origin: &str, text: &str) -> Result<Self, CatalogError> {
        let err = |reason: String| CatalogError { origin: origin.to_owned(), reason };
        let file: CatalogFile = toml::from_str(text).map_err(|e| err(e.to_string()))?;
        if file.bottle.is_empty() {
            return Err(err("no [[bottle]]".into()));
        }
        let base = match file.extends.as_deref() {
            None => Vec::new(),
            Some(EXTENDS_BUILT_IN) => Self::embedded().bottles,
            Some(other) => {
                return Err(err(format!(
                    "extends = {other:?}: the one catalog a file can extend is {EXTENDS_BUILT_IN:?}"
                )))
            }
        };
        for (i, b) in file.bottle.iter().enumerate() {
            if b.name.is_empty() || b.name.contains(char::is_whitespace) {
                return Err(err(format!("bottle[{i}]: name {:?} must be one word", b.name)));
            }
            if let Some(j) = file.bottle[..i].iter().position(|o| o.name == b.name) {
                return Err(err(format!("bottle[{i}]: name {:?} is bottle[{j}]'s too", b.name)));
            }
            if base.iter().any(|o| o.name == b.name) {
                return Err(err(format!("bottle[{i}]: name {:?} is a built-in bottle's too", b.name)));
            }
            let checks = [
                ("radius_m", b.radius_m, 0.01, 0.04),
                ("length_m", b.length_m, 0.08, 0.30),
                ("lid_tab_m", b.lid_tab_m, 0.004, 0.02),
                ("mass_kg", b.mass_kg, 0.01, 1.0),
                ("friction", b.friction, 0.1, 2.0),
                ("lid_force_n", b.lid_force_n, 0.1, 5.0),
                ("slide_friction_n", b.slide_friction_n, 0.0, 3.0),
            ];
            if let Some((field, value, lo, hi)) = crate::first_out_of_range(checks) {
                return Err(err(format!(
                    "bottle[{i}] ({}): {field} = {value} is outside {lo}..{hi}",
                    b.name
                )));
            }
        }
        Ok(Self { bottles: base.into_iter().chain(file.bottle).collect() })
    }

    /// A bottle by name.
    pub fn get(&self, name: &str) -> Option<&Bottle> {
        self.bottles.iter().find(|b| b.name == name)
    }

    /// The bottles of one set (trained or untrained).
    pub fn set(&self, trained: bool) -> impl Iterator<Item = &Bottle> {
        self.bottles.iter().filter(move |b| b.trained == trained)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_catalog_has_4_trained_and_6_untrained_bottles() {
        let c = Catalog::parse("embedded", EMBEDDED).unwrap();
        assert_eq!(c.set(true).count(), 4);
        assert_eq!(c.set(false).count(), 6);
        assert!(c.get("trained-a").is_some());
    }

    #[test]
    fn an_out_of_range_value_names_the_bottle_and_field() {
        let text = EMBEDDED.replacen("radius_m = 0.025", "radius_m = 0.5", 1);
        let e = Catalog::parse("x.toml", &text).unwrap_err().to_string();
        assert!(e.contains("x.toml") && e.contains("trained-a") && e.contains("radius_m"), "{e}");
    }

    #[test]
    fn a_lab_catalog_file_loads_and_its_mistakes_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("lab.toml");
        let lab = EMBEDDED.replacen("name = \"trained-a\"", "name = \"lab-shampoo\"", 1);
        std::fs::write(&path, &lab).unwrap();
        let c = Catalog::of_rig(Some(&path)).unwrap();
        assert!(c.get("lab-shampoo").is_some() && c.get("trained-a").is_none());
        assert_eq!(Catalog::of_rig(None).unwrap(), Catalog::embedded());
        let twice = EMBEDDED.replacen("name = \"trained-b\"", "name = \"trained-a\"", 1);
        let e = Catalog::parse("lab.toml", &twice).unwrap_err().to_string();
        assert_eq!(e, "object catalog lab.toml: bottle[1]: name \"trained-a\" is bottle[0]'s too");
        let typo = EMBEDDED.replacen("mass_kg", "mass_g", 1);
        let e = Catalog::parse("lab.toml", &typo).unwrap_err().to_string();
        assert!(e.contains("lab.toml") && e.contains("mass_g"), "{e}");
        let e = Catalog::load(&dir.path().join("none.toml")).unwrap_err().to_string();
        assert!(e.contains("none.toml: cannot read it"), "{e}");
    }

    #[test]
    fn a_catalog_that_extends_the_built_in_one_adds_its_bottles_after_them() {
        let stress = Catalog::parse("stress.toml", STRESS).unwrap();
        let built_in = Catalog::embedded().bottles;
        assert_eq!(stress.bottles[..built_in.len()], built_in[..]);
        let added: Vec<&str> = stress.bottles[built_in.len()..].iter().map(|b| b.name.as_str()).collect();
        assert_eq!(added, ["stress-k", "stress-l", "stress-m", "stress-n"]);
        assert!(stress.bottles[built_in.len()..].iter().all(|b| !b.trained));

        let clash = STRESS.replacen("name = \"stress-k\"", "name = \"trained-a\"", 1);
        let e = Catalog::parse("lab.toml", &clash).unwrap_err().to_string();
        assert_eq!(e, "object catalog lab.toml: bottle[0]: name \"trained-a\" is a built-in bottle's too");
        let other = STRESS.replacen("\"built-in\"", "\"paper\"", 1);
        let e = Catalog::parse("lab.toml", &other).unwrap_err().to_string();
        assert!(e.contains("extends = \"paper\"") && e.contains("\"built-in\""), "{e}");
    }

    /// The stress catalog of `deploy/objects/`.
    const STRESS: &str = include_str!("../../../deploy/objects/stress.toml");
}
