"""A replica set on this machine behind a real nginx: what `d2r cluster up`, the scale-out
tests and the scale-out benchmark run.

    with LocalCluster(replicas=3, model=ckpt) as cl:
        RewardClient(cl.address)...          # through the proxy (consistent hash on session)
        cl.kill(0); cl.restart(1); cl.scale(4)

It needs no Docker daemon: the replicas are `d2r serve` child processes and the proxy is the
`nginx` binary (Debian: apt-get install nginx-light). LocalCluster plays the part of
Kubernetes' endpoints controller: a replica joins the proxy's ring once its `/ready` says
SERVING and leaves it before a planned stop; an unplanned death (SIGKILL) is left to the
proxy, which skips a replica that refuses connections.
"""

from __future__ import annotations

import socket
import tempfile
from pathlib import Path

from dream2reward.cluster.nginx import NginxProcess, ProxyLayout
from dream2reward.cluster.replica import ReplicaProcess
from dream2reward.foundations.errors import ClusterError


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class LocalCluster:
    def __init__(
        self,
        replicas: int = 3,
        model: str | Path | None = None,
        port: int = 0,
        first_replica_port: int | None = None,
        first_health_port: int | None = None,
        slots: int = 8,
        workdir: str | Path | None = None,
        serve_args: tuple[str, ...] = (),
    ):
        if not 1 <= replicas <= slots:
            raise ClusterError(f"replicas must be 1..{slots} (--slots), got {replicas}")
        self._tmp = None if workdir else tempfile.TemporaryDirectory(prefix="d2r-cluster-")
        # absolute: nginx reads relative paths in its config from its prefix, not from here
        self.workdir = Path(workdir or self._tmp.name).resolve()
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.port = port or free_port()

        def ports(first: int | None) -> list[int]:
            return [first + i if first else free_port() for i in range(slots)]

        grpc_ports, health_ports = ports(first_replica_port), ports(first_health_port)
        self.slots = [
            ReplicaProcess(
                f"r{i}",
                grpc_ports[i],
                health_ports[i],
                Path(model) if model else None,
                self.workdir / f"r{i}.log",
                serve_args,
            )
            for i in range(slots)
        ]
        self.active = replicas
        self.in_ring: list[str] = []  # names of the replicas the proxy hashes onto
        self.proxy = NginxProcess(self.workdir)

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    @property
    def replicas(self) -> list[ReplicaProcess]:
        return self.slots[: self.active]

    def layout(self) -> ProxyLayout:
        ups = tuple(r.address for r in self.slots if r.name in self.in_ring)
        return ProxyLayout(ups, self.address, str(self.workdir))

    # -- lifecycle --------------------------------------------------------------------------
    def start(self, timeout_s: float = 300.0) -> LocalCluster:
        for r in self.replicas:  # load the models side by side
            r.start()
        for r in self.replicas:
            r.wait_ready(timeout_s)
        self.in_ring = [r.name for r in self.replicas]
        self.proxy.start(self.layout())
        return self

    def stop(self) -> None:
        self.proxy.stop()
        for r in self.slots:
            r.terminate(30)
        if self._tmp is not None:
            self._tmp.cleanup()

    def __enter__(self) -> LocalCluster:
        try:
            return self.start()
        except BaseException:
            self.stop()
            raise

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- operations -------------------------------------------------------------------------
    def kill(self, i: int) -> None:
        """SIGKILL replica i, unannounced: the proxy skips it once a connect fails, and its
        sessions are rebuilt on the others by their clients' replay."""
        self.slots[i].kill()

    def restart(self, i: int, timeout_s: float = 300.0) -> int | None:
        """A planned restart of replica i: out of the ring, SIGTERM (it drains: its streams
        reconnect and replay elsewhere), start, back in the ring once SERVING. The exit code
        of the stopped process."""
        r = self.slots[i]
        self._set_ring([n for n in self.in_ring if n != r.name])
        code = r.terminate()
        r.start()
        r.wait_ready(timeout_s)
        self._set_ring([*self.in_ring, r.name])
        return code

    def scale(self, n: int, rebalance: bool = True, timeout_s: float = 300.0) -> None:
        """Grow to n replicas, each in the ring once SERVING. With `rebalance` the open streams
        are cut so they reconnect and hash over the new ring: a session that now hashes to a
        new replica is rebuilt there by its client's replay (without it, open streams stay
        where they are and only new ones use the new replicas)."""
        if not self.active <= n <= len(self.slots):
            raise ClusterError(f"can scale from {self.active} up to {len(self.slots)}, not {n}")
        new = self.slots[self.active : n]
        for r in new:
            r.start()
        for r in new:
            r.wait_ready(timeout_s)
        self.active = n
        self._set_ring([*self.in_ring, *(r.name for r in new)], cut_old=rebalance)

    def _set_ring(self, names: list[str], cut_old: bool = False) -> None:
        self.in_ring = names
        self.proxy.reload(self.layout(), cut_old)
