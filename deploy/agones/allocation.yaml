# What a front end sends (kubectl create -f, or POST to the Kubernetes API) to place the
# room ROOM: it replaces ROOM by the room's name. Selectors are tried in order:
#   1. the server whose List `rooms` holds ROOM already (players of a room meet there);
#   2. an Allocated server with a free room slot (servers are packed: high density);
#   3. a Ready server with a free room slot (a fresh one).
# The allocation adds ROOM to the chosen server's List at once, so that a second
# allocation for ROOM made meanwhile lands on the same server; the front end then makes
# the room there (POST /rooms on status.address:status.ports[0].port) if it does not
# run yet, and sends players to ws://ADDRESS:PORT/ws/ROOM.
apiVersion: allocation.agones.dev/v1
kind: GameServerAllocation
metadata:
  generateName: pliant-room-
spec:
  scheduling: Packed
  selectors:
    - matchLabels:
        agones.dev/fleet: pliant
      gameServerState: Allocated
      lists:
        rooms:
          containsValue: ROOM
    - matchLabels:
        agones.dev/fleet: pliant
      gameServerState: Allocated
      lists:
        rooms:
          minAvailable: 1
    - matchLabels:
        agones.dev/fleet: pliant
      gameServerState: Ready
      lists:
        rooms:
          minAvailable: 1
  priorities:             # among the candidates, the fullest first
    - type: List
      key: rooms
      order: Ascending
  lists:
    rooms:
      addValues: [ROOM]
