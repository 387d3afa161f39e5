//! The object catalog: the bottles the rig can hold (`deploy/objects/catalog.toml`).

use serde::Deserialize;

/// The catalog compiled into the binary, the default.
pub const EMBEDDED: &str = include_str!("../../../deploy/objects/catalog.toml");

/// Catalogs compiled into the binary that a rig profile's `catalog` names instead of a path:
/// the first catalog's round bottles, which the ideal rig keeps.
pub const BUILT_IN: &[(&str, &str)] =
    &[("cylinders", include_str!("../../../deploy/objects/cylinders.toml"))];

/// The cross-section of a bottle's body, across its axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Shape {
    /// Round: `radius_m` across and up.
    #[default]
    Cylinder,
    /// Rectangular: `half_width_m` across (toward the palm), `radius_m` up (a flat top and
    /// bottom, sharp edges).
    Box,
    /// Elliptical: `half_width_m` and `radius_m` its semi-axes.
    Oval,
}

impl Shape {
    /// How far below the axis the body's surface lies at `dx` across it, for a section of half
    /// width `hx` and half height `hz` (0 beyond its edge).
    pub fn depth_at(self, dx: f64, hx: f64, hz: f64) -> f64 {
        if dx.abs() >= hx {
            return 0.0;
        }
        match self {
            Self::Box => hz,
            // Written as the circle's own formula so that a cylinder's placement stays what it
            // was to the bit (its hx is its hz).
            Self::Cylinder => (hz * hz - dx * dx).sqrt(),
            Self::Oval => hz * (1.0 - (dx / hx).powi(2)).sqrt(),
        }
    }
}

/// One bottle. Sizes are the cap end's; a tapered body grows toward its base.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bottle {
    /// Catalog name.
    pub name: String,
    /// True for the bottles the demonstrations use.
    pub trained: bool,
    /// The body's cross-section (default `cylinder`).
    #[serde(default)]
    pub shape: Shape,
    /// Half height of the body at its cap end (the size the grasp closes on), in metres: a
    /// cylinder's radius.
    pub radius_m: f64,
    /// Half width of the body across the axis at its cap end, in metres: `box` and `oval` only
    /// (a cylinder's is its radius).
    #[serde(default)]
    pub half_width_m: Option<f64>,
    /// The base end's size over the cap end's (1 for a straight body).
    #[serde(default = "one")]
    pub taper: f64,
    /// The lid's size over the body's cap end (1: flush with the body; smaller, a narrower cap
    /// on a shoulder).
    #[serde(default = "one")]
    pub cap_scale: f64,
    /// Width of the lid's tab across the axis, in metres (default 1.2 x the lid's half width).
    #[serde(default)]
    pub lid_tab_width_m: Option<f64>,
    /// Spring of the lid's living hinge toward shut, in N m / rad (0: none).
    #[serde(default)]
    pub hinge_stiffness_nm_rad: f64,
    /// Time constant of the body's contacts (MuJoCo's `solref`), in seconds: the material's
    /// compliance, larger is softer (default MuJoCo's 0.02, a hard plastic).
    #[serde(default)]
    pub contact_timeconst_s: Option<f64>,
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

fn one() -> f64 {
    1.0
}

impl Bottle {
    /// Half width of the body at its cap end, in metres.
    pub fn half_width(&self) -> f64 {
        self.half_width_m.unwrap_or(self.radius_m)
    }

    /// The body's size at `d` metres from its cap end toward its base, over the cap end's.
    pub fn scale_at(&self, d: f64) -> f64 {
        1.0 + (self.taper - 1.0) * (d / self.length_m).clamp(0.0, 1.0)
    }

    /// How far below the axis the body's surface lies at `dx` across it and `d` from the cap
    /// end, in metres.
    pub fn depth_at(&self, dx: f64, d: f64) -> f64 {
        let s = self.scale_at(d);
        self.shape.depth_at(dx, s * self.half_width(), s * self.radius_m)
    }

    /// The lid's half height (hinge above the axis, lip below it), in metres.
    pub fn cap_half_height(&self) -> f64 {
        self.cap_scale * self.radius_m
    }

    /// The lid's half width, in metres.
    pub fn cap_half_width(&self) -> f64 {
        self.cap_scale * self.half_width()
    }

    /// True for a body MuJoCo's cylinder geom draws (round and straight): the catalog's first
    /// bottles, whose model text stays what it was.
    pub fn is_plain_cylinder(&self) -> bool {
        self.shape == Shape::Cylinder && self.taper == 1.0
    }

    fn check(&self) -> Result<(), String> {
        let width = self.half_width();
        let checks = [
            ("radius_m", self.radius_m, 0.01, 0.04),
            ("half_width_m", width, 0.01, 0.04),
            ("length_m", self.length_m, 0.08, 0.30),
            ("lid_tab_m", self.lid_tab_m, 0.004, 0.02),
            ("mass_kg", self.mass_kg, 0.01, 1.0),
            ("friction", self.friction, 0.1, 2.0),
            ("lid_force_n", self.lid_force_n, 0.1, 5.0),
            ("slide_friction_n", self.slide_friction_n, 0.0, 3.0),
            ("taper", self.taper, 0.7, 1.5),
            ("cap_scale", self.cap_scale, 0.7, 1.0),
            ("lid_tab_width_m", self.lid_tab_width_m.unwrap_or(0.01), 0.005, 0.05),
            ("hinge_stiffness_nm_rad", self.hinge_stiffness_nm_rad, 0.0, 0.01),
            ("contact_timeconst_s", self.contact_timeconst_s.unwrap_or(0.02), 0.005, 0.1),
        ];
        if let Some((field, value, lo, hi)) = crate::first_out_of_range(checks) {
            return Err(format!("{field} = {value} is outside {lo}..{hi}"));
        }
        if self.shape == Shape::Cylinder && self.half_width_m.is_some_and(|w| w != self.radius_m) {
            return Err(format!(
                "half_width_m = {width} on a cylinder of radius_m = {}: a round body has one size \
                 (use shape = \"oval\")",
                self.radius_m
            ));
        }
        Ok(())
    }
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

    /// The catalog a rig profile names (a path, or the name of a [`BUILT_IN`] one), or the
    /// default built-in one.
    pub fn of_rig(path: Option<&std::path::Path>) -> Result<Self, CatalogError> {
        let Some(path) = path else { return Ok(Self::embedded()) };
        match BUILT_IN.iter().find(|(name, _)| path.as_os_str() == *name) {
            Some((name, text)) => Self::parse(&format!("built-in {name:?}"), text),
            None => Self::load(path),
        }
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
            b.check().map_err(|reason| err(format!("bottle[{i}] ({}): {reason}", b.name)))?;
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
    fn the_embedded_catalogs_have_4_trained_and_6_untrained_bottles_of_the_same_names() {
        let c = Catalog::parse("embedded", EMBEDDED).unwrap();
        assert_eq!(c.set(true).count(), 4);
        assert_eq!(c.set(false).count(), 6);
        assert!(c.get("trained-a").is_some());
        let round = Catalog::of_rig(Some(std::path::Path::new("cylinders"))).unwrap();
        let names = |c: &Catalog| c.bottles.iter().map(|b| (b.name.clone(), b.trained)).collect::<Vec<_>>();
        assert_eq!(names(&round), names(&c), "the protocols name the bottles of both");
        assert!(round.bottles.iter().all(Bottle::is_plain_cylinder));
    }

    #[test]
    fn the_default_catalog_differs_between_its_sets_in_shape_cap_and_material() {
        let c = Catalog::embedded();
        let kinds = |trained: bool| {
            c.set(trained).map(|b| (b.shape, b.taper > 1.0, b.cap_scale < 1.0)).collect::<Vec<_>>()
        };
        for shape in [Shape::Cylinder, Shape::Box, Shape::Oval] {
            assert!(kinds(true).iter().any(|k| k.0 == shape), "{shape:?} trained");
            assert!(kinds(false).iter().any(|k| k.0 == shape), "{shape:?} untrained");
        }
        assert!(kinds(true).iter().any(|k| k.1) && kinds(false).iter().any(|k| k.1), "tapered in both");
        assert!(
            kinds(false).iter().any(|k| k.2) && !kinds(true).iter().any(|k| k.2),
            "narrow caps untrained only"
        );
        assert!(c.set(false).any(|b| b.contact_timeconst_s.is_some()), "a soft bottle untrained");
        let design =
            |b: &Bottle| (b.shape, b.taper, b.cap_scale, b.contact_timeconst_s, b.hinge_stiffness_nm_rad);
        for u in c.set(false) {
            assert!(c.set(true).all(|t| design(t) != design(u)), "{} is built as a trained bottle", u.name);
        }
    }

    #[test]
    fn a_shape_mistake_is_named() {
        let oval_cylinder =
            EMBEDDED.replacen("radius_m = 0.025\n", "radius_m = 0.025\nhalf_width_m = 0.03\n", 1);
        let e = Catalog::parse("x.toml", &oval_cylinder).unwrap_err().to_string();
        assert!(e.contains("trained-a") && e.contains("half_width_m = 0.03 on a cylinder"), "{e}");
        let pointed = EMBEDDED.replacen("taper = 1.2", "taper = 3", 1);
        let e = Catalog::parse("x.toml", &pointed).unwrap_err().to_string();
        assert!(e.contains("trained-d") && e.contains("taper = 3 is outside 0.7..1.5"), "{e}");
        let star = EMBEDDED.replacen("shape = \"box\"", "shape = \"star\"", 1);
        let e = Catalog::parse("x.toml", &star).unwrap_err().to_string();
        assert!(e.contains("star") && e.contains("cylinder"), "{e}");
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
