# The same as prometheus.yml for containers on the host's network
# (docker/compose.host.yaml): the server is on 127.0.0.1.
global:
  scrape_interval: 5s
  evaluation_interval: 15s
scrape_configs:
  - job_name: pliant
    metrics_path: /metrics
    static_configs:
      - targets: ["127.0.0.1:8000"]
