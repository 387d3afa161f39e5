#!/usr/bin/env bash
# What the live Foxglove bridge costs the loop. The rig runs one process per service (world,
# supervisor, encoder, policy with variant I); a smoke evaluation through `eval --external`
# reports TactileFrame -> HandCommand latency without the bridge, with `blindswitch foxglove`
# running and no client, with a client (scripts/foxglove-client.py) subscribed to the
# channels of the Foxglove layout (the skin picture among them), and to every channel. The bridge's CPU time over the
# evaluation is read from /proc. Alternates ROUNDS times (default 2), so a drift of the
# machine shows as a spread rather than as a difference.
#
#   scripts/bench-foxglove.sh [BINARY]      (default target/release/blindswitch)
#
# Needs Python's `websockets` (pip install websockets) for the client.
set -euo pipefail
cd "$(dirname "$0")/.."
bin="$(realpath "${1:-target/release/blindswitch}")"
[ -x "$bin" ] || { echo "bench-foxglove: $bin is not built (cargo build --release -p blindswitch)" >&2; exit 1; }
python3 -c "import websockets" 2>/dev/null || { echo "bench-foxglove: pip install websockets" >&2; exit 1; }
work="$(mktemp -d)"
export BS_RIG_ID="benchfox$$" BS_LOG=warn
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT

cpu_s() { # user + system CPU seconds of a process
  awk -v hz="$(getconf CLK_TCK)" '{ print ($14 + $15) / hz }' "/proc/$1/stat"
}

# The channels of dashboards/foxglove/hand.json.
layout="hand/state policy/output supervisor/events view/skin view/trial"

round() { # $1: without | idle (no client) | layout (the layout's channels) | all, $2: round
  # A fresh database and recordings folder each round: the supervisor skips stored trials.
  "$bin" --set "supervisor.db=\"$work/r-$1-$2.sqlite\"" --set "supervisor.recordings=\"$work/rec-$1-$2\"" \
    up --process-per-service --only world,supervisor,encoder,policy >"$work/up.log" 2>&1 &
  pids+=($!)
  for _ in $(seq 100); do
    "$bin" services --json 2>/dev/null | grep -q '"policy"' && break
    sleep 0.2
  done
  local bridge="" client=""
  if [ "$1" != without ]; then
    "$bin" foxglove --port 0 >"$work/fox.log" 2>&1 &
    bridge=$!
    pids+=($bridge)
    for _ in $(seq 100); do grep -q "^foxglove: rig" "$work/fox.log" && break; sleep 0.1; done
    url=$(awk '/^foxglove: rig/ { print $5 }' "$work/fox.log")
    if [ "$1" != idle ]; then
      # shellcheck disable=SC2086 # one argument per channel
      python3 scripts/foxglove-client.py "$url" $([ "$1" = layout ] && echo $layout) >"$work/client.log" 2>&1 &
      client=$!
      pids+=($client)
    fi
    sleep 2
  fi
  local cpu0=0
  [ -n "$bridge" ] && cpu0=$(cpu_s "$bridge")
  local t0=$(date +%s.%N)
  "$bin" eval --external --protocol deploy/protocols/smoke.toml --db "$work/r-$1-$2.sqlite" >"$work/eval.log" 2>&1 ||
    { echo "bench-foxglove: eval failed ($1):" >&2; tail -n 5 "$work/eval.log" "$work/up.log" >&2; exit 1; }
  local t1=$(date +%s.%N)
  local latency=$(grep -o "median .*" "$work/eval.log" | head -1)
  local cost=""
  if [ -n "$bridge" ]; then
    local cpu1=$(cpu_s "$bridge")
    cost=$(awk -v a="$cpu0" -v b="$cpu1" -v t0="$t0" -v t1="$t1" 'BEGIN { printf "bridge CPU %.1f%% of a core", 100 * (b - a) / (t1 - t0) }')
    if [ -n "$client" ]; then
      kill "$client" 2>/dev/null || true
      wait "$client" 2>/dev/null || true
      cost="$cost; client got $(tail -n 1 "$work/client.log")"
    fi
    kill "$bridge"
  fi
  printf "%-8s %s  %s\n" "$1" "$latency" "$cost"
  kill "${pids[0]}"
  wait 2>/dev/null || true
  pids=()
}

echo "smoke protocol (6 trials), variant I, one process per service; TactileFrame -> HandCommand"
for i in $(seq "${ROUNDS:-2}"); do
  round without "$i"
  round idle "$i"
  round layout "$i"
  round all "$i"
done
