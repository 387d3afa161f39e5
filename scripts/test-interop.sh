#!/usr/bin/env bash
# The exported LeRobot dataset read by LeRobot itself, and the policy host's PyTorch core (not in `make test`: LeRobot brings
# PyTorch, several GB). Collects two demonstrations on the sim rig (a hub on 7447), exports
# them with `blindswitch dataset export --format lerobot`, and loads them with LeRobot's loader.
#   scripts/test-interop.sh [BLINDSWITCH_BINARY]
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-target/debug/blindswitch}
venv=target/lerobot
start=$(date +%s)
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check "lerobot==0.4.4" ./python
echo "test-interop: LeRobot and the package installed in $(( $(date +%s) - start )) s"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$bin" collect --out "$tmp/demos" --objects trained-a --positions 2 --reps 1
"$bin" dataset export --format lerobot --demos "$tmp/demos" --out "$tmp/lerobot" --python "$venv/bin/python"
"$venv/bin/python" python/interop/check_lerobot.py "$tmp/demos" "$tmp/lerobot"
# The policy host's network swapped for a PyTorch one (LeRobot brought torch).
"$venv/bin/python" python/interop/check_torch_core.py models/variant-i.safetensors
echo "test-interop: passed in $(( $(date +%s) - start )) s"
