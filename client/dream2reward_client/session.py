"""Sans-IO core of a scoring stream, shared by the sync and async clients.

It builds requests, matches responses to frames, and remembers what a reconnect needs:
frames sent but not answered (resent; the server answers already-processed indices from its
per-session cache) and the recent on-grid frames that rebuild a session from scratch on a
server that lost it (the last `ModelInfo.context_span` = (H - 1)·s + h + 1 grid steps, H + h
at history stride s = 1, plus the frame before them, so interpolated gap steps are rebuilt
too). Replayed frames are placed on the same grid steps because the new
session is opened with the episode's original first timestamp.

Each stream carries a random owner token: the server lets a reconnect of this stream take
its session over from a connection it has not yet seen drop, and refuses any other client
that names the same session while this one is attached (ALREADY_EXISTS, never retried).
"""

from __future__ import annotations

import uuid
import warnings
from collections import OrderedDict, deque
from dataclasses import dataclass

import grpc
import numpy as np

from dream2reward_client.convert import frame_result
from dream2reward_client.image import ImageEncoding, to_proto
from dream2reward_client.proto import pb
from dream2reward_client.types import (
    Episode,
    FrameResult,
    InvalidFrameError,
    ModelInfo,
    PooledNormalizationWarning,
    RewardServerError,
)

# the metadata key naming a stream's session on every call: load balancers hash on it
SESSION_HEADER = "x-session-id"


@dataclass
class _Sent:
    index: int
    timestamp: float
    image: pb.Image


class StreamCore:
    def __init__(self, episode: Episode, info: ModelInfo, encoding: ImageEncoding):
        self.episode, self.info, self.encoding = episode, info, encoding
        # the client names every session, so a load balancer can hash on it (x-session-id)
        # from the first call on; only a user-given id is resumed on open
        self.named = episode.session_id is not None
        self.session_id = episode.session_id or uuid.uuid4().hex
        self.token = episode.owner_token or uuid.uuid4().hex  # this stream's claim on it
        _check_size(episode.task, info.limits.get("max_task_bytes"), "task", "max_task_bytes")
        _check_size(
            self.session_id,
            info.limits.get("max_session_id_bytes"),
            "session_id",
            "max_session_id_bytes",
        )
        self.fps = episode.fps or info.fps
        self.next_index = 0
        self.origin: float | None = None
        self.pending: OrderedDict[int, _Sent] = OrderedDict()
        self.history: deque[tuple[_Sent, int]] = deque()  # acknowledged on-grid frames
        self.replaying: set[int] = set()
        self.last_time = float("-inf")
        self.servers: list[str] = []  # replicas that served this stream, in order (server_id)
        # `normalized` uses statistics pooled over the calibrated tasks: this task has none
        self.normalized_pooled = False

    # -- requests -------------------------------------------------------------------------
    def start_request(self, resume: bool) -> pb.ScoreRequest:
        start = pb.EpisodeStart(
            session_id=self.session_id,
            task=self.episode.task,
            fps=self.fps,
            resume=resume,
            return_normalized=self.episode.normalized,
            owner_token=self.token,
        )
        if self.origin is not None and not resume:
            start.origin_timestamp = self.origin
        return pb.ScoreRequest(start=start)

    def frame_request(self, frame: np.ndarray | bytes, timestamp: float | None) -> pb.ScoreRequest:
        index = self.next_index
        ts = float(timestamp) if timestamp is not None else index / self.fps
        if ts <= self.last_time:
            raise InvalidFrameError(
                f"timestamp {ts} is not after the previous frame's {self.last_time}: "
                "send increasing timestamps (seconds) within an episode"
            )
        sent = _Sent(index, ts, to_proto(frame, self.encoding))
        self.next_index += 1
        self.last_time = ts
        if self.origin is None:
            self.origin = ts
        self.pending[index] = sent
        return _request(sent)

    def metadata(self, base: tuple) -> tuple:
        return (*base, (SESSION_HEADER, self.session_id))

    def end_request(self) -> pb.ScoreRequest:
        return pb.ScoreRequest(end=pb.EpisodeEnd())

    # -- responses ------------------------------------------------------------------------
    def started(self, resp: pb.ScoreResponse) -> pb.SessionStarted:
        if resp.WhichOneof("kind") != "started":
            raise RewardServerError(
                grpc.StatusCode.UNKNOWN, "server did not acknowledge the episode start"
            )
        st = resp.started
        self.session_id = st.session_id
        if st.server_id and (not self.servers or self.servers[-1] != st.server_id):
            self.servers.append(st.server_id)
        answered = min(self.pending, default=self.next_index)  # frames before it: answered
        if st.resumed and self.next_index > 0 and st.next_index > answered:
            # the server holds frames past the last one it answered this stream: this
            # stream's unanswered frames, or another client's (a session continued after a
            # drop). Which, it cannot tell, and rewards on another's frames would not be this
            # episode's: rebuild the episode from this stream's own frames under a fresh id.
            taken, self.session_id, self.named = self.session_id, uuid.uuid4().hex, False
            raise RewardServerError(
                grpc.StatusCode.NOT_FOUND,
                f"session {taken!r} holds frames up to {st.next_index - 1} and this stream had "
                f"answers up to {answered - 1}: rebuilt as session {self.session_id!r} from "
                "this stream's own frames",
            )
        if st.normalized_pooled and not self.normalized_pooled:
            warnings.warn(
                f"the served model has no calibration for task {self.episode.task!r}: "
                "'normalized' uses the statistics pooled over its calibrated tasks (a rougher "
                "scale). Calibrate it on episodes of this task (d2r calibrate), or use raw.",
                PooledNormalizationWarning,
                stacklevel=4,
            )
        self.normalized_pooled = st.normalized_pooled
        if st.resumed and self.next_index == 0 and st.next_index > 0:
            # a new client object resuming a session another one started: continue after it
            self.next_index = st.next_index
            if st.HasField("origin_timestamp"):
                self.origin = st.origin_timestamp
        return st

    def result(self, resp: pb.ScoreResponse) -> FrameResult | None:
        """Record a frame response; None for a replayed frame (its result was seen before)."""
        s = resp.score
        if s.index in self.replaying:
            self.replaying.discard(s.index)
            return None
        sent = self.pending.pop(s.index, None)
        if sent is not None and s.grid_step >= 0 and not s.HasField("error"):
            self._remember(sent, s.grid_step)
        return frame_result(s)

    def _remember(self, sent: _Sent, step: int) -> None:
        self.history.append((sent, step))
        need_from = step - self.info.context_span + 1
        while len(self.history) > 1 and self.history[1][1] <= need_from:
            self.history.popleft()  # keep the newest frame at or before need_from

    # -- reconnection ---------------------------------------------------------------------
    def resend(self, next_index: int | None) -> list[pb.ScoreRequest]:
        """Requests after a reconnect: a replay (fresh session) then every unanswered frame."""
        out = []
        if next_index is None:  # the session was lost: rebuild it from history
            for sent, _ in self.history:
                if sent.index not in self.pending:
                    self.replaying.add(sent.index)
                    out.append(_request(sent))
        out += [_request(s) for s in self.pending.values()]
        return out

    @property
    def in_flight(self) -> int:
        return len(self.pending) + len(self.replaying)


def _check_size(text: str, limit: int | None, what: str, setting: str) -> None:
    """The server's limit, checked before sending (an over-long session id would not even
    fit in the request metadata)."""
    size = len(text.encode())
    if limit and size > limit:
        raise RewardServerError(
            grpc.StatusCode.INVALID_ARGUMENT,
            f"{what} is {size} bytes; the server takes at most {limit} ({setting})",
        )


def _request(sent: _Sent) -> pb.ScoreRequest:
    return pb.ScoreRequest(
        frame=pb.Frame(index=sent.index, timestamp=sent.timestamp, image=sent.image)
    )


def episode_requests(
    frames, task: str, fps: float | None, timestamps, normalized: bool, encoding: ImageEncoding
):
    """The ScoreEpisode request stream: a header, then every frame (lazily encoded)."""
    ts = list(timestamps) if timestamps is not None else None
    yield pb.ScoreEpisodeRequest(
        header=pb.EpisodeHeader(task=task, fps=fps or 0.0, return_normalized=normalized)
    )
    for i, f in enumerate(frames):
        fr = pb.Frame(index=i, image=to_proto(f, encoding))
        if ts is not None:
            fr.timestamp = ts[i]
        yield pb.ScoreEpisodeRequest(frame=fr)
