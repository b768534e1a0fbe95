"""The gRPC serving layer: one RewardServer wrapping one model engine."""

from dream2reward.serving.server import RewardServer, background_server, serve
from dream2reward.serving.settings import ServerSettings

__all__ = ["RewardServer", "ServerSettings", "background_server", "serve"]
