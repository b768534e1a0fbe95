"""Scale-out with real parts: `d2r serve` replicas behind a real nginx (consistent hashing on
x-session-id over HTTP/2), real clients with their default retry settings. Every stream must
end with the offline rewards, bit for bit, whatever happens to the replicas under it."""

from __future__ import annotations

import shutil
import socket
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from conftest import moving_square
from dream2reward.cluster.local_cluster import LocalCluster
from dream2reward_client import Episode, RewardClient

pytestmark = pytest.mark.skipif(
    shutil.which("nginx") is None and not Path("/usr/sbin/nginx").exists(),
    reason="needs nginx (apt-get install nginx-light)",
)
FRAMES = 30


class Streams:
    """N paced streams through the proxy on threads; `progress` counts answered frames. With
    `until`, each thread runs episode after episode until that event is set (sustained load);
    `results[i]` is its first episode, `episodes[i]` all of them."""

    def __init__(
        self,
        address: str,
        n: int,
        offset: int = 0,
        pace_s: float = 0.04,
        hold_at: int = -1,
        until: threading.Event | None = None,
    ):
        self.address, self.pace_s, self.hold_at, self.until = address, pace_s, hold_at, until
        self.gate = threading.Event()  # streams wait at frame `hold_at` until it is set
        self.episodes: dict[int, list[dict]] = {}
        self.clips = {i: moving_square(FRAMES, seed=i) for i in range(offset, offset + n)}
        self.progress = dict.fromkeys(self.clips, 0)
        self.results: dict[int, dict] = {}
        self.first: dict[int, str] = {}  # the replica each stream opened on
        self.threads = [threading.Thread(target=self._run, args=(i,)) for i in self.clips]

    def task(self, i: int) -> str:
        return f"task {i % 3}"

    def _run(self, i: int) -> None:
        with RewardClient(self.address) as c:
            while True:
                r = self._episode(c, i)
                self.episodes.setdefault(i, []).append(r)
                self.results.setdefault(i, r)
                if self.until is None or self.until.is_set() or "error" in r:
                    return

    def _episode(self, c: RewardClient, i: int) -> dict:
        try:
            with c.stream(Episode(task=self.task(i))) as s:
                self.first.setdefault(i, s.servers[0])
                raws = []
                for k, f in enumerate(self.clips[i]):
                    if k == self.hold_at:
                        self.gate.wait(300)
                    raws.append(s.score(f).raw)
                    self.progress[i] += 1
                    time.sleep(self.pace_s)
                return {"raw": raws, "servers": s.servers, "reconnects": s.reconnects}
        except Exception as e:  # the assertion reports it
            return {"error": repr(e)}

    def start(self) -> Streams:
        for t in self.threads:
            t.start()
        return self

    def wait_for(self, frames: int, timeout_s: float = 120) -> None:
        deadline = time.time() + timeout_s
        while min(self.progress.values()) < frames and time.time() < deadline:
            time.sleep(0.02)

    def join(self, model) -> dict[int, dict]:
        for t in self.threads:
            t.join(300)
        assert len(self.results) == len(self.clips)
        for i, eps in self.episodes.items():
            off = model.score_episode(self.clips[i], self.task(i)).raw
            for r in eps:
                assert "error" not in r, (i, r)
                assert np.array_equal(np.array(r["raw"]), off, equal_nan=True), (i, r)
        return self.results


def _scored(r) -> float:
    text = urllib.request.urlopen(f"http://{r.host}:{r.health_port}/metrics").read().decode()
    line = next(x for x in text.splitlines() if x.startswith('d2r_frames_total{outcome="scored"'))
    return float(line.split()[-1])


@pytest.fixture(scope="module")
def cluster(tiny_ckpt, tmp_path_factory):
    with LocalCluster(3, tiny_ckpt, slots=4, workdir=tmp_path_factory.mktemp("cl")) as cl:
        yield cl


def test_affinity_every_frame_of_a_session_on_one_replica(cluster, tiny_model):
    before = {r.name: _scored(r) for r in cluster.replicas}
    res = Streams(cluster.address, 32, pace_s=0).start().join(tiny_model)
    on = {}
    for i, r in res.items():
        assert len(r["servers"]) == 1 and r["reconnects"] == 0, (i, r)
        on.setdefault(r["servers"][0], []).append(i)
    assert len(on) == 3, on  # the ring spreads 32 sessions over all replicas
    for r in cluster.replicas:  # the replica's own count: exactly its sessions' frames
        expect = len(on.get(r.name, [])) * (FRAMES - 2)  # the first h frames are warm-up
        assert _scored(r) - before[r.name] == expect, (r.name, on)


def test_losing_a_replica_mid_stream(cluster, tiny_model):
    s = Streams(cluster.address, 12).start()
    s.wait_for(8)
    names = [r.name for r in cluster.replicas]
    victim = cluster.replicas[max(range(3), key=lambda k: list(s.first.values()).count(names[k]))]
    cluster.kill(names.index(victim.name))
    res = s.join(tiny_model)
    moved = {i for i, r in res.items() if r["servers"][0] == victim.name}
    for i, r in res.items():
        if i in moved:  # rebuilt elsewhere by replay, rewards unchanged (join checked them)
            assert len(r["servers"]) == 2 and r["servers"][1] != victim.name, r
            assert r["reconnects"] >= 1
        else:  # the other replicas' sessions never noticed
            assert len(r["servers"]) == 1 and r["reconnects"] == 0, r
    assert moved, "the killed replica held no session"
    cluster.restart(names.index(victim.name))


def test_rolling_restart_under_load(cluster, tiny_model):
    """Episodes stream back to back the whole time the replicas restart one by one."""
    done = threading.Event()
    s = Streams(cluster.address, 12, offset=100, until=done).start()
    codes = []
    for k in range(len(cluster.replicas)):
        s.wait_for(4 + 10 * k)
        codes.append(cluster.restart(k))
    done.set()
    s.join(tiny_model)  # every episode of every stream: the offline rewards, bit for bit
    assert codes == [0] * len(codes)  # each drained and exited cleanly
    episodes = [r for eps in s.episodes.values() for r in eps]
    assert sum(r["reconnects"] for r in episodes) >= 1  # some were on a replica as it left
    assert len(episodes) > 2 * len(s.clips)


def test_scale_up_from_two_to_three_under_load(tiny_ckpt, tiny_model, tmp_path):
    with LocalCluster(2, tiny_ckpt, slots=3, workdir=tmp_path) as cl:
        done = threading.Event()  # and meanwhile episodes stream back to back, flat out
        load = Streams(cl.address, 6, offset=400, pace_s=0.01, until=done).start()
        s = Streams(cl.address, 16, offset=200, hold_at=10).start()
        s.wait_for(10)  # every stream is open, mid-episode, on the two-replica ring
        cl.scale(3)
        s.gate.set()
        res = s.join(tiny_model)
        done.set()
        load.join(tiny_model)  # the load's episodes too: offline rewards, bit for bit
        assert sum(len(e) for e in load.episodes.values()) > len(load.clips)
        moved = [r for r in res.values() if r["servers"][-1] == "r2"]
        assert moved and all(len(r["servers"]) == 2 for r in moved), res
        # new sessions spread over all three. Session ids are random, so 16 streams miss one
        # of three equal ring shares with probability ~3·(2/3)^16 = 0.5 %; 32 make it ~1e-5.
        later = Streams(cl.address, 32, offset=300, pace_s=0).start().join(tiny_model)
        seen = {r["servers"][0] for r in later.values()}
        log = "".join(p.read_text() for p in tmp_path.rglob("nginx-error.log"))
        assert seen == {"r0", "r1", "r2"}, (seen, log[-2000:])


def test_d2r_cluster_up_serves_until_sigterm(tiny_ckpt, tmp_path):
    """The one command: `d2r cluster up` starts replicas and the proxy, serves (every replica
    with the `--set` given), and leaves nothing running after SIGTERM."""
    import signal
    import subprocess
    import sys

    from dream2reward.cluster.local_cluster import free_port

    port, first, metrics = free_port(), free_port(), free_port()
    cmd = [str(Path(sys.executable).parent / "d2r"), "cluster", "up", "--replicas", "2"]
    cmd += ["--model", str(tiny_ckpt), "--port", str(port), "--workdir", str(tmp_path)]
    cmd += ["--first-replica-port", str(first), "--first-metrics-port", str(metrics)]
    cmd += ["--set", "eps_num=0.5"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if "serving on" in line:
            break
    assert f"serving on 127.0.0.1:{port}" in "".join(lines), lines
    with RewardClient(f"127.0.0.1:{port}") as c:
        info = c.info()
    assert info.server_id in ("r0", "r1") and info.inference_overrides == {"eps_num": "0.5"}
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(60) == 0
    for p in (first, first + 1, port):  # replicas and proxy are gone: their ports are free
        _bindable_within(p, 10.0)  # a loaded machine may take a moment to reap them


def _bindable_within(port: int, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while True:
        try:
            with socket.socket() as s:
                s.bind(("127.0.0.1", port))
            return
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def test_bench_through_the_proxy_with_one_and_two_replicas(tiny_ckpt, tmp_path, capsys):
    """README's `d2r bench --replicas` through the CLI (the walkthrough leaves it to this test:
    the same command, smaller)."""
    import json

    from dream2reward.cli.main import main

    argv = ["bench", "--model", str(tiny_ckpt), "--out", str(tmp_path), "--replicas", "1,2"]
    argv += ["--compare-at", "4", "--frames-per-stream", "8", "--ratio-pairs", "1"]
    assert main(argv) == 0
    res = json.loads((tmp_path / "scale_out.json").read_text())
    assert set(res["replicas"]) == {"1", "2"}
    assert all(r["errors"] == 0 and r["throughput_fps"] > 0 for r in res["replicas"].values())
    assert res["proxy_vs_direct"]["throughput_ratio"] > 0
    assert "through proxy / direct" in capsys.readouterr().out
