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
      - alert: D2RFrameLatencyP99High
        expr: d2r:frame_latency_seconds:p99 > 0.25
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "p99 per-frame reward latency above 250 ms"
          description: "p99 is {{ $value | humanizeDuration }}; check d2r_stage_latency_seconds for the slow stage and d2r_queue_depth for backlog."
      - alert: D2RErrorRateHigh
        expr: sum(rate(d2r_errors_total[5m])) / clamp_min(sum(rate(d2r_frames_total[5m])), 1e-9) > 0.05
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "more than 5% of frames end in an error"
          description: "see d2r_errors_total by code: bad client input (frame error codes) or server status codes."
      - alert: D2RSessionTableSaturated
        expr: max(d2r_active_sessions) / max(d2r_max_sessions) > 0.9
        for: 2m
        labels: {severity: critical}
        annotations:
          summary: "session table above 90% full"
          description: "new episodes will get RESOURCE_EXHAUSTED; scale out or raise D2R_MAX_SESSIONS."
      - alert: D2RRewardDistributionShift
        expr: abs(d2r:task_median_reward:1h - histogram_quantile(0.5, sum by (le, task) (rate(d2r_raw_reward_bucket[1d])))) > 0.2
        for: 30m
        labels: {severity: info}
        annotations:
          summary: "median reward of task {{ $labels.task }} moved by more than 0.2 from its daily median"
          description: "a policy may be exploiting the reward (reward hacking) or the camera/scene changed."
