#!/usr/bin/env bash
# The main job on the simulated rig, as far as the project has come: bring up the sim rig
# (world-sim and the recorder, one process), reset the world, drive the hand over the bus in
# lockstep, draw the scene, read the recording back, then record teacher demonstrations and
# build a dataset from them.
set -euo pipefail
bin=${1:-target/release/blindswitch}
up_pid=
trap '[ -n "$up_pid" ] && kill "$up_pid" 2>/dev/null || true' EXIT

echo "== blindswitch up (sim rig: hub, world-sim, recorder), for 10 s"
BS_LOG=warn "$bin" up --for 10s &
up_pid=$!
sleep 1

echo "== blindswitch services"
"$bin" services

echo "== blindswitch sim reset --object trained-b --offset 0.008 --seed 1"
"$bin" sim reset --object trained-b --offset 0.008 --seed 1

echo "== a command source drives the hand for 50 policy ticks (5 s of sim time) in lockstep"
BS_LOG=warn "$bin" bench sim-commander --ticks 50

echo "== blindswitch topic echo world/state --count 1"
"$bin" topic echo world/state --count 1

echo "== blindswitch services (counters after the run)"
"$bin" services
wait "$up_pid"
up_pid=

echo "== blindswitch sim snapshot --pose flick --out scene.png"
"$bin" sim snapshot --pose flick --out scene.png

echo "== blindswitch collect (3 teacher demonstrations) and dataset build"
rm -rf demo-demos demo-dataset
BS_LOG=warn "$bin" collect --objects trained-a --positions 3 --reps 1 --out demo-demos
"$bin" dataset build --demos demo-demos --out demo-dataset --val-fraction 0.34
"$bin" dataset inspect --dataset demo-dataset --png demo-dataset/demo0.png

latest=$(ls -t recordings/*.mcap | head -n 1)
echo "== blindswitch inspect $latest  (open it in Foxglove: File > Open local file)"
"$bin" inspect "$latest"
