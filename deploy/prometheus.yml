# Prometheus for docker-compose.yml: scrapes cef-api's /metrics and every cef-worker's
# --metrics-port (docs/operations.md lists the metrics). Workers scaled with
# `docker compose up --scale worker=N` are all found through Docker's DNS.
global:
  scrape_interval: 15s
  evaluation_interval: 15s

scrape_configs:
  - job_name: cef-api
    metrics_path: /metrics
    static_configs:
      - targets: ["api:8000"]

  - job_name: cef-worker
    # One A record per worker container of the compose service "worker".
    dns_sd_configs:
      - names: ["worker"]
        type: A
        port: 9100
