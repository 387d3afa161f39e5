//! The rig's hub: a Zenoh router that every service connects to for discovery (the role
//! `rmw_zenohd` plays for ROS 2). Peers then talk to each other directly; clients on other
//! machines talk through it.

use zenoh::Session;

use crate::config::hub_config;
use crate::error::BusError;
use crate::profile::HubSettings;

/// A running hub. Dropping it stops it.
pub struct Hub {
    session: Session,
}

impl std::fmt::Debug for Hub {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Hub").field("zid", &self.session.zid()).finish()
    }
}

impl Hub {
    /// Starts a hub listening on the settings' endpoints. Fails if one is taken (another hub
    /// already runs there: join it instead).
    pub async fn start(settings: &HubSettings) -> Result<Hub, BusError> {
        let config = hub_config(settings)?;
        let session = zenoh::open(config).await.map_err(BusError::zenoh(format!(
            "start the hub on {} (is another hub already listening there? then join it)",
            settings.listen.join(", ")
        )))?;
        tracing::info!(listen = ?settings.listen, "hub is up");
        Ok(Hub { session })
    }

    /// Stops the hub.
    pub async fn close(self) {
        if let Err(e) = self.session.close().await {
            tracing::warn!(error = %e, "hub did not close cleanly");
        }
    }
}
