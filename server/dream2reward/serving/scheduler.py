"""The scheduler: the one owner of every session's model state, and the lanes that run its work.

One frame, from `submit` to its answer:

1. `submit` (any thread; the event loop in the server) puts the frame in the scheduler's inbox.
2. The scheduler thread gathers waiting frames of all sessions into one batch (up to
   `max_batch_size`; it waits up to `max_queue_delay_ms` for batch-mates, and only while
   more sessions are active than frames in hand, so a lone stream never waits), places each
   on a provisional copy of its session's grid clock and sends the on-grid ones to the
   encoder lane as one `EncodeBatch`. One batch is encoded at a time.
3. The encoder lane encodes the batch; the latents come back to the inbox (`Encoded`).
4. The scheduler commits each placement, pushes the latent into the session's EpisodeState
   and decides, frame by frame: its prediction is there -> a `Readout` for the readout lane;
   it is being integrated -> the frame waits for it, and a prediction still queued as
   precompute becomes urgent (it no longer waits behind the precompute backlog); it is
   missing (the first steps of an
   episode, precompute off, a replayed session) -> an urgent `Prediction` for the field lane.
   With `precompute`, the contexts the new latents complete (targets whose frames have not
   arrived yet) go to the field lane too, behind every urgent one, once the batch's frames
   are answered (so an answer never waits behind a prediction for later). Precompute is
   shed while the field lane's backlog is `shed_backlog` items or more: those contexts are
   integrated when their frames arrive, so a saturated server does no work ahead of need.
5. The field lane integrates predictions, urgent first, several per call; they come back to
   the inbox (`Predicted`), where the scheduler keeps each in its session's state or hands
   it, with the frame waiting for it, to the readout lane.
6. The readout lane computes the reward terms and answers the frame's future.

Threading contract:

- Scheduler thread (`d2r-scheduler`): the only thread that reads or writes a session's
  `EpisodeState` once a frame of that session has been submitted, and the only one that
  touches the scheduler's own state (frames waiting, the batch being encoded, predictions
  in flight and the frames waiting for them). It runs no model code. No lock guards any of
  this: it is confined to one thread.
- `Session.position` (a frozen GridPosition): written by the scheduler thread after each
  commit; other threads read it, never the EpisodeState.
- Lanes `d2r-encoder`, `d2r-field`, `d2r-readout`: each runs one kind of work item and
  hands the result on (to the inbox; the readout lane answers the frames' futures, then tells
  the inbox their batch is answered, `Answered`, so its precompute may start). A work item
  is a frozen dataclass whose tensors nobody writes after it is made; a lane touches nothing
  but its items, the engine (safe from any thread) and the metrics.
- `submit`, `depth` and `busy_for`: any thread.

Tenant isolation: a failure while handling one frame is that frame's answer (an outcome with
`error`), never the batch's. A failing encoder batch, field call or readout is run again row
by row (rows do not depend on the call size, so the others get the same bits) and only the
failing rows fail. A session changes only after the step that can fail: a placement is
committed once the frame's latent exists, so a rejected frame leaves its session as it was;
the later frames of that session in the same batch go back to the front of the queue and
are placed again on the clock as committed, as if the failed frame had never been sent.

Every engine operation is batch-invariant, so rewards do not depend on the batching.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, InvalidStateError
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from dream2reward.model.engine import Engine
from dream2reward.model.episode_state import Context, Transition
from dream2reward.model.grid import GridClock, Placement
from dream2reward.serving.metrics import ServerMetrics
from dream2reward.serving.session_store import Session

log = logging.getLogger("dream2reward.serving")

# a session that sent a frame this recently is expected to send again (batching window)
ACTIVE_S = 1.0


# -- values that travel between threads ---------------------------------------------------
@dataclass(frozen=True)
class FrameOutcome:
    """A frame's answer."""

    grid_step: int  # -1 off the grid
    ready: bool
    raw: float = float("nan")
    angular: float = float("nan")
    magnitude: float = float("nan")
    log_ratio: float = float("nan")
    progress: float = float("nan")  # p_t of the progress head (NaN without one)
    familiarity: float = float("nan")  # φ_t (model.familiarity; NaN without one)
    # why the frame was not scored: an InputError from the grid clock (its timestamp), or
    # whatever failed while handling it; the session is unchanged by a frame with an error
    error: Exception | None = None
    queue_ms: float = 0.0
    compute_ms: float = 0.0


@dataclass(frozen=True, eq=False)
class FrameJob:
    """A submitted frame; `future` resolves to its FrameOutcome."""

    session: Session
    pixels: np.ndarray  # (H, W, 3) uint8
    timestamp: float
    submitted: float = field(default_factory=time.perf_counter)
    future: Future = field(default_factory=Future)


@dataclass(frozen=True, eq=False)
class Placed:
    """A frame of the batch in hand and where it landed on its session's provisional clock."""

    job: FrameJob
    placement: Placement


@dataclass(frozen=True, eq=False)
class EncodeBatch:
    """Work item (encoder lane): the latents of these on-grid frames, in one encoder batch."""

    jobs: tuple[FrameJob, ...]
    started: float  # when the batch left the queue: the end of queue_ms


@dataclass(frozen=True, eq=False)
class Prediction:
    """Work item (field lane): x_1 for one context of a session; urgent when a frame waits."""

    session: Session
    context: Context
    urgent: bool


@dataclass(frozen=True, eq=False)
class Readout:
    """Work item (readout lane): the reward of a frame's transition against its prediction."""

    job: FrameJob
    transition: Transition
    x1: torch.Tensor  # (C, h, w)
    started: float


@dataclass(frozen=True, eq=False)
class Readouts:
    """Work item (readout lane): a group of readouts, and the precompute to start once their
    frames are answered (so a frame's answer never waits behind a prediction for later)."""

    items: tuple[Readout, ...]
    then: tuple[Prediction, ...] = ()


@dataclass(frozen=True, eq=False)
class Answered:
    """Result of a Readouts group: its frames are answered; `then` may start now."""

    then: tuple[Prediction, ...]


@dataclass(frozen=True, eq=False)
class Encoded:
    """Result of an EncodeBatch: a latent (C, h, w), or what failed, per job."""

    batch: EncodeBatch
    latents: tuple[torch.Tensor | Exception, ...]


@dataclass(frozen=True, eq=False)
class Predicted:
    """Result of a field call: x_1 (C, h, w), or what failed, per prediction."""

    predictions: tuple[Prediction, ...]
    x1: tuple[torch.Tensor | Exception, ...]


def answer(job: FrameJob, out: FrameOutcome, started: float) -> None:
    """Resolve a frame's future (once: a later answer, after a failure, is dropped)."""
    now = time.perf_counter()
    out = replace(out, queue_ms=(started - job.submitted) * 1e3, compute_ms=(now - started) * 1e3)
    with contextlib.suppress(InvalidStateError):
        job.future.set_result(out)


def fail(job: FrameJob, e: Exception, started: float) -> None:
    answer(job, FrameOutcome(-1, False, error=e), started)


# -- the model calls behind each work item --------------------------------------------------
class ModelCalls:
    """Runs work items on the engine, with per-row failure isolation; knows no session state."""

    def __init__(self, engine: Engine, metrics: ServerMetrics, max_batch: int):
        self.engine, self.metrics, self.max_batch = engine, metrics, max_batch

    def encode(self, jobs: Sequence[FrameJob]) -> list[torch.Tensor | Exception]:
        """Latents of the jobs' frames in one encoder batch, or if that fails frame by frame."""
        te = time.perf_counter()
        try:
            out: list[torch.Tensor | Exception] = list(self.engine.encode([j.pixels for j in jobs]))
        except Exception:
            out = []
            for j in jobs:
                try:
                    out.append(self.engine.encode([j.pixels])[0])
                except Exception as e:
                    out.append(e)
        self.metrics.stage_latency.labels("encode").observe(time.perf_counter() - te)
        self.metrics.batch_size.labels("encode").observe(len(jobs))
        return out

    def integrate(self, preds: Sequence[Prediction]) -> list[torch.Tensor | Exception]:
        """x_1 per prediction, or if the call fails each prediction alone."""
        try:
            return self._integrate(preds)
        except Exception as e:
            if len(preds) == 1:
                return [e]
        out: list[torch.Tensor | Exception] = []
        for p in preds:
            try:
                out.extend(self._integrate([p]))
            except Exception as e:
                out.append(e)
        return out

    def _integrate(self, preds: Sequence[Prediction]) -> list[torch.Tensor]:
        out: list[torch.Tensor] = []
        tf = time.perf_counter()
        for b in range(0, len(preds), self.max_batch):
            chunk = preds[b : b + self.max_batch]
            out.extend(
                self.engine.predict(
                    torch.stack([p.context.history for p in chunk]),
                    torch.stack([p.context.goal for p in chunk]),
                )
            )
            self.metrics.batch_size.labels("field").observe(len(chunk))
        self.metrics.stage_latency.labels("field").observe(time.perf_counter() - tf)
        return out

    def read_out(self, items: Sequence[Readout]) -> list[FrameOutcome]:
        """The scored outcome per item, or if the call fails item by item (an outcome with
        `error` for an item that fails alone)."""
        tr = time.perf_counter()
        try:
            terms = self.engine.readout(
                torch.stack([i.transition.z_t for i in items]),
                torch.stack([i.transition.z_start for i in items]),
                torch.stack([i.x1 for i in items]),
                torch.stack([i.transition.recent for i in items]),
                torch.stack([i.transition.goal for i in items]),
            )
        except Exception as e:
            if len(items) == 1:
                return [FrameOutcome(-1, False, error=e)]
            return [out for item in items for out in self.read_out([item])]
        self.metrics.stage_latency.labels("readout").observe(time.perf_counter() - tr)
        return [
            FrameOutcome(
                item.transition.step,
                True,
                float(terms.raw[k]),
                float(terms.angular[k]),
                float(terms.magnitude[k]),
                float(terms.log_ratio[k]),
                float("nan") if terms.progress is None else float(terms.progress[k]),
                familiarity=(
                    float("nan") if terms.familiarity is None else float(terms.familiarity[k])
                ),
            )
            for k, item in enumerate(items)
        ]


# -- lanes ---------------------------------------------------------------------------------
class Lane:
    """A thread that runs work items, urgent ones first, handing up to `take` to each `run`."""

    def __init__(self, name: str, run: Callable[[list], None], take: int = 1):
        self.name, self.take, self._run_items = name, take, run
        self._urgent: deque = deque()
        self._rest: deque = deque()
        self._ready = threading.Condition()
        self._stopping = False
        self.busy_since: float | None = None  # start of the call in hand (health watchdog)
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def put(self, items: Sequence, urgent: bool = False) -> None:
        """Queue work items, all at once (a lane waking meanwhile sees the whole group)."""
        if items:
            with self._ready:
                (self._urgent if urgent else self._rest).extend(items)
                self._ready.notify()

    def promote(self, item: object) -> bool:
        """Move `item` (the same object) from the ordinary queue to the end of the urgent one;
        False when it is not queued there (already taken, or urgent)."""
        with self._ready:
            for i, x in enumerate(self._rest):
                if x is item:
                    del self._rest[i]
                    self._urgent.append(item)
                    return True
        return False

    @property
    def backlog(self) -> int:
        """Items queued, not yet taken."""
        return len(self._urgent) + len(self._rest)

    def busy_for(self) -> float:
        since = self.busy_since
        return 0.0 if since is None else time.perf_counter() - since

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        with self._ready:
            self._stopping = True
            self._ready.notify()
        self._thread.join(timeout=10)

    def _loop(self) -> None:
        while True:
            with self._ready:
                while not (self._stopping or self._urgent or self._rest):
                    self._ready.wait()
                if self._stopping:
                    return
                items = []
                for q in (self._urgent, self._rest):
                    while q and len(items) < self.take:
                        items.append(q.popleft())
            self.busy_since = time.perf_counter()
            try:
                self._run_items(items)
            except Exception:  # a bug: logged, and the lane goes on
                log.exception("lane %s failed on %d items", self.name, len(items))
            finally:
                self.busy_since = None


_STOP = object()


class Scheduler:
    """Decides what runs next for every session and owns their state (see the module docs)."""

    def __init__(
        self,
        engine: Engine,
        metrics: ServerMetrics,
        max_batch_size: int = 32,
        max_queue_delay_ms: float = 2.0,
        batching: bool = True,
        precompute: bool = True,
        shed_backlog: int = 256,
    ):
        self.engine, self.metrics = engine, metrics
        self.shed_backlog = shed_backlog  # field-lane items at which precompute is shed
        self.max_batch = max_batch_size if batching else 1
        self.max_delay = max_queue_delay_ms / 1000.0 if batching else 0.0
        self.precompute = precompute
        self.calls = ModelCalls(engine, metrics, self.max_batch)
        self.encoder = Lane("d2r-encoder", self._encode)
        self.field = Lane("d2r-field", self._integrate)
        self.readout = Lane("d2r-readout", self._read_out, take=self.max_batch)  # groups
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="d2r-scheduler", daemon=True)
        self._count_lock = threading.Lock()
        self._queued = 0  # frames submitted and not yet in an encoder batch
        # the scheduler thread's own state
        self._waiting: deque[FrameJob] = deque()
        self._batch: tuple[list[Placed], float] | None = None  # being encoded: (frames, t0)
        self._window: float | None = None  # deadline of the batch being gathered
        self._expected = 1  # frames that batch waits for
        self._seen: dict[Session, float] = {}  # session -> its last frame's submit time
        # (session, target) in flight on the field lane -> frames waiting for it
        self._in_flight: dict[tuple[Session, int], list[tuple[FrameJob, Transition, float]]] = {}
        # (session, target) -> its precompute item, while it may still be queued (to promote)
        self._ahead: dict[tuple[Session, int], Prediction] = {}

    # -- any thread ---------------------------------------------------------------------
    def start(self) -> None:
        # one verified field call's worth at a time (larger takes are split anyway)
        self.field.take = min(self.max_batch, self.engine.field_sizes().hi)
        for lane in (self.encoder, self.field, self.readout):
            lane.start()
        self._thread.start()

    def stop(self) -> None:
        self._inbox.put(_STOP)
        self._thread.join(timeout=10)
        for lane in (self.encoder, self.field, self.readout):
            lane.stop()

    def submit(self, session: Session, pixels: np.ndarray, timestamp: float) -> Future:
        """Score a frame of `session` (frames of a session are scored in submission order);
        the future resolves to its FrameOutcome."""
        job = FrameJob(session, pixels, timestamp)
        with self._count_lock:
            self._queued += 1
        self._inbox.put(job)
        self.metrics.queue_depth.set(self._queued)
        return job.future

    @property
    def depth(self) -> int:
        """Frames submitted and not yet taken into an encoder batch."""
        return self._queued

    def busy_for(self) -> float:
        """Seconds the longest-running model call in hand has been running (0 when idle)."""
        return max(lane.busy_for() for lane in (self.encoder, self.field, self.readout))

    # -- lanes: run a work item, hand the result on -------------------------------------
    def _encode(self, batches: list[EncodeBatch]) -> None:
        for b in batches:
            self._inbox.put(Encoded(b, tuple(self.calls.encode(b.jobs))))

    def _integrate(self, preds: list[Prediction]) -> None:
        self.metrics.field_backlog.set(self.field.backlog)
        self._inbox.put(Predicted(tuple(preds), tuple(self.calls.integrate(preds))))

    def _read_out(self, groups: list[Readouts]) -> None:
        items = [item for g in groups for item in g.items]
        try:
            for item, out in zip(items, self.calls.read_out(items), strict=True):
                answer(item.job, out, item.started)
        finally:  # even after a bug: frames may wait in flight for these predictions
            then = tuple(p for g in groups for p in g.then)
            if then:
                self._inbox.put(Answered(then))

    # -- the scheduler thread -----------------------------------------------------------
    def _run(self) -> None:
        while True:
            wait = None if self._window is None else max(0.0, self._window - time.perf_counter())
            try:
                event = self._inbox.get(timeout=wait)
            except queue.Empty:
                event = None
            while event is not None:  # everything that arrived, then decide
                if event is _STOP:
                    return
                try:
                    self._handle(event)
                except Exception:  # a bug: logged; per-frame failures are answered inside
                    log.exception("scheduler failed on %s", type(event).__name__)
                try:
                    event = self._inbox.get_nowait()
                except queue.Empty:
                    event = None
            try:
                self._dispatch()
            except Exception:
                log.exception("scheduler failed to start a batch")

    def _handle(self, event: FrameJob | Encoded | Predicted | Answered) -> None:
        if isinstance(event, FrameJob):
            self._waiting.append(event)
            self._seen[event.session] = event.submitted
        elif isinstance(event, Encoded):
            self._encoded(event)
        elif isinstance(event, Predicted):
            self._predicted(event)
        else:  # the batch's frames are answered: its precompute may have the field lane
            self.field.put(event.then)
            self.metrics.field_backlog.set(self.field.backlog)

    def _active(self, now: float) -> int:
        """Sessions that sent a frame in the last ACTIVE_S seconds (forgetting older ones)."""
        for s in [s for s, t in self._seen.items() if now - t > ACTIVE_S]:
            del self._seen[s]
        return len(self._seen)

    def _dispatch(self) -> None:
        """Start the next encoder batch once the lane is free and the batch is gathered."""
        if self._batch is not None or not self._waiting:
            return
        now = time.perf_counter()
        if self._window is None:  # a first frame in hand: open the batching window
            self._window = now + self.max_delay
            self._expected = min(self.max_batch, self._active(self._waiting[0].submitted))
        if len(self._waiting) < self._expected and now < self._window:
            return  # more sessions are active than frames in hand: wait for batch-mates
        self._window = None
        n = min(self.max_batch, len(self._waiting))
        self._start([self._waiting.popleft() for _ in range(n)], now)

    def _start(self, jobs: list[FrameJob], t0: float) -> None:
        """Place the batch on provisional clocks (in arrival order) and encode the on-grid
        frames; the placements are committed when their latents are back."""
        with self._count_lock:
            self._queued -= len(jobs)
        self.metrics.queue_depth.set(self._queued)
        clocks: dict[Session, GridClock] = {}
        placed: list[Placed] = []
        for j in jobs:
            self.metrics.stage_latency.labels("queue").observe(t0 - j.submitted)
            clock = clocks.get(j.session)
            if clock is None:
                clock = clocks[j.session] = j.session.state.clock.copy()
            try:
                placed.append(Placed(j, clock.place(j.timestamp)))
            except Exception as e:  # this frame only: its clock copy is unchanged
                fail(j, e, t0)
        self._batch = (placed, t0)
        batch = EncodeBatch(tuple(p.job for p in placed if p.placement.step is not None), t0)
        if batch.jobs:
            self.encoder.put([batch])
        else:
            self._encoded(Encoded(batch, ()))

    def _encoded(self, event: Encoded) -> None:
        """Commit the batch in hand, frame by frame, and decide what each frame needs."""
        assert self._batch is not None
        placed, t0 = self._batch
        self._batch = None
        latents = dict(zip(event.batch.jobs, event.latents, strict=True))
        redo: set[Session] = set()  # sessions whose placements assumed a failed frame
        again: list[FrameJob] = []
        ready: list[Readout] = []
        urgent: list[Prediction] = []
        ahead: list[Prediction] = []
        for p in placed:
            j = p.job
            if j.session in redo:
                again.append(j)
                continue
            z = latents.get(j)  # None: off the grid
            if isinstance(z, Exception):
                redo.add(j.session)
                fail(j, z, t0)
                continue
            try:
                self._commit(p, z, t0, ready, urgent, ahead)
            except Exception as e:
                redo.add(j.session)
                fail(j, e, t0)
        self._waiting.extendleft(reversed(again))  # placed again, first in line
        self.field.put(urgent, urgent=True)
        if ready:  # answers first: the precompute starts once these frames are answered
            self.readout.put([Readouts(tuple(ready), tuple(ahead))])
        else:
            self.field.put(ahead)
        self.metrics.field_backlog.set(self.field.backlog)

    def _commit(
        self,
        p: Placed,
        z: torch.Tensor | None,
        t0: float,
        ready: list[Readout],
        urgent: list[Prediction],
        ahead: list[Prediction],
    ) -> None:
        j, s = p.job, p.job.session
        st, step = s.state, p.placement.step
        st.clock.commit(p.placement)
        if step is None or z is None:
            s.position = st.clock.position
            answer(j, FrameOutcome(-1, False), t0)
            return
        new = st.push(p.placement, z)
        s.position = st.clock.position
        have = st.predictions.get(step)
        waiters = self._in_flight.get((s, step))
        if have is not None:
            ready.append(Readout(j, st.transition(step), have, t0))
            self.metrics.predictions.labels("precomputed").inc()
        elif waiters is not None:
            waiters.append((j, st.transition(step), t0))
            self.metrics.predictions.labels("in_flight").inc()
            queued = self._ahead.pop((s, step), None)
            if queued is not None:  # a frame waits on it now: it must not wait its turn
                self.field.promote(queued)
        elif st.needs_prediction(step):
            self._in_flight[(s, step)] = [(j, st.transition(step), t0)]
            urgent.append(Prediction(s, st.context(step), urgent=True))
            self.metrics.predictions.labels("now").inc()
        else:
            # warm-up steps, or (in a session rebuilt by replay) steps whose transition
            # reaches before the replayed frames
            answer(j, FrameOutcome(step, False), t0)
        if self.precompute and self.field.backlog + len(ahead) < self.shed_backlog:
            for t in st.ahead_targets(new):
                if (s, t) not in self._in_flight:
                    self._in_flight[(s, t)] = []
                    pred = Prediction(s, st.context(t), urgent=False)
                    self._ahead[(s, t)] = pred
                    ahead.append(pred)

    def _predicted(self, event: Predicted) -> None:
        """Keep each new prediction in its session, or read it out for the frames waiting."""
        ready: list[Readout] = []
        for pred, x1 in zip(event.predictions, event.x1, strict=True):
            target = pred.context.target
            waiters = self._in_flight.pop((pred.session, target), [])
            self._ahead.pop((pred.session, target), None)
            if isinstance(x1, Exception):  # waiting frames get the error; a later one recomputes
                for j, _tr, t0 in waiters:
                    fail(j, x1, t0)
            elif waiters:
                ready += [Readout(j, tr, x1, t0) for j, tr, t0 in waiters]
            else:
                pred.session.state.keep_prediction(target, x1)
        if ready:
            self.readout.put([Readouts(tuple(ready))])
