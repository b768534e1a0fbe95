"""Session 19 (rule.md): the progress head's seed spread and the three-seed mean E3 on the four
dev sets. For each set, r = raw − w_served·p_S1 from the S1 run's streams; each head's p_t is
computed per frame from grid latents as BaselineScorer serves it (heads_sweep.py's method) and
checked against the served S1 stream. Per-set head streams are cached in OUT/<set>.npz.
Usage: seeds.py OUT name=headdir,... [CANDIDATE [BASELINE]]   (the first head must be the
shipped S1, seed 0, whose dev runs the streams come from; CANDIDATE: the row judged by the
rule, default E3, the mean of every head given; BASELINE: the head it is judged against at
w = 1, default S1 as served, "v5 (S1, w=1)")"""

import json
import sys
from pathlib import Path

import numpy as np

from dream2reward.baselines import load_scorer
from dream2reward.data.dataset import Dataset
from dream2reward.data.rollout_modes import POST_SUCCESS_MODES
from dream2reward.evaluation.breakdown import breakdown, episode_meta
from dream2reward.evaluation.interval import auc_intervals, interval_tables
from dream2reward.model.grid import GridClock
from dream2reward.training.latent_cache import grid_latents

SETS = [("dev2", 0.5), ("dev3", 0.5), ("dev2b", 1.0), ("dev3b", 1.0)]


def head_streams(out: Path, scorers: dict, name: str, served: float) -> dict:
    report = f"reports/{name}-S1"
    first = next(iter(scorers.values()))
    cache = out / f"{name}.npz"
    z = np.load(f"{report}/streams.npz")
    n = len(z["episode/id"])
    raw = [z[f"Dream2Reward/{k}"] for k in range(n)]
    p0 = [z[f"progress head/{k}"] for k in range(n)]
    if not cache.is_file():
        ds = Dataset(json.loads(Path(f"{report}/metrics.json").read_text())["dataset"])
        recs = {r.id: r for r in ds}
        P = {h: [] for h in scorers}
        for k, i in enumerate(z["episode/id"]):
            ep = ds.load(recs[str(i)])
            ts = ep.timestamps
            clock = GridClock(first.fps)
            steps = np.array([-1 if p.step is None else p.step for p in map(clock.place, ts)])
            lat = grid_latents(first.vision, ep.frames, ts, first.fps)
            for h, sc in scorers.items():
                q = sc.grid_scores(sc.normalizer(lat), ep.task)
                P[h].append(q[steps[steps >= 0]][-len(raw[k]) :])
        np.savez(cache, **{f"{h}/{k}": x for h, xs in P.items() for k, x in enumerate(xs)})
    with np.load(cache) as c:
        P = {h: [c[f"{h}/{k}"] for k in range(n)] for h in scorers}
    worst = max(float(np.abs(a - b).max()) for a, b in zip(P[next(iter(P))], p0, strict=True))
    assert worst < 1e-5, worst  # the first head is the one the run served
    r = [a - served * b for a, b in zip(raw, p0, strict=True)]
    ep = {k: z[f"episode/{k}"].tolist() for k in ("id", "task", "protocol")}
    return {**ep, "success": z["success"].astype(bool), "r": r, "P": P}


def main() -> None:
    out = Path(sys.argv[1])
    heads = dict(h.split("=") for h in sys.argv[2].split(","))
    scorers = {n: load_scorer(p) for n, p in heads.items()}
    out.mkdir(parents=True, exist_ok=True)
    parts = [head_streams(out, scorers, s, w) for s, w in SETS]
    ep = {k: [x for p in parts for x in p[k]] for k in ("id", "task", "protocol")}
    success = np.concatenate([p["success"] for p in parts])
    r = [x for p in parts for x in p["r"]]
    P = {h: [x for p in parts for x in p["P"][h]] for h in scorers}
    candidate = sys.argv[3] if len(sys.argv) > 3 else "E3"
    if candidate == "E3":  # the mean of the heads is a row only when it is the one judged
        P["E3"] = [np.mean([P[h][k] for h in scorers], axis=0) for k in range(len(r))]
    s1 = next(iter(scorers))
    means = {"v5 (S1, w=1)": np.array([(a + b).mean() for a, b in zip(r, P[s1], strict=True)])}
    for h in P:
        if h != next(iter(scorers)):
            means[f"{h} r+1p"] = np.array([(a + b).mean() for a, b in zip(r, P[h], strict=True)])
    for h in P:
        means[f"{h} alone"] = np.array([b.mean() for b in P[h]])
    subsets = {"pooled": np.arange(len(r))}
    subsets |= {q: np.flatnonzero(np.array(ep["protocol"]) == q) for q in ("short", "fixed")}
    head = f"{candidate} r+1p"
    base = f"{sys.argv[4]} r+1p" if len(sys.argv) > 4 else "v5 (S1, w=1)"  # judged against
    others = [k for k in means if ("r+1p" in k or k == "v5 (S1, w=1)") and k not in (head, base)]
    pairs = [(head, base)] + [(k, base) for k in others]
    n_tasks = len(set(ep["task"]))
    print(f"four dev sets: {len(r)} episodes ({int((~success).sum())} failed), {n_tasks} tasks")
    print("\n".join(interval_tables(auc_intervals(means, success, ep["task"], subsets, pairs))))
    print(f"\n{head} − {'v5' if base == 'v5 (S1, w=1)' else base} pooled, by bootstrap seed:")
    for seed in range(6):
        d = auc_intervals(means, success, ep["task"], subsets, pairs[:1], seed=seed)
        d = d["difference"]["pooled"][f"{head} − {base}"]
        print(f"  seed {seed}: {d['value']:+.4f} [{d['low']:+.5f}, {d['high']:+.4f}]")
    recs = {}
    for s, _ in SETS:
        root = json.loads(Path(f"reports/{s}-S1/metrics.json").read_text())["dataset"]
        recs |= {x.id: x for x in Dataset(root)}
    meta = [episode_meta(recs[i]) for i in ep["id"]]
    assert all(m["mode"] not in POST_SUCCESS_MODES for m in meta)
    b = breakdown(means, success, meta)
    cols = [k for k in means if "alone" not in k]
    print(f"\n{'family':14s} " + " ".join(f"{k[:12]:>12s}" for k in cols))
    for g, row in b["family"].items():
        print(f"{g:14s} " + " ".join(f"{row[k]:12.3f}" for k in cols))


if __name__ == "__main__":
    main()
