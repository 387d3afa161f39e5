//! What ARCHITECTURE.md says of the code's text, checked on the text (as rust-analyzer's
//! `tidy` test does), so the map cannot drift from the code unnoticed:
//!
//! - unsafe code is in [`UNSAFE`] only, and ARCHITECTURE.md names each of those files;
//! - the wall clock is read outside `bus::clock` only in [`WALL_CLOCK`], each named in
//!   ARCHITECTURE.md with its reason (clippy refuses `std`'s clocks elsewhere unless allowed,
//!   but an allowance is one line anyone can add; tokio's clock it does not see at all);
//! - key expressions are built in `schemas/src/keys.rs` (and the access rules' own wildcard
//!   patterns in `bus/src/access.rs`): no other source writes a `"bs/` key by hand.
//!
//! Only library and binary sources count (`src/`, up to a `#[cfg(test)]` module): tests
//! time real processes and write keys of their own rigs.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The files with unsafe code, each with its `SAFETY` comment: the kernels' SIMD, and two
/// calls into libc for which nix has no safe wrapper.
const UNSAFE: &[&str] = &["crates/model/src/kernels.rs", "crates/bus/src/cli.rs", "crates/rig/src/up.rs"];

/// The files that read the wall clock themselves rather than through `bus::clock`: the pure
/// device crates, which may not reach the bus, for their sockets' timeouts; the Foxglove
/// bridge's display rate; and the developer tools that time things.
const WALL_CLOCK: &[&str] = &[
    "crates/bus/src/clock.rs",
    "crates/can/src/cannelloni.rs",
    "crates/allegro-can/src/hand.rs",
    "crates/observe/src/foxglove.rs",
    "services/dev-tools/src/bench.rs",
    "services/dev-tools/src/bench_model.rs",
    "services/dev-tools/src/fuzz.rs",
    "services/dev-tools/src/soak.rs",
];

/// Where keys are made.
const KEY_MAKERS: &[&str] = &["schemas/src/keys.rs", "crates/bus/src/access.rs"];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_owned()
}

/// Every `.rs` file under a `src/` folder of the workspace's packages, as (path from the
/// root, its text before any `#[cfg(test)]` module, without comment lines).
fn sources() -> Vec<(String, String)> {
    let root = root();
    let mut out = Vec::new();
    let mut stack: Vec<PathBuf> = ["schemas", "crates", "services"].iter().map(|d| root.join(d)).collect();
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            let rel = path.strip_prefix(&root).unwrap().to_string_lossy().replace('\\', "/");
            if path.extension().is_none_or(|e| e != "rs") || !rel.contains("/src/") {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            let code: String = text
                .lines()
                .take_while(|l| l.trim() != "#[cfg(test)]")
                .filter(|l| !l.trim_start().starts_with("//"))
                .map(|l| format!("{l}\n"))
                .collect();
            out.push((rel, code));
        }
    }
    assert!(out.len() > 100, "found only {} sources under {}", out.len(), root.display());
    out
}

fn files_with(needles: &[&str]) -> BTreeSet<String> {
    sources()
        .into_iter()
        .filter(|(_, code)| needles.iter().any(|n| code.contains(n)))
        .map(|(path, _)| path)
        .collect()
}

fn architecture() -> String {
    std::fs::read_to_string(root().join("ARCHITECTURE.md")).unwrap()
}

#[test]
fn unsafe_code_is_only_where_architecture_md_says() {
    let found = files_with(&["unsafe {", "unsafe fn", "unsafe impl", "allow(unsafe_code", "unsafe_code,"]);
    let listed: BTreeSet<String> = UNSAFE.iter().map(|s| (*s).to_owned()).collect();
    assert_eq!(found, listed, "unsafe code moved: update UNSAFE here and the Code map of ARCHITECTURE.md");
    let doc = architecture();
    for file in UNSAFE {
        assert!(doc.contains(file), "ARCHITECTURE.md does not name {file}, which has unsafe code");
    }
}

#[test]
fn the_wall_clock_is_read_only_through_bus_clock_and_where_architecture_md_says() {
    let found = files_with(&["Instant::now", "SystemTime::now"]);
    let listed: BTreeSet<String> = WALL_CLOCK.iter().map(|s| (*s).to_owned()).collect();
    assert_eq!(
        found, listed,
        "the wall clock is read somewhere new: go through bus::clock, or add the file here and to Time in ARCHITECTURE.md"
    );
    let doc = architecture();
    for file in WALL_CLOCK {
        assert!(
            doc.contains(file),
            "ARCHITECTURE.md's Time does not name {file}, which reads the wall clock"
        );
    }
}

#[test]
fn keys_are_built_only_by_the_keys_module() {
    let found: BTreeSet<String> = sources()
        .into_iter()
        .filter(|(path, code)| {
            !KEY_MAKERS.contains(&path.as_str()) && (code.contains("\"bs/") || code.contains("{ROOT}"))
        })
        .map(|(path, _)| path)
        .collect();
    assert!(found.is_empty(), "keys written by hand (use blindswitch_schemas::keys) in {found:?}");
}
