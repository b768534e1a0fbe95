apiVersion: 1
providers:
  - name: dream2reward
    folder: Dream2Reward
    type: file
    options:
      path: /var/lib/grafana/dashboards
