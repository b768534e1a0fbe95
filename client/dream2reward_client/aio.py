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
import time
from collections.abc import AsyncIterator, Iterable

import grpc
import grpc.aio
import numpy as np

from dream2reward_client.client import ClientBase
from dream2reward_client.convert import frame_result, model_info
from dream2reward_client.image import ImageEncoding
from dream2reward_client.proto import pb
from dream2reward_client.retry import (
    GONE,
    OPEN_RETRYABLE,
    RETRYABLE,
    acall_with_retry,
    gave_up,
    server_error,
)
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
        """The handshake (retried within the retry budget while the server is unreachable)."""
        if self._info is None or refresh:
            m = await acall_with_retry(
                lambda: self._stub.GetModelInfo(
                    pb.GetModelInfoRequest(), metadata=self._metadata, timeout=self.timeout_s
                ),
                self.retry,
                self._contact,
            )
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
        except grpc.RpcError as e:
            raise server_error(e) from None
        return EpisodeResult([frame_result(s) for s in resp.scores], resp.mean_raw)


class AsyncScoreStream:
    def __init__(self, client: AsyncRewardClient, episode: Episode):
        self._client, self._episode = client, episode
        self._core: StreamCore | None = None
        self._call = None
        self._opened = False  # the server has seen this session: reconnects resume it
        self.reconnects = 0

    @property
    def session_id(self) -> str:
        return self._core.session_id

    @property
    def normalized_pooled(self) -> bool:
        """True when `normalized` uses statistics pooled over the model's calibrated tasks (this
        task has none of its own; a PooledNormalizationWarning was issued on opening)."""
        return self._core.normalized_pooled

    @property
    def owner_token(self) -> str:
        """As ScoreStream.owner_token."""
        return self._core.token

    @property
    def servers(self) -> tuple[str, ...]:
        """The replicas (server_id) that served this stream, in order: more than one after a
        reconnect that landed elsewhere (replica lost, scale-out), the session replayed there."""
        return tuple(self._core.servers)

    async def __aenter__(self) -> AsyncScoreStream:
        self._core = StreamCore(
            self._episode, await self._client.info(), await self._client.encoding()
        )
        await self._connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        if exc[0] is None:
            await self.close()
        else:  # the caller's error matters more than a failed EpisodeEnd
            with contextlib.suppress(RewardServerError):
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
        if self._call is None:
            raise _not_open()
        req = self._core.frame_request(frame, timestamp)
        # on failure the read side reports it and recovers; the frame stays pending
        with contextlib.suppress(grpc.aio.AioRpcError, asyncio.InvalidStateError):
            await self._call.write(req)
        return req.frame.index

    async def result(self) -> FrameResult:
        while True:
            if self._call is None:
                raise _not_open()
            try:
                resp = await self._call.read()
            except grpc.RpcError as e:
                await self._recover(server_error(e))
                continue
            if resp is grpc.aio.EOF:
                await self._recover(await self._ended())
                continue
            r = self._core.result(resp)
            if r is not None:
                return r

    async def close(self) -> None:
        """End the episode (EpisodeEnd). A connection already gone is not an error: the
        server frees the session after its TTL."""
        call, self._call = self._call, None
        if call is None:
            return
        try:
            await call.write(self._core.end_request())
            await call.done_writing()
            while await call.read() is not grpc.aio.EOF:
                pass
        except asyncio.InvalidStateError:
            return
        except grpc.RpcError as e:
            err = server_error(e)
            if err.code not in GONE:
                raise err from None

    async def _connect(self) -> None:
        """As ScoreStream._connect: resume if the server has the session, else open it anew
        and replay, retrying within the budget."""
        waits, since, tries = self._client.retry.waits(), time.monotonic(), 0
        while True:
            tries += 1
            try:
                if self._opened or self._core.named:
                    try:
                        started = await self._open(resume=True)
                        await self._resend(started.next_index)
                        return
                    except RewardServerError as e:
                        if e.code != grpc.StatusCode.NOT_FOUND:
                            raise
                self._opened = True
                await self._open(resume=False)
                await self._resend(None)
                return
            except RewardServerError as e:
                self._abandon()
                if now := self._client._contact.first_failure(e, since, self._client.retry):
                    raise now from None
                wait = next(waits, None) if e.code in OPEN_RETRYABLE else None
                wait = self._client._contact.pause(wait, since, self._client.retry)
                if wait is None:
                    raise gave_up(e, tries, since) from None
            await asyncio.sleep(wait)

    async def _resend(self, next_index: int | None) -> None:
        try:
            for req in self._core.resend(next_index):
                await self._call.write(req)
        except grpc.RpcError as e:
            raise server_error(e) from None

    async def _open(self, resume: bool) -> pb.SessionStarted:
        self._abandon()
        self._call = self._client._stub.Score(metadata=self._core.metadata(self._client._metadata))
        try:
            await self._call.write(self._core.start_request(resume))
            resp = await self._call.read()
        except grpc.RpcError as e:
            raise server_error(e) from None
        if resp is grpc.aio.EOF:
            raise await self._ended()
        started = self._core.started(resp)
        self._client._contact.reached = True
        return started

    async def _ended(self) -> RewardServerError:
        """The status a call that ended without an error status ended with."""
        code = await self._call.code()
        if code == grpc.StatusCode.OK:
            return RewardServerError(grpc.StatusCode.UNAVAILABLE, "stream ended")
        return RewardServerError(code, await self._call.details() or "")

    async def _recover(self, err: RewardServerError) -> None:
        if err.code not in RETRYABLE:
            self._abandon()
            raise err
        await self._connect()
        self.reconnects += 1

    def _abandon(self) -> None:
        if self._call is not None:
            self._call.cancel()
        self._call = None


def _not_open() -> RewardServerError:
    return RewardServerError(
        grpc.StatusCode.FAILED_PRECONDITION,
        "the stream is not open; use `async with client.stream(episode) as s:`",
    )
