# The two commands of the README, and the heavier ones that do not belong in CI.
.PHONY: demo test test-deploy test-interop reproduce bench fuzz lint fmt mujoco

CARGO ?= cargo

# The main job on the embedded default rig (sim).
demo: mujoco
	$(CARGO) build --release -p blindswitch
	scripts/demo.sh target/release/blindswitch

# Every test: unit, contract, and the cross-process integration tests (which need the
# `blindswitch` binary built first).
test: mujoco
	scripts/install-test-tools.sh
	scripts/install-python.sh
	$(CARGO) build --workspace --locked
	@# tests/layering.rs reads the metadata offline, and it names crates no build fetches (serde-reflection)
	$(CARGO) metadata --locked --format-version 1 >/dev/null
	$(CARGO) test --workspace --locked

# The compose file for real (podman): image from the release binary, up, a smoke evaluation
# through eval --external, results, down, the results kept on their volume.
test-deploy: mujoco
	$(CARGO) build --release --locked -p blindswitch
	scripts/test-deploy.sh target/release/blindswitch

# The paper from nothing (collect, dataset, cue probe, autoencoders, four variants, evaluation,
# Table I, results document, figures) into reproduce/; run again, it resumes (about 12 minutes
# on 2 cores after the release build). JOBS=2 trains two variants side by side.
JOBS ?= 1
reproduce: mujoco
	$(CARGO) build --release -p blindswitch
	target/release/blindswitch reproduce --jobs $(JOBS)

# The LeRobot export read by LeRobot's own loader (it brings PyTorch: several GB, not in CI).
test-interop: mujoco
	$(CARGO) build -p blindswitch
	scripts/test-interop.sh target/debug/blindswitch

# Benchmarks with their reference figures (docs/reference.md). Release build.
bench: mujoco
	$(CARGO) build --release -p blindswitch -p blindswitch-dev-tools
	target/release/blindswitch-dev bench bus
	target/release/blindswitch-dev bench sim
	target/release/blindswitch-dev bench train
	target/release/blindswitch-dev bench infer
	target/release/blindswitch-dev bench hand

# Every decoder of outside input, 1,000,000 random and mutated inputs each (the test suite runs
# 3,000). Inputs that panic a decoder are saved under fuzz-crashes/.
fuzz: mujoco
	$(CARGO) build --release -p blindswitch-dev-tools
	target/release/blindswitch-dev fuzz

lint: mujoco
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets --locked -- -D warnings

fmt:
	$(CARGO) fmt --all

# The MuJoCo library the simulator links, from the PyPI wheel (into third_party/, git-ignored).
mujoco:
	scripts/install-mujoco.sh
