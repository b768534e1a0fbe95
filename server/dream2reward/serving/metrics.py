"""Prometheus metrics, on a registry owned by one server (no process globals: several servers
in one process never collide).

Names follow Prometheus conventions (`d2r_` prefix, base units, `_total` counters):

    d2r_build_info{model_version, server_version, torch_version, vision_encoder,
                   language_encoder, server_id, inference_overrides}
                                       gauge = 1  what is being served (from ModelInfo; appears
                                                  once the model is loaded)
    d2r_serving                        gauge      1 while gRPC health says SERVING, else 0
                                                  (loading, stalled, shutting down)
    d2r_model_stalls_total             counter    model calls that ran past health_stall_s
    d2r_frame_latency_seconds          histogram  request received -> response ready
    d2r_stage_latency_seconds{stage}   histogram  decode, queue, encode, field, readout
    d2r_batch_size{op}                 histogram  frames per encoder / field batch
    d2r_active_sessions                gauge
    d2r_max_sessions                   gauge      the session-table limit (for saturation)
    d2r_sessions_closed_total{reason}  counter    ended (EpisodeEnd: the normal close),
                                                  ttl (evicted after session_ttl_s idle),
                                                  evicted (idle, detached, for a new one when
                                                  the table was full)
    d2r_frames_total{outcome}          counter    scored, warmup, off_grid, rejected
    d2r_rpc_errors_total{code}         counter    gRPC status a call ended with or was refused
                                                  with (INVALID_ARGUMENT, UNAUTHENTICATED, ...;
                                                  UNAUTHENTICATED counts refused /metrics
                                                  scrapes too)
    d2r_frame_errors_total{code}       counter    FrameError code a frame was answered with
                                                  (UNDECODABLE, OUT_OF_ORDER, ...); they sum
                                                  to d2r_frames_total{outcome="rejected"}
    d2r_raw_reward{task}               histogram  per-task raw reward (drift / hacking signal);
                                                  task: a registered task name, else a short
                                                  hash of the text, at most N labels, then
                                                  'other' (never free text from a client)
    d2r_queue_depth                    gauge      frames waiting for the model
    d2r_field_backlog                  gauge      predictions waiting for the field lane
    d2r_predictions_total{source}      counter    where a scored frame's prediction came from:
                                                  precomputed (ready on arrival), in_flight
                                                  (waited for the field lane), now (integrated
                                                  for this frame: its context came in the same
                                                  batch, precompute off, a replayed session)

and prometheus_client's process_* (CPU, memory, file descriptors), python_info and
python_gc_* collectors.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Gauge,
    GCCollector,
    Histogram,
    Info,
    PlatformCollector,
    ProcessCollector,
)

from dream2reward_client.proto import pb

LATENCY_BUCKETS = (
    0.001,
    0.0025,
    0.005,
    0.0075,
    0.01,
    0.015,
    0.02,
    0.03,
    0.05,
    0.075,
    0.1,
    0.15,
    0.25,
    0.5,
    1.0,
    2.5,
    5.0,
)
# raw in -1..1 (the alignment reward) plus w·p_t of a progress head: up to 2 at w = 1
REWARD_BUCKETS = tuple(round(-1 + 0.1 * i, 1) for i in range(31))
BATCH_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128)
RPC_CODES = (  # statuses the server ends calls with (grpc.StatusCode names)
    "INVALID_ARGUMENT",
    "NOT_FOUND",
    "FAILED_PRECONDITION",
    "RESOURCE_EXHAUSTED",
    "UNAUTHENTICATED",
    "ALREADY_EXISTS",
    "ABORTED",
    "UNAVAILABLE",
    "INTERNAL",
    "DEADLINE_EXCEEDED",
)
FRAME_CODES = tuple(  # FrameError.Code names
    v.name for v in pb.FrameError.Code.DESCRIPTOR.values if v.number
)
SESSION_CLOSE_REASONS = ("ended", "ttl", "evicted")


class ServerMetrics:
    def __init__(self, max_task_labels: int = 64, task_names: Iterable[str] = ()):
        self.registry = r = CollectorRegistry()
        ProcessCollector(registry=r)
        PlatformCollector(registry=r)
        GCCollector(registry=r)
        self.serving = Gauge("d2r_serving", "1 while gRPC health says SERVING", registry=r)
        self.stalls = Counter(
            "d2r_model_stalls_total", "Model calls that ran past health_stall_s", registry=r
        )
        self.frame_latency = Histogram(
            "d2r_frame_latency_seconds",
            "Per-frame latency, request received to response ready",
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.stage_latency = Histogram(
            "d2r_stage_latency_seconds",
            "Per-stage latency",
            ["stage"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.batch_size = Histogram(
            "d2r_batch_size", "Frames per model batch", ["op"], buckets=BATCH_BUCKETS, registry=r
        )
        self.active_sessions = Gauge("d2r_active_sessions", "Open sessions", registry=r)
        self.max_sessions = Gauge("d2r_max_sessions", "Session-table capacity", registry=r)
        self.sessions_closed = Counter(
            "d2r_sessions_closed_total", "Sessions closed, by reason", ["reason"], registry=r
        )
        self.frames = Counter("d2r_frames_total", "Frames by outcome", ["outcome"], registry=r)
        self.rpc_errors = Counter(
            "d2r_rpc_errors_total", "Calls ended or refused, by gRPC status", ["code"], registry=r
        )
        self.frame_errors = Counter(
            "d2r_frame_errors_total",
            "Frames answered with a FrameError, by code",
            ["code"],
            registry=r,
        )
        self.reward = Histogram(
            "d2r_raw_reward", "Raw reward per task", ["task"], buckets=REWARD_BUCKETS, registry=r
        )
        self.unfamiliar = Counter(
            "d2r_unfamiliar_frames",
            "Scored frames whose familiarity is below the model's threshold, per task "
            '(their fraction: rate of this / rate of d2r_raw_reward_bucket{le="+Inf"})',
            ["task"],
            registry=r,
        )
        self.queue_depth = Gauge("d2r_queue_depth", "Frames waiting for the model", registry=r)
        self.field_backlog = Gauge(
            "d2r_field_backlog", "Predictions waiting for the field lane", registry=r
        )
        self.predictions = Counter(
            "d2r_predictions_total", "Predictions by source", ["source"], registry=r
        )
        self._labels: set[str] = set()
        self._max_tasks = max_task_labels
        self._names = frozenset(task_names)  # shown verbatim
        for stage in ("decode", "queue", "encode", "field", "readout"):
            self.stage_latency.labels(stage)
        for outcome in ("scored", "warmup", "off_grid", "rejected"):
            self.frames.labels(outcome)
        for reason in SESSION_CLOSE_REASONS:
            self.sessions_closed.labels(reason)
        for op in ("encode", "field"):
            self.batch_size.labels(op)
        for source in ("precomputed", "in_flight", "now"):
            self.predictions.labels(source)
        # so error-rate queries have series before the first error
        for code in RPC_CODES:
            self.rpc_errors.labels(code)
        for code in FRAME_CODES:
            self.frame_errors.labels(code)

    def set_build_info(self, info: pb.ModelInfo) -> None:
        """`d2r_build_info`, once the model is loaded (no unlabelled series before it)."""
        Info("d2r_build", "What this server serves", registry=self.registry).info(
            {
                "model_version": info.model_version,
                "server_version": info.server_version,
                "torch_version": info.torch_version,
                "vision_encoder": info.vision_encoder,
                "language_encoder": info.language_encoder,
                "server_id": info.server_id,
                # `d2r serve --set`: the settings changed from the checkpoint's ("" for none)
                "inference_overrides": ",".join(
                    f"{k}={v}" for k, v in sorted(info.inference_overrides.items())
                ),
            }
        )

    def register_tasks(self, names: Iterable[str]) -> None:
        self._names = self._names | frozenset(names)

    def task_label(self, task: str) -> str:
        """The task's label on the reward histogram: the text itself if it is a registered
        name, else `t-` and 12 hex digits of its SHA-256; the first `max_task_labels`
        distinct labels, then 'other' (bounded cardinality, no client text in /metrics)."""
        label = (
            task if task in self._names else "t-" + hashlib.sha256(task.encode()).hexdigest()[:12]
        )
        if label in self._labels:
            return label
        if len(self._labels) < self._max_tasks:
            self._labels.add(label)
            return label
        return "other"
