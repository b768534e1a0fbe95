"""ScoreEpisode: a client stream (header, then frames) scored incrementally, in bounded memory.

The episode runs through the same per-frame path and scheduler as a Score stream, on a
session of its own that is not in the session store, so its rewards are the offline scorer's
bit for bit. Frames are decoded and scored as they arrive, with at most `max_batch_size`
frames (and about `max_pixels` decoded pixels) in flight: a call never holds its whole
episode, whatever its length. Limits: `max_episode_frames` frames, `max_episode_pixels`
decoded pixels in all, and every per-frame limit of a Score stream. Every malformed stream is
a ServingError saying what to send instead; the first bad frame ends the call with
INVALID_ARGUMENT naming that frame.
"""

from __future__ import annotations

import asyncio
import uuid
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable

import grpc
import numpy as np

from dream2reward.serving.errors import ServingError
from dream2reward.serving.frames import FrameScorer
from dream2reward.serving.limits import RequestLimits
from dream2reward.serving.session_store import Session
from dream2reward_client.proto import pb

INVALID = grpc.StatusCode.INVALID_ARGUMENT
NewSession = Callable[[str, str, float, bool], Awaitable[Session]]


async def score_episode(
    requests: AsyncIterator[pb.ScoreEpisodeRequest],
    frames: FrameScorer,
    limits: RequestLimits,
    new_session: NewSession,
) -> pb.ScoreEpisodeResponse:
    s = limits.settings
    requests = requests.__aiter__()
    first = await anext(requests, None)
    if first is None or first.WhichOneof("kind") != "header":
        raise ServingError(
            grpc.StatusCode.FAILED_PRECONDITION,
            "the first ScoreEpisode message must be an EpisodeHeader (task, fps)",
        )
    h = first.header
    task = limits.task(h.task, "EpisodeHeader.task")
    fps = limits.stream_fps(h.fps, "EpisodeHeader.fps")
    session = await new_session(f"episode-{uuid.uuid4().hex[:12]}", task, fps, h.return_normalized)
    window: deque[tuple[asyncio.Task, int]] = deque()  # in flight: (score, decoded pixels)
    scores: list[pb.FrameScore] = []
    stamped: bool | None = None
    pixels_total = pixels_in_flight = 0

    async def settle_oldest() -> None:
        nonlocal pixels_in_flight
        task, px = window.popleft()
        score = await task
        pixels_in_flight -= px
        if score.HasField("error"):
            raise ServingError(INVALID, f"frame {score.index}: {score.error.message}")
        scores.append(score)

    try:
        async for req in requests:
            if req.WhichOneof("kind") != "frame":
                raise ServingError(INVALID, "after the header, send only frames")
            i = len(scores) + len(window)
            if i >= s.max_episode_frames:
                raise ServingError(
                    grpc.StatusCode.RESOURCE_EXHAUSTED,
                    f"episode exceeds max_episode_frames={s.max_episode_frames}; split it "
                    "or use the Score stream",
                )
            has_ts = req.frame.HasField("timestamp")
            if stamped is None:
                stamped = has_ts
            elif has_ts != stamped:
                raise ServingError(INVALID, "give a timestamp on every frame or on none")
            while window and (
                len(window) >= s.max_batch_size
                or pixels_in_flight >= s.max_pixels
                or frames.scheduler.depth >= s.max_pending_frames
            ):
                await settle_oldest()
            ready = await frames.prepare(session, i, req.frame)
            if isinstance(ready, pb.FrameScore):
                raise ServingError(INVALID, f"frame {i}: {ready.error.message}")
            px = ready.pixels.shape[0] * ready.pixels.shape[1]
            pixels_total += px
            if pixels_total > s.max_episode_pixels:
                raise ServingError(
                    grpc.StatusCode.RESOURCE_EXHAUSTED,
                    f"episode exceeds max_episode_pixels={s.max_episode_pixels} decoded "
                    f"pixels at frame {i}; split it, or downscale the frames (the model's "
                    "input size is in ModelInfo)",
                )
            future = frames.scheduler.submit(session, ready.pixels, ready.timestamp)
            received, decoded = ready.received, ready.decoded
            del ready  # the scheduler holds the only reference to the pixels now
            task = asyncio.ensure_future(frames.finish(session, i, future, received, decoded))
            window.append((task, px))
            pixels_in_flight += px
        while window:
            await settle_oldest()
    finally:
        for task, _ in window:  # a failed call: its frames still finish, nobody waits
            task.add_done_callback(lambda t: t.exception())
    if not scores:
        raise ServingError(INVALID, "the episode has no frames; send frames after the header")
    return episode_response(scores, h.return_normalized)


def episode_response(scores: list[pb.FrameScore], normalized: bool) -> pb.ScoreEpisodeResponse:
    for sc in scores:
        sc.ClearField("timing")
        if not normalized:
            sc.normalized = float("nan")
    ready = np.array([sc.raw for sc in scores if sc.ready])
    mean = float(np.mean(ready)) if len(ready) else float("nan")  # as EpisodeScores.mean_raw
    return pb.ScoreEpisodeResponse(scores=scores, mean_raw=mean)
