"""The field lane: integrates predictions x_1 for targets whose frames have not arrived yet.

With predictive precompute, the context of target t + h is complete as soon as frame t is in,
so Δẑ⁺_{t+h} can be integrated while frame t + h is on its way; that frame then costs one
encoder pass plus the readout. The lane has a thread of its own (the second core).

The lane also helps the encoder lane: a large encoder batch runs as several calls
(`share`, the engine's `run_calls`), and when this lane's thread has nothing of its own to
do it takes calls from the back while the encoder lane works from the front. Encoder rows do
not depend on the call they are in, so the latents are the same whichever thread ran them.

`lock` guards the pending futures and every session's prediction dict: both lanes read and
write them.

A failing field call is retried request by request (`integrate_each`), so only the requests
that fail alone fail, and only their frames get an error.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Callable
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


@dataclass
class SharedCall:
    """One call of a batch that either lane may run (whoever pops it from the deque)."""

    fn: Callable[[torch.Tensor], torch.Tensor]
    part: torch.Tensor
    future: Future = field(default_factory=Future)

    def run(self) -> None:
        try:
            self.future.set_result(self.fn(self.part))
        except Exception as e:  # re-raised on the encoder lane, which fails its batch
            self.future.set_exception(e)


@dataclass(frozen=True)
class _Help:
    calls: deque  # of SharedCall, taken from the left by the caller, from the right here


class FieldLane:
    def __init__(self, engine: RewardEngine, metrics, max_batch: int):
        self.engine, self.metrics, self.max_batch = engine, metrics, max_batch
        self.lock = threading.Lock()
        self._queue: queue.Queue[FieldRequest | _Help | None] = queue.Queue()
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

    def integrate_each(self, requests: list[FieldRequest]) -> list[torch.Tensor | Exception]:
        """`integrate`, or, if that fails, each request alone: x_1 or the exception per request
        (rows do not depend on the call size, so the results are the same bits)."""
        try:
            return self.integrate(requests)
        except Exception as e:
            if len(requests) == 1:
                return [e]
        out: list[torch.Tensor | Exception] = []
        for r in requests:
            try:
                out.extend(self.integrate([r]))
            except Exception as e:
                out.append(e)
        return out

    def share(
        self, fn: Callable[[torch.Tensor], torch.Tensor], parts: list[torch.Tensor]
    ) -> list[torch.Tensor]:
        """[fn(p) for p in parts] on the calling thread, with this lane's thread taking calls
        from the back if it is idle meanwhile (the engine's `run_calls` for encoder batches)."""
        calls = [SharedCall(fn, p) for p in parts]
        todo = deque(calls)
        if len(calls) > 1:
            self._queue.put(_Help(todo))
        while True:
            try:
                call = todo.popleft()  # deque pops are atomic: each call runs once
            except IndexError:
                break
            call.run()
        return [c.future.result() for c in calls]

    def _help(self, calls: deque) -> None:
        with torch.no_grad(), self.engine.pinned():
            while True:
                try:
                    call = calls.pop()
                except IndexError:
                    return
                call.run()

    def run_once(self, limit: int) -> bool:
        """Wait for requests, integrate up to `limit` of them (first helping the encoder lane
        with any batch it shares); False once the lane is stopping."""
        items = [self._queue.get()]
        while items[-1] is not None and len(items) < limit:
            try:
                items.append(self._queue.get_nowait())
            except queue.Empty:
                break
        self.metrics.field_backlog.set(self._queue.qsize())
        requests = []
        for item in items:
            if isinstance(item, _Help):  # the encoder lane is working through these now
                self._help(item.calls)
            elif item is not None:  # None: the stop sentinel, always last
                requests.append(item)
        self._finish(requests)
        return items[-1] is not None

    def _finish(self, items: list[FieldRequest]) -> None:
        if not items:
            return
        with torch.no_grad():
            x1 = self.integrate_each(items)
        for r, x in zip(items, x1, strict=True):
            st = r.session.state
            failed = isinstance(x, Exception)
            with self.lock:
                if not failed and r.target > st.last_step:  # not needed yet: keep it
                    st.predictions[r.target] = x
                self._pending.pop((id(r.session), r.target), None)
            if failed:  # its frame, if it is waiting, gets the error; a later one recomputes
                r.future.set_exception(x)
            else:
                r.future.set_result(x)

    def _run(self) -> None:
        # one verified call's worth at a time (larger takes are split anyway): requests that
        # arrive meanwhile join the next call
        take = min(self.max_batch, self.engine.field_sizes().hi)
        while self.run_once(take):
            pass
