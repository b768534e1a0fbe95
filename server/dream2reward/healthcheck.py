"""Container health check: exit 0 iff the local server's gRPC health service says SERVING.

python -m dream2reward.healthcheck [--target localhost:50051]   (Dockerfile HEALTHCHECK)
"""

from __future__ import annotations

import argparse
import os
import sys


def main(argv: list[str] | None = None) -> int:
    import grpc
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    p = argparse.ArgumentParser()
    p.add_argument("--target", default=f"localhost:{os.environ.get('D2R_PORT', '50051')}")
    p.add_argument("--timeout", type=float, default=3.0)
    a = p.parse_args(argv)
    try:
        with grpc.insecure_channel(a.target) as ch:
            status = (
                health_pb2_grpc.HealthStub(ch)
                .Check(health_pb2.HealthCheckRequest(), timeout=a.timeout)
                .status
            )
    except grpc.RpcError as e:
        print(f"unhealthy: {e.code().name}", file=sys.stderr)
        return 1
    ok = status == health_pb2.HealthCheckResponse.SERVING
    print("SERVING" if ok else f"status {status}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
