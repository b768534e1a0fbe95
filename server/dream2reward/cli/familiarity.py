"""`d2r familiarity --model CKPT --data DEMOS`: fit the model's familiarity φ_t
(model.familiarity) on successful demonstrations like its training data, and store it with
the checkpoint (CKPT/familiarity.safetensors). A server then sends φ_t with every reward,
`GetModelInfo` the threshold below which an episode is unfamiliar, and `d2r score` / `d2r
label` warn about such episodes. It changes no reward (and not the model_version)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("familiarity", help="fit the familiarity signal on training-like demos")
    p.add_argument("--model", type=Path, required=True, help="checkpoint directory (updated)")
    p.add_argument(
        "--data",
        type=Path,
        action="append",
        required=True,
        help="successful demonstrations like the training data (repeatable; ≥ 10 episodes)",
    )
    p.add_argument(
        "--flag-percent",
        type=float,
        default=None,
        help="share of held-out demonstrations the threshold flags, in %% (default: 5)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    fam = fit_familiarity(args.model, args.data, args.flag_percent)
    print(
        f"familiarity fitted on {fam.reference_episodes} demonstrations: threshold "
        f"{fam.threshold:.3f} -> {Path(args.model) / 'familiarity.safetensors'}"
    )
    return 0


def fit_familiarity(model_dir: Path, data: list[Path], flag_percent: float | None = None):
    """Fit and save `model_dir`'s familiarity on the grid frames of `data`'s episodes."""
    from tqdm import tqdm

    from dream2reward import EpisodeInput, RewardModel
    from dream2reward.model.familiarity import FLAG_QUANTILE, Familiarity
    from dream2reward.training.trainer import positive_episodes

    records = positive_episodes(data)  # refuses failure-labelled episodes before any work
    model = RewardModel.load(model_dir)
    latents = []
    for ds, rec in tqdm(records, desc="familiarity", unit="ep"):
        ep = ds.load(rec)
        grid = model._prepare(EpisodeInput(ep.frames, ep.task, timestamps=ep.timestamps))
        latents.append(model.engine.encode([ep.frames[j] for j in grid.on_grid]))
    fam = Familiarity.fit(latents, FLAG_QUANTILE if flag_percent is None else flag_percent)
    fam.save(model_dir)
    return fam
