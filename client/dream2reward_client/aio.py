"""`AsyncRewardClient`: the asyncio client, with the same surface as `RewardClient`.

async with AsyncRewardClient("localhost:50051") as client:
    async with client.stream(Episode(task="open the door")) as s:
        r = await s.score(frame)
        async for r in s.score_many(frames, ahead=8): ...
    await client.score_episode(frames, task="open the door")
"""

from __future__ import annotations

import asyncio
import contextlib
import random
from collections.abc import AsyncIterator, Iterable

import grpc
import grpc.aio
import numpy as np

from dream2reward_client._proto.dream2reward.v1 import reward_pb2 as pb
from dream2reward_client.client import RETRYABLE, ClientBase
from dream2reward_client.convert import frame_result, model_info
from dream2reward_client.image import ImageEncoding
from dream2reward_client.session import StreamCore, episode_requests
from dream2reward_client.types import (
    Episode,
    EpisodeResult,
    FrameResult,
    ModelInfo,
    RewardServerError,
)


class AsyncRewardClient(ClientBase):
    _grpc = grpc.aio

    async def close(self) -> None:
        await self._channel.close()

    async def __aenter__(self) -> AsyncRewardClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def info(self, refresh: bool = False) -> ModelInfo:
        if self._info is None or refresh:
            try:
                m = await self._stub.GetModelInfo(
                    pb.GetModelInfoRequest(), metadata=self._metadata, timeout=self.timeout_s
                )
            except grpc.aio.AioRpcError as e:
                raise RewardServerError(e.code(), e.details() or "") from None
            self._info = model_info(m)
        return self._info

    async def encoding(self) -> ImageEncoding:
        return self._encoding_for(await self.info() if self._downscale else None)

    def stream(self, episode: Episode) -> AsyncScoreStream:
        return AsyncScoreStream(self, episode)

    async def score_episode(
        self,
        frames: Iterable[np.ndarray | bytes],
        task: str,
        fps: float | None = None,
        timestamps: Iterable[float] | None = None,
        normalized: bool = False,
    ) -> EpisodeResult:
        reqs = list(
            episode_requests(frames, task, fps, timestamps, normalized, await self.encoding())
        )
        try:
            resp = await self._stub.ScoreEpisode(iter(reqs), metadata=self._metadata)
        except grpc.aio.AioRpcError as e:
            raise RewardServerError(e.code(), e.details() or "") from None
        return EpisodeResult([frame_result(s) for s in resp.scores], resp.mean_raw)


class AsyncScoreStream:
    def __init__(self, client: AsyncRewardClient, episode: Episode):
        self._client, self._episode = client, episode
        self._core: StreamCore | None = None
        self._call = None
        self.reconnects = 0

    @property
    def session_id(self) -> str:
        return self._core.session_id

    async def __aenter__(self) -> AsyncScoreStream:
        self._core = StreamCore(
            self._episode, await self._client.info(), await self._client.encoding()
        )
        if self._core.named:  # a named session: continue it if the server still has it
            try:
                await self._open(resume=True)
                return self
            except RewardServerError as e:
                if e.code != grpc.StatusCode.NOT_FOUND:
                    raise
                self._call.cancel()
        await self._open(resume=False)
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def score(self, frame: np.ndarray | bytes, timestamp: float | None = None) -> FrameResult:
        await self.send(frame, timestamp)
        return await self.result()

    async def score_many(
        self,
        frames: Iterable[np.ndarray | bytes],
        timestamps: Iterable[float] | None = None,
        ahead: int = 8,
    ) -> AsyncIterator[FrameResult]:
        ts = iter(timestamps) if timestamps is not None else None
        for f in frames:
            await self.send(f, next(ts) if ts is not None else None)
            while self._core.in_flight >= ahead:
                yield await self.result()
        while self._core.in_flight:
            yield await self.result()

    async def send(self, frame: np.ndarray | bytes, timestamp: float | None = None) -> int:
        req = self._core.frame_request(frame, timestamp)
        # on failure the read side reports it and recovers; the frame stays pending
        with contextlib.suppress(grpc.aio.AioRpcError, asyncio.InvalidStateError):
            await self._call.write(req)
        return req.frame.index

    async def result(self) -> FrameResult:
        while True:
            try:
                resp = await self._call.read()
            except grpc.aio.AioRpcError as e:
                await self._recover(RewardServerError(e.code(), e.details() or ""))
                continue
            if resp is grpc.aio.EOF:
                await self._recover(RewardServerError(grpc.StatusCode.UNAVAILABLE, "stream ended"))
                continue
            r = self._core.result(resp)
            if r is not None:
                return r

    async def close(self) -> None:
        if self._call is not None:
            try:
                await self._call.write(self._core.end_request())
                await self._call.done_writing()
                while await self._call.read() is not grpc.aio.EOF:
                    pass
            except grpc.aio.AioRpcError:
                pass
            self._call = None

    async def _open(self, resume: bool) -> pb.SessionStarted:
        self._call = self._client._stub.Score(metadata=self._core.metadata(self._client._metadata))
        try:
            await self._call.write(self._core.start_request(resume))
            resp = await self._call.read()
        except grpc.aio.AioRpcError as e:
            raise RewardServerError(e.code(), e.details() or "") from None
        if resp is grpc.aio.EOF:
            code = await self._call.code()
            raise RewardServerError(code, await self._call.details() or "")
        return self._core.started(resp)

    async def _recover(self, err: RewardServerError) -> None:
        if err.code not in RETRYABLE:
            raise err
        retry, last = self._client.retry, err
        for attempt in range(retry.attempts):
            await asyncio.sleep(
                min(retry.max_backoff_s, retry.initial_backoff_s * 2**attempt)
                * random.uniform(0.5, 1.0)
            )
            if self._call is not None:
                self._call.cancel()
            try:
                try:
                    next_index = (await self._open(resume=True)).next_index
                except RewardServerError as e:
                    if e.code != grpc.StatusCode.NOT_FOUND:
                        raise
                    self._call.cancel()
                    await self._open(resume=False)
                    next_index = None
                for req in self._core.resend(next_index):
                    await self._call.write(req)
                self.reconnects += 1
                return
            except RewardServerError as e:
                last = e
                if e.code not in RETRYABLE:
                    raise
        raise last
