"""What one frame costs each network of two checkpoints, measured interleaved in one process
(so the machine's drift hits both alike; read the ratio).

    python -m dream2reward.benchmarks.model_cost runs/new/model runs/old/model

Encoder: ms per frame of `engine.encode` on a batch of 224 px frames. Field: ms per prediction
of `engine.predict` (the Euler integration of the flow) on a batch of contexts. Readout: ms per
scored frame of `engine.readout` (the alignment reward, and the progress head where the
checkpoint has one; its familiarity φ_t included). Familiarity: ms per scored frame of φ_t
alone (part of the readout; 0 where the checkpoint has none), and its share of a frame's
compute (encoder + field + readout; issue 46 wants at most 5 %). One thread.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from dream2reward.foundations import strict_json
from dream2reward.model.reward_model import RewardModel


def cost(
    model: RewardModel, frames: list[np.ndarray], reps: int
) -> tuple[float, float, float, float]:
    """(encoder ms per frame, field ms per prediction, readout ms per frame, familiarity ms
    per frame), each the mean of `reps` calls."""
    e, h = model.engine, model.config.history
    z = e.encode(frames)
    history = torch.stack([z[i : i + h] for i in range(len(frames) - h)])
    goal = e.goal("press the button").expand(len(history), -1)
    k = e.progress_history
    # the k newest latents up to step i + h - 1, the first repeated where k > h (as the engine pads)
    recent = torch.stack(
        [z[torch.arange(i + h - k, i + h).clamp(min=0)] for i in range(len(history))]
    )
    t0 = time.perf_counter()
    for _ in range(reps):
        e.encode(frames)
    t1 = time.perf_counter()
    for _ in range(reps):
        x1 = e.predict(history, goal)
    t2 = time.perf_counter()
    for _ in range(reps):
        e.readout(z[h:], history[:, -1], x1, recent, goal)
    t3 = time.perf_counter()
    if e.familiarity is not None:
        for _ in range(reps):
            e.familiarity(z[h:])
    t4 = time.perf_counter() if e.familiarity is not None else t3
    n = len(history)
    return (
        (t1 - t0) / reps / len(frames) * 1e3,
        (t2 - t1) / reps / n * 1e3,
        (t3 - t2) / reps / n * 1e3,
        (t4 - t3) / reps / n * 1e3,
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="+", help="checkpoint directories")
    p.add_argument("--frames", type=int, default=20, help="frames per encoder call")
    p.add_argument("--rounds", type=int, default=5, help="interleaved rounds (median kept)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (224, 224, 3), np.uint8) for _ in range(args.frames)]
    models = {m: RewardModel.load(m) for m in args.models}
    for m in models.values():
        m.engine.warm_up()
    samples: dict[str, list[tuple[float, float, float, float]]] = {k: [] for k in models}
    for _ in range(args.rounds):
        for k, m in models.items():
            samples[k].append(cost(m, frames, 3))
    out = {}
    for k, v in samples.items():
        enc, field, read, fam = np.median(np.array(v), axis=0)
        share = fam / (enc + field + read)
        out[k] = {
            "encoder_ms_per_frame": float(enc),
            "field_ms_per_prediction": float(field),
            "readout_ms_per_frame": float(read),
            "familiarity_ms_per_frame": float(fam),
            "familiarity_share": float(share),
        }
        print(
            f"{k}: encoder {enc:.2f} ms/frame, field {field:.2f} ms/prediction, "
            f"readout {read:.2f} ms/frame (familiarity {fam:.3f} ms, {share:.1%} of a frame)"
        )
    print(strict_json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
