# Opt-in: let each room's physics thread run real-time (SCHED_FIFO, priority 10) and at
# nice -10. The image's user is unprivileged, so it takes these from its limits. Only
# where dockerd may raise limits (rootful Docker on a host that allows it): elsewhere
# (rootless Docker, some VMs) the container fails to start with "error setting rlimit
# type 14: operation not permitted". Without this file the server runs with normal
# scheduling and says so in /metrics (pliant_physics_realtime 0).
#
#   docker compose -f docker/compose.yaml -f docker/compose.realtime.yaml up --build --wait

services:
  server:
    ulimits:
      rtprio: 10
      nice: 30
