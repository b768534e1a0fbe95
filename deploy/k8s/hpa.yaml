# Scale on frames per second per pod (work done), not on open streams: a stream at 30 Hz and
# an idle stream cost very different amounts. Needs prometheus-adapter with the rule below.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: dream2reward
spec:
  scaleTargetRef: {apiVersion: apps/v1, kind: Deployment, name: dream2reward}
  minReplicas: 2
  maxReplicas: 16
  metrics:
    - type: Pods
      pods:
        metric: {name: d2r_frames_per_second}
        target: {type: AverageValue, averageValue: "200"}
  behavior:
    scaleDown: {stabilizationWindowSeconds: 300}
---
# prometheus-adapter rule (values.yaml `rules.custom`) exposing d2r_frames_per_second:
apiVersion: v1
kind: ConfigMap
metadata:
  name: prometheus-adapter-d2r
data:
  config.yaml: |
    rules:
      - seriesQuery: 'd2r_frames_total{namespace!="",pod!=""}'
        resources: {overrides: {namespace: {resource: namespace}, pod: {resource: pod}}}
        name: {matches: "d2r_frames_total", as: "d2r_frames_per_second"}
        metricsQuery: 'sum(rate(<<.Series>>{<<.LabelMatchers>>}[1m])) by (<<.GroupBy>>)'
