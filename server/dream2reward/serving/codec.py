"""Frame decoding and validation: Image message -> (H, W, 3) uint8 RGB, or a typed rejection.

Size limits are checked before any pixel is decoded (PNG/JPEG headers are read first), so an
oversized or hostile image costs nothing but its bytes. The JPEG header is walked the way
libjpeg's marker reader walks it (fill bytes, stray bytes between segments), so the size
checked is the size the decoder will produce; the decoded size is checked again after.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np

from dream2reward_client.proto import pb

Code = pb.FrameError.Code


class FrameRejected(Exception):
    def __init__(self, code: int, message: str):
        self.code, self.message = code, message
        super().__init__(message)


def fingerprint(img: pb.Image) -> int:
    """A keyed hash of the image as sent (Python's per-process SipHash: ~12 µs for 50 kB), to
    tell a resend of a frame from a different frame under the same index."""
    kind = img.WhichOneof("data")
    if kind == "encoded":
        return hash(img.encoded)
    if kind == "raw":
        r = img.raw
        return hash((r.data, r.height, r.width, r.channels, r.dtype))
    return 0


def decodes_cheaply(img: pb.Image) -> bool:
    """Raw uint8 pixels: a bounds check and a copy, cheap enough for the event loop (PNG/JPEG
    and float32 conversion go to a thread)."""
    return img.WhichOneof("data") == "raw" and img.raw.dtype == pb.DTYPE_UINT8


def decode_image(img: pb.Image, max_bytes: int, max_pixels: int) -> np.ndarray:
    kind = img.WhichOneof("data")
    if kind is None:
        raise FrameRejected(
            Code.MISSING_IMAGE,
            "frame has no image; set image.encoded "
            "(JPEG/PNG bytes) or image.raw (pixels with height, width, dtype)",
        )
    if kind == "encoded":
        return _decode_encoded(img.encoded, max_bytes, max_pixels)
    return _decode_raw(img.raw, max_bytes, max_pixels)


def _decode_encoded(data: bytes, max_bytes: int, max_pixels: int) -> np.ndarray:
    if len(data) > max_bytes:
        raise FrameRejected(
            Code.TOO_LARGE,
            f"image is {len(data)} bytes, the limit is {max_bytes}; downscale or use JPEG",
        )
    size = image_size(data)
    if size is None:
        raise FrameRejected(
            Code.UNDECODABLE,
            "image bytes are neither PNG nor JPEG; send a PNG/JPEG file or raw pixels",
        )
    w, h = size
    if w * h > max_pixels:
        raise FrameRejected(
            Code.TOO_LARGE,
            f"image is {w}x{h}, more than the {max_pixels} "
            "pixel limit; downscale it (the model's input size is in ModelInfo)",
        )
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None or bgr.ndim != 3 or bgr.shape[2] != 3 or 0 in bgr.shape:
        raise FrameRejected(
            Code.UNDECODABLE, "image could not be decoded (truncated or corrupt PNG/JPEG)"
        )
    if bgr.shape[0] * bgr.shape[1] > max_pixels:  # the header said otherwise: never accept it
        raise FrameRejected(
            Code.TOO_LARGE,
            f"image decodes to {bgr.shape[1]}x{bgr.shape[0]}, more than the {max_pixels} "
            "pixel limit; downscale it",
        )
    return np.ascontiguousarray(bgr[:, :, ::-1])


def _decode_raw(raw: pb.RawImage, max_bytes: int, max_pixels: int) -> np.ndarray:
    h, w, c = raw.height, raw.width, raw.channels
    if c != 3 or h == 0 or w == 0:
        raise FrameRejected(
            Code.BAD_SHAPE, f"raw image must be height x width x 3 (RGB), got {h}x{w}x{c}"
        )
    if h * w > max_pixels:
        raise FrameRejected(
            Code.TOO_LARGE,
            f"raw image is {w}x{h}, more than the {max_pixels} pixel limit; downscale it",
        )
    if len(raw.data) > max_bytes:
        raise FrameRejected(
            Code.TOO_LARGE, f"raw image is {len(raw.data)} bytes, the limit is {max_bytes}"
        )
    if raw.dtype == pb.DTYPE_UINT8:
        if len(raw.data) != h * w * 3:
            raise FrameRejected(
                Code.BAD_SHAPE, f"uint8 {h}x{w}x3 needs {h * w * 3} bytes, got {len(raw.data)}"
            )
        return np.frombuffer(raw.data, np.uint8).reshape(h, w, 3).copy()
    if raw.dtype == pb.DTYPE_FLOAT32:
        if len(raw.data) != h * w * 3 * 4:
            raise FrameRejected(
                Code.BAD_SHAPE, f"float32 {h}x{w}x3 needs {h * w * 12} bytes, got {len(raw.data)}"
            )
        a = np.frombuffer(raw.data, "<f4").reshape(h, w, 3)
        if not np.isfinite(a).all():
            raise FrameRejected(Code.NOT_FINITE, "raw float32 image contains NaN or inf")
        if a.min() < 0 or a.max() > 1:
            raise FrameRejected(
                Code.BAD_DTYPE, "float32 pixels must lie in [0, 1]; send uint8 0..255 otherwise"
            )
        return np.rint(a * 255).astype(np.uint8)
    raise FrameRejected(
        Code.BAD_DTYPE, f"raw image dtype {raw.dtype} is not DTYPE_UINT8 or DTYPE_FLOAT32"
    )


def image_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG or JPEG header, None if neither (or if the JPEG header is
    one libjpeg would refuse)."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        if len(data) >= 24 and data[12:16] == b"IHDR":  # libpng requires IHDR first
            return struct.unpack(">II", data[16:24])
        return None
    if data[:2] != b"\xff\xd8":
        return None
    return _jpeg_size(data)


# SOFn markers: C0..CF except DHT (C4), JPG (C8) and DAC (CC)
_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
# markers without a length field that libjpeg skips before the frame header: RSTn, TEM
_BARE = frozenset(range(0xD0, 0xD8)) | {0x01}


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """The first frame header's size, found as libjpeg's `next_marker` finds markers: it skips
    any bytes that are not 0xFF, any run of 0xFF fill bytes, and FF 00 pairs. Anything libjpeg
    stops at before a frame header (a second SOI, SOS, EOI, a bad length) is None."""
    i, n = 2, len(data)
    while True:
        while i < n and data[i] != 0xFF:  # stray bytes (libjpeg warns and skips them)
            i += 1
        while i < n and data[i] == 0xFF:  # fill bytes
            i += 1
        if i >= n:
            return None
        marker = data[i]
        i += 1
        if marker == 0x00:  # a stuffed zero: not a marker, keep scanning
            continue
        if marker in _BARE:
            continue
        if marker in (0xD8, 0xD9, 0xDA):  # SOI again, EOI, or SOS before any frame header
            return None
        if i + 2 > n:
            return None
        (length,) = struct.unpack(">H", data[i : i + 2])
        if length < 2:
            return None
        if marker in _SOF:
            if length < 8 or i + 7 > n:
                return None
            h, w = struct.unpack(">HH", data[i + 3 : i + 7])
            return w, h
        i += length
