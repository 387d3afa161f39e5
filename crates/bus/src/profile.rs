//! Rig profiles: which rig, which clock, which services, and how to reach the bus.
//!
//! A profile is a TOML file under `deploy/rigs/`. The `sim` and `real` profiles are compiled
//! in, so the CLI works from any directory; any other profile is given by path. Flags and
//! environment variables override a profile through [`BusOverrides`].

use std::path::{Path, PathBuf};

use blindswitch_schemas::keys::RigId;
use serde::de::DeserializeOwned;
use serde::Deserialize;

/// Profiles compiled into the binary, by name.
pub const EMBEDDED: &[(&str, &str)] = &[
    ("sim", include_str!("../../../deploy/rigs/sim.toml")),
    ("emulated", include_str!("../../../deploy/rigs/emulated.toml")),
    ("real", include_str!("../../../deploy/rigs/real.toml")),
    ("sim-secure", include_str!("../../../deploy/rigs/sim-secure.toml")),
    ("sim-ideal", include_str!("../../../deploy/rigs/sim-ideal.toml")),
];

/// Where a rig's time comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClockMode {
    /// Lockstep sim time, read from message stamps.
    Sim,
    /// The wall clock (Unix time).
    Wall,
}

/// Zenoh mode of a service's session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    /// Talks to other peers directly; finds them through the hub.
    Peer,
    /// Talks only through a router (for services on another machine).
    Client,
}

impl ZenohMode {
    /// The mode's name in Zenoh configs.
    pub fn as_str(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
        }
    }
}

impl std::str::FromStr for ZenohMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "peer" => Ok(ZenohMode::Peer),
            "client" => Ok(ZenohMode::Client),
            other => Err(format!("`{other}` is not a Zenoh mode for a service (peer or client)")),
        }
    }
}

/// How a service's Zenoh session is configured.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSettings {
    /// A full Zenoh config file (JSON5), applied first; the fields below override it.
    #[serde(default)]
    pub config: Option<PathBuf>,
    /// Session mode.
    #[serde(default)]
    pub mode: Option<ZenohMode>,
    /// Endpoints to connect to (the hub, or a remote router).
    #[serde(default)]
    pub connect: Vec<String>,
    /// Endpoints to listen on (peers only; port 0 picks a free port).
    #[serde(default)]
    pub listen: Vec<String>,
    /// Multicast scouting; off by default because it does not work in containers.
    #[serde(default)]
    pub multicast: bool,
    /// Mutual TLS: every session presents its own certificate, and the hub enforces the
    /// access-control table of [`crate::access`]. Absent: plain TCP, no access control.
    #[serde(default)]
    pub tls: Option<TlsSettings>,
    /// Let the hub or a peer listen beyond loopback without TLS (`--insecure-open-bus`,
    /// `BS_INSECURE_OPEN_BUS`). Only a flag sets it, never a profile file: an open bus on a
    /// network is a choice made at each start, and logged at each start.
    #[serde(skip)]
    pub insecure_open_bus: bool,
}

/// Where a secured rig's certificates are and which one this process presents.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsSettings {
    /// The folder `blindswitch certs init` made: `ca.pem`, and `<identity>.pem` with
    /// `<identity>.key` for each identity. A relative path is taken from the working directory.
    pub dir: PathBuf,
    /// The identity a tool presents (`operator` when absent). A service presents its own
    /// name, whatever this says.
    #[serde(default)]
    pub identity: Option<String>,
}

/// The rig's hub: a Zenoh router that services connect to.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HubSettings {
    /// Endpoints the hub listens on.
    pub listen: Vec<String>,
    /// Other routers to connect to (for rigs spread over several routers).
    #[serde(default)]
    pub connect: Vec<String>,
}

#[derive(Debug, Deserialize)]
struct ProfileFile {
    rig: String,
    clock: ClockMode,
    #[serde(default)]
    services: Vec<String>,
    #[serde(default)]
    catalog: Option<PathBuf>,
    zenoh: ZenohSettings,
    hub: HubSettings,
    #[serde(flatten)]
    sections: toml::Table,
}

/// A loaded rig profile, with overrides applied.
#[derive(Debug, Clone)]
pub struct RigProfile {
    /// Where the profile came from: a path, or `embedded:<name>`.
    pub origin: String,
    /// The rig's id, the second chunk of every key.
    pub rig: RigId,
    /// Where time comes from.
    pub clock: ClockMode,
    /// Services `blindswitch up` starts, in order.
    pub services: Vec<String>,
    /// The object catalog file (the bottles of this rig); `None` for the built-in one. A
    /// relative path is taken from the working directory.
    pub catalog: Option<PathBuf>,
    /// Zenoh settings of every service session.
    pub zenoh: ZenohSettings,
    /// The hub's settings.
    pub hub: HubSettings,
    sections: toml::Table,
}

/// A profile could not be loaded. Names the file and, where known, the field and value.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ProfileError {
    /// The file could not be read.
    #[error("cannot read rig profile {path}: {cause}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// The file is not a valid profile.
    #[error("rig profile {origin}: {message}")]
    Parse {
        /// The file (or `embedded:<name>`).
        origin: String,
        /// What the parser said, with line and column.
        message: String,
    },
    /// A field holds a value that is not allowed.
    #[error("rig profile {origin}: field `{field}` = {value:?}: {reason}")]
    Invalid {
        /// The file (or `embedded:<name>`).
        origin: String,
        /// The field.
        field: String,
        /// The value found.
        value: String,
        /// Why it is refused.
        reason: String,
    },
    /// Neither an embedded profile nor an existing file.
    #[error("`{spec}` is neither a built-in rig profile ({known}) nor an existing .toml file")]
    Unknown {
        /// What was asked for.
        spec: String,
        /// The embedded profile names.
        known: String,
    },
}

/// What a rig is made of, as the provenance of its demonstrations and models says it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RigKind {
    /// The simulated rig: the world's hand and skin, in sim time.
    Sim,
    /// The real drivers on the simulated world's emulated devices.
    Emulated,
    /// An Allegro Hand and a uSkin: no world.
    Real,
}

impl RigKind {
    /// `sim`, `emulated` or `real`.
    pub const fn name(self) -> &'static str {
        match self {
            RigKind::Sim => "sim",
            RigKind::Emulated => "emulated",
            RigKind::Real => "real",
        }
    }
}

impl RigProfile {
    /// The kind of rig: emulated where the world exposes emulated devices
    /// (`[world] devices = "emulated"`), sim where a world runs otherwise, real without one.
    pub fn kind(&self) -> RigKind {
        match self.sections.get("world") {
            Some(w) if w.get("devices").and_then(|d| d.as_str()) == Some("emulated") => RigKind::Emulated,
            Some(_) => RigKind::Sim,
            None if self.services.iter().any(|s| s == "world") => RigKind::Sim,
            None => RigKind::Real,
        }
    }

    /// Loads a profile by embedded name (`sim`, `real`) or by path.
    pub fn load(spec: &str) -> Result<Self, ProfileError> {
        if let Some((name, text)) = EMBEDDED.iter().find(|(name, _)| *name == spec) {
            return Self::parse(&format!("embedded:{name}"), text);
        }
        let path = Path::new(spec);
        if path.is_file() {
            let text = std::fs::read_to_string(path)
                .map_err(|cause| ProfileError::Read { path: path.to_owned(), cause })?;
            return Self::parse(&path.display().to_string(), &text);
        }
        Err(ProfileError::Unknown {
            spec: spec.to_owned(),
            known: EMBEDDED.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", "),
        })
    }

    /// Parses profile text; `origin` names it in errors.
    pub fn parse(origin: &str, text: &str) -> Result<Self, ProfileError> {
        let file: ProfileFile = toml::from_str(text)
            .map_err(|e| ProfileError::Parse { origin: origin.to_owned(), message: e.to_string() })?;
        let rig = RigId::new(&file.rig).map_err(|e| ProfileError::Invalid {
            origin: origin.to_owned(),
            field: "rig".into(),
            value: file.rig.clone(),
            reason: e.to_string(),
        })?;
        // Service sections are tables; anything else at the top level is a typo.
        if let Some((key, value)) = file.sections.iter().find(|(_, v)| !v.is_table()) {
            return Err(ProfileError::Invalid {
                origin: origin.to_owned(),
                field: key.clone(),
                value: value.to_string(),
                reason: "not a field of a rig profile (rig, clock, services, catalog, [zenoh], [hub], or a [service] section)".into(),
            });
        }
        let profile = RigProfile {
            origin: origin.to_owned(),
            rig,
            clock: file.clock,
            services: file.services,
            catalog: file.catalog,
            zenoh: file.zenoh,
            hub: file.hub,
            sections: file.sections,
        };
        profile.check_endpoints()?;
        Ok(profile)
    }

    /// Whether the bus is secured (mutual TLS and the hub's access control).
    pub fn secured(&self) -> bool {
        self.zenoh.tls.is_some()
    }

    /// Refuses a hub that would listen beyond loopback on a bus without TLS, unless
    /// `--insecure-open-bus` was given; then it is the warning to log. `Ok(None)`: nothing open.
    pub fn check_open_hub(&self) -> Result<Option<String>, ProfileError> {
        check_open(&self.zenoh, "hub.listen", &self.hub.listen)
    }

    fn check_endpoints(&self) -> Result<(), ProfileError> {
        let lists = [
            ("zenoh.connect", &self.zenoh.connect),
            ("zenoh.listen", &self.zenoh.listen),
            ("hub.listen", &self.hub.listen),
            ("hub.connect", &self.hub.connect),
        ];
        for (field, list) in lists {
            for (i, endpoint) in list.iter().enumerate() {
                if let Err(reason) = check_endpoint(endpoint, self.secured()) {
                    return Err(ProfileError::Invalid {
                        origin: self.origin.clone(),
                        field: format!("{field}[{i}]"),
                        value: endpoint.clone(),
                        reason,
                    });
                }
            }
        }
        Ok(())
    }

    /// Applies flag and environment overrides.
    pub fn apply(&mut self, overrides: &BusOverrides) -> Result<(), ProfileError> {
        if let Some(id) = &overrides.rig_id {
            self.rig = RigId::new(id).map_err(|e| ProfileError::Invalid {
                origin: "--rig-id".into(),
                field: "rig".into(),
                value: id.clone(),
                reason: e.to_string(),
            })?;
        }
        if let Some(mode) = overrides.mode {
            self.zenoh.mode = Some(mode);
        }
        if !overrides.connect.is_empty() {
            self.zenoh.connect = overrides.connect.clone();
        }
        if !overrides.listen.is_empty() {
            self.zenoh.listen = overrides.listen.clone();
        }
        if !overrides.hub_listen.is_empty() {
            self.hub.listen = overrides.hub_listen.clone();
        }
        if let Some(path) = &overrides.zenoh_config {
            self.zenoh.config = Some(path.clone());
        }
        if let Some(path) = &overrides.catalog {
            self.catalog = Some(path.clone());
        }
        self.zenoh.insecure_open_bus |= overrides.insecure_open_bus;
        if let Some(dir) = &overrides.tls_dir {
            let identity = self.zenoh.tls.take().and_then(|t| t.identity);
            self.zenoh.tls = Some(TlsSettings { dir: dir.clone(), identity });
        }
        if let Some(identity) = &overrides.identity {
            match &mut self.zenoh.tls {
                Some(tls) => tls.identity = Some(identity.clone()),
                None => {
                    return Err(ProfileError::Invalid {
                        origin: "--identity".into(),
                        field: "zenoh.tls.identity".into(),
                        value: identity.clone(),
                        reason: "an identity needs a TLS folder (zenoh.tls.dir, --tls-dir or BS_TLS_DIR)"
                            .into(),
                    })
                }
            }
        }
        self.origin = format!("{} (with overrides)", self.origin);
        self.check_endpoints()
    }

    /// Overrides one setting of a service section: `section.key=value`, where the value is
    /// TOML (`0.01`, `true`, `"wall"`) or else a bare string (`wall`).
    pub fn set(&mut self, assignment: &str) -> Result<(), ProfileError> {
        let invalid = |reason: &str| ProfileError::Invalid {
            origin: "--set".into(),
            field: assignment.split('=').next().unwrap_or_default().to_owned(),
            value: assignment.to_owned(),
            reason: reason.to_owned(),
        };
        let (path, value) =
            assignment.split_once('=').ok_or_else(|| invalid("expected SECTION.KEY=VALUE"))?;
        let (section, key) =
            path.trim().split_once('.').ok_or_else(|| invalid("expected SECTION.KEY=VALUE"))?;
        let value = value.trim();
        let parsed = toml::from_str::<toml::Table>(&format!("v = {value}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.to_owned()));
        self.insert(section, key, parsed).ok_or_else(|| invalid("not a section"))
    }

    /// Overrides one service setting with a value Rust code built (a model file for the
    /// services `eval` starts), as `--set` would.
    pub fn set_value(&mut self, setting: &crate::setting::Setting) -> Result<(), ProfileError> {
        self.insert(setting.section, setting.key, setting.value.clone()).ok_or_else(|| {
            ProfileError::Invalid {
                origin: "a setting".into(),
                field: format!("{}.{}", setting.section, setting.key),
                value: setting.value.to_string(),
                reason: "not a section".into(),
            }
        })
    }

    /// None when `section` names a value, not a table.
    fn insert(&mut self, section: &str, key: &str, value: toml::Value) -> Option<()> {
        let table = self
            .sections
            .entry(section.to_owned())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()?;
        table.insert(key.to_owned(), value);
        Some(())
    }

    /// The names of the profile's service sections (every table but `[zenoh]` and `[hub]`), so
    /// a caller that knows the services can refuse a misspelt one.
    pub fn section_names(&self) -> impl Iterator<Item = &str> {
        self.sections.keys().map(String::as_str)
    }

    /// A service's own section of the profile (e.g. `[recorder]`), or its defaults if absent.
    pub fn section<T: DeserializeOwned + Default>(&self, name: &str) -> Result<T, ProfileError> {
        match self.sections.get(name) {
            None => Ok(T::default()),
            Some(value) => value.clone().try_into().map_err(|e: toml::de::Error| ProfileError::Parse {
                origin: self.origin.clone(),
                message: format!("section [{name}]: {}", e.message()),
            }),
        }
    }
}

/// Whether an endpoint listens beyond this machine (not on a loopback address).
pub fn listens_beyond_loopback(endpoint: &str) -> bool {
    let address = endpoint.split_once('/').map_or(endpoint, |(_, a)| a);
    let address = address.split('#').next().unwrap_or(address);
    let host = address.rsplit_once(':').map_or(address, |(h, _)| h);
    let host = host.trim_start_matches('[').trim_end_matches(']');
    match host.parse::<std::net::IpAddr>() {
        Ok(ip) => !ip.is_loopback(),
        Err(_) => host != "localhost",
    }
}

/// The rule of an open bus for one list of listen endpoints (`field` names it): refused
/// without TLS if any listens beyond loopback, unless `settings.insecure_open_bus`, in which
/// case the warning comes back to be logged.
pub(crate) fn check_open(
    settings: &ZenohSettings,
    field: &str,
    listen: &[String],
) -> Result<Option<String>, ProfileError> {
    let open: Vec<&str> = listen.iter().filter(|e| listens_beyond_loopback(e)).map(String::as_str).collect();
    if settings.tls.is_some() || open.is_empty() {
        return Ok(None);
    }
    let endpoints = open.join(", ");
    if settings.insecure_open_bus {
        return Ok(Some(format!(
            "INSECURE OPEN BUS (--insecure-open-bus): {field} {endpoints} without TLS: anyone who reaches that port can command the hand, reset the world and read results"
        )));
    }
    Err(ProfileError::Invalid {
        origin: "the bus".into(),
        field: field.to_owned(),
        value: endpoints,
        reason: "listening beyond loopback without TLS would let anyone who reaches the port command the hand. Secure the bus (`blindswitch certs init --dir tls --hub-host HOST`, then a profile with [zenoh.tls] or --tls-dir tls; see docs/security.md), listen on 127.0.0.1, or, on a network you trust, pass --insecure-open-bus".into(),
    })
}

/// Checks the shape `<proto>/<host>:<port>` of a Zenoh endpoint, and that a secured bus
/// speaks only TLS or QUIC (whose handshake is TLS's, with the same certificates): a plain
/// TCP endpoint beside them would be a way round the access control.
fn check_endpoint(endpoint: &str, secured: bool) -> Result<(), String> {
    let Some((proto, address)) = endpoint.split_once('/') else {
        return Err("expected <protocol>/<host>:<port>, e.g. tcp/127.0.0.1:7447".into());
    };
    match (proto, secured) {
        ("quic", _) if !cfg!(feature = "quic") => {
            return Err("protocol `quic` is not built in: build with `--features quic` (this build speaks tcp and tls)".into())
        }
        ("tls" | "quic", true) | ("tcp", false) => {}
        ("tcp", true) => {
            return Err("the profile sets zenoh.tls: use tls/<host>:<port> (plain TCP would bypass the hub's access control)".into())
        }
        ("tls" | "quic", false) => {
            return Err(format!(
                "a {proto}/ endpoint needs certificates: set zenoh.tls.dir (made by `blindswitch certs init`)"
            ))
        }
        _ => return Err(format!("protocol `{proto}` is not built in (this build speaks tcp and tls)")),
    }
    // Zenoh's endpoint metadata (`?rel=0`) and config (`#...`) follow the address.
    let address = address.split(['#', '?']).next().unwrap_or(address);
    let Some((host, port)) = address.rsplit_once(':') else {
        return Err("missing `:<port>`".into());
    };
    if host.is_empty() {
        return Err("missing host".into());
    }
    port.parse::<u16>().map_err(|_| format!("port `{port}` is not a number from 0 to 65535"))?;
    Ok(())
}

/// Overrides of a profile from flags and environment variables.
#[derive(Debug, Clone, Default)]
pub struct BusOverrides {
    /// Replaces the rig id (`BS_RIG_ID`).
    pub rig_id: Option<String>,
    /// Replaces the Zenoh mode (`BS_ZENOH_MODE`).
    pub mode: Option<ZenohMode>,
    /// Replaces the connect endpoints (`BS_ZENOH_CONNECT`).
    pub connect: Vec<String>,
    /// Replaces the listen endpoints (`BS_ZENOH_LISTEN`).
    pub listen: Vec<String>,
    /// Replaces the hub's listen endpoints (`BS_HUB_LISTEN`).
    pub hub_listen: Vec<String>,
    /// A full Zenoh config file (`BS_ZENOH_CONFIG`).
    pub zenoh_config: Option<PathBuf>,
    /// Replaces the TLS folder, securing the bus (`BS_TLS_DIR`).
    pub tls_dir: Option<PathBuf>,
    /// The identity a tool presents on a secured bus (`BS_IDENTITY`).
    pub identity: Option<String>,
    /// Replaces the object catalog (`BS_CATALOG`).
    pub catalog: Option<PathBuf>,
    /// Allows listening beyond loopback without TLS (`BS_INSECURE_OPEN_BUS`).
    pub insecure_open_bus: bool,
}

impl BusOverrides {
    /// A rig id of its own on a hub of its own at `endpoint` (e.g. `tcp/127.0.0.1:<free port>`),
    /// every session connecting there: for tests and benchmarks that must meet no other rig.
    pub fn own_hub(rig_id: &str, endpoint: &str) -> Self {
        Self {
            rig_id: Some(rig_id.to_owned()),
            connect: vec![endpoint.to_owned()],
            hub_listen: vec![endpoint.to_owned()],
            ..Default::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_shipped_profile_knows_its_kind_of_rig() {
        let kind = |name: &str| RigProfile::load(name).unwrap().kind();
        assert_eq!([kind("sim"), kind("sim-secure"), kind("sim-ideal")], [RigKind::Sim; 3]);
        assert_eq!(kind("emulated"), RigKind::Emulated);
        assert_eq!(kind("real"), RigKind::Real);
    }

    #[test]
    fn embedded_profiles_load() {
        for (name, _) in EMBEDDED {
            let p = RigProfile::load(name).unwrap();
            assert!(!p.hub.listen.is_empty(), "{name} has no hub");
        }
        let sim = RigProfile::load("sim").unwrap();
        assert_eq!(sim.rig.as_str(), "sim0");
        assert_eq!(sim.clock, ClockMode::Sim);
        assert_eq!(sim.zenoh.mode, Some(ZenohMode::Peer));
    }

    #[test]
    fn bad_endpoint_names_file_field_and_value() {
        let text = EMBEDDED[0].1.replace("tcp/127.0.0.1:7447\"]\nlisten", "tcp/127.0.0.1:99999\"]\nlisten");
        let e = RigProfile::parse("x.toml", &text).unwrap_err().to_string();
        assert!(e.contains("x.toml") && e.contains("zenoh.connect[0]") && e.contains("99999"), "{e}");
    }

    #[test]
    fn unknown_fields_and_bad_rig_ids_are_refused() {
        let text = EMBEDDED[0].1.replace("clock = \"sim\"", "clock = \"sim\"\nclok = 1");
        assert!(RigProfile::parse("x.toml", &text).is_err());
        let text = EMBEDDED[0].1.replace("rig = \"sim0\"", "rig = \"Sim 0\"");
        let e = RigProfile::parse("x.toml", &text).unwrap_err().to_string();
        assert!(e.contains("`rig`"), "{e}");
    }

    #[test]
    fn overrides_replace_profile_values() {
        let mut p = RigProfile::load("sim").unwrap();
        p.apply(&BusOverrides {
            rig_id: Some("t1".into()),
            connect: vec!["tcp/127.0.0.1:9000".into()],
            hub_listen: vec!["tcp/127.0.0.1:9000".into()],
            ..Default::default()
        })
        .unwrap();
        assert_eq!(p.rig.as_str(), "t1");
        assert_eq!(p.zenoh.connect, vec!["tcp/127.0.0.1:9000".to_string()]);
        assert_eq!(p.hub.listen, vec!["tcp/127.0.0.1:9000".to_string()]);
    }

    #[test]
    fn set_overrides_a_service_setting_with_typed_values() {
        #[derive(Deserialize, Default, PartialEq, Debug)]
        #[serde(default)]
        struct World {
            pace: String,
            slide_offset_m: f64,
        }
        let mut p = RigProfile::load("sim").unwrap();
        p.set("world.pace=wall").unwrap();
        p.set("world.slide_offset_m = 0.01").unwrap();
        let w: World = p.section("world").unwrap();
        assert_eq!(w, World { pace: "wall".into(), slide_offset_m: 0.01 });
        assert!(p.set("nodot=1").is_err());
    }

    #[test]
    fn an_open_hub_is_refused_unless_asked_for_and_a_secured_one_may_listen_anywhere() {
        let mut real = RigProfile::load("real").unwrap();
        assert!(real.secured(), "the real rig ships secured");
        assert_eq!(real.check_open_hub().unwrap(), None);
        let mut open = RigProfile::load("sim").unwrap();
        assert_eq!(open.check_open_hub().unwrap(), None, "the loopback default is fine");
        open.apply(&BusOverrides { hub_listen: vec!["tcp/0.0.0.0:7447".into()], ..Default::default() })
            .unwrap();
        let e = open.check_open_hub().unwrap_err().to_string();
        assert!(
            e.contains("hub.listen") && e.contains("tcp/0.0.0.0:7447") && e.contains("--insecure-open-bus"),
            "{e}"
        );
        open.apply(&BusOverrides { insecure_open_bus: true, ..Default::default() }).unwrap();
        let warning = open.check_open_hub().unwrap().expect("the open bus is warned about");
        assert!(warning.contains("INSECURE") && warning.contains("tcp/0.0.0.0:7447"), "{warning}");
        real.apply(&BusOverrides { hub_listen: vec!["tls/198.18.0.1:7447".into()], ..Default::default() })
            .unwrap();
        assert_eq!(real.check_open_hub().unwrap(), None);
    }

    #[test]
    fn loopback_endpoints_are_told_from_the_others() {
        assert!(!listens_beyond_loopback("tcp/127.0.0.1:7447"));
        assert!(!listens_beyond_loopback("tcp/[::1]:7447"));
        assert!(!listens_beyond_loopback("tcp/localhost:7447"));
        assert!(listens_beyond_loopback("tcp/0.0.0.0:7447"));
        assert!(listens_beyond_loopback("tcp/198.18.0.1:7447"));
    }

    #[test]
    fn a_secured_bus_speaks_tls_or_quic_and_an_open_one_tcp() {
        assert!(check_endpoint("tls/127.0.0.1:7447", true).is_ok());
        assert!(check_endpoint("tcp/127.0.0.1:7447", false).is_ok());
        assert!(check_endpoint("tcp/127.0.0.1:7447", true).unwrap_err().contains("bypass"));
        assert!(check_endpoint("tls/127.0.0.1:7447", false).unwrap_err().contains("certificates"));
        let quic = check_endpoint("quic/127.0.0.1:7447?rel=1", true);
        if cfg!(feature = "quic") {
            assert!(quic.is_ok(), "{quic:?}");
            assert!(check_endpoint("quic/127.0.0.1:7447", false).unwrap_err().contains("certificates"));
        } else {
            assert!(quic.unwrap_err().contains("--features quic"));
        }
        assert!(check_endpoint("udp/127.0.0.1:7447", false).unwrap_err().contains("not built in"));
    }

    #[test]
    fn missing_sections_give_defaults() {
        #[derive(Deserialize, Default, PartialEq, Debug)]
        struct Absent {
            x: u32,
        }
        let p = RigProfile::load("sim").unwrap();
        assert_eq!(p.section::<Absent>("nothing").unwrap(), Absent::default());
    }
}
