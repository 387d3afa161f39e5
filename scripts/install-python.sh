#!/usr/bin/env bash
# The Python package (python/) installed as a user installs it, `pip install ./python`, into
# the virtual environment target/python, with its dependencies from PyPI (eclipse-zenoh,
# numpy, safetensors, mcap). tests/python.rs runs it from there.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/python
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check ./python
