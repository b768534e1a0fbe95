# Envoy front proxy: RING_HASH on the x-session-id header, so a reconnecting stream lands on
# the replica holding its session; when it does not (scale-out, pod loss), the client's replay
# rebuilds the session on the new replica with identical rewards.
apiVersion: v1
kind: ConfigMap
metadata:
  name: envoy-dream2reward
data:
  envoy.yaml: |
    static_resources:
      listeners:
        - name: grpc
          address: {socket_address: {address: 0.0.0.0, port_value: 8080}}
          filter_chains:
            - filters:
                - name: envoy.filters.network.http_connection_manager
                  typed_config:
                    "@type": type.googleapis.com/envoy.extensions.filters.network.http_connection_manager.v3.HttpConnectionManager
                    stat_prefix: grpc
                    codec_type: AUTO
                    stream_idle_timeout: 0s   # long-lived reward streams
                    route_config:
                      virtual_hosts:
                        - name: d2r
                          domains: ["*"]
                          routes:
                            - match: {prefix: "/"}
                              route:
                                cluster: dream2reward
                                timeout: 0s
                                hash_policy:
                                  - header: {header_name: x-session-id}
                    http_filters:
                      - name: envoy.filters.http.router
                        typed_config:
                          "@type": type.googleapis.com/envoy.extensions.filters.http.router.v3.Router
      clusters:
        - name: dream2reward
          type: STRICT_DNS
          lb_policy: RING_HASH
          ring_hash_lb_config: {minimum_ring_size: 1024}
          typed_extension_protocol_options:
            envoy.extensions.upstreams.http.v3.HttpProtocolOptions:
              "@type": type.googleapis.com/envoy.extensions.upstreams.http.v3.HttpProtocolOptions
              explicit_http_config: {http2_protocol_options: {}}
          health_checks:
            - timeout: 2s
              interval: 5s
              unhealthy_threshold: 2
              healthy_threshold: 1
              grpc_health_check: {}
          load_assignment:
            cluster_name: dream2reward
            endpoints:
              - lb_endpoints:
                  - endpoint:
                      address:
                        socket_address: {address: dream2reward-pods, port_value: 50051}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: envoy-dream2reward
spec:
  replicas: 2
  selector:
    matchLabels: {app: envoy-dream2reward}
  template:
    metadata:
      labels: {app: envoy-dream2reward}
    spec:
      containers:
        - name: envoy
          image: envoyproxy/envoy:v1.31-latest
          args: ["-c", "/etc/envoy/envoy.yaml"]
          ports: [{containerPort: 8080}]
          volumeMounts: [{name: config, mountPath: /etc/envoy}]
      volumes:
        - name: config
          configMap: {name: envoy-dream2reward}
