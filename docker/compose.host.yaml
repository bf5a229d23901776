# Every container on the host's network: for a Docker daemon started without a bridge
# (dockerd --bridge=none --iptables=false, as `make compose-test` does), or rootless
# setups without port forwarding. Containers then reach each other on 127.0.0.1.
#
#   docker compose -f docker/compose.yaml -f docker/compose.host.yaml up --build --wait

services:
  server:
    network_mode: host
    ports: !reset []
  bot:
    network_mode: host
    command:
      ["pliant", "bot", "--server", "ws://127.0.0.1:${PLIANT_PORT:-8000}", "--room", "demo",
       "--count", "${PLIANT_BOT_PLAYERS:-2}", "--motion", "punch"]
  # PLIANT_PROMETHEUS_PORT (9090) and PLIANT_PROMETHEUS_CONFIG (prometheus.host.yml, whose
  # target is the server on 127.0.0.1:8000): `make compose-test` sets both, for a server
  # on another port, and Prometheus on a free one.
  prometheus:
    network_mode: host
    ports: !reset []
    command:
      ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.path=/prometheus",
       "--web.listen-address=127.0.0.1:${PLIANT_PROMETHEUS_PORT:-9090}"]
    volumes: !override
      - ${PLIANT_PROMETHEUS_CONFIG:-../deploy/monitoring/prometheus.host.yml}:/etc/prometheus/prometheus.yml:ro
  grafana:
    network_mode: host
    ports: !reset []
    environment:
      PROMETHEUS_URL: http://127.0.0.1:${PLIANT_PROMETHEUS_PORT:-9090}
