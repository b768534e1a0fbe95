"""The gRPC server through a real localhost channel and the real client."""

from __future__ import annotations

import asyncio
import math
import threading
import time
import typing
import urllib.request

import grpc
import numpy as np
import pytest
import torch
from grpc_health.v1 import health_pb2, health_pb2_grpc

from conftest import free_port, moving_square, running_server, same, scrape
from dream2reward.model.checkpoint import motion_floor
from dream2reward_client import (
    AsyncRewardClient,
    Episode,
    ImageEncoding,
    InvalidFrameError,
    Retry,
    RewardClient,
    RewardServerError,
)
from dream2reward_client.image import encode_png
from dream2reward_client.proto import pb, pb_grpc

FRAMES = moving_square(14)


@pytest.fixture(scope="module")
def server(tiny_model):
    with running_server(tiny_model, metric_task_names=["push the square"]) as s:
        yield s


@pytest.fixture(scope="module")
def offline(tiny_model):
    return tiny_model.score_episode(FRAMES, "push the square")


@pytest.fixture
def client(server):
    with RewardClient(f"localhost:{server.port}", retry=Retry(initial_backoff_s=0.05)) as c:
        yield c


def test_model_info_handshake(client, tiny_model):
    info = client.info()
    assert info.history == 4 and info.horizon == 2 and info.fps == tiny_model.config.fps
    assert info.latent_shape == (112, 4, 4) and info.input_size == 64
    assert info.limits["max_sessions"] == 1024 and info.precompute and info.batching
    eng = tiny_model.engine  # what determinism depends on, over the wire
    assert info.field_call_sizes == (eng.field_sizes().lo, eng.field_sizes().hi)
    assert info.encoder_call_sizes == (eng.encoder_sizes().lo, eng.encoder_sizes().hi)
    assert info.torch_version == torch.__version__ and info.threads == eng.threads
    r = tiny_model.config.reward  # the constants the reward is computed with, and why
    assert info.reward == {
        "eps_num": r.eps_num,
        "tau_m": r.tau_m,
        "lambda_pen": r.lambda_pen,
        "eps_rest": r.eps_rest,
    }
    assert info.flow_target == tiny_model.config.target.value
    assert info.motion_floor == motion_floor(tiny_model.meta) == 0.25
    # where the reward is trusted: a checkpoint from before the record was trained on `corner`
    assert info.training.viewpoints == ("corner",) and info.training.tasks == ()
    assert info.tasks is info.training.tasks  # the known tasks, at the top too


@pytest.mark.parametrize("fmt", ["png", "raw"])
def test_streamed_equals_offline_exactly(server, offline, fmt):
    c = RewardClient(f"localhost:{server.port}", encoding=ImageEncoding(format=fmt))
    with c, c.stream(Episode(task="push the square")) as s:
        results = [s.score(f) for f in FRAMES]
    assert [r.index for r in results] == list(range(len(FRAMES)))
    assert [r.ready for r in results] == list(offline.valid)
    assert same([r.raw for r in results], offline.raw)
    assert same([r.angular for r in results], offline.angular)
    assert same([r.magnitude for r in results], offline.magnitude)
    assert same([r.log_ratio for r in results], offline.log_ratio)
    assert all(r.error is None and r.server_ms > 0 for r in results)


def test_streamed_equals_offline_with_the_default_models_readout(tmp_path):
    """A longer horizon and the rest coordinate (as the default model serves) stream bitwise
    as scored offline, and the handshake says so."""
    from conftest import tiny_config, write_tiny_checkpoint
    from dream2reward import RewardModel
    from dream2reward.model.reward import RewardParams

    cfg = tiny_config(horizon=8, reward=RewardParams(eps_num=3.0, eps_rest=3.0))
    model = RewardModel.load(write_tiny_checkpoint(tmp_path / "m", cfg))
    offline = model.score_episode(FRAMES, "push the square")
    assert offline.valid.sum() == len(FRAMES) - 8
    with running_server(model) as srv, RewardClient(f"localhost:{srv.port}") as c:
        info = c.info()
        assert info.horizon == 8 and info.reward["eps_rest"] == info.reward.eps_rest == 3.0
        with c.stream(Episode(task="push the square")) as s:
            results = list(s.score_many(FRAMES))
    assert [r.ready for r in results] == list(offline.valid)
    assert same([r.raw for r in results], offline.raw)
    assert same([r.angular for r in results], offline.angular)


def test_streamed_equals_offline_on_onnx_runtime_with_a_one_step_field(tmp_path):
    """The default model's numerics (its encoder on ONNX Runtime, a distilled one-step field)
    keep the contract: every frame streamed is bitwise the frame scored offline."""
    from conftest import onnx_checkpoint
    from dream2reward import RewardModel

    model = RewardModel.load(onnx_checkpoint(tmp_path / "m"))
    offline = model.score_episode(FRAMES, "push the square")
    with running_server(model) as srv, RewardClient(f"localhost:{srv.port}") as c:
        s = c.stream(Episode(task="push the square"))
        with s:
            results = list(s.score_many(FRAMES))
    assert [r.ready for r in results] == list(offline.valid)
    assert same([r.raw for r in results], offline.raw)
    assert same([r.magnitude for r in results], offline.magnitude)


def test_a_spaced_out_history_streams_and_resumes_as_offline(tmp_path):
    """A model whose context latents are 3 grid steps apart: the handshake reports the
    stride, and a session rebuilt on a fresh server from the client's kept frames (it must
    keep (H - 1)·s + h + 1 of them, not H + h) scores bitwise as offline."""
    from conftest import tiny_config, write_tiny_checkpoint
    from dream2reward import RewardModel

    model = RewardModel.load(write_tiny_checkpoint(tmp_path / "m", tiny_config(history_stride=3)))
    frames = moving_square(30)
    offline = model.score_episode(frames, "push the square")
    c = None
    try:
        with running_server(model) as a:
            port = a.port
            retry = Retry(attempts=20, initial_backoff_s=0.05)
            c = RewardClient(f"localhost:{port}", retry=retry)
            info = c.info()
            assert info.history_stride == 3 and info.context_span == 3 * 3 + 2 + 1
            s = c.stream(Episode(task="push the square")).__enter__()
            first = [s.score(f) for f in frames[:20]]
        with running_server(model, port=port):  # a fresh server: the session is replayed
            rest = [s.score(f) for f in frames[20:]]
            s.close()
    finally:
        if c is not None:
            c.close()
    assert s.reconnects >= 1
    results = first + rest
    assert [r.ready for r in results] == list(offline.valid)
    assert same([r.raw for r in results], offline.raw)


def test_pipelined_and_encoded_bytes(client, offline):
    with client.stream(Episode(task="push the square")) as s:
        results = list(s.score_many([encode_png(f) for f in FRAMES], ahead=5))
    assert same([r.raw for r in results], offline.raw)


def test_async_client_same_surface(server, offline):
    async def go():
        async with AsyncRewardClient(f"localhost:{server.port}") as c:
            info = await c.info()
            async with c.stream(Episode(task="push the square")) as s:
                one = [await s.score(f) for f in FRAMES[:3]]
                rest = [r async for r in s.score_many(FRAMES[3:], ahead=4)]
            ep = await c.score_episode(FRAMES, "push the square")
            return info, one + rest, ep

    info, results, ep = asyncio.run(go())
    assert info.horizon == 2
    assert same([r.raw for r in results], offline.raw)
    assert same(ep.raw, offline.raw)


def test_score_episode_unary(client, offline, tiny_model):
    ep = client.score_episode(FRAMES, "push the square")
    assert same(ep.raw, offline.raw) and ep.mean_raw == pytest.approx(offline.mean_raw)
    ts = np.arange(len(FRAMES)) / 20.0  # 20 Hz onto the 10 fps grid
    ep2 = client.score_episode(FRAMES, "push the square", timestamps=ts)
    off2 = tiny_model.score_episode(FRAMES, "push the square", timestamps=ts)
    assert same(ep2.raw, off2.raw) and [r.grid_step for r in ep2.results] == list(off2.grid_step)


def test_resampled_stream_matches_offline(client, tiny_model):
    ts = np.arange(len(FRAMES)) / 30.0  # 30 Hz stream on a 10 fps model grid
    off = tiny_model.score_episode(FRAMES, "push", timestamps=ts)
    with client.stream(Episode(task="push")) as s:
        res = [s.score(f, t) for f, t in zip(FRAMES, ts, strict=True)]
    assert same([r.raw for r in res], off.raw)
    assert [r.grid_step for r in res] == list(off.grid_step)


def test_16_concurrent_streams(server, tiny_model):
    clips = {i: moving_square(10 + i % 4, seed=i) for i in range(16)}
    tasks = {i: f"task {i % 3}" for i in clips}
    out: dict[int, list] = {}

    def worker(i):
        with RewardClient(f"localhost:{server.port}") as c, c.stream(Episode(task=tasks[i])) as s:
            out[i] = [s.score(f).raw for f in clips[i]]

    threads = [threading.Thread(target=worker, args=(i,)) for i in clips]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert len(out) == 16
    for i in clips:
        assert same(out[i], tiny_model.score_episode(clips[i], tasks[i]).raw), i
    text = urllib.request.urlopen(f"http://localhost:{server.metrics_port}/metrics").read().decode()
    sums = {
        line.split()[0]: float(line.split()[1])
        for line in text.splitlines()
        if line.startswith("d2r_batch_size_") and 'op="encode"' in line
    }
    assert sums['d2r_batch_size_sum{op="encode"}'] > sums['d2r_batch_size_count{op="encode"}']


def test_resume_after_client_disconnect(client, offline):
    sid = "resume-me"
    s = client.stream(Episode(task="push the square", session_id=sid)).__enter__()
    first = [s.score(f).raw for f in FRAMES[:8]]
    s._abandon()  # the connection drops without EpisodeEnd
    with pytest.raises(RewardServerError) as e:  # its id alone is no claim on it (issue 42)
        client.stream(Episode(task="push the square", session_id=sid)).__enter__()
    assert e.value.code == grpc.StatusCode.PERMISSION_DENIED and "owner_token" in e.value.message
    again = Episode(task="push the square", session_id=sid, owner_token=s.owner_token)
    with client.stream(again) as s2:
        rest = [s2.score(f).raw for f in FRAMES[8:]]
    assert same(first + rest, offline.raw)


def test_a_client_that_vanishes_mid_stream_leaves_no_error_in_the_log(client, caplog):
    """A dropped stream (a worker killed, a vector env never closed) ends the call quietly: the
    server's pending read of the next request is retrieved, not logged as 'Task exception was
    never retrieved ... StopAsyncIteration' when it is collected."""
    import gc

    for i in range(4):
        s = client.stream(Episode(task="push the square", session_id=f"vanish-{i}")).__enter__()
        s.score(FRAMES[0])
        s._abandon()
    time.sleep(1.0)
    gc.collect()
    time.sleep(0.2)
    assert not [r for r in caplog.records if "never retrieved" in r.getMessage()]


def test_resume_after_server_restart(tiny_model, offline):
    with running_server(tiny_model) as a:
        port = a.port
        c = RewardClient(f"localhost:{port}", retry=Retry(attempts=20, initial_backoff_s=0.05))
        s = c.stream(Episode(task="push the square")).__enter__()
        first = [s.score(f).raw for f in FRAMES[:8]]
    with running_server(tiny_model, port=port):  # a fresh server: the session is gone
        rest = [s.score(f).raw for f in FRAMES[8:]]
        s.close()
    assert s.reconnects >= 1
    assert same(first + rest, offline.raw)
    c.close()


def test_ttl_eviction_and_replay(tiny_model, offline):
    with running_server(tiny_model, session_ttl_s=0.4) as srv:
        c = RewardClient(f"localhost:{srv.port}", retry=Retry(initial_backoff_s=0.05))
        with c.stream(Episode(task="push the square")) as s:
            first = [s.score(f).raw for f in FRAMES[:7]]
            sid = s.session_id
            time.sleep(1.2)  # idle past the TTL: the reaper evicts the session
            assert sid not in srv.store.sessions
            rest = [s.score(f).raw for f in FRAMES[7:]]
            assert s.reconnects == 1
        assert same(first + rest, offline.raw)
        stub = pb_grpc.RewardServiceStub(c._channel)
        with pytest.raises(grpc.RpcError) as e:
            list(
                stub.Score(
                    iter(
                        [
                            pb.ScoreRequest(
                                start=pb.EpisodeStart(
                                    session_id="never-seen", task="x", resume=True
                                )
                            )
                        ]
                    )
                )
            )
        assert e.value.code() == grpc.StatusCode.NOT_FOUND and "unknown" in e.value.details()
        # the evicted session is a ttl close; its replay, ended by the client, a normal one
        closed = scrape(srv.metrics_port)
        assert closed["d2r_sessions_closed_total", frozenset({("reason", "ttl")})] == 1
        assert closed["d2r_sessions_closed_total", frozenset({("reason", "ended")})] == 1
        c.close()


def test_max_sessions(tiny_model):
    with running_server(tiny_model, max_sessions=2) as srv:
        c = RewardClient(f"localhost:{srv.port}", retry=Retry(budget_s=0.5))
        a = c.stream(Episode(task="a")).__enter__()
        b = c.stream(Episode(task="b")).__enter__()
        with pytest.raises(RewardServerError) as e:  # retried for the budget, then refused
            c.stream(Episode(task="c")).__enter__()
        assert e.value.code == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert "EpisodeEnd" in e.value.message and "max_sessions" in e.value.message
        assert "gave up after" in e.value.message
        a.close()  # EpisodeEnd frees a slot
        with c.stream(Episode(task="c")) as s3:
            assert s3.score(FRAMES[0]).index == 0
        b.close()
        c.close()


def _raw_stream(client, requests):
    stub = pb_grpc.RewardServiceStub(client._channel)
    return list(stub.Score(iter(requests)))


def _frame(i, **image):
    return pb.ScoreRequest(frame=pb.Frame(index=i, image=pb.Image(**image)))


def test_bad_frames_get_per_frame_errors_and_the_stream_survives(client):
    good = encode_png(FRAMES[0])
    raw = pb.RawImage(
        data=FRAMES[0].tobytes(), height=64, width=64, channels=3, dtype=pb.DTYPE_UINT8
    )
    nan = np.full((4, 4, 3), np.nan, np.float32)
    cases = [
        ("UNDECODABLE", {"encoded": b"\x89PNG\r\n\x1a\n" + b"\x00" * 40}),
        ("UNDECODABLE", {"encoded": b"hello"}),
        (
            "BAD_SHAPE",
            {
                "raw": pb.RawImage(
                    data=b"\x00" * 10, height=2, width=2, channels=3, dtype=pb.DTYPE_UINT8
                )
            },
        ),
        (
            "BAD_SHAPE",
            {
                "raw": pb.RawImage(
                    data=b"\x00" * 16, height=2, width=2, channels=4, dtype=pb.DTYPE_UINT8
                )
            },
        ),
        ("BAD_DTYPE", {"raw": pb.RawImage(data=b"\x00" * 12, height=2, width=2, channels=3)}),
        (
            "NOT_FINITE",
            {
                "raw": pb.RawImage(
                    data=nan.tobytes(), height=4, width=4, channels=3, dtype=pb.DTYPE_FLOAT32
                )
            },
        ),
        (
            "TOO_LARGE",
            {
                "raw": pb.RawImage(
                    data=b"", height=5000, width=5000, channels=3, dtype=pb.DTYPE_UINT8
                )
            },
        ),
        ("TOO_LARGE", {"encoded": encode_png(np.zeros((2100, 2100, 3), np.uint8))}),
        ("MISSING_IMAGE", {}),
    ]
    reqs = [pb.ScoreRequest(start=pb.EpisodeStart(task="push"))]
    for i, (_, image) in enumerate(cases):
        reqs.append(_frame(i, **image))
    n = len(cases)
    reqs += [_frame(n, raw=raw), _frame(n - 3, encoded=good), _frame(n + 1, encoded=good)]
    reqs.append(
        pb.ScoreRequest(frame=pb.Frame(index=n + 2, timestamp=0.0, image=pb.Image(encoded=good)))
    )
    out = _raw_stream(client, reqs)
    assert out[0].WhichOneof("kind") == "started"
    scores = [r.score for r in out[1:]]
    for s, (code, _) in zip(scores, cases, strict=False):
        assert pb.FrameError.Code.Name(s.error.code) == code and not s.ready
        assert s.error.message and math.isnan(s.raw)
    assert not scores[n].HasField("error")  # the stream is still usable
    assert pb.FrameError.Code.Name(scores[n + 1].error.code) == "OUT_OF_ORDER"  # older index
    assert not scores[n + 2].HasField("error")
    assert pb.FrameError.Code.Name(scores[n + 3].error.code) == "OUT_OF_ORDER"  # timestamp


def test_a_resent_index_gets_the_same_answer(client):
    good = [encode_png(f) for f in FRAMES[:4]]
    reqs = [pb.ScoreRequest(start=pb.EpisodeStart(task="push"))]
    reqs += [_frame(i, encoded=g) for i, g in enumerate(good)] + [_frame(3, encoded=good[3])]
    out = [r.score for r in _raw_stream(client, reqs)[1:]]
    assert out[3].ready and out[4] == out[3]  # idempotent retransmission, not recomputed


def test_protocol_violations_end_the_call_with_a_status(client):
    def status(reqs):
        with pytest.raises(grpc.RpcError) as e:
            _raw_stream(client, reqs)
        return e.value.code(), e.value.details()

    code, msg = status([_frame(0, encoded=encode_png(FRAMES[0]))])
    assert code == grpc.StatusCode.FAILED_PRECONDITION and "EpisodeStart" in msg
    code, msg = status([pb.ScoreRequest(start=pb.EpisodeStart(task=" "))])
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "task" in msg
    code, msg = status(
        [
            pb.ScoreRequest(start=pb.EpisodeStart(task="a")),
            pb.ScoreRequest(start=pb.EpisodeStart(task="b")),
        ]
    )
    assert code == grpc.StatusCode.FAILED_PRECONDITION and "EpisodeEnd" in msg
    code, msg = status([pb.ScoreRequest(start=pb.EpisodeStart(task="a", resume=True))])
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "session_id" in msg
    code, msg = status([pb.ScoreRequest(start=pb.EpisodeStart(task="a", fps=-1))])
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "fps" in msg
    assert "Traceback" not in msg


def test_batching_and_precompute_can_be_switched_off(tiny_model, offline):
    with running_server(tiny_model, batching=False, precompute=False) as srv:
        c = RewardClient(f"localhost:{srv.port}")
        info = c.info()
        assert not info.batching and not info.precompute
        with c.stream(Episode(task="push the square")) as s:
            raws = [s.score(f).raw for f in FRAMES]
        assert same(raws, offline.raw)
        text = urllib.request.urlopen(f"http://localhost:{srv.metrics_port}/metrics").read()
        assert b'd2r_batch_size_bucket{le="1.0",op="encode"} 14.0' in text
        c.close()


def test_auth(tiny_model):
    with running_server(tiny_model, auth_tokens=["s3cret"]) as srv:
        target = f"localhost:{srv.port}"
        with pytest.raises(RewardServerError) as e:
            RewardClient(target).info()
        assert e.value.code == grpc.StatusCode.UNAUTHENTICATED and "Bearer" in e.value.message
        with pytest.raises(RewardServerError) as e:
            RewardClient(target, token="wrong").info()
        assert e.value.code == grpc.StatusCode.UNAUTHENTICATED
        c = RewardClient(target, token="s3cret")
        with c.stream(Episode(task="push")) as s:
            assert s.score(FRAMES[0]).index == 0
        health = health_pb2_grpc.HealthStub(grpc.insecure_channel(target))  # probes need no token
        assert health.Check(health_pb2.HealthCheckRequest()).status == 1


def test_health_and_graceful_shutdown(tiny_model):
    with running_server(tiny_model) as srv:
        ch = grpc.insecure_channel(f"localhost:{srv.port}")
        health = health_pb2_grpc.HealthStub(ch)
        svc = "dream2reward.v1.RewardService"
        assert (
            health.Check(health_pb2.HealthCheckRequest(service=svc)).status
            == health_pb2.HealthCheckResponse.SERVING
        )
        c = RewardClient(f"localhost:{srv.port}", retry=Retry(attempts=1, initial_backoff_s=0.01))
        s = c.stream(Episode(task="push")).__enter__()
        s.score(FRAMES[0])

        async def begin_shutdown():
            srv.servicer.shutting_down.set()

        asyncio.run_coroutine_threadsafe(begin_shutdown(), srv.loop).result(5)
        time.sleep(0.3)  # the open stream's pending read sees the shutdown and ends the call
        with pytest.raises(RewardServerError) as e:
            s.score(FRAMES[1])
        assert e.value.code == grpc.StatusCode.UNAVAILABLE
        assert scrape(srv.metrics_port)["d2r_serving", frozenset()] == 1
    # stop() said NOT_SERVING before it closed /metrics
    assert srv.metrics.registry.get_sample_value("d2r_serving") == 0


def test_health_says_not_serving_during_the_drain_after_sigterm(tiny_model):
    """Issue 42: right after SIGTERM, health answered UNAVAILABLE (the port was closed at
    once), so a probe could not tell a draining replica from a dead one. Now the port stays
    open for shutdown_delay_s: health answers NOT_SERVING, a new call is refused with
    UNAVAILABLE "retry on another replica", then the port closes."""
    with running_server(tiny_model, shutdown_delay_s=1.5) as srv:
        target = f"localhost:{srv.port}"
        health = health_pb2_grpc.HealthStub(grpc.insecure_channel(target))
        check = lambda: health.Check(health_pb2.HealthCheckRequest(), timeout=2).status  # noqa: E731
        assert check() == health_pb2.HealthCheckResponse.SERVING
        t0 = time.monotonic()
        stopped = asyncio.run_coroutine_threadsafe(srv.stop(10), srv.loop)  # what SIGTERM runs
        time.sleep(0.3)
        assert check() == health_pb2.HealthCheckResponse.NOT_SERVING
        c = RewardClient(target, retry=Retry(attempts=1, initial_backoff_s=0.01))
        with pytest.raises(RewardServerError) as e:
            c.score_episode(FRAMES[:3], "push")
        assert e.value.code == grpc.StatusCode.UNAVAILABLE and "another replica" in str(e.value)
        stopped.result(10)
        assert 1.4 < time.monotonic() - t0 < 5
        with pytest.raises(grpc.RpcError) as e:
            check()
        assert e.value.code() == grpc.StatusCode.UNAVAILABLE  # the port is closed now
        c.close()


def test_metrics_names(server, client):
    for task in ("push the square", "a tenant's secret task"):
        with client.stream(Episode(task=task)) as s:
            for f in FRAMES[:4]:
                s.score(f)
    text = urllib.request.urlopen(f"http://localhost:{server.metrics_port}/metrics").read().decode()
    # a registered task name is a label as it is; any other task text only as a short hash
    assert "secret" not in text and 'task="t-' in text
    for name in (
        "d2r_frame_latency_seconds_bucket",
        'd2r_stage_latency_seconds_count{stage="encode"}',
        'd2r_stage_latency_seconds_count{stage="field"}',
        "d2r_active_sessions",
        'd2r_frames_total{outcome="scored"}',
        'd2r_raw_reward_bucket{le="0.0",task="push the square"}',
        "d2r_queue_depth",
        "d2r_max_sessions",
        "d2r_serving 1.0",
        "process_cpu_seconds_total",
        "process_resident_memory_bytes",
        "process_open_fds",
        "python_info{",
        "python_gc_collections_total",
    ):
        assert name in text, name
    for old in ("d2r_errors_total", "d2r_session_evictions_total"):
        assert old not in text
    info = client.info()
    (build,) = [
        dict(labels) for name, labels in scrape(server.metrics_port) if name == "d2r_build_info"
    ]
    assert build == {
        "model_version": info.model_version,
        "server_version": info.server_version,
        "torch_version": torch.__version__,
        "vision_encoder": info.vision_encoder,
        "language_encoder": info.language_encoder,
        "server_id": info.server_id,
        "inference_overrides": "",  # the checkpoint's own settings (`d2r serve --set`: named)
    }


def test_rpc_errors_and_frame_errors_are_counted_apart(tiny_model):
    """A rejected frame is a frame error (its stream goes on); a call ended with a status is
    an RPC error; a ScoreEpisode ended by a bad frame is one of each."""

    def errors(port):
        m = scrape(port)
        return {
            (name.split("_")[1], dict(labels)["code"]): v
            for (name, labels), v in m.items()
            if name in ("d2r_rpc_errors_total", "d2r_frame_errors_total") and v
        }

    bad = pb.Image(encoded=b"hello")
    with running_server(tiny_model) as srv:
        c = RewardClient(f"localhost:{srv.port}")
        assert errors(srv.metrics_port) == {}
        good = _raw_stream(
            c,
            [
                pb.ScoreRequest(start=pb.EpisodeStart(task="push")),
                _frame(0, encoded=bad.encoded),
                _frame(1, encoded=encode_png(FRAMES[0])),
                pb.ScoreRequest(end=pb.EpisodeEnd()),
            ],
        )
        assert good[1].score.HasField("error") and not good[2].score.HasField("error")
        assert errors(srv.metrics_port) == {("frame", "UNDECODABLE"): 1}
        with pytest.raises(grpc.RpcError):
            _raw_stream(c, [_frame(0, encoded=bad.encoded)])  # no EpisodeStart
        assert errors(srv.metrics_port) == {
            ("frame", "UNDECODABLE"): 1,
            ("rpc", "FAILED_PRECONDITION"): 1,
        }
        stub = pb_grpc.RewardServiceStub(c._channel)
        with pytest.raises(grpc.RpcError) as e:
            stub.ScoreEpisode(
                iter(
                    [
                        pb.ScoreEpisodeRequest(header=pb.EpisodeHeader(task="push", fps=10)),
                        pb.ScoreEpisodeRequest(frame=pb.Frame(index=0, image=bad)),
                    ]
                )
            )
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert errors(srv.metrics_port) == {
            ("frame", "UNDECODABLE"): 2,
            ("rpc", "FAILED_PRECONDITION"): 1,
            ("rpc", "INVALID_ARGUMENT"): 1,
        }
        m = scrape(srv.metrics_port)
        assert m["d2r_frames_total", frozenset({("outcome", "rejected")})] == 2
        assert m["d2r_sessions_closed_total", frozenset({("reason", "ended")})] == 1
        assert m["d2r_sessions_closed_total", frozenset({("reason", "ttl")})] == 0
        c.close()


def test_gymnasium_wrapper(server, tiny_model):
    import gymnasium as gym

    from dream2reward_client.gym import Dream2RewardWrapper

    class Slide(gym.Env):  # a tiny env whose render is the moving square
        metadata: typing.ClassVar[dict] = {"render_modes": ["rgb_array"]}
        render_mode = "rgb_array"
        dt = 0.1
        observation_space = gym.spaces.Discrete(1)
        action_space = gym.spaces.Discrete(1)

        def reset(self, seed=None, options=None):
            self.t = 0
            return 0, {}

        def step(self, action):
            self.t += 1
            return 0, 5.0, self.t >= 9, False, {}

        def render(self):
            return FRAMES[self.t]

    client = RewardClient(f"localhost:{server.port}")
    env = Dream2RewardWrapper(Slide(), client, "push the square", mode="add", scale=2.0, use="raw")
    _, info = env.reset()
    assert not info["d2r"]["ready"]
    rewards, infos = [], []
    done = False
    while not done:
        _, r, term, trunc, info = env.step(0)
        rewards.append(r)
        infos.append(info)
        done = term or trunc
    off = tiny_model.score_episode(FRAMES[:10], "push the square")
    assert rewards[0] == 5.0 and not infos[0]["d2r"]["ready"]  # step 1: no reward yet
    assert rewards[1:] == [5.0 + 2.0 * x for x in off.raw[2:10]]
    assert infos[-1]["d2r"]["raw"] == off.raw[9] and infos[-1]["env_reward"] == 5.0
    env.close()


def test_client_downscales_to_the_model_input_size(server, tiny_model):
    """The client shrinks with the server's own resize, so the rewards are those of the
    full-size frames, bit for bit (the server leaves a frame of its input size alone)."""
    big = np.repeat(np.repeat(FRAMES, 2, axis=1), 2, axis=2)  # 128 px; the model reads 64
    c = RewardClient(f"localhost:{server.port}", downscale=True)
    assert c.encoding.max_side == 64
    with c.stream(Episode(task="push the square")) as s:
        raws = [s.score(f).raw for f in big]
    assert same(raws, tiny_model.score_episode(big, "push the square").raw)


def test_bad_frames_are_refused_by_the_client_with_a_typed_error(client):
    with client.stream(Episode(task="push the square")) as s:
        assert s.score(FRAMES[0], timestamp=0.0).index == 0
        with pytest.raises(InvalidFrameError, match="H×W×3") as e:
            s.score(FRAMES[1][..., :2], timestamp=0.1)  # two channels: neither gray nor RGB
        assert isinstance(e.value, RewardServerError) and isinstance(e.value, ValueError)
        assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT
        with pytest.raises(InvalidFrameError, match="uint8"):
            s.score(FRAMES[1].astype(np.float32), timestamp=0.1)
        with pytest.raises(InvalidFrameError, match="increasing timestamps"):
            s.score(FRAMES[1], timestamp=0.0)
        assert s.score(FRAMES[1], timestamp=0.1).index == 1  # the stream is unchanged


def test_serve_set_overrides_inference_settings_and_says_so(tiny_ckpt, tmp_path, monkeypatch):
    """`d2r serve --set` loads the model with the overrides: rewards bitwise those of
    RewardModel.load(inference=...), ModelInfo and d2r_build_info name what changed, and the
    checkpoint's calibration (made under its own settings) is dropped. Bad overrides are one
    line before any port is bound; a value equal to the checkpoint's own is no override."""
    import json
    import shutil

    from dream2reward import RewardModel
    from dream2reward.cli.main import build_parser
    from dream2reward.cli.serve import settings_from_args
    from dream2reward.foundations.errors import InputError
    from dream2reward.serving import ServerSettings, background_server
    from dream2reward.serving.errors import StartupError

    def serving(loaded=None, **settings):
        return background_server(loaded, ServerSettings(port=0, metrics_port=0, **settings))

    ckpt = tmp_path / "m"
    shutil.copytree(tiny_ckpt, ckpt)
    (ckpt / "calibration.json").write_text(json.dumps({"*": {"mu": 0.1, "sigma": 0.5}}))
    offline = RewardModel.load(ckpt, inference={"eps_num": 0.5}).score_episode(FRAMES, "push")
    with serving(model=ckpt, inference={"eps_num": "0.5"}) as srv:
        with RewardClient(f"localhost:{srv.port}") as c:
            info = c.info()
            with c.stream(Episode(task="push", normalized=True)) as s:
                results = [s.score(f) for f in FRAMES]
        build = [dict(k) for name, k in scrape(srv.metrics_port) if name == "d2r_build_info"]
    assert info.inference_overrides == {"eps_num": "0.5"} and info.reward["eps_num"] == 0.5
    assert not info.calibrated  # the calibration was made under eps_num's own value
    assert same([r.raw for r in results], offline.raw) and offline.valid.any()
    assert all(math.isnan(r.normalized) for r in results)
    assert build[0]["inference_overrides"] == "eps_num=0.5"
    own = RewardModel.load(ckpt).config.reward.eps_num
    with (
        serving(model=ckpt, inference={"eps_num": str(own)}) as srv,
        RewardClient(f"localhost:{srv.port}") as c,
    ):
        info = c.info()
    assert info.inference_overrides == {} and info.calibrated  # the checkpoint's own value
    with (
        pytest.raises(InputError, match=r"cannot override \['width'\] at inference; choose"),
        serving(model=ckpt, inference={"width": "3"}),
    ):
        pass
    with (
        pytest.raises(StartupError, match=r"RewardModel.load\(inference=...\) instead"),
        serving(RewardModel.load(ckpt), inference={"eps_num": "0.5"}),
    ):
        pass
    # every way to give it: flags (repeatable), D2R_INFERENCE, a YAML mapping
    args = build_parser().parse_args(["serve", "--set", "eps_num=0.5", "--set", "ode_steps=3"])
    assert settings_from_args(args).inference == {"eps_num": "0.5", "ode_steps": "3"}
    assert settings_from_args(build_parser().parse_args(["serve"])).inference == {}
    assert ServerSettings(inference="eps_num=0.5, ode_steps=3").inference == {
        "eps_num": "0.5",
        "ode_steps": "3",
    }
    assert ServerSettings(inference={"ode_steps": 3}).inference == {"ode_steps": "3"}
    with pytest.raises(InputError, match=r"^inference: Value error, 'eps_num' must be KEY=VALUE"):
        settings_from_args(build_parser().parse_args(["serve", "--set", "eps_num"]))
    # the highest source that gives any overrides gives all of them: flag > D2R_* > YAML
    yaml = tmp_path / "serve.yaml"
    yaml.write_text("inference:\n  eps_num: 0.5\n  tau_m: 2\n")
    argv = ["serve", "--config", str(yaml)]
    assert settings_from_args(build_parser().parse_args(argv)).inference == {
        "eps_num": "0.5",
        "tau_m": "2",
    }
    monkeypatch.setenv("D2R_INFERENCE", "ode_steps=3")
    assert settings_from_args(build_parser().parse_args(argv)).inference == {"ode_steps": "3"}
    flags = build_parser().parse_args([*argv, "--set", "progress_weight=0"])
    assert settings_from_args(flags).inference == {"progress_weight": "0"}
    python = ServerSettings(config=str(yaml), inference={"progress_weight": 0})  # replaces too
    assert python.inference == {"progress_weight": "0"}
    monkeypatch.delenv("D2R_INFERENCE")
    with pytest.raises(InputError, match=r"^max_sessions: Input should be greater than or equal"):
        settings_from_args(build_parser().parse_args(["serve", "--max-sessions", "0"]))
    with (  # what needs the weights is checked at load (the ports: next test)
        pytest.raises(InputError, match=r"progress_weight 0\.5 needs a progress head"),
        serving(model=ckpt, inference={"progress_weight": "0.5"}),
    ):
        pass


def test_a_server_that_cannot_start_frees_the_ports_it_bound(tiny_ckpt):
    """The gRPC port is bound before the metrics port and the model: a metrics port in use,
    or a checkpoint that will not load, must not leave it held (in this process: a retry, a
    notebook, a test's next server)."""
    import socket

    from dream2reward.foundations.errors import InputError
    from dream2reward.serving import ServerSettings, background_server
    from dream2reward.serving.errors import StartupError

    port, busy = free_port(), free_port()
    with socket.socket() as blocker:
        blocker.bind(("127.0.0.1", busy))
        blocker.listen()
        for settings, error in (
            ({"metrics_port": busy}, StartupError),
            ({"metrics_port": 0, "inference": {"progress_weight": "0.5"}}, InputError),
        ):
            with (
                pytest.raises(error),
                background_server(None, ServerSettings(model=tiny_ckpt, port=port, **settings)),
            ):
                pass
            with socket.socket() as probe:
                probe.bind(("127.0.0.1", port))  # free again


def test_a_session_flood_neither_fills_the_table_nor_locks_a_good_client_out(tiny_model):
    """Issue 42: one client opened 1024 sessions and others got RESOURCE_EXHAUSTED for the
    TTL. Now it holds at most its share, the idle sessions it left are evicted for newcomers,
    and the good client's episodes score as offline (at most after retry delays)."""
    clip = FRAMES[:6]
    settings = dict(max_sessions=6, max_sessions_per_client=4, auth_tokens=["bad", "good"])
    with running_server(tiny_model, **settings) as srv:
        addr = f"localhost:{srv.port}"
        stub = pb_grpc.RewardServiceStub(grpc.insecure_channel(addr))
        bad = (("authorization", "Bearer bad"),)
        held, refused = [], 0
        for i in range(12):  # the flood: open a session, leave it (detached, not ended), next
            reqs = iter([pb.ScoreRequest(start=pb.EpisodeStart(task=f"x{i}"))])
            try:
                out = list(stub.Score(reqs, metadata=bad, timeout=10))
                held.append(out[0].started.session_id)
            except grpc.RpcError as e:
                assert e.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
                assert "max_sessions_per_client=4" in e.details()
                refused += 1
        assert len(held) == 4 and refused == 8  # its share, then told which limit
        good = RewardClient(addr, token="good", retry=Retry(budget_s=10))
        streams = [good.stream(Episode(task="push the square")).__enter__() for _ in range(2)]
        # the table (6) holds 4 idle flood sessions and 2 good ones: a third good episode
        # evicts the idlest flood session instead of being refused
        with good.stream(Episode(task="push the square")) as s3:
            raw3 = [s3.score(f).raw for f in clip]
        raws = [[s.score(f).raw for f in clip] for s in streams]
        for s in streams:
            s.close()
        good.close()
    ref = tiny_model.score_episode(clip, "push the square").raw
    assert all(same(r, ref) for r in (*raws, raw3))


def test_max_streams_refuses_one_more_at_its_start_and_the_client_retries(tiny_model):
    with running_server(tiny_model, max_streams=2) as srv:
        c = RewardClient(f"localhost:{srv.port}", retry=Retry(budget_s=0.5))
        a = c.stream(Episode(task="a")).__enter__()
        b = c.stream(Episode(task="b")).__enter__()
        with pytest.raises(RewardServerError) as e:
            c.stream(Episode(task="c")).__enter__()
        assert e.value.code == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert "max_streams=2" in e.value.message and "gave up after" in e.value.message
        assert c.info().limits["max_streams"] == 2
        a.close()
        patient = RewardClient(f"localhost:{srv.port}", retry=Retry(budget_s=20))
        threading.Timer(0.5, b.close).start()  # a slot frees while the open is being retried
        with patient.stream(Episode(task="c")) as s3, patient.stream(Episode(task="d")) as s4:
            assert s3.score(FRAMES[0]).index == 0 and s4.score(FRAMES[0]).index == 0
        patient.close()
        c.close()


def test_an_idle_stream_is_told_at_once_when_its_session_is_evicted(tiny_model):
    """Issue 42: a stream that sent EpisodeStart, then went idle, stayed open after its session
    was evicted and heard of it only when it next sent. Now the call ends at the eviction."""
    with running_server(tiny_model, session_ttl_s=0.4) as srv:
        stub = pb_grpc.RewardServiceStub(grpc.insecure_channel(f"localhost:{srv.port}"))
        hold = threading.Event()

        def requests():
            yield pb.ScoreRequest(start=pb.EpisodeStart(task="push", session_id="idle"))
            hold.wait(20)  # then nothing: the stream stays open, silent

        t0 = time.monotonic()
        with pytest.raises(grpc.RpcError) as e:
            list(stub.Score(requests(), timeout=20))
        hold.set()
        assert e.value.code() == grpc.StatusCode.NOT_FOUND and "evicted" in e.value.details()
        assert time.monotonic() - t0 < 5 and "idle" not in srv.store.sessions
