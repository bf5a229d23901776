#!/usr/bin/env bash
# Debian packages the project needs beyond Python: OSMesa for MuJoCo's
# offscreen renderer (benchmark frames) and Chromium for the browser tests.
# Installs only what is missing; needs root (CI and these machines are root).
set -euo pipefail
need=()
dpkg -s libosmesa6 >/dev/null 2>&1 || need+=(libosmesa6)
dpkg -s libgl1 >/dev/null 2>&1 || need+=(libgl1)
command -v chromium >/dev/null 2>&1 || need+=(chromium)
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" != 0 ]; then
    echo "sysdeps: missing ${need[*]}; run as root or install them" >&2
    exit 1
  fi
  echo "sysdeps: installing ${need[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
fi
