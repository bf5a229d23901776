# Pliant room servers on Agones: each GameServer is one `pliant server` pod that hosts up
# to 4 rooms (the List `rooms`, its capacity) and counts its players (the Counter
# `players`). Rooms are made on a server after an allocation placed them there
# (allocation.yaml, then POST /rooms on the allocated address); the server publishes
# them through the Agones SDK (pliant.server.agones; PLIANT_AGONES=1).
#
# Sizes from docs/scaling.md: a room of 16 avatars takes about 0.4 core (pairs) to 0.65
# core (crowd) at 2 ms steps, so 4 rooms of up to 16 players fit a 3-core request.
apiVersion: agones.dev/v1
kind: Fleet
metadata:
  name: pliant
spec:
  replicas: 2
  scheduling: Packed
  strategy:
    type: RollingUpdate
  priorities:           # on scale-down, remove the emptiest servers first
    - type: List
      key: rooms
      order: Descending
  template:
    metadata:
      labels:
        app: pliant
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      container: pliant
      ports:
        - name: http            # WebSockets (/ws/{room}) and the REST API
          portPolicy: Dynamic
          containerPort: 8000
          protocol: TCP
      health:
        initialDelaySeconds: 30   # building the rooms' models at start
        periodSeconds: 5          # the server pings every 2 s (AgonesSettings)
        failureThreshold: 3
      sdkServer:
        logLevel: Info
      lists:
        rooms:
          capacity: 4             # = max_rooms in the server's config below
          values: []
      counters:
        players:
          count: 0
          capacity: 64            # 4 rooms x 16 players
      template:
        spec:
          terminationGracePeriodSeconds: 30
          containers:
            - name: pliant
              image: pliant:0.1.0   # docker/Dockerfile, pushed to the cluster's registry
              command: ["pliant", "server", "--host", "0.0.0.0", "--port", "8000",
                        "--config", "/etc/pliant/server.json"]
              env:
                - name: PLIANT_AGONES
                  value: "1"
                - name: PLIANT_PORT     # the image's health check asks this port
                  value: "8000"
                - name: PLIANT_ADMIN_KEY
                  valueFrom:
                    secretKeyRef:
                      name: pliant-admin
                      key: admin-key
              resources:
                requests:
                  cpu: "3"
                  memory: 2Gi
                limits:
                  memory: 4Gi
              volumeMounts:
                - name: config
                  mountPath: /etc/pliant
                  readOnly: true
          volumes:
            - name: config
              configMap:
                name: pliant-server
---
# The server's settings (pliant.server.config.ServerConfig): no room at start (the
# allocations place them), at most as many rooms as the List holds.
apiVersion: v1
kind: ConfigMap
metadata:
  name: pliant-server
data:
  server.json: |
    {"rooms": {}, "max_rooms": 4, "room": {"max_players": 16}}
