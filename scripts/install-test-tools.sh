#!/usr/bin/env bash
# Python tools the tests use to check our files against implementations that are not ours:
# the reference MCAP reader and ROS 2 message decoder (what Foxglove's tooling is built on).
set -euo pipefail
if python3 -c "import mcap, mcap_ros2" 2>/dev/null; then
  exit 0
fi
python3 -m pip install --quiet --disable-pip-version-check "mcap==1.6.0" "mcap-ros2-support==0.6.0"
