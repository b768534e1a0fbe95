"""Steady-state cost of sharing one trace across row counts (ShapeGraphs._reuse) against one
trace per row count, the embedded default model, interleaved in one process (ABBA rounds of
encode + predict at 1, 3, 5, 8, 2, 7 rows after each engine's warm-up). From the repository
root: `HF_HUB_OFFLINE=1 python -m research.trace_reuse`."""

import time

import numpy as np
import torch

from dream2reward.foundations import batch_invariance as bi
from dream2reward.model.reward_model import RewardModel


def main() -> None:
    frames = np.load("server/dream2reward/assets/sample_clip.npz")["frames"]
    reuse = bi.ShapeGraphs._reuse
    ways = {"reuse": reuse, "per-shape": lambda *a: None}
    engines, warm = {}, {k: [] for k in ways}
    for i, name in enumerate(("reuse", "per-shape", "per-shape", "reuse")):  # ABBA: warm-up alone
        engine = RewardModel.load().engine
        engine.field_sizes(), engine.encoder_sizes()  # the probe, the same either way
        bi.ShapeGraphs._reuse = ways[name]  # this script only: the engine keeps its traces
        t = time.perf_counter()
        engine.warm_up()
        warm[name].append(round(time.perf_counter() - t, 1))
        bi.ShapeGraphs._reuse = reuse
        if i >= 2:
            engines[name] = engine
    print("warm-up s (ABBA):", warm)
    e = engines["reuse"]
    hist = torch.randn(8, 4, *e.config.latent_shape)
    goal = e.goal("open the door with a revolving joint")[None].expand(8, -1)
    secs = {k: [] for k in engines}
    for r in range(4):
        for k in list(engines) if r % 2 == 0 else list(engines)[::-1]:
            t = time.perf_counter()
            for n in (1, 3, 5, 8, 2, 7):
                engines[k].encode(list(frames[:n]))
                engines[k].predict(hist[:n], goal[:n])
            secs[k].append(time.perf_counter() - t)
    for k, g in engines.items():
        print(k, "traces:", len({id(x) for x in g.frames.network.graph._graphs.values()}), secs[k])
    ratio = np.median(secs["reuse"]) / np.median(secs["per-shape"])
    print(f"steady state, reuse / per-shape (median): {ratio:.3f}")
    same = torch.equal(e.encode(list(frames[:5])), engines["per-shape"].encode(list(frames[:5])))
    print("bitwise the same latents:", same)


if __name__ == "__main__":
    main()
