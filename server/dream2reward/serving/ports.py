"""Exclusive ports: a port already in use is a one-line StartupError, found before the model
is loaded (gRPC's own SO_REUSEPORT would let a second server share the port silently)."""

from __future__ import annotations

import errno
import socket

from dream2reward.serving.errors import StartupError


def port_error(e: OSError, host: str, port: int, flag: str) -> StartupError:
    if e.errno == errno.EADDRINUSE:
        return StartupError(
            f"port {port} on {host} is in use (another d2r serve?); stop that process or "
            f"choose another --{flag}"
        )
    return StartupError(f"cannot listen on {host}:{port} (--{flag}): {e.strerror or e}")


def check_free(host: str, port: int, flag: str) -> None:
    """Raise StartupError unless `host:port` can be bound without SO_REUSEPORT."""
    if port == 0:
        return
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except OSError as e:
        raise StartupError(f"cannot resolve --host {host!r}: {e}") from None
    for family, kind, proto, _, addr in infos[:1]:
        with socket.socket(family, kind, proto) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                sock.bind(addr)
            except OSError as e:
                raise port_error(e, host, port, flag) from None
