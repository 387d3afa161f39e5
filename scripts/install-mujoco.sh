#!/usr/bin/env bash
# Installs the MuJoCo library that mujoco-rs binds, from the PyPI wheel of exactly that version,
# into third_party/mujoco/ (git-ignored). Idempotent: does nothing when it is already there.
#
#   third_party/mujoco/lib/libmujoco.so.<version>   the library (needs only libc, libm, libdl, libpthread)
#   third_party/mujoco/lib/libmujoco.so             link for the build (MUJOCO_DYNAMIC_LINK_DIR)
#   third_party/mujoco/include/mujoco/*.h            headers
#
# Binaries find the library through their rpath (.cargo/config.toml); elsewhere set
# LD_LIBRARY_PATH=third_party/mujoco/lib.
set -euo pipefail

# The MuJoCo version mujoco-rs binds: the part after `mj-` in its version in Cargo.lock.
root=$(cd "$(dirname "$0")/.." && pwd)
version=$(sed -n '/^name = "mujoco-rs"$/{n;s/^version = ".*+mj-\(.*\)"$/\1/p}' "$root/Cargo.lock")
if [ -z "$version" ]; then
  echo "install-mujoco: mujoco-rs is not in Cargo.lock; nothing to install" >&2
  exit 0
fi
dest=$root/third_party/mujoco
if [ -f "$dest/lib/libmujoco.so.$version" ] && [ -e "$dest/lib/libmujoco.so" ]; then
  exit 0
fi

echo "install-mujoco: fetching mujoco==$version from PyPI" >&2
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python3 -m pip download --quiet --disable-pip-version-check --no-deps --only-binary=:all: \
  --dest "$tmp" "mujoco==$version"
wheel=$(ls "$tmp"/mujoco-*.whl)
python3 - "$wheel" "$dest" "$version" <<'PY'
import os, sys, zipfile
wheel, dest, version = sys.argv[1:]
lib = f"mujoco/libmujoco.so.{version}"
with zipfile.ZipFile(wheel) as z:
    names = z.namelist()
    if lib not in names:
        sys.exit(f"install-mujoco: {wheel} has no {lib}")
    os.makedirs(f"{dest}/lib", exist_ok=True)
    with open(f"{dest}/lib/libmujoco.so.{version}", "wb") as f:
        f.write(z.read(lib))
    for name in names:
        if name.startswith("mujoco/include/") and name.endswith(".h"):
            out = os.path.join(dest, name[len("mujoco/"):])
            os.makedirs(os.path.dirname(out), exist_ok=True)
            with open(out, "wb") as f:
                f.write(z.read(name))
PY
ln -sf "libmujoco.so.$version" "$dest/lib/libmujoco.so"
echo "install-mujoco: MuJoCo $version in $dest" >&2
