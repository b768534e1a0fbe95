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
    # Before the client has reached its server once: how long an unreachable address is
    # waited for (a server starting beside its clients binds its port within seconds) before
    # the failure is raised with its cause. A TLS mismatch is raised at once. Clients started
    # with a server that is still loading its model: Retry(connect_budget_s=30).
    connect_budget_s: float = 5.0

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


# How a first connection fails, read from gRPC's details: (what it says, retrying cannot fix
# it, what to do instead).
CONNECT_FAILURES = (
    (
        "WRONG_VERSION_NUMBER",
        True,
        "the server does not speak TLS: connect without tls=, or start the server with "
        "D2R_TLS_CERT and D2R_TLS_KEY",
    ),
    (
        "CERTIFICATE_VERIFY_FAILED",
        True,
        "the server's certificate is not trusted: pass tls=TLS(root_certificates=open("
        "'server.pem', 'rb').read()) with the certificate (or CA) that signed it",
    ),
    (
        "Socket closed",
        False,
        "the server closed every connection at once: it probably expects TLS (pass "
        "tls=TLS(root_certificates=...)), or the address is not a gRPC server",
    ),
    (
        "Connection refused",
        False,
        "nothing listens there: start the server (`d2r serve`), or check the host and port",
    ),
    ("DNS resolution failed", False, "the host name does not resolve: check the address"),
)


class Contact:
    """Whether a client has reached its server yet. Until it has, a connection failure is
    raised with its cause and remedy after `Retry.connect_budget_s` (at once where retrying
    cannot fix it) instead of being retried for the whole budget; after, a lost server is
    waited for as long as `Retry.budget_s` allows (a restart)."""

    def __init__(self, target: str):
        self.target, self.reached = target, False

    def first_failure(
        self, err: RewardServerError, since: float, retry: Retry
    ) -> RewardServerError | None:
        """The error to raise now for `err` (the call failing since `since`), or None."""
        if self.reached or err.code != grpc.StatusCode.UNAVAILABLE:
            return None
        for says, permanent, remedy in CONNECT_FAILURES:
            if says in err.message:
                if permanent or time.monotonic() - since >= retry.connect_budget_s:
                    took = time.monotonic() - since
                    return RewardServerError(
                        err.code,
                        f"cannot reach {self.target} (tried {took:.0f}s): {remedy} [{err.message}]",
                    )
                return None
        return None

    def pause(self, wait: float | None, since: float, retry: Retry) -> float | None:
        """`wait`, cut so that an unreached server is told after `Retry.connect_budget_s`
        (plus one try), not after a backoff step more."""
        if wait is None or self.reached:
            return wait
        return max(0.0, min(wait, since + retry.connect_budget_s - time.monotonic()))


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


def call_with_retry(fn: Callable[[], T], retry: Retry, contact: Contact | None = None) -> T:
    """fn() (a unary call), retried on UNARY_RETRYABLE failures within the budget."""
    waits, since, tries = retry.waits(), time.monotonic(), 0
    while True:
        tries += 1
        try:
            out = fn()
        except grpc.RpcError as e:
            err = server_error(e)
        else:
            if contact is not None:
                contact.reached = True
            return out
        if contact is not None and (now := contact.first_failure(err, since, retry)):
            raise now
        wait = next(waits, None) if err.code in UNARY_RETRYABLE else None
        if contact is not None:
            wait = contact.pause(wait, since, retry)
        if wait is None:
            raise gave_up(err, tries, since)
        time.sleep(wait)


async def acall_with_retry(
    fn: Callable[[], Awaitable[T]], retry: Retry, contact: Contact | None = None
) -> T:
    """The asyncio twin of call_with_retry."""
    waits, since, tries = retry.waits(), time.monotonic(), 0
    while True:
        tries += 1
        try:
            out = await fn()
        except grpc.RpcError as e:
            err = server_error(e)
        else:
            if contact is not None:
                contact.reached = True
            return out
        if contact is not None and (now := contact.first_failure(err, since, retry)):
            raise now
        wait = next(waits, None) if err.code in UNARY_RETRYABLE else None
        if contact is not None:
            wait = contact.pause(wait, since, retry)
        if wait is None:
            raise gave_up(err, tries, since)
        await asyncio.sleep(wait)
