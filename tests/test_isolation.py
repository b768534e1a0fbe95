"""No client can hurt another: a frame that fails affects its own session only (the
scheduler, then a real server), a session has one owner, Health tells the truth."""

from __future__ import annotations

import logging
import threading
import time
import urllib.error
import urllib.request

import grpc
import numpy as np
import pytest
import torch
from grpc_health.v1 import health_pb2, health_pb2_grpc

from conftest import (
    EngineWrapper,
    moving_square,
    new_session,
    running_server,
    same,
    scrape,
    with_engine,
)
from dream2reward.serving.metrics import ServerMetrics
from dream2reward.serving.scheduler import Scheduler
from dream2reward_client import AsyncRewardClient, Episode, RewardClient, RewardServerError
from dream2reward_client.image import encode_png
from dream2reward_client.proto import pb, pb_grpc

MARK = (1, 2, 3)  # a pixel value that makes the patched encoder fail


def marked(frame: np.ndarray) -> np.ndarray:
    f = frame.copy()
    f[0, 0] = MARK
    return f


class FaultyEncoder(EngineWrapper):
    """The encoder raises for any batch holding a marked frame."""

    def encode(self, frames):
        if any(tuple(f[0, 0]) == MARK for f in frames):
            raise RuntimeError("simulated encoder failure")
        return super().encode(frames)


def test_a_failing_frame_fails_alone_in_its_batch(tiny_model):
    """Good sessions batched with a hostile one (frames the encoder chokes on, timestamps
    that overflow the grid, NaN) get exactly their offline rewards; the hostile session's
    other frames too, as if its failed frames had never been sent."""
    fps = tiny_model.config.fps
    scheduler = Scheduler(FaultyEncoder(tiny_model.engine), ServerMetrics(), max_queue_delay_ms=20)
    scheduler.start()
    clips = {i: moving_square(10, seed=i) for i in range(4)}
    good: dict[int, list] = {}
    try:
        sessions = {i: new_session(tiny_model, f"task {i}", f"good-{i}", 50) for i in clips}
        bad = new_session(tiny_model, "task x", "hostile", 50)
        bad_clip = moving_square(10, seed=9)
        outs: dict[int, list] = {i: [] for i in clips}
        hostile: list = []
        for k in range(10):  # each round: one frame per session, submitted together
            futs = {i: scheduler.submit(sessions[i], clips[i][k], k / fps) for i in clips}
            attack = [marked(bad_clip[k]), 1e307, float("nan")][k % 3]
            if isinstance(attack, np.ndarray):
                hostile.append(scheduler.submit(bad, attack, k / fps))
            else:
                hostile.append(scheduler.submit(bad, bad_clip[k], attack))
            hostile.append(scheduler.submit(bad, bad_clip[k], k / fps + 0.01))
            for i, f in futs.items():
                outs[i].append(f.result(60))
        hostile_out = [f.result(60) for f in hostile]
    finally:
        scheduler.stop()
    for i, clip in clips.items():
        assert all(o.error is None for o in outs[i])
        good[i] = [o.raw for o in outs[i]]
        assert same(good[i], tiny_model.score_episode(clip, f"task {i}").raw), i
    attacks, follow = hostile_out[0::2], hostile_out[1::2]
    assert all(o.error is not None for o in attacks)
    assert all(o.error is None for o in follow)
    ts = np.arange(10) / fps + 0.01
    ref = tiny_model.score_episode(bad_clip, "task x", timestamps=ts)
    assert same([o.raw for o in follow], ref.raw)


def test_a_failing_field_call_fails_only_its_request(tiny_model):
    bad_goal = tiny_model.engine.goal("bad")

    class FaultyField(EngineWrapper):  # fails any call holding the bad session's context
        def predict(self, history, goal):
            if any(torch.equal(g, bad_goal) for g in goal):
                raise RuntimeError("simulated field failure")
            return super().predict(history, goal)

    scheduler = Scheduler(FaultyField(tiny_model.engine), ServerMetrics(), precompute=False)
    scheduler.start()
    clip = moving_square(8)
    try:
        bad = new_session(tiny_model, "bad", "hostile", 50)
        good = new_session(tiny_model, "push", "good", 50)
        raws, errors = [], []
        for k, f in enumerate(clip):
            a = scheduler.submit(good, f, k / 10)
            b = scheduler.submit(bad, f, k / 10)
            raws.append(a.result(60).raw)
            errors.append(b.result(60).error)
    finally:
        scheduler.stop()
    assert same(raws, tiny_model.score_episode(clip, "push").raw)
    assert sum(e is not None for e in errors) == 6  # every scorable frame of the bad session


def test_an_internal_failure_is_a_frame_error_logged_with_the_session(tiny_model, caplog):
    with running_server(with_engine(tiny_model, FaultyEncoder(tiny_model.engine))) as srv:
        c = RewardClient(f"localhost:{srv.port}")
        clip = moving_square(6)
        with (
            caplog.at_level(logging.WARNING),
            c.stream(Episode(task="push", session_id="s-int")) as s,
        ):
            rs = [s.score(marked(f) if k == 3 else f) for k, f in enumerate(clip)]
        assert rs[3].error_code == "INTERNAL" and "ref=" in rs[3].error
        ref = rs[3].error.split("ref=")[1].split(")")[0]
        line = next(r for r in caplog.records if ref in r.getMessage())
        assert "s-int" in line.getMessage() and line.exc_info is not None
        assert all(r.error is None for k, r in enumerate(rs) if k != 3)
        text = urllib.request.urlopen(f"http://localhost:{srv.metrics_port}/metrics").read()
        assert b'd2r_frame_errors_total{code="INTERNAL"} 1.0' in text  # the stream went on
        assert b'd2r_rpc_errors_total{code="INTERNAL"} 0.0' in text
        c.close()


def test_two_clients_one_session_id(tiny_model):
    """The second client is refused with a typed error; the first keeps its exact rewards."""
    clip = moving_square(10)
    off = tiny_model.score_episode(clip, "push").raw
    with running_server(tiny_model) as srv:
        target = f"localhost:{srv.port}"
        a, b = RewardClient(target), RewardClient(target)
        with a.stream(Episode(task="push", session_id="shared")) as sa:
            first = [sa.score(f).raw for f in clip[:5]]
            t0 = time.monotonic()
            with pytest.raises(RewardServerError) as e:
                b.stream(Episode(task="push", session_id="shared")).__enter__()
            assert e.value.code == grpc.StatusCode.ALREADY_EXISTS and "owner" in e.value.message
            assert time.monotonic() - t0 < 10  # refused, not retried into a ping-pong

            async def async_b():
                async with (
                    AsyncRewardClient(target) as ab,
                    ab.stream(Episode(task="push", session_id="shared")),
                ):
                    pass

            import asyncio

            with pytest.raises(RewardServerError) as e:
                asyncio.run(async_b())
            assert e.value.code == grpc.StatusCode.ALREADY_EXISTS
            rest = [sa.score(f).raw for f in clip[5:]]
        assert same(first + rest, off)
        with b.stream(Episode(task="push", session_id="shared")) as sb:  # ended: free again
            assert same([sb.score(f).raw for f in clip], off)
        a.close()
        b.close()


def test_the_owner_token_takes_over_a_stale_connection(tiny_model):
    png = [encode_png(f) for f in moving_square(4)]
    with running_server(tiny_model) as srv:
        stub = pb_grpc.RewardServiceStub(grpc.insecure_channel(f"localhost:{srv.port}"))

        def req_iter(start, frames, hold: threading.Event | None = None):
            yield pb.ScoreRequest(start=start)
            for i, p in frames:
                yield pb.ScoreRequest(frame=pb.Frame(index=i, image=pb.Image(encoded=p)))
            if hold is not None:
                hold.wait(30)

        hold = threading.Event()
        old = stub.Score(
            req_iter(
                pb.EpisodeStart(task="push", session_id="tok", owner_token="T1"),
                [(0, png[0])],
                hold,
            )
        )
        assert next(old).started.session_id == "tok" and next(old).score.index == 0
        start = pb.EpisodeStart(task="push", session_id="tok", resume=True, owner_token="T2")
        t0 = time.monotonic()
        with pytest.raises(grpc.RpcError) as e:  # another token, while attached
            list(stub.Score(req_iter(start, [])))
        assert e.value.code() == grpc.StatusCode.ALREADY_EXISTS and time.monotonic() - t0 >= 0.9
        start.owner_token = "T1"  # the same stream reconnecting: takes over at once
        new = list(stub.Score(req_iter(start, [(1, png[1])])))
        assert new[0].started.next_index == 1 and new[1].score.index == 1
        hold.set()
        old.cancel()
        # issue 42's takeover: the owner's stream has ended (dropped, no EpisodeEnd), the
        # session is detached; its id alone does not resume it, nor another stream's token
        for token in ("", "T2"):
            start.owner_token = token
            with pytest.raises(grpc.RpcError) as e:
                list(stub.Score(req_iter(start, [(2, png[2])])))
            assert e.value.code() == grpc.StatusCode.PERMISSION_DENIED
            assert "owner_token" in e.value.details()
        start.owner_token = "T1"  # the owner, reconnecting: continues where it was
        back = list(stub.Score(req_iter(start, [(2, png[2])])))
        assert back[0].started.next_index == 2 and back[1].score.index == 2


def test_health_says_not_serving_while_the_model_is_stuck(tiny_model):
    class StuckEncoder(EngineWrapper):  # the encoder hangs for 2.5 s on a marked frame
        def encode(self, frames):
            if any(tuple(f[0, 0]) == MARK for f in frames):
                time.sleep(2.5)
            return super().encode(frames)

    stuck = with_engine(tiny_model, StuckEncoder(tiny_model.engine))
    with running_server(stuck, health_stall_s=0.5) as srv:
        health = health_pb2_grpc.HealthStub(grpc.insecure_channel(f"localhost:{srv.port}"))

        def status():
            return health.Check(health_pb2.HealthCheckRequest(), timeout=5).status

        def metric(name):
            return scrape(srv.metrics_port)[name, frozenset()]

        assert status() == health_pb2.HealthCheckResponse.SERVING and metric("d2r_serving") == 1
        c = RewardClient(f"localhost:{srv.port}")
        with c.stream(Episode(task="push")) as s:
            s.send(marked(moving_square(1)[0]))
            time.sleep(1.6)
            assert status() == health_pb2.HealthCheckResponse.NOT_SERVING
            assert metric("d2r_serving") == 0 and metric("d2r_model_stalls_total") == 1
            assert s.result().error is None
        time.sleep(1.2)
        assert status() == health_pb2.HealthCheckResponse.SERVING and metric("d2r_serving") == 1
        c.close()


def test_metrics_on_its_own_host_behind_the_token(tiny_model):
    with running_server(
        tiny_model, auth_tokens=["s3cret"], metrics_auth=True, metrics_host="127.0.0.1"
    ) as srv:
        url = f"http://127.0.0.1:{srv.metrics_port}/metrics"
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(url)
        assert e.value.code == 401
        with pytest.raises(RewardServerError):
            RewardClient(f"localhost:{srv.port}").info()  # a refused gRPC call, counted too
        req = urllib.request.Request(url, headers={"Authorization": "Bearer s3cret"})
        text = urllib.request.urlopen(req).read().decode()
        assert 'd2r_rpc_errors_total{code="UNAUTHENTICATED"} 2.0' in text


def test_a_wildcard_host_keeps_metrics_on_loopback_unless_asked(tiny_model):
    """Issue 42: `--host 0.0.0.0` opened /metrics on every interface too. Now /metrics stays
    on 127.0.0.1 unless --metrics-host names an address or --metrics-auth guards it."""
    with running_server(tiny_model, host="0.0.0.0") as srv:
        assert srv.metrics_host == "127.0.0.1"
        assert srv._http._httpd.server_address[0] == "127.0.0.1"
        assert (
            b"d2r_serving"
            in urllib.request.urlopen(f"http://127.0.0.1:{srv.metrics_port}/metrics").read()
        )
    with running_server(tiny_model, host="0.0.0.0", metrics_host="0.0.0.0") as srv:
        assert srv._http._httpd.server_address[0] == "0.0.0.0"
    with running_server(tiny_model, host="0.0.0.0", metrics_auth=True, auth_tokens=["t"]) as srv:
        assert srv._http._httpd.server_address[0] == "0.0.0.0"  # behind the token


def test_a_client_never_yields_rewards_on_frames_it_did_not_send(tiny_model):
    """Issue 42: after a drop, the session went on with another client's frame; resumed, the
    owner got rewards computed on it. The client now sees the server's next_index ahead of
    its own and rebuilds the episode from its own frames under a fresh session id."""
    clip = moving_square(8)
    off = tiny_model.score_episode(clip, "push").raw
    with running_server(tiny_model) as srv:
        stub = pb_grpc.RewardServiceStub(grpc.insecure_channel(f"localhost:{srv.port}"))
        client = RewardClient(f"localhost:{srv.port}")
        with client.stream(Episode(task="push", session_id="mine")) as s:
            first = [s.score(f).raw for f in clip[:4]]
            s._call.cancel()  # the owner's connection drops
            time.sleep(0.5)  # the server sees it: the session is detached
            start = pb.EpisodeStart(
                task="push", session_id="mine", resume=True, owner_token=s._core.token
            )  # a stream holding the owner's token (the id alone is refused, above)
            alien = encode_png(moving_square(8, seed=5)[4])
            injected = list(
                stub.Score(
                    iter(
                        [
                            pb.ScoreRequest(start=start),
                            pb.ScoreRequest(frame=pb.Frame(index=4, image=pb.Image(encoded=alien))),
                        ]
                    )
                )
            )
            assert injected[1].score.index == 4
            rest = [s.score(f).raw for f in clip[4:]]
            assert s.session_id != "mine"  # rebuilt elsewhere, from its own frames
        assert same(first + rest, off)
        client.close()


def test_no_reward_is_served_before_health_says_serving(tiny_model):
    """Issue 42: a restarted server answered a Score call ~2.5 s before its health said
    SERVING (during warm-up). Now such a call is UNAVAILABLE, which the client retries."""
    import asyncio

    from dream2reward.serving import ServerSettings
    from dream2reward.serving.server import RewardServer

    warming = threading.Event()

    class SlowWarmUp(EngineWrapper):
        def warm_up(self):
            warming.set()
            time.sleep(2.0)
            self.inner.warm_up()

    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    server = RewardServer(
        ServerSettings(port=0, metrics_port=0),
        with_engine(tiny_model, SlowWarmUp(tiny_model.engine)),
    )
    started = asyncio.run_coroutine_threadsafe(server.start(), loop)
    try:
        assert warming.wait(60)  # the gRPC port is open, the model is warming up
        channel = grpc.insecure_channel(f"localhost:{server.port}")
        health = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest())
        assert health.status == health_pb2.HealthCheckResponse.NOT_SERVING
        stub = pb_grpc.RewardServiceStub(channel)
        with pytest.raises(grpc.RpcError) as e:
            list(stub.Score(iter([pb.ScoreRequest(start=pb.EpisodeStart(task="push"))])))
        assert e.value.code() == grpc.StatusCode.UNAVAILABLE and "warming up" in e.value.details()
        client = RewardClient(f"localhost:{server.port}")  # retries until it is ready
        with client.stream(Episode(task="push")) as s:
            assert s.score(moving_square(1)[0]).index == 0
        assert started.done()  # the reward came after start() had set SERVING
        client.close()
    finally:
        started.result(60)
        asyncio.run_coroutine_threadsafe(server.stop(0.5), loop).result(60)
        loop.call_soon_threadsafe(loop.stop)
        thread.join(10)
