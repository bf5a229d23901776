# Loads deploy/monitoring/grafana/dashboards/*.json (mounted at /var/lib/grafana/dashboards).
apiVersion: 1
providers:
  - name: pliant
    folder: Pliant
    type: file
    options:
      path: /var/lib/grafana/dashboards
