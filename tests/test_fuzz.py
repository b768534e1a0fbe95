"""Fuzzing frame decoding and request validation: no crash, only typed rejections."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dream2reward.serving.codec import FrameRejected, decode_image, image_size
from dream2reward_client._proto.dream2reward.v1 import reward_pb2 as pb
from dream2reward_client.image import encode_png

PNG = encode_png(np.random.default_rng(0).integers(0, 255, (12, 10, 3), dtype=np.uint8))
LIMITS = {"max_bytes": 1 << 16, "max_pixels": 64 * 64}


def _decode(img: pb.Image) -> None:
    try:
        out = decode_image(img, LIMITS["max_bytes"], LIMITS["max_pixels"])
    except FrameRejected as e:
        assert e.code != 0 and e.message
        return
    assert out.dtype == np.uint8 and out.ndim == 3 and out.shape[2] == 3


@settings(max_examples=4000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=300))
def test_random_encoded_bytes(data):
    _decode(pb.Image(encoded=data))
    image_size(data)


@settings(max_examples=3000, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, len(PNG) - 1), st.integers(0, 255)), max_size=8),
    st.integers(8, len(PNG)),
)
def test_mutated_png(mutations, cut):
    data = bytearray(PNG[:cut])
    for pos, val in mutations:
        if pos < len(data):
            data[pos] = val
    _decode(pb.Image(encoded=bytes(data)))


@settings(max_examples=3000, deadline=None)
@given(
    st.binary(max_size=600),
    st.integers(0, 70),
    st.integers(0, 70),
    st.integers(0, 5),
    st.integers(0, 4),
)
def test_random_raw_images(data, h, w, c, dtype):
    _decode(pb.Image(raw=pb.RawImage(data=data, height=h, width=w, channels=c, dtype=dtype)))


@settings(max_examples=500, deadline=None)
@given(
    st.integers(1, 8), st.integers(1, 8), st.floats(allow_nan=True, allow_infinity=True, width=32)
)
def test_float_raw_with_special_values(h, w, value):
    a = np.full((h, w, 3), value, np.float32)
    _decode(
        pb.Image(
            raw=pb.RawImage(data=a.tobytes(), height=h, width=w, channels=3, dtype=pb.DTYPE_FLOAT32)
        )
    )


def test_random_request_streams_against_a_live_server(tiny_model):
    """Random sequences of start / frame / end messages: the server answers each call with
    scores or a typed status, never a crash or a hang."""
    import grpc

    from conftest import running_server
    from dream2reward_client._proto.dream2reward.v1 import reward_pb2_grpc as pb_grpc

    rng = np.random.default_rng(0)
    images = [
        pb.Image(encoded=PNG),
        pb.Image(encoded=b"junk"),
        pb.Image(),
        pb.Image(
            raw=pb.RawImage(data=b"\x00" * 12, height=2, width=2, channels=3, dtype=pb.DTYPE_UINT8)
        ),
    ]
    allowed = {
        grpc.StatusCode.FAILED_PRECONDITION,
        grpc.StatusCode.INVALID_ARGUMENT,
        grpc.StatusCode.NOT_FOUND,
        grpc.StatusCode.ALREADY_EXISTS,
    }
    with running_server(tiny_model) as srv:
        stub = pb_grpc.RewardServiceStub(grpc.insecure_channel(f"localhost:{srv.port}"))
        for _ in range(60):
            reqs = []
            for _ in range(int(rng.integers(1, 8))):
                k = rng.integers(4)
                if k == 0:
                    reqs.append(
                        pb.ScoreRequest(
                            start=pb.EpisodeStart(
                                task=["", "push", " "][rng.integers(3)],
                                fps=float(rng.choice([0, 10, -1])),
                                resume=bool(rng.integers(2)),
                                session_id=["", "s1"][rng.integers(2)],
                            )
                        )
                    )
                elif k == 1:
                    reqs.append(pb.ScoreRequest(end=pb.EpisodeEnd()))
                elif k == 2:
                    reqs.append(pb.ScoreRequest())
                else:
                    f = pb.Frame(index=int(rng.integers(0, 5)), image=images[rng.integers(4)])
                    if rng.integers(2):
                        f.timestamp = float(rng.choice([0.0, 0.1, -1.0, float("nan")]))
                    reqs.append(pb.ScoreRequest(frame=f))
            try:
                for resp in stub.Score(iter(reqs), timeout=30):
                    assert resp.WhichOneof("kind") in ("started", "score")
            except grpc.RpcError as e:
                assert e.code() in allowed, (e.code(), e.details())
                assert "Traceback" not in (e.details() or "")
