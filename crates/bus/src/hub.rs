//! The rig's hub: a Zenoh router that every service connects to for discovery (the role
//! `rmw_zenohd` plays for ROS 2). Peers then talk to each other directly; clients on other
//! machines talk through it.

use zenoh::Session;

use crate::access::AccessTable;
use crate::config::hub_config;
use crate::error::BusError;
use crate::profile::RigProfile;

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
    /// Starts the profile's hub on its endpoints: mutual TLS and `access`'s control when the
    /// profile sets `zenoh.tls` (on an open bus the table is not read). Refuses to listen beyond loopback without TLS unless the
    /// profile was given `--insecure-open-bus` (then warns). Fails if an endpoint is taken
    /// (another hub already runs there: join it instead).
    pub async fn start(profile: &RigProfile, access: &AccessTable) -> Result<Hub, BusError> {
        let settings = &profile.hub;
        let config = hub_config(settings, profile.zenoh.tls.as_ref(), &profile.rig, access)?;
        if let Some(warning) = profile.check_open_hub()? {
            tracing::warn!("{warning}");
        }
        let session = zenoh::open(config).await.map_err(BusError::zenoh(format!(
            "start the hub on {} (is another hub already listening there? then join it)",
            settings.listen.join(", ")
        )))?;
        tracing::info!(listen = ?settings.listen, secured = profile.secured(), "hub is up");
        Ok(Hub { session })
    }

    /// Stops the hub. Call it rather than dropping the hub, for the reason [`Node::close`]
    /// gives.
    ///
    /// [`Node::close`]: crate::Node::close
    pub async fn close(self) {
        if let Err(e) = self.session.close().await {
            tracing::warn!(error = %e, "hub did not close cleanly");
        }
    }
}
