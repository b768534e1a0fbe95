"""ScoreEpisode messages: a client stream (header, then frames) -> EpisodeInput, and scores ->
the response. Every malformed stream is a ServingError saying what to send instead."""

from __future__ import annotations

from collections.abc import AsyncIterator, Awaitable, Callable

import grpc
import numpy as np

from dream2reward.model.reward_model import EpisodeInput
from dream2reward.model.scores import EpisodeScores
from dream2reward.serving.codec import FrameRejected
from dream2reward.serving.errors import ServingError
from dream2reward.serving.settings import ServerSettings
from dream2reward_client._proto.dream2reward.v1 import reward_pb2 as pb

NAN = float("nan")


async def read_episode(
    requests: AsyncIterator[pb.ScoreEpisodeRequest],
    settings: ServerSettings,
    decode: Callable[[pb.Image], Awaitable[np.ndarray]],
) -> tuple[EpisodeInput, bool]:
    """The episode of a ScoreEpisode stream, and whether normalised rewards were asked for."""
    header, frames, stamps = None, [], []
    async for req in requests:
        kind = req.WhichOneof("kind")
        if header is None:
            if kind != "header":
                raise ServingError(
                    grpc.StatusCode.FAILED_PRECONDITION,
                    "the first ScoreEpisode message must be an EpisodeHeader (task, fps)",
                )
            header = req.header
            continue
        if kind != "frame":
            raise ServingError(
                grpc.StatusCode.INVALID_ARGUMENT, "after the header, send only frames"
            )
        if len(frames) >= settings.max_episode_frames:
            raise ServingError(
                grpc.StatusCode.RESOURCE_EXHAUSTED,
                f"episode exceeds {settings.max_episode_frames} "
                "frames; split it or use the Score stream",
            )
        try:
            frames.append(await decode(req.frame.image))
        except FrameRejected as e:
            raise ServingError(
                grpc.StatusCode.INVALID_ARGUMENT, f"frame {req.frame.index}: {e.message}"
            ) from None
        stamps.append(req.frame.timestamp if req.frame.HasField("timestamp") else None)
    if header is None or not header.task.strip():
        raise ServingError(
            grpc.StatusCode.INVALID_ARGUMENT,
            "send an EpisodeHeader with a non-empty task, then frames",
        )
    if not frames:
        raise ServingError(grpc.StatusCode.INVALID_ARGUMENT, "the episode has no frames")
    if any(t is None for t in stamps) and not all(t is None for t in stamps):
        raise ServingError(
            grpc.StatusCode.INVALID_ARGUMENT, "give a timestamp on every frame or on none"
        )
    if len({f.shape for f in frames}) > 1:
        raise ServingError(
            grpc.StatusCode.INVALID_ARGUMENT,
            "all frames of an episode must have the same size",
        )
    ts = None if stamps[0] is None else np.array(stamps)
    ep = EpisodeInput(np.stack(frames), header.task, header.fps or None, ts)
    return ep, header.return_normalized


def episode_response(scores: EpisodeScores, normalized: bool) -> pb.ScoreEpisodeResponse:
    out = [
        pb.FrameScore(
            index=i,
            ready=bool(ok),
            raw=scores.raw[i],
            angular=scores.angular[i],
            magnitude=scores.magnitude[i],
            log_ratio=scores.log_ratio[i],
            normalized=scores.normalized[i] if normalized else NAN,
            grid_step=int(scores.grid_step[i]),
        )
        for i, ok in enumerate(scores.valid)
    ]
    return pb.ScoreEpisodeResponse(scores=out, mean_raw=scores.mean_raw)
