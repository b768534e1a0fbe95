"""One frame through the server: receive, check, decode, score on the scheduler, answer.

Used by both RPCs: Score (`score`: with the per-session resend cache) and ScoreEpisode
(`prepare`, `submit`, then `finish`). A bad frame is answered with a FrameError naming what
was wrong and what to send instead; it never changes its session (the scheduler commits a
frame's placement only once its latent exists), and never touches another session.
"""

from __future__ import annotations

import asyncio
import time
from concurrent.futures import Future
from dataclasses import dataclass

import grpc
import numpy as np

from dream2reward.foundations.errors import InputError
from dream2reward.model.engine import Engine
from dream2reward.serving.codec import FrameRejected, decode_image, decodes_cheaply, fingerprint
from dream2reward.serving.errors import ServingError
from dream2reward.serving.limits import RequestLimits
from dream2reward.serving.metrics import ServerMetrics
from dream2reward.serving.reporting import ErrorReporter
from dream2reward.serving.scheduler import FrameOutcome, Scheduler
from dream2reward.serving.session_store import Session
from dream2reward_client.proto import pb

Code = pb.FrameError.Code
NAN = float("nan")


@dataclass(frozen=True, eq=False)
class DecodedFrame:
    """A frame that passed its checks: what the scheduler needs, and when it got this far."""

    timestamp: float  # seconds (given, or index / stream fps)
    pixels: np.ndarray  # (H, W, 3) uint8
    received: float  # perf_counter when the frame arrived
    decoded: float  # ... when its pixels were ready


class FrameScorer:
    def __init__(
        self,
        engine: Engine,
        scheduler: Scheduler,
        limits: RequestLimits,
        metrics: ServerMetrics,
        report: ErrorReporter,
    ):
        self.engine, self.scheduler, self.limits = engine, scheduler, limits
        self.metrics, self.report = metrics, report

    async def score(self, session: Session, frame: pb.Frame) -> pb.FrameScore:
        """A Score stream's frame. A resend of an answered or in-flight index (after a
        reconnect) gets the same answer; a different image under that index gets
        INDEX_CONFLICT."""
        session.last_seen = time.monotonic()
        fp = fingerprint(frame.image)
        seen = session.results.get(frame.index) or session.inflight.get(frame.index)
        if seen is None:
            # a task of its own: if this stream is cancelled mid-frame (a dropped connection),
            # the frame still completes and is cached, so a resend gets the same answer
            task = asyncio.ensure_future(self._process(session, frame, fp))
            session.inflight[frame.index] = (fp, task)
            task.add_done_callback(lambda _t, i=frame.index: session.inflight.pop(i, None))
            return await asyncio.shield(task)
        if seen[0] != fp:
            return self.reject(
                session,
                frame.index,
                Code.INDEX_CONFLICT,
                f"frame index {frame.index} was already sent with a different image; send "
                "each new frame under the next index (a resend must repeat the same image)",
                time.perf_counter(),
            )
        answer = seen[1]
        return answer if isinstance(answer, pb.FrameScore) else await asyncio.shield(answer)

    async def _process(self, session: Session, frame: pb.Frame, fp: int) -> pb.FrameScore:
        ready = await self.prepare(session, frame.index, frame)
        if isinstance(ready, pb.FrameScore):
            return ready
        future = self.scheduler.submit(session, ready.pixels, ready.timestamp)
        score = await self.finish(session, frame.index, future, ready.received, ready.decoded)
        if not score.HasField("error"):
            session.remember(frame.index, fp, score)
        return score

    async def prepare(
        self, session: Session, index: int, frame: pb.Frame
    ) -> DecodedFrame | pb.FrameScore:
        """The frame checked and decoded, ready to submit, or its rejection."""
        received = time.perf_counter()
        if index < session.next_index:
            return self.reject(
                session,
                index,
                Code.OUT_OF_ORDER,
                f"frame index {index} is not after the last one "
                f"({session.next_index - 1}); indices must increase",
                received,
            )
        if self.scheduler.depth >= self.limits.settings.max_pending_frames:
            raise ServingError(
                grpc.StatusCode.RESOURCE_EXHAUSTED,
                f"{self.scheduler.depth} frames are queued (limit max_pending_frames="
                f"{self.limits.settings.max_pending_frames}); slow down and resume",
            )
        try:
            ts = self.limits.frame_time(frame, index, session.fps)
            pixels = await self.decode(frame.image)
        except FrameRejected as e:
            return self.reject(session, index, e.code, e.message, received)
        decoded = time.perf_counter()
        self.metrics.stage_latency.labels("decode").observe(decoded - received)
        return DecodedFrame(ts, pixels, received, decoded)

    async def finish(
        self, session: Session, index: int, future: Future, received: float, decoded: float
    ) -> pb.FrameScore:
        out: FrameOutcome = await asyncio.wrap_future(future)
        if out.error is not None:
            return self._failed(session, index, out.error, received)
        session.next_index = index + 1
        return self._frame_score(session, index, out, received, decoded)

    def _failed(self, session: Session, index: int, e: Exception, received: float):
        if isinstance(e, InputError):  # the grid clock refused its timestamp
            r = self.limits.grid_rejection(e)
            return self.reject(session, index, r.code, r.message, received)
        ref = self.report.internal(e, session.id, f"frame {index}", frame=True)
        return self.reject(
            session,
            index,
            Code.INTERNAL,
            f"the server failed on this frame ({type(e).__name__}, logged as ref={ref}); "
            "other sessions are unaffected: send the next frame, or resend this one",
            received,
            counted=True,
        )

    def _frame_score(
        self, session: Session, index: int, out: FrameOutcome, received: float, decoded: float
    ) -> pb.FrameScore:
        m = self.metrics
        total = time.perf_counter() - received
        m.frame_latency.observe(total)
        if out.ready:
            m.frames.labels("scored").inc()
            m.reward.labels(session.label).observe(out.raw)
            fam = getattr(self.engine, "familiarity", None)
            if fam is not None and out.familiarity < fam.threshold:
                m.unfamiliar.labels(session.label).inc()
        else:
            m.frames.labels("off_grid" if out.grid_step < 0 else "warmup").inc()
        normalized = NAN
        if out.ready and session.normalized:
            normalized = float(self.engine.calibration.apply(session.task, np.array([out.raw]))[0])
        return pb.FrameScore(
            index=index,
            ready=out.ready,
            raw=out.raw,
            angular=out.angular,
            magnitude=out.magnitude,
            log_ratio=out.log_ratio,
            normalized=normalized,
            grid_step=out.grid_step,
            progress=out.progress,
            familiarity=out.familiarity,
            timing=pb.Timing(
                queue_ms=out.queue_ms,
                decode_ms=(decoded - received) * 1e3,
                compute_ms=out.compute_ms,
                total_ms=total * 1e3,
            ),
        )

    def reject(
        self,
        session: Session,
        index: int,
        code: int,
        message: str,
        received: float,
        counted: bool = False,
    ) -> pb.FrameScore:
        self.metrics.frames.labels("rejected").inc()
        if not counted:
            self.report.frame(Code.Name(code), f"frame {index}: {message}", session.id)
        return pb.FrameScore(
            index=index,
            ready=False,
            raw=NAN,
            angular=NAN,
            magnitude=NAN,
            log_ratio=NAN,
            normalized=NAN,
            grid_step=-1,
            progress=NAN,
            familiarity=NAN,
            error=pb.FrameError(code=code, message=message),
            timing=pb.Timing(total_ms=(time.perf_counter() - received) * 1e3),
        )

    async def decode(self, image: pb.Image) -> np.ndarray:
        """Pixels of a frame (FrameRejected if invalid); off the event loop unless cheap."""
        s = self.limits.settings
        if decodes_cheaply(image):
            return decode_image(image, s.max_frame_bytes, s.max_pixels)
        return await asyncio.to_thread(decode_image, image, s.max_frame_bytes, s.max_pixels)
