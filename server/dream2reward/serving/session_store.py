"""Sessions keyed by session id: the per-episode state, its owner stream, idle-TTL eviction.

One owner frees a session: `close` (EpisodeEnd or eviction) is the only path that removes
it, and it runs on the event loop. A stream that reattaches to a session (resume) becomes
its owner; the previous stream, if still alive, sees the change and ends with ABORTED.
Evicted ids are remembered for a while so a late client is told "expired, resume by
replaying" rather than "unknown".
"""

from __future__ import annotations

import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass, field

import grpc

from dream2reward.model.episode_state import EpisodeState
from dream2reward.serving.errors import ServingError


@dataclass(eq=False)
class Session:
    id: str
    task: str
    fps: float  # stream rate for frames without timestamps
    normalized: bool
    state: EpisodeState
    last_seen: float = field(default_factory=time.monotonic)
    next_index: int = 0
    owner: int = 0
    # Responses by frame index, so a client that resends after a reconnect gets the same answer.
    results: OrderedDict = field(default_factory=OrderedDict)
    # Frames being processed, by index: a resend of one of them waits for the same answer.
    inflight: dict = field(default_factory=dict)
    closed: bool = False

    def remember(self, index: int, response: object, keep: int = 64) -> None:
        self.results[index] = response
        while len(self.results) > keep:
            self.results.popitem(last=False)


class SessionStore:
    def __init__(self, max_sessions: int, ttl_s: float, metrics, remember_expired: int = 10000):
        self.max_sessions, self.ttl_s, self.metrics = max_sessions, ttl_s, metrics
        self.sessions: dict[str, Session] = {}
        self.expired: OrderedDict[str, float] = OrderedDict()
        self._remember = remember_expired
        self._owners = 0
        metrics.max_sessions.set(max_sessions)

    def create(
        self, session_id: str, make_state, task: str, fps: float, normalized: bool
    ) -> Session:
        if session_id in self.sessions:
            raise ServingError(
                grpc.StatusCode.ALREADY_EXISTS,
                f"session {session_id!r} is open; send resume=true to continue "
                "it, or use a new session id (or none) for a new episode",
            )
        if len(self.sessions) >= self.max_sessions:
            raise ServingError(
                grpc.StatusCode.RESOURCE_EXHAUSTED,
                f"server holds {self.max_sessions} sessions (its limit); end "
                "finished episodes with EpisodeEnd, or retry later",
            )
        sid = session_id or uuid.uuid4().hex
        s = Session(sid, task, fps, normalized, make_state())
        self.sessions[sid] = s
        self.expired.pop(sid, None)
        self.metrics.active_sessions.set(len(self.sessions))
        return s

    def resume(self, session_id: str) -> Session:
        s = self.sessions.get(session_id)
        if s is None:
            when = self.expired.get(session_id)
            why = (
                f"expired after {self.ttl_s:g}s idle"
                if when is not None
                else "unknown on this server"
            )
            raise ServingError(
                grpc.StatusCode.NOT_FOUND,
                f"session {session_id!r} is {why}; open it again with "
                "resume=false and origin_timestamp, then replay its last H+h grid "
                "frames (the dream2reward client does this automatically)",
            )
        s.last_seen = time.monotonic()
        return s

    def attach(self, s: Session) -> int:
        self._owners += 1
        s.owner = self._owners
        return s.owner

    def close(self, s: Session, reason: str) -> None:
        if self.sessions.get(s.id) is s:
            del self.sessions[s.id]
            s.closed = True
            self.metrics.evictions.labels(reason).inc()
            self.metrics.active_sessions.set(len(self.sessions))
            if reason == "ttl":
                self.expired[s.id] = time.monotonic()
                while len(self.expired) > self._remember:
                    self.expired.popitem(last=False)

    def reap(self, now: float | None = None) -> int:
        now = time.monotonic() if now is None else now
        idle = [s for s in self.sessions.values() if now - s.last_seen > self.ttl_s]
        for s in idle:
            self.close(s, "ttl")
        return len(idle)
