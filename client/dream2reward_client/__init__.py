"""Thin client for the Dream2Reward gRPC reward server.

Depends only on grpcio, protobuf and numpy; importing it never imports torch.
"""

__version__ = "0.1.0"
