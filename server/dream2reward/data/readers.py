"""Converters from common layouts into the dataset format.

- `import_video_folder`: a folder of videos (mp4 …) or npz files, all of one task.
- `import_hdf5`: robomimic / LIBERO HDF5 (`data/demo_i/obs/<camera>`, uint8 T×H×W×3),
  one episode per demo; the task comes from the file's `data` attributes
  (`problem_info` JSON with `language_instruction`, as LIBERO writes it) or `--task`.

Each run that writes episodes appends its source and the decoders' versions to the dataset's
provenance.jsonl (data.provenance), even if it stops part-way.

Each bad input file or demo is reported with its name and problem and skipped, so one bad
episode never silently poisons a run; the import fails only when nothing usable is left.
"""

from __future__ import annotations

import contextlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dream2reward.data import provenance
from dream2reward.data.dataset import DatasetWriter
from dream2reward.data.episode import Episode, uniform_timestamps
from dream2reward.data.steps import Steps
from dream2reward.data.video import VIDEO_SUFFIXES, read_frames
from dream2reward.foundations.errors import DataError


@dataclass
class ImportReport:
    written: int = 0
    skipped: list[str] = field(default_factory=list)  # "path: problem"
    present: int = 0  # already in the dataset (a resumed import)

    def check(self, source: object) -> ImportReport:
        if self.written + self.present == 0:
            raise DataError(
                source,
                "no usable episodes"
                + (f"; problems: {'; '.join(self.skipped[:5])}" if self.skipped else ""),
            )
        return self


def uniform_rate(ts: np.ndarray, tol: float = 0.01) -> float | None:
    """The frame rate of timestamps that are evenly spaced (within `tol`), else None."""
    d = np.diff(np.asarray(ts, dtype=np.float64))
    if len(d) == 0 or not np.all(d > 0):
        return None
    step = float(np.median(d))
    return round(1.0 / step, 6) if np.all(np.abs(d - step) <= tol * step) else None


def import_video_folder(
    src: str | Path,
    out: str | Path,
    task: str,
    fps: float | None = None,
    success: bool | None = None,
) -> ImportReport:
    src, rep = Path(src), ImportReport()
    writer = DatasetWriter(out)
    files = sorted(p for p in src.iterdir() if p.suffix.lower() in (*VIDEO_SUFFIXES, ".npz"))
    if not files:
        raise DataError(
            src, f"no video or npz files in this folder (looked for {(*VIDEO_SUFFIXES, '.npz')})"
        )
    recipe = {"generator": "folder", "src": str(src.resolve()), "task": task, "fps": fps}
    with _recorded(out, recipe | {"success": success}, rep):
        for p in files:
            eid = p.stem
            if eid in writer:
                rep.present += 1
                continue
            try:
                frames, ts, video_fps = read_frames(p)
                rate = fps or video_fps
                if ts is None:
                    if rate is None:
                        raise DataError(p, "no frame rate in the file; pass --fps")
                    ts = uniform_timestamps(len(frames), rate)
                else:
                    rate = rate or uniform_rate(ts)
                # the record keeps the rate (None: irregular timestamps), the grid `d2r train` uses
                ep = Episode(eid, task, frames, ts, success=success, source=str(p))
                writer.add(ep, **({"fps": rate} if rate else {}))
                rep.written += 1
            except DataError as e:
                rep.skipped.append(str(e))
    return rep.check(src)


@contextlib.contextmanager
def _recorded(out, recipe: dict, rep: ImportReport):
    """Record the import's provenance once it ends (even part-way), if it wrote episodes."""
    try:
        yield
    finally:
        if rep.written:
            provenance.record(out, recipe, rep.written, render=False)


def import_hdf5(
    path: str | Path,
    out: str | Path,
    camera: str = "agentview_rgb",
    task: str | None = None,
    fps: float = 20.0,
    flip: bool = False,
    success: bool | None = None,
    state_keys: tuple[str, ...] | None = None,
) -> ImportReport:
    """Import robomimic / LIBERO demos: frames from obs/<camera>, and, when the demo has
    `actions`, its env steps (`data.steps`): observations = the `state_keys` of obs (default:
    every low-dimensional one, in name order) concatenated, the last from next_obs; frame i
    is observation i."""
    import h5py

    path, rep = Path(path), ImportReport()
    writer = DatasetWriter(out)
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DataError(path, f"not a readable HDF5 file ({e})") from None
    with f:
        if "data" not in f:
            raise DataError(
                path,
                "no 'data' group: expected the robomimic / LIBERO layout data/demo_i/obs/<camera>",
            )
        text = task or _hdf5_task(f["data"], path)
        demos = sorted(f["data"].keys(), key=lambda k: (len(k), k))
        recipe = {"generator": "hdf5", "src": str(path.resolve()), "camera": camera, "task": text}
        recipe |= {"fps": fps, "flip": flip, "success": success, "state_keys": state_keys}
        with _recorded(out, recipe, rep):
            for name in demos:
                eid = f"{path.stem}-{name}"
                if eid in writer:
                    rep.present += 1
                    continue
                where = f"{path}:data/{name}/obs/{camera}"
                try:
                    obs = f["data"][name].get("obs")
                    if obs is None or camera not in obs:
                        cams = sorted(obs.keys()) if obs is not None else []
                        raise DataError(where, f"missing; cameras present: {cams}")
                    frames = np.asarray(obs[camera])
                    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
                        raise DataError(
                            where, f"expected uint8 T×H×W×3, got {frames.dtype} {frames.shape}"
                        )
                    if flip:  # LIBERO renders upside down
                        frames = np.ascontiguousarray(frames[:, ::-1])
                    demo = f["data"][name]
                    writer.add(
                        Episode(
                            eid,
                            text,
                            frames,
                            uniform_timestamps(len(frames), fps),
                            success=success,
                            source=where,
                            steps=_hdf5_steps(demo, state_keys, fps, f"{path}:data/{name}"),
                        ),
                        fps=fps,
                    )
                    rep.written += 1
                except DataError as e:
                    rep.skipped.append(str(e))
    return rep.check(path)


def _hdf5_steps(demo, state_keys, fps: float, where: str) -> Steps | None:
    """A robomimic demo's env steps, or None when it has no actions."""
    if "actions" not in demo:
        return None
    actions = np.asarray(demo["actions"], np.float64)
    obs, nxt = demo["obs"], demo.get("next_obs")
    keys = state_keys or tuple(
        sorted(k for k in obs if obs[k].ndim == 2 and obs[k].dtype.kind == "f")
    )
    missing = [k for k in keys if k not in obs or (nxt is not None and k not in nxt)]
    if not keys or missing:
        have = sorted(k for k in obs if obs[k].ndim == 2)
        raise DataError(where, f"state keys {missing or 'none'} missing; low-dim obs: {have}")
    states = np.concatenate([np.asarray(obs[k], np.float64) for k in keys], axis=1)
    last = (
        np.concatenate([np.asarray(nxt[k][-1:], np.float64) for k in keys], axis=1)
        if nxt is not None
        else states[-1:]  # no next_obs: the final observation repeats the last
    )
    n = len(actions)
    if len(states) != n:
        raise DataError(where, f"{n} actions but {len(states)} observations")
    terminated = np.asarray(demo["dones"], bool) if "dones" in demo else np.zeros(n, bool)
    truncated = np.zeros(n, bool)
    truncated[-1] = not terminated[-1]
    try:
        return Steps(
            observations=np.concatenate([states, last]),
            actions=actions,
            timestamps=np.arange(n + 1) / fps,
            terminations=terminated,
            truncations=truncated,
            rewards=np.asarray(demo["rewards"], np.float64) if "rewards" in demo else None,
        )
    except ValueError as e:
        raise DataError(where, str(e)) from None


def _hdf5_task(data, path: Path) -> str:
    info = data.attrs.get("problem_info")
    if info is not None:
        try:
            text = json.loads(info).get("language_instruction")
            if text:
                return str(text).strip()
        except (TypeError, ValueError):
            pass
    raise DataError(
        path,
        "no task text in the file (data.attrs['problem_info'] has no "
        "language_instruction); pass --task",
    )
