"""Frame decoding and validation: Image message -> (H, W, 3) uint8 RGB, or a typed rejection.

Size limits are checked before any pixel is decoded (PNG/JPEG headers are read first), so an
oversized or hostile image costs nothing but its bytes.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np

from dream2reward_client._proto.dream2reward.v1 import reward_pb2 as pb

Code = pb.FrameError.Code


class FrameRejected(Exception):
    def __init__(self, code: int, message: str):
        self.code, self.message = code, message
        super().__init__(message)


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
    """(width, height) from a PNG or JPEG header, None if neither."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24 and data[12:16] == b"IHDR":
        return struct.unpack(">II", data[16:24])
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 < len(data):  # walk JPEG markers to the first start-of-frame
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return w, h
        i += 2 + length
    return None
