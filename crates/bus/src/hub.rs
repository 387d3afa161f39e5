//! The rig's hub: a Zenoh router that every service connects to for discovery (the role
//! `rmw_zenohd` plays for ROS 2). Peers then talk to each other directly; clients on other
//! machines talk through it.

use zenoh::Session;

use crate::config::{hub_config, listens_beyond_loopback};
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
    /// Starts the profile's hub on its endpoints: mutual TLS and access control when the
    /// profile sets `zenoh.tls`. Fails if an endpoint is taken (another hub already runs
    /// there: join it instead).
    pub async fn start(profile: &RigProfile) -> Result<Hub, BusError> {
        let settings = &profile.hub;
        let config = hub_config(settings, profile.zenoh.tls.as_ref())?;
        if let Some(open) = Self::open_warning(profile) {
            tracing::warn!("{open}");
        }
        let session = zenoh::open(config).await.map_err(BusError::zenoh(format!(
            "start the hub on {} (is another hub already listening there? then join it)",
            settings.listen.join(", ")
        )))?;
        tracing::info!(listen = ?settings.listen, secured = profile.secured(), "hub is up");
        Ok(Hub { session })
    }

    /// A warning when the hub would listen beyond this machine without TLS: anyone who
    /// reaches the port could then command the hand.
    pub fn open_warning(profile: &RigProfile) -> Option<String> {
        let open: Vec<&String> = profile.hub.listen.iter().filter(|e| listens_beyond_loopback(e)).collect();
        if profile.secured() || open.is_empty() {
            return None;
        }
        Some(format!(
            "warning: the hub listens on {} without TLS: anyone who reaches that port can command the hand, reset the world and read results. Secure the bus: `blindswitch certs init --dir tls` and a profile with [zenoh.tls] (see deploy/rigs/sim-secure.toml)",
            open.iter().map(|e| e.as_str()).collect::<Vec<_>>().join(", ")
        ))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::profile::BusOverrides;

    #[test]
    fn a_hub_open_beyond_loopback_without_tls_is_warned_about() {
        let mut profile = RigProfile::load("sim").unwrap();
        assert_eq!(Hub::open_warning(&profile), None, "the loopback default is quiet");
        profile
            .apply(&BusOverrides { hub_listen: vec!["tcp/0.0.0.0:7447".into()], ..Default::default() })
            .unwrap();
        let warning = Hub::open_warning(&profile).expect("an open hub is warned about");
        assert!(warning.contains("tcp/0.0.0.0:7447") && warning.contains("certs init"), "{warning}");
        let mut secured = RigProfile::load("sim-secure").unwrap();
        secured
            .apply(&BusOverrides { hub_listen: vec!["tls/0.0.0.0:7447".into()], ..Default::default() })
            .unwrap();
        assert_eq!(Hub::open_warning(&secured), None, "a secured hub may listen anywhere");
    }
}
