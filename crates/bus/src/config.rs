//! Turns profile settings into Zenoh configs: one for services, one for the hub.

use zenoh::Config;

use crate::error::BusError;
use crate::profile::{HubSettings, ZenohMode, ZenohSettings};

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
}

/// The Zenoh config of a session on the rig's bus.
pub fn session_config(settings: &ZenohSettings, role: Role) -> Result<Config, BusError> {
    let mut config = base(settings.config.as_deref())?;
    let mode = match role {
        Role::Service => settings.mode.unwrap_or(ZenohMode::Peer),
        Role::Tool => ZenohMode::Client,
    };
    if role == Role::Tool || settings.mode.is_some() || settings.config.is_none() {
        insert(&mut config, "mode", &mode.as_str().into())?;
    }
    if !settings.connect.is_empty() {
        insert(&mut config, "connect/endpoints", &settings.connect.clone().into())?;
        if role == Role::Tool {
            insert(&mut config, "connect/timeout_ms", &TOOL_CONNECT_TIMEOUT_MS.into())?;
            insert(&mut config, "connect/exit_on_failure", &true.into())?;
        }
    }
    // Clients never listen; a peer listens so that the others can reach it directly.
    if mode == ZenohMode::Peer && !settings.listen.is_empty() {
        insert(&mut config, "listen/endpoints", &settings.listen.clone().into())?;
    }
    insert(&mut config, "scouting/multicast/enabled", &settings.multicast.into())?;
    if role == Role::Service {
        // Services connect in the background and must not wait for peers at start (Zenoh
        // would wait out its scouting delay and warn every time a service starts).
        insert(&mut config, "open/return_conditions/connect_scouted", &false.into())?;
    }
    // Our messages carry their own stamps; Zenoh's HLC timestamps are not needed.
    insert(
        &mut config,
        "timestamping/enabled",
        &serde_json::json!({"router": false, "peer": false, "client": false}),
    )?;
    Ok(config)
}

/// The Zenoh config of the rig's hub (a router).
pub fn hub_config(settings: &HubSettings) -> Result<Config, BusError> {
    let mut config = Config::default();
    insert(&mut config, "mode", &"router".into())?;
    insert(&mut config, "listen/endpoints", &settings.listen.clone().into())?;
    if !settings.connect.is_empty() {
        insert(&mut config, "connect/endpoints", &settings.connect.clone().into())?;
    }
    insert(&mut config, "scouting/multicast/enabled", &false.into())?;
    Ok(config)
}
