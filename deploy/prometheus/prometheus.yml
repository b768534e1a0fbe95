# Prometheus scraping one or more Dream2Reward servers (compose: the `d2r` service).
global:
  scrape_interval: 5s
  evaluation_interval: 15s
rule_files:
  - alerts.yml
scrape_configs:
  - job_name: dream2reward
    static_configs:
      - targets: ["d2r:9090"]
