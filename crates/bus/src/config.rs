//! Turns profile settings into Zenoh configs: one for services, one for the hub.

use zenoh::Config;

use crate::access;
use crate::error::BusError;
use crate::profile::{check_open, HubSettings, ProfileError, TlsSettings, ZenohMode, ZenohSettings};

fn insert(config: &mut Config, key: &str, value: &serde_json::Value) -> Result<(), BusError> {
    config
        .insert_json5(key, &value.to_string())
        .map_err(BusError::zenoh(format!("set `{key}` to {value} in the Zenoh config")))
}

fn base(file: Option<&std::path::Path>) -> Result<Config, BusError> {
    match file {
        Some(path) => {
            Config::from_file(path).map_err(BusError::zenoh(format!("read Zenoh config {}", path.display())))
        }
        None => Ok(Config::default()),
    }
}

/// How long a tool waits for its connect endpoints (the hub) before giving up.
pub const TOOL_CONNECT_TIMEOUT_MS: i64 = 3000;

/// Who opens a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// A service: the profile's mode (a peer by default), connecting in the background and
    /// retrying, since a service may start before its hub.
    Service,
    /// A tool (`services`, `topic echo`): a client of the hub that waits up to
    /// [`TOOL_CONNECT_TIMEOUT_MS`] for it and fails if none answers. As a peer it would query
    /// before it had met the other peers and see an empty rig; through the hub it sees all.
    Tool,
    /// A read-only tool that serves what it sees to others (dashboard, Foxglove bridge,
    /// metrics): a tool that presents the `viewer` identity unless told another, so a bug or
    /// a request of its own cannot start a run or judge a trial.
    Observer,
}

/// The certificate files of one identity in a TLS folder, checked to exist.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CertFiles {
    /// The CA every certificate of the rig is signed by.
    pub ca: std::path::PathBuf,
    /// The identity's certificate (its common name is the identity).
    pub cert: std::path::PathBuf,
    /// The identity's private key.
    pub key: std::path::PathBuf,
}

impl CertFiles {
    /// The files of `identity` in `tls.dir`; an error names the missing file.
    pub fn of(tls: &TlsSettings, identity: &str) -> Result<CertFiles, ProfileError> {
        let files = CertFiles {
            ca: tls.dir.join("ca.pem"),
            cert: tls.dir.join(format!("{identity}.pem")),
            key: tls.dir.join(format!("{identity}.key")),
        };
        for file in [&files.ca, &files.cert, &files.key] {
            if !file.is_file() {
                return Err(ProfileError::Invalid {
                    origin: "the TLS folder".into(),
                    field: "zenoh.tls.dir".into(),
                    value: tls.dir.display().to_string(),
                    reason: format!(
                        "{} is missing: the certificates of identity `{identity}` (make them with `blindswitch certs init --dir {}`)",
                        file.display(),
                        tls.dir.display()
                    ),
                });
            }
        }
        Ok(files)
    }
}

/// The identity a session presents on a secured bus: a service node its own (see
/// [`access::identity_of_node`]), anything else the profile's `zenoh.tls.identity`, and
/// without one a tool the operator, an observer the viewer.
pub fn identity_for(tls: &TlsSettings, role: Role, node: &str) -> Result<String, ProfileError> {
    if role == Role::Service {
        if let Some(identity) = access::identity_of_node(node) {
            return Ok(identity.to_owned());
        }
    }
    match (&tls.identity, role) {
        (Some(identity), _) => Ok(identity.clone()),
        (None, Role::Tool) => Ok(access::OPERATOR.to_owned()),
        (None, Role::Observer) => Ok(access::VIEWER.to_owned()),
        (None, Role::Service) => Err(ProfileError::Invalid {
            origin: "the secured bus".into(),
            field: "zenoh.tls.identity".into(),
            value: node.to_owned(),
            reason: format!(
                "node `{node}` is no identity of the access table ({}): pass --identity",
                access::NAMES.join(", ")
            ),
        }),
    }
}

fn insert_tls(config: &mut Config, files: &CertFiles, side: &str) -> Result<(), BusError> {
    let path = |p: &std::path::Path| serde_json::Value::from(p.display().to_string());
    insert(config, "transport/link/tls/root_ca_certificate", &path(&files.ca))?;
    insert(config, &format!("transport/link/tls/{side}_private_key"), &path(&files.key))?;
    insert(config, &format!("transport/link/tls/{side}_certificate"), &path(&files.cert))?;
    insert(config, "transport/link/tls/enable_mtls", &true.into())?;
    Ok(())
}

/// The Zenoh config of a session on the rig's bus, for the node (service) or purpose (tool)
/// `node`.
pub fn session_config(settings: &ZenohSettings, role: Role, node: &str) -> Result<Config, BusError> {
    let mut config = base(settings.config.as_deref())?;
    // On a secured bus everyone is a client of the hub: it is where the access control is.
    let mode = match (role, &settings.tls) {
        (Role::Tool | Role::Observer, _) | (Role::Service, Some(_)) => ZenohMode::Client,
        (Role::Service, None) => settings.mode.unwrap_or(ZenohMode::Peer),
    };
    if let Some(tls) = &settings.tls {
        let identity = identity_for(tls, role, node)?;
        insert_tls(&mut config, &CertFiles::of(tls, &identity)?, "connect")?;
        // The hub's certificate must name the host a session dials.
        insert(&mut config, "transport/link/tls/verify_name_on_connect", &true.into())?;
    }
    let tool = role != Role::Service;
    if tool || settings.mode.is_some() || settings.config.is_none() || settings.tls.is_some() {
        insert(&mut config, "mode", &mode.as_str().into())?;
    }
    if !settings.connect.is_empty() {
        insert(&mut config, "connect/endpoints", &settings.connect.clone().into())?;
        if tool {
            insert(&mut config, "connect/timeout_ms", &TOOL_CONNECT_TIMEOUT_MS.into())?;
            insert(&mut config, "connect/exit_on_failure", &true.into())?;
        }
    }
    // Clients never listen; a peer listens so that the others can reach it directly.
    if mode == ZenohMode::Peer && !settings.listen.is_empty() {
        if let Some(warning) = check_open(settings, "zenoh.listen", &settings.listen)? {
            tracing::warn!(node, "{warning}");
        }
        insert(&mut config, "listen/endpoints", &settings.listen.clone().into())?;
    }
    insert(&mut config, "scouting/multicast/enabled", &settings.multicast.into())?;
    if role == Role::Service {
        // Services connect in the background and must not wait for peers at start (Zenoh
        // would wait out its scouting delay and warn every time a service starts).
        insert(&mut config, "open/return_conditions/connect_scouted", &false.into())?;
        if mode == ZenohMode::Client {
            // A client cannot connect in the background: its open waits for the hub. A
            // service may start before its hub (compose starts them together), so it waits
            // as long as it takes, retrying every 0.2-2 s; SIGTERM still stops it
            // (`Node::start_cancellable`).
            insert(&mut config, "connect/timeout_ms", &serde_json::json!(-1))?;
            insert(&mut config, "connect/exit_on_failure", &false.into())?;
            insert(
                &mut config,
                "connect/retry",
                &serde_json::json!({"period_init_ms": 200, "period_max_ms": 2000, "period_increase_factor": 2}),
            )?;
        }
    }
    // Our messages carry their own stamps; Zenoh's HLC timestamps are not needed.
    insert(
        &mut config,
        "timestamping/enabled",
        &serde_json::json!({"router": false, "peer": false, "client": false}),
    )?;
    Ok(config)
}

/// The Zenoh config of the hub of `rig` (a router); with `tls`, it presents the hub's
/// certificate, requires one from every session and enforces `access`
/// ([`access::AccessTable::access_control_of`]).
pub fn hub_config(
    settings: &HubSettings,
    tls: Option<&TlsSettings>,
    rig: &blindswitch_schemas::keys::RigId,
    access: &access::AccessTable,
) -> Result<Config, BusError> {
    let mut config = Config::default();
    insert(&mut config, "mode", &"router".into())?;
    insert(&mut config, "listen/endpoints", &settings.listen.clone().into())?;
    if !settings.connect.is_empty() {
        insert(&mut config, "connect/endpoints", &settings.connect.clone().into())?;
    }
    insert(&mut config, "scouting/multicast/enabled", &false.into())?;
    // On an open bus the services talk peer to peer and the hub forwards to the tools (and to
    // clients on other machines): what it forwards is dropped for a member whose link is full,
    // never waited for. With the publishers' Block, one stopped reader (a `topic echo` under
    // SIGSTOP) stalled every topic through the hub for seconds, until Zenoh closed its link.
    // On a secured bus every service is a client of the hub too, and a supervisor or recorder
    // that falls behind on a loaded machine must slow the loop rather than lose samples; Zenoh's
    // overwrite cannot tell a viewer's link from theirs (it selects by peer id, interface and
    // protocol, not by certificate), so there the publishers' Block stands (docs/security.md).
    if tls.is_none() {
        insert(&mut config, "qos/network", &observers_cannot_stall())?;
        // What it forwards to a client on the loop's path (a policy on another machine, the
        // Python policy host as a client) must not be dropped for a burst: in lockstep the
        // world sends a tick's ten frames at once, and with Zenoh's 2 batches per queue a
        // client that was a moment late lost one state or features in a few hundred ticks
        // (seen in debug builds: 3 to 5 deadline fallbacks a smoke run). 16 is Zenoh's
        // largest queue; batches are allocated as they are needed.
        insert(&mut config, "transport/link/tx/queue/size/data", &serde_json::json!(16))?;
    }
    if let Some(tls) = tls {
        let files = CertFiles::of(tls, hub_identity(settings))?;
        insert_tls(&mut config, &files, "listen")?;
        insert_tls(&mut config, &files, "connect")?;
        if !settings.connect.is_empty() {
            // The hub it chains to must be the rig's, named by its certificate.
            insert(&mut config, "transport/link/tls/verify_name_on_connect", &true.into())?;
        }
        insert(&mut config, "access_control", &access.access_control_of(rig, hub_identity(settings)))?;
    }
    Ok(config)
}

/// The identity a hub presents on a secured bus: the rig's own hub is [`access::HUB`]; a hub
/// that connects to another (`blindswitch hub --chain`, on the GPU host) is a
/// [`access::RELAY`], which the rig's hub grants only what a remote encoder and policy may do.
/// The hub's key stays on the rig: a relay's host holds the relay's.
pub fn hub_identity(settings: &HubSettings) -> &'static str {
    if settings.connect.is_empty() {
        access::HUB
    } else {
        access::RELAY
    }
}

/// The hub's QoS overwrite: every put it forwards under the rig's root is droppable on the
/// way out (Zenoh drops it for a link whose queue is full and marks that queue congested, so
/// the next ones drop without waiting either).
fn observers_cannot_stall() -> serde_json::Value {
    serde_json::json!([{
        "id": "observers-cannot-stall-the-loop",
        "messages": ["put"],
        "flows": ["egress"],
        "key_exprs": [blindswitch_schemas::keys::every_rig()],
        "overwrite": { "congestion_control": "drop" },
    }])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hub_forwards_puts_as_droppable() {
        let config = hub_config(
            &HubSettings { listen: vec!["tcp/127.0.0.1:0".into()], connect: vec![] },
            None,
            &blindswitch_schemas::keys::RigId::new("sim0").unwrap(),
            &access::AccessTable::new(&[]),
        )
        .unwrap();
        let qos = config.get_json("qos/network").unwrap();
        assert!(qos.contains("\"drop\"") && qos.contains("egress") && qos.contains("bs/**"), "{qos}");
        // ... but not for a burst of a lockstep tick's frames.
        assert_eq!(config.get_json("transport/link/tx/queue/size/data").unwrap(), "16");
    }

    #[test]
    fn a_missing_certificate_is_named_with_its_identity() {
        let tls = TlsSettings { dir: "/nonexistent/tls".into(), identity: None };
        let e = CertFiles::of(&tls, "policy").unwrap_err().to_string();
        assert!(e.contains("/nonexistent/tls/ca.pem") && e.contains("`policy`"), "{e}");
    }

    #[test]
    fn services_present_their_own_identity_and_tools_the_operator() {
        let tls = TlsSettings { dir: "tls".into(), identity: Some("viewer".into()) };
        assert_eq!(identity_for(&tls, Role::Service, "policy").unwrap(), "policy");
        assert_eq!(identity_for(&tls, Role::Service, "collect").unwrap(), "viewer");
        assert_eq!(identity_for(&tls, Role::Tool, "results").unwrap(), "viewer");
        let tls = TlsSettings { dir: "tls".into(), identity: None };
        assert_eq!(identity_for(&tls, Role::Tool, "results").unwrap(), "operator");
        assert!(identity_for(&tls, Role::Service, "collect").is_err());
        // `collect` with an operator runs as the operator; its teacher and recorders as theirs.
        assert_eq!(identity_for(&tls, Role::Service, "operator-collect").unwrap(), "operator");
        assert_eq!(identity_for(&tls, Role::Service, "teacher").unwrap(), "teacher");
        assert_eq!(identity_for(&tls, Role::Service, "recorder-000").unwrap(), "recorder");
        assert_eq!(identity_for(&tls, Role::Observer, "dashboard").unwrap(), "viewer");
        let tls = TlsSettings { dir: "tls".into(), identity: Some("operator".into()) };
        assert_eq!(identity_for(&tls, Role::Observer, "dashboard").unwrap(), "operator", "--identity wins");
    }
}
