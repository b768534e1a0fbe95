# The server, Prometheus scraping it, and Grafana with the provisioned dashboard.
#   docker compose -f deploy/compose.yaml up --build --wait
#   grafana: http://localhost:3000 (admin/admin) -> Dream2Reward; prometheus: localhost:9090
# Prometheus and Grafana start once the server's gRPC health says SERVING (model loaded and
# warmed up: the image's HEALTHCHECK); `--wait` returns then too.
services:
  d2r:
    build: {context: .., dockerfile: Dockerfile}
    environment:
      D2R_HOST: 0.0.0.0
      D2R_PORT: "50051"
      D2R_METRICS_PORT: "9464"
      D2R_METRICS_HOST: 0.0.0.0  # Prometheus scrapes it from its own container
    ports: ["50051:50051", "9464:9464"]
    # healthy: the image's HEALTHCHECK (Dockerfile), `python -m dream2reward.serving.healthcheck`
  prometheus:
    image: prom/prometheus:v2.53.0
    command: ["--config.file=/etc/prometheus/prometheus.yml"]
    volumes: ["./prometheus:/etc/prometheus:ro"]
    ports: ["9090:9090"]
    depends_on:
      d2r: {condition: service_healthy}
  grafana:
    image: grafana/grafana:11.1.0
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
    ports: ["3000:3000"]
    depends_on:
      d2r: {condition: service_healthy}
      prometheus: {condition: service_started}
