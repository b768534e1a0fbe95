"""The wire format, as Python: `pb` (messages) and `pb_grpc` (the service's stub and servicer).

Generated from proto/dream2reward/v1/reward.proto by proto/generate.py (the modules below
this package; do not edit them). The client owns the wire format; the server imports it
from here.
"""

from dream2reward_client.proto.dream2reward.v1 import reward_pb2 as pb
from dream2reward_client.proto.dream2reward.v1 import reward_pb2_grpc as pb_grpc

__all__ = ["pb", "pb_grpc"]
