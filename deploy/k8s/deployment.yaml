apiVersion: apps/v1
kind: Deployment
metadata:
  name: dream2reward
  labels: {app: dream2reward}
spec:
  replicas: 2
  selector:
    matchLabels: {app: dream2reward}
  template:
    metadata:
      labels: {app: dream2reward}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
    spec:
      terminationGracePeriodSeconds: 30   # > D2R_SHUTDOWN_GRACE_S: streams are told, then drained
      securityContext: {runAsNonRoot: true, runAsUser: 1000}
      containers:
        - name: d2r
          image: dream2reward:latest
          args: ["serve"]
          env:
            - {name: D2R_HOST, value: "0.0.0.0"}
            - {name: D2R_PORT, value: "50051"}
            - {name: D2R_METRICS_PORT, value: "9464"}
            - {name: D2R_METRICS_HOST, value: "0.0.0.0"}  # scraped by the pod IP
            - {name: D2R_SHUTDOWN_DELAY_S, value: "5"}  # NOT_SERVING before the port closes
            - {name: D2R_SHUTDOWN_GRACE_S, value: "20"}
            - {name: D2R_MAX_SESSIONS, value: "1024"}
            - name: D2R_AUTH_TOKENS
              valueFrom: {secretKeyRef: {name: dream2reward-tokens, key: tokens, optional: true}}
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9464}
          # kubelet's gRPC probes are plaintext: with D2R_TLS_* set, use an exec probe running
          # `python -m dream2reward.serving.healthcheck` (it follows the server's TLS settings)
          readinessProbe:   # SERVING only after the model is loaded and warmed up
            grpc: {port: 50051}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50051}
            initialDelaySeconds: 60
            periodSeconds: 20
          resources:
            requests: {cpu: "2", memory: 3Gi}
            limits: {memory: 6Gi}
