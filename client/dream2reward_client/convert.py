"""Proto messages <-> the client's typed values."""

from __future__ import annotations

import math

from dream2reward_client.proto import pb
from dream2reward_client.types import FrameResult, Limits, ModelInfo, RewardConstants, TrainingScope


def frame_result(s: pb.FrameScore) -> FrameResult:
    err = s.error if s.HasField("error") else None
    nan = math.nan
    return FrameResult(
        index=s.index,
        ready=s.ready,
        raw=s.raw if s.ready else nan,
        angular=s.angular if s.ready else nan,
        magnitude=s.magnitude if s.ready else nan,
        log_ratio=s.log_ratio if s.ready else nan,
        normalized=s.normalized if s.ready else nan,
        grid_step=s.grid_step,
        progress=s.progress if s.ready else nan,
        familiarity=s.familiarity if s.ready else nan,
        error=err.message if err else None,
        error_code=pb.FrameError.Code.Name(err.code) if err else None,
        server_ms=s.timing.total_ms if s.HasField("timing") else nan,
        queue_ms=s.timing.queue_ms if s.HasField("timing") else nan,
    )


def model_info(m: pb.ModelInfo) -> ModelInfo:
    lim, nan = m.limits, math.nan
    return ModelInfo(
        model_version=m.model_version,
        server_version=m.server_version,
        vision_encoder=m.vision_encoder,
        language_encoder=m.language_encoder,
        latent_shape=tuple(m.latent_shape),
        history=m.history,
        horizon=m.horizon,
        offsets=tuple(m.offsets),
        fps=m.fps,
        ode_steps=m.ode_steps,
        input_size=m.input_size,
        calibrated=m.calibrated,
        readout=m.readout,
        precompute=m.precompute,
        batching=m.batching,
        threads=m.threads,
        field_call_sizes=(m.field_call_sizes.lo, m.field_call_sizes.hi),
        encoder_call_sizes=(m.encoder_call_sizes.lo, m.encoder_call_sizes.hi),
        torch_version=m.torch_version,
        limits=Limits({f.name: getattr(lim, f.name) for f in lim.DESCRIPTOR.fields}),
        reward=RewardConstants(
            {f.name: getattr(m.reward, f.name) for f in m.reward.DESCRIPTOR.fields}
        ),
        motion_floor=m.motion_floor,
        flow_target=m.flow_target,
        server_id=m.server_id,
        history_stride=m.history_stride or 1,
        progress_weight=m.progress_weight,
        has_progress_head=m.has_progress_head,
        inference_overrides=dict(sorted(m.inference_overrides.items())),
        training=TrainingScope(
            tasks=tuple(m.training.tasks),
            viewpoints=tuple(m.training.viewpoints),
            episodes=m.training.episodes,
        ),
        # 0: a server before the field (a fitted threshold is never 0)
        familiarity_threshold=m.familiarity_threshold or nan,
    )
