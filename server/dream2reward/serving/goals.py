"""Goal embeddings of task texts, off the event loop and bounded.

Embedding a new task text runs the language encoder (milliseconds for a short text, far more
for a long one), so it never runs on the event loop, where it would stall every stream: it
runs on one thread of its own, at most `max_pending` texts waiting at once (then
RESOURCE_EXHAUSTED), each text at most max_task_bytes long (serving.limits). Known texts come
from the engine's LRU cache.
"""

from __future__ import annotations

import asyncio
from concurrent.futures import ThreadPoolExecutor

import grpc
import torch

from dream2reward.model.engine import Engine
from dream2reward.serving.errors import ServingError


class GoalEmbedder:
    def __init__(self, engine: Engine, max_pending: int):
        self.engine, self.max_pending = engine, max_pending
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="d2r-embed")
        self._pending = 0  # texts submitted and not yet embedded (event-loop only)

    async def embed(self, task: str) -> torch.Tensor:
        if self._pending >= self.max_pending:
            raise ServingError(
                grpc.StatusCode.RESOURCE_EXHAUSTED,
                f"{self._pending} task texts are waiting to be embedded (max_pending_tasks="
                f"{self.max_pending}); retry shortly, and reuse task texts across episodes",
            )
        self._pending += 1
        try:
            return await asyncio.get_running_loop().run_in_executor(
                self._pool, self.engine.goal, task
            )
        finally:
            self._pending -= 1

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
