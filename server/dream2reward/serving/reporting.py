"""Every error the server answers with, counted and logged in one place.

`ErrorReporter(code, message, session)` counts the error in `d2r_errors_total{code}` and logs
one line with the session id. A hostile or broken client can make thousands of errors a
second, so each code logs at most `per_s` lines a second; the next line that gets through
says how many were left out (the counter counts them all). Unexpected exceptions are logged
with their traceback under a short reference, which the client's INTERNAL message quotes.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid

from dream2reward.serving.metrics import ServerMetrics

log = logging.getLogger("dream2reward.serving")


class ErrorReporter:
    def __init__(self, metrics: ServerMetrics, per_s: int = 5):
        self.metrics, self.per_s = metrics, per_s
        self._lock = threading.Lock()  # called from the event loop and the model lanes
        self._window: dict[str, tuple[float, int, int]] = {}  # code -> (start, lines, dropped)

    def __call__(self, code: str, message: str, session: str | None = None) -> None:
        self.metrics.errors.labels(code).inc()
        line = self._admit(code)
        if line is not None:
            log.warning("%s session=%s: %s%s", code, _short(session), message, line)

    def internal(self, e: BaseException, session: str | None = None, where: str = "") -> str:
        """Count and log an unexpected exception with its traceback; returns the reference
        that the message to the client quotes."""
        ref = uuid.uuid4().hex[:8]
        self.metrics.errors.labels("INTERNAL").inc()
        line = self._admit("INTERNAL")
        if line is not None:
            log.error(
                "INTERNAL ref=%s session=%s %s: %s%s",
                ref,
                _short(session),
                where,
                type(e).__name__,
                line,
                exc_info=(type(e), e, e.__traceback__),
            )
        return ref

    def _admit(self, code: str) -> str | None:
        """'' (or a note on lines left out) if this code may log now, None if not."""
        now = time.monotonic()
        with self._lock:
            start, lines, dropped = self._window.get(code, (now, 0, 0))
            if now - start >= 1.0:
                start, lines = now, 0
            if lines >= self.per_s:
                self._window[code] = (start, lines, dropped + 1)
                return None
            self._window[code] = (start, lines + 1, 0)
        return f" ({dropped} similar lines left out)" if dropped else ""


def _short(session: str | None) -> str:
    """A session id for a log line (ids are bounded by max_session_id_bytes, but say so)."""
    if not session:
        return "-"
    return repr(session if len(session) <= 64 else session[:64] + "…")
