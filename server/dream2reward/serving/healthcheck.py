"""Container health check: exit 0 iff the local server's gRPC health service says SERVING.

python -m dream2reward.serving.healthcheck [--target localhost:50051]   (Dockerfile HEALTHCHECK)

It reads the server's own settings (D2R_* variables, D2R_CONFIG), so it follows the server's
port and TLS: with TLS on it verifies the server against `--ca` (default D2R_HEALTHCHECK_CA,
else the server's own certificate, which works for a self-signed one or a chain that ends in
its CA) under `--server-name` (default D2R_HEALTHCHECK_SERVER_NAME or localhost), and with
mutual TLS it presents the server's own certificate and key as its client identity.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def _channel(target: str, s, ca: str | None, server_name: str):
    import grpc

    if not s.tls:
        return grpc.insecure_channel(target)
    roots = Path(ca).read_bytes() if ca else s.tls_cert.read_bytes()
    key = chain = None
    if s.tls_client_ca is not None:  # mutual TLS: the server's identity is ours too
        key, chain = s.tls_key.read_bytes(), s.tls_cert.read_bytes()
    creds = grpc.ssl_channel_credentials(roots, key, chain)
    return grpc.secure_channel(target, creds, [("grpc.ssl_target_name_override", server_name)])


def main(argv: list[str] | None = None) -> int:
    import grpc
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    from dream2reward.serving.settings import ServerSettings

    s = ServerSettings()
    host = "localhost" if s.host in ("0.0.0.0", "::", "") else s.host
    p = argparse.ArgumentParser()
    p.add_argument("--target", default=f"{host}:{s.port}")
    p.add_argument("--timeout", type=float, default=3.0)
    p.add_argument("--ca", default=os.environ.get("D2R_HEALTHCHECK_CA"))
    p.add_argument(
        "--server-name", default=os.environ.get("D2R_HEALTHCHECK_SERVER_NAME", "localhost")
    )
    a = p.parse_args(argv)
    try:
        with _channel(a.target, s, a.ca, a.server_name) as ch:
            status = (
                health_pb2_grpc.HealthStub(ch)
                .Check(health_pb2.HealthCheckRequest(), timeout=a.timeout)
                .status
            )
    except grpc.RpcError as e:
        print(f"unhealthy: {e.code().name}", file=sys.stderr)
        return 1
    except OSError as e:
        print(f"unhealthy: cannot read TLS files: {e}", file=sys.stderr)
        return 1
    ok = status == health_pb2.HealthCheckResponse.SERVING
    print("SERVING" if ok else f"status {status}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
