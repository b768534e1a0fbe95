"""The model worker: one thread that owns all model work, micro-batched across sessions.

Frames from every open stream land in one queue. The worker takes the first waiting frame,
gathers more until `max_batch_size` or `max_queue_delay_ms`, then for the whole batch:

1. places frames on each session's grid (in arrival order, so a session's frames stay ordered)
2. encodes every on-grid frame in one encoder batch
3. pushes latents into each session's ring buffer and captures the contexts it now needs
4. reads out every frame whose prediction already exists and answers it at once
5. integrates the field for contexts needed right now (the first steps of an episode, or
   everything when precompute is off) and answers those frames
6. with `precompute`, hands the contexts of future targets to a second thread, the field lane:
   the context of target t+h is complete when frame t arrives, so Δẑ⁺_{t+h} is integrated (on
   the other core) while frame t+h is on its way, and that frame then costs one encoder pass
   plus the readout. A frame whose prediction is still being integrated is answered by the
   field lane as soon as it is ready.

Every engine operation is batch-invariant, so rewards do not depend on the batching.
The event loop never runs model code; it awaits futures resolved from these threads.
"""

from __future__ import annotations

import queue
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, field

import numpy as np
import torch

from dream2reward.errors import InputError
from dream2reward.model.engine import RewardEngine
from dream2reward.model.reward import RewardTerms


@dataclass
class FrameJob:
    session: object  # serving.session_store.Session
    frame: np.ndarray
    timestamp: float
    received: float
    future: Future = field(default_factory=Future)
    submitted: float = field(default_factory=time.perf_counter)


@dataclass(frozen=True)
class FrameOutcome:
    grid_step: int  # -1 off the grid
    ready: bool
    raw: float = float("nan")
    angular: float = float("nan")
    magnitude: float = float("nan")
    log_ratio: float = float("nan")
    error: str | None = None  # OUT_OF_ORDER timestamps
    queue_ms: float = 0.0
    compute_ms: float = 0.0


@dataclass
class CallJob:
    """Any other model work (ScoreEpisode), run between batches on the worker thread."""

    fn: object
    future: Future = field(default_factory=Future)


class ModelWorker:
    def __init__(
        self,
        engine: RewardEngine,
        metrics,
        max_batch_size: int = 32,
        max_queue_delay_ms: float = 2.0,
        batching: bool = True,
        precompute: bool = True,
    ):
        self.engine, self.metrics = engine, metrics
        self.max_batch = max_batch_size if batching else 1
        self.max_delay = max_queue_delay_ms / 1000.0 if batching else 0.0
        self.precompute = precompute
        self.queue: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="d2r-model", daemon=True)
        # the field lane: precomputed predictions, integrated beside the encoder lane
        self._field_queue: queue.Queue = queue.Queue()
        self._field_thread = threading.Thread(target=self._run_field, name="d2r-field", daemon=True)
        self._pending: dict[tuple[int, int], Future] = {}  # (session, target) -> x_1
        self._lock = threading.Lock()  # guards `_pending` and sessions' prediction dicts

    def start(self) -> None:
        self._thread.start()
        self._field_thread.start()

    def stop(self) -> None:
        self._stop.set()
        self.queue.put(None)
        self._field_queue.put(None)
        self._thread.join(timeout=10)
        self._field_thread.join(timeout=10)

    def submit(self, job: FrameJob | CallJob) -> Future:
        self.queue.put(job)
        self.metrics.queue_depth.set(self.queue.qsize())
        return job.future

    @property
    def depth(self) -> int:
        return self.queue.qsize()

    # -- the worker thread ----------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            job = self.queue.get()
            if job is None:
                break
            if isinstance(job, CallJob):
                self._call(job)
                continue
            batch = [job]
            deadline = time.perf_counter() + self.max_delay
            while len(batch) < self.max_batch:
                try:
                    nxt = self.queue.get(timeout=max(0.0, deadline - time.perf_counter()))
                except queue.Empty:
                    break
                if nxt is None or isinstance(nxt, CallJob):
                    self.queue.put(nxt)  # handle after this batch, in order
                    break
                batch.append(nxt)
            self.metrics.queue_depth.set(self.queue.qsize())
            try:
                self._process(batch)
            except Exception as e:  # never leave a stream hanging
                for j in batch:
                    if not j.future.done():
                        j.future.set_exception(e)

    def _call(self, job: CallJob) -> None:
        try:
            job.future.set_result(job.fn())
        except Exception as e:
            job.future.set_exception(e)

    @torch.no_grad()
    def _process(self, batch: list[FrameJob]) -> None:
        eng, cfg, m = self.engine, self.engine.config, self.metrics
        t0 = time.perf_counter()
        for j in batch:
            m.stage_latency.labels("queue").observe(t0 - j.submitted)
        # 1. grid placement, in arrival order
        placed, on_grid = [], []
        for j in batch:
            try:
                p = j.session.state.place(j.timestamp)
            except InputError as e:
                placed.append(None)
                self._answer(j, FrameOutcome(-1, False, error=str(e)), t0)
                continue
            placed.append(p)
            if p.step is not None:
                on_grid.append(j)
        # 2. one encoder batch
        latents = {}
        if on_grid:
            te = time.perf_counter()
            z = eng.encode([j.frame for j in on_grid])
            m.stage_latency.labels("encode").observe(time.perf_counter() - te)
            m.batch_size.labels("encode").observe(len(on_grid))
            latents = {id(j): z[i] for i, j in enumerate(on_grid)}
        # 3. push and capture contexts / readout inputs
        now_req: list[tuple[object, int, torch.Tensor]] = []  # needed by a frame of this batch
        ahead_req: list[tuple[object, int, torch.Tensor]] = []  # for frames still to come
        waiting: list[tuple[FrameJob, int, torch.Tensor, torch.Tensor]] = []
        ready: list[tuple[FrameJob, int, torch.Tensor, torch.Tensor, torch.Tensor]] = []
        in_lane: list[tuple[FrameJob, int, torch.Tensor, torch.Tensor, Future]] = []
        for j, p in zip(batch, placed, strict=True):
            if p is None or j.future.done():
                continue
            if p.step is None:
                self._answer(j, FrameOutcome(-1, False), t0)
                continue
            sess, st = j.session, j.session.state
            with self._lock:
                new = st.push(p, latents[id(j)])
                have = st.predictions.get(p.step)
                lane = self._pending.get((id(sess), p.step))
            scorable = st.scorable(p.step)
            for target in st.targets_ready(new, self.precompute):
                if target == p.step:
                    continue  # precompute off: handled below as needed now
                ahead_req.append((sess, target, st.history(target)))
            need_now = scorable and have is None and lane is None and st.has_context(p.step)
            if need_now:  # first steps after (re)start, or precompute off
                now_req.append((sess, p.step, st.history(p.step)))
            if not scorable or (have is None and lane is None and not need_now):
                # warm-up steps, or (in a session rebuilt by replay) steps whose transition
                # reaches before the replayed frames
                self._answer(j, FrameOutcome(p.step, False), t0)
                continue
            z_t, z_s = st.latents[p.step], st.latents[p.step - cfg.horizon]
            if have is not None:
                ready.append((j, p.step, z_t, z_s, have))
            elif lane is not None:
                in_lane.append((j, p.step, z_t, z_s, lane))
            else:
                waiting.append((j, p.step, z_t, z_s))
        # 4. answer what can be answered now
        self._readout(ready, t0)
        # 5. integrate what is needed now, here
        computed = self._integrate(now_req, store=not self.precompute)
        self._readout(
            [(j, s_, zt, zs, computed[(id(j.session), s_)]) for j, s_, zt, zs in waiting], t0
        )
        # 6. hand future targets to the field lane; frames waiting on it are answered there
        for sess, target, hist in ahead_req:
            fut: Future = Future()
            with self._lock:
                self._pending[(id(sess), target)] = fut
            self._field_queue.put((sess, target, hist, fut))
        for j, s_, zt, zs, fut in in_lane:
            fut.add_done_callback(lambda f, item=(j, s_, zt, zs): self._late(item, f, t0))

    def _late(self, item: tuple, fut: Future, t0: float) -> None:
        """Answer a frame whose prediction the field lane just finished."""
        job = item[0]
        try:
            self._readout([(*item, fut.result())], t0)
        except Exception as e:
            if not job.future.done():
                job.future.set_exception(e)

    def _integrate(self, requests: list, store: bool) -> dict[tuple[int, int], torch.Tensor]:
        """x_1 for (session, target, history) requests, in shared fixed-shape batches."""
        out: dict[tuple[int, int], torch.Tensor] = {}
        if not requests:
            return out
        eng, m = self.engine, self.metrics
        tf = time.perf_counter()
        for b in range(0, len(requests), self.max_batch):
            chunk = requests[b : b + self.max_batch]
            x1 = eng.predict(
                torch.stack([r[2] for r in chunk]), torch.stack([r[0].state.goal for r in chunk])
            )
            m.batch_size.labels("field").observe(len(chunk))
            for (sess, target, _), x in zip(chunk, x1, strict=True):
                out[(id(sess), target)] = x
                if store:
                    with self._lock:
                        sess.state.predictions[target] = x
        m.stage_latency.labels("field").observe(time.perf_counter() - tf)
        return out

    def _run_field(self) -> None:
        """The field lane: integrate queued future targets, in batches of what is waiting."""
        while True:
            item = self._field_queue.get()
            if item is None:
                return
            items = [item]
            while len(items) < self.max_batch:
                try:
                    nxt = self._field_queue.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    self._field_queue.put(None)
                    break
                items.append(nxt)
            try:
                with torch.no_grad():
                    x1 = self._integrate([(s_, t, h) for s_, t, h, _ in items], store=False)
                for sess, target, _, fut in items:
                    x = x1[(id(sess), target)]
                    with self._lock:
                        if target > sess.state.last_step:  # not yet needed: keep it for its frame
                            sess.state.predictions[target] = x
                        self._pending.pop((id(sess), target), None)
                    fut.set_result(x)
            except Exception as e:  # never leave a waiting frame hanging
                for *_rest, fut in items:
                    if not fut.done():
                        fut.set_exception(e)

    def _readout(self, items: list, t0: float) -> None:
        if not items:
            return
        tr = time.perf_counter()
        terms: RewardTerms = self.engine.readout(
            torch.stack([i[2] for i in items]),
            torch.stack([i[3] for i in items]),
            torch.stack([i[4] for i in items]),
        )
        self.metrics.stage_latency.labels("readout").observe(time.perf_counter() - tr)
        for k, (j, step, *_rest) in enumerate(items):
            self._answer(
                j,
                FrameOutcome(
                    step,
                    True,
                    float(terms.raw[k]),
                    float(terms.angular[k]),
                    float(terms.magnitude[k]),
                    float(terms.log_ratio[k]),
                ),
                t0,
            )

    def _answer(self, job: FrameJob, out: FrameOutcome, t0: float) -> None:
        now = time.perf_counter()
        out = FrameOutcome(
            **{
                **out.__dict__,
                "queue_ms": (t0 - job.submitted) * 1e3,
                "compute_ms": (now - t0) * 1e3,
            }
        )
        job.future.set_result(out)
