"""Good streams beside a hostile client, against `d2r serve` in a subprocess.

The hostile client cycles through every attack of issue #12 (grid gaps by timestamp, index,
fps and milliseconds; out-of-range and non-finite timestamps and origins; a session id that
belongs to a good stream; a JPEG whose fill byte hides its size; huge task texts and session
ids; ScoreEpisode with frames that decode large; a stream that never starts; an index resent
with another image), those of issue #42 (a session-table flood under another token, resuming a
good stream's session without its owner token, a burst of streams past `max_streams`) and
hypothesis-made malformed frames and timestamps. Meanwhile the good
streams' rewards are bitwise the offline ones, none of them sees an error or a stall, the
server's RSS stays within a fixed bound, Health says SERVING throughout (and the server is
serving), and /metrics stays small. The short run is a default test; `-m slow` soaks.
"""

from __future__ import annotations

import threading
import time
import urllib.request

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_fuzz import disguised_jpeg

from conftest import d2r_serve, free_port, moving_square, rss_mb
from dream2reward_client import Episode, RewardClient, RewardServerError
from dream2reward_client.image import encode_png
from dream2reward_client.proto import pb, pb_grpc

GOOD = 4
# the siege's server: bearer tokens (a client's session share is per token), a share the hostile
# client's own attacks stay under and the flood goes past, and a cap on concurrent streams
TOKENS = ("good", "hostile", "flood")
PER_CLIENT, MAX_STREAMS = 64, 32
# the server's RSS may grow by at most this over its warmed-up size, whatever the attacks
RSS_BOUND_MB = 300
TYPED = {
    grpc.StatusCode.INVALID_ARGUMENT,
    grpc.StatusCode.FAILED_PRECONDITION,
    grpc.StatusCode.NOT_FOUND,
    grpc.StatusCode.ALREADY_EXISTS,
    grpc.StatusCode.RESOURCE_EXHAUSTED,
    grpc.StatusCode.DEADLINE_EXCEEDED,
    grpc.StatusCode.PERMISSION_DENIED,
}


def _start(**kw) -> pb.ScoreRequest:
    return pb.ScoreRequest(start=pb.EpisodeStart(**{"task": "hostile", **kw}))


def _frame(i: int, t: float | None = None, encoded: bytes | None = None) -> pb.ScoreRequest:
    f = pb.Frame(index=i, image=pb.Image(encoded=encoded if encoded is not None else PNG))
    if t is not None:
        f.timestamp = t
    return pb.ScoreRequest(frame=f)


PNG = encode_png(moving_square(1)[0])


def _silent(seconds: float):
    """A request stream that sends nothing for `seconds`, then ends."""
    time.sleep(seconds)
    yield from ()


class Hostile:
    """One attacker on its own channel; `run_all` cycles through every attack once."""

    def __init__(self, port: int, victims: dict[int, str]):
        self.target = f"localhost:{port}"
        self.stub = pb_grpc.RewardServiceStub(grpc.insecure_channel(self.target))
        self.auth = (("authorization", "Bearer hostile"),)
        self.victims = victims  # good stream -> the session id of its episode in progress
        self.seen: dict[str, int] = {}  # what the server answered, by code

    def _note(self, code: str) -> None:
        self.seen[code] = self.seen.get(code, 0) + 1

    def stream(self, reqs, expect_frames: tuple[str, ...] = ()) -> list[pb.FrameScore]:
        try:
            calls = self.stub.Score(iter(reqs), timeout=60, metadata=self.auth)
            out = [r.score for r in calls if r.HasField("score")]
        except grpc.RpcError as e:
            assert e.code() in TYPED, (e.code(), e.details())
            assert "Traceback" not in (e.details() or "")
            self._note(e.code().name)
            return []
        for s in out:
            self._note(pb.FrameError.Code.Name(s.error.code) if s.HasField("error") else "OK")
        for code in expect_frames:
            assert any(pb.FrameError.Code.Name(s.error.code) == code for s in out), code
        return out

    def attacks(self):
        big_png = encode_png(np.zeros((2048, 2048, 3), np.uint8))  # tiny file, 4 Mpx decoded
        yield (
            "gap by timestamp",
            lambda: self.stream([_start(), _frame(0, 0.0), _frame(1, 1e4)], ("GAP_TOO_LARGE",)),
        )
        yield (
            "gap by index",
            lambda: self.stream([_start(), _frame(0), _frame(40000)], ("GAP_TOO_LARGE",)),
        )
        yield (
            "milliseconds",
            lambda: self.stream(
                [_start(), *[_frame(i, 33.0 * i) for i in range(4)]], ("GAP_TOO_LARGE",)
            ),
        )
        yield "tiny fps", lambda: self.stream([_start(fps=1e-6), _frame(0), _frame(1)])
        yield (
            "timestamps out of range",
            lambda: self.stream(
                [_start(), _frame(0, 1e307), _frame(1, float("nan")), _frame(2, -float("inf"))],
                ("OUT_OF_RANGE",),
            ),
        )
        yield "NaN origin", lambda: self.stream([_start(origin_timestamp=float("nan")), _frame(0)])
        yield (
            "index 2^64-1",
            lambda: self.stream(
                [_start(session_id="h-idx"), _frame(2**64 - 1, 0.0)], ("OUT_OF_RANGE",)
            ),
        )
        yield "resume after it", lambda: self.stream([_start(session_id="h-idx", resume=True)])
        yield "a good stream's session id", self.steal
        yield (
            "JPEG fill byte",
            lambda: self.stream(
                [_start(), _frame(0, encoded=disguised_jpeg(8000, 8000))], ("TOO_LARGE",)
            ),
        )
        yield "12 MB task", lambda: self.stream([_start(task="x" * (12 << 20))])
        yield (
            "many 100 kB tasks",
            lambda: [self.stream([_start(task=f"{i} " + "y" * 100_000)]) for i in range(64)],
        )
        yield "4 MB session id", lambda: self.stream([_start(session_id="s" * (4 << 20))])
        yield "never starts", lambda: self.stream(_silent(3.0))
        yield (
            "index resent with another image",
            lambda: self.stream(
                [_start(), _frame(0), _frame(0, encoded=encode_png(moving_square(2)[1]))],
                ("INDEX_CONFLICT",),
            ),
        )
        yield "ScoreEpisode far ahead", lambda: self.episode([PNG, PNG], [0.0, 1e5])
        yield "ScoreEpisode of large frames", lambda: self.episode([big_png] * 30, None)
        yield "session-table flood", self.flood
        yield "resume a good session without its owner token", self.takeover
        yield "a burst of streams past max_streams", self.burst
        yield "hypothesis frames", self.fuzz

    def flood(self, sessions: int = 2 * PER_CLIENT) -> None:
        """Issue 42: open session after session and leave each (detached) under one token, so
        the table fills; past its share the server says which limit was hit."""
        stub = pb_grpc.RewardServiceStub(grpc.insecure_channel(self.target))
        auth = (("authorization", "Bearer flood"),)
        for i in range(sessions):
            try:
                list(stub.Score(iter([_start(task=f"flood {i}")]), timeout=30, metadata=auth))
                self._note("OK")
            except grpc.RpcError as e:
                assert e.code() == grpc.StatusCode.RESOURCE_EXHAUSTED, (e.code(), e.details())
                assert "max_sessions_per_client" in e.details()
                self._note("FLOOD_REFUSED")

    def takeover(self) -> None:
        """Issue 42: resume a good stream's session by its id alone (another owner token)."""
        refused = (grpc.StatusCode.ALREADY_EXISTS, grpc.StatusCode.PERMISSION_DENIED)
        self._camera_stream_just_started()
        for sid, _ in list(self.victims.values()):
            start = _start(session_id=sid, resume=True, owner_token="a guess")
            try:
                out = list(self.stub.Score(iter([start, _frame(10**6, 10**4)]), metadata=self.auth))
            except grpc.RpcError as e:
                # held by its owner: refused; the episode already over: nothing to resume
                assert e.code() in (*refused, grpc.StatusCode.NOT_FOUND), (e.code(), e.details())
                self._note("TAKEOVER_" + e.code().name)
                continue
            raise AssertionError(f"resumed {sid!r} without its owner token: {out}")

    def burst(self, streams: int = MAX_STREAMS + 16) -> None:
        """Issue 42: more streams at once than the server takes, each flat out; those past
        max_streams are refused at their start, RESOURCE_EXHAUSTED."""
        frames = [_frame(i) for i in range(4)]
        threads = [
            threading.Thread(target=self.stream, args=([_start(), *frames],))
            for _ in range(streams)
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join(120)

    def _camera_stream_just_started(self) -> None:
        """Wait until the camera-paced good stream is early in an episode (surely attached)."""
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            _, since = self.victims.get(0, ("", -1e9))
            if time.monotonic() - since < 0.5:
                return
            time.sleep(0.05)

    def steal(self) -> None:
        """Open the good streams' sessions; the camera-paced one early in its episode, so it
        is surely attached (a finished episode's id is free to take: a fresh session)."""
        c = RewardClient(self.target, token="hostile")
        self._camera_stream_just_started()
        for sid, _ in list(self.victims.values()):
            try:
                with c.stream(Episode(task="hostile", session_id=sid)) as s:
                    s.score(moving_square(1)[0])
                self._note("OK")  # the victim was between episodes: a fresh session
            except RewardServerError as e:
                assert e.code == grpc.StatusCode.ALREADY_EXISTS, e
                self._note("ALREADY_EXISTS")
        c.close()

    def episode(self, images: list[bytes], ts: list[float] | None) -> None:
        def reqs():
            yield pb.ScoreEpisodeRequest(header=pb.EpisodeHeader(task="hostile episode"))
            for i, img in enumerate(images):
                f = pb.Frame(index=i, image=pb.Image(encoded=img))
                if ts is not None:
                    f.timestamp = ts[i]
                yield pb.ScoreEpisodeRequest(frame=f)

        try:
            self.stub.ScoreEpisode(reqs(), timeout=120, metadata=self.auth)
            self._note("OK")
        except grpc.RpcError as e:
            assert e.code() in TYPED, (e.code(), e.details())
            self._note(e.code().name)

    def fuzz(self, examples: int = 25) -> None:
        frames = st.builds(
            lambda i, t, img: _frame(i, t, img),
            st.integers(0, 2**64 - 1) | st.integers(0, 20),
            st.none() | st.floats(allow_nan=True, allow_infinity=True),
            st.sampled_from([PNG, b"", b"\xff\xd8\xff\xff", b"\x89PNG\r\n\x1a\n" + b"\x00" * 30])
            | st.binary(max_size=64),
        )

        @settings(
            max_examples=examples,
            deadline=None,
            database=None,
            suppress_health_check=list(HealthCheck),
        )
        @given(
            st.floats(allow_nan=True, allow_infinity=True),
            st.lists(frames, min_size=1, max_size=6),
        )
        def one(fps, reqs):
            self.stream([_start(fps=fps), *reqs])

        one()

    def run_all(self) -> None:
        for _name, attack in self.attacks():
            attack()


def _good_stream(target, i, clips, offline, stop, errors, latencies, current):
    """Episode after episode, each under its own session id, published once it is open (the
    hostile client then tries to take it). Stream 0 is paced like a camera (10 fps)."""
    client = RewardClient(target, token="good")
    try:
        for episode in range(10**6):
            if stop.is_set():
                break
            sid = f"good-{i}-{episode}"
            with client.stream(Episode(task=f"good task {i % 2}", session_id=sid)) as s:
                current[i] = (sid, time.monotonic())
                raws = []
                for f in clips[i]:
                    if i == 0:
                        time.sleep(0.1)
                    t0 = time.perf_counter()
                    r = s.score(f)
                    latencies.append(time.perf_counter() - t0)
                    if r.error:
                        errors.append((i, r.error_code, r.error))
                    raws.append(r.raw)
            if not np.array_equal(raws, offline[i], equal_nan=True):
                errors.append((i, "WRONG_REWARD", raws))
    except Exception as e:  # reported, then asserted on
        errors.append((i, type(e).__name__, str(e)))
    finally:
        client.close()


def _siege(tiny_ckpt, tiny_model, tmp_path, rounds: int | None, soak_s: float = 0.0):
    port, mport = free_port(), free_port()
    proc = d2r_serve(
        tiny_ckpt, port, tmp_path / "server.log", "--metrics-port", str(mport),
        "--start-timeout-s", "2", "--auth-tokens", ",".join(TOKENS),
        "--max-sessions-per-client", str(PER_CLIENT), "--max-streams", str(MAX_STREAMS),
    )  # fmt: skip
    target = f"localhost:{port}"
    clips = {i: moving_square(30 if i == 0 else 12, seed=i) for i in range(GOOD)}
    offline = {i: tiny_model.score_episode(clips[i], f"good task {i % 2}").raw for i in clips}
    health = health_pb2_grpc.HealthStub(grpc.insecure_channel(target))
    try:
        # warm up allocator and caches before the baseline
        warm = RewardClient(target, token="good")
        for i in clips:
            with warm.stream(Episode(task=f"good task {i % 2}")) as s:
                [s.score(f) for f in clips[i]]
        base = rss_mb(proc.pid)
        stop, errors, latencies, statuses, current = threading.Event(), [], [], [], {}
        good = [
            threading.Thread(
                target=_good_stream,
                args=(target, i, clips, offline, stop, errors, latencies, current),
            )
            for i in clips
        ]
        for t in good:
            t.start()

        def watch():
            while not stop.is_set():
                statuses.append(health.Check(health_pb2.HealthCheckRequest(), timeout=5).status)
                time.sleep(0.5)

        watcher = threading.Thread(target=watch)
        watcher.start()
        hostile = Hostile(port, current)
        t_end = time.time() + soak_s
        done = 0
        while (rounds is not None and done < rounds) or time.time() < t_end:
            hostile.run_all()
            done += 1
        stop.set()
        for t in [*good, watcher]:
            t.join(120)
        peak = rss_mb(proc.pid, "VmHWM")
        metrics = urllib.request.urlopen(f"http://localhost:{mport}/metrics").read()
        with warm.stream(Episode(task="good task 0")) as s:  # still serving, still exact
            after = [s.score(f).raw for f in clips[0]]
        warm.close()
    finally:
        proc.kill()
        proc.wait(30)
    print(
        f"\nsiege: {done} rounds, {len(latencies)} good frames, max latency "
        f"{max(latencies):.2f}s, RSS {base:.0f} MB -> peak {peak:.0f} MB, /metrics "
        f"{len(metrics) / 1e3:.0f} kB, answers {hostile.seen}"
    )
    assert errors == []
    assert np.array_equal(after, offline[0], equal_nan=True)
    assert statuses and set(statuses) == {health_pb2.HealthCheckResponse.SERVING}
    assert peak - base < RSS_BOUND_MB, (base, peak)
    assert max(latencies) < 5.0  # no stall of the model thread (the issue saw 5.8 s)
    assert len(metrics) < 300_000 and b"yyyy" not in metrics  # bounded, no task text
    assert "Traceback" not in (tmp_path / "server.log").read_text()
    for code in ("GAP_TOO_LARGE", "OUT_OF_RANGE", "TOO_LARGE", "INDEX_CONFLICT"):
        assert hostile.seen.get(code), code
    for code in ("INVALID_ARGUMENT", "ALREADY_EXISTS", "DEADLINE_EXCEEDED"):
        assert hostile.seen.get(code), code
    # issue 42: the flood got its share, then was told; the burst past max_streams was refused
    assert hostile.seen.get("FLOOD_REFUSED", 0) >= PER_CLIENT, hostile.seen
    assert hostile.seen.get("RESOURCE_EXHAUSTED"), hostile.seen
    taken = {k for k in hostile.seen if k.startswith("TAKEOVER_")}
    assert taken and taken != {"TAKEOVER_NOT_FOUND"}, hostile.seen  # one was tried while held
    assert "INTERNAL" not in hostile.seen


def test_good_streams_beside_a_hostile_client(tiny_ckpt, tiny_model, tmp_path):
    _siege(tiny_ckpt, tiny_model, tmp_path, rounds=1)


@pytest.mark.slow
def test_soak_good_streams_beside_a_hostile_client(tiny_ckpt, tiny_model, tmp_path):
    _siege(tiny_ckpt, tiny_model, tmp_path, rounds=None, soak_s=120)
