"""`StreamPool`: one scoring stream per env, all scored in concurrent rounds.

N envs give N frames a step. Sent stream after stream, they cost N blocking round trips; the
pool keeps an `AsyncRewardClient` and its streams on one asyncio loop in a background thread
and sends all of a round's frames at once, then waits for every answer: the server batches
them, and a step of N envs costs about one round trip. Each env's frames still go on that
env's own stream in order, so its rewards are exactly those of scoring its episode alone.

    with StreamPool("localhost:50051") as pool:
        pool.round({0: Turn(start=Episode(task=...), first=frame0), 1: ...})
        results = pool.round({0: Turn(frame=f, timestamp=t), 1: Turn(frame=g, timestamp=t)})
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import os
import threading
import warnings
from collections.abc import Coroutine, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import grpc
import numpy as np

from dream2reward_client.aio import AsyncRewardClient, AsyncScoreStream
from dream2reward_client.types import Episode, FrameResult, ModelInfo, RewardServerError

T = TypeVar("T")


FORK_WARNING = (
    "forking a process in which a dream2reward StreamPool (Dream2RewardVectorWrapper, "
    "RewardVecEnv) has run gRPC threads: the child can hang in a lock those threads held. "
    "Make the vector env with AsyncVectorEnv(..., context='spawn') or "
    "SubprocVecEnv(..., start_method='spawn')"
)


@functools.cache
def warn_before_fork() -> None:
    """Once per process, from the first pool on: every fork warns (gymnasium's AsyncVectorEnv
    forks by default), so a child that hangs is not a silent one."""
    os.register_at_fork(before=lambda: warnings.warn(FORK_WARNING, RuntimeWarning, stacklevel=2))


@dataclass(frozen=True)
class Turn:
    """One env's part of a round, done in this order: score `frame` on its open stream; end
    that episode (`end`); open episode `start` and score its `first` frame."""

    frame: np.ndarray | None = None
    timestamp: float | None = None
    end: bool = False
    start: Episode | None = None
    first: np.ndarray | None = None
    first_timestamp: float | None = None


@dataclass(frozen=True)
class TurnResult:
    frame: FrameResult | None = None  # the result of Turn.frame
    first: FrameResult | None = None  # ... of Turn.first


class StreamPool:
    def __init__(self, target: str, **client_options: Any):
        """`client_options`: AsyncRewardClient's (token, tls, encoding, downscale, retry, ...)."""
        warn_before_fork()
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(
            target=self._loop.run_forever, name="d2r-stream-pool", daemon=True
        )
        self._thread.start()
        self._streams: dict[int, AsyncScoreStream] = {}
        self._client = self._run(_make_client(target, client_options))

    def __enter__(self) -> StreamPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def info(self) -> ModelInfo:
        return self._run(self._client.info())

    def round(self, turns: Mapping[int, Turn]) -> dict[int, TurnResult]:
        """Run every env's turn concurrently; the results once all are done. The first error
        (a RewardServerError) is raised after every turn has finished."""
        return self._run(self._round(dict(turns)))

    def close(self) -> None:
        """End every open episode and stop the loop."""
        if self._thread.is_alive():
            try:
                self._run(self._aclose())
            finally:
                self._loop.call_soon_threadsafe(self._loop.stop)
                self._thread.join()
                self._loop.close()

    # -- on the loop ----------------------------------------------------------------------
    def _run(self, coro: Coroutine[Any, Any, T]) -> T:
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result()

    async def _round(self, turns: dict[int, Turn]) -> dict[int, TurnResult]:
        done = await asyncio.gather(
            *(self._turn(i, t) for i, t in turns.items()), return_exceptions=True
        )
        for r in done:
            if isinstance(r, BaseException):
                raise r
        return dict(zip(turns, done, strict=True))

    async def _turn(self, i: int, t: Turn) -> TurnResult:
        frame = first = None
        if t.frame is not None:
            stream = self._streams.get(i)
            if stream is None:
                raise RewardServerError(
                    grpc.StatusCode.FAILED_PRECONDITION, f"env {i} has no open episode"
                )
            frame = await stream.score(t.frame, t.timestamp)
        if (t.end or t.start is not None) and i in self._streams:
            await self._streams.pop(i).close()
        if t.start is not None:
            stream = self._client.stream(t.start)
            await stream.__aenter__()
            self._streams[i] = stream
            if t.first is not None:
                first = await stream.score(t.first, t.first_timestamp)
        return TurnResult(frame, first)

    async def _aclose(self) -> None:
        streams, self._streams = list(self._streams.values()), {}
        with contextlib.suppress(RewardServerError):
            await asyncio.gather(*(s.close() for s in streams))
        await self._client.close()


async def _make_client(target: str, options: dict) -> AsyncRewardClient:
    return AsyncRewardClient(target, **options)  # its channel belongs to the pool's loop
