#!/usr/bin/env bash
# Debian packages the project needs beyond Python: OSMesa for MuJoCo's
# offscreen renderer (benchmark frames), Chromium for the browser tests, and
# Prometheus for promtool (the monitoring config's and dashboard's checks).
# Installs only what is missing; needs root (CI and these machines are root).
set -euo pipefail
need=()
dpkg -s libosmesa6 >/dev/null 2>&1 || need+=(libosmesa6)
dpkg -s libgl1 >/dev/null 2>&1 || need+=(libgl1)
command -v chromium >/dev/null 2>&1 || need+=(chromium)
command -v promtool >/dev/null 2>&1 || need+=(prometheus)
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
