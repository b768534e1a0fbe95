"""Assembling and running the server: the servicer, health and reflection services, TLS and
auth, keepalive and message limits, Prometheus, the session reaper, graceful shutdown.

Ports: both are bound exclusively (no SO_REUSEPORT) before the model is loaded; a port in use
is a one-line StartupError.
Health: NOT_SERVING until the model is loaded and warmed up (every network traced at every
call size it will see, Engine.warm_up; a Score or ScoreEpisode call before then is UNAVAILABLE,
which the client retries), SERVING after, NOT_SERVING while one model call has
been running for `health_stall_s`, and again as soon as shutdown starts.
Shutdown (SIGTERM): open streams finish the frame in hand and end with UNAVAILABLE
("reconnect and resume"), then the server stops after at most `shutdown_grace_s`.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import signal
import socket
import threading

import grpc
import grpc.aio
import torch
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from dream2reward.model.checkpoint import inference_config, read_config
from dream2reward.model.reward_model import RewardModel, default_model_path
from dream2reward.serving.auth import BearerTokenInterceptor
from dream2reward.serving.errors import StartupError
from dream2reward.serving.metrics import ServerMetrics
from dream2reward.serving.metrics_http import MetricsHTTP
from dream2reward.serving.ports import check_free
from dream2reward.serving.reporting import ErrorReporter
from dream2reward.serving.scheduler import Scheduler
from dream2reward.serving.service import RewardServicer
from dream2reward.serving.session_store import SessionStore
from dream2reward.serving.settings import ServerSettings
from dream2reward_client.proto import pb, pb_grpc

log = logging.getLogger("dream2reward.serving")
SERVICE = pb.DESCRIPTOR.services_by_name["RewardService"].full_name


class RewardServer:
    """One server process: `await start()`, `port`, `metrics_port`, `await stop()`."""

    def __init__(self, settings: ServerSettings, model: RewardModel | None = None):
        self.settings = settings
        self.model = model
        self.metrics = ServerMetrics(settings.reward_metric_tasks, settings.metric_task_names)
        self.report = ErrorReporter(self.metrics)
        self.port = settings.port
        self.metrics_port: int | None = None
        self.serving = False
        self._server: grpc.aio.Server | None = None
        self._tasks: list[asyncio.Task] = []
        self._http: MetricsHTTP | None = None

    def _denied(self, method: str, session: str | None) -> None:
        self.report.rpc("UNAUTHENTICATED", f"refused {method}: missing or invalid token", session)

    def _check_inference(self) -> None:
        """`inference` overrides, checked against the checkpoint's config before any port is
        bound or weights read: an unknown setting or a bad value is one line, at once (what
        needs the weights, a progress head for progress_weight, is checked at load)."""
        s = self.settings
        if not s.inference:
            return
        if self.model is not None:
            raise StartupError(
                f"inference overrides {s.inference} (--set, D2R_INFERENCE or the YAML's "
                "`inference:`) apply when the server loads its model: load it with "
                "RewardModel.load(inference=...) instead of passing a loaded one"
            )
        inference_config(read_config(s.model or default_model_path())[0], s.inference)

    async def start(self) -> None:
        s = self.settings
        self._check_inference()
        deny = self._denied
        interceptors = [BearerTokenInterceptor(s.auth_tokens, deny)] if s.auth_tokens else []
        self._server = grpc.aio.server(
            interceptors=interceptors,
            options=[
                ("grpc.so_reuseport", 0),  # a second server on this port fails, not shares
                ("grpc.max_receive_message_length", s.max_message_bytes),
                ("grpc.max_send_message_length", s.max_message_bytes),
                ("grpc.keepalive_time_ms", int(s.keepalive_time_s * 1000)),
                ("grpc.keepalive_timeout_ms", int(s.keepalive_timeout_s * 1000)),
                ("grpc.http2.min_ping_interval_without_data_ms", 5000),
                ("grpc.keepalive_permit_without_calls", 1),
            ],
        )
        self.health = health.aio.HealthServicer()
        health_pb2_grpc.add_HealthServicer_to_server(self.health, self._server)
        await self._set_health(health_pb2.HealthCheckResponse.NOT_SERVING)
        reflection.enable_server_reflection(
            (
                SERVICE,
                health_pb2.DESCRIPTOR.services_by_name["Health"].full_name,
                reflection.SERVICE_NAME,
            ),
            self._server,
        )
        try:
            self._bind()
        except StartupError:
            await self._release()  # a port already bound
            raise
        # loading and warm-up happen off the event loop, before SERVING
        loop = asyncio.get_running_loop()
        if self.model is None:
            load = functools.partial(RewardModel.load, s.model, inference=s.inference or None)
            try:
                self.model = await loop.run_in_executor(None, load)
            except BaseException:
                await self._release()  # a checkpoint that will not load
                raise
        engine = self.model.engine
        # the model's trained and calibrated tasks are registered names too: their text may
        # appear as a label (the trained ones also where a calibration was dropped)
        trained = self.model.meta.get("tasks", [])
        self.metrics.register_tasks([*trained, *(t for t in engine.calibration.stats if t != "*")])
        # reported in ModelInfo: rewards are bitwise reproducible for a given thread count
        engine.threads = s.torch_threads
        torch.set_num_threads(s.torch_threads)
        self.scheduler = Scheduler(
            engine, self.metrics, s.max_batch_size, s.max_queue_delay_ms, s.batching, s.precompute
        )
        self.store = SessionStore(
            s.max_sessions, s.session_ttl_s, self.metrics, per_client=s.max_sessions_per_client
        )
        # probe the batch-invariant call sizes off the event loop (ModelInfo reports them)
        await loop.run_in_executor(None, engine.field_sizes)
        await loop.run_in_executor(None, engine.encoder_sizes)
        server_id = s.replica_id or f"{socket.gethostname()}:{self.port}"
        self.servicer = RewardServicer(
            self.model, self.scheduler, self.store, s, self.metrics, self.report, server_id
        )
        self.metrics.set_build_info(self.servicer.info)
        pb_grpc.add_RewardServiceServicer_to_server(self.servicer, self._server)
        await self._server.start()
        await loop.run_in_executor(None, engine.warm_up)  # probes and traces every call size
        self.scheduler.start()
        self._tasks = [asyncio.create_task(self._reap()), asyncio.create_task(self._watch())]
        self.servicer.ready.set()  # rewards from here on, and health says so
        await self._set_health(health_pb2.HealthCheckResponse.SERVING)
        log.info(
            "serving %s on %s (metrics :%s)",
            self.servicer.info.model_version,
            self.port,
            self.metrics_port,
        )

    async def _release(self) -> None:
        """Free the ports of a server that will not serve. A gRPC server that was never started
        keeps its bound port through stop(): it is started to be stopped."""
        await self._server.start()
        await self._server.stop(None)
        if self._http:
            self._http.shutdown()
            self._http = None

    def _bind(self) -> None:
        """Both ports, exclusively, or a one-line StartupError (before the model loads)."""
        s = self.settings
        check_free(s.host, s.port, "port")
        address = f"{s.host}:{s.port}"
        try:
            self.port = (
                self._server.add_secure_port(address, self._credentials())
                if s.tls
                else self._server.add_insecure_port(address)
            )
        except RuntimeError:
            raise StartupError(
                f"cannot listen on {address} (in use, or not an address of this machine); "
                "choose another --port or --host"
            ) from None
        if s.metrics_port >= 0:
            tokens = s.auth_tokens if s.metrics_auth else None
            deny = lambda: self._denied("/metrics", None)  # noqa: E731
            self._http = MetricsHTTP(
                self.metrics.registry,
                self.metrics_host,
                s.metrics_port,
                tokens,
                deny,
                ready=lambda: self.serving,
            )
            self.metrics_port = self._http.port

    @property
    def metrics_host(self) -> str:
        """Where /metrics listens: `metrics_host`, else `host`, except that a wildcard host
        (0.0.0.0, ::) without `metrics_auth` keeps /metrics on loopback: the gRPC port open to
        every interface does not open the metrics to them too (pass --metrics-host 0.0.0.0
        for a Prometheus on another machine, or --metrics-auth)."""
        s = self.settings
        if s.metrics_host:
            return s.metrics_host
        if s.host.strip("[]") in ("0.0.0.0", "::", "") and not s.metrics_auth:
            return "127.0.0.1"
        return s.host

    def _credentials(self) -> grpc.ServerCredentials:
        s = self.settings
        try:
            key, cert = s.tls_key.read_bytes(), s.tls_cert.read_bytes()
            ca = s.tls_client_ca.read_bytes() if s.tls_client_ca else None
        except (OSError, AttributeError) as e:
            raise StartupError(f"cannot read the TLS files (tls_cert, tls_key): {e}") from None
        return grpc.ssl_server_credentials(
            [(key, cert)], root_certificates=ca, require_client_auth=ca is not None
        )

    async def _set_health(self, status) -> None:
        self.serving = status == health_pb2.HealthCheckResponse.SERVING  # for /ready
        self.metrics.serving.set(self.serving)
        for name in ("", SERVICE):
            await self.health.set(name, status)

    async def _reap(self) -> None:
        interval = min(5.0, self.settings.session_ttl_s / 4)
        while True:
            await asyncio.sleep(interval)
            self.store.reap()

    async def _watch(self) -> None:
        """Health tells the truth about the model: NOT_SERVING while one model call has run
        longer than `health_stall_s`, SERVING again once it is done."""
        limit = self.settings.health_stall_s
        stalled = False
        while True:
            await asyncio.sleep(min(1.0, limit / 4))
            busy = self.scheduler.busy_for()
            if not stalled and busy > limit:
                stalled = True
                self.metrics.stalls.inc()
                log.warning("model call running for %.1fs; NOT_SERVING", busy)
                await self._set_health(health_pb2.HealthCheckResponse.NOT_SERVING)
            elif stalled and busy <= limit and not self.servicer.shutting_down.is_set():
                stalled = False
                log.warning("model calls run again; SERVING")
                await self._set_health(health_pb2.HealthCheckResponse.SERVING)

    async def stop(self, grace: float | None = None, delay: float | None = None) -> None:
        """Graceful: NOT_SERVING, tell open streams, drain, stop. During the drain (`delay`,
        `shutdown_delay_s`, or until the last stream is gone, within `grace`) the port stays
        open: health answers NOT_SERVING, so load balancers and probes see the replica leave,
        and a new call gets UNAVAILABLE "retry on another replica"; then gRPC stops."""
        s = self.settings
        grace = s.shutdown_grace_s if grace is None else grace
        delay = min(grace, s.shutdown_delay_s if delay is None else delay)
        with contextlib.suppress(Exception):
            await self._set_health(health_pb2.HealthCheckResponse.NOT_SERVING)
        if hasattr(self, "servicer"):
            self.servicer.shutting_down.set()
        for task in self._tasks:
            task.cancel()
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        while hasattr(self, "servicer") and loop.time() - t0 < grace:
            if loop.time() - t0 >= delay and not self.servicer.streams:
                break
            await asyncio.sleep(0.02)
        if self._server:
            await self._server.stop(max(0.0, grace - (loop.time() - t0)))
        if hasattr(self, "scheduler"):
            self.scheduler.stop()
        if hasattr(self, "servicer"):
            self.servicer.goals.close()
        if self._http:
            self._http.shutdown()

    async def wait(self) -> None:
        await self._server.wait_for_termination()


async def serve(settings: ServerSettings) -> None:
    """Run until SIGTERM / SIGINT, then shut down gracefully."""
    server = RewardServer(settings)
    await server.start()
    print(
        f"d2r serve: {server.servicer.info.model_version} on {settings.host}:{server.port}"
        + (
            f", metrics on {server.metrics_host}:{server.metrics_port}/metrics"
            if server.metrics_port
            else ""
        ),
        flush=True,
    )
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    await stop.wait()
    print("d2r serve: shutting down (draining open streams)", flush=True)
    await server.stop()


@contextlib.contextmanager
def background_server(model: RewardModel, settings: ServerSettings, start_timeout_s: float = 120):
    """A started RewardServer whose event loop runs on a background thread (benchmarks,
    tests, notebooks); `server.loop` is that loop. Stops the server on exit."""
    loop = asyncio.new_event_loop()
    server = RewardServer(settings, model)
    thread = threading.Thread(target=loop.run_forever, name="d2r-loop", daemon=True)
    thread.start()
    try:
        asyncio.run_coroutine_threadsafe(server.start(), loop).result(start_timeout_s)
        server.loop = loop
        yield server
        asyncio.run_coroutine_threadsafe(server.stop(0.5, delay=0), loop).result(60)
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(10)
