#!/usr/bin/env bash
# The main job on the simulated rig: evaluate the four shipped policy variants in closed loop
# on the paper's protocol (68 trials each: every service in its own process, the supervisor
# deciding each outcome in sim time) and print Table I; then plot what variant I attends to
# and its hidden-state loops.
#
# Resumable: trials already in results/results.sqlite for the same model files are not run
# again, so a second run prints the table at once (delete the file to start over).
set -euo pipefail
bin=${1:-target/release/blindswitch}

echo "== blindswitch eval  (models/variant-{i,ii,iii,iv}.safetensors on deploy/protocols/paper.toml)"
BS_LOG=${BS_LOG:-warn} "$bin" eval --protocol deploy/protocols/paper.toml --db results/results.sqlite

latest=$(ls -t recordings/trials/variant-i-*.mcap 2>/dev/null | head -n 1 || true)
if [ -n "$latest" ]; then
  echo "== blindswitch analyze attention --recording $latest"
  "$bin" analyze attention --model models/variant-i.safetensors --recording "$latest" --png results/attention-trial.png
  echo "== blindswitch inspect $latest  (open it in Foxglove: File > Open local file)"
  "$bin" inspect "$latest"
fi
if [ -f dataset/manifest.json ]; then
  echo "== blindswitch analyze attention / pca (on the dataset the models were trained on)"
  "$bin" analyze attention --model models/variant-i.safetensors --demo 1 --png results/attention.png
  "$bin" analyze pca --model models/variant-i.safetensors --png results/pca.png
fi
