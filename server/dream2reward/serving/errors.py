"""Errors the serving layer turns into a gRPC status with an actionable message."""

from __future__ import annotations

import grpc

from dream2reward.foundations.errors import CheckpointError, D2RError, DataError, InputError


class ServingError(D2RError):
    def __init__(self, code: grpc.StatusCode, message: str):
        self.code, self.message = code, message
        super().__init__(message)


class StartupError(D2RError):
    """The server cannot start as configured (a port in use, an unreadable certificate);
    `d2r serve` prints it as one line, before the model is loaded."""


def is_typed(e: Exception) -> bool:
    """An error raised on purpose, whose message is meant for the client."""
    return isinstance(e, ServingError | InputError | DataError | CheckpointError)


def status_for(e: Exception, ref: str = "") -> tuple[grpc.StatusCode, str]:
    """The gRPC status for an exception: typed errors keep their message; anything else is
    INTERNAL with a one-line description and the reference it was logged under (never a
    traceback over the wire)."""
    if isinstance(e, ServingError):
        return e.code, e.message
    if isinstance(e, InputError | DataError):
        return grpc.StatusCode.INVALID_ARGUMENT, str(e)
    if isinstance(e, CheckpointError):
        return grpc.StatusCode.FAILED_PRECONDITION, str(e)
    return (
        grpc.StatusCode.INTERNAL,
        f"internal error ({type(e).__name__}), logged on the server as ref={ref or '?'}; "
        "retry, and report it if it persists",
    )
