"""The gRPC servicer: Score (bidirectional stream), ScoreEpisode, GetModelInfo.

Transport only: decoding and validation, sessions, turning outcomes into messages and
errors into statuses. All model work goes through the ModelWorker.
"""

from __future__ import annotations

import asyncio
import math
import time

import grpc
import numpy as np

from dream2reward.model.episode_state import EpisodeState
from dream2reward.model.reward_model import RewardModel
from dream2reward.serving.codec import FrameRejected, decode_image, decodes_cheaply
from dream2reward.serving.episode_request import episode_response, read_episode
from dream2reward.serving.errors import ServingError, status_for
from dream2reward.serving.model_info import model_info
from dream2reward.serving.model_worker import CallJob, FrameJob, FrameOutcome, ModelWorker
from dream2reward.serving.session_store import Session, SessionStore
from dream2reward.serving.settings import ServerSettings
from dream2reward_client._proto.dream2reward.v1 import reward_pb2 as pb
from dream2reward_client._proto.dream2reward.v1 import reward_pb2_grpc as pb_grpc

Code = pb.FrameError.Code
NAN = float("nan")


class RewardServicer(pb_grpc.RewardServiceServicer):
    def __init__(
        self,
        model: RewardModel,
        worker: ModelWorker,
        store: SessionStore,
        settings: ServerSettings,
        metrics,
    ):
        self.model, self.worker, self.store = model, worker, store
        self.settings, self.metrics = settings, metrics
        self.shutting_down = asyncio.Event()
        self.info = model_info(model, settings)

    # -- GetModelInfo ---------------------------------------------------------------------
    async def GetModelInfo(self, request, context):
        return self.info

    # -- Score ----------------------------------------------------------------------------
    async def Score(self, request_iterator, context):
        requests = request_iterator.__aiter__()
        session: Session | None = None
        stop = asyncio.ensure_future(self.shutting_down.wait())  # one waiter per stream
        try:
            first = await self._next(requests, stop)
            if first is None:
                return
            session, resumed = self._open(first)
            owner = self.store.attach(session)
            yield pb.ScoreResponse(
                started=pb.SessionStarted(
                    session_id=session.id,
                    resumed=resumed,
                    next_index=session.next_index,
                    last_grid_step=session.state.last_step,
                )
            )
            while True:
                req = await self._next(requests, stop)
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
                yield pb.ScoreResponse(score=await self._score_frame(session, req.frame))
        except ServingError as e:
            self.metrics.errors.labels(e.code.name).inc()
            await context.abort(e.code, e.message)
        except Exception as e:  # never a traceback over the wire (cancellation passes)
            code, msg = status_for(e)
            self.metrics.errors.labels(code.name).inc()
            await context.abort(code, msg)
        finally:
            stop.cancel()

    async def _next(self, requests, stop: asyncio.Future):
        """The next request, or None when the client is done; ends the call on shutdown
        (`stop`: the stream's waiter on the shutdown event)."""
        nxt = asyncio.ensure_future(requests.__anext__())
        done, _ = await asyncio.wait({nxt, stop}, return_when=asyncio.FIRST_COMPLETED)
        if nxt not in done:
            nxt.cancel()
            raise ServingError(
                grpc.StatusCode.UNAVAILABLE,
                "server is shutting down; reconnect and resume this session "
                "(the client library replays it onto another server)",
            )
        try:
            return nxt.result()
        except StopAsyncIteration:
            return None

    def _open(self, req: pb.ScoreRequest) -> tuple[Session, bool]:
        if req.WhichOneof("kind") != "start":
            raise ServingError(
                grpc.StatusCode.FAILED_PRECONDITION,
                "the first message of a Score stream must be an EpisodeStart "
                "(task, optional session_id and fps); frames came before it",
            )
        start = req.start
        if self.shutting_down.is_set():
            raise ServingError(
                grpc.StatusCode.UNAVAILABLE, "server is shutting down; retry on another replica"
            )
        if start.resume:
            if not start.session_id:
                raise ServingError(
                    grpc.StatusCode.INVALID_ARGUMENT, "resume=true needs the session_id to resume"
                )
            return self.store.resume(start.session_id), True
        task = start.task.strip()
        if not task:
            raise ServingError(
                grpc.StatusCode.INVALID_ARGUMENT,
                "EpisodeStart.task is empty; send the goal text of the episode",
            )
        if start.fps < 0 or not math.isfinite(start.fps):
            raise ServingError(
                grpc.StatusCode.INVALID_ARGUMENT,
                f"EpisodeStart.fps must be a positive rate (or 0 for the model's "
                f"{self.model.config.fps:g} fps), got {start.fps}",
            )
        engine = self.model.engine

        def make_state() -> EpisodeState:
            st = EpisodeState(self.model.config, engine.goal(task))
            if start.HasField("origin_timestamp"):
                st.clock.t0 = start.origin_timestamp
            return st

        s = self.store.create(
            start.session_id,
            make_state,
            task,
            start.fps or self.model.config.fps,
            start.return_normalized,
        )
        return s, False

    def _check_owner(self, session: Session, owner: int) -> None:
        if session.closed:
            self.store.resume(session.id)  # raises NOT_FOUND with the expiry message
        if session.owner != owner:
            raise ServingError(
                grpc.StatusCode.ABORTED,
                f"session {session.id!r} was resumed by another stream; this stream is closed",
            )

    async def _score_frame(self, session: Session, frame: pb.Frame) -> pb.FrameScore:
        session.last_seen = time.monotonic()
        cached = session.results.get(frame.index)
        if cached is not None:
            return cached  # a resend after reconnect: same answer, no recomputation
        task = session.inflight.get(frame.index)
        if task is None:
            # a task of its own: if this stream is cancelled mid-frame (a dropped connection),
            # the frame still completes and is cached, so a resend gets the same answer
            task = asyncio.ensure_future(self._process_frame(session, frame))
            session.inflight[frame.index] = task
            task.add_done_callback(lambda _t, i=frame.index: session.inflight.pop(i, None))
        return await asyncio.shield(task)

    async def _process_frame(self, session: Session, frame: pb.Frame) -> pb.FrameScore:
        received = time.perf_counter()
        if frame.index < session.next_index:
            return self._reject(
                frame.index,
                Code.OUT_OF_ORDER,
                f"frame index {frame.index} is not after the last one "
                f"({session.next_index - 1}); indices must increase",
                received,
            )
        if self.worker.depth >= self.settings.max_pending_frames:
            raise ServingError(
                grpc.StatusCode.RESOURCE_EXHAUSTED,
                f"{self.worker.depth} frames are queued (limit "
                f"{self.settings.max_pending_frames}); slow down and resume",
            )
        ts = frame.timestamp if frame.HasField("timestamp") else frame.index / session.fps
        if not math.isfinite(ts):
            return self._reject(frame.index, Code.OUT_OF_ORDER, "timestamp is not finite", received)
        try:
            pixels = await self._decode(frame.image)
        except FrameRejected as e:
            return self._reject(frame.index, e.code, e.message, received)
        decoded = time.perf_counter()
        self.metrics.stage_latency.labels("decode").observe(decoded - received)
        job = FrameJob(session, pixels, ts, received)
        out: FrameOutcome = await asyncio.wrap_future(self.worker.submit(job))
        if out.error:
            return self._reject(frame.index, Code.OUT_OF_ORDER, out.error, received)
        session.next_index = frame.index + 1
        score = self._frame_score(session, frame.index, out, received, decoded)
        session.remember(frame.index, score)
        return score

    def _frame_score(
        self, session: Session, index: int, out: FrameOutcome, received: float, decoded: float
    ) -> pb.FrameScore:
        m = self.metrics
        total = time.perf_counter() - received
        m.frame_latency.observe(total)
        if out.ready:
            m.frames.labels("scored").inc()
            m.reward.labels(m.task_label(session.task)).observe(out.raw)
        else:
            m.frames.labels("off_grid" if out.grid_step < 0 else "warmup").inc()
        normalized = NAN
        if out.ready and session.normalized:
            normalized = float(
                self.model.engine.calibration.apply(session.task, np.array([out.raw]))[0]
            )
        return pb.FrameScore(
            index=index,
            ready=out.ready,
            raw=out.raw,
            angular=out.angular,
            magnitude=out.magnitude,
            log_ratio=out.log_ratio,
            normalized=normalized,
            grid_step=out.grid_step,
            timing=pb.Timing(
                queue_ms=out.queue_ms,
                decode_ms=(decoded - received) * 1e3,
                compute_ms=out.compute_ms,
                total_ms=total * 1e3,
            ),
        )

    def _reject(self, index: int, code: int, message: str, received: float) -> pb.FrameScore:
        self.metrics.frames.labels("rejected").inc()
        self.metrics.errors.labels(Code.Name(code)).inc()
        return pb.FrameScore(
            index=index,
            ready=False,
            raw=NAN,
            angular=NAN,
            magnitude=NAN,
            log_ratio=NAN,
            normalized=NAN,
            grid_step=-1,
            error=pb.FrameError(code=code, message=message),
            timing=pb.Timing(total_ms=(time.perf_counter() - received) * 1e3),
        )

    # -- ScoreEpisode ---------------------------------------------------------------------
    async def ScoreEpisode(self, request_iterator, context):
        try:
            ep, normalized = await read_episode(request_iterator, self.settings, self._decode)
            scores = await asyncio.wrap_future(
                self.worker.submit(
                    CallJob(
                        lambda: self.model.score_episodes([ep], self.settings.max_batch_size)[0]
                    )
                )
            )
            return episode_response(scores, normalized)
        except Exception as e:
            code, msg = status_for(e)
            self.metrics.errors.labels(code.name).inc()
            await context.abort(code, msg)

    async def _decode(self, image: pb.Image) -> np.ndarray:
        """Pixels of a frame (FrameRejected if invalid); off the event loop unless cheap."""
        limits = (self.settings.max_frame_bytes, self.settings.max_pixels)
        if decodes_cheaply(image):
            return decode_image(image, *limits)
        return await asyncio.to_thread(decode_image, image, *limits)
