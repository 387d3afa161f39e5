#!/usr/bin/env bash
# The compose file for real: build the image, `up -d`, a smoke evaluation through
# `blindswitch eval --external`, the results query, `down`, and the results still on their
# volume when the rig comes up again. Every wait is bounded; each step's time is printed.
#
#   scripts/test-deploy.sh [BINARY]     (default target/release/blindswitch; make test-deploy)
set -euo pipefail
cd "$(dirname "$0")/.."
bin="${1:-target/release/blindswitch}"
protocol="${PROTOCOL:-deploy/protocols/smoke.toml}"
export CONTAINERS_CONF="$PWD/deploy/compose/containers.conf"
export BS_HUB_PORT="${BS_HUB_PORT:-17447}"
export BS_ZENOH_CONNECT="tcp/127.0.0.1:$BS_HUB_PORT" BS_HUB_LISTEN="tcp/127.0.0.1:$BS_HUB_PORT"
project="blindswitch-test-$$"
compose=(python3 -m podman_compose -p "$project" -f deploy/compose/compose.yaml)
t0=$SECONDS
step() { echo "test-deploy: [$((SECONDS - t0)) s] $*"; }

scripts/install-podman.sh
scripts/build-image.sh "$bin"
step "image built"

cleanup() {
  "${compose[@]}" down -v >/dev/null 2>&1 || true
}
trap cleanup EXIT

healthy() {
  local deadline=$((SECONDS + 60))
  for service in "$@"; do
    until podman healthcheck run "${project}_${service}_1" >/dev/null 2>&1; do
      if [ $SECONDS -ge $deadline ]; then
        echo "test-deploy: $service is not healthy after 60 s; its log:" >&2
        podman logs --tail 30 "${project}_${service}_1" >&2 || true
        exit 1
      fi
      sleep 1
    done
  done
}

"${compose[@]}" up -d >/dev/null 2>&1
healthy hub world recorder encoder policy supervisor
step "up: six containers healthy"

"$bin" eval --external --protocol "$protocol"
trials="$("$bin" results --json | python3 -c 'import json,sys; print(len(json.load(sys.stdin)))')"
step "eval --external: $trials trials stored and queried"
expected="$(python3 -c 'import sys,tomllib; p=tomllib.load(open(sys.argv[1],"rb")); print(sum(len(s["objects"])*len(s["positions_m"])*s["repetitions"] for s in p["set"]))' "$protocol")"
[ "$trials" = "$expected" ] || { echo "test-deploy: $trials trials stored, the protocol has $expected" >&2; exit 1; }

"${compose[@]}" down >/dev/null 2>&1
podman volume exists "${project}_results" || { echo "test-deploy: the results volume is gone after down" >&2; exit 1; }
step "down: the results volume is kept"

"${compose[@]}" up -d hub supervisor >/dev/null 2>&1
healthy hub supervisor
again="$("$bin" results --json | python3 -c 'import json,sys; print(len(json.load(sys.stdin)))')"
[ "$again" = "$trials" ] || { echo "test-deploy: after a restart the supervisor has $again trials, not $trials" >&2; exit 1; }
step "up again: the supervisor answers the same $again trials from its volume"
echo "test-deploy: ok in $((SECONDS - t0)) s"
