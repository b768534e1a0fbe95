"""Training state on disk (for kill-and-resume), without pickle.

    OUT/state/state.safetensors   field, EMA field, normaliser, AdamW moments, RNG state
    OUT/state/state.json          step, settings, optimizer scalars, train/val split
Written atomically (temp dir + rename), so a run killed mid-write resumes from the last
complete checkpoint.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file


def save_state(
    out: Path,
    step: int,
    tensors: dict[str, torch.Tensor],
    optimizer: torch.optim.Optimizer,
    doc: dict,
) -> None:
    tensors = dict(tensors)
    opt = optimizer.state_dict()
    scalars = {}
    for pid, st in opt["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v) and v.dim() > 0:
                tensors[f"opt.{pid}.{k}"] = v
            else:
                scalars[f"{pid}.{k}"] = float(v)
    doc = {**doc, "step": step, "opt_scalars": scalars, "opt_groups": opt["param_groups"]}
    tmp, final = out / "state.tmp", out / "state"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_file(
        {k: v.detach().contiguous() for k, v in tensors.items()}, str(tmp / "state.safetensors")
    )
    (tmp / "state.json").write_text(json.dumps(doc, indent=1))
    old = out / "state.old"
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        final.rename(old)
    tmp.rename(final)
    shutil.rmtree(old, ignore_errors=True)


def load_state(out: Path) -> tuple[dict, dict[str, torch.Tensor]] | None:
    d = out / "state"
    if not (d / "state.json").is_file():
        return None
    return json.loads((d / "state.json").read_text()), load_file(str(d / "state.safetensors"))


def restore_optimizer(
    optimizer: torch.optim.Optimizer, doc: dict, tensors: dict[str, torch.Tensor]
) -> None:
    state: dict[int, dict] = {}
    for key, v in tensors.items():
        if key.startswith("opt."):
            _, pid, k = key.split(".", 2)
            state.setdefault(int(pid), {})[k] = v
    for key, v in doc["opt_scalars"].items():
        pid, k = key.split(".", 1)
        state.setdefault(int(pid), {})[k] = torch.tensor(v)
    optimizer.load_state_dict({"state": state, "param_groups": doc["opt_groups"]})
