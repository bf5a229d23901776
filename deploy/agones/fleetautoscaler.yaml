# Keeps free room slots ahead of demand: the Fleet grows while fewer than 8 room slots
# (the List `rooms`, over all its GameServers) are free, and shrinks past that, between
# 8 and 2500 slots (2 to 625 servers of 4 rooms; 10 000 players in rooms of 16 need
# 625 rooms: docs/scaling.md).
apiVersion: autoscaling.agones.dev/v1
kind: FleetAutoscaler
metadata:
  name: pliant
spec:
  fleetName: pliant
  policy:
    type: List
    list:
      key: rooms
      bufferSize: 8
      minCapacity: 8
      maxCapacity: 2500
  sync:
    type: FixedInterval
    fixedInterval:
      seconds: 30
