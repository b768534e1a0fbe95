"""The field lane: integrates predictions x_1 for targets whose frames have not arrived yet.

With predictive precompute, the context of target t + h is complete as soon as frame t is in,
so Δẑ⁺_{t+h} can be integrated while frame t + h is on its way; that frame then costs one
encoder pass plus the readout. The lane has a thread of its own (the second core).

`lock` guards the pending futures and every session's prediction dict: both lanes read and
write them.
"""

from __future__ import annotations

import queue
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, field

import torch

from dream2reward.model.engine import RewardEngine


@dataclass
class FieldRequest:
    session: object  # has .state: EpisodeState
    target: int
    history: torch.Tensor  # (H, C, h, w)
    future: Future = field(default_factory=Future)


class FieldLane:
    def __init__(self, engine: RewardEngine, metrics, max_batch: int):
        self.engine, self.metrics, self.max_batch = engine, metrics, max_batch
        self.lock = threading.Lock()
        self._queue: queue.Queue[FieldRequest | None] = queue.Queue()
        self._pending: dict[tuple[int, int], Future] = {}  # (session, target) -> x_1
        self._thread = threading.Thread(target=self._run, name="d2r-field", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=10)

    def submit(self, session: object, target: int, history: torch.Tensor) -> None:
        req = FieldRequest(session, target, history)
        with self.lock:
            self._pending[(id(session), target)] = req.future
        self._queue.put(req)
        self.metrics.field_backlog.set(self._queue.qsize())

    def pending(self, session: object, target: int) -> Future | None:
        """The future of a prediction being integrated (call with `lock` held)."""
        return self._pending.get((id(session), target))

    def integrate(self, requests: list[FieldRequest]) -> list[torch.Tensor]:
        """x_1 for requests, in batches of `max_batch` (the engine chunks them further)."""
        eng, m = self.engine, self.metrics
        out: list[torch.Tensor] = []
        tf = time.perf_counter()
        for b in range(0, len(requests), self.max_batch):
            chunk = requests[b : b + self.max_batch]
            out.extend(
                eng.predict(
                    torch.stack([r.history for r in chunk]),
                    torch.stack([r.session.state.goal for r in chunk]),
                )
            )
            m.batch_size.labels("field").observe(len(chunk))
        m.stage_latency.labels("field").observe(time.perf_counter() - tf)
        return out

    def run_once(self, limit: int) -> bool:
        """Wait for requests, integrate up to `limit` of them; False once the lane is stopping."""
        items = [self._queue.get()]
        while items[-1] is not None and len(items) < limit:
            try:
                items.append(self._queue.get_nowait())
            except queue.Empty:
                break
        self.metrics.field_backlog.set(self._queue.qsize())
        stopping = items[-1] is None  # the stop sentinel
        self._finish(items[:-1] if stopping else items)
        return not stopping

    def _finish(self, items: list[FieldRequest]) -> None:
        if not items:
            return
        try:
            with torch.no_grad():
                x1 = self.integrate(items)
        except Exception as e:  # never leave a waiting frame hanging
            with self.lock:
                for r in items:
                    self._pending.pop((id(r.session), r.target), None)
            for r in items:
                r.future.set_exception(e)
            return
        for r, x in zip(items, x1, strict=True):
            st = r.session.state
            with self.lock:
                if r.target > st.last_step:  # not needed yet: keep it for its frame
                    st.predictions[r.target] = x
                self._pending.pop((id(r.session), r.target), None)
            r.future.set_result(x)

    def _run(self) -> None:
        # one verified call's worth at a time (larger takes are split anyway): requests that
        # arrive meanwhile join the next call
        take = min(self.max_batch, self.engine.field_sizes().hi)
        while self.run_once(take):
            pass
