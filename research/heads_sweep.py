"""Session 16's dev-set sweep (docs/eval-dev2/head-levers): progress heads against one real
eval of a headed model.
Usage: heads_sweep.py EVALDIR DATASET W0 name=headdir,name=headdir,... w1,w2,...
r = raw - W0 * p (from EVALDIR's streams); each head's p is computed per frame from grid
latents (as BaselineScorer does) and cut to the model's valid frames (the tail of the on-grid
frames); the first head must be the one EVALDIR served (checked)."""

import sys

import numpy as np

from dream2reward.baselines import load_scorer
from dream2reward.data.dataset import Dataset
from dream2reward.data.rollout_modes import POST_SUCCESS_MODES
from dream2reward.evaluation.breakdown import auc, breakdown, episode_meta
from dream2reward.model.grid import GridClock
from dream2reward.training.latent_cache import grid_latents


def main() -> None:
    evaldir, data, w0 = sys.argv[1], sys.argv[2], float(sys.argv[3])
    heads = dict(h.split("=") for h in sys.argv[4].split(","))
    ws = [float(x) for x in sys.argv[5].split(",")]
    scorers = {n: load_scorer(p) for n, p in heads.items()}
    first_name = next(iter(scorers))
    first = scorers[first_name]
    ds = Dataset(data)
    recs = list(ds)
    meta = [episode_meta(r) for r in recs]
    keep = [i for i, m in enumerate(meta) if m["mode"] not in POST_SUCCESS_MODES]
    z = np.load(f"{evaldir}/streams.npz")
    success = z["success"].astype(bool)
    raw = [z[f"Dream2Reward/{k}"] for k in range(len(keep))]
    p0 = [z[f"progress head/{k}"] for k in range(len(keep))]
    r = [a - w0 * b for a, b in zip(raw, p0, strict=True)]
    P = {n: [] for n in scorers}
    worst = 0.0
    for k, i in enumerate(keep):
        ep = ds.load(recs[i])
        ts = ep.timestamps
        clock = GridClock(first.fps)
        steps = np.array([-1 if p.step is None else p.step for p in map(clock.place, ts)])
        lat = grid_latents(first.vision, ep.frames, ts, first.fps)
        on = steps >= 0
        for n, sc in scorers.items():
            q = sc.grid_scores(sc.normalizer(lat), ep.task)
            P[n].append(q[steps[on]][-len(r[k]) :])
        worst = max(worst, float(np.abs(P[first_name][k] - p0[k]).max()))
    print(f"check: max |p_{first_name} here - p served| = {worst:.2e}")
    kmeta = [meta[i] for i in keep]
    means = {"r": np.array([x.mean() for x in r])}
    for n in scorers:
        means[f"{n} p"] = np.array([x.mean() for x in P[n]])
        for w in ws:
            means[f"{n} r+{w:g}p"] = np.array(
                [(x + w * q).mean() for x, q in zip(r, P[n], strict=True)]
            )
    b = breakdown(means, success, kmeta)
    print(f"{'method':16s} pooled  short  fixed")
    for k, x in means.items():
        short, fixed = (b["protocol"].get(p, {}).get(k, float("nan")) for p in ("short", "fixed"))
        print(f"{k:16s} {auc(x, success):.3f}  {short:.3f}  {fixed:.3f}")
    fams = sorted(b["family"])
    print(f"{'family':16s}" + " ".join(f"{f[:8]:>8s}" for f in fams))
    for k in means:
        print(f"{k:16s}" + " ".join(f"{b['family'][f][k]:8.3f}" for f in fams))


if __name__ == "__main__":
    main()
