"""Sessions keyed by session id: the per-episode state, its owner stream, idle-TTL eviction.

One owner frees a session: `close` (EpisodeEnd or eviction) is the only path that removes
it, and it runs on the event loop.

One owner uses a session: a stream attaches to it (opening or resuming) and detaches when it
ends. While it is attached, another stream may take it over only by showing the owner's
token (`EpisodeStart.owner_token`: the same client stream reconnecting, whose old connection
the server has not seen drop yet); any other stream waits up to TAKEOVER_WAIT_S for the
owner to detach (a connection that has just dropped) and is then refused with ALREADY_EXISTS,
so two clients can never interleave frames of one episode. The stream taken over, if still
alive, sees the change and ends with ABORTED. A detached session is resumed only with the
token of the stream that last owned it (PERMISSION_DENIED otherwise): its id alone, which
travels in the `x-session-id` header and is often readable, is not enough. A session opened
without a token (a hand-written client) may be resumed by anyone, as before.

Evicted ids are remembered for a while so a late client is told "expired, resume by
replaying" rather than "unknown".

Fair share: each session records the client that opened it (`client_key`: its bearer token,
or its network address without one), and one client holds at most `per_client` sessions. When
the table is full, the session idle longest among those no stream is attached to is evicted
for the new one (its client, on resuming, is told it expired and replays, as after the TTL);
only a table of attached sessions refuses a new one. So a flood of sessions from one client
can neither fill the table past its share nor keep others out with sessions it left idle.

Threads: a Session is made and used on the event loop, except its `state`, which belongs to
the scheduler thread once a frame of the session has been submitted (serving.scheduler);
the scheduler publishes where the episode stands as `position`, which the event loop reads.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass, field

import grpc

from dream2reward.model.episode_state import EpisodeState
from dream2reward.model.grid import GridPosition
from dream2reward.serving.errors import ServingError
from dream2reward.serving.metrics import ServerMetrics
from dream2reward_client.proto import pb

# how long a stream that wants an attached session waits for its owner to detach
TAKEOVER_WAIT_S = 1.0


@dataclass(eq=False)
class Session:
    """One episode of one client: its model state and what the transport keeps for it."""

    id: str
    task: str
    fps: float  # stream rate for frames without timestamps
    normalized: bool
    state: EpisodeState  # the scheduler thread's once a frame is submitted
    label: str = "other"  # the task's label on the reward histogram (bounded cardinality)
    # the last claimed grid step and origin, published by the scheduler after each frame
    position: GridPosition = field(init=False)
    last_seen: float = field(default_factory=time.monotonic)
    next_index: int = 0
    owner: int = 0  # the attached stream, 0 when none
    owner_token: str = ""
    # (image fingerprint, response) by frame index, so a resend after a reconnect gets the
    # same answer and a different image under a used index is told so.
    results: OrderedDict[int, tuple[int, pb.FrameScore]] = field(default_factory=OrderedDict)
    # (image fingerprint, task) of frames being processed, by index: a resend waits for it.
    inflight: dict[int, tuple[int, asyncio.Task]] = field(default_factory=dict)
    closed: bool = False
    released: asyncio.Event = field(default_factory=asyncio.Event)  # set when detached
    client: str = ""  # who opened it (`client_key`), for the per-client share
    gone: asyncio.Event = field(default_factory=asyncio.Event)  # set when closed (any reason)

    def __post_init__(self) -> None:
        self.position = self.state.clock.position

    def remember(
        self, index: int, fingerprint: int, response: pb.FrameScore, keep: int = 64
    ) -> None:
        self.results[index] = (fingerprint, response)
        while len(self.results) > keep:
            self.results.popitem(last=False)


class SessionStore:
    def __init__(
        self,
        max_sessions: int,
        ttl_s: float,
        metrics: ServerMetrics,
        remember_expired: int = 10000,
        per_client: int | None = None,
    ):
        self.max_sessions, self.ttl_s, self.metrics = max_sessions, ttl_s, metrics
        self.per_client = per_client or max_sessions
        self.held: Counter[str] = Counter()  # sessions by client
        self.sessions: dict[str, Session] = {}
        self.expired: OrderedDict[str, float] = OrderedDict()
        self._remember = remember_expired
        self._owners = 0
        metrics.max_sessions.set(max_sessions)

    def check_new(self, session_id: str, client: str = "") -> None:
        """Raise unless a new session under this id (or a fresh one) could be added now."""
        if session_id in self.sessions:
            raise ServingError(
                grpc.StatusCode.ALREADY_EXISTS,
                f"session {session_id!r} is open; send resume=true to continue "
                "it, or use a new session id (or none) for a new episode",
            )
        if self.held[client] >= self.per_client:
            raise ServingError(
                grpc.StatusCode.RESOURCE_EXHAUSTED,
                f"this client holds {self.held[client]} sessions, its share "
                f"(max_sessions_per_client={self.per_client}); end finished episodes with "
                "EpisodeEnd, or retry later",
            )
        if len(self.sessions) >= self.max_sessions and self._idlest_detached() is None:
            raise ServingError(
                grpc.StatusCode.RESOURCE_EXHAUSTED,
                f"server holds {self.max_sessions} sessions, each with a stream attached (its "
                "limit, max_sessions); end finished episodes with EpisodeEnd, or retry later",
            )

    def _idlest_detached(self) -> Session | None:
        return min(
            (s for s in self.sessions.values() if not s.owner),
            key=lambda s: s.last_seen,
            default=None,
        )

    def add(self, s: Session) -> Session:
        self.check_new(s.id, s.client)
        if len(self.sessions) >= self.max_sessions:  # room for it: the idlest detached one
            self.close(self._idlest_detached(), "evicted")
        self.sessions[s.id] = s
        self.held[s.client] += 1
        self.expired.pop(s.id, None)
        self.metrics.active_sessions.set(len(self.sessions))
        return s

    def resume(self, session_id: str) -> Session:
        s = self.sessions.get(session_id)
        if s is None:
            raise self.missing(session_id)
        s.last_seen = time.monotonic()
        return s

    def missing(self, session_id: str) -> ServingError:
        """NOT_FOUND for a session this store does not hold (expired, ended or unknown)."""
        why = (
            f"expired after {self.ttl_s:g}s idle"
            if session_id in self.expired
            else "unknown on this server (or ended)"
        )
        return ServingError(
            grpc.StatusCode.NOT_FOUND,
            f"session {session_id!r} is {why}; open it again with "
            "resume=false and origin_timestamp, then replay its last (H-1)*s+h+1 grid "
            "frames (GetModelInfo: history H, history_stride s, horizon h; the dream2reward "
            "client does this automatically)",
        )

    async def attach(self, s: Session, token: str) -> int:
        """Make the calling stream the session's owner; returns its owner id."""
        deadline = time.monotonic() + TAKEOVER_WAIT_S
        while s.owner and not (token and hmac.compare_digest(token, s.owner_token)):
            left = deadline - time.monotonic()
            if left <= 0:
                raise ServingError(
                    grpc.StatusCode.ALREADY_EXISTS,
                    f"session {s.id!r} is attached to another client's stream (a session "
                    "has one owner at a time); use another session id, or resume this one "
                    "after that stream has ended",
                )
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(s.released.wait(), left)
        if s.closed:  # ended or evicted while we waited
            raise self.missing(s.id)
        if s.owner_token and not (token and hmac.compare_digest(token, s.owner_token)):
            raise ServingError(
                grpc.StatusCode.PERMISSION_DENIED,
                f"session {s.id!r} belongs to the stream that opened it; resume it with that "
                "stream's EpisodeStart.owner_token (the dream2reward client sends its own), "
                "or open a new session (another session id, or none)",
            )
        self._owners += 1
        s.owner, s.owner_token = self._owners, token
        s.released.clear()
        return s.owner

    def detach(self, s: Session, owner: int) -> None:
        if s.owner == owner:
            s.owner = 0
            s.released.set()

    def close(self, s: Session, reason: str) -> None:
        if self.sessions.get(s.id) is s:
            del self.sessions[s.id]
            self.held[s.client] -= 1
            if not self.held[s.client]:
                del self.held[s.client]
            s.closed = True
            s.gone.set()  # a stream still attached to it is told now, not at its next message
            self.metrics.sessions_closed.labels(reason).inc()
            self.metrics.active_sessions.set(len(self.sessions))
            if reason in ("ttl", "evicted"):
                self.expired[s.id] = time.monotonic()
                while len(self.expired) > self._remember:
                    self.expired.popitem(last=False)

    def reap(self, now: float | None = None) -> int:
        now = time.monotonic() if now is None else now
        idle = [s for s in self.sessions.values() if now - s.last_seen > self.ttl_s]
        for s in idle:
            self.close(s, "ttl")
        return len(idle)


def client_key(metadata: tuple, peer: str) -> str:
    """Who a call comes from, for the per-client share: its bearer token (hashed), else its
    network address without the port (`ipv4:127.0.0.1`, `ipv6:[::1]`)."""
    for key, value in metadata or ():
        if key == "authorization" and value:
            return "token:" + hashlib.sha256(str(value).encode()).hexdigest()[:16]
    host, sep, port = peer.rpartition(":")
    return host if sep and port.isdigit() else peer
