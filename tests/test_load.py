"""Load, soak, slow clients and bursts (loopback only, bounded in count and time)."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import threading

import grpc
import numpy as np
import pytest

from conftest import moving_square, running_server
from dream2reward_client import Episode, RewardClient
from dream2reward_client.image import encode_png
from dream2reward_client.proto import pb, pb_grpc


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _load(port, streams, duration_s, frames=12):
    cmd = [
        sys.executable,
        "-m",
        "dream2reward.benchmarks.load_generator",
        "--target",
        f"localhost:{port}",
        "--streams",
        str(streams),
        "--frames",
        str(frames),
        "--size",
        "64",
        "--duration-s",
        str(duration_s),
    ]
    out = subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        timeout=duration_s + 600,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout)


def _soak(tiny_model, streams, duration_s):
    with running_server(tiny_model, max_batch_size=32) as srv:
        _load(srv.port, streams, 2)  # warm up allocator and caches
        before = _rss_mb()
        r = _load(srv.port, streams, duration_s)
        after = _rss_mb()
        assert not srv.store.sessions  # every episode ended: nothing left behind
    assert r["errors"] == [] and r["frames"] > streams
    p99 = float(np.percentile(r["latency_ms"], 99))
    print(
        f"\n{streams} streams x {duration_s}s: {r['frames']} frames, "
        f"{r['frames'] / r['wall_s']:.1f} f/s, p99 {p99:.1f} ms, RSS {before:.0f} -> {after:.0f} MB"
    )
    assert after < before * 1.15 + 50, (before, after)
    return p99


def test_short_load_32_streams(tiny_model):
    _soak(tiny_model, 32, 8)


@pytest.mark.slow
def test_soak_64_streams_two_minutes(tiny_model):
    _soak(tiny_model, 64, 120)


def test_burst_beyond_the_queue_gets_resource_exhausted_not_memory(tiny_model):
    """Many streams pushing at once into a tiny model queue: bounded, typed back-pressure."""
    with running_server(tiny_model, max_pending_frames=4, max_batch_size=2) as srv:
        png = encode_png(moving_square(1)[0])
        codes, ok = [], [0]
        lock = threading.Lock()

        def burst(i):
            stub = pb_grpc.RewardServiceStub(grpc.insecure_channel(f"localhost:{srv.port}"))
            reqs = [pb.ScoreRequest(start=pb.EpisodeStart(task="burst"))] + [
                pb.ScoreRequest(frame=pb.Frame(index=k, image=pb.Image(encoded=png)))
                for k in range(30)
            ]
            try:
                for resp in stub.Score(iter(reqs), timeout=120):
                    if resp.WhichOneof("kind") == "score":
                        with lock:
                            ok[0] += 1
            except grpc.RpcError as e:
                with lock:
                    codes.append(e.code())

        threads = [threading.Thread(target=burst, args=(i,)) for i in range(24)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(300)
        assert set(codes) <= {grpc.StatusCode.RESOURCE_EXHAUSTED}
        assert ok[0] > 0
        assert srv.scheduler.depth == 0


def test_slow_client_does_not_block_others(tiny_model):
    """A stream that stops reading holds only its own session; others keep being served."""
    with running_server(tiny_model) as srv:
        slow = RewardClient(f"localhost:{srv.port}")
        s = slow.stream(Episode(task="slow")).__enter__()
        s.send(moving_square(1)[0])  # sent, never read
        fast = RewardClient(f"localhost:{srv.port}")
        with fast.stream(Episode(task="fast")) as f:
            res = [f.score(x) for x in moving_square(6)]
        assert all(r.error is None for r in res) and res[-1].ready
        s._abandon()
