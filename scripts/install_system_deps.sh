#!/usr/bin/env bash
# Offscreen rendering libraries for MuJoCo (EGL, with OSMesa as fallback). Debian/Ubuntu only;
# skipped when already present or when apt-get is unavailable or we are not root.
set -uo pipefail
needed=(libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6)
missing=()
for pkg in "${needed[@]}"; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if ! command -v apt-get >/dev/null 2>&1 || [ "$(id -u)" != 0 ]; then
    echo "note: cannot install ${missing[*]} (need root and apt-get); rendering tests may skip" >&2
    exit 0
fi
apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null \
    || echo "note: apt-get install ${missing[*]} failed; rendering tests may skip" >&2
exit 0
