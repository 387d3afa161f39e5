//! Who may do what on a secured bus: the identities (one certificate each, its common name the
//! identity's name) and the Zenoh access-control policy the hub enforces for them.
//!
//! The table is the one place that says which process may actuate the hand, reset the world
//! or start a policy. Deny by default: an identity may publish only the topics it owns, serve
//! only its own queries and ask only the queries listed for it. Every identity may subscribe to
//! every topic of the rig (the recorder, the judge and a viewer need all of them; the bus
//! carries no secrets, the harm is in what is written), watch liveliness and ask any service's
//! counters. A client whose certificate names no identity of the table gets nothing.
//!
//! The hub is the only enforcement point, so on a secured bus every session is a client of the
//! hub ([`crate::config::session_config`]): a peer-to-peer link would bypass the policy.
//!
//! Identities are per rig: a certificate's common name is `<identity>@<rig>` (`policy@sim0`),
//! and every rule names the rig's own keys (`bs/sim0/...`), so one rig's policy certificate
//! commands no other rig, even through a hub they share.

use blindswitch_schemas::keys::{services, Query, RigId, Topic, ROOT};

/// One identity of a secured rig and what it may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Identity {
    /// Its name: the common name of its certificate, and the file stem of `<name>.pem` /
    /// `<name>.key` in the TLS folder.
    pub name: &'static str,
    /// What it is, for `blindswitch certs init`'s listing.
    pub role: &'static str,
    /// Topics it may publish.
    pub publishes: &'static [Topic],
    /// Control queries it serves (declares the queryable, answers).
    pub serves: &'static [Query],
    /// Control queries it may ask.
    pub asks: &'static [Query],
    /// Whether it is a service (announces a liveliness token and serves its counters).
    pub service: bool,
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

/// Every identity of a secured rig. `blindswitch certs init` makes one certificate each.
pub const IDENTITIES: &[Identity] = &[
    Identity {
        name: HUB,
        role: "the hub (Zenoh router); enforces this table",
        publishes: &[],
        serves: &[],
        asks: &[],
        service: false,
    },
    Identity {
        name: services::WORLD,
        role: "the simulated rig: hand state, skin frames, ground truth",
        publishes: &[Topic::HandState, Topic::TactileRaw, Topic::WorldState, Topic::WorldHand],
        serves: &[Query::WorldReset, Query::WorldObjects],
        asks: &[],
        service: true,
    },
    Identity {
        name: services::HAND,
        role: "the Allegro Hand driver",
        publishes: &[Topic::HandState, Topic::HandStatus],
        serves: &[],
        asks: &[],
        service: true,
    },
    Identity {
        name: services::TACTILE,
        role: "the uSkin driver",
        publishes: &[Topic::TactileRaw, Topic::TactileStatus],
        serves: &[],
        asks: &[],
        service: true,
    },
    Identity {
        name: services::ENCODER,
        role: "the tactile feature encoder",
        publishes: &[Topic::TactileFeatures],
        serves: &[Query::EncoderStart],
        asks: &[],
        service: true,
    },
    Identity {
        name: services::POLICY,
        role: "the attention-LSTM policy: the one that commands the hand in a trial",
        publishes: &[Topic::HandCommand, Topic::PolicyOutput],
        serves: &[Query::PolicyStart, Query::PolicyStop],
        asks: &[],
        service: true,
    },
    Identity {
        // The teacher commands the hand too: it is the scripted policy of the demonstrations,
        // started and stopped by the supervisor's side (`collect`) as the policy is.
        name: services::TEACHER,
        role: "the scripted teacher of the demonstrations (commands the hand when armed)",
        publishes: &[Topic::HandCommand, Topic::TeacherState, Topic::TeacherEvents],
        serves: &[Query::TeacherArm, Query::TeacherStart, Query::TeacherJudge],
        asks: &[],
        service: true,
    },
    Identity {
        name: services::RECORDER,
        role: "the recorder (reads everything)",
        publishes: &[],
        serves: &[],
        asks: &[],
        service: true,
    },
    Identity {
        name: services::SUPERVISOR,
        role: "the supervisor: resets the world, starts and stops encoder and policy, stores trials",
        publishes: &[Topic::TrialEvents],
        serves: &[Query::SupervisorRun, Query::SupervisorResults, Query::SupervisorJudge],
        asks: &[
            Query::WorldReset,
            Query::WorldObjects,
            Query::EncoderStart,
            Query::PolicyStart,
            Query::PolicyStop,
            Query::TeacherArm,
            Query::TeacherStart,
        ],
        service: true,
    },
    Identity {
        name: OPERATOR,
        role: "a person's tools: run protocols, judge trials, read results",
        publishes: &[],
        serves: &[],
        // `collect` on the real rig runs the demonstrations as the operator: it arms and starts
        // the teacher, and the operator's word goes to it.
        asks: &[
            Query::SupervisorRun,
            Query::SupervisorResults,
            Query::SupervisorJudge,
            Query::TeacherArm,
            Query::TeacherStart,
            Query::TeacherJudge,
        ],
        service: false,
    },
    Identity {
        name: VIEWER,
        role: "read-only: subscribe, watch, query results",
        publishes: &[],
        serves: &[],
        asks: &[Query::SupervisorResults],
        service: false,
    },
    Identity {
        // Its rights are the union of RELAY_CARRIES' (access_control), not listed here, so
        // the table of who publishes what names each topic's real publisher.
        name: RELAY,
        role: "a hub on another host chained to this one: carries a remote encoder and policy",
        publishes: &[],
        serves: &[],
        asks: &[],
        service: false,
    },
    Identity {
        name: BENCH,
        role: "blindswitch-dev bench bus",
        publishes: &[Topic::BenchPing, Topic::BenchPong],
        serves: &[],
        asks: &[],
        service: true,
    },
];

/// The identity of this name, if the table has one.
pub fn identity(name: &str) -> Option<&'static Identity> {
    IDENTITIES.iter().find(|i| i.name == name)
}

/// The identity a bus node named `node` presents: the node's own name, or the part before its
/// first `-` (`supervisor-recorder` is the supervisor's, `bench-echo` the bench's); `None`
/// when neither is in the table (then the process must be told one).
pub fn identity_of_node(node: &str) -> Option<&'static Identity> {
    identity(node).or_else(|| node.split_once('-').and_then(|(head, _)| identity(head)))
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

/// Zenoh's `access_control` section for the hub of `rig`: deny by default, the table above
/// allowed to the certificates of this rig's identities, on this rig's keys.
pub fn access_control(rig: &RigId) -> serde_json::Value {
    access_control_of(rig, HUB)
}

/// The `access_control` section a hub presenting `hub` enforces: the rig's own hub
/// ([`HUB`]) admits every identity; a [`RELAY`] admits only the identities it carries (and the
/// rig's hub it is chained to), so a certificate the rig's hub would let do more than the
/// relay may (the supervisor's, an operator's) gets nothing through it.
pub fn access_control_of(rig: &RigId, hub: &str) -> serde_json::Value {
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
    for id in IDENTITIES.iter().filter(|i| i.name != HUB && i.name != RELAY && admitted(i.name)) {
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
        subjects.push(serde_json::json!({ "id": id.name, "cert_common_names": [common_name(id.name, rig)] }));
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_has_a_publisher_and_every_query_a_server_and_a_caller() {
        for topic in Topic::ALL {
            assert!(IDENTITIES.iter().any(|i| i.publishes.contains(&topic)), "nobody publishes {topic:?}");
        }
        for query in Query::ALL {
            let servers: Vec<_> = IDENTITIES.iter().filter(|i| i.serves.contains(&query)).collect();
            assert_eq!(servers.len(), 1, "{query:?} has {} servers", servers.len());
            assert!(IDENTITIES.iter().any(|i| i.asks.contains(&query)), "nobody may ask {query:?}");
        }
    }

    #[test]
    fn only_the_policy_and_the_teacher_command_the_hand_and_only_the_supervisor_resets() {
        let commanders: Vec<_> =
            IDENTITIES.iter().filter(|i| i.publishes.contains(&Topic::HandCommand)).map(|i| i.name).collect();
        assert_eq!(commanders, [services::POLICY, services::TEACHER]);
        let resetters: Vec<_> =
            IDENTITIES.iter().filter(|i| i.asks.contains(&Query::WorldReset)).map(|i| i.name).collect();
        assert_eq!(resetters, [services::SUPERVISOR]);
        let viewer = identity(VIEWER).unwrap();
        assert!(viewer.publishes.is_empty() && viewer.serves.is_empty());
        assert_eq!(viewer.asks, [Query::SupervisorResults]);
    }

    #[test]
    fn nodes_present_their_service_identity() {
        assert_eq!(identity_of_node("supervisor-recorder").map(|i| i.name), Some(services::SUPERVISOR));
        assert_eq!(identity_of_node("bench-echo").map(|i| i.name), Some(BENCH));
        assert_eq!(identity_of_node("policy").map(|i| i.name), Some(services::POLICY));
        assert!(identity_of_node("collect").is_none());
    }

    #[test]
    fn the_policy_is_a_zenoh_access_control_section_that_names_one_rig() {
        let rig = RigId::new("sim0").unwrap();
        let mut config = zenoh::Config::default();
        config.insert_json5("access_control", &access_control(&rig).to_string()).unwrap();
        let acl = access_control(&rig);
        assert_eq!(acl["default_permission"], "deny");
        // Every identity but the hub's (a relay's too).
        assert_eq!(acl["subjects"].as_array().unwrap().len(), IDENTITIES.len() - 1);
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
        let acl = access_control(&rig);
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
        let at_relay = access_control_of(&rig, RELAY);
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
