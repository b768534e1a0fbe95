"""Fuzzing frame decoding and request validation: no crash, only typed rejections; the size
checked before decoding is the size the decoder produces."""

from __future__ import annotations

import io
import struct

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dream2reward.serving.codec import FrameRejected, decode_image, image_size
from dream2reward_client.image import encode_png
from dream2reward_client.proto import pb

PNG = encode_png(np.random.default_rng(0).integers(0, 255, (12, 10, 3), dtype=np.uint8))
LIMITS = {"max_bytes": 1 << 16, "max_pixels": 64 * 64}


def small_jpeg(h: int = 16, w: int = 16) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.full((h, w, 3), 128, np.uint8)).save(buf, "JPEG")
    return buf.getvalue()


def sized_jpeg(w: int, h: int) -> bytes:
    """A small JPEG whose frame header claims w x h: libjpeg decodes it to that size (the
    missing data grey), so a few hundred bytes can become any number of pixels."""
    d = bytearray(small_jpeg())
    i = d.index(b"\xff\xc0")
    d[i + 5 : i + 9] = struct.pack(">HH", h, w)
    return bytes(d)


def disguised_jpeg(w: int, h: int) -> bytes:
    """`sized_jpeg(w, h)` behind a fill byte: FF FF 01 is, to libjpeg, a fill byte and a TEM
    marker, then a comment hiding a fake 16x16 frame header, then the real w x h one. A
    header walk that took the fill byte for a marker read the fake one (16x16)."""
    fake_sof = b"\xff\xc0\x00\x11\x08\x00\x10\x00\x10\x03\x01\x22\x00\x02\x11\x01\x03\x11\x01"
    head = b"\xff\xd8\xff\xff\x01"
    payload = b"\x00" * (515 - len(head) - 4) + fake_sof + b"\x00" * 4
    com = b"\xff\xfe" + struct.pack(">H", len(payload) + 2) + payload
    return head + com + sized_jpeg(w, h)[2:]


def test_a_fill_byte_does_not_hide_the_real_jpeg_size():
    big = disguised_jpeg(8000, 8000)
    assert image_size(big) == (8000, 8000)  # what libjpeg will produce, not the fake 16x16
    with pytest.raises(FrameRejected) as e:
        decode_image(pb.Image(encoded=big), 1 << 20, 2048 * 2048)
    assert pb.FrameError.Code.Name(e.value.code) == "TOO_LARGE" and "8000x8000" in e.value.message
    ok = disguised_jpeg(40, 30)  # small enough: decoded, at the size the header said
    assert image_size(ok) == (40, 30)
    assert decode_image(pb.Image(encoded=ok), 1 << 20, 64 * 64).shape == (30, 40, 3)


def _jpeg_segments(data: bytes) -> list[bytes]:
    """SOI, then the marker segments up to and including the frame header, then the rest."""
    out, i = [data[:2]], 2
    while True:
        marker, (length,) = data[i + 1], struct.unpack(">H", data[i + 2 : i + 4])
        out.append(data[i : i + 2 + length])
        i += 2 + length
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            out.append(data[i:])
            return out


JPEG_SEGMENTS = _jpeg_segments(small_jpeg(12, 20))


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(1, len(JPEG_SEGMENTS) - 1),
            st.sampled_from([b"\xff", b"\xff\xff", b"\x00", b"\x17\x2a", b"\xff\x00", b"\xff\x01"]),
        ),
        max_size=4,
    )
)
def test_the_checked_size_is_the_decoded_size(inserts):
    """Fill bytes, stray bytes, stuffed zeros and TEM markers between segments: whenever the
    decoder produces an image, the header walk said its size."""
    segs = list(JPEG_SEGMENTS)
    for pos, junk in sorted(inserts, reverse=True):
        segs.insert(pos, junk)
    data = b"".join(segs)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is not None:
        assert image_size(data) == (img.shape[1], img.shape[0])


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
    from dream2reward_client.proto import pb_grpc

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
