# A room server and bots that join its "demo" room and punch.
#
#   export PLIANT_ADMIN_KEY=change-me-please     # 8 characters at least
#   docker compose -f docker/compose.yaml up --build
#   docker compose -f docker/compose.yaml up --build --scale bot=4    # more bots
#
# The server is on http://localhost:8000 (the spectator page at /, OpenAPI at /docs,
# Prometheus metrics at /metrics). See docker/README.md.

name: pliant

x-image: &image
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: pliant:local

services:
  server:
    <<: *image
    command: ["pliant", "server", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      PLIANT_ADMIN_KEY: ${PLIANT_ADMIN_KEY:?set PLIANT_ADMIN_KEY (8 characters at least)}
    ports:
      - "${PLIANT_PORT:-8000}:8000"
    # Let each room's physics thread run real-time (SCHED_FIFO, priority 10) and at
    # nice -10: the image's user is unprivileged, so it takes these from its limits.
    # Without them the server runs, with ticks more exposed to a busy machine.
    ulimits:
      rtprio: 10
      nice: 30
    restart: unless-stopped
    stop_grace_period: 10s

  bot:
    <<: *image
    command:
      ["pliant", "bot", "--server", "ws://server:8000", "--room", "demo",
       "--count", "2", "--motion", "punch"]
    depends_on:
      server:
        condition: service_healthy
    deploy:
      replicas: ${PLIANT_BOTS:-1}
    restart: on-failure
