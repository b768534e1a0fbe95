"""Reconnecting: which failures a retry can fix, how long to keep trying, and turning every
gRPC failure into a RewardServerError.

The default budget (60 s of exponential backoff with jitter, at most 2 s apart) outlives a
restart of the server (12-22 s for the default model on a small machine), so a stream or a
GetModelInfo call started before the restart completes after it.
"""

from __future__ import annotations

import asyncio
import random
import time
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass
from typing import TypeVar

import grpc

from dream2reward_client.types import RewardServerError

T = TypeVar("T")

# Failures a reconnect can fix. Everything else (bad arguments, auth, a session owned by
# another client: ALREADY_EXISTS, or taken over by a newer stream: ABORTED) is raised at once.
# CANCELLED is what a proxy's reset looks like when the replica behind it dies (HAProxy and
# Envoy send RST_STREAM CANCEL); the client's own cancellations are never read back as errors.
RETRYABLE = (
    grpc.StatusCode.UNAVAILABLE,
    grpc.StatusCode.NOT_FOUND,
    grpc.StatusCode.DEADLINE_EXCEEDED,
    grpc.StatusCode.INTERNAL,
    grpc.StatusCode.CANCELLED,
)
# Opening a stream, also: a full session table (or a client over its share) frees up as
# episodes end and idle sessions are evicted, so the open is retried with backoff.
OPEN_RETRYABLE = (*RETRYABLE, grpc.StatusCode.RESOURCE_EXHAUSTED)
# Unary calls: NOT_FOUND there is not a lost session.
UNARY_RETRYABLE = (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED)
# The connection is gone: there is nothing left to close (the server's TTL frees the session).
GONE = (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.CANCELLED, grpc.StatusCode.DEADLINE_EXCEEDED)


@dataclass(frozen=True)
class Retry:
    """Exponential backoff with jitter until `budget_s` seconds have passed since the failure,
    or `attempts` tries when set (whichever comes first)."""

    budget_s: float = 60.0
    initial_backoff_s: float = 0.2
    max_backoff_s: float = 2.0
    attempts: int | None = None

    def waits(self) -> Iterator[float]:
        """Seconds to sleep before each retry; ends when the budget or the attempts are spent."""
        deadline = time.monotonic() + self.budget_s
        attempt = 0
        while self.attempts is None or attempt < self.attempts:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            step = min(self.max_backoff_s, self.initial_backoff_s * 2**attempt)
            yield min(left, step * random.uniform(0.5, 1.0))
            attempt += 1


def server_error(e: Exception) -> RewardServerError:
    """Any failure of a call as a RewardServerError (a gRPC status keeps its code)."""
    if isinstance(e, RewardServerError):
        return e
    code = getattr(e, "code", None)
    if callable(code):
        details = e.details() if callable(getattr(e, "details", None)) else ""
        return RewardServerError(code(), details or "")
    return RewardServerError(grpc.StatusCode.UNKNOWN, f"{type(e).__name__}: {e}")


def gave_up(err: RewardServerError, tries: int, since: float) -> RewardServerError:
    """`err`, saying that retrying did not help (when it was retried)."""
    if tries <= 1:
        return err
    took = time.monotonic() - since
    return RewardServerError(err.code, f"{err.message} (gave up after {tries} tries, {took:.0f}s)")


def call_with_retry(fn: Callable[[], T], retry: Retry) -> T:
    """fn() (a unary call), retried on UNARY_RETRYABLE failures within the budget."""
    waits, since, tries = retry.waits(), time.monotonic(), 0
    while True:
        tries += 1
        try:
            return fn()
        except grpc.RpcError as e:
            err = server_error(e)
        wait = next(waits, None) if err.code in UNARY_RETRYABLE else None
        if wait is None:
            raise gave_up(err, tries, since)
        time.sleep(wait)


async def acall_with_retry(fn: Callable[[], Awaitable[T]], retry: Retry) -> T:
    """The asyncio twin of call_with_retry."""
    waits, since, tries = retry.waits(), time.monotonic(), 0
    while True:
        tries += 1
        try:
            return await fn()
        except grpc.RpcError as e:
            err = server_error(e)
        wait = next(waits, None) if err.code in UNARY_RETRYABLE else None
        if wait is None:
            raise gave_up(err, tries, since)
        await asyncio.sleep(wait)
