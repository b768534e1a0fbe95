"""The scheduler without gRPC: the batching window, the field lane, which thread does what."""

from __future__ import annotations

import threading
import time

import numpy as np

from conftest import EngineWrapper, moving_square, new_session
from dream2reward.model.episode_state import EpisodeState
from dream2reward.serving.metrics import ServerMetrics
from dream2reward.serving.scheduler import Scheduler
from dream2reward.serving.session_store import Session


def _score(scheduler, model, sess, frame, k):
    return scheduler.submit(sess, frame, k / model.config.fps).result(30)


def _streams(scheduler, model, clips, session_for) -> dict[int, list[float]]:
    """Each clip streamed on its own thread, one frame in flight: raw rewards by clip."""
    out: dict[int, list[float]] = {}

    def stream(i):
        sess = session_for(i)
        out[i] = [_score(scheduler, model, sess, f, k).raw for k, f in enumerate(clips[i])]

    scheduler.start()
    try:
        threads = [threading.Thread(target=stream, args=(i,)) for i in clips]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
    finally:
        scheduler.stop()
    return out


def _predictions(metrics) -> dict[str, float]:
    fam = next(f for f in metrics.registry.collect() if f.name == "d2r_predictions")
    return {s.labels["source"]: s.value for s in fam.samples if s.name.endswith("_total")}


def test_a_lone_stream_does_not_wait_for_batch_mates(tiny_model):
    scheduler = Scheduler(tiny_model.engine, ServerMetrics(), max_queue_delay_ms=400)
    scheduler.start()
    try:
        sess = new_session(tiny_model, "push")
        outs = [_score(scheduler, tiny_model, sess, f, k) for k, f in enumerate(moving_square(5))]
        assert max(o.queue_ms for o in outs) < 200  # never the 400 ms window
        # a second active session: now a frame waits for its batch-mate, up to the window
        other = new_session(tiny_model, "pull")
        _score(scheduler, tiny_model, other, moving_square(1)[0], 0)
        late = _score(scheduler, tiny_model, sess, moving_square(6)[5], 5)
        assert late.queue_ms >= 300
    finally:
        scheduler.stop()


class SlowField(EngineWrapper):
    """A slow field lane: frames arrive before their predictions."""

    def predict(self, history, goal):
        time.sleep(0.02)
        return super().predict(history, goal)


def test_frames_waiting_on_a_slow_field_lane_are_answered_exactly(tiny_model):
    metrics = ServerMetrics()
    scheduler = Scheduler(SlowField(tiny_model.engine), metrics, max_batch_size=4)
    clips = {i: moving_square(12, seed=i) for i in range(6)}
    out = _streams(
        scheduler, tiny_model, clips, lambda i: new_session(tiny_model, f"task {i % 2}", f"s{i}")
    )
    assert _predictions(metrics)["in_flight"] > 0, "no frame waited on the field lane"
    for i, clip in clips.items():
        ref = tiny_model.score_episode(clip, f"task {i % 2}").raw
        assert np.array_equal(out[i], ref, equal_nan=True), i


class FailsOnce(EngineWrapper):
    """The first field call fails (a simulated kernel failure), the others work."""

    def __init__(self, inner):
        super().__init__(inner)
        self.calls: list[int] = []

    def predict(self, history, goal):
        self.calls.append(len(history))
        if len(self.calls) == 1:
            raise RuntimeError("simulated kernel failure")
        return super().predict(history, goal)


def test_a_failed_precompute_is_recomputed_when_its_frame_arrives(tiny_model):
    metrics = ServerMetrics()
    engine = FailsOnce(tiny_model.engine)
    scheduler = Scheduler(engine, metrics)
    scheduler.start()
    try:
        sess = new_session(tiny_model, "push")
        frames = moving_square(6)
        outs = [_score(scheduler, tiny_model, sess, f, k) for k, f in enumerate(frames)]
    finally:
        scheduler.stop()
    # the failure left nothing behind: the frame whose precompute failed was integrated when
    # it arrived (one frame at a time, every other prediction was precomputed), and scored
    assert len(engine.calls) > 1 and _predictions(metrics)["now"] >= 1
    assert all(o.error is None for o in outs)
    raw = [o.raw for o in outs]
    assert np.array_equal(raw, tiny_model.score_episode(frames, "push").raw, equal_nan=True)


def test_predictions_are_counted_by_source(tiny_model):
    for precompute in (True, False):
        metrics = ServerMetrics()
        scheduler = Scheduler(tiny_model.engine, metrics, precompute=precompute)
        scheduler.start()
        try:
            sess = new_session(tiny_model, "push")
            outs = [
                _score(scheduler, tiny_model, sess, f, k) for k, f in enumerate(moving_square(12))
            ]
        finally:
            scheduler.stop()
        counts = _predictions(metrics)
        assert sum(counts.values()) == sum(o.ready for o in outs) > 0  # one per scored frame
        if precompute:  # one frame at a time: every context was complete a frame early
            assert counts["now"] == 0 and counts["precomputed"] > 0
        else:
            assert counts["now"] == sum(o.ready for o in outs)


def test_every_thread_has_one_job(tiny_model):
    """Encoder calls run only on the encoder lane, field calls only on the field lane,
    readouts only on the readout lane; only the scheduler thread writes episode state."""
    ran: dict[str, set[str]] = {}

    def note(what: str) -> None:
        ran.setdefault(what, set()).add(threading.current_thread().name)

    class Recording(EngineWrapper):
        def encode(self, frames):
            note("encode")
            return super().encode(frames)

        def predict(self, history, goal):
            note("predict")
            return super().predict(history, goal)

        def readout(self, *args):
            note("readout")
            return super().readout(*args)

    class RecordingState(EpisodeState):
        def push(self, placement, latent):
            note("push")
            return super().push(placement, latent)

        def keep_prediction(self, target, x1):
            note("keep")
            super().keep_prediction(target, x1)

    eng = tiny_model.engine

    def session(i):
        state = RecordingState(tiny_model.config, eng.goal("push"), progress_history=0)
        return Session(f"s{i}", "push", tiny_model.config.fps, False, state)

    scheduler = Scheduler(Recording(eng), ServerMetrics(), max_batch_size=4)
    clips = {i: moving_square(10, seed=i) for i in range(4)}
    out = _streams(scheduler, tiny_model, clips, session)
    assert ran == {
        "encode": {"d2r-encoder"},
        "predict": {"d2r-field"},
        "readout": {"d2r-readout"},
        "push": {"d2r-scheduler"},
        "keep": {"d2r-scheduler"},
    }
    for i, clip in clips.items():
        assert np.array_equal(out[i], tiny_model.score_episode(clip, "push").raw, equal_nan=True)


def test_a_queued_precompute_a_frame_waits_on_jumps_the_backlog():
    """The priority inversion of issue 42: a frame whose prediction was queued as precompute
    waited behind the whole precompute backlog. Promoted, it runs right after the call in hand."""
    from dream2reward.serving.scheduler import Lane

    gate, ran = threading.Event(), []

    def run(items):
        gate.wait(10)
        ran.extend(items)

    lane = Lane("test", run)
    lane.start()
    try:
        first, *backlog = [object() for _ in range(6)]
        lane.put([first])
        while lane.backlog:  # the lane holds `first`, blocked
            time.sleep(0.01)
        lane.put(backlog)  # precompute, not urgent
        lane.put([u := object()], urgent=True)
        assert lane.promote(backlog[3]) and not lane.promote(backlog[3]) and not lane.promote(u)
        gate.set()
        deadline = time.time() + 10
        while len(ran) < 7 and time.time() < deadline:
            time.sleep(0.01)
    finally:
        lane.stop()
    assert ran == [first, u, backlog[3], *backlog[:3], backlog[4]]


def test_precompute_is_shed_while_the_field_lane_is_backlogged(tiny_model):
    metrics = ServerMetrics()
    scheduler = Scheduler(tiny_model.engine, metrics, shed_backlog=0)  # always "backlogged"
    clips = {0: moving_square(10)}
    out = _streams(scheduler, tiny_model, clips, lambda i: new_session(tiny_model, "push"))
    counts = _predictions(metrics)
    assert counts["precomputed"] == 0 and counts["now"] > 0  # nothing done ahead of need
    assert np.array_equal(out[0], tiny_model.score_episode(clips[0], "push").raw, equal_nan=True)
