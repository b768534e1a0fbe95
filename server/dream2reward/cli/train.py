"""`d2r train`: train a Dream2Reward field on positive demonstrations (resumable, DDP-ready)."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "train on positive demonstrations"


def add_stub(sub: argparse._SubParsersAction) -> None:
    """The command's name and help alone: its flags' defaults come from the model's config,
    which loads torch (seconds), so `d2r --help` and the other commands skip them."""
    sub.add_parser("train", help=HELP)


def add_parser(sub: argparse._SubParsersAction) -> None:
    from dream2reward.cli.options import positive_int
    from dream2reward.model.config import FieldConfig, ModelConfig
    from dream2reward.training.trainer import TrainConfig

    m, f, t = ModelConfig(), FieldConfig(), TrainConfig()
    p = sub.add_parser("train", help=HELP)
    p.add_argument(
        "--data",
        type=Path,
        action="append",
        required=True,
        help="dataset directory (repeatable); every episode must be a positive",
    )
    p.add_argument("--out", type=Path, required=True, help="run directory (resumes if present)")
    g = p.add_argument_group("model")
    g.add_argument(
        "--fps", type=float, default=None, help="model grid rate (default: the datasets' own fps)"
    )
    g.add_argument("--vision", default=m.vision.id, help="visual encoder id")
    g.add_argument("--vision-path", default=None, help="local directory of a plug-in encoder")
    g.add_argument(
        "--vision-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="encoder option, e.g. image_size=128 or layer=stage5",
    )
    g.add_argument("--language", default=m.language.id, help="language encoder id")
    g.add_argument(
        "--language-path", default=None, help="local directory of a plug-in language encoder"
    )
    g.add_argument(
        "--no-language",
        action="store_true",
        help="train without goal text (the no-language ablation)",
    )
    g.add_argument("--width", type=int, default=f.width, help="channels of the field's trunk")
    g.add_argument("--depth", type=int, default=f.depth, help="residual blocks of the field")
    g.add_argument("--history", type=int, default=m.history, help="H: context latents")
    g.add_argument(
        "--history-stride",
        type=positive_int,
        default=m.history_stride,
        help="s: grid steps between context latents (1 = the paper's consecutive frames; "
        "(H-1)·s + the longest offset + 1 must be at most 256)",
    )
    g.add_argument(
        "--target",
        choices=["endpoint", "displacement"],
        default=m.target.value,
        help="the flow's variable: the endpoint latent (the paper) or the scaled displacement "
        "from the newest context latent (see dream2reward.model.target)",
    )
    g.add_argument(
        "--noise-scale",
        type=float,
        default=m.noise_scale,
        help="the sampler starts from this times the frozen noise (1 = the paper)",
    )
    g.add_argument("--noise-seed", type=int, default=m.noise_seed, help="seed of the frozen noise")
    model_defaults = {a.dest: a.default for a in g._group_actions}
    g = p.add_argument_group("optimisation")
    g.add_argument("--steps", type=int, default=t.steps, help="optimiser steps")
    g.add_argument(
        "--batch-size", type=int, default=t.batch_size, help="transitions per step (all ranks)"
    )
    g.add_argument("--lr", type=float, default=t.lr, help="peak AdamW learning rate")
    g.add_argument(
        "--warmup-steps", type=int, default=t.warmup_steps, help="linear learning-rate warm-up"
    )
    g.add_argument(
        "--ema-decay", type=float, default=t.ema_decay, help="EMA of the field's weights (served)"
    )
    g.add_argument("--seed", type=int, default=t.seed, help="sampling and initialisation seed")
    g.add_argument(
        "--val-fraction", type=float, default=t.val_fraction, help="episodes held out for val loss"
    )
    g.add_argument(
        "--ckpt-every", type=int, default=t.ckpt_every, help="steps between resumable checkpoints"
    )
    g.add_argument(
        "--val-every", type=int, default=t.val_every, help="steps between validation losses"
    )
    g.add_argument("--cache-dir", default=None, help="latent cache (default: next to --out)")
    g.add_argument(
        "--init",
        default=None,
        metavar="MODEL",
        help="warm start from this checkpoint ('default': the embedded model): its field, "
        "normaliser, target scales and model settings (so no model flag may be passed); "
        "optimiser and schedule start afresh; run `d2r calibrate` on the result",
    )
    g = p.add_argument_group("augmentation")
    g.add_argument(
        "--history-dropout",
        type=float,
        default=t.history_dropout,
        help="fraction of contexts given a still history (H copies of the start latent)",
    )
    g.add_argument(
        "--camera-rates",
        default="",
        help="comma-separated camera rates (fps) every episode is also seen at, e.g. 16,10",
    )
    p.set_defaults(run=run, model_defaults=model_defaults)


def run(args: argparse.Namespace) -> int:
    from dream2reward.training.trainer import TrainConfig, train

    if args.init:
        model_cfg, init = _init_config(args)
    else:
        model_cfg, init = _model_config(args), None
    cfg = TrainConfig(
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        warmup_steps=args.warmup_steps,
        ema_decay=args.ema_decay,
        seed=args.seed,
        val_fraction=args.val_fraction,
        ckpt_every=args.ckpt_every,
        val_every=args.val_every,
        cache_dir=args.cache_dir,
        history_dropout=args.history_dropout,
        camera_rates=tuple(float(r) for r in args.camera_rates.split(",") if r.strip()),
        init=init,
    )
    path = train(args.data, args.out, model_cfg, cfg)
    print(f"model -> {path}")
    return 0


def _init_config(args: argparse.Namespace):
    """--init: the model settings are the checkpoint's; a model flag besides them is refused."""
    from dream2reward.foundations.errors import InputError
    from dream2reward.model.checkpoint import load_weights
    from dream2reward.model.reward_model import default_model_path

    given = [d for d, v in args.model_defaults.items() if getattr(args, d) != v]
    if given:
        flags = ", ".join("--" + d.replace("_", "-") for d in given)
        raise InputError(
            f"{flags}: with --init the model settings are the checkpoint's; drop {flags} "
            "or train from scratch without --init"
        )
    path = default_model_path() if str(args.init) == "default" else Path(args.init)
    return load_weights(path).config, str(path)


def _model_config(args: argparse.Namespace):
    from dream2reward.cli.options import parse_options
    from dream2reward.data.dataset import Dataset
    from dream2reward.encoders import EncoderSpec
    from dream2reward.foundations.errors import D2RError, DataError
    from dream2reward.model.config import FieldConfig, ModelConfig
    from dream2reward.model.target import TargetSpace

    fps = args.fps
    if fps is None:
        rates = {r.fps for d in args.data for r in Dataset(d)}
        if len(rates) != 1 or None in rates:
            raise DataError(
                args.data[0],
                f"episodes have frame rates {sorted(map(str, rates))}; "
                "pass --fps to choose the model grid",
            )
        fps = rates.pop()
    default = ModelConfig().vision  # its options apply unless another encoder is chosen
    vopts = {**(default.options if args.vision == default.id else {})}
    vopts.update(parse_options(args.vision_option))
    try:  # a model setting out of range: worded, no traceback
        return ModelConfig(
            vision=EncoderSpec(args.vision, args.vision_path, vopts),
            language=EncoderSpec(args.language, args.language_path),
            fps=fps,
            use_language=not args.no_language,
            noise_seed=args.noise_seed,
            noise_scale=args.noise_scale,
            target=TargetSpace(args.target),
            history=args.history,
            history_stride=args.history_stride,
            field=FieldConfig(width=args.width, depth=args.depth),
        )
    except ValueError as e:
        raise D2RError(f"{e}; change the model options") from None
