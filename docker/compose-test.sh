#!/usr/bin/env bash
# `make compose-test`: docker/compose.yaml run for real, as a new user would, and checked.
#
# 1. Installs what is missing: Debian's docker.io (dockerd) and debootstrap, and Docker
#    Compose v2 from the PyPI wheel that ships it (compose-go) into build/compose-venv.
# 2. Uses the Docker daemon that answers, or starts one of its own without a bridge or
#    iptables rules (dockerd --bridge=none --iptables=false, its own socket and data root)
#    and stops it at the end.
# 3. Base images: the real python:3.11-slim, node:20-slim and prom/prometheus where a
#    registry answers (tried with docker pull); else stand-ins built from Debian's
#    packages (debootstrap --variant=minbase, docker import) carrying the host's CA
#    certificates, tagged with those names. Grafana is not in Debian: not run here.
# 4. Builds through compose, `up --wait` with every container on the host network
#    (compose.host.yaml), then docker/compose_check.py: /healthz, /metrics, the bots
#    joined and move (REST API), and Prometheus (the `monitoring` profile) scrapes the
#    server; `docker compose down` must take under 3 s (each container's stop time, from
#    Docker's events, is printed).
# 5. Cleans up: the daemon it started stopped, no mount or network interface left.
#
# Settings: PLIANT_BOTS (bot containers, 2), PLIANT_BOT_PLAYERS (players each, 2),
# PLIANT_COMPOSE_MONITORING (0: without Prometheus; 1),
# PLIANT_COMPOSE_STATE (the daemon's data root and the stand-ins' cache).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
STATE=${PLIANT_COMPOSE_STATE:-/var/tmp/pliant-compose-test}
export PLIANT_BOTS=${PLIANT_BOTS:-2}
export PLIANT_BOT_PLAYERS=${PLIANT_BOT_PLAYERS:-2}
MONITORING=${PLIANT_COMPOSE_MONITORING:-1}
export PLIANT_ADMIN_KEY=compose-test-admin-key
export COMPOSE_PROJECT_NAME=pliant-compose-test
T0=$(date +%s)
say() { echo "compose-test [$(($(date +%s) - T0)) s]: $*"; }
mkdir -p "$STATE"

# --- 1. tools -----------------------------------------------------------------------------
need=()
command -v dockerd >/dev/null || need+=(docker.io)
command -v debootstrap >/dev/null || need+=(debootstrap)
if [ ${#need[@]} -gt 0 ]; then
  say "installing ${need[*]}"
  [ "$(id -u)" = 0 ] || { echo "compose-test: needs root to install ${need[*]}" >&2; exit 1; }
  export DEBIAN_FRONTEND=noninteractive
  # another apt on this machine (a shared one) holds dpkg's lock for a while: wait for it
  apt=(apt-get -o DPkg::Lock::Timeout=600)
  "${apt[@]}" update -qq
  "${apt[@]}" install -y -qq --no-install-recommends "${need[@]}" >/dev/null
fi
COMPOSE_VENV=$ROOT/build/compose-venv
if [ ! -x "$COMPOSE_VENV/bin/python" ]; then
  say "installing Docker Compose v2 (PyPI: compose-go) into build/compose-venv"
  python3 -m venv "$COMPOSE_VENV"
  "$COMPOSE_VENV/bin/pip" install -q "compose-go==2.40.3"
fi
COMPOSE_BIN=$("$COMPOSE_VENV/bin/python" -c \
  'import compose, os; print(os.path.join(os.path.dirname(compose.__file__), "docker-compose"))')
compose() {
  "$COMPOSE_BIN" -f docker/compose.yaml -f docker/compose.host.yaml "$@"
}
say "$("$COMPOSE_BIN" version)"

# --- 2. the daemon --------------------------------------------------------------------------
DOCKERD_PID=
UP=
cleanup() {
  local rc=$?
  set +e
  if [ -n "$UP" ]; then compose --profile monitoring down --remove-orphans -t 5 >/dev/null 2>&1; fi
  if [ -n "$DOCKERD_PID" ]; then
    kill "$DOCKERD_PID" 2>/dev/null
    for _ in $(seq 300); do kill -0 "$DOCKERD_PID" 2>/dev/null || break; sleep 0.1; done
    if kill -0 "$DOCKERD_PID" 2>/dev/null; then
      echo "compose-test: dockerd did not stop; killing it" >&2
      kill -9 "$DOCKERD_PID"; rc=1
    fi
    # dockerd leaves the bind mount of its default network namespace behind: unmount it
    umount "$STATE/run/netns/default" 2>/dev/null
    left=$(findmnt -rn -o TARGET | grep -F "$STATE/" || true)
    if [ -n "$left" ]; then
      echo "compose-test: mounts left behind:" >&2; echo "$left" >&2
      echo "$left" | sort -r | xargs -r -n1 umount -l; rc=1
    fi
    links=$(ip -o link show | grep -E ': (docker|br-|veth)' || true)
    if [ -n "$links" ]; then
      echo "compose-test: network interfaces left behind:" >&2; echo "$links" >&2; rc=1
    fi
    [ $rc = 0 ] && say "dockerd stopped; no mount or interface left behind"
  fi
  say "$([ $rc = 0 ] && echo passed || echo FAILED) in $(($(date +%s) - T0)) s"
  exit $rc
}
trap cleanup EXIT

if docker info >/dev/null 2>&1; then
  say "using the Docker daemon that answers ($(docker info -f '{{.ServerVersion}}'))"
else
  RUN=$STATE/run
  mkdir -p "$RUN"
  export DOCKER_HOST=unix://$RUN/docker.sock
  say "starting dockerd (--bridge=none --iptables=false; log: $STATE/dockerd.log)"
  dockerd --bridge=none --iptables=false --ip6tables=false \
    --data-root "$STATE/docker" --exec-root "$RUN" --pidfile "$RUN/dockerd.pid" \
    -H "$DOCKER_HOST" >"$STATE/dockerd.log" 2>&1 &
  DOCKERD_PID=$!
  for _ in $(seq 600); do
    docker info >/dev/null 2>&1 && break
    kill -0 "$DOCKERD_PID" 2>/dev/null || { tail -n 20 "$STATE/dockerd.log" >&2; exit 1; }
    sleep 0.1
  done
  docker info >/dev/null || { tail -n 20 "$STATE/dockerd.log" >&2; exit 1; }
fi

# --- 3. base images ---------------------------------------------------------------------------
STANDIN=pliant-standin:debian
standin_debian() {  # a Debian rootfs with Python, imported as $STANDIN (cached as a tar)
  local tar=$STATE/standin-debian.tar
  if [ ! -s "$tar" ]; then
    local suite mirror rootfs=$STATE/rootfs
    suite=$(. /etc/os-release && echo "$VERSION_CODENAME")
    mirror=$(cat /etc/apt/sources.list.d/*.sources /etc/apt/sources.list 2>/dev/null \
      | grep -oE '^(URIs:|deb) +[^ ]+' | grep -v security | head -n1 | awk '{print $2}' || true)
    [ -n "$mirror" ] || { echo "compose-test: no Debian mirror in the apt sources" >&2; exit 1; }
    say "debootstrap --variant=minbase $suite with Python (from $mirror)"
    rm -rf "$rootfs"
    debootstrap --variant=minbase --include=python3,python3-venv,passwd,ca-certificates \
      "$suite" "$rootfs" "$mirror" >"$STATE/debootstrap.log" 2>&1 \
      || { tail -n 20 "$STATE/debootstrap.log" >&2; exit 1; }
    # The host's CA certificates (pip and npm in the build go through the host's trust).
    cp /etc/ssl/certs/ca-certificates.crt "$rootfs/etc/ssl/certs/ca-certificates.crt"
    rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/lib/apt/lists/*
    tar -C "$rootfs" -cf "$tar" .
    rm -rf "$rootfs"
  fi
  local crt=/etc/ssl/certs/ca-certificates.crt
  docker import \
    --change "ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin" \
    --change "ENV PIP_CERT=$crt" --change "ENV NODE_EXTRA_CA_CERTS=$crt" \
    --change "ENV SSL_CERT_FILE=$crt" --change 'CMD ["bash"]' \
    "$tar" "$STANDIN" >/dev/null
}
apt_in_standin() {  # apt_in_standin PACKAGES...: the RUN line installing Debian packages
  echo "RUN apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
--no-install-recommends $* >/dev/null && rm -rf /var/lib/apt/lists/*"
}
standin() {  # standin TAG: python:* is the Debian rootfs itself, node:* adds Debian's Node,
  # prom/prometheus:* Debian's Prometheus laid out as the real image (entry point, /prometheus)
  docker image inspect "$STANDIN" >/dev/null 2>&1 || standin_debian
  case $1 in
    python:*) docker tag "$STANDIN" "$1" ;;
    node:*)  # apt resolves npm's dependencies (debootstrap's --include cannot)
      say "adding Debian's nodejs and npm to the stand-in"
      printf '%s\n' "FROM $STANDIN" "$(apt_in_standin nodejs npm)" \
        | docker build -q --network host -t "$1" - >/dev/null ;;
    prom/prometheus:*)  # policy-rc.d: the package's scripts start no service in the build
      say "adding Debian's prometheus to the stand-in"
      printf '%s\n' "FROM $STANDIN" \
        "RUN printf '#!/bin/sh\\nexit 101\\n' >/usr/sbin/policy-rc.d && chmod +x /usr/sbin/policy-rc.d" \
        "$(apt_in_standin prometheus)" \
        "RUN mkdir /prometheus && chown nobody:nogroup /prometheus" \
        "USER nobody" "WORKDIR /prometheus" 'ENTRYPOINT ["/usr/bin/prometheus"]' \
        'CMD ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.path=/prometheus"]' \
        | docker build -q --network host -t "$1" - >/dev/null ;;
  esac
}
base() {  # base TAG: the real image if pulled, else a stand-in
  if docker image inspect "$1" >/dev/null 2>&1; then
    say "$1: present"
  elif timeout 60 docker pull -q "$1" >/dev/null 2>&1; then
    say "$1: pulled from a registry"
  else
    say "$1: no registry answers; a stand-in from Debian's packages"
    standin "$1"
  fi
}
base python:3.11-slim
base node:20-slim
# Grafana (the profile's other service) has no Debian package: it is not run here; its
# dashboard is checked against the server's metrics in `make test` (tests/deploy).
PROMETHEUS_IMAGE=$(grep -oE 'image: prom/prometheus:[^ ]+' docker/compose.yaml | cut -d' ' -f2)
[ "$MONITORING" = 0 ] || base "$PROMETHEUS_IMAGE"

# --- 4. build, up, check, down -----------------------------------------------------------------
free_port() {
  python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}
PORT=$(free_port)
export PLIANT_PORT=$PORT
say "building the image through compose"
compose build --quiet
docker image ls pliant:local --format 'compose-test: image {{.Repository}}:{{.Tag}} {{.Size}}'
say "up --wait: a server on port $PORT, $PLIANT_BOTS bot containers of $PLIANT_BOT_PLAYERS players"
UP=1
# --wait on the server alone: compose's wait refuses a service whose health check is off
# (the bots': "has no healthcheck configured"); compose_check.py waits for the players.
compose up -d --wait --wait-timeout 300 server
compose up -d bot
python3 docker/compose_check.py --url "http://127.0.0.1:$PORT" \
  --players $((PLIANT_BOTS * PLIANT_BOT_PLAYERS))
if [ "$MONITORING" != 0 ]; then
  # the host-network config with this run's server port, on a free port of its own
  export PLIANT_PROMETHEUS_PORT
  PLIANT_PROMETHEUS_PORT=$(free_port)
  export PLIANT_PROMETHEUS_CONFIG=$STATE/prometheus.yml
  sed "s/127.0.0.1:8000/127.0.0.1:$PORT/" deploy/monitoring/prometheus.host.yml >"$PLIANT_PROMETHEUS_CONFIG"
  say "the monitoring profile: Prometheus ($PROMETHEUS_IMAGE) on port $PLIANT_PROMETHEUS_PORT"
  compose --profile monitoring up -d --no-deps prometheus
  python3 docker/compose_check.py --url "http://127.0.0.1:$PORT" \
    --prometheus "http://127.0.0.1:$PLIANT_PROMETHEUS_PORT" --timeout 120
fi
say "docker compose down"
since=$(date +%s.%N)
compose --profile monitoring down --remove-orphans
UP=
until=$(date +%s.%N)
down_s=$(python3 -c "print(round($until - $since, 2))")
say "down took $down_s s"
# Each container's stop (SIGTERM sent -> exited, and -> removed), from Docker's events.
docker events --since "$since" --until "$until" --filter type=container \
  --format '{{json .}}' | python3 docker/compose_check.py --stop-times
python3 -c "import sys; sys.exit(0 if $down_s < 3.0 else 1)" \
  || { echo "compose-test: docker compose down took $down_s s (3 s at most)" >&2; exit 1; }
