# Prometheus for docker/compose.yaml's `monitoring` profile: scrapes the room server's
# /metrics (pliant.server.metrics) on the compose network. Checked by
# `promtool check config` (tests/deploy/test_monitoring.py).
global:
  scrape_interval: 5s
  evaluation_interval: 15s
scrape_configs:
  - job_name: pliant
    metrics_path: /metrics
    static_configs:
      - targets: ["server:8000"]
