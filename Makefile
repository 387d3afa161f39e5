# The two commands of the README, and the heavier ones that do not belong in CI.
.PHONY: demo test bench lint fmt

CARGO ?= cargo

# The main job on the embedded default rig (sim).
demo:
	$(CARGO) build --release -p blindswitch
	scripts/demo.sh target/release/blindswitch

# Every test: unit, contract, and the cross-process integration tests (which need the
# `blindswitch` binary built first).
test:
	$(CARGO) build --workspace --locked
	$(CARGO) test --workspace --locked

# Benchmarks with their reference figures (DESIGN.md section 9). Release build.
bench:
	$(CARGO) build --release -p blindswitch
	target/release/blindswitch bench bus

lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets --locked -- -D warnings

fmt:
	$(CARGO) fmt --all
