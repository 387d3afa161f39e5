#!/usr/bin/env bash
# The blindswitch container image, assembled from a built binary and the shared libraries it
# loads (MuJoCo's included), FROM scratch: nothing is pulled from a registry.
#
#   scripts/build-image.sh [BINARY] [TAG]
#     BINARY  default target/release/blindswitch (make demo or cargo build --release builds it)
#     TAG     default localhost/blindswitch:latest
#
# The image holds /usr/bin/blindswitch (entrypoint), its libraries under /lib, the shipped
# models under /data/models and deploy/ under /data/deploy; /data is the working directory.
# Uses podman, or docker where no podman is installed.
set -euo pipefail
cd "$(dirname "$0")/.."
bin="${1:-target/release/blindswitch}"
tag="${2:-localhost/blindswitch:latest}"
[ -x "$bin" ] || { echo "build-image: $bin is not an executable (build it: cargo build --release -p blindswitch)" >&2; exit 1; }
engine="$(command -v podman || command -v docker || true)"
[ -n "$engine" ] || { echo "build-image: neither podman nor docker is installed (scripts/install-podman.sh)" >&2; exit 1; }

stage="$(mktemp -d)"
trap 'rm -rf "$stage"' EXIT
root="$stage/rootfs"
mkdir -p "$root/usr/bin" "$root/lib" "$root/lib64" "$root/tmp" "$root/data/results" "$root/data/recordings"
chmod 1777 "$root/tmp"
cp "$bin" "$root/usr/bin/blindswitch"
# The release profile keeps debug info (for profiling); the image does not need it.
if command -v strip >/dev/null; then strip --strip-debug "$root/usr/bin/blindswitch"; fi
# Every library the loader resolves for the binary, by its soname, into /lib; the loader
# itself where the binary's interpreter path points.
ldd "$bin" | while read -r first _ second _; do
  case "$first" in
    linux-vdso.so.*) ;;
    /*) cp -L "$first" "$root$first" ;;
    *) [ -n "$second" ] && cp -L "$second" "$root/lib/$first" ;;
  esac
done
cp -r models "$root/data/models"
cp -r deploy "$root/data/deploy"
cat > "$stage/Containerfile" <<'CF'
FROM scratch
COPY rootfs/ /
ENV LD_LIBRARY_PATH=/lib
WORKDIR /data
ENTRYPOINT ["/usr/bin/blindswitch"]
CF
"$engine" build --quiet -t "$tag" -f "$stage/Containerfile" "$stage" >/dev/null
size="$("$engine" image inspect "$tag" --format '{{.Size}}')"
echo "build-image: $tag ($((size / 1000000)) MB) from $bin"
