"""Session 22 (rule.md): progress heads trained with instruction-mismatch negatives, each put in
place of v6's head at w = 1, from v6's `d2r eval` per-step streams (r = raw − p_v6). Each head's
p_t is scored per on-grid frame as `BaselineScorer.score_episodes` scores it, from grid latents
encoded once per episode for every head; the first head must be v6's, and its scores are
checked against the served stream. Per-report head streams are cached in OUT/<report name>.npz.
Usage, from the repository root (HEADS: v6=DIR,S1r=DIR,M=DIR,..., v6's head first):
  heads.py OUT REPORT[,REPORT...] HEADS                  every row; the rule's step 1
  heads.py OUT REPORT[,REPORT...] HEADS weights          amendment 2: M and S1r at each w
  heads.py OUT REPORT[,REPORT...] HEADS judge WM WS      step 1b: M at w = WM against S1r at WS
  heads.py OUT REPORT[,REPORT...] HEADS third [W]        amendment 3: r + p_v6 + w p_M against
                                                         v6 (every w; with W, step 1b at W)"""

import sys
from pathlib import Path

import numpy as np

from dream2reward.baselines import load_scorer
from dream2reward.data.dataset import Dataset
from dream2reward.evaluation.breakdown import breakdown
from dream2reward.evaluation.interval import auc_intervals
from dream2reward.model.grid import GridClock
from dream2reward.training.latent_cache import grid_latents
from research.gate import judge, load, subsets  # v6's streams, as the gate read them

CONTROL, CANDIDATES = "S1r", ("M", "MN")  # rule.md: the control and the two candidates
WEIGHTS = (0.5, 1.0, 1.5, 2.0, 3.0)  # amendment 2
THIRD = (0.25, 0.5, 1.0)  # amendment 3


def head_streams(out: Path, report: str, heads: dict[str, str], d: dict, first: int) -> dict:
    """Per head, per episode of `report` (d's episodes first..): p on the scored steps, and its
    episode mean under d2r eval's mismatched instruction (the next task of the set's, sorted)."""
    tag = ",".join(f"{h}={path}" for h, path in heads.items())  # what the cache was made of
    cache = out / f"{Path(report).name}.npz"
    n = len(np.load(f"{report}/streams.npz")["episode/id"])
    ids = d["id"][first : first + n]
    if not cache.is_file():
        import json

        ds = Dataset(json.loads(Path(f"{report}/metrics.json").read_text())["dataset"])
        recs = {r.id: r for r in ds}
        tasks = sorted({r.task for r in ds})  # d2r eval's mismatched instruction: the next task
        wrong_of = {t: tasks[(i + 1) % len(tasks)] for i, t in enumerate(tasks)}
        scorers = {h: load_scorer(path) for h, path in heads.items()}
        sc0 = next(iter(scorers.values()))  # every head reads the same encoder and grid
        assert all(
            sc.vision_spec == sc0.vision_spec and sc.fps == sc0.fps for sc in scorers.values()
        )
        arrays = {}
        for k, i in enumerate(ids):  # one episode in memory at a time (640x480 frames)
            e = ds.load(recs[i])
            clock = GridClock(sc0.fps)
            steps = np.array(
                [-1 if q.step is None else q.step for q in map(clock.place, e.timestamps)]
            )
            lat = grid_latents(sc0.vision, e.frames, e.timestamps, sc0.fps)  # encoded once
            for h, sc in scorers.items():
                z = sc.normalizer(lat)
                arrays[f"{h}/{k}"] = sc.grid_scores(z, e.task)[steps[steps >= 0]]
                arrays[f"{h}/wrong/{k}"] = sc.grid_scores(z, wrong_of[e.task])[steps[steps >= 0]]
        np.savez(cache, heads=np.array(tag), **arrays)
    with np.load(cache) as c:
        assert str(c["heads"]) == tag, f"{cache} holds other heads ({c['heads']}): delete it"
        span = [len(d["r"][first + k]) for k in range(n)]  # the steps v6 scored
        tail = {f: c[f][len(c[f]) - span[int(f.rsplit("/", 1)[1])] :] for f in c.files if "/" in f}
        own = {h: [tail[f"{h}/{k}"] for k in range(n)] for h in heads}
        wrong = {h: [tail[f"{h}/wrong/{k}"].mean() for k in range(n)] for h in heads}
    return own, wrong


def streams(out: Path, reports: list[str], heads: dict[str, str]) -> tuple[dict, dict, dict]:
    """v6's streams (gate.load), and per head p per episode and its wrong-instruction mean."""
    out.mkdir(parents=True, exist_ok=True)
    d, served = load(reports), next(iter(heads))
    P, W, first = {h: [] for h in heads}, {h: [] for h in heads}, 0
    for rep in reports:
        own, wrong = head_streams(out, rep, heads, d, first)
        for h in heads:
            P[h] += own[h]
            W[h] += wrong[h]
        first += len(own[served])
    worst = max(float(np.abs(a - b).max()) for a, b in zip(P[served], d["p"], strict=True))
    assert worst < 1e-5, f"{served} is not the head the run served ({worst})"
    print(f"v6 head checked to {worst:.1e}")
    return d, P, W


def summed(d: dict, p: list, w: float = 1.0) -> np.ndarray:
    """Episode means of r + w · p."""
    return np.array([(r + w * q).mean() for r, q in zip(d["r"], p, strict=True)])


def weights(d: dict, P: dict) -> None:
    """Amendment 2: M and S1r at each w; M's best against S1r's best."""
    sub = subsets(d)
    rows = {f"{h}@{w:g}": summed(d, P[h], w) for h in ("M", CONTROL) for w in WEIGHTS}
    res = auc_intervals(rows, d["success"], d["task"], sub)["auc"]
    for name in rows:
        print(f"  {name:8s} " + "  ".join(f"{s} {res[s][name]['value']:.4f}" for s in sub))
    best = {  # ties: the smaller w (max keeps the first)
        h: max((f"{h}@{w:g}" for w in WEIGHTS), key=lambda n: res["pooled"][n]["value"])
        for h in ("M", CONTROL)
    }
    diff = {s: res[s][best["M"]]["value"] - res[s][best[CONTROL]]["value"] for s in sub}
    ok = diff["pooled"] >= 0.003 and min(diff["short"], diff["fixed"]) >= -0.005
    print(
        f"\nchosen {best['M']} against {best[CONTROL]}: pooled {diff['pooled']:+.4f}, short "
        f"{diff['short']:+.4f}, fixed {diff['fixed']:+.4f} -> {'goes on' if ok else 'dropped'}"
    )


def judge_weights(d: dict, P: dict, wm: float, ws: float) -> None:
    """Step 1b: M at wm against S1r at ws, with v6 as served beside them."""
    m, c = f"M@{wm:g}", f"{CONTROL}@{ws:g}"
    rows = {m: summed(d, P["M"], wm), c: summed(d, P[CONTROL], ws), "v6": summed(d, d["p"])}
    confirm(d, rows, m, c)


def third(d: dict, P: dict, w: float | None) -> None:
    """Amendment 3: r + p_v6 + w p_M against v6 as served; step 1b at w when given."""
    v6 = summed(d, d["p"])
    rows = {"v6": v6} | {
        f"v6+{x:g}M": v6 + np.array([q.mean() for q in P["M"]]) * x
        for x in ([w] if w is not None else THIRD)
    }
    if w is not None:
        return confirm(d, rows, f"v6+{w:g}M", "v6")
    sub = subsets(d)
    res = auc_intervals(rows, d["success"], d["task"], sub)["auc"]
    for name in rows:
        print(f"  {name:8s} " + "  ".join(f"{s} {res[s][name]['value']:.4f}" for s in sub))
    best = max(list(rows)[1:], key=lambda n: res["pooled"][n]["value"])  # ties: smaller w
    diff = {s: res[s][best]["value"] - res[s]["v6"]["value"] for s in sub}
    ok = diff["pooled"] >= 0.003 and min(diff["short"], diff["fixed"]) >= -0.005
    print(
        f"\nchosen {best}: pooled {diff['pooled']:+.4f}, short {diff['short']:+.4f}, fixed "
        f"{diff['fixed']:+.4f} against v6 -> {'goes on' if ok else 'dropped'}"
    )


def confirm(d: dict, rows: dict, m: str, c: str) -> None:
    """Step 1b's report and conditions: `m` against `c` (every row of `rows` printed)."""
    j = judge(d, rows, m, width=6, base=c)
    res = j["intervals"]
    worst = min(
        auc_intervals(rows, d["success"], d["task"], subsets(d), [(m, c)], seed=seed)["difference"][
            "pooled"
        ][f"{m} − {c}"]["low"]
        for seed in range(6)
    )
    diff = {s: res["difference"][s][f"{m} − {c}"]["value"] for s in ("short", "fixed")}
    i, ii = worst > 0, min(diff.values()) >= -0.01
    for name in rows:
        auc = {s: res["auc"][s][name]["value"] for s in ("pooled", "short", "fixed")}
        print(f"{name}: " + ", ".join(f"{s} {x:.4f}" for s, x in auc.items()))
    print(
        f"step 1b: (i) lowest lower bound over seeds 0-5 {worst:+.4f} > 0: {i}; (ii) short "
        f"{diff['short']:+.4f}, fixed {diff['fixed']:+.4f} >= -0.01: {ii} -> "
        f"{'met' if i and ii else 'not met'}"
    )


def main() -> None:
    out, reports = Path(sys.argv[1]), sys.argv[2].split(",")
    heads = dict(h.split("=") for h in sys.argv[3].split(","))
    d, P, W = streams(out, reports, heads)
    if sys.argv[4:5] == ["weights"]:
        return weights(d, P)
    if sys.argv[4:5] == ["judge"]:
        return judge_weights(d, P, float(sys.argv[5]), float(sys.argv[6]))
    if sys.argv[4:5] == ["third"]:
        return third(d, P, float(sys.argv[5]) if len(sys.argv) > 5 else None)
    rows = {h: summed(d, P[h]) for h in P}
    alone = {f"{h} alone": np.array([p.mean() for p in P[h]]) for h in P}
    sub = subsets(d)
    res = auc_intervals(rows | alone, d["success"], d["task"], sub)["auc"]
    print("every row (r + 1·p, and each head alone)")
    for name in rows | alone:
        print(f"  {name:10s} " + "  ".join(f"{s} {res[s][name]['value']:.4f}" for s in sub))
    chosen = max(CANDIDATES, key=lambda c: res["pooled"][c]["value"])  # ties: the first, M
    print(f"\nchosen (higher pooled of {', '.join(CANDIDATES)}): {chosen}\n")
    judge(d, rows, chosen, width=6, base=CONTROL)
    fam = breakdown(rows | alone, d["success"], d["meta"])["family"]
    print(f"\n{'family':14s} " + " ".join(f"{h:>7s}" for h in rows | alone))
    for f, row in fam.items():
        print(f"{f:14s} " + " ".join(f"{row[h]:7.3f}" for h in rows | alone))
    ok = np.flatnonzero(d["success"])  # the streams hold the pooled episodes only
    print(
        f"\nsuccessful episodes ({len(ok)}): head-alone mean p, own instruction vs the next task's"
    )
    for h in P:
        own, wrong = np.array([P[h][i].mean() for i in ok]), np.array([W[h][i] for i in ok])
        tell = float((own > wrong).mean() + 0.5 * (own == wrong).mean())
        print(f"  {h:4s} own {own.mean():.3f}  wrong {wrong.mean():.3f}  own > wrong in {tell:.3f}")
    diff = {s: res[s][chosen]["value"] - res[s][CONTROL]["value"] for s in sub}
    a, b = diff["pooled"] >= 0.003, min(diff["short"], diff["fixed"]) >= -0.005
    c = fam["wrong_task"][chosen] >= fam["wrong_task"][CONTROL]
    print(
        f"\nstep 1 against {CONTROL}: (a) pooled {diff['pooled']:+.4f} >= +0.003: {a}; "
        f"(b) short {diff['short']:+.4f}, fixed {diff['fixed']:+.4f} >= -0.005: {b}; "
        f"(c) wrong_task not below: {c} -> {'met' if a and b and c else 'not met'}"
    )


if __name__ == "__main__":
    main()
