"""The model worker: owns all model work, micro-batched across sessions, on two lanes.

Frames from every open stream land in one queue. The encoder lane takes the first waiting
frame, gathers more until `max_batch_size`, or `max_queue_delay_ms`, or as many frames as
there are recently active sessions (a lone stream never waits for batch-mates), then for the
whole batch:

1. places frames on a provisional copy of each session's grid clock (in arrival order, so a
   session's frames stay ordered)
2. encodes every on-grid frame in one encoder batch (its calls shared with the field lane
   when that is idle: `FieldLane.share`)
3. commits each placement to its session's clock, pushes latents into the session's ring
   buffer and captures the contexts it now needs
4. reads out every frame whose prediction already exists and answers it at once
5. integrates the field for contexts needed right now (the first steps of an episode, or
   everything when precompute is off) and answers those frames
6. with `precompute`, hands the contexts of future targets to the field lane
   (serving.field_lane); a frame whose prediction is still being integrated there is
   answered as soon as it lands.

The encoder lane does not take field work when it is idle: with verified call sizes the field
lane is the faster of the two for the default model (4.6 vs 5.2 ms a frame at 32 streams), and
a stolen prediction (a small, dear call: one row costs as much as two) made the next frames
wait behind it (32 streams: 145-161 frames/s with stealing, 175-181 without).

Tenant isolation: a failure while handling one frame is that frame's answer (an outcome with
`error`), never the batch's. A failing encoder batch, readout or field call is run again row
by row (rows do not depend on the call size, so the others get the same bits) and only the
failing rows fail. A session's state changes only after the step that can fail: placements
are committed once the frame's latent exists, so a rejected frame leaves its session as it
was; later frames of that session in the same batch are placed again on the clock as
committed, exactly as if the failed frame had never been sent.

Every engine operation is batch-invariant, so rewards do not depend on the batching.
The event loop never runs model code; it awaits futures resolved from these threads.
"""

from __future__ import annotations

import queue
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from dream2reward.model.engine import RewardEngine
from dream2reward.model.grid import GridClock, Placement
from dream2reward.model.reward import RewardTerms
from dream2reward.serving.field_lane import FieldLane, FieldRequest

# a session that sent a frame this recently is expected to send again (batching window)
ACTIVE_S = 1.0


@dataclass
class FrameJob:
    session: object  # serving.session_store.Session (anything with .state: EpisodeState)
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
    # why the frame was not scored: an InputError from the grid clock (its timestamp), or
    # whatever failed while handling it; the session is unchanged by a frame with an error
    error: Exception | None = None
    queue_ms: float = 0.0
    compute_ms: float = 0.0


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
        self.field = FieldLane(engine, metrics, self.max_batch)
        self._seen: dict[int, float] = {}  # session -> last submit (perf_counter)
        self.busy_since: float | None = None  # start of the batch in hand (health watchdog)

    def start(self) -> None:
        self._thread.start()
        self.field.start()

    def stop(self) -> None:
        self._stop.set()
        self.queue.put(None)
        self.field.stop()
        self._thread.join(timeout=10)

    def submit(self, job: FrameJob) -> Future:
        self._seen[id(job.session)] = job.submitted
        self.queue.put(job)
        self.metrics.queue_depth.set(self.queue.qsize())
        return job.future

    @property
    def depth(self) -> int:
        return self.queue.qsize()

    def busy_for(self) -> float:
        """Seconds the batch in hand has been running (0 when idle)."""
        since = self.busy_since
        return 0.0 if since is None else time.perf_counter() - since

    # -- the encoder lane ---------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            job = self.queue.get()
            if job is None:
                break
            batch = self._gather(job)
            self.metrics.queue_depth.set(self.queue.qsize())
            self.busy_since = time.perf_counter()
            try:
                self._process(batch)
            except Exception as e:  # a bug here: still an answer per frame, never a hang
                for j in batch:
                    self._fail(j, e, self.busy_since)
            finally:
                self.busy_since = None

    def _gather(self, first: FrameJob) -> list[FrameJob]:
        """`first` plus frames arriving within the batching window, while more sessions are
        active than frames taken."""
        batch = [first]
        deadline = time.perf_counter() + self.max_delay
        expected = min(self.max_batch, self._active(first.submitted))
        while len(batch) < self.max_batch:
            wait = deadline - time.perf_counter() if len(batch) < expected else 0.0
            try:
                nxt = self.queue.get(timeout=wait) if wait > 0 else self.queue.get_nowait()
            except queue.Empty:
                break
            if nxt is None:
                self.queue.put(nxt)  # stop after this batch
                break
            batch.append(nxt)
        return batch

    def _active(self, now: float) -> int:
        """Sessions that sent a frame in the last ACTIVE_S seconds (forgetting older ones)."""
        stale = [k for k, t in list(self._seen.items()) if now - t > ACTIVE_S]
        for k in stale:
            self._seen.pop(k, None)
        return len(self._seen)

    @torch.no_grad()
    def _process(self, batch: list[FrameJob]) -> None:
        m, lane = self.metrics, self.field
        t0 = time.perf_counter()
        for j in batch:
            m.stage_latency.labels("queue").observe(t0 - j.submitted)
        # 1. grid placement, in arrival order, on provisional clocks (committed in 3)
        clocks: dict[int, GridClock] = {}
        placed: list[Placement | None] = []
        for j in batch:
            clock = clocks.get(id(j.session))
            if clock is None:
                clock = clocks[id(j.session)] = j.session.state.clock.copy()
            try:
                placed.append(clock.place(j.timestamp))
            except Exception as e:  # this frame only: its clock copy is unchanged
                placed.append(None)
                self._fail(j, e, t0)
        # 2. one encoder batch
        on_grid = [j for j, p in zip(batch, placed, strict=True) if p and p.step is not None]
        latents = self._encode(on_grid, t0)
        # 3. commit, push and capture contexts / readout inputs
        now_req: list[FieldRequest] = []  # needed by a frame of this batch
        ahead_req: list[tuple[object, int, torch.Tensor]] = []  # for frames still to come
        waiting: list[tuple[FrameJob, int, torch.Tensor, torch.Tensor]] = []
        ready: list[tuple[FrameJob, int, torch.Tensor, torch.Tensor, torch.Tensor]] = []
        in_lane: list[tuple[FrameJob, int, torch.Tensor, torch.Tensor, Future]] = []
        redo: set[int] = set()  # sessions whose provisional placements assumed a failed frame
        for j, p in zip(batch, placed, strict=True):
            if p is None:
                continue
            sess, st = j.session, j.session.state
            try:
                if id(sess) in redo:  # placed again, on the clock as committed so far
                    p = st.clock.peek(j.timestamp)
                    if p.step is not None and id(j) not in latents:
                        latents.update(self._encode([j], t0))
                if p.step is not None and id(j) not in latents:  # its encoding failed
                    redo.add(id(sess))
                    continue
                st.clock.commit(p)
                if p.step is None:
                    self._answer(j, FrameOutcome(-1, False), t0)
                    continue
                with lane.lock:
                    new = st.push(p, latents[id(j)])
                    have = st.predictions.get(p.step)
                    pending = lane.pending(sess, p.step)
                if self.precompute:
                    ahead_req += [(sess, t, st.history(t)) for t in st.ahead_targets(new)]
                if have is None and pending is None and st.needs_prediction(p.step):
                    now_req.append(FieldRequest(sess, p.step, st.history(p.step)))
                    waiting.append((j, p.step, *self._ends(st, p.step)))
                    m.predictions.labels("now").inc()
                elif have is not None:
                    ready.append((j, p.step, *self._ends(st, p.step), have))
                    m.predictions.labels("precomputed").inc()
                elif pending is not None:
                    in_lane.append((j, p.step, *self._ends(st, p.step), pending))
                    m.predictions.labels("in_flight").inc()
                else:
                    # warm-up steps, or (in a session rebuilt by replay) steps whose transition
                    # reaches before the replayed frames
                    self._answer(j, FrameOutcome(p.step, False), t0)
            except Exception as e:
                redo.add(id(sess))
                self._fail(j, e, t0)
        # 4. answer what can be answered now
        self._readout(ready, t0)
        # 5. integrate what is needed now, here
        if now_req:
            x1 = lane.integrate_each(now_req)
            done = []
            for w, x in zip(waiting, x1, strict=True):
                if isinstance(x, Exception):
                    self._fail(w[0], x, t0)
                else:
                    done.append((*w, x))
            self._readout(done, t0)
        # 6. hand future targets to the field lane; frames waiting on it are answered there
        for sess, target, hist in ahead_req:
            lane.submit(sess, target, hist)
        for j, s_, zt, zs, fut in in_lane:
            fut.add_done_callback(lambda f, item=(j, s_, zt, zs): self._late(item, f, t0))

    def _encode(self, jobs: list[FrameJob], t0: float) -> dict[int, torch.Tensor]:
        """Latents by id(job), in one encoder batch; if that fails, frame by frame, failing
        only the frames that fail alone (rows are call-size invariant: the same bits)."""
        if not jobs:
            return {}
        eng, m = self.engine, self.metrics
        te = time.perf_counter()
        try:
            z = eng.encode([j.frame for j in jobs], self.field.share)
            out = {id(j): z[i] for i, j in enumerate(jobs)}
        except Exception:
            out = {}
            for j in jobs:
                try:
                    out[id(j)] = eng.encode([j.frame])[0]
                except Exception as e:
                    self._fail(j, e, t0)
        m.stage_latency.labels("encode").observe(time.perf_counter() - te)
        m.batch_size.labels("encode").observe(len(jobs))
        return out

    def _ends(self, st, step: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(z_t, z_{t-h}) of the transition ending at `step`."""
        return st.latents[step], st.latents[step - self.engine.config.horizon]

    def _late(self, item: tuple, fut: Future, t0: float) -> None:
        """Answer a frame whose prediction the field lane just finished."""
        try:
            x1 = fut.result()
        except Exception as e:
            self._fail(item[0], e, t0)
            return
        self._readout([(*item, x1)], t0)

    def _readout(self, items: list, t0: float) -> None:
        """Read out and answer items (job, step, z_t, z_{t-h}, x_1); if the call fails, item
        by item, so only a failing item fails."""
        if not items:
            return
        tr = time.perf_counter()
        try:
            terms: RewardTerms = self.engine.readout(
                torch.stack([i[2] for i in items]),
                torch.stack([i[3] for i in items]),
                torch.stack([i[4] for i in items]),
            )
        except Exception as e:
            if len(items) == 1:
                self._fail(items[0][0], e, t0)
                return
            for it in items:
                self._readout([it], t0)
            return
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

    def _fail(self, job: FrameJob, e: Exception, t0: float) -> None:
        self._answer(job, FrameOutcome(-1, False, error=e), t0)

    def _answer(self, job: FrameJob, out: FrameOutcome, t0: float) -> None:
        if job.future.done():  # answered already (a failure after its answer): keep the first
            return
        now = time.perf_counter()
        out = replace(out, queue_ms=(t0 - job.submitted) * 1e3, compute_ms=(now - t0) * 1e3)
        job.future.set_result(out)
