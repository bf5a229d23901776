# A room server and bots that join its "demo" room and punch.
#
#   export PLIANT_ADMIN_KEY=change-me-please     # 8 characters at least
#   docker compose -f docker/compose.yaml up --build --wait
#   PLIANT_BOTS=4 docker compose -f docker/compose.yaml up --build --wait   # more bots
#
# Overrides (add with a second -f): compose.host.yaml puts every container on the host's
# network (a machine without a Docker bridge); compose.realtime.yaml lets the physics
# threads run real-time. The `monitoring` profile adds Prometheus and Grafana.
# The server is on http://localhost:8000 (the spectator page at /, OpenAPI at /docs,
# Prometheus metrics at /metrics). See docker/README.md.

name: pliant

services:
  server:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      network: host   # pip and npm during the build; the default bridge may be off
    image: pliant:local   # built once, here: the bots run the same image
    environment:
      PLIANT_ADMIN_KEY: ${PLIANT_ADMIN_KEY:?set PLIANT_ADMIN_KEY (8 characters at least)}
      PLIANT_PORT: ${PLIANT_PORT:-8000}
    ports:
      - "${PLIANT_PORT:-8000}:${PLIANT_PORT:-8000}"
    restart: unless-stopped
    stop_grace_period: 5s

  bot:
    image: pliant:local
    pull_policy: never   # the server's build makes it
    command:
      ["pliant", "bot", "--server", "ws://server:${PLIANT_PORT:-8000}", "--room", "demo",
       "--count", "${PLIANT_BOT_PLAYERS:-2}", "--motion", "punch"]
    init: true           # tini as PID 1 passes SIGTERM on; the bots leave with Bye
    healthcheck:
      disable: true      # the image's check asks a server's port: not a bot's business
    depends_on:
      server:
        condition: service_healthy
    deploy:
      replicas: ${PLIANT_BOTS:-1}
    restart: on-failure
    stop_grace_period: 5s

  prometheus:
    profiles: [monitoring]
    image: prom/prometheus:v2.53.0
    command: ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.path=/prometheus",
              "--web.listen-address=:9090"]
    volumes:
      - ../deploy/monitoring/prometheus.yml:/etc/prometheus/prometheus.yml:ro
    ports:
      - "9090:9090"
    depends_on: [server]

  grafana:
    profiles: [monitoring]
    image: grafana/grafana:11.1.0
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      PROMETHEUS_URL: http://prometheus:9090
    volumes:
      - ../deploy/monitoring/grafana/provisioning:/etc/grafana/provisioning:ro
      - ../deploy/monitoring/grafana/dashboards:/var/lib/grafana/dashboards:ro
    ports:
      - "3000:3000"
    depends_on: [prometheus]
