# Recording rules and alerts for the `dream2reward` scrape job (prometheus.yml). Scraping
# the pods another way (kubernetes_sd with prometheus.io/* annotations), relabel the job to
# dream2reward or edit `job="dream2reward"` below.
groups:
  - name: dream2reward
    rules:
      - record: d2r:frame_latency_seconds:p99
        expr: histogram_quantile(0.99, sum by (le) (rate(d2r_frame_latency_seconds_bucket[5m])))
      - record: d2r:frames:rate5m
        expr: sum(rate(d2r_frames_total[5m]))
      # the reward histogram's _sum is not a counter (rewards can be negative): use buckets
      - record: d2r:task_median_reward:1h
        expr: histogram_quantile(0.5, sum by (le, task) (rate(d2r_raw_reward_bucket[1h])))
      - alert: D2RTargetDown
        expr: up{job="dream2reward"} == 0
        for: 1m
        labels: {severity: critical}
        annotations:
          summary: "Prometheus cannot scrape {{ $labels.instance }}"
          description: "the server is down, or its metrics port (default 9464) unreachable or refusing the scrape's token."
      - alert: D2RNoTargetUp
        expr: absent(up{job="dream2reward"} == 1)
        for: 2m
        labels: {severity: critical}
        annotations:
          summary: "no Dream2Reward server is being scraped"
          description: "every target of job dream2reward is down, or service discovery finds none."
      - alert: D2RNotServing
        expr: d2r_serving == 0
        for: 2m
        labels: {severity: critical}
        annotations:
          summary: "{{ $labels.instance }} says NOT_SERVING"
          description: "gRPC health is NOT_SERVING: still loading, a model call stuck past health_stall_s (see d2r_model_stalls_total), or shutting down. Load balancers send it no traffic."
      - alert: D2RFrameLatencyP99High
        expr: d2r:frame_latency_seconds:p99 > 0.25
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "p99 per-frame reward latency above 250 ms"
          description: "p99 is {{ $value | humanizeDuration }}; check d2r_stage_latency_seconds for the slow stage and d2r_queue_depth for backlog."
      - alert: D2RFrameErrorRateHigh
        expr: sum(rate(d2r_frame_errors_total[5m])) / clamp_min(sum(rate(d2r_frames_total[5m])), 1e-9) > 0.05
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "more than 5% of frames are answered with a FrameError"
          description: "see d2r_frame_errors_total by code: mostly bad client input (UNDECODABLE, OUT_OF_ORDER, GAP_TOO_LARGE, ...); INTERNAL is the server's."
      - alert: D2RInternalErrors
        expr: sum(rate(d2r_rpc_errors_total{code="INTERNAL"}[5m])) + sum(rate(d2r_frame_errors_total{code="INTERNAL"}[5m])) > 0
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "the server keeps failing on calls or frames (INTERNAL)"
          description: "each is logged with its traceback under the ref= the client saw; see d2r_rpc_errors_total and d2r_frame_errors_total {code=\"INTERNAL\"}."
      - alert: D2RSessionTableSaturated
        expr: d2r_active_sessions / d2r_max_sessions > 0.9
        for: 2m
        labels: {severity: critical}
        annotations:
          summary: "session table of {{ $labels.instance }} above 90% full"
          description: "new episodes will get RESOURCE_EXHAUSTED; scale out or raise D2R_MAX_SESSIONS."
      - alert: D2RRewardDistributionShift
        expr: abs(d2r:task_median_reward:1h - histogram_quantile(0.5, sum by (le, task) (rate(d2r_raw_reward_bucket[1d])))) > 0.2
        for: 30m
        labels: {severity: info}
        annotations:
          summary: "median reward of task {{ $labels.task }} moved by more than 0.2 from its daily median"
          description: "a policy may be exploiting the reward (reward hacking) or the camera/scene changed."
      - alert: D2RUnfamiliarFrames
        expr: (sum by (task) (rate(d2r_unfamiliar_frames_total[15m])) or sum by (task) (rate(d2r_raw_reward_bucket{le="+Inf"}[15m])) * 0) / clamp_min(sum by (task) (rate(d2r_raw_reward_bucket{le="+Inf"}[15m])), 1e-9) > 0.5
        for: 15m
        labels: {severity: warning}
        annotations:
          summary: "most frames of task {{ $labels.task }} are unlike the model's training frames"
          description: "familiarity below the model's threshold on {{ $value | humanizePercentage }} of scored frames: another camera, scene or robot, where the reward is not to be trusted. Adapt the model with d2r adapt on a few successful demonstrations from that setup."
