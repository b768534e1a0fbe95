"""`d2r mix-heads`: one progress head made of several, for a checkpoint's `progress/`.

p_t = Σ_i v_i p_t^i with v_i = w_i / Σ_j w_j, so p_t stays in [0, 1] and a model serving it at
progress_weight W = Σ_j w_j gives r_t + W p_t = r_t + Σ_i w_i p_t^i (model.progress_head reads
the members; each keeps its own history, normaliser and network). Every member must be a plain
`d2r train-baseline --kind progress` head on the same encoders, grid and latents.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
from pathlib import Path

from safetensors.torch import load_file, save_file

from dream2reward.baselines.common import BASELINE_FILE, WEIGHTS_FILE
from dream2reward.foundations.errors import CheckpointError, InputError
from dream2reward.model.config import MAX_PROGRESS_WEIGHT

MAX_MEMBERS = 8
SHARED = ("vision", "language", "fps", "channels", "latent_shape")  # what members must share


def mix_heads(heads: list[tuple[Path, float]], out: str | Path) -> float:
    """Write the mixture of `heads` ((directory, weight w_i), ...) to `out`; returns Σ w_i, the
    progress_weight that serves r_t + Σ w_i p_t^i."""
    if not 2 <= len(heads) <= MAX_MEMBERS:
        raise InputError(f"mix 2..{MAX_MEMBERS} progress heads; {len(heads)} given")
    out = Path(out)
    sources = [Path(path).resolve() for path, _ in heads]
    if len(set(sources)) < len(sources):
        raise InputError("a head is given twice; give each head once with its total weight")
    if out.resolve() in sources or (out.exists() and any(out.iterdir())):
        raise InputError(f"--out {out} is not empty (or is one of the heads); give a new directory")
    for path, w in heads:
        if not (math.isfinite(w) and 0 < w <= MAX_PROGRESS_WEIGHT):
            raise InputError(
                f"{path}: weight {w} is out of range; give 0 < w <= {MAX_PROGRESS_WEIGHT:g}"
            )
    metas, tensors = [], []
    for path, _ in heads:
        try:
            meta = json.loads((Path(path) / BASELINE_FILE).read_text())
            tensors.append(load_file(str(Path(path) / WEIGHTS_FILE)))
        except Exception as e:  # OSError, JSON errors, safetensors' own error type
            raise CheckpointError(
                f"{path}: unreadable progress head ({type(e).__name__}: {e})"
            ) from None
        history = meta.get("history") if isinstance(meta, dict) else None
        if (
            not isinstance(meta, dict)
            or meta.get("kind") != "progress"
            or "members" in meta
            or isinstance(history, bool)
            or not isinstance(history, int)
        ):
            kind = meta.get("kind") if isinstance(meta, dict) else None
            raise CheckpointError(
                f"{path}: not a single progress head (kind {kind!r}); mix the "
                "`d2r train-baseline --kind progress` heads themselves"
            )
        metas.append(meta)
    first = metas[0]
    for (path, _), meta in zip(heads[1:], metas[1:], strict=True):
        differ = [k for k in SHARED if meta.get(k) != first.get(k)]
        if differ:
            raise CheckpointError(
                f"{path}: its {', '.join(differ)} differ from {heads[0][0]}'s; every member "
                "must read the same encoders, grid and latents"
            )
    total = sum(w for _, w in heads)
    if total > MAX_PROGRESS_WEIGHT:
        raise InputError(
            f"the weights sum to {total:g}, above the largest progress_weight "
            f"({MAX_PROGRESS_WEIGHT:g}) a model can serve them at; give smaller weights"
        )
    members = [
        {
            "weight": w / total,
            "history": meta["history"],
            "net": meta.get("net", {}),
            **{k: meta[k] for k in ("label", "mismatch", "train_episodes", "steps") if k in meta},
        }
        for (path, w), meta in zip(heads, metas, strict=True)
    ]
    mixed = {k: first[k] for k in SHARED} | {
        "kind": "progress",
        "name": "progress-mixture",
        "history": max(m["history"] for m in members),
        "members": members,
        "progress_weight": total,  # what serves r + Σ w_i p_i
        "tasks": sorted({t for m in metas for t in m.get("tasks", [])}),
    }
    flat = {f"m{i}.{k}": v.contiguous() for i, t in enumerate(tensors) for k, v in t.items()}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=out.parent))  # whole or nothing
    try:
        save_file(flat, str(tmp / WEIGHTS_FILE))
        (tmp / BASELINE_FILE).write_text(json.dumps(mixed, indent=1))
        if out.exists():
            out.rmdir()  # empty, checked above
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return total
