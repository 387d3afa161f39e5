#!/usr/bin/env bash
# Podman (Debian's packages) and podman-compose (PyPI: Debian's 1.0.3 cannot combine
# `network_mode: host` with a project network and runs CMD health checks through /bin/sh,
# which a FROM-scratch image has not), for `make test-deploy`. The settings these machines
# need are in deploy/compose/containers.conf (runc, cgroupfs, no rlimits raised). Docker
# works with the same compose file where a Docker daemon runs.
set -euo pipefail
if ! command -v podman >/dev/null || ! command -v runc >/dev/null; then
  if [ "$(id -u)" -ne 0 ]; then
    echo "install-podman: run as root, or install Debian's podman and runc yourself" >&2
    exit 1
  fi
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends podman runc >/dev/null
fi
if ! python3 -c "import podman_compose" 2>/dev/null; then
  python3 -m pip install --quiet --disable-pip-version-check "podman-compose==1.5.0"
fi
