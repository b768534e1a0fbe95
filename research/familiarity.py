"""Familiarity flag rates of issue 46, per viewpoint kind and per expert / failure.

    python -m research.familiarity --model CKPT --data data/mw-dev-views [--out F.json]

CKPT has a familiarity fitted (`d2r familiarity`). Each episode of `--data` is scored as the
server scores it (RewardModel.score_episodes); its familiarity is the median φ_t of its scored
frames and it is flagged below the checkpoint's threshold. Rows: every viewpoint kind of the
recipe (`viewpoint_kind`), expert and failure apart, and the unions `trained` (kinds in the
model's ModelInfo.training.viewpoints) and `held out` (the rest).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dream2reward import EpisodeInput, RewardModel
from dream2reward.data.dataset import Dataset
from dream2reward.data.viewpoint import recorded_kind, trained_viewpoints
from dream2reward.foundations.errors import DataError


def episode_rows(model: RewardModel, ds: Dataset) -> list[dict]:
    out = []
    for rec in ds:
        ep = ds.load(rec)
        s = model.score_episodes([EpisodeInput(ep.frames, ep.task, timestamps=ep.timestamps)])[0]
        out.append(
            {
                "id": rec.id,
                "kind": recorded_kind(rec.model_extra or {}, rec.source),
                "failure": rec.success is False,
                "familiarity": s.episode_familiarity,
            }
        )
    return out


def flag_table(rows: list[dict], threshold: float, trained: list[str]) -> dict[str, dict]:
    """Row name -> {episodes, flagged}: per kind and role, then trained / held-out unions."""
    groups: dict[str, list[bool]] = {}
    for r in rows:
        flag = bool(r["familiarity"] < threshold)
        role = "failure" if r["failure"] else "expert"
        union = "trained" if r["kind"] in trained else "held out"
        for key in (f"{r['kind']} {role}", f"{union} {role}"):
            groups.setdefault(key, []).append(flag)
    return {
        k: {"episodes": len(v), "flagged": float(np.mean(v))} for k, v in sorted(groups.items())
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args()
    model = RewardModel.load(a.model)
    fam = model.engine.familiarity
    if fam is None:
        raise DataError(a.model, "no familiarity fitted: run `d2r familiarity` on it first")
    rows = episode_rows(model, Dataset(a.data))
    table = flag_table(rows, fam.threshold, trained_viewpoints(model.meta))
    print(f"threshold {fam.threshold:.4f} ({fam.reference_episodes} reference episodes)")
    for k, v in table.items():
        print(f"{k:24s} {v['episodes']:4d} episodes  flagged {100 * v['flagged']:5.1f} %")
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps({"threshold": fam.threshold, "rows": table, "episodes": rows}))


if __name__ == "__main__":
    main()
