"""`RewardClient`: the synchronous client.

    client = RewardClient("localhost:50051")
    with client.stream(Episode(task="open the door")) as s:
        r = s.score(frame)                       # one frame -> FrameResult
        for r in s.score_many(frames, ahead=8):  # pipelined, results in order
            ...
    client.score_episode(frames, task="open the door")   # whole episode, one call
    client.info()                                        # the handshake: grid, H, h, limits

On a dropped connection or an expired session the stream reconnects (exponential backoff
with jitter) and replays its recent grid frames, so the reward stream continues with the
same values, on the same server or a new one.
"""

from __future__ import annotations

import queue
import random
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import grpc
import numpy as np

from dream2reward_client._proto.dream2reward.v1 import reward_pb2 as pb
from dream2reward_client._proto.dream2reward.v1 import reward_pb2_grpc as pb_grpc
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

# Failures a reconnect can fix. Everything else (bad arguments, auth) is raised at once.
RETRYABLE = (
    grpc.StatusCode.UNAVAILABLE,
    grpc.StatusCode.NOT_FOUND,
    grpc.StatusCode.ABORTED,
    grpc.StatusCode.DEADLINE_EXCEEDED,
    grpc.StatusCode.INTERNAL,
)


@dataclass(frozen=True)
class TLS:
    """TLS settings: the CA that signed the server's certificate, and optionally the client's
    own certificate and key for mutual TLS (PEM bytes)."""

    root_certificates: bytes | None = None
    certificate_chain: bytes | None = None
    private_key: bytes | None = None
    server_name: str | None = None  # override the name checked against the certificate


@dataclass(frozen=True)
class Retry:
    attempts: int = 6
    initial_backoff_s: float = 0.1
    max_backoff_s: float = 5.0


def channel_options(tls: TLS | None, max_message_bytes: int) -> list[tuple[str, object]]:
    opts = [
        ("grpc.max_receive_message_length", max_message_bytes),
        ("grpc.max_send_message_length", max_message_bytes),
        ("grpc.keepalive_time_ms", 20000),
        ("grpc.keepalive_timeout_ms", 10000),
        ("grpc.keepalive_permit_without_calls", 1),
    ]
    if tls and tls.server_name:
        opts.append(("grpc.ssl_target_name_override", tls.server_name))
    return opts


def credentials(tls: TLS) -> grpc.ChannelCredentials:
    return grpc.ssl_channel_credentials(
        tls.root_certificates, tls.private_key, tls.certificate_chain
    )


class ClientBase:
    """What the sync and async clients share: channel, credentials, metadata, encoding."""

    _grpc = grpc  # grpc.aio for the async client

    def __init__(
        self,
        target: str,
        token: str | None = None,
        tls: TLS | None = None,
        encoding: ImageEncoding = ImageEncoding(),
        downscale: bool = False,
        retry: Retry = Retry(),
        max_message_bytes: int = 64 << 20,
        timeout_s: float = 30.0,
    ):
        self.target, self.retry, self.timeout_s = target, retry, timeout_s
        self._metadata = (("authorization", f"Bearer {token}"),) if token else ()
        opts = channel_options(tls, max_message_bytes)
        self._channel = (
            self._grpc.secure_channel(target, credentials(tls), opts)
            if tls
            else self._grpc.insecure_channel(target, opts)
        )
        self._stub = pb_grpc.RewardServiceStub(self._channel)
        self._info: ModelInfo | None = None
        self._encoding, self._downscale = encoding, downscale

    def _encoding_for(self, info: ModelInfo | None) -> ImageEncoding:
        """The image encoding, with downscaling to the model's input size when asked for."""
        if self._downscale and self._encoding.max_side is None and info is not None:
            from dataclasses import replace

            return replace(self._encoding, max_side=info.input_size)
        return self._encoding


class RewardClient(ClientBase):
    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> RewardClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def info(self, refresh: bool = False) -> ModelInfo:
        if self._info is None or refresh:
            self._info = model_info(self._call(self._stub.GetModelInfo, pb.GetModelInfoRequest()))
        return self._info

    @property
    def encoding(self) -> ImageEncoding:
        return self._encoding_for(self.info() if self._downscale else None)

    def stream(self, episode: Episode) -> ScoreStream:
        return ScoreStream(self, episode)

    def score_episode(
        self,
        frames: Iterable[np.ndarray | bytes],
        task: str,
        fps: float | None = None,
        timestamps: Iterable[float] | None = None,
        normalized: bool = False,
    ) -> EpisodeResult:
        """Score a whole episode in one client-streaming call (offline labelling)."""
        requests = episode_requests(frames, task, fps, timestamps, normalized, self.encoding)
        resp = self._call(self._stub.ScoreEpisode, requests, timeout=None)
        return EpisodeResult([frame_result(s) for s in resp.scores], resp.mean_raw)

    def _call(self, method, request, timeout: float | None = -1.0):
        try:
            return method(
                request,
                metadata=self._metadata,
                timeout=self.timeout_s if timeout == -1.0 else timeout,
            )
        except grpc.RpcError as e:
            raise RewardServerError(e.code(), e.details() or "") from None


_END = object()


class ScoreStream:
    """One episode's bidirectional stream. Not thread-safe: one owner per stream."""

    def __init__(self, client: RewardClient, episode: Episode):
        self._client = client
        self._core = StreamCore(episode, client.info(), client.encoding)
        self._requests: queue.Queue | None = None
        self._responses: Iterator[pb.ScoreResponse] | None = None
        self._call = None
        self.reconnects = 0
        self._lock = threading.Lock()

    @property
    def session_id(self) -> str:
        return self._core.session_id

    def __enter__(self) -> ScoreStream:
        if self._core.named:  # a named session: continue it if the server still has it
            try:
                self._open(resume=True)
                return self
            except RewardServerError as e:
                if e.code != grpc.StatusCode.NOT_FOUND:
                    raise
                self._abandon()
        self._open(resume=False)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def score(self, frame: np.ndarray | bytes, timestamp: float | None = None) -> FrameResult:
        """Send one frame and wait for its result (a rejected frame comes back with `error`)."""
        self.send(frame, timestamp)
        return self.result()

    def score_many(
        self,
        frames: Iterable[np.ndarray | bytes],
        timestamps: Iterable[float] | None = None,
        ahead: int = 8,
    ) -> Iterator[FrameResult]:
        """Pipelined: keeps up to `ahead` frames in flight; yields results in frame order."""
        ts = iter(timestamps) if timestamps is not None else None
        for f in frames:
            self.send(f, next(ts) if ts is not None else None)
            while self._core.in_flight >= ahead:
                yield self.result()
        while self._core.in_flight:
            yield self.result()

    def send(self, frame: np.ndarray | bytes, timestamp: float | None = None) -> int:
        req = self._core.frame_request(frame, timestamp)
        self._requests.put(req)
        return req.frame.index

    def result(self) -> FrameResult:
        """The next frame result, in order (reconnecting and replaying when needed)."""
        while True:
            try:
                resp = next(self._responses)
            except StopIteration:
                self._recover(RewardServerError(grpc.StatusCode.UNAVAILABLE, "stream ended"))
                continue
            except grpc.RpcError as e:
                self._recover(RewardServerError(e.code(), e.details() or ""))
                continue
            r = self._core.result(resp)
            if r is not None:
                return r

    def close(self) -> None:
        if self._requests is not None:
            self._requests.put(self._core.end_request())
            self._requests.put(_END)
            self._requests = None
            if self._call is not None:
                for _ in self._responses:  # drain until the server ends the call
                    pass

    # -- connection management -------------------------------------------------------------
    def _open(self, resume: bool) -> pb.SessionStarted:
        q: queue.Queue = queue.Queue()
        q.put(self._core.start_request(resume))
        self._requests = q
        self._call = self._client._stub.Score(
            iter(q.get, _END), metadata=self._core.metadata(self._client._metadata)
        )
        self._responses = self._call
        try:
            return self._core.started(next(self._responses))
        except grpc.RpcError as e:
            raise RewardServerError(e.code(), e.details() or "") from None

    def _recover(self, err: RewardServerError) -> None:
        if err.code not in RETRYABLE:
            raise err
        retry, last = self._client.retry, err
        for attempt in range(retry.attempts):
            time.sleep(
                min(retry.max_backoff_s, retry.initial_backoff_s * 2**attempt)
                * random.uniform(0.5, 1.0)
            )
            self._abandon()
            try:
                try:
                    started = self._open(resume=True)
                    next_index = started.next_index
                except RewardServerError as e:
                    if e.code != grpc.StatusCode.NOT_FOUND:
                        raise
                    self._abandon()
                    self._open(resume=False)  # lost: rebuild under the same session id
                    next_index = None
                for req in self._core.resend(next_index):
                    self._requests.put(req)
                self.reconnects += 1
                return
            except RewardServerError as e:
                last = e
                if e.code not in RETRYABLE:
                    raise
        raise last

    def _abandon(self) -> None:
        if self._requests is not None:
            self._requests.put(_END)
        if self._call is not None:
            self._call.cancel()
        self._requests = self._call = self._responses = None
