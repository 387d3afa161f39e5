//! The layout shows the architecture, and this test keeps it so: dependencies point down
//! (schemas <- crates <- services), and only world-sim may link MuJoCo, so a policy host
//! builds without it.
#![allow(clippy::unwrap_used)] // test helpers: a panic is the failure report

use std::collections::BTreeMap;
use std::process::Command;

/// Packages that may link MuJoCo, directly or through another workspace crate: the simulator,
/// the service that hosts it, the teacher (a sim-only service: its postures come from the
/// sim's kinematics), the CLI (which runs every service in one process) and the tests.
/// Any other service (the policy, the encoder) must build on a host without MuJoCo.
const MAY_LINK_MUJOCO: &[&str] = &[
    "blindswitch-sim",
    "blindswitch-world-sim",
    "blindswitch-teacher",
    "blindswitch",
    "blindswitch-integration",
];

/// Layer of a workspace package, from the folder it lives in.
fn layer(manifest_path: &str) -> u8 {
    if manifest_path.contains("/schemas/") {
        0
    } else if manifest_path.contains("/crates/") {
        1
    } else if manifest_path.contains("/services/") {
        2
    } else {
        3 // tests/
    }
}

#[test]
fn dependencies_point_down_and_only_world_sim_links_mujoco() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--no-deps", "--offline"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo metadata");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let packages = meta["packages"].as_array().unwrap();
    let layers: BTreeMap<String, u8> = packages
        .iter()
        .map(|p| (p["name"].as_str().unwrap().to_owned(), layer(p["manifest_path"].as_str().unwrap())))
        .collect();
    assert!(layers.len() >= 5, "found {layers:?}");
    let deps: BTreeMap<String, Vec<String>> = packages
        .iter()
        .map(|p| {
            let names =
                p["dependencies"].as_array().unwrap().iter().map(|d| d["name"].as_str().unwrap().to_owned());
            (p["name"].as_str().unwrap().to_owned(), names.collect())
        })
        .collect();
    for (name, own_deps) in &deps {
        for dep_name in own_deps {
            let Some(&dep_layer) = layers.get(dep_name) else { continue };
            let own = layers[name];
            assert!(
                dep_layer < own || (dep_layer == own && (own == 1 || name == "blindswitch")),
                "{name} (layer {own}) depends on {dep_name} (layer {dep_layer}): dependencies must point down"
            );
        }
        // Everything `name` reaches through workspace crates.
        let mut seen = vec![name.clone()];
        let mut i = 0;
        while i < seen.len() {
            for d in deps.get(&seen[i]).into_iter().flatten() {
                if !seen.contains(d) {
                    seen.push(d.clone());
                }
            }
            i += 1;
        }
        if seen.iter().any(|d| d.starts_with("mujoco")) {
            assert!(MAY_LINK_MUJOCO.contains(&name.as_str()), "{name} links MuJoCo (through {seen:?})");
        }
    }
}
