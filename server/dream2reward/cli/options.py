"""Command-line options shared by several `d2r` commands."""

from __future__ import annotations

import argparse


def parse_options(pairs: list[str]) -> dict:
    import json

    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            from dream2reward.foundations.errors import InputError

            raise InputError(f"option {pair!r} must be KEY=VALUE")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


INFERENCE_HELP = (
    "override an inference-only setting of the checkpoint: noise_scale, readout, "
    "horizon (a trained offset), ode_steps (Euler steps, 1..100), eps_num, eps_rest, tau_m, "
    "lambda_pen, progress_weight (needs a progress head) (repeatable; e.g. --set "
    "eps_num=1e-6 --set eps_rest=0 --set progress_weight=0 for the paper's reward)"
)


def add_inference_option(p: argparse.ArgumentParser, default: object = None) -> None:
    """`--set KEY=VALUE`, repeatable: a list (default empty, or `default`)."""
    p.add_argument(
        "--set",
        action="append",
        default=[] if default is None else default,
        metavar="KEY=VALUE",
        help=INFERENCE_HELP,
    )


def inference_settings(args: argparse.Namespace) -> dict:
    return parse_options(args.set)


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number >= 1")
    return n
