"""The on-disk dataset format and its reader/writer.

A dataset is a directory::

    DIR/episodes.jsonl      one JSON object per line (see EpisodeRecord)
    DIR/<path>              one file per episode: .npz (`frames` uint8 T×H×W×3, optional
                            `timestamps` float seconds, optional `step_*` arrays: the env
                            steps, `data.steps`) or a video (.mp4, read with OpenCV)
    DIR/provenance.jsonl    optional: what rendered it, one line per run (`data.provenance`)

Timestamps come from the npz when present, else from the record's `fps`, else from the
video container's frame rate. `success` is true/false for labelled rollouts and absent
(null) for demonstrations of unknown outcome, which training treats as positives.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from dream2reward.data.episode import Episode, uniform_timestamps
from dream2reward.data.video import read_frames, read_steps, write_npz
from dream2reward.foundations.errors import DataError

INDEX = "episodes.jsonl"


class EpisodeRecord(BaseModel):
    """One line of episodes.jsonl."""

    model_config = ConfigDict(extra="allow", frozen=True)

    # Unique episode id within the dataset.
    id: str
    # Natural-language goal text.
    task: str
    # Episode file, relative to the dataset directory.
    path: str
    # Frame rate when the file carries no timestamps.
    fps: float | None = None
    # Outcome label: True/False for labelled rollouts, None for unlabelled demonstrations.
    success: bool | None = None
    # Where the episode came from (generator, mode, original file).
    source: str = ""
    # Number of frames, when known (for progress bars and sanity checks).
    num_frames: int | None = None
    # Env steps recorded with the episode (`step_*` arrays in its npz; see data.steps), if any.
    env_steps: int | None = None


# what a folder of raw recordings holds, and the command that makes a dataset of it
RECORDINGS = {".mp4": "folder", ".avi": "folder", ".mov": "folder", ".mkv": "folder",
              ".webm": "folder", ".npz": "folder", ".hdf5": "hdf5", ".h5": "hdf5"}  # fmt: skip


def remedy(root: Path) -> str:
    """For a directory of recordings rather than a dataset: the `d2r data` command to run."""
    found = sorted({p.suffix for p in root.glob("*")} & set(RECORDINGS)) if root.is_dir() else []
    if not found:
        return ""
    if RECORDINGS[found[0]] == "hdf5":
        return (
            f"; {root} holds HDF5 files: make a dataset of one first, "
            "`d2r data hdf5 FILE --camera CAMERA --out data/mine`"
        )
    return (
        f"; {root} holds recordings ({', '.join(found)}): make a dataset of them first, "
        f'`d2r data folder {root} --task "WHAT THE ROBOT DOES" --out data/mine`'
    )


class Dataset:
    """Read access to a dataset directory."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        index = self.root / INDEX
        if not index.is_file():
            raise DataError(
                index, f"not a dataset directory: {INDEX} is missing{remedy(self.root)}"
            )
        self.records: list[EpisodeRecord] = []
        seen: set[str] = set()
        for lineno, line in enumerate(index.read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                rec = EpisodeRecord.model_validate_json(line)
            except ValidationError as e:
                raise DataError(f"{index}:{lineno}", f"bad record: {_first_error(e)}") from None
            if rec.id in seen:
                raise DataError(f"{index}:{lineno}", f"duplicate episode id {rec.id!r}")
            seen.add(rec.id)
            self.records.append(rec)

    def __len__(self) -> int:
        return len(self.records)

    def __iter__(self) -> Iterator[EpisodeRecord]:
        return iter(self.records)

    @property
    def tasks(self) -> list[str]:
        return sorted({r.task for r in self.records})

    def load(self, rec: EpisodeRecord) -> Episode:
        """Load one episode; every problem is a DataError naming the file."""
        path = self.root / rec.path
        frames, ts, video_fps = read_frames(path)
        if ts is None:
            fps = rec.fps or video_fps
            if fps is None:
                raise DataError(path, "no timestamps in the file and no fps in the record")
            ts = uniform_timestamps(len(frames), fps)
        if len(ts) > 1 and not np.all(np.diff(ts) > 0):
            raise DataError(path, "timestamps must be strictly increasing")
        return Episode(
            id=rec.id,
            task=rec.task,
            frames=frames,
            timestamps=ts,
            success=rec.success,
            source=rec.source,
            steps=read_steps(path) if rec.env_steps else None,
        )


class DatasetWriter:
    """Appends episodes to a dataset directory (creating it); safe to reopen and continue."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        (self.root / "episodes").mkdir(parents=True, exist_ok=True)
        self.index = self.root / INDEX
        self.ids: set[str] = set()
        if self.index.exists():
            self.ids = {
                json.loads(line)["id"]
                for line in self.index.read_text().splitlines()
                if line.strip()
            }

    def __contains__(self, episode_id: str) -> bool:
        return episode_id in self.ids

    def add(self, episode: Episode, **extra: object) -> EpisodeRecord:
        rel = f"episodes/{episode.id}.npz"
        steps = episode.steps
        write_npz(self.root / rel, episode.frames, episode.timestamps, steps and steps.arrays())
        rec = EpisodeRecord(
            id=episode.id,
            task=episode.task,
            path=rel,
            success=episode.success,
            source=episode.source,
            num_frames=len(episode),
            env_steps=len(steps) if steps is not None else None,
            **extra,
        )
        self.append(rec)
        return rec

    def append(self, rec: EpisodeRecord) -> None:
        if rec.id in self.ids:
            raise DataError(self.index, f"episode id {rec.id!r} already present")
        with self.index.open("a") as f:
            f.write(rec.model_dump_json(exclude_none=True) + "\n")
        self.ids.add(rec.id)


def _first_error(e: ValidationError) -> str:
    err = e.errors()[0]
    return f"{'.'.join(str(x) for x in err['loc']) or 'line'}: {err['msg']}"
