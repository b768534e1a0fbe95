"""The model worker without gRPC: the batching window and the field lane."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
import torch

from conftest import moving_square
from dream2reward.model.episode_state import EpisodeState
from dream2reward.serving.metrics import ServerMetrics
from dream2reward.serving.model_worker import FrameJob, ModelWorker


def _session(model, task: str):
    return SimpleNamespace(state=EpisodeState(model.config, model.engine.goal(task)))


def _score(worker, model, sess, frame, k):
    return worker.submit(FrameJob(sess, frame, k / model.config.fps, time.perf_counter())).result(
        30
    )


def test_a_lone_stream_does_not_wait_for_batch_mates(tiny_model):
    worker = ModelWorker(tiny_model.engine, ServerMetrics(), max_queue_delay_ms=400)
    worker.start()
    try:
        sess = _session(tiny_model, "push")
        outs = [_score(worker, tiny_model, sess, f, k) for k, f in enumerate(moving_square(5))]
        assert max(o.queue_ms for o in outs) < 200  # never the 400 ms window
        # a second active session: now a frame waits for its batch-mate, up to the window
        other = _session(tiny_model, "pull")
        _score(worker, tiny_model, other, moving_square(1)[0], 0)
        late = _score(worker, tiny_model, sess, moving_square(6)[5], 5)
        assert late.queue_ms >= 300
    finally:
        worker.stop()


def test_frames_waiting_on_a_slow_field_lane_are_answered_exactly(tiny_model):
    worker = ModelWorker(tiny_model.engine, ServerMetrics(), max_batch_size=4)
    lane, integrate, late = worker.field, worker.field.integrate, []
    answer_late = worker._late

    def slow_integrate(reqs):  # a slow lane: frames arrive before their predictions
        if threading.current_thread().name == "d2r-field":
            time.sleep(0.02)
        return integrate(reqs)

    def counted_late(item, fut, t0):
        late.append(item[1])
        answer_late(item, fut, t0)

    lane.integrate, worker._late = slow_integrate, counted_late
    worker.start()
    clips = {i: moving_square(12, seed=i) for i in range(6)}
    out: dict[int, list[float]] = {}

    def stream(i):
        sess = _session(tiny_model, f"task {i % 2}")
        out[i] = [_score(worker, tiny_model, sess, f, k).raw for k, f in enumerate(clips[i])]

    try:
        threads = [threading.Thread(target=stream, args=(i,)) for i in clips]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
    finally:
        worker.stop()
    assert late, "no frame waited on the field lane"
    for i, clip in clips.items():
        ref = tiny_model.score_episode(clip, f"task {i % 2}").raw
        assert np.array_equal(out[i], ref, equal_nan=True), i


def test_a_failed_precompute_is_recomputed_when_its_frame_arrives(tiny_model):
    worker = ModelWorker(tiny_model.engine, ServerMetrics())
    lane, integrate, calls = worker.field, worker.field.integrate, []

    def flaky(reqs):
        calls.append(len(reqs))
        if len(calls) == 1:
            raise RuntimeError("simulated kernel failure")
        return integrate(reqs)

    lane.integrate = flaky
    worker.start()
    try:
        sess = _session(tiny_model, "push")
        frames = moving_square(6)
        raw = [_score(worker, tiny_model, sess, f, k).raw for k, f in enumerate(frames)]
    finally:
        worker.stop()
    # the failure left nothing behind (only targets after the last frame may still be queued:
    # a frame is answered before its batch hands its ahead targets to the lane)
    assert len(calls) > 1 and all(t >= len(frames) for _, t in lane._pending)
    assert np.array_equal(raw, tiny_model.score_episode(frames, "push").raw, equal_nan=True)


def _predictions(metrics) -> dict[str, float]:
    fam = next(f for f in metrics.registry.collect() if f.name == "d2r_predictions")
    return {s.labels["source"]: s.value for s in fam.samples if s.name.endswith("_total")}


def test_predictions_are_counted_by_source(tiny_model):
    for precompute in (True, False):
        metrics = ServerMetrics()
        worker = ModelWorker(tiny_model.engine, metrics, precompute=precompute)
        worker.start()
        try:
            sess = _session(tiny_model, "push")
            outs = [_score(worker, tiny_model, sess, f, k) for k, f in enumerate(moving_square(12))]
        finally:
            worker.stop()
        counts = _predictions(metrics)
        assert sum(counts.values()) == sum(o.ready for o in outs) > 0  # one per scored frame
        if precompute:  # one frame at a time: every context was complete a frame early
            assert counts["now"] == 0 and counts["precomputed"] > 0
        else:
            assert counts["now"] == sum(o.ready for o in outs)


def test_the_field_lane_takes_encoder_calls_and_latents_stay_exact(tiny_model):
    eng = tiny_model.engine
    worker = ModelWorker(eng, ServerMetrics())
    lane, ran_on = worker.field, []
    worker.start()
    try:

        def slow_features(part):  # the encoder lane dawdles, so the idle field lane joins in
            ran_on.append(threading.current_thread().name)
            if threading.current_thread().name == "d2r-model-test":
                time.sleep(0.05)
            return eng._features(part)

        frames = list(moving_square(6 * eng.encoder_sizes().hi + 1))
        pixels = eng.vision.preprocess(frames)
        parts = [pixels[i : i + 2] for i in range(0, len(pixels) - 1, 2)]
        out: list = []

        def encoder_lane():  # as inside engine.encode: the engine's thread count
            with eng.pinned():
                out.append(lane.share(slow_features, parts))

        t = threading.Thread(target=encoder_lane, name="d2r-model-test")
        t.start()
        t.join(60)
        assert "d2r-field" in ran_on and "d2r-model-test" in ran_on
        assert len(ran_on) == len(parts)  # each call ran once
        with eng.pinned():
            ref = [eng._features(p) for p in parts]
        assert all(torch.equal(o, r) for o, r in zip(out[0], ref, strict=True))
        # and through the engine: the same latents as one thread alone
        assert torch.equal(eng.encode(frames, lane.share), eng.encode(frames))
    finally:
        worker.stop()
