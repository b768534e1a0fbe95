"""Server settings: one definition per setting, read from (highest first) `d2r serve` flags,
`D2R_*` environment variables, an optional YAML file (`--config` / `D2R_CONFIG`), defaults.

    D2R_PORT=6000 D2R_AUTH_TOKENS='["s3cret"]' d2r serve --config serve.yaml --max-sessions 64
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import Field, field_validator
from pydantic_settings import (
    BaseSettings,
    NoDecode,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    YamlConfigSettingsSource,
)


class ServerSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="D2R_", extra="forbid", frozen=True)

    host: str = Field("127.0.0.1", description="address to listen on (0.0.0.0 for all)")
    port: int = Field(50051, description="gRPC port (0 picks a free one); bound exclusively")
    metrics_port: int = Field(
        9464, description="Prometheus /metrics HTTP port (-1 disables); not 9090, Prometheus's own"
    )
    metrics_host: str | None = Field(
        None,
        description="address /metrics listens on (default: host, but 127.0.0.1 when host is "
        "0.0.0.0 or :: and metrics_auth is off; 0.0.0.0 opens it to a remote Prometheus)",
    )
    metrics_auth: bool = Field(
        False, description="require a bearer token from auth_tokens on /metrics too"
    )
    model: Path | None = Field(None, description="checkpoint directory (default: embedded model)")
    inference: Annotated[dict[str, str], NoDecode] = Field(
        default_factory=dict,
        description="override an inference-only setting of the checkpoint, KEY=VALUE, as `d2r "
        "eval --set` (flag repeatable; D2R_INFERENCE='k=v,k=v'; YAML: a mapping; the highest "
        "source that gives any replaces the others' whole set); ModelInfo reports them as "
        "inference_overrides, and the checkpoint's calibration is dropped if any changes a "
        "setting",
    )
    replica_id: str | None = Field(
        None,
        description="name reported as server_id in SessionStarted and ModelInfo "
        "(default: host name:port)",
        max_length=128,
    )
    max_sessions: int = Field(1024, description="open episodes held at once", ge=1)
    max_sessions_per_client: int = Field(
        256,
        description="open episodes one client holds at once (a client: its bearer token, or "
        "its network address without one), so that no client fills the table for the others",
        ge=1,
    )
    session_ttl_s: float = Field(60.0, description="idle seconds before a session is evicted", gt=0)
    batching: bool = Field(True, description="micro-batch frames across sessions")
    max_batch_size: int = Field(32, description="frames per encoder / field batch", ge=1)
    max_queue_delay_ms: float = Field(2.0, description="longest wait to fill a batch", ge=0)
    precompute: bool = Field(True, description="predict Δẑ⁺_t when frame t-h arrives")
    max_frame_bytes: int = Field(8 << 20, description="largest encoded or raw image", ge=1)
    max_pixels: int = Field(2048 * 2048, description="largest image, width × height", ge=1)
    max_episode_frames: int = Field(20000, description="frames per ScoreEpisode call", ge=1)
    max_episode_pixels: int = Field(
        1 << 31,
        description="decoded pixels (width × height summed over frames) per ScoreEpisode call",
        ge=1,
    )
    max_gap_s: float = Field(
        5.0,
        description="longest jump (s) from one frame of an episode to the next; the grid steps "
        "it skips are filled by interpolation, a longer jump gets GAP_TOO_LARGE",
        gt=0,
    )
    max_fps: float = Field(
        1000.0,
        description="largest EpisodeStart.fps / EpisodeHeader.fps: a faster stream would put "
        "every frame off the model's grid; send timestamps for a faster camera",
        gt=0,
    )
    max_timestamp_s: float = Field(
        1e10,
        description="largest |timestamp| and |origin_timestamp| in seconds (Unix time in "
        "seconds fits, in milliseconds does not); beyond it OUT_OF_RANGE",
        gt=0,
    )
    max_frame_index: int = Field(
        (1 << 53) - 1, description="largest Frame.index (exact as a double)", ge=1, le=(1 << 63)
    )
    max_task_bytes: int = Field(2048, description="UTF-8 bytes of a task text", ge=1)
    max_session_id_bytes: int = Field(128, description="UTF-8 bytes of a session id", ge=8)
    max_pending_tasks: int = Field(
        64,
        description="new task texts waiting to be embedded at once; beyond it "
        "EpisodeStart gets RESOURCE_EXHAUSTED",
        ge=1,
    )
    start_timeout_s: float = Field(
        10.0, description="seconds a Score stream may take to send its EpisodeStart", gt=0
    )
    max_message_bytes: int = Field(16 << 20, description="gRPC max message size", ge=1024)
    max_streams: int = Field(
        128,
        description="Score streams open at once; one more is RESOURCE_EXHAUSTED at its start "
        "(the client retries), so a saturated server refuses new work rather than letting every "
        "stream's latency grow",
        ge=1,
    )
    max_pending_frames: int = Field(
        256,
        description="frames queued for the model at once; "
        "beyond it new frames get RESOURCE_EXHAUSTED",
        ge=1,
    )
    keepalive_time_s: float = Field(30.0, description="HTTP/2 keepalive ping interval")
    keepalive_timeout_s: float = Field(10.0, description="keepalive ping ack timeout")
    shutdown_grace_s: float = Field(10.0, description="drain time for open streams on SIGTERM")
    shutdown_delay_s: float = Field(
        2.0,
        description="after SIGTERM, health answers NOT_SERVING for at least this long before "
        "the port closes (load balancers see the replica leave); within shutdown_grace_s",
        ge=0,
    )
    tls_cert: Path | None = Field(None, description="server certificate (PEM) to enable TLS")
    tls_key: Path | None = Field(None, description="server private key (PEM)")
    tls_client_ca: Path | None = Field(None, description="CA (PEM) for mutual TLS client certs")
    auth_tokens: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="accepted bearer tokens (empty: no auth)"
    )
    torch_threads: int = Field(
        1,
        description="torch intra-op threads for model calls; rewards "
        "are bitwise equal to offline scoring with the same count "
        "(RewardModel.load(threads=...), default 1)",
        ge=1,
    )
    reward_metric_tasks: int = Field(
        64,
        description="distinct task labels on the reward "
        "histogram before the rest are pooled as 'other'",
        ge=0,
    )
    metric_task_names: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="task texts shown verbatim as the reward histogram's task label (besides "
        "the model's trained and calibrated tasks); any other task shows as a short hash",
    )
    health_stall_s: float = Field(
        30.0,
        description="Health says NOT_SERVING while one model call has run longer than this",
        gt=0,
    )
    config: Path | None = Field(None, description="YAML file with any of these settings")

    @field_validator("auth_tokens", "metric_task_names", mode="before")
    @classmethod
    def _split_list(cls, v: object) -> object:
        if isinstance(v, str):  # D2R_AUTH_TOKENS="a,b" or '["a", "b"]'
            if v.strip().startswith("["):
                import json

                return json.loads(v)
            return [t for t in (s.strip() for s in v.split(",")) if t]
        return v

    @field_validator("inference", mode="before")
    @classmethod
    def _key_values(cls, v: object) -> object:
        """'k=v,k=v' (a variable), ['k=v', ...] (flags) or a mapping (YAML) -> {k: 'v'}."""
        if isinstance(v, dict):
            return {str(k): str(x) for k, x in v.items()}
        if isinstance(v, str):
            v = [t for t in (s.strip() for s in v.split(",")) if t]
        if isinstance(v, list):
            out = {}
            for pair in v:
                key, sep, value = str(pair).partition("=")
                if not sep or not key.strip():
                    raise ValueError(f"{pair!r} must be KEY=VALUE, e.g. progress_weight=0")
                out[key.strip()] = value.strip()
            return out
        return v

    @classmethod
    def settings_customise_sources(
        cls, settings_cls, init_settings, env_settings, dotenv_settings, file_secret_settings
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        import os

        kwargs = init_settings.init_kwargs  # type: ignore[attr-defined]
        if isinstance(kwargs.get("inference"), dict):  # as KEY=VALUE items, so that a mapping
            # from Python replaces the YAML's whole set as a flag's list does (pydantic-settings
            # merges two mappings key by key)
            kwargs["inference"] = [f"{k}={v}" for k, v in kwargs["inference"].items()]
        sources: list[PydanticBaseSettingsSource] = [init_settings, env_settings]
        path = (
            init_settings.init_kwargs.get("config")  # type: ignore[attr-defined]
            or os.environ.get("D2R_CONFIG")
        )
        if path:
            if not Path(path).is_file():
                raise FileNotFoundError(f"config file {path} not found")
            sources.append(YamlConfigSettingsSource(settings_cls, yaml_file=path))
        return tuple(sources)

    @property
    def tls(self) -> bool:
        return self.tls_cert is not None

    def max_gap_steps(self, grid_fps: float) -> int:
        """max_gap_s on a grid of `grid_fps`: the most grid steps one frame may skip."""
        return max(1, int(self.max_gap_s * grid_fps))
