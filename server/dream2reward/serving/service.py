"""The gRPC servicer: Score (bidirectional stream), ScoreEpisode, GetModelInfo.

Transport only: sessions and their ownership, turning outcomes into messages and errors into
statuses. Each frame goes through serving.frames; all model work through the Scheduler
(serving.scheduler); every limit a client could exceed is checked by serving.limits; every
error is counted and logged with its session id by serving.reporting.
"""

from __future__ import annotations

import asyncio
import contextlib
import uuid

import grpc

from dream2reward.model.episode_state import EpisodeState
from dream2reward.model.reward_model import RewardModel
from dream2reward.serving.episode_request import score_episode
from dream2reward.serving.errors import ServingError, is_typed, status_for
from dream2reward.serving.frames import FrameScorer
from dream2reward.serving.goals import GoalEmbedder
from dream2reward.serving.limits import RequestLimits
from dream2reward.serving.metrics import ServerMetrics
from dream2reward.serving.model_info import model_info
from dream2reward.serving.reporting import ErrorReporter
from dream2reward.serving.scheduler import Scheduler
from dream2reward.serving.session_store import Session, SessionStore, client_key
from dream2reward.serving.settings import ServerSettings
from dream2reward_client.proto import pb, pb_grpc


async def _close(requests) -> None:
    """Finish gRPC's request iterator: left suspended, it holds its last message (up to
    max_message_bytes) for as long as the server runs (grpcio 1.86)."""
    with contextlib.suppress(Exception):
        await requests.aclose()


class RewardServicer(pb_grpc.RewardServiceServicer):
    def __init__(
        self,
        model: RewardModel,
        scheduler: Scheduler,
        store: SessionStore,
        settings: ServerSettings,
        metrics: ServerMetrics,
        report: ErrorReporter,
        server_id: str,
    ):
        self.engine, self.scheduler, self.store = model.engine, scheduler, store
        self.settings, self.metrics, self.report = settings, metrics, report
        self.limits = RequestLimits(settings, self.engine.config.fps)
        self.goals = GoalEmbedder(self.engine, settings.max_pending_tasks)
        self.frames = FrameScorer(self.engine, scheduler, self.limits, metrics, report)
        self.shutting_down = asyncio.Event()
        self.streams = 0  # Score streams open (event loop only)
        self.ready = asyncio.Event()  # set with health SERVING: no reward is served before
        self.info = model_info(model, settings, server_id)

    # -- GetModelInfo ---------------------------------------------------------------------
    async def GetModelInfo(self, request, context):
        return self.info

    # -- Score ----------------------------------------------------------------------------
    async def Score(self, request_iterator, context):
        requests = request_iterator.__aiter__()
        session: Session | None = None
        first = req = None
        owner, sid, counted, lost = 0, None, False, None
        stop = asyncio.ensure_future(self.shutting_down.wait())  # one waiter per stream
        try:
            self._check_ready()
            if self.streams >= self.settings.max_streams:
                raise ServingError(
                    grpc.StatusCode.RESOURCE_EXHAUSTED,
                    f"{self.streams} Score streams are open (max_streams="
                    f"{self.settings.max_streams}); retry with backoff (the dream2reward client "
                    "does), or use another replica",
                )
            self.streams, counted = self.streams + 1, True
            first = await self._next(requests, stop, self.settings.start_timeout_s)
            if first is None:
                return
            sid = first.start.session_id or None
            session, resumed = await self._open(first, self._client(context))
            sid = session.id
            owner = await self.store.attach(session, first.start.owner_token)
            lost = asyncio.ensure_future(session.gone.wait())  # evicted while this stream idles
            yield pb.ScoreResponse(started=self._started(session, resumed))
            while True:
                req = await self._next(requests, stop, lost=lost)
                if req is None:
                    return  # client went away: the session stays for resume until its TTL
                kind = req.WhichOneof("kind")
                if kind == "end":
                    self.store.close(session, "ended")
                    return
                if kind == "start":
                    raise ServingError(
                        grpc.StatusCode.FAILED_PRECONDITION,
                        "an episode is already open on this stream; send "
                        "EpisodeEnd first or open a new stream",
                    )
                if kind is None:
                    raise ServingError(
                        grpc.StatusCode.INVALID_ARGUMENT,
                        "empty ScoreRequest; set start, frame or end",
                    )
                self._check_owner(session, owner)
                yield pb.ScoreResponse(score=await self.frames.score(session, req.frame))
        except Exception as e:  # never a traceback over the wire (cancellation passes)
            status = self._status(e, sid, "Score")
        else:
            return
        finally:
            stop.cancel()
            if lost is not None:
                lost.cancel()
            self.streams -= counted
            if session is not None and owner:
                self.store.detach(session, owner)
            await _close(requests)
        # aborted outside the except block and without the requests: the abort's traceback
        # keeps this frame alive until a garbage collection, and a chained exception's
        # traceback and a request (a 12 MB task text, say) with it
        first = req = None
        await context.abort(*status)

    def _status(self, e: Exception, sid: str | None, where: str) -> tuple[grpc.StatusCode, str]:
        """The status a call ends with, counted and logged."""
        if is_typed(e):
            code, msg = status_for(e)
            self.report.rpc(code.name, msg, sid)
            return code, msg
        return status_for(e, self.report.internal(e, sid, where))

    async def _next(
        self,
        requests,
        stop: asyncio.Future,
        timeout: float | None = None,
        lost: asyncio.Future | None = None,
    ):
        """The next request, or None when the client is done; ends the call on shutdown
        (`stop`: the stream's waiter on the shutdown event), when its session is closed under
        it (`lost`: evicted after its TTL) and after `timeout` seconds."""
        nxt = asyncio.ensure_future(requests.__anext__())
        # a call cancelled during the wait (the client vanished) leaves `nxt` to end on its
        # own, with StopAsyncIteration: retrieve it then, so it is not logged as an error
        nxt.add_done_callback(_retrieve)
        waits = {nxt, stop} if lost is None else {nxt, stop, lost}
        done, _ = await asyncio.wait(waits, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
        if nxt not in done:
            nxt.cancel()
            if lost is not None and lost in done:
                raise ServingError(
                    grpc.StatusCode.NOT_FOUND,
                    f"this stream's session was evicted after session_ttl_s="
                    f"{self.settings.session_ttl_s:g}s without a frame; open it again and "
                    "replay its recent frames (the dream2reward client does this itself)",
                )
            if stop in done:
                raise ServingError(
                    grpc.StatusCode.UNAVAILABLE,
                    "server is shutting down; reconnect and resume this session "
                    "(the client library replays it onto another server)",
                )
            raise ServingError(
                grpc.StatusCode.DEADLINE_EXCEEDED,
                f"no EpisodeStart within start_timeout_s={timeout:g}s of opening the "
                "stream; send it as the first message",
            )
        try:
            return nxt.result()
        except StopAsyncIteration:
            return None

    def _check_ready(self) -> None:
        if self.shutting_down.is_set():  # the drain: health says NOT_SERVING, the port is open
            raise ServingError(
                grpc.StatusCode.UNAVAILABLE, "server is shutting down; retry on another replica"
            )
        if not self.ready.is_set():
            raise ServingError(
                grpc.StatusCode.UNAVAILABLE,
                "the server is warming up (its health says NOT_SERVING until it is ready); "
                "retry shortly (the dream2reward client does)",
            )

    @staticmethod
    def _client(context) -> str:
        return client_key(context.invocation_metadata(), context.peer() or "")

    async def _open(self, req: pb.ScoreRequest, client: str = "") -> tuple[Session, bool]:
        if req.WhichOneof("kind") != "start":
            raise ServingError(
                grpc.StatusCode.FAILED_PRECONDITION,
                "the first message of a Score stream must be an EpisodeStart "
                "(task, optional session_id and fps); frames came before it",
            )
        start, lim = req.start, self.limits
        if self.shutting_down.is_set():
            raise ServingError(
                grpc.StatusCode.UNAVAILABLE, "server is shutting down; retry on another replica"
            )
        sid = lim.session_id(start.session_id)
        if start.resume:
            if not sid:
                raise ServingError(
                    grpc.StatusCode.INVALID_ARGUMENT, "resume=true needs the session_id to resume"
                )
            return self.store.resume(sid), True
        task, fps, origin = lim.task(start.task), lim.stream_fps(start.fps), lim.origin(start)
        self.store.check_new(sid, client)  # before the embedding, which may wait
        s = await self.new_session(
            sid or uuid.uuid4().hex, task, fps, start.return_normalized, origin
        )
        s.client = client
        return self.store.add(s), False

    async def new_session(
        self, sid: str, task: str, fps: float, normalized: bool, origin: float | None = None
    ) -> Session:
        """A new session (not yet in the store): the task embedded off the event loop."""
        goal = await self.goals.embed(task)
        state = EpisodeState(
            self.engine.config,
            goal,
            self.limits.max_gap_steps,
            origin,
            progress_history=self.engine.progress_history,
        )
        return Session(sid, task, fps, normalized, state, self.metrics.task_label(task))

    def _started(self, session: Session, resumed: bool) -> pb.SessionStarted:
        position = session.position  # published by the scheduler: never read the state here
        out = pb.SessionStarted(
            session_id=session.id,
            resumed=resumed,
            next_index=session.next_index,
            last_grid_step=position.last_step,
            server_id=self.info.server_id,
            normalized_pooled=session.normalized
            and self.engine.calibration.pooled_for(session.task),
        )
        if position.origin is not None:
            out.origin_timestamp = position.origin
        return out

    def _check_owner(self, session: Session, owner: int) -> None:
        if session.closed:
            raise self.store.missing(session.id)
        if session.owner != owner:
            raise ServingError(
                grpc.StatusCode.ABORTED,
                f"session {session.id!r} was taken over by a newer stream of its client; "
                "this stream is closed",
            )

    # -- ScoreEpisode ---------------------------------------------------------------------
    async def ScoreEpisode(self, request_iterator, context):
        requests = request_iterator.__aiter__()
        try:
            self._check_ready()
            return await score_episode(requests, self.frames, self.limits, self.new_session)
        except Exception as e:
            status = self._status(e, None, "ScoreEpisode")
        finally:
            await _close(requests)
        await context.abort(*status)  # outside the except block, as in Score


def _retrieve(task: asyncio.Future) -> None:
    if not task.cancelled():
        task.exception()
