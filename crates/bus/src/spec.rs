//! The service graph as data. Each service crate declares one [`ServiceSpec`] (`SPEC`): the
//! topics it publishes and needs, those it takes when they are there, the queries it serves
//! and asks, and how its process runs. The `blindswitch` binary collects them
//! (`registry::SPECS`) and derives from them the services it knows, their runtimes, `up`'s
//! start order ([`start_order`]), `blindswitch graph` (the Mermaid chart ARCHITECTURE.md
//! embeds), `graph --check`, and the access table of a secured bus
//! ([`crate::access::AccessTable::new`]).

use std::collections::BTreeMap;

use blindswitch_schemas::keys::{Query, Topic};

use crate::cli::{Priority, Workers};

/// What one service is on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceSpec {
    /// Its name: the profile's `services` entry, its section, its liveliness token and its
    /// certificate's identity.
    pub name: &'static str,
    /// What it does, in a few words.
    pub role: &'static str,
    /// Topics it publishes.
    pub publishes: &'static [Topic],
    /// Topics it cannot work without: a rig that has no publisher for one is incomplete.
    pub needs: &'static [Topic],
    /// Topics it takes when some service publishes them (the device drivers' status, which a
    /// simulated rig has none of; everything, for the recorder).
    pub takes: &'static [Topic],
    /// Control queries it serves.
    pub serves: &'static [Query],
    /// Control queries it cannot work without an answer to.
    pub asks: &'static [Query],
    /// Control queries it asks only on some rigs (the supervisor resets a simulated world;
    /// on the real rig an operator places the bottle).
    pub may_ask: &'static [Query],
    /// Control queries a tool asks with this service's identity, as its side of the work
    /// (`collect` arms and starts the teacher as the supervisor's side of a demonstration):
    /// its certificate may ask them, and no graph draws them.
    pub tools_ask: &'static [Query],
    /// The threads of a process that runs it alone.
    pub workers: Workers,
    /// How that process is scheduled against the machine's others.
    pub priority: Priority,
}

/// What a set of services would leave without a publisher or a server.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Gaps {
    /// Needed topics nobody of the set publishes, with who needs them.
    pub unpublished: Vec<(Topic, Vec<&'static str>)>,
    /// Asked queries nobody of the set serves, with who asks them.
    pub unserved: Vec<(Query, Vec<&'static str>)>,
}

impl Gaps {
    /// Whether every need and every question has an answer.
    pub fn is_empty(&self) -> bool {
        self.unpublished.is_empty() && self.unserved.is_empty()
    }
}

/// The needed topics and asked queries of `set` that no member publishes or serves.
pub fn gaps(set: &[ServiceSpec]) -> Gaps {
    let mut unpublished: BTreeMap<String, (Topic, Vec<&'static str>)> = BTreeMap::new();
    let mut unserved: BTreeMap<String, (Query, Vec<&'static str>)> = BTreeMap::new();
    for s in set {
        for t in s.needs.iter().filter(|t| !set.iter().any(|p| p.publishes.contains(t))) {
            unpublished.entry(t.path()).or_insert((*t, Vec::new())).1.push(s.name);
        }
        for q in s.asks.iter().filter(|q| !set.iter().any(|p| p.serves.contains(q))) {
            unserved.entry(q.path().to_owned()).or_insert((*q, Vec::new())).1.push(s.name);
        }
    }
    Gaps { unpublished: unpublished.into_values().collect(), unserved: unserved.into_values().collect() }
}

/// `set` in the order a rig starts it: a service after every other of the set that publishes
/// a topic it needs or serves a query it asks, so that it does not spend its first moments
/// waiting. The members of a loop (the hand needs the commands of a policy that needs the
/// hand's state) start one after the other in `set`'s own order, once what the loop needs from
/// outside it is up; otherwise too `set`'s order decides between services that could go next.
pub fn start_order(set: &[ServiceSpec]) -> Vec<ServiceSpec> {
    let n = set.len();
    // provides[p][s]: p publishes something s needs, or serves something s asks.
    let mut reach: Vec<Vec<bool>> = (0..n)
        .map(|p| {
            (0..n)
                .map(|s| {
                    p != s
                        && (set[s].needs.iter().any(|t| set[p].publishes.contains(t))
                            || set[s].asks.iter().any(|q| set[p].serves.contains(q)))
                })
                .collect()
        })
        .collect();
    let provides = reach.clone();
    for k in 0..n {
        for a in 0..n {
            for b in 0..n {
                reach[a][b] = reach[a][b] || (reach[a][k] && reach[k][b]);
            }
        }
    }
    let same_loop = |a: usize, b: usize| a == b || (reach[a][b] && reach[b][a]);
    let mut started = vec![false; n];
    let mut order = Vec::with_capacity(n);
    while order.len() < n {
        // The first service not started whose loop's providers from outside the loop all are.
        let next = (0..n)
            .filter(|&s| !started[s])
            .find(|&s| {
                (0..n)
                    .filter(|&m| same_loop(m, s))
                    .all(|m| (0..n).all(|p| !provides[p][m] || started[p] || same_loop(p, s)))
            })
            .unwrap_or_else(|| (0..n).find(|&s| !started[s]).unwrap_or(0));
        started[next] = true;
        order.push(set[next]);
    }
    order
}

/// The graph of `specs` as a Mermaid flowchart: a node per service; a solid edge from a
/// publisher to each service that needs the topic, a dotted one to each that takes it when
/// there (a service that takes every topic, the recorder, gets one edge from a node for the
/// whole bus instead of thirteen); a thick edge labelled with the query from who asks (or
/// may ask) to who serves. Edges between the same two services carry all their topics in one
/// label.
pub fn mermaid(specs: &[ServiceSpec]) -> String {
    let mut out = String::from("flowchart LR\n");
    for s in specs {
        out.push_str(&format!("  {}[\"{}\"]\n", s.name, s.name));
    }
    let takes_all = |s: &ServiceSpec| Topic::ALL.iter().all(|t| s.takes.contains(t) || s.needs.contains(t));
    // (from, to, arrow) -> labels, in a stable order.
    let mut edges: BTreeMap<(usize, usize, &str), Vec<String>> = BTreeMap::new();
    for (ti, to) in specs.iter().enumerate() {
        let all = takes_all(to);
        for (topics, kind) in [(to.needs, "-->"), (to.takes, "-.->")] {
            for t in topics.iter().filter(|_| !all || kind == "-->") {
                for (fi, _) in
                    specs.iter().enumerate().filter(|(_, p)| p.publishes.contains(t) && p.name != to.name)
                {
                    edges.entry((fi, ti, kind)).or_default().push(t.path());
                }
            }
        }
        if all {
            out.push_str(&format!("  bus((\"every topic\")) -.-> {}\n", to.name));
        }
    }
    for (ai, asker) in specs.iter().enumerate() {
        for q in asker.asks.iter().chain(asker.may_ask) {
            for (si, _) in specs.iter().enumerate().filter(|(_, s)| s.serves.contains(q)) {
                edges.entry((ai, si, "==>")).or_default().push(q.path().to_owned());
            }
        }
    }
    for ((from, to, kind), labels) in edges {
        out.push_str(&format!(
            "  {} {kind}|\"{}\"| {}\n",
            specs[from].name,
            labels.join("<br>"),
            specs[to].name
        ));
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A spec of a one-thread loop service that takes nothing and may ask nothing: what the
    /// graph's and the access table's tests build their rigs of.
    pub(crate) const fn spec(
        name: &'static str,
        publishes: &'static [Topic],
        needs: &'static [Topic],
        serves: &'static [Query],
        asks: &'static [Query],
    ) -> ServiceSpec {
        ServiceSpec {
            name,
            role: "",
            publishes,
            needs,
            takes: &[],
            serves,
            asks,
            may_ask: &[],
            tools_ask: &[],
            workers: Workers::One,
            priority: Priority::Loop,
        }
    }

    const WORLD: ServiceSpec = spec(
        "world",
        &[Topic::HandState, Topic::TactileRaw],
        &[Topic::HandCommand],
        &[Query::WorldReset],
        &[],
    );
    const POLICY: ServiceSpec =
        spec("policy", &[Topic::HandCommand], &[Topic::HandState, Topic::TactileFeatures], &[], &[]);
    const SUPERVISOR: ServiceSpec =
        spec("supervisor", &[], &[], &[], &[Query::WorldReset, Query::PolicyStart]);

    #[test]
    fn a_set_without_the_encoder_lacks_the_features_and_without_the_policy_its_start() {
        let g = gaps(&[WORLD, POLICY, SUPERVISOR]);
        assert_eq!(g.unpublished, vec![(Topic::TactileFeatures, vec!["policy"])]);
        assert_eq!(g.unserved, vec![(Query::PolicyStart, vec!["supervisor"])]);
        assert!(!g.is_empty());
        assert!(gaps(&[WORLD])
            .unpublished
            .iter()
            .any(|(t, who)| *t == Topic::HandCommand && who == &["world"]));
    }

    #[test]
    fn the_chart_has_a_node_per_service_and_one_edge_per_pair_with_every_topic_on_it() {
        let chart = mermaid(&[WORLD, POLICY, SUPERVISOR]);
        assert!(chart.starts_with("flowchart LR\n"), "{chart}");
        assert!(chart.contains("  world -->|\"hand/state\"| policy\n"), "{chart}");
        assert!(chart.contains("  policy -->|\"hand/command\"| world\n"), "{chart}");
        assert!(chart.contains("  supervisor ==>|\"world/reset\"| world\n"), "{chart}");
        assert!(!chart.contains("policy/start"), "a query nobody serves draws no edge: {chart}");
        let recorder =
            ServiceSpec { name: "recorder", takes: &Topic::ALL, ..spec("recorder", &[], &[], &[], &[]) };
        let chart = mermaid(&[WORLD, recorder]);
        assert!(chart.contains("bus((\"every topic\")) -.-> recorder"), "{chart}");
        assert!(!chart.contains("| recorder"), "no edge per topic to a service that takes them all: {chart}");
    }
}
