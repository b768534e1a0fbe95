"""Latents computed once by the frozen encoder and cached on disk.

Layout: CACHE/<encoder key>/<fps>/<episode id>.npy, fp16, shape (K, C, h, w): the episode's
grid latents (frames placed on the model grid by `GridClock`, gap steps interpolated), in
the encoder's native space. The encoder key hashes the encoder id and options, so changing
the encoder (or its resolution or layer) never reuses stale latents; re-training with the
same encoder never re-encodes.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import torch

from dream2reward.data.dataset import Dataset, EpisodeRecord
from dream2reward.encoders import VisualEncoder
from dream2reward.foundations.batch_invariance import encode_frames
from dream2reward.model.grid import GridClock, gap_fill


def encoder_key(encoder: VisualEncoder) -> str:
    return hashlib.sha256(encoder.spec.identity().encode()).hexdigest()[:16]


class LatentCache:
    def __init__(self, root: str | Path, encoder: VisualEncoder, fps: float):
        self.encoder, self.fps = encoder, float(fps)
        self.dir = Path(root) / encoder_key(encoder) / f"{self.fps:.4f}fps"
        self.dir.mkdir(parents=True, exist_ok=True)

    def path(self, dataset: Dataset, rec: EpisodeRecord) -> Path:
        tag = hashlib.sha256(str(dataset.root.resolve()).encode()).hexdigest()[:8]
        return self.dir / f"{tag}-{rec.id}.npy"

    def get(self, dataset: Dataset, rec: EpisodeRecord, batch_size: int = 64) -> np.ndarray:
        """Grid latents (K, C, h, w) float16, from the cache or freshly encoded."""
        p = self.path(dataset, rec)
        if p.is_file():
            return np.load(p)
        ep = dataset.load(rec)
        z = grid_latents(self.encoder, ep.frames, ep.timestamps, self.fps, batch_size)
        arr = z.numpy().astype(np.float16)
        # atomic: a killed run never leaves a half-written latent file; the temporary name is
        # the process's own, so two runs sharing a cache (a field and a head) never collide
        tmp = p.with_suffix(f".{os.getpid()}.tmp.npy")
        np.save(tmp, arr)
        tmp.replace(p)
        return arr


def grid_latents(
    encoder: VisualEncoder,
    frames: np.ndarray,
    timestamps: np.ndarray,
    fps: float,
    batch_size: int = 64,
) -> torch.Tensor:
    """Encode the on-grid frames and fill gap steps by linear interpolation (as EpisodeState)."""
    clock = GridClock(fps)
    placements = [clock.place(t) for t in timestamps]
    keep = [i for i, p in enumerate(placements) if p.step is not None]
    z = torch.cat(
        [
            encode_frames(encoder, frames[keep[b : b + batch_size]])
            for b in range(0, len(keep), batch_size)
        ]
    )
    steps = [placements[i].step for i in keep]
    out = torch.empty(steps[-1] + 1, *z.shape[1:])
    for n, k in enumerate(steps):
        out[k] = z[n]
        if n:
            for g, zg in gap_fill(steps[n - 1], z[n - 1], k, z[n]):
                out[g] = zg
    return out
