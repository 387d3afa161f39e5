//! The services this build can run, by name. Profiles list services by these names.

use anyhow::Context;
use blindswitch_bus::profile::ProfileError;
use blindswitch_bus::{Node, RigProfile, ServiceSpec};
use tokio_util::sync::CancellationToken;
use tracing::Instrument;

/// Every service this build knows, each as its crate declares it (`SPEC`), in the order
/// `blindswitch graph` draws them. The names, the runtimes, `up`'s start order
/// ([`start_order`]), `blindswitch graph`, `graph --check` and the access table of a secured
/// bus ([`access_table`]) come from here.
pub const SPECS: &[ServiceSpec] = &[
    blindswitch_world::SPEC,
    blindswitch_hand::SPEC,
    blindswitch_tactile::SPEC,
    blindswitch_teacher::SPEC,
    blindswitch_recorder::SPEC,
    blindswitch_encoder::SPEC,
    blindswitch_policy::SPEC,
    blindswitch_supervisor::SPEC,
];

/// Why a profile's services cannot run on this build. Names the profile, the entry and the
/// services there are.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RegistryError {
    /// A profile lists a service this build does not have.
    #[error(
        "rig profile {origin}: services[{index}] = {name:?} is not a service of this build (known: {known})"
    )]
    NotInProfile {
        /// The profile.
        origin: String,
        /// The entry of its `services`.
        index: usize,
        /// The name there.
        name: String,
        /// The services this build has.
        known: String,
    },
    /// A service named on the command line (`up --only`, `service NAME`) this build does not
    /// have.
    #[error("{name:?} is not a service of this build (known: {known})")]
    Unknown {
        /// The name.
        name: String,
        /// The services this build has.
        known: String,
    },
    /// A section of the profile is no section of this build, or its service refuses a setting.
    #[error(transparent)]
    Profile(#[from] ProfileError),
}

/// Who may do what on a secured rig of this build: each service as its spec declares it, and
/// the tools' identities (`blindswitch certs init` makes a certificate for each; a secured hub
/// enforces it).
pub fn access_table() -> blindswitch_bus::access::AccessTable {
    blindswitch_bus::access::AccessTable::new(SPECS)
}

/// The spec of the service named `name`, if this build has one.
pub fn spec(name: &str) -> Option<&'static ServiceSpec> {
    SPECS.iter().find(|s| s.name == name)
}

/// `names` (a profile's services) in the order `up` starts them: each after the services that
/// publish what it needs and serve what it asks (`blindswitch_bus::spec::start_order`).
pub fn start_order(names: &[String]) -> Result<Vec<String>, RegistryError> {
    let set = names
        .iter()
        .map(|n| spec(n).copied().ok_or_else(|| RegistryError::Unknown { name: n.clone(), known: known() }))
        .collect::<Result<Vec<ServiceSpec>, _>>()?;
    Ok(blindswitch_bus::spec::start_order(&set).into_iter().map(|s| s.name.to_owned()).collect())
}

/// The names of [`SPECS`], for errors that list them.
fn known() -> String {
    SPECS.iter().map(|s| s.name).collect::<Vec<_>>().join(", ")
}

/// The runtime of a process that runs only `service` (`blindswitch service`): each service
/// says in its spec how many threads it wants and at which priority.
/// Measured on 2 cores: world in lockstep with one worker about 1.1x faster than with two;
/// the loop's latency lower with the supervisor's process nicer (ARCHITECTURE.md, Speed).
pub fn service_runtime(service: &str) -> std::io::Result<tokio::runtime::Runtime> {
    use blindswitch_bus::cli::{Priority, Workers};
    // An unknown name fails later with the list of known ones.
    let (workers, priority) =
        spec(service).map_or((Workers::PerCore, Priority::Loop), |s| (s.workers, s.priority));
    blindswitch_bus::cli::service_runtime(workers, priority)
}

/// Checks that every service a profile lists is known, naming the profile and entry if not.
pub fn check(profile: &RigProfile, names: &[String]) -> Result<(), RegistryError> {
    for (index, name) in names.iter().enumerate() {
        if spec(name).is_none() {
            return Err(RegistryError::NotInProfile {
                origin: profile.origin.clone(),
                index,
                name: name.clone(),
                known: known(),
            });
        }
    }
    Ok(check_settings(profile)?)
}

/// The specs of `profile`'s services and, where it does not list them, of `with` (what `eval`
/// starts beside a profile: encoder, policy, supervisor), checked as [`check`] checks them:
/// the set `graph --check` judges.
pub fn profile_with(profile: &RigProfile, with: &[&str]) -> Result<Vec<ServiceSpec>, RegistryError> {
    let mut names = profile.services.clone();
    names.extend(with.iter().filter(|w| !profile.services.iter().any(|s| s == *w)).map(|w| (*w).to_owned()));
    check(profile, &names)?;
    Ok(names.iter().filter_map(|n| spec(n)).copied().collect())
}

/// Checks every service section of a profile against its service's settings, so a bad key or
/// value is reported before anything starts (not by a child process seconds later).
pub fn check_settings(profile: &RigProfile) -> Result<(), ProfileError> {
    let known: Vec<&str> =
        SPECS.iter().map(|s| s.name).chain([crate::up::SECTION, blindswitch_calibration::SECTION]).collect();
    if let Some(unknown) = profile.section_names().find(|s| !known.contains(s)) {
        return Err(ProfileError::Invalid {
            origin: profile.origin.clone(),
            field: format!("[{unknown}]"),
            value: unknown.to_owned(),
            reason: format!("not a section of this build (known: zenoh, hub, {})", known.join(", ")),
        });
    }
    crate::up::settings(profile)?;
    profile.section::<blindswitch_calibration::CalibrationSettings>(blindswitch_calibration::SECTION)?;
    profile.section::<blindswitch_world::WorldSettings>(blindswitch_world::SERVICE)?;
    profile.section::<blindswitch_hand::HandSettings>(blindswitch_hand::SERVICE)?;
    profile.section::<blindswitch_tactile::TactileSettings>(blindswitch_tactile::SERVICE)?;
    profile.section::<blindswitch_capture::RecorderSettings>(blindswitch_capture::SECTION)?;
    profile.section::<blindswitch_encoder::EncoderSettings>(blindswitch_encoder::SERVICE)?;
    profile.section::<blindswitch_policy::PolicySettings>(blindswitch_policy::SERVICE)?;
    profile.section::<blindswitch_supervisor::SupervisorSettings>(blindswitch_supervisor::SERVICE)?;
    profile.section::<blindswitch_teacher::TeacherSettings>(blindswitch_teacher::SERVICE)?;
    Ok(())
}

/// Runs one service until `cancel` fires.
pub async fn run(name: &str, profile: &RigProfile, cancel: CancellationToken) -> anyhow::Result<()> {
    let node = Node::start_cancellable(profile, name, &cancel)
        .await
        .with_context(|| format!("{name} cannot join the bus"))?;
    let span = tracing::info_span!("service", rig = %profile.rig, service = name);
    async move {
        match name {
            blindswitch_recorder::SERVICE => {
                blindswitch_recorder::run(node, profile, None, cancel).await?;
            }
            blindswitch_world::SERVICE => {
                blindswitch_world::run(node, profile, cancel).await?;
            }
            blindswitch_hand::SERVICE => {
                blindswitch_hand::run(node, profile, cancel).await?;
            }
            blindswitch_tactile::SERVICE => {
                blindswitch_tactile::run(node, profile, cancel).await?;
            }
            blindswitch_teacher::SERVICE => blindswitch_teacher::run(node, profile, cancel).await?,
            blindswitch_encoder::SERVICE => blindswitch_encoder::run(node, profile, cancel).await?,
            blindswitch_policy::SERVICE => blindswitch_policy::run(node, profile, cancel).await?,
            blindswitch_supervisor::SERVICE => blindswitch_supervisor::run(node, profile, cancel).await?,
            other => return Err(RegistryError::Unknown { name: other.to_owned(), known: known() }.into()),
        }
        Ok(())
    }
    .instrument(span)
    .await
}

#[cfg(test)]
mod tests {
    use super::*;
    use blindswitch_schemas::keys::Query;

    #[test]
    fn every_built_in_profile_has_settings_its_services_accept() {
        for name in ["sim", "emulated", "real"] {
            let profile = RigProfile::load(name).expect("a built-in profile loads");
            check_settings(&profile).unwrap_or_else(|e| panic!("profile {name}: {e:#}"));
        }
    }

    #[test]
    fn every_setting_rust_code_overrides_reads_back_through_its_services_settings() {
        use blindswitch_supervisor::SupervisorSettings;
        let path = std::path::Path::new("/tmp/odd;name \"quoted\"\\x.sqlite");
        let mut profile = RigProfile::load("sim").expect("the sim profile loads");
        for setting in [
            SupervisorSettings::override_db(path),
            SupervisorSettings::override_recordings(&path.join("trials")),
            SupervisorSettings::override_record(false),
            blindswitch_encoder::EncoderSettings::override_model(path),
            blindswitch_policy::PolicySettings::override_model(path),
            blindswitch_hand::HandSettings::override_bus("cannelloni:127.0.0.1:20000"),
        ] {
            profile.set(&setting.to_assignment()).expect("the --set text it writes is read");
        }
        check_settings(&profile).expect("every key names a field");
        let sup: SupervisorSettings = profile.section(blindswitch_supervisor::SERVICE).expect("reads");
        assert_eq!((sup.db.as_path(), sup.recordings, sup.record), (path, path.join("trials"), false));
        let enc: blindswitch_encoder::EncoderSettings =
            profile.section(blindswitch_encoder::SERVICE).expect("reads");
        let pol: blindswitch_policy::PolicySettings =
            profile.section(blindswitch_policy::SERVICE).expect("reads");
        assert_eq!((enc.model.as_path(), pol.model.as_path()), (path, path));
        let hand: blindswitch_hand::HandSettings = profile.section(blindswitch_hand::SERVICE).expect("reads");
        assert_eq!(hand.bus, "cannelloni:127.0.0.1:20000");
    }

    #[test]
    fn the_access_table_has_every_service_as_its_spec_declares_and_one_publisher_or_server_each() {
        use blindswitch_bus::access::{self, AccessTable};
        use blindswitch_schemas::keys::{services, Topic};
        let table = access_table();
        let names: Vec<&str> = table.identities().iter().map(|i| i.name).collect();
        let mut sorted = names.clone();
        sorted.sort_unstable();
        let mut known = access::NAMES.to_vec();
        known.sort_unstable();
        assert_eq!(sorted, known, "the names a node may present are the table's");
        for spec in SPECS {
            let id = table.identity(spec.name).expect("every service has its identity");
            assert_eq!(*id, blindswitch_bus::access::Identity::of_service(spec));
        }
        let ids = table.identities();
        for topic in Topic::ALL {
            assert!(ids.iter().any(|i| i.publishes.contains(&topic)), "nobody may publish {topic:?}");
        }
        for query in Query::ALL {
            let servers: Vec<_> = ids.iter().filter(|i| i.serves.contains(&query)).collect();
            assert_eq!(servers.len(), 1, "{query:?} has {} servers", servers.len());
            assert!(ids.iter().any(|i| i.asks.contains(&query)), "nobody may ask {query:?}");
        }
        // What the specs say decides who may move the hand or reset the world: a test of the
        // specs, since the table is them.
        let commanders: Vec<_> =
            ids.iter().filter(|i| i.publishes.contains(&Topic::HandCommand)).map(|i| i.name).collect();
        assert_eq!(commanders, [services::TEACHER, services::POLICY]);
        let resetters: Vec<_> =
            ids.iter().filter(|i| i.asks.contains(&Query::WorldReset)).map(|i| i.name).collect();
        assert_eq!(resetters, [services::SUPERVISOR]);
        // `collect` arms the teacher as the supervisor's side of a demonstration.
        let supervisor = table.identity(services::SUPERVISOR).expect("the supervisor's identity");
        assert!(
            supervisor.asks.contains(&Query::TeacherArm) && supervisor.asks.contains(&Query::TeacherStart)
        );
        assert_eq!(table, AccessTable::new(SPECS));
    }

    #[test]
    fn up_starts_what_a_service_needs_before_it_and_breaks_the_loop_in_the_profiles_order() {
        let names = |v: &[&str]| v.iter().map(|s| (*s).to_owned()).collect::<Vec<String>>();
        // The real rig: the skin and the recorder need nothing; the encoder needs the skin;
        // the hand needs a policy that needs the hand (the loop): the hand goes first of it.
        let real = ["hand", "tactile", "recorder", "encoder", "policy", "supervisor"];
        assert_eq!(
            start_order(&names(&real)).expect("known services"),
            names(&["tactile", "recorder", "encoder", "hand", "policy", "supervisor"])
        );
        assert_eq!(
            start_order(&names(&["world", "recorder"])).expect("known"),
            names(&["world", "recorder"])
        );
        // On the sim rig the skin's frames, the encoder and the policy close a loop through
        // the world; the supervisor, which only consumes, goes after it whatever the order.
        let backwards = ["supervisor", "policy", "encoder", "recorder", "world"];
        assert_eq!(
            start_order(&names(&backwards)).expect("known"),
            names(&["policy", "encoder", "recorder", "world", "supervisor"])
        );
        let e = start_order(&names(&["world", "wrold"])).expect_err("no service wrold");
        assert!(format!("{e:#}").contains("wrold"), "{e:#}");
    }

    #[test]
    fn architecture_md_draws_the_graph_the_specs_make() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../ARCHITECTURE.md");
        let text = std::fs::read_to_string(&path).expect("ARCHITECTURE.md reads");
        let chart = blindswitch_bus::spec::mermaid(SPECS);
        assert!(
            text.contains(&format!("```mermaid\n{chart}```\n")),
            "ARCHITECTURE.md's service graph is not `blindswitch graph`'s; put this there:\n{chart}"
        );
    }

    #[test]
    fn every_built_in_profile_with_evals_services_leaves_no_topic_or_query_unanswered() {
        for name in ["sim", "sim-ideal", "sim-secure", "emulated", "real"] {
            let profile = RigProfile::load(name).expect("a built-in profile loads");
            let set = profile_with(&profile, &["encoder", "policy", "supervisor"]).expect("known services");
            let gaps = blindswitch_bus::spec::gaps(&set);
            assert!(gaps.is_empty(), "profile {name}: {gaps:?}");
        }
        // Without the encoder, the policy has no features: the check says so.
        let without: Vec<ServiceSpec> = SPECS.iter().filter(|s| s.name != "encoder").copied().collect();
        let gaps = blindswitch_bus::spec::gaps(&without);
        assert_eq!(
            gaps.unpublished,
            vec![(blindswitch_schemas::keys::Topic::TactileFeatures, vec!["policy"])]
        );
        assert_eq!(gaps.unserved, vec![(Query::EncoderStart, vec!["supervisor"])]);
    }

    /// A container of the compose file.
    #[derive(Debug, Default)]
    struct Container {
        name: String,
        /// The service it runs (`command: ["service", NAME]`); none for the hub.
        service: Option<String>,
        depends_on: Vec<String>,
        /// The service its health check requires (`services --require NAME`).
        health: Option<String>,
    }

    /// The containers of a compose file, read line by line as the file is written (one
    /// container per two-space block under `services:`; the commented-out ones not run).
    fn compose_containers(text: &str) -> Vec<Container> {
        let mut containers = Vec::new();
        let mut in_services = false;
        for line in text.lines().filter(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty()) {
            if !line.starts_with(' ') {
                in_services = line == "services:";
                continue;
            }
            if !in_services {
                continue;
            }
            if let Some(name) = line.strip_prefix("  ").and_then(|l| l.strip_suffix(':')) {
                if !name.starts_with(' ') {
                    containers.push(Container { name: name.to_owned(), ..Container::default() });
                    continue;
                }
            }
            let Some(last) = containers.last_mut() else { continue };
            let l = line.trim();
            if let Some(rest) =
                l.strip_prefix("command: [\"service\", \"").and_then(|r| r.strip_suffix("\"]"))
            {
                last.service = Some(rest.to_owned());
            } else if let Some(list) = l.strip_prefix("depends_on: [").and_then(|r| r.strip_suffix(']')) {
                last.depends_on = list.split(',').map(|d| d.trim().to_owned()).collect();
            } else if let Some((_, rest)) = l.split_once("\"--require\", \"") {
                last.health = rest.split_once('"').map(|(name, _)| name.to_owned());
            }
        }
        containers
    }

    #[test]
    fn the_compose_file_runs_the_sim_rig_with_evals_services_each_after_what_it_needs() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/compose/compose.yaml");
        let text = std::fs::read_to_string(&path).expect("compose.yaml reads");
        let containers = compose_containers(&text);
        let names: Vec<String> = containers.iter().filter_map(|c| c.service.clone()).collect();
        assert!(names.len() >= 2, "{}: no `service` commands read in it: {containers:?}", path.display());
        // The same services as the sim profile with what eval starts beside it.
        let sim = RigProfile::load("sim").expect("the sim profile loads");
        let want = profile_with(&sim, &["encoder", "policy", "supervisor"]).expect("known services");
        let mut sorted = names.clone();
        sorted.sort();
        let mut want_names: Vec<String> = want.iter().map(|s| s.name.to_owned()).collect();
        want_names.sort();
        assert_eq!(sorted, want_names, "{}: the containers are not the sim rig's services", path.display());
        let set: Vec<ServiceSpec> = names.iter().filter_map(|n| spec(n)).copied().collect();
        let gaps = blindswitch_bus::spec::gaps(&set);
        assert!(gaps.is_empty(), "compose.yaml: {gaps:?}");
        // Each container after the hub and only after services `up` would start before it;
        // its health check asks for its own service.
        let order = start_order(&names).expect("known services");
        let position = |n: &str| order.iter().position(|o| o == n);
        for Container { name: container, service, depends_on: depends, health } in &containers {
            let Some(service) = service else { continue };
            assert_eq!(container, service, "the container is named for its service");
            assert!(depends.iter().any(|d| d == "hub"), "{container} starts before the hub: {depends:?}");
            for d in depends.iter().filter(|d| *d != "hub") {
                assert!(
                    position(d) < position(service),
                    "{container} waits for {d}, which `up` starts after it ({order:?})"
                );
            }
            assert_eq!(health.as_deref(), Some(service.as_str()), "{container}'s health check");
        }
    }

    #[test]
    fn a_misspelt_topic_left_out_of_recordings_is_refused_naming_the_topics_there_are() {
        let mut profile = RigProfile::load("sim").expect("the sim profile loads");
        profile.set("supervisor.record_exclude=[\"tactile/rwa\"]").expect("--set takes any value");
        let e = format!("{:#}", check_settings(&profile).expect_err("no topic tactile/rwa"));
        assert!(e.contains("[supervisor]: `tactile/rwa` is no topic; the topics are hand/state,"), "{e}");
        assert!(e.contains("tactile/raw"), "{e}");
    }

    #[test]
    fn a_setting_no_service_has_is_refused_by_section_and_key() {
        let mut profile = RigProfile::load("sim").expect("the sim profile loads");
        profile.set("encoder.targets=\"force\"").expect("--set takes any key");
        let e = check_settings(&profile).expect_err("encoder has no `targets`");
        assert!(format!("{e:#}").contains("[encoder]: unknown field `targets`"), "{e:#}");
    }
}
