"""Session 21 (rule.md): r_t + p_t · g(ā_t^K) against v6's r_t + p_t, from `d2r eval` per-step
streams of v6 (r = raw − p; a_t the angle-only row; ā_t^K the mean of a over the episode's last K
scored steps up to t). Usage, from the repository root:
  gate.py explore REPORT[,REPORT...] [tau]       every candidate (or the τ grid), pooled / short /
                                                 fixed; KIND:K[:TAU] names a candidate
  gate.py judge   KIND:K REPORT[,REPORT...]      one candidate against v6, with intervals
  gate.py families REPORT[,REPORT...]            per family: episode-mean a_t (mean, lowest
                                                 episode) and, per protocol, p over the last
                                                 quarter of each episode (failed ones)
  gate.py rl      KIND:K REPORT                  data/rl-offline: AUC per task and what the top
                                                 quarter by episode-mean reward holds"""

import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from dream2reward.data.dataset import Dataset
from dream2reward.evaluation.breakdown import auc, breakdown, episode_meta, hold
from dream2reward.evaluation.interval import auc_intervals, interval_tables

KS = (1, 2, 4, 8, 16, 32)
KINDS = ("hard", "soft")
TAUS = (0.1, 0.2, 0.3)


def recent_mean(a: np.ndarray, k: int) -> np.ndarray:
    """ā_t: mean of a over the last k entries up to t (fewer at the start), causal."""
    c = np.concatenate([[0.0], np.cumsum(a)])
    t = np.arange(1, len(a) + 1)
    lo = np.maximum(t - k, 0)
    return (c[t] - c[lo]) / (t - lo)


def gated(
    r: np.ndarray, p: np.ndarray, a: np.ndarray, kind: str, k: int, tau: float = 0.0
) -> np.ndarray:
    """r + p · g(ā^k): hard 1[ā > τ], soft max(0, ā)."""
    m = recent_mean(a, k)
    g = (m > tau).astype(float) if kind == "hard" else np.maximum(0.0, m)
    return r + p * g


def load(reports: list[str]) -> dict:
    """Per-episode per-step r, p, a of v6's streams, with ids, tasks, protocols, labels, meta."""
    out = {k: [] for k in ("id", "task", "protocol", "r", "p", "a", "meta")}
    success = []
    for rep in reports:
        with np.load(f"{rep}/streams.npz", allow_pickle=False) as z:
            n = len(z["episode/id"])
            for k in ("id", "task", "protocol"):
                out[k] += z[f"episode/{k}"].tolist()
            for i in range(n):
                raw, a, p = (z[f"{m}/{i}"] for m in ("Dream2Reward", "angle-only", "progress head"))
                out["r"].append(raw - p)
                out["p"].append(p)
                out["a"].append(a)
            success.append(z["success"].astype(bool))
        root = json.loads(Path(f"{rep}/metrics.json").read_text())["dataset"]
        recs = {x.id: x for x in Dataset(root)}
        out["meta"] += [episode_meta(recs[i]) for i in out["id"][len(out["meta"]) :]]
    out["success"] = np.concatenate(success)
    return out


def means(d: dict, kind: str | None, k: int = 0, tau: float = 0.0) -> np.ndarray:
    if kind is None:  # v6 as served
        return np.array([(r + p).mean() for r, p in zip(d["r"], d["p"], strict=True)])
    rows = zip(d["r"], d["p"], d["a"], strict=True)
    return np.array([gated(r, p, a, kind, k, tau).mean() for r, p, a in rows])


def candidate(spec: str) -> tuple[str, int, float]:
    """KIND:K[:TAU] -> (kind, K, τ)."""
    kind, k, *tau = spec.split(":")
    return kind, int(k), float(tau[0]) if tau else 0.0


def subsets(d: dict) -> dict:
    proto = np.array(d["protocol"])
    s = {"pooled": np.arange(len(d["success"]))}
    return s | {q: np.flatnonzero(proto == q) for q in ("short", "fixed")}


def families(d: dict) -> None:
    """What the gate and the power levers were built on (rule files), printed from the streams."""
    modes = sorted({m["mode"] for m in d["meta"]})
    print(f"{'family':14s} episodes  mean a  lowest a | last-quarter p (failed; expert: all)")
    for f in modes:
        idx = [i for i, m in enumerate(d["meta"]) if m["mode"] == f]
        a = np.array([d["a"][i].mean() for i in idx])
        quarter = []
        for proto in ("short", "fixed"):
            sel = [
                i
                for i in idx
                if d["meta"][i]["protocol"] == proto and (f == "expert" or not d["success"][i])
            ]
            q = [d["p"][i][-max(1, len(d["p"][i]) // 4) :].mean() for i in sel]
            quarter.append(f"{proto} {np.mean(q):.3f} ({len(q)})" if q else f"{proto} -")
        print(f"{f:14s} {len(idx):8d} {a.mean():+7.3f} {a.min():+9.3f} | " + "  ".join(quarter))


def judge(d: dict, rows: dict, name: str, width: int, base: str = "v6") -> dict:
    """`name` against `base` (both in `rows`): intervals, the pooled difference at bootstrap
    seeds 0-5, and the families (the rules' step-1 report); returns the intervals and the
    family breakdown."""
    sub = subsets(d)
    print(f"{len(d['success'])} episodes, {len(set(d['task']))} tasks")
    res = auc_intervals(rows, d["success"], d["task"], sub, [(name, base)])
    print("\n".join(interval_tables(res)))
    print(f"\n{name} − {base} pooled, by bootstrap seed:")
    for seed in range(6):
        r = auc_intervals(rows, d["success"], d["task"], sub, [(name, base)], seed=seed)
        x = r["difference"]["pooled"][f"{name} − {base}"]
        print(f"  seed {seed}: {x['value']:+.4f} [{x['low']:+.5f}, {x['high']:+.4f}]")
    b = breakdown(rows, d["success"], d["meta"])
    print(f"\n{'family':14s} {name:>{width}s} {base:>6s}")
    for f, row in b["family"].items():
        print(f"{f:14s} {row[name]:{width}.3f} {row[base]:6.3f}")
    return {"intervals": res, "breakdown": b}


def main() -> None:
    cmd, rest = sys.argv[1], sys.argv[2:]
    if cmd == "families":
        families(load(rest[0].split(",")))
        return
    if cmd == "explore":
        d = load(rest[0].split(","))
        sub = subsets(d)
        print(f"{len(d['success'])} episodes, {len(set(d['task']))} tasks")
        if rest[1:] == ["tau"]:  # the amendment's grid: ties go to smaller τ, then smaller K
            specs = [f"hard:{k}:{t}" for t in TAUS for k in (8, 32)]
        else:
            specs = [f"{kind}:{k}" for k in KS for kind in KINDS]
        rows = {"v6": means(d, None)} | {c: means(d, *candidate(c)) for c in specs}
        res = auc_intervals(rows, d["success"], d["task"], sub)["auc"]
        for name in rows:
            print(f"{name:8s} " + "  ".join(f"{s} {res[s][name]['value']:.4f}" for s in sub))
        best = max((n for n in rows if n != "v6"), key=lambda n: res["pooled"][n]["value"])
        print(f"chosen (highest pooled; max() keeps the first of ties in the order listed): {best}")
        return
    d = load(rest[1].split(","))
    sub, name = subsets(d), f"gate {rest[0]}"
    rows = {name: means(d, *candidate(rest[0])), "v6": means(d, None)}
    if cmd == "rl":
        print(" ".join(f"{m} {auc(x, d['success']):.3f}" for m, x in rows.items()))
        for t in sorted(set(d["task"])):
            i = np.flatnonzero(np.array(d["task"]) == t)
            print(
                f"  {t}: "
                + " ".join(f"{m} {auc(x[i], d['success'][i]):.3f}" for m, x in rows.items())
            )
            for m, x in rows.items():
                top = i[np.argsort(-x[i], kind="stable")[: round(0.25 * len(i))]]
                modes = Counter(d["meta"][j]["mode"] for j in top)
                ok = int(d["success"][top].sum())
                print(f"    top {len(top)} by {m}: {ok} successful, {dict(modes.most_common())}")
        return
    judge(d, rows, name, width=10)
    for m, x in rows.items():
        h = hold(x, d["success"], d["meta"])
        print(f"hold {m}: " + " / ".join(f"{v:+.3f}" for v in h.values()))


if __name__ == "__main__":
    main()
