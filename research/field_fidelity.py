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
    if f"{term}/0" not in z:
        raise SystemExit(f"{report} has no {term!r} streams: score both with the same d2r eval")
    return [str(x) for x in z["episode/id"]], [
        np.asarray(z[f"{term}/{i}"], float) for i in range(n)
    ]


def agreement(teacher: list[np.ndarray], student: list[np.ndarray]) -> dict[str, float]:
    """Frame and episode-mean agreement of two lists of per-frame rewards, over the frames
    both scored (NaN: not scored)."""
    if [len(x) for x in teacher] != [len(x) for x in student]:
        raise SystemExit("the reports scored other frame counts: compare like with like")
    ok = [np.isfinite(t) & np.isfinite(s) for t, s in zip(teacher, student, strict=True)]
    a = np.concatenate([t[m] for t, m in zip(teacher, ok, strict=True)])
    b = np.concatenate([s[m] for s, m in zip(student, ok, strict=True)])
    kept = [m.any() for m in ok]
    ma = np.array([t[m].mean() for t, m, k in zip(teacher, ok, kept, strict=True) if k])
    mb = np.array([s[m].mean() for s, m, k in zip(student, ok, kept, strict=True) if k])
    d = np.abs(b - a)
    return {
        "frames": len(a),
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
