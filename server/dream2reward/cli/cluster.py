"""`d2r cluster up --replicas 3`: replicas of `d2r serve` behind nginx on this machine, until
Ctrl-C. Clients connect to the proxy (default localhost:50051); sessions stay on the replica
their `x-session-id` hashes to, and move by the client's replay when a replica goes away."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    from dream2reward.cli.options import add_inference_option

    p = sub.add_parser(
        "cluster",
        help="run replicas behind a consistent-hashing proxy (nginx) on this machine",
        description=__doc__.split("\n")[0],
    )
    p.add_argument("action", choices=["up"], help="start and run until Ctrl-C")
    p.add_argument("--replicas", type=int, default=3, help="replicas to start")
    p.add_argument("--model", type=Path, default=None, help="checkpoint (default: embedded)")
    p.add_argument("--port", type=int, default=50051, help="the proxy's gRPC port")
    p.add_argument("--first-replica-port", type=int, default=50061, help="replica i: this + i")
    p.add_argument(
        "--first-metrics-port", type=int, default=9201, help="replica i's /metrics and /ready"
    )
    p.add_argument("--slots", type=int, default=8, help="most replicas the proxy can take")
    p.add_argument("--workdir", type=Path, default=None, help="logs and the proxy config")
    add_inference_option(p)  # every replica's `d2r serve --set`
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import signal
    import threading

    from dream2reward.cluster.local_cluster import LocalCluster

    cluster = LocalCluster(
        args.replicas,
        args.model,
        args.port,
        args.first_replica_port,
        args.first_metrics_port,
        args.slots,
        args.workdir or Path("d2r-cluster"),
        serve_args=tuple(a for kv in args.set for a in ("--set", kv)),
    )
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"starting {args.replicas} replicas and nginx (logs in {cluster.workdir}) ...")
    with cluster:
        for r in cluster.replicas:
            print(f"  {r.name}: grpc {r.address}, metrics http://{r.host}:{r.health_port}/metrics")
        print(f"d2r cluster: serving on {cluster.address} (Ctrl-C stops)", flush=True)
        stop.wait()  # Ctrl-C: KeyboardInterrupt leaves the block, which stops everything
    return 0
