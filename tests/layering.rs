//! The layout shows the architecture, and this test keeps it so (ARCHITECTURE.md, "Code map"):
//!
//! - every edge between workspace packages is in [`ALLOWED`], the one table of who may use
//!   whom; an edge that is not there (a new dependency, or one pointing up) fails;
//! - the pure crates ([`PURE`]) reach neither Zenoh nor tokio, through any dependency, so they
//!   stay testable without a bus and usable off the rig;
//! - only the packages of [`MAY_LINK_MUJOCO`] reach MuJoCo, so a policy host builds without it.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

/// Each workspace package and the workspace packages it may depend on (normal, build or dev).
/// Layers, bottom up: the contract; pure crates; the service runtime and what runs on it;
/// services; the CLI and the integration tests, which may use anything.
const ALLOWED: &[(&str, &[&str])] = &[
    // The contract.
    ("blindswitch-schemas", &[]),
    // Pure crates: data, arithmetic, files. No bus.
    ("blindswitch-allegro", &["blindswitch-schemas"]),
    ("blindswitch-inputs", &["blindswitch-schemas"]),
    ("blindswitch-recording", &["blindswitch-schemas"]),
    ("blindswitch-drivers", &["blindswitch-schemas", "blindswitch-allegro"]),
    ("blindswitch-can", &[]),
    ("blindswitch-calibration", &["blindswitch-schemas", "blindswitch-allegro"]),
    ("blindswitch-allegro-can", &["blindswitch-schemas", "blindswitch-allegro", "blindswitch-can"]),
    ("blindswitch-xela", &["blindswitch-schemas"]),
    ("blindswitch-dataset", &["blindswitch-schemas", "blindswitch-inputs", "blindswitch-recording"]),
    ("blindswitch-model", &["blindswitch-schemas", "blindswitch-inputs"]),
    (
        "blindswitch-training",
        &["blindswitch-schemas", "blindswitch-inputs", "blindswitch-dataset", "blindswitch-model"],
    ),
    ("blindswitch-figures", &[]),
    ("blindswitch-results", &["blindswitch-schemas"]),
    (
        "blindswitch-analysis",
        &[
            "blindswitch-schemas",
            "blindswitch-inputs",
            "blindswitch-dataset",
            "blindswitch-model",
            "blindswitch-training",
            "blindswitch-recording",
            "blindswitch-results",
            "blindswitch-figures",
        ],
    ),
    (
        "blindswitch-sim",
        &["blindswitch-schemas", "blindswitch-allegro", "blindswitch-drivers", "blindswitch-figures"],
    ),
    // The service runtime, and the recording lifecycle on it.
    ("blindswitch-bus", &["blindswitch-schemas"]),
    (
        "blindswitch-capture",
        &["blindswitch-schemas", "blindswitch-bus", "blindswitch-recording", "blindswitch-calibration"],
    ),
    // The viewers: read-only bus clients that know the contract, not the services.
    (
        "blindswitch-observe",
        &["blindswitch-schemas", "blindswitch-bus", "blindswitch-results", "blindswitch-recording"],
    ),
    // Services: each knows the runtime and the pure crates of its job, never another service.
    ("blindswitch-recorder", &["blindswitch-bus", "blindswitch-capture", "blindswitch-schemas"]),
    (
        "blindswitch-world",
        &[
            "blindswitch-schemas",
            "blindswitch-bus",
            "blindswitch-sim",
            "blindswitch-drivers",
            "blindswitch-can",
            "blindswitch-allegro-can",
            "blindswitch-xela",
        ],
    ),
    (
        "blindswitch-tactile",
        &[
            "blindswitch-schemas",
            "blindswitch-bus",
            "blindswitch-xela",
            "blindswitch-calibration",
            "blindswitch-drivers",
        ],
    ),
    (
        "blindswitch-hand",
        &[
            "blindswitch-schemas",
            "blindswitch-bus",
            "blindswitch-drivers",
            "blindswitch-can",
            "blindswitch-allegro-can",
            "blindswitch-calibration",
        ],
    ),
    (
        "blindswitch-teacher",
        &["blindswitch-schemas", "blindswitch-bus", "blindswitch-sim", "blindswitch-drivers"],
    ),
    (
        "blindswitch-encoder",
        &["blindswitch-schemas", "blindswitch-bus", "blindswitch-inputs", "blindswitch-model"],
    ),
    (
        "blindswitch-policy",
        &[
            "blindswitch-schemas",
            "blindswitch-allegro",
            "blindswitch-bus",
            "blindswitch-inputs",
            "blindswitch-model",
        ],
    ),
    (
        "blindswitch-supervisor",
        &["blindswitch-schemas", "blindswitch-bus", "blindswitch-capture", "blindswitch-results"],
    ),
    // The rig: the services of this build, what starts and stops them, and eval on them.
    (
        "blindswitch-rig",
        &[
            "blindswitch-schemas",
            "blindswitch-bus",
            "blindswitch-calibration",
            "blindswitch-capture",
            "blindswitch-recorder",
            "blindswitch-world",
            "blindswitch-hand",
            "blindswitch-tactile",
            "blindswitch-teacher",
            "blindswitch-encoder",
            "blindswitch-policy",
            "blindswitch-supervisor",
            "blindswitch-observe",
            "blindswitch-results",
            "blindswitch-model",
        ],
    ),
    // Collecting demonstrations: the sim rig's services in one process, or the operator's rig.
    (
        "blindswitch-collect",
        &[
            "blindswitch-schemas",
            "blindswitch-bus",
            "blindswitch-rig",
            "blindswitch-calibration",
            "blindswitch-dataset",
            "blindswitch-sim",
            "blindswitch-world",
            "blindswitch-hand",
            "blindswitch-teacher",
            "blindswitch-recorder",
        ],
    ),
    // Stages keyed by their inputs, as child processes (what reproduce runs on).
    ("blindswitch-stages", &["blindswitch-bus"]),
    // The CLI runs every service in one process and holds the offline tools; the tests drive it.
    ("blindswitch", &["*"]),
    // The developer's tools: benchmarks, fuzzing, soak; like the CLI, they may use anything.
    ("blindswitch-dev-tools", &["*"]),
    ("blindswitch-integration", &["*"]),
];

/// Packages that must reach neither Zenoh nor tokio through their normal dependencies.
const PURE: &[&str] = &[
    "blindswitch-schemas",
    "blindswitch-allegro",
    "blindswitch-calibration",
    "blindswitch-inputs",
    "blindswitch-recording",
    "blindswitch-drivers",
    "blindswitch-can",
    "blindswitch-allegro-can",
    "blindswitch-xela",
    "blindswitch-dataset",
    "blindswitch-model",
    "blindswitch-training",
    "blindswitch-sim",
    "blindswitch-figures",
    "blindswitch-results",
    "blindswitch-analysis",
];

/// What a pure crate must not reach.
const BUS_CRATES: &[&str] = &["zenoh", "tokio"];

/// Packages that may reach MuJoCo: the simulator, the service that hosts it, the teacher (a
/// sim-only service: its postures come from the sim's kinematics), the rig (which runs every
/// service in one process), the collection (the sim's catalog and the in-process world), the
/// CLI and the tests. The policy and the encoder build without it.
const MAY_LINK_MUJOCO: &[&str] = &[
    "blindswitch-sim",
    "blindswitch-world",
    "blindswitch-teacher",
    "blindswitch-rig",
    "blindswitch-collect",
    "blindswitch",
    "blindswitch-dev-tools",
    "blindswitch-integration",
];

struct Graph {
    /// Workspace package names.
    workspace: BTreeSet<String>,
    /// Every workspace package's direct workspace dependencies, any kind.
    workspace_edges: BTreeMap<String, BTreeSet<String>>,
    /// Every resolved package's normal and build dependencies, by package name.
    normal_edges: BTreeMap<String, BTreeSet<String>>,
}

/// The host's target triple: the resolve is filtered to it, as a build here is (other
/// platforms' dependencies are not in the offline cache).
fn host_triple() -> String {
    let out = Command::new("rustc").arg("-vV").output().expect("rustc -vV");
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    text.lines().find_map(|l| l.strip_prefix("host: ")).expect("rustc -vV names the host").to_owned()
}

fn graph() -> &'static Graph {
    static GRAPH: std::sync::OnceLock<Graph> = std::sync::OnceLock::new();
    GRAPH.get_or_init(read_graph)
}

fn read_graph() -> Graph {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--offline",
            "--locked",
            "--filter-platform",
            &host_triple(),
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo metadata");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let name_of: BTreeMap<String, String> = meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["id"].as_str().unwrap().to_owned(), p["name"].as_str().unwrap().to_owned()))
        .collect();
    let workspace: BTreeSet<String> = meta["workspace_members"]
        .as_array()
        .unwrap()
        .iter()
        .map(|id| name_of[id.as_str().unwrap()].clone())
        .collect();
    let mut workspace_edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut normal_edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for node in meta["resolve"]["nodes"].as_array().unwrap() {
        let name = name_of[node["id"].as_str().unwrap()].clone();
        for dep in node["deps"].as_array().unwrap() {
            let dep_name = name_of[dep["pkg"].as_str().unwrap()].clone();
            let kinds: Vec<&str> = dep["dep_kinds"]
                .as_array()
                .unwrap()
                .iter()
                .map(|k| k["kind"].as_str().unwrap_or("normal"))
                .collect();
            if workspace.contains(&name) && workspace.contains(&dep_name) {
                workspace_edges.entry(name.clone()).or_default().insert(dep_name.clone());
            }
            if kinds.iter().any(|k| *k != "dev") {
                normal_edges.entry(name.clone()).or_default().insert(dep_name);
            }
        }
    }
    Graph { workspace, workspace_edges, normal_edges }
}

/// Everything `from` reaches through normal and build dependencies, `from` excluded.
fn reach(g: &Graph, from: &str) -> BTreeSet<String> {
    let mut seen = BTreeSet::new();
    let mut todo = vec![from.to_owned()];
    while let Some(p) = todo.pop() {
        for d in g.normal_edges.get(&p).into_iter().flatten() {
            if seen.insert(d.clone()) {
                todo.push(d.clone());
            }
        }
    }
    seen
}

#[test]
fn every_workspace_edge_is_in_the_table() {
    let g = graph();
    let table: BTreeMap<&str, &[&str]> = ALLOWED.iter().copied().collect();
    for name in &g.workspace {
        let allowed = table.get(name.as_str()).unwrap_or_else(|| {
            panic!("{name} is not in ALLOWED: add it with the packages it may use, and a line in ARCHITECTURE.md")
        });
        for dep in g.workspace_edges.get(name).into_iter().flatten() {
            assert!(
                allowed.contains(&"*") || allowed.contains(&dep.as_str()),
                "{name} depends on {dep}, an edge the layering table (tests/layering.rs) does not allow"
            );
        }
    }
    for (name, _) in ALLOWED {
        assert!(g.workspace.contains(*name), "ALLOWED names {name}, which is not a workspace package");
    }
}

#[test]
fn pure_crates_reach_neither_zenoh_nor_tokio() {
    let g = graph();
    for name in PURE {
        let reached = reach(g, name);
        for bus in BUS_CRATES {
            assert!(!reached.contains(*bus), "{name} must stay pure but reaches {bus}");
        }
    }
    // The check sees what it looks for: the runtime does reach both.
    let bus = reach(g, "blindswitch-bus");
    assert!(BUS_CRATES.iter().all(|c| bus.contains(*c)), "blindswitch-bus reaches {bus:?}");
}

#[test]
fn only_the_simulator_side_links_mujoco() {
    let g = graph();
    for name in &g.workspace {
        if reach(g, name).iter().any(|d| d.starts_with("mujoco")) {
            assert!(MAY_LINK_MUJOCO.contains(&name.as_str()), "{name} links MuJoCo");
        }
    }
    assert!(reach(g, "blindswitch-sim").iter().any(|d| d.starts_with("mujoco")), "the check sees MuJoCo");
}

#[test]
fn the_policy_host_links_neither_the_dataset_builder_nor_the_recording_reader() {
    let g = graph();
    for service in ["blindswitch-policy", "blindswitch-encoder"] {
        let reached = reach(g, service);
        for heavy in ["blindswitch-dataset", "blindswitch-recording", "mcap"] {
            assert!(!reached.contains(heavy), "{service} reaches {heavy}");
        }
    }
}

#[test]
fn the_learned_services_never_read_the_ground_truth() {
    // The policy and the encoder must act on what a real rig gives them: joints, torques and
    // touch. The simulator's WorldState (the cap's state, the bottle's offset) is for the
    // teacher and the supervisor's judge only.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for service in ["policy", "encoder"] {
        let dir = root.join("services").join(service).join("src");
        let mut read = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "rs") {
                let text = std::fs::read_to_string(&path).unwrap();
                assert!(!text.contains("WorldState"), "{} mentions WorldState", path.display());
                read += 1;
            }
        }
        assert!(read > 0, "no sources under {}", dir.display());
    }
}
