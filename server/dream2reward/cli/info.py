"""`d2r info`: what a model is and where its reward is trusted: the tasks and wordings, the camera
placements and the number of demonstrations its field was trained on, from a checkpoint on disk
(no weights loaded) or from a running server (`--address`, its GetModelInfo)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="what a model was trained on (tasks, wordings, cameras)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--model", type=Path, default=None, help="checkpoint (default: embedded)")
    g.add_argument("--address", default=None, help="ask a running server instead (HOST:PORT)")
    p.add_argument("--json", action="store_true", help="one JSON object instead of text")
    p.set_defaults(run=run)


def scope_of_checkpoint(path: Path | None) -> dict:
    """name, version, settings and training scope read from config.json and calibration.json."""
    from dream2reward.data.viewpoint import trained_viewpoints
    from dream2reward.model.calibration import Calibration
    from dream2reward.model.checkpoint import digest, read_config
    from dream2reward.model.familiarity import Familiarity
    from dream2reward.model.reward_model import default_model_path

    path = Path(path) if path else default_model_path()
    cfg, meta = read_config(path)
    calibrated = sorted(t for t in Calibration.load(path).stats if t != "*")
    fam = Familiarity.load(path)
    return {
        "model_version": f"{meta.get('name') or path.name}@{digest(path)}",
        "vision_encoder": cfg.vision.id,
        "language_encoder": cfg.language.id,
        "fps": cfg.fps,
        "progress_weight": cfg.progress_weight,
        "tasks": list(meta.get("tasks", [])),
        "viewpoints": trained_viewpoints(meta),
        "episodes": int(meta.get("train_episodes", 0)),
        "calibrated_tasks": len(calibrated),
        "familiarity_threshold": None if fam is None else fam.threshold,
    }


def scope_of_server(address: str) -> dict:
    from dream2reward_client import RewardClient

    with RewardClient(address) as client:
        m = client.info()
    return {
        "model_version": m.model_version,
        "vision_encoder": m.vision_encoder,
        "language_encoder": m.language_encoder,
        "fps": m.fps,
        "progress_weight": m.progress_weight,
        "tasks": list(m.training.tasks),
        "viewpoints": list(m.training.viewpoints),
        "episodes": m.training.episodes,
        "calibrated": m.calibrated,
        "familiarity_threshold": None
        if m.familiarity_threshold != m.familiarity_threshold
        else m.familiarity_threshold,
    }


def run(args: argparse.Namespace) -> int:
    from dream2reward.data.viewpoint import ORBITS

    info = scope_of_server(args.address) if args.address else scope_of_checkpoint(args.model)
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    print(f"model        {info['model_version']}")
    print(f"encoders     {info['vision_encoder']} + {info['language_encoder']}")
    print(f"grid         {info['fps']:.2f} fps, progress weight {info['progress_weight']:g}")
    print(f"trained on   {info['episodes']} successful demonstrations")
    views = []
    for v in info["viewpoints"]:
        o = ORBITS.get(v)
        views.append(
            f"{v} (azimuth {o.azimuth[0]:g}-{o.azimuth[1]:g}, elevation {o.elevation[0]:g}-"
            f"{o.elevation[1]:g} deg, {o.distance[0]:g}-{o.distance[1]:g} m)"
            if o
            else v
        )
    print(f"cameras      {'; '.join(views)}")
    thr = info["familiarity_threshold"]
    print(
        "familiarity  not fitted (`d2r familiarity`): no frame is flagged"
        if thr is None
        else "familiarity  an episode whose 90th percentile of FrameScore.familiarity is "
        f"below {thr:.3f} is flagged as unlike these (another camera or scene)"
    )
    print(f"wordings     {len(info['tasks'])}:")
    for t in info["tasks"]:
        print(f"  {t}")
    print(
        "Other cameras and wordings are outside what it was trained on: see MODEL_CARD.md for "
        "what was measured there, and docs/guide/labelling.md 'Your own camera' to adapt it."
    )
    return 0
