"""The ModelInfo message: what a client needs to know about the served model and limits."""

from __future__ import annotations

import torch

from dream2reward import __version__
from dream2reward.data.viewpoint import trained_viewpoints
from dream2reward.foundations.batch_invariance import RowSizes
from dream2reward.model.checkpoint import digest, motion_floor
from dream2reward.model.reward_model import RewardModel
from dream2reward.serving.limits import RequestLimits
from dream2reward.serving.settings import ServerSettings
from dream2reward_client.proto import pb


def model_info(model: RewardModel, s: ServerSettings, server_id: str) -> pb.ModelInfo:
    cfg, path = model.config, model.path
    engine = model.engine
    return pb.ModelInfo(
        model_version=f"{model.meta.get('name') or (path.name if path else 'model')}@"
        f"{digest(path) if path else 'unknown'}",
        server_version=__version__,
        vision_encoder=cfg.vision.id,
        language_encoder=cfg.language.id,
        latent_shape=list(cfg.latent_shape),
        history=cfg.history,
        history_stride=cfg.history_stride,
        horizon=cfg.horizon,
        offsets=list(cfg.offsets),
        fps=cfg.fps,
        ode_steps=cfg.ode_steps,
        input_size=engine.input_size,
        calibrated=bool(engine.calibration.stats),
        readout=cfg.readout.value,
        precompute=s.precompute,
        batching=s.batching,
        threads=engine.threads,
        field_call_sizes=_sizes(engine.field_sizes()),
        encoder_call_sizes=_sizes(engine.encoder_sizes()),
        torch_version=torch.__version__,
        limits=RequestLimits(s, cfg.fps).to_proto(),
        reward=pb.RewardParams(
            eps_num=cfg.reward.eps_num,
            tau_m=cfg.reward.tau_m,
            lambda_pen=cfg.reward.lambda_pen,
            eps_rest=cfg.reward.eps_rest,
        ),
        motion_floor=motion_floor(model.meta, cfg.horizon) or 0.0,
        flow_target=cfg.target.value,
        server_id=server_id,
        inference_overrides={k: str(v) for k, v in model.overrides.items()},
        progress_weight=cfg.progress_weight,
        has_progress_head=engine.progress_history > 0,
        training=pb.TrainingScope(
            tasks=list(model.meta.get("tasks", [])),
            viewpoints=trained_viewpoints(model.meta),
            episodes=int(model.meta.get("train_episodes", 0)),
        ),
        familiarity_threshold=(
            float("nan") if engine.familiarity is None else engine.familiarity.threshold
        ),
    )


def _sizes(sizes: RowSizes) -> pb.CallSizes:
    return pb.CallSizes(lo=sizes.lo, hi=sizes.hi)
