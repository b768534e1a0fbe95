"""Shared fixtures: a tiny real checkpoint (real encoders, small random field), synthetic clips."""

from __future__ import annotations

import contextlib
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # tests never reach for a model hub
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import numpy as np
import pytest
import torch

from dream2reward.encoders import EncoderSpec
from dream2reward.model.checkpoint import build_field, build_target, frozen_noise, save_model
from dream2reward.model.config import FieldConfig, ModelConfig
from dream2reward.model.normalizer import LatentNormalizer

TINY_VISION = EncoderSpec("efficientnet-lite0", options={"image_size": 64, "layer": "stage5"})


def tiny_config(**changes) -> ModelConfig:
    cfg = ModelConfig(
        vision=TINY_VISION,
        latent_shape=(112, 4, 4),
        fps=10.0,
        field=FieldConfig(width=16, depth=1, cond_dim=32, freq_dim=16),
    )
    return cfg.replace(**changes) if changes else cfg


def same(a, b) -> bool:
    """Bitwise equal as float64, NaN where NaN (streamed against offline rewards)."""
    return np.array_equal(np.asarray(a, float), np.asarray(b, float), equal_nan=True)


def moving_square(n: int = 16, size: int = 64, seed: int = 0, speed: float = 2.0) -> np.ndarray:
    """(n, size, size, 3) uint8: a coloured square sliding over a textured background."""
    rng = np.random.default_rng(seed)
    bg = rng.integers(0, 80, (size, size, 3), dtype=np.uint8)
    frames = np.repeat(bg[None], n, axis=0)
    for i in range(n):
        x = int(4 + speed * i) % (size - 16)
        frames[i, 20:36, x : x + 16] = (220, 60, 30)
    return frames


def write_tiny_checkpoint(path, cfg: ModelConfig | None = None, seed: int = 0, meta=None):
    cfg = cfg or tiny_config()
    torch.manual_seed(seed)
    field = build_field(cfg)
    for p in field.parameters():  # a random but non-trivial field (zero-init layers too)
        torch.nn.init.normal_(p, std=0.05)
    norm = LatentNormalizer(cfg.latent_shape[0])
    norm.mean.normal_(0, 0.1)
    norm.std.uniform_(0.5, 2.0)
    target = build_target(cfg)
    target.scale.uniform_(0.2, 0.6)  # used only by displacement-space configs
    if meta is None:  # motion statistics as `d2r train` stores them
        meta = {"motion": {"percentiles": {"5": 0.25, "50": 1.5}}}
    return save_model(path, cfg, field, norm, frozen_noise(cfg), target=target, meta=meta)


def onnx_checkpoint(path):
    """The tiny checkpoint as the default model is served: encoder on ONNX Runtime, 1 step."""
    vision = EncoderSpec(TINY_VISION.id, options={**TINY_VISION.options, "runtime": "onnxruntime"})
    return write_tiny_checkpoint(path, tiny_config(vision=vision, ode_steps=1))


def add_progress_head(ckpt, weight: float = 0.5, seed: int = 0, reads: int = 4, **meta_changes):
    """Give checkpoint `ckpt` a random progress head (model.progress_head) on its encoders and
    grid, written as `d2r train-baseline` writes one, reading the `reads` newest latents, and
    set its progress_weight; returns ckpt. `meta_changes` overwrite its baseline.json entries
    (to make a mismatched head)."""
    import json
    from pathlib import Path

    from dream2reward.baselines.common import encoders_meta, save_baseline
    from dream2reward.model.checkpoint import read_config
    from dream2reward.model.normalizer import LatentNormalizer
    from dream2reward.model.progress_head import DIR, ProgressNet

    cfg, _ = read_config(ckpt)
    torch.manual_seed(seed)
    net_options = {"width": 8, "depth": 1, "cond_dim": 16}
    net = ProgressNet(cfg.latent_shape, reads, cfg.text_dim, **net_options)
    for q in net.parameters():
        torch.nn.init.normal_(q, std=0.1)
    c = cfg.latent_shape[0]
    norm = LatentNormalizer(c)
    norm.load_state_dict({"mean": torch.randn(c) * 0.1, "std": torch.rand(c) + 0.5})
    meta = {
        **encoders_meta(cfg.vision, cfg.language, cfg.fps, cfg.latent_shape),
        "kind": "progress",
        "history": reads,
        "net": net_options,
        **meta_changes,
    }
    tensors = {f"net.{k}": v for k, v in net.state_dict().items()}
    save_baseline(Path(ckpt) / DIR, meta, norm, tensors)
    doc = json.loads((Path(ckpt) / "config.json").read_text())
    doc["config"]["progress_weight"] = weight
    (Path(ckpt) / "config.json").write_text(json.dumps(doc))
    return ckpt


def train_tiny_baseline(
    kind: str, data, out, vision: EncoderSpec, cache_dir, steps: int = 3, **options
):
    """A baseline (progress or goal) trained for a few steps on 10 fps demonstrations."""
    from dream2reward.baselines.training import train_baseline

    return train_baseline(
        kind,
        [data],
        out,
        fps=10.0,
        vision=vision,
        steps=steps,
        batch_size=8,
        cache_dir=cache_dir,
        progress=False,
        **options,
    )


@pytest.fixture(scope="session")
def tiny_ckpt(tmp_path_factory):
    return write_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny")


@pytest.fixture(scope="session")
def tiny_model(tiny_ckpt):
    from dream2reward import RewardModel

    return RewardModel.load(tiny_ckpt)


@pytest.fixture(scope="session", params=["endpoint", "displacement", "strided", "onnx-1step"])
def any_model(request, tmp_path_factory):
    """The tiny model in both flow spaces (displacement: also a scaled start noise, and the
    default model's kind of readout: a longer horizon and the rest coordinate at a floor),
    with a spaced-out history (history stride 3), and as the default is served (its encoder
    run by ONNX Runtime, a one-step distilled field)."""
    from dream2reward import RewardModel
    from dream2reward.model.reward import RewardParams
    from dream2reward.model.target import TargetSpace

    if request.param == "endpoint":
        return RewardModel.load(request.getfixturevalue("tiny_ckpt"))
    if request.param == "strided":
        cfg = tiny_config(history_stride=3)
        return RewardModel.load(write_tiny_checkpoint(tmp_path_factory.mktemp("hs") / "s", cfg))
    if request.param == "onnx-1step":
        return RewardModel.load(onnx_checkpoint(tmp_path_factory.mktemp("ort") / "o"))
    cfg = tiny_config(
        target=TargetSpace.DISPLACEMENT,
        noise_scale=0.5,
        horizon=4,
        reward=RewardParams(eps_num=2.0, eps_rest=2.0),
    )
    return RewardModel.load(write_tiny_checkpoint(tmp_path_factory.mktemp("disp") / "d", cfg))


@pytest.fixture
def clip():
    return moving_square()


class EngineWrapper:
    """A real implementation of the Engine protocol (dream2reward.model.engine) around another
    engine, delegating every call: a test subclasses it to slow down or break one operation."""

    def __init__(self, inner):
        self.inner = inner

    # the inner engine's attributes, read (and `threads` written) through
    config = property(lambda self: self.inner.config)
    calibration = property(lambda self: self.inner.calibration)
    familiarity = property(lambda self: self.inner.familiarity)
    input_size = property(lambda self: self.inner.input_size)
    progress_history = property(lambda self: self.inner.progress_history)
    threads = property(
        lambda self: self.inner.threads, lambda self, n: setattr(self.inner, "threads", n)
    )

    def goal(self, text):
        return self.inner.goal(text)

    def encode(self, frames):
        return self.inner.encode(frames)

    def predict(self, history, goal):
        return self.inner.predict(history, goal)

    def readout(self, z_t, z_start, x1, recent=None, goal=None):
        return self.inner.readout(z_t, z_start, x1, recent, goal)

    def field_sizes(self):
        return self.inner.field_sizes()

    def encoder_sizes(self):
        return self.inner.encoder_sizes()

    def warm_up(self) -> None:
        self.inner.warm_up()


def with_engine(model, engine):
    """The same checkpoint served through another Engine implementation."""
    from dream2reward import RewardModel

    return RewardModel(engine, model.path, model.meta)


def new_session(model, task: str, sid: str = "s", max_gap: int | None = None):
    """A real serving Session for `task`, as the servicer makes one (without gRPC)."""
    from dream2reward.model.episode_state import EpisodeState
    from dream2reward.serving.session_store import Session

    state = EpisodeState(
        model.config,
        model.engine.goal(task),
        max_gap,
        progress_history=model.engine.progress_history,
    )
    return Session(sid, task, model.config.fps, False, state)


@contextlib.contextmanager
def running_server(model, **settings):
    """A real RewardServer on a free localhost port, its event loop in a background thread."""
    from dream2reward.serving import ServerSettings, background_server

    with background_server(
        model, ServerSettings(**{"port": 0, "metrics_port": 0, **settings})
    ) as srv:
        yield srv


def scrape(port: int, token: str | None = None) -> dict[tuple[str, frozenset], float]:
    """A server's /metrics on localhost:`port`, parsed as Prometheus reads it:
    {(sample name, frozenset of (label, value)): value}."""
    import urllib.request

    from prometheus_client.parser import text_string_to_metric_families

    req = urllib.request.Request(f"http://localhost:{port}/metrics")
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    text = urllib.request.urlopen(req, timeout=10).read().decode()
    return {
        (s.name, frozenset(s.labels.items())): s.value
        for family in text_string_to_metric_families(text)
        for s in family.samples
    }


def free_port() -> int:
    from dream2reward.cluster.local_cluster import free_port as free

    return free()


def d2r_serve(ckpt, port: int, log_path, *args: str, ready_s: float = 180):
    """`d2r serve` (this venv's console script) in a subprocess on `port`, once SERVING."""
    import subprocess
    import sys
    import time
    from pathlib import Path

    import grpc
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    d2r = Path(sys.executable).parent / "d2r"
    log = open(log_path, "a")  # noqa: SIM115 - lives as long as the server
    cmd = [str(d2r), "serve", "--model", str(ckpt), "--port", str(port), *args]
    proc = subprocess.Popen(
        cmd, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"}
    )
    health = health_pb2_grpc.HealthStub(grpc.insecure_channel(f"localhost:{port}"))
    deadline = time.time() + ready_s
    while time.time() < deadline and proc.poll() is None:
        try:
            if health.Check(health_pb2.HealthCheckRequest(), timeout=1).status == 1:
                return proc
        except grpc.RpcError:
            time.sleep(0.2)
    proc.kill()
    with open(log_path) as f:
        raise AssertionError(f.read()[-5000:])


def rss_mb(pid: int, field: str = "VmRSS") -> float:
    """A process's resident set (VmRSS) or its peak so far (VmHWM), in MB."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    raise KeyError(field)
