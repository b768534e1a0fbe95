"""Reading and writing episode files: mp4 (OpenCV) and npz (`frames`, optional `timestamps`)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from dream2reward.foundations.errors import DataError

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm")


def read_frames(path: str | Path) -> tuple[np.ndarray, np.ndarray | None, float | None]:
    """Read an episode file -> (frames (T,H,W,3) uint8 RGB, timestamps or None, fps or None)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "file not found")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return (*_read_npz(path), None)
    if suffix in VIDEO_SUFFIXES:
        frames, fps = _read_video(path)
        return frames, None, fps
    raise DataError(path, f"unsupported file type {suffix!r}; use .npz or one of {VIDEO_SUFFIXES}")


def _read_npz(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        with np.load(path, allow_pickle=False) as z:
            if "frames" not in z:
                raise DataError(path, f"npz has no 'frames' array (keys: {sorted(z.files)})")
            frames = z["frames"]
            ts = z["timestamps"].astype(np.float64) if "timestamps" in z else None
    except DataError:
        raise
    except Exception as e:  # zipfile / numpy errors of every kind
        raise DataError(path, f"not a readable npz file ({e})") from None
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise DataError(
            path, f"'frames' must be uint8 (T, H, W, 3), got {frames.dtype} {frames.shape}"
        )
    if len(frames) == 0:
        raise DataError(path, "'frames' is empty")
    if ts is not None and ts.shape != (len(frames),):
        raise DataError(path, f"'timestamps' has shape {ts.shape}, expected ({len(frames)},)")
    return frames, ts


def _read_video(path: Path) -> tuple[np.ndarray, float | None]:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise DataError(path, "OpenCV cannot open this video (corrupt file or unknown codec)")
    fps = cap.get(cv2.CAP_PROP_FPS) or None
    frames = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    cap.release()
    if not frames:
        raise DataError(path, "video has no decodable frames")
    return np.stack(frames), (float(fps) if fps and fps > 0 else None)


def write_npz(
    path: str | Path,
    frames: np.ndarray,
    timestamps: np.ndarray | None = None,
    extra: dict[str, np.ndarray] | None = None,
) -> None:
    """Write an episode as compressed npz (the dataset format's native episode file); `extra`:
    more arrays (an episode's `step_*` arrays)."""
    arrays = {"frames": np.ascontiguousarray(frames, dtype=np.uint8)}
    if timestamps is not None:
        arrays["timestamps"] = np.asarray(timestamps, dtype=np.float64)
    np.savez_compressed(path, **arrays, **(extra or {}))


def read_steps(path: str | Path):
    """The `step_*` arrays of an episode .npz as `Steps`, or None (videos have none)."""
    from dream2reward.data.steps import Steps

    path = Path(path)
    if path.suffix.lower() != ".npz":
        return None
    with np.load(path, allow_pickle=False) as z:
        return Steps.from_arrays(z, path)


def write_mp4(path: str | Path, frames: np.ndarray, fps: float) -> None:
    """Write RGB frames as an mp4 (mp4v codec; lossy)."""
    h, w = frames.shape[1:3]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
    if not out.isOpened():
        raise DataError(path, "OpenCV cannot open an mp4 writer here")
    for f in frames:
        out.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    out.release()
