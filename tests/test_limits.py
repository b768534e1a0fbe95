"""Every limit on what a client controls, through a real server: just under works, just over
gets its typed error, which names the limit; a rejected frame leaves its session unchanged."""

from __future__ import annotations

import threading
import time

import grpc
import numpy as np
import pytest

from conftest import EngineWrapper, moving_square, running_server, same
from dream2reward_client import Episode, RewardClient, RewardServerError
from dream2reward_client.image import encode_png
from dream2reward_client.proto import pb, pb_grpc

FRAMES = moving_square(12)
PNG = [encode_png(f) for f in FRAMES]
LIMITS = dict(
    max_gap_s=1.0,  # the tiny model's grid is 10 fps: 10 grid steps
    max_timestamp_s=1e6,
    max_frame_index=1000,
    max_task_bytes=64,
    max_session_id_bytes=16,
    max_episode_frames=6,
    max_episode_pixels=5 * 64 * 64,
    max_pixels=64 * 64,
    start_timeout_s=1.0,
)


@pytest.fixture(scope="module")
def server(tiny_model):
    with running_server(tiny_model, **LIMITS) as s:
        yield s


@pytest.fixture(scope="module")
def stub(server):
    return pb_grpc.RewardServiceStub(grpc.insecure_channel(f"localhost:{server.port}"))


def start(**kw) -> pb.ScoreRequest:
    return pb.ScoreRequest(start=pb.EpisodeStart(**{"task": "push", **kw}))


def frame(i: int, t: float | None = None, image: bytes | None = None) -> pb.ScoreRequest:
    f = pb.Frame(index=i, image=pb.Image(encoded=image or PNG[i % len(PNG)]))
    if t is not None:
        f.timestamp = t
    return pb.ScoreRequest(frame=f)


def scores(stub, reqs) -> list[pb.FrameScore]:
    out = list(stub.Score(iter(reqs), timeout=60))
    assert out[0].WhichOneof("kind") == "started"
    return [r.score for r in out[1:]]


def code(s: pb.FrameScore) -> str | None:
    return pb.FrameError.Code.Name(s.error.code) if s.HasField("error") else None


def status(stub, reqs) -> tuple[grpc.StatusCode, str]:
    with pytest.raises(grpc.RpcError) as e:
        list(stub.Score(iter(reqs), timeout=60))
    assert "Traceback" not in e.value.details()
    return e.value.code(), e.value.details()


def test_model_info_reports_the_limits(server):
    lim = RewardClient(f"localhost:{server.port}").info().limits
    assert lim["max_gap_s"] == 1.0 and lim["max_gap_steps"] == 10
    assert lim["max_task_bytes"] == 64 and lim["max_session_id_bytes"] == 16
    assert lim["max_timestamp_s"] == 1e6 and lim["max_frame_index"] == 1000
    assert lim["max_episode_pixels"] == 5 * 64 * 64 and lim["start_timeout_s"] == 1.0
    assert lim["max_fps"] == 1000.0


def test_grid_gap(stub, tiny_model):
    # 0.0 -> 1.1 s skips 10 grid steps (the limit); 1.1 -> 2.3 s would skip 11
    out = scores(stub, [start(), frame(0, 0.0), frame(1, 1.1), frame(2, 2.3), frame(3, 1.2)])
    assert [code(s) for s in out] == [None, None, "GAP_TOO_LARGE", None]
    assert "max_gap_s=1" in out[2].error.message and "milliseconds" in out[2].error.message
    # the rejected frame changed nothing: the rest is offline scoring of the accepted frames
    off = tiny_model.score_episode(FRAMES[[0, 1, 3]], "push", timestamps=np.array([0, 1.1, 1.2]))
    assert [s.grid_step for s in (out[0], out[1], out[3])] == list(off.grid_step)
    # without timestamps: the index jumps (index / fps), and a stream fps that is too low
    out = scores(stub, [start(), frame(0), frame(12), frame(11)])
    assert [code(s) for s in out] == [None, "GAP_TOO_LARGE", None]
    assert scores(stub, [start(fps=1.0), frame(0), frame(1)])[1].grid_step == 10
    c, msg = status(stub, [start(fps=0.99)])
    assert c == grpc.StatusCode.INVALID_ARGUMENT and "max_gap_s" in msg
    # and one so fast that every frame would land off the grid forever (issue 42: 1e308)
    for fps in (1e308, 1000.5):
        c, msg = status(stub, [start(fps=fps)])
        assert c == grpc.StatusCode.INVALID_ARGUMENT and "max_fps=1000" in msg, fps
    assert scores(stub, [start(fps=1000.0), frame(0)])[0].grid_step == 0


def test_timestamp_range(stub):
    out = scores(
        stub,
        [
            start(),
            frame(0, 1e6 - 0.2),
            frame(1, 1e6),  # just under (at) the limit
            frame(2, 1e6 + 0.1),
            frame(3, float("nan")),
            frame(4, float("inf")),
            frame(5, 1e307),
        ],
    )
    assert [code(s) for s in out] == [None, None] + ["OUT_OF_RANGE"] * 4
    assert "max_timestamp_s" in out[2].error.message
    c, msg = status(stub, [start(origin_timestamp=float("nan"))])
    assert c == grpc.StatusCode.INVALID_ARGUMENT and "origin_timestamp" in msg
    c, _ = status(stub, [start(origin_timestamp=-1.01e6)])
    assert c == grpc.StatusCode.INVALID_ARGUMENT
    ok = scores(stub, [start(origin_timestamp=-1e6), frame(0, -1e6 + 0.3)])
    assert ok[0].grid_step == 3


def test_frame_index_range_and_resume_after_it(stub):
    reqs = [start(session_id="idx"), frame(1000, 0.0), frame(1001, 0.1), frame(2**64 - 1, 0.2)]
    out = scores(stub, reqs)
    assert [code(s) for s in out] == [None, "OUT_OF_RANGE", "OUT_OF_RANGE"]
    assert "max_frame_index=1000" in out[1].error.message
    again = list(stub.Score(iter([start(session_id="idx", resume=True)]), timeout=30))
    assert again[0].started.next_index == 1001 and again[0].started.origin_timestamp == 0.0


def test_task_bytes(stub, server):
    assert scores(stub, [start(task="é" * 32), frame(0)])[0].index == 0  # 64 bytes
    c, msg = status(stub, [start(task="é" * 32 + "x")])
    assert c == grpc.StatusCode.INVALID_ARGUMENT and "max_task_bytes=64" in msg
    c, _ = status(stub, [start(task="x" * (12 << 20))])  # the 12 MB task
    assert c in (grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.RESOURCE_EXHAUSTED)
    client = RewardClient(f"localhost:{server.port}")
    with pytest.raises(RewardServerError) as e:  # checked before anything is sent
        client.stream(Episode(task="x" * 65))
    assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT and "max_task_bytes" in e.value.message


def test_session_id_bytes(stub, server):
    assert scores(stub, [start(session_id="s" * 16), frame(0)])[0].index == 0
    for resume in (False, True):
        c, msg = status(stub, [start(session_id="s" * 17, resume=resume)])
        assert c == grpc.StatusCode.INVALID_ARGUMENT and "max_session_id_bytes=16" in msg
    c, _ = status(stub, [start(session_id="s" * (4 << 20), resume=True)])  # not NOT_FOUND
    assert c == grpc.StatusCode.INVALID_ARGUMENT
    with pytest.raises(RewardServerError) as e:
        RewardClient(f"localhost:{server.port}").stream(Episode(task="x", session_id="s" * 17))
    assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT


def test_pixels_per_frame(stub):
    tall = encode_png(np.zeros((65, 64, 3), np.uint8))
    raw = pb.RawImage(data=bytes(65 * 64 * 3), height=65, width=64, channels=3, dtype=1)
    out = scores(
        stub,
        [
            start(),
            frame(0),
            frame(1, image=tall),
            pb.ScoreRequest(frame=pb.Frame(index=2, image=pb.Image(raw=raw))),
        ],
    )
    assert [code(s) for s in out] == [None, "TOO_LARGE", "TOO_LARGE"]


def test_score_episode_frames_and_pixels(server, tiny_model):
    c = RewardClient(f"localhost:{server.port}")
    small = moving_square(7, size=32)
    ok = c.score_episode(small[:6], "push")  # 6 frames: the limit
    assert same(ok.raw, tiny_model.score_episode(small[:6], "push").raw)
    with pytest.raises(RewardServerError) as e:
        c.score_episode(small, "push")
    assert e.value.code == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert "max_episode_frames=6" in e.value.message
    ok = c.score_episode(FRAMES[:5], "push")  # 5 x 64 x 64 pixels: the limit
    assert same(ok.raw, tiny_model.score_episode(FRAMES[:5], "push").raw)
    with pytest.raises(RewardServerError) as e:
        c.score_episode(FRAMES[:6], "push")
    assert e.value.code == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert "max_episode_pixels" in e.value.message
    with pytest.raises(RewardServerError) as e:  # and every per-frame limit of a stream
        c.score_episode(FRAMES[:3], "push", timestamps=[0.0, 0.1, 5.0])
    assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT and "frame 2" in e.value.message


def test_start_timeout(stub):
    def late(delay):
        time.sleep(delay)
        yield start()
        yield frame(0)

    out = list(stub.Score(late(0.3), timeout=30))
    assert out[1].score.index == 0
    with pytest.raises(grpc.RpcError) as e:
        list(stub.Score(late(1.6), timeout=30))
    assert e.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    assert "start_timeout_s" in e.value.details()


def test_a_resent_index_with_another_image(stub):
    out = scores(stub, [start(), frame(0), frame(1), frame(1, image=PNG[5]), frame(1)])
    assert [code(s) for s in out] == [None, None, "INDEX_CONFLICT", None]
    assert out[3] == out[1]  # the true resend still gets the cached answer


def test_pending_task_embeddings(server, stub, monkeypatch):
    goals = server.servicer.goals
    release, embedding = threading.Event(), threading.Event()

    class SlowGoals(EngineWrapper):  # the language encoder stalls on one new text
        def goal(self, text):
            if text == "slow task":
                embedding.set()
                release.wait(30)
            return super().goal(text)

    monkeypatch.setattr(goals, "engine", SlowGoals(goals.engine))
    monkeypatch.setattr(goals, "max_pending", 1)
    first: list = []
    t = threading.Thread(target=lambda: first.append(scores(stub, [start(task="slow task")])))
    t.start()
    assert embedding.wait(30)  # one text waiting: the limit
    c, msg = status(stub, [start(task="another new task")])
    assert c == grpc.StatusCode.RESOURCE_EXHAUSTED and "max_pending_tasks=1" in msg
    release.set()
    t.join(30)
    assert first == [[]]  # the first stream opened once its text was embedded


def test_frame_bytes_and_metric_task_labels():
    from dream2reward.serving.codec import FrameRejected, decode_image
    from dream2reward.serving.metrics import ServerMetrics

    img = pb.Image(encoded=PNG[0])
    assert decode_image(img, len(PNG[0]), 64 * 64).shape == (64, 64, 3)  # max_frame_bytes
    with pytest.raises(FrameRejected) as e:
        decode_image(img, len(PNG[0]) - 1, 64 * 64)
    assert pb.FrameError.Code.Name(e.value.code) == "TOO_LARGE"
    m = ServerMetrics(max_task_labels=2, task_names=["open the door"])  # reward_metric_tasks
    labels = [m.task_label(t) for t in ("open the door", "a", "a", "b")]
    assert labels[0] == "open the door" and labels[1] == labels[2] != "a"
    assert labels[1].startswith("t-") and len(labels[1]) == 14 and labels[3] == "other"
