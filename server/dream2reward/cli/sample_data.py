"""`d2r data sample OUT`: stand-ins for a user's own recordings, made from the bundled sample
clip (a held-out Meta-World door-open expert episode, 32 frames at 26.7 fps), so every README
step runs before one has data of one's own.

    d2r data sample data/demo                 a labelled dataset of six variants (d2r label/eval)
    d2r data sample videos/ --format videos   the three successful variants as .mp4 files
    d2r data sample demos.hdf5                the same three as LIBERO-style HDF5 (upside down)
    d2r data sample clip.mp4                  the clip itself as one .mp4
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

FORMATS = ("dataset", "videos", "mp4", "hdf5")
HDF5_CAMERA = "agentview_rgb"  # LIBERO's name for the third-person camera


def load_sample() -> tuple[np.ndarray, float, str]:
    """The bundled clip: (frames (32, 128, 128, 3) uint8, fps, its task text)."""
    from dream2reward.cli.score import sample_clip

    with np.load(sample_clip()) as z:
        frames, ts, task = z["frames"], z["timestamps"], str(z["task"])
    return frames, (len(ts) - 1) / float(ts[-1] - ts[0]), task


def variants(frames: np.ndarray) -> list[tuple[str, np.ndarray, bool]]:
    """Six episodes made from one expert clip, each (id, frames, success): what a failure
    detector should separate. Every one plays at the clip's own frame rate."""
    half = len(frames) // 2
    return [
        ("forward", frames, True),
        ("reversed", frames[::-1], False),  # the door closes
        ("first-half", frames[:half], False),  # stops half-way
        ("second-half", frames[half:], True),  # starts half-way, ends open
        ("every-other", frames[::2], True),  # the same motion twice as fast
        ("still", np.repeat(frames[:1], len(frames), axis=0), False),  # never moves
    ]


def infer_format(out: Path) -> str:
    suffix = out.suffix.lower()
    return {".mp4": "mp4", ".hdf5": "hdf5", ".h5": "hdf5"}.get(suffix, "dataset")


def write_sample(out: str | Path, fmt: str | None = None) -> str:
    """Write the stand-in `fmt` (default: from OUT's suffix) at `out`; returns what was written."""
    from dream2reward.data.video import write_mp4

    out = Path(out)
    fmt = fmt or infer_format(out)
    frames, fps, task = load_sample()
    demos = [(eid, f) for eid, f, ok in variants(frames) if ok]
    if fmt == "dataset":
        from dream2reward.data import DatasetWriter, Episode, uniform_timestamps

        writer = DatasetWriter(out)
        for eid, f, ok in variants(frames):
            if eid not in writer:  # rerunning adds nothing
                ep = Episode(eid, task, f, uniform_timestamps(len(f), fps), ok, "sample_clip.npz")
                writer.add(ep, fps=fps)
        n = len(variants(frames))
        return f"{n} episodes (3 successful, 3 failed), task {task!r}"
    if fmt == "videos":
        out.mkdir(parents=True, exist_ok=True)
        for eid, f in demos:
            write_mp4(out / f"door-open-{eid}.mp4", f, fps)
        return f"{len(demos)} videos ({', '.join(e for e, _ in demos)}), task {task!r}"
    if fmt == "mp4":
        out.parent.mkdir(parents=True, exist_ok=True)
        write_mp4(out, frames, fps)
        return f"one video ({len(frames)} frames at {fps:g} fps), task {task!r}"
    if fmt == "hdf5":
        import h5py

        out.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(out, "w") as h:
            data = h.create_group("data")
            data.attrs["problem_info"] = json.dumps({"language_instruction": task})
            for i, (_, f) in enumerate(demos):  # LIBERO renders upside down: --flip undoes it
                data.create_dataset(f"demo_{i}/obs/{HDF5_CAMERA}", data=f[:, ::-1])
        return f"{len(demos)} demos in data/demo_i/obs/{HDF5_CAMERA}, upside down, task {task!r}"
    raise ValueError(f"unknown format {fmt!r}")
