"""How closely a student model's rewards follow its teacher's, frame by frame (issue 43: a
cheaper field "at equal fidelity").

    python -m research.field_fidelity TEACHER_REPORT STUDENT_REPORT

Both are `d2r eval --out` reports on the same episodes. For the paper's reward alone
(w = 0: what the field decides) and for the served reward, over every frame both scored: the
Pearson correlation, the mean and 99th percentile of |student - teacher|, and the same for the
episode means (what the AUCs rank). A report pair of other episodes is refused.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

TERMS = ("paper's reward (w=0)", "Dream2Reward")


def per_frame(report: Path, term: str) -> tuple[list[str], list[np.ndarray]]:
    z = np.load(report / "streams.npz", allow_pickle=False)
    n = len(z["success"])
    return [str(x) for x in z["episode/id"]], [
        np.asarray(z[f"{term}/{i}"], float) for i in range(n)
    ]


def agreement(teacher: list[np.ndarray], student: list[np.ndarray]) -> dict[str, float]:
    """Frame and episode-mean agreement of two lists of per-frame rewards (NaN: not scored)."""
    a = np.concatenate(teacher)
    b = np.concatenate(student)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    ma = np.array([np.nanmean(x) for x in teacher])
    mb = np.array([np.nanmean(x) for x in student])
    d = np.abs(b - a)
    return {
        "frames": int(ok.sum()),
        "frame_r": float(np.corrcoef(a, b)[0, 1]),
        "frame_mean_abs_diff": float(d.mean()),
        "frame_p99_abs_diff": float(np.percentile(d, 99)),
        "episode_r": float(np.corrcoef(ma, mb)[0, 1]),
        "episode_mean_abs_diff": float(np.abs(mb - ma).mean()),
    }


def compare(teacher: Path, student: Path) -> dict[str, dict[str, float]]:
    out = {}
    for term in TERMS:
        ids_t, t = per_frame(teacher, term)
        ids_s, s = per_frame(student, term)
        if ids_t != ids_s:
            raise SystemExit(
                f"{teacher} and {student} scored other episodes: compare like with like"
            )
        out[term] = agreement(t, s)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("teacher", type=Path)
    p.add_argument("student", type=Path)
    args = p.parse_args(argv)
    print(json.dumps(compare(args.teacher, args.student), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
