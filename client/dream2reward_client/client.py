"""`RewardClient`: the synchronous client.

    client = RewardClient("localhost:50051")
    with client.stream(Episode(task="open the door")) as s:
        r = s.score(frame)                       # one frame -> FrameResult
        for r in s.score_many(frames, ahead=8):  # pipelined, results in order
            ...
    client.score_episode(frames, task="open the door")   # whole episode, one call
    client.info()                                        # the handshake: grid, H, h, limits

On a dropped connection, an expired session or a restarted server the stream reconnects
(exponential backoff with jitter, for up to `Retry.budget_s`: 60 s by default) and replays its
recent grid frames, so the reward stream continues with the same values, on the same server
or a new one. Every error the client raises is a RewardServerError.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import grpc
import numpy as np

from dream2reward_client.convert import frame_result, model_info
from dream2reward_client.image import ImageEncoding
from dream2reward_client.proto import pb, pb_grpc
from dream2reward_client.retry import (
    GONE,
    OPEN_RETRYABLE,
    RETRYABLE,
    Contact,
    Retry,
    call_with_retry,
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

__all__ = ["RETRYABLE", "TLS", "Retry", "RewardClient", "ScoreStream"]


@dataclass(frozen=True)
class TLS:
    """TLS settings: the CA that signed the server's certificate, and optionally the client's
    own certificate and key for mutual TLS (PEM bytes)."""

    root_certificates: bytes | None = None
    certificate_chain: bytes | None = None
    private_key: bytes | None = None
    server_name: str | None = None  # override the name checked against the certificate


def channel_options(
    tls: TLS | None, max_message_bytes: int, retry: Retry = Retry()
) -> list[tuple[str, object]]:
    opts = [
        ("grpc.max_receive_message_length", max_message_bytes),
        ("grpc.max_send_message_length", max_message_bytes),
        ("grpc.keepalive_time_ms", 20000),
        ("grpc.keepalive_timeout_ms", 10000),
        ("grpc.keepalive_permit_without_calls", 1),
        # the channel's own reconnect backoff (default 1 s growing to 120 s) would leave a
        # restarted server unseen long after it is back: keep it within our own backoff
        ("grpc.initial_reconnect_backoff_ms", int(retry.initial_backoff_s * 1000)),
        ("grpc.max_reconnect_backoff_ms", int(retry.max_backoff_s * 1000)),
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
        opts = channel_options(tls, max_message_bytes, retry)
        self._channel = (
            self._grpc.secure_channel(target, credentials(tls), opts)
            if tls
            else self._grpc.insecure_channel(target, opts)
        )
        self._stub = pb_grpc.RewardServiceStub(self._channel)
        self._contact = Contact(target)  # fail fast and plainly until the server is reached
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
        """The handshake (retried within the retry budget while the server is unreachable)."""
        if self._info is None or refresh:
            self._info = model_info(
                call_with_retry(
                    lambda: self._stub.GetModelInfo(
                        pb.GetModelInfoRequest(), metadata=self._metadata, timeout=self.timeout_s
                    ),
                    self.retry,
                    self._contact,
                )
            )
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
        try:
            resp = self._stub.ScoreEpisode(requests, metadata=self._metadata)
        except grpc.RpcError as e:
            raise server_error(e) from None
        return EpisodeResult([frame_result(s) for s in resp.scores], resp.mean_raw)


_END = object()


class ScoreStream:
    """One episode's bidirectional stream. Not thread-safe: one owner per stream."""

    def __init__(self, client: RewardClient, episode: Episode):
        self._client = client
        self._core = StreamCore(episode, client.info(), client.encoding)
        self._requests: queue.Queue | None = None
        self._responses: Iterator[pb.ScoreResponse] | None = None
        self._call = None
        self._opened = False  # the server has seen this session: reconnects resume it
        self.reconnects = 0
        self._lock = threading.Lock()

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
        """This stream's claim on its session: another client object continues the session
        (after this one's connection dropped) only with it, `Episode(owner_token=...)`."""
        return self._core.token

    @property
    def servers(self) -> tuple[str, ...]:
        """The replicas (server_id) that served this stream, in order: more than one after a
        reconnect that landed elsewhere (replica lost, scale-out), the session replayed there."""
        return tuple(self._core.servers)

    def __enter__(self) -> ScoreStream:
        self._connect()
        return self

    def __exit__(self, *exc: object) -> None:
        if exc[0] is None:
            self.close()
        else:  # the caller's error matters more than a failed EpisodeEnd
            with contextlib.suppress(RewardServerError):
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
        if self._requests is None:
            raise _not_open()
        req = self._core.frame_request(frame, timestamp)
        self._requests.put(req)
        return req.frame.index

    def result(self) -> FrameResult:
        """The next frame result, in order (reconnecting and replaying when needed)."""
        while True:
            if self._responses is None:
                raise _not_open()
            try:
                resp = next(self._responses)
            except StopIteration:
                self._recover(RewardServerError(grpc.StatusCode.UNAVAILABLE, "stream ended"))
                continue
            except grpc.RpcError as e:
                self._recover(server_error(e))
                continue
            r = self._core.result(resp)
            if r is not None:
                return r

    def close(self) -> None:
        """End the episode (EpisodeEnd). A connection already gone is not an error: the
        server frees the session after its TTL."""
        if self._requests is not None:
            self._requests.put(self._core.end_request())
            self._requests.put(_END)
            self._requests = None
            try:
                for _ in self._responses or ():  # drain until the server ends the call
                    pass
            except grpc.RpcError as e:
                err = server_error(e)
                if err.code not in GONE:
                    raise err from None
            finally:
                self._call = self._responses = None

    # -- connection management -------------------------------------------------------------
    def _connect(self) -> None:
        """Open the stream, retrying within the budget: resume the session if the server has
        it (resending unanswered frames), else open it anew (replaying recent grid frames)."""
        waits, since, tries = self._client.retry.waits(), time.monotonic(), 0
        while True:
            tries += 1
            try:
                if self._opened or self._core.named:
                    try:
                        started = self._open(resume=True)
                        self._resend(started.next_index)
                        return
                    except RewardServerError as e:
                        if e.code != grpc.StatusCode.NOT_FOUND:
                            raise
                self._opened = True  # from here on a retry resumes (the open may have landed)
                self._open(resume=False)  # new, or lost: rebuild it under the same session id
                self._resend(None)
                return
            except RewardServerError as e:
                self._abandon()
                if now := self._client._contact.first_failure(e, since, self._client.retry):
                    raise now from None
                wait = next(waits, None) if e.code in OPEN_RETRYABLE else None
                wait = self._client._contact.pause(wait, since, self._client.retry)
                if wait is None:
                    raise gave_up(e, tries, since) from None
            time.sleep(wait)

    def _resend(self, next_index: int | None) -> None:
        for req in self._core.resend(next_index):
            self._requests.put(req)

    def _open(self, resume: bool) -> pb.SessionStarted:
        self._abandon()
        q: queue.Queue = queue.Queue()
        q.put(self._core.start_request(resume))
        self._requests = q
        self._call = self._client._stub.Score(
            iter(q.get, _END), metadata=self._core.metadata(self._client._metadata)
        )
        self._responses = self._call
        try:
            started = self._core.started(next(self._responses))
            self._client._contact.reached = True
            return started
        except grpc.RpcError as e:
            raise server_error(e) from None
        except StopIteration:
            raise RewardServerError(
                grpc.StatusCode.UNAVAILABLE, "the stream ended before the episode started"
            ) from None

    def _recover(self, err: RewardServerError) -> None:
        if err.code not in RETRYABLE:
            self._abandon()
            raise err
        self._connect()
        self.reconnects += 1

    def _abandon(self) -> None:
        if self._requests is not None:
            self._requests.put(_END)
        if self._call is not None:
            self._call.cancel()
        self._requests = self._call = self._responses = None


def _not_open() -> RewardServerError:
    return RewardServerError(
        grpc.StatusCode.FAILED_PRECONDITION,
        "the stream is not open; use `with client.stream(episode) as s:`",
    )
