#!/usr/bin/env bash
# The main job on the simulated rig, as far as the project has come: bring up the sim rig's
# hub and services, watch them on the bus, send traffic, and read back the recording.
set -euo pipefail
bin=${1:-target/release/blindswitch}
up_pid=
trap '[ -n "$up_pid" ] && kill "$up_pid" 2>/dev/null || true' EXIT

echo "== blindswitch up (sim rig: hub + services, one process), for 8 s"
BS_LOG=warn "$bin" up --for 8s &
up_pid=$!
sleep 1

echo "== blindswitch services"
"$bin" services

echo "== blindswitch topic pub hand/command (20 hold commands at 10 Hz)"
cmd='{"stamp_ns":0,"seq":0,"source":"","mode":1,"target_rad":[0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0]}'
"$bin" topic pub hand/command --json "$cmd" --count 20 --rate 10

echo "== blindswitch services (counters after the traffic)"
"$bin" services
wait "$up_pid"

latest=$(ls -t recordings/*.mcap | head -n 1)
echo "== blindswitch inspect $latest  (open it in Foxglove: File > Open local file)"
"$bin" inspect "$latest"
