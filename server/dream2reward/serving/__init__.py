"""The gRPC serving layer: one RewardServer wrapping one model engine.

The server (and torch) loads on first use of these names: `dream2reward.serving.settings`,
which `d2r serve --help` reads, needs neither.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from dream2reward.serving.server import RewardServer, background_server, serve
    from dream2reward.serving.settings import ServerSettings

__all__ = ["RewardServer", "ServerSettings", "background_server", "serve"]


def __getattr__(name: str):
    if name == "ServerSettings":
        from dream2reward.serving.settings import ServerSettings

        return ServerSettings
    if name in ("RewardServer", "background_server", "serve"):
        from dream2reward.serving import server

        return getattr(server, name)
    raise AttributeError(f"module 'dream2reward.serving' has no attribute {name!r}")
