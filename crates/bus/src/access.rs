//! Who may do what on a secured bus: the identities (one certificate each, its common name the
//! identity's name) and the Zenoh access-control policy the hub enforces for them.
//!
//! A service's rights are not written here: they are its [`ServiceSpec`] (what it publishes,
//! serves and asks), so the graph `blindswitch graph` draws and the policy the hub enforces
//! are one declaration ([`AccessTable::new`], given every service of the build). This module
//! adds the identities that are no service (the hub, an operator's and a viewer's tools, a
//! relay, the bench) and the rules. Deny by default: an identity may publish only the topics
//! it owns, serve only its own queries and ask only the queries listed for it. Every identity
//! may subscribe to every topic of the rig (the recorder, the judge and a viewer need all of
//! them; the bus carries no secrets, the harm is in what is written), watch liveliness and ask
//! any service's counters. A client whose certificate names no identity of the table gets
//! nothing.
//!
//! The hub is the only enforcement point, so on a secured bus every session is a client of the
//! hub ([`crate::config::session_config`]): a peer-to-peer link would bypass the policy.
//!
//! Identities are per rig: a certificate's common name is `<identity>@<rig>` (`policy@sim0`),
//! and every rule names the rig's own keys (`bs/sim0/...`), so one rig's policy certificate
//! commands no other rig, even through a hub they share.

use std::borrow::Cow;

use blindswitch_schemas::keys::{services, Query, RigId, Topic, ROOT};

use crate::spec::ServiceSpec;

/// One identity of a secured rig and what it may do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    /// Its name: the common name of its certificate, and the file stem of `<name>.pem` /
    /// `<name>.key` in the TLS folder.
    pub name: &'static str,
    /// What it is, for `blindswitch certs init`'s listing.
    pub role: &'static str,
    /// Topics it may publish.
    pub publishes: Cow<'static, [Topic]>,
    /// Control queries it serves (declares the queryable, answers).
    pub serves: Cow<'static, [Query]>,
    /// Control queries it may ask.
    pub asks: Cow<'static, [Query]>,
    /// Whether it is a service (announces a liveliness token and serves its counters).
    pub service: bool,
}

impl Identity {
    /// The identity of a service: what its spec says it publishes and serves, and every
    /// query it asks, may ask, or lends its identity to a tool to ask.
    pub fn of_service(spec: &ServiceSpec) -> Self {
        let mut asks: Vec<Query> = Vec::new();
        for q in spec.asks.iter().chain(spec.may_ask).chain(spec.tools_ask) {
            if !asks.contains(q) {
                asks.push(*q);
            }
        }
        Self {
            name: spec.name,
            role: spec.role,
            publishes: Cow::Borrowed(spec.publishes),
            serves: Cow::Borrowed(spec.serves),
            asks: Cow::Owned(asks),
            service: true,
        }
    }

    const fn fixed(name: &'static str, role: &'static str, asks: &'static [Query]) -> Self {
        Self {
            name,
            role,
            publishes: Cow::Borrowed(&[]),
            serves: Cow::Borrowed(&[]),
            asks: Cow::Borrowed(asks),
            service: false,
        }
    }
}

/// The identity of the hub (a router: it enforces the policy and is not subject to it).
pub const HUB: &str = "hub";
/// The identity a tool presents unless told otherwise: a person at the rig who runs
/// protocols, judges trials and reads results, and moves nothing directly.
pub const OPERATOR: &str = "operator";
/// A read-only identity: subscribes, watches and queries results, nothing else.
pub const VIEWER: &str = "viewer";
/// The identity of `blindswitch-dev bench bus` (its probes and echoes only).
pub const BENCH: &str = "bench";
/// The identity of a hub on another host chained to the rig's hub (`blindswitch hub --chain`):
/// the services on that host are its clients and talk to each other through it, so only what
/// crosses between the hosts crosses the link. It enforces this table on its own clients; the
/// rig's hub grants it what the identities it carries may do, and nothing else.
pub const RELAY: &str = "relay";
/// The identities whose services a [`RELAY`] carries: the pair that runs on a GPU host. An
/// operator's or a viewer's tool on that host dials the rig's hub itself.
pub const RELAY_CARRIES: &[&str] = &[services::ENCODER, services::POLICY];

/// The identities that are no service but the hub: the people's tools, the relay and the
/// bench.
/// A service's identity is not written here: it is its spec ([`AccessTable::new`]).
fn tool_identities() -> [Identity; 4] {
    [
        Identity::fixed(
            OPERATOR,
            "a person's tools: run protocols, judge trials, read results",
            &[
                // `collect` on the real rig runs the demonstrations as the operator: it arms and
                // starts the teacher, and the operator's word goes to it.
                Query::SupervisorRun,
                Query::SupervisorResults,
                Query::SupervisorJudge,
                Query::TeacherArm,
                Query::TeacherStart,
                Query::TeacherJudge,
            ],
        ),
        Identity::fixed(VIEWER, "read-only: subscribe, watch, query results", &[Query::SupervisorResults]),
        // Its rights are the union of RELAY_CARRIES' (`access_control`), not listed here, so
        // the table of who publishes what names each topic's real publisher.
        Identity::fixed(
            RELAY,
            "a hub on another host chained to this one: carries a remote encoder and policy",
            &[],
        ),
        Identity {
            publishes: Cow::Borrowed(&[Topic::BenchPing, Topic::BenchPong]),
            service: true,
            ..Identity::fixed(BENCH, "blindswitch-dev bench bus", &[])
        },
    ]
}

/// The names of every identity a secured rig of this build has, services first: what a
/// certificate's common name may name. Services by `keys::services`, whose constants the
/// specs' names are.
pub const NAMES: &[&str] = &[
    services::WORLD,
    services::HAND,
    services::TACTILE,
    services::TEACHER,
    services::RECORDER,
    services::ENCODER,
    services::POLICY,
    services::SUPERVISOR,
    OPERATOR,
    VIEWER,
    RELAY,
    BENCH,
    HUB,
];

/// Who may do what on a secured rig: the hub, one identity per service as its spec declares
/// it, and the tools' identities. Deny by default; [`AccessTable::access_control`] is the
/// Zenoh policy of it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AccessTable {
    identities: Vec<Identity>,
}

impl AccessTable {
    /// The table of a rig whose services are `services` (every service this build has:
    /// `registry::SPECS`, so that each has its certificate): the hub first, then each
    /// service's identity from its spec, then the tools'.
    pub fn new(services: &[ServiceSpec]) -> Self {
        let hub = Identity::fixed(HUB, "the hub (Zenoh router); enforces this table", &[]);
        let identities = std::iter::once(hub)
            .chain(services.iter().map(Identity::of_service))
            .chain(tool_identities())
            .collect();
        Self { identities }
    }

    /// Every identity, in the order `certs` lists them.
    pub fn identities(&self) -> &[Identity] {
        &self.identities
    }

    /// The identity of this name, if the table has one.
    pub fn identity(&self, name: &str) -> Option<&Identity> {
        self.identities.iter().find(|i| i.name == name)
    }

    /// Zenoh's `access_control` section for the hub of `rig`: deny by default, the table
    /// allowed to the certificates of this rig's identities, on this rig's keys.
    pub fn access_control(&self, rig: &RigId) -> serde_json::Value {
        self.access_control_of(rig, HUB)
    }
}

/// The name of the identity a bus node named `node` presents: the node's own name, or the
/// part before its first `-` (`supervisor-recorder` is the supervisor's, `bench-echo` the
/// bench's); `None` when neither is an identity's name (then the process must be told one).
pub fn identity_of_node(node: &str) -> Option<&'static str> {
    let known = |name: &str| NAMES.iter().copied().find(|n| *n == name);
    known(node).or_else(|| node.split_once('-').and_then(|(head, _)| known(head)))
}

/// The common name of `identity`'s certificate on `rig`: `policy@sim0`.
pub fn common_name(identity: &str, rig: &RigId) -> String {
    format!("{identity}@{rig}")
}

/// A wildcard pattern of one rig's keys, `bs/<rig>/<pattern>`, for the rules' own patterns
/// that no service subscribes with (`*/stats`, `recorder$*/alive`); every key and selector a
/// service uses comes from `keys`.
fn of_rig(rig: &RigId, pattern: &str) -> String {
    format!("{ROOT}/{rig}/{pattern}")
}

/// The keys of a query: its own, and everything under it (the results query answers on
/// `supervisor/results/**`).
fn query_keys(rig: &RigId, query: Query) -> [String; 2] {
    [rig.query_key(query), rig.query_tree(query)]
}

/// Every kind of message Zenoh's access control tells apart.
const EVERY_MESSAGE: &[&str] = &[
    "put",
    "delete",
    "query",
    "reply",
    "declare_subscriber",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

fn rule(id: String, flows: &[&str], messages: &[&str], keys: Vec<String>) -> serde_json::Value {
    serde_json::json!({
        "id": id,
        "permission": "allow",
        "flows": flows,
        "messages": messages,
        "key_exprs": keys,
    })
}

impl AccessTable {
    /// The `access_control` section a hub presenting `hub` enforces: the rig's own hub
    /// ([`HUB`]) admits every identity; a [`RELAY`] admits only the identities it carries (and
    /// the rig's hub it is chained to), so a certificate the rig's hub would let do more than
    /// the relay may (the supervisor's, an operator's) gets nothing through it.
    pub fn access_control_of(&self, rig: &RigId, hub: &str) -> serde_json::Value {
        let admitted = |name: &str| hub != RELAY || name == HUB || RELAY_CARRIES.contains(&name);
        let any_rig = |path: &str| of_rig(rig, path);
        let query_keys = |query: Query| query_keys(rig, query);
        let everything = rig.all();
        let mut rules = vec![
            // What the hub forwards to a member: data it subscribed to, queries for queryables it
            // was allowed to declare, replies to its queries, others' declarations. The checks that
            // matter are on what a member sends (ingress).
            rule("deliver".into(), &["egress"], EVERY_MESSAGE, vec![everything.clone()]),
            rule("read".into(), &["ingress"], &["declare_subscriber"], vec![everything]),
            rule(
                "watch".into(),
                &["ingress"],
                &["declare_liveliness_subscriber", "liveliness_query"],
                vec![rig.alive_selector()],
            ),
            rule("counters".into(), &["ingress"], &["query"], vec![any_rig("*/stats")]),
            // The rig's hub, seen from a relay chained to it: the relay forwards what the rig's
            // hub sends, which that hub has already checked against this table.
            rule("upstream".into(), &["ingress"], EVERY_MESSAGE, vec![rig.all()]),
        ];
        let mut policies = Vec::new();
        let mut subjects = Vec::new();
        if hub == RELAY {
            // Only at a relay: at the rig's own hub nobody presents the hub's certificate, and a
            // stolen copy of it must get nothing there.
            policies.push(serde_json::json!({ "rules": ["deliver", "upstream"], "subjects": [HUB] }));
            subjects.push(serde_json::json!({ "id": HUB, "cert_common_names": [common_name(HUB, rig)] }));
        }
        let mut relay: Vec<String> = Vec::new();
        for id in self.identities.iter().filter(|i| i.name != HUB && i.name != RELAY && admitted(i.name)) {
            let mut own = vec!["deliver".to_owned(), "read".into(), "watch".into(), "counters".into()];
            let mut publishes: Vec<String> = id.publishes.iter().map(|t| rig.topic_key(*t)).collect();
            if id.name == BENCH {
                // `bench bus` also sends raw bytes under its topics (`bench/ping/raw`).
                publishes.push(any_rig("bench/**"));
            }
            if !publishes.is_empty() {
                rules.push(rule(format!("{}-publish", id.name), &["ingress"], &["put"], publishes));
                own.push(format!("{}-publish", id.name));
            }
            let mut serves: Vec<String> = id.serves.iter().flat_map(|q| query_keys(*q)).collect();
            if id.service {
                // `supervisor-recorder`, `recorder-demo`: the nodes a service opens beside its own.
                serves.push(any_rig(&format!("{}$*/stats", id.name)));
                rules.push(rule(
                    format!("{}-alive", id.name),
                    &["ingress"],
                    &["liveliness_token"],
                    vec![any_rig(&format!("{}$*/alive", id.name))],
                ));
                own.push(format!("{}-alive", id.name));
            }
            if !serves.is_empty() {
                rules.push(rule(
                    format!("{}-serve", id.name),
                    &["ingress"],
                    &["declare_queryable", "reply"],
                    serves,
                ));
                own.push(format!("{}-serve", id.name));
            }
            let asks: Vec<String> = id.asks.iter().flat_map(|q| query_keys(*q)).collect();
            if !asks.is_empty() {
                rules.push(rule(format!("{}-ask", id.name), &["ingress"], &["query"], asks));
                own.push(format!("{}-ask", id.name));
            }
            subjects
                .push(serde_json::json!({ "id": id.name, "cert_common_names": [common_name(id.name, rig)] }));
            if RELAY_CARRIES.contains(&id.name) {
                // A relay may do what its carried services may: their rules, each once.
                for r in &own {
                    if !relay.contains(r) {
                        relay.push(r.clone());
                    }
                }
            }
            policies.push(serde_json::json!({ "rules": own, "subjects": [id.name] }));
        }
        if admitted(RELAY) {
            subjects.push(serde_json::json!({ "id": RELAY, "cert_common_names": [common_name(RELAY, rig)] }));
            policies.push(serde_json::json!({ "rules": relay, "subjects": [RELAY] }));
        }
        serde_json::json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A spec of a service that publishes, serves and asks these.
    const fn spec(
        name: &'static str,
        publishes: &'static [Topic],
        serves: &'static [Query],
        asks: &'static [Query],
    ) -> ServiceSpec {
        crate::spec::tests::spec(name, publishes, &[], serves, asks)
    }

    /// A rig of three services, declared as their specs would be.
    fn table() -> AccessTable {
        AccessTable::new(&[
            spec(services::ENCODER, &[Topic::TactileFeatures], &[Query::EncoderStart], &[]),
            spec(
                services::POLICY,
                &[Topic::HandCommand, Topic::PolicyOutput],
                &[Query::PolicyStart, Query::PolicyStop],
                &[],
            ),
            ServiceSpec {
                may_ask: &[Query::WorldReset, Query::EncoderStart],
                tools_ask: &[Query::TeacherArm],
                ..spec(
                    services::SUPERVISOR,
                    &[Topic::TrialEvents],
                    &[],
                    &[Query::EncoderStart, Query::PolicyStart],
                )
            },
        ])
    }

    #[test]
    fn a_services_identity_is_its_spec_and_asks_what_it_and_its_tools_ask_once_each() {
        let table = table();
        let names: Vec<&str> = table.identities().iter().map(|i| i.name).collect();
        assert_eq!(names, [HUB, "encoder", "policy", "supervisor", OPERATOR, VIEWER, RELAY, BENCH]);
        let policy = table.identity(services::POLICY).unwrap();
        assert_eq!(*policy.publishes, [Topic::HandCommand, Topic::PolicyOutput]);
        assert_eq!(*policy.serves, [Query::PolicyStart, Query::PolicyStop]);
        assert!(policy.asks.is_empty() && policy.service);
        let supervisor = table.identity(services::SUPERVISOR).unwrap();
        assert_eq!(
            *supervisor.asks,
            [Query::EncoderStart, Query::PolicyStart, Query::WorldReset, Query::TeacherArm]
        );
        let viewer = table.identity(VIEWER).unwrap();
        assert!(viewer.publishes.is_empty() && viewer.serves.is_empty() && !viewer.service);
        assert_eq!(*viewer.asks, [Query::SupervisorResults]);
        // A service the table was not given has no identity: its certificate gets nothing.
        assert!(table.identity(services::WORLD).is_none());
        let acl = table.access_control(&RigId::new("sim0").unwrap());
        assert!(!acl["subjects"].as_array().unwrap().iter().any(|s| s["id"] == services::WORLD));
    }

    #[test]
    fn nodes_present_their_service_identity() {
        assert_eq!(identity_of_node("supervisor-recorder"), Some(services::SUPERVISOR));
        assert_eq!(identity_of_node("bench-echo"), Some(BENCH));
        assert_eq!(identity_of_node("policy"), Some(services::POLICY));
        assert!(identity_of_node("collect").is_none());
    }

    #[test]
    fn the_policy_is_a_zenoh_access_control_section_that_names_one_rig() {
        let rig = RigId::new("sim0").unwrap();
        let table = table();
        let acl = table.access_control(&rig);
        let mut config = zenoh::Config::default();
        config.insert_json5("access_control", &acl.to_string()).unwrap();
        assert_eq!(acl["default_permission"], "deny");
        // Every identity but the hub's (a relay's too).
        assert_eq!(acl["subjects"].as_array().unwrap().len(), table.identities().len() - 1);
        let policy = acl["subjects"].as_array().unwrap().iter().find(|s| s["id"] == "policy").unwrap();
        assert_eq!(policy["cert_common_names"], serde_json::json!(["policy@sim0"]));
        for rule in acl["rules"].as_array().unwrap() {
            for key in rule["key_exprs"].as_array().unwrap() {
                assert!(
                    key.as_str().unwrap().starts_with("bs/sim0/"),
                    "a rule reaches beyond the rig: {rule}"
                );
            }
        }
    }

    #[test]
    fn a_relay_may_do_what_the_encoder_and_the_policy_may_and_no_more() {
        let rig = RigId::new("sim0").unwrap();
        let table = table();
        let acl = table.access_control(&rig);
        let rules = |subject: &str| rules_of(&acl, subject);
        let mut relay = rules(RELAY);
        relay.sort();
        let mut carried: Vec<String> =
            rules(services::ENCODER).into_iter().chain(rules(services::POLICY)).collect();
        carried.sort();
        carried.dedup();
        assert_eq!(relay, carried);
        assert!(relay.contains(&"policy-publish".to_owned()) && relay.contains(&"encoder-serve".to_owned()));
        // It cannot reset the world, start a run or judge a trial: no identity's asks.
        assert!(!relay.iter().any(|r| r.ends_with("-ask")), "{relay:?}");
        let relay_cn = acl["subjects"].as_array().unwrap().iter().find(|s| s["id"] == RELAY).unwrap();
        assert_eq!(relay_cn["cert_common_names"], serde_json::json!(["relay@sim0"]));
        // The relay itself admits only what it carries, and the rig's hub.
        let at_relay = table.access_control_of(&rig, RELAY);
        let mut admitted: Vec<&str> =
            at_relay["subjects"].as_array().unwrap().iter().map(|s| s["id"].as_str().unwrap()).collect();
        admitted.sort_unstable();
        assert_eq!(admitted, [services::ENCODER, HUB, services::POLICY]);
        assert_eq!(at_relay["policies"].as_array().unwrap().len(), 3);
        // The rig's hub, seen from a relay, passes on what it has checked; at the rig's own
        // hub its certificate is nobody's.
        assert_eq!(rules_of(&at_relay, HUB), ["deliver", "upstream"]);
        assert!(!acl["subjects"].as_array().unwrap().iter().any(|s| s["id"] == HUB));
    }

    /// The rule ids of `subject`'s policy in an `access_control` section.
    fn rules_of(acl: &serde_json::Value, subject: &str) -> Vec<String> {
        let policy = acl["policies"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["subjects"] == serde_json::json!([subject]))
            .unwrap_or_else(|| panic!("no policy for {subject}"));
        policy["rules"].as_array().unwrap().iter().map(|r| r.as_str().unwrap().to_owned()).collect()
    }
}
