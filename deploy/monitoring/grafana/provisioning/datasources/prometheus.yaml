# Grafana's data source: the monitoring profile's Prometheus (PROMETHEUS_URL: set by
# docker/compose.yaml, and by compose.host.yaml for the host network).
apiVersion: 1
datasources:
  - name: Prometheus
    uid: prometheus
    type: prometheus
    access: proxy
    url: ${PROMETHEUS_URL}
    isDefault: true
