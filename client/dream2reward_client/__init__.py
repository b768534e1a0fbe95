"""Thin client for the Dream2Reward gRPC reward server.

Depends only on grpcio, protobuf and numpy; importing it never imports torch.

    from dream2reward_client import RewardClient, Episode
    client = RewardClient("localhost:50051")
    with client.stream(Episode(task="open the door")) as s:
        result = s.score(frame)          # frame: H×W×3 uint8 array, or JPEG/PNG bytes
"""

from dream2reward_client.aio import AsyncRewardClient, AsyncScoreStream
from dream2reward_client.client import TLS, RewardClient, ScoreStream
from dream2reward_client.image import ImageEncoding
from dream2reward_client.retry import Retry
from dream2reward_client.types import (
    Episode,
    EpisodeResult,
    FrameResult,
    InvalidFrameError,
    ModelInfo,
    PooledNormalizationWarning,
    RewardServerError,
    TrainingScope,
    ViewMismatchError,
)

__version__ = "0.1.0"

__all__ = [
    "TLS",
    "AsyncRewardClient",
    "AsyncScoreStream",
    "Episode",
    "EpisodeResult",
    "FrameResult",
    "ImageEncoding",
    "InvalidFrameError",
    "ModelInfo",
    "PooledNormalizationWarning",
    "Retry",
    "RewardClient",
    "RewardServerError",
    "ScoreStream",
    "TrainingScope",
    "ViewMismatchError",
]
