"""`d2r serve`: the gRPC reward server. With no arguments: the embedded default model on
localhost:50051, metrics on :9464. Every setting is a flag, a D2R_* variable or a YAML key
(see serving.settings); flags are generated from the settings, one definition each."""

from __future__ import annotations

import argparse
import typing
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    from dream2reward.cli.options import add_inference_option
    from dream2reward.serving.settings import ServerSettings

    p = sub.add_parser(
        "serve", help="run the gRPC reward server", description=__doc__.split("\n\n")[0]
    )
    for name, f in ServerSettings.model_fields.items():
        if name == "inference":  # KEY=VALUE pairs: the --set of every other command
            add_inference_option(p, default=argparse.SUPPRESS)
            continue
        flag = "--" + name.replace("_", "-")
        default = f.default_factory() if f.default_factory else f.default
        shown = "" if default in (None, []) else f" (default: {default})"
        # SUPPRESS: only the flags given override D2R_* variables and the YAML file
        kw: dict = {"default": argparse.SUPPRESS, "help": f"{f.description}{shown}"}
        ann = f.annotation
        if ann is bool:
            kw["action"] = argparse.BooleanOptionalAction
        elif typing.get_origin(ann) is list:  # comma-separated, split by the settings
            kw.update(type=str, metavar="A,B")
        else:
            base = [a for a in typing.get_args(ann) if a is not type(None)] or [ann]
            kw["type"] = base[0] if base[0] in (int, float, str, Path) else str
        p.add_argument(flag, dest=name, **kw)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import logging

    from dream2reward.serving import serve

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    asyncio.run(serve(settings_from_args(args)))
    return 0


def settings_from_args(args: argparse.Namespace):
    """ServerSettings from the flags given (the rest come from D2R_* and the YAML file);
    `--set KEY=VALUE` is the `inference` setting. A value no setting accepts is an InputError
    naming the setting (one line from the CLI, not pydantic's report)."""
    from pydantic import ValidationError

    from dream2reward.foundations.errors import InputError
    from dream2reward.serving import ServerSettings

    given = {k: v for k, v in vars(args).items() if k not in ("command", "run", "set")}
    if "set" in vars(args):
        given["inference"] = args.set
    try:
        return ServerSettings(**given)
    except ValidationError as e:
        err = e.errors()[0]
        where = ".".join(map(str, err["loc"])) or "settings"
        raise InputError(f"{where}: {err['msg']} (`d2r serve --help` lists the settings)") from None
    except FileNotFoundError as e:  # --config / D2R_CONFIG
        raise InputError(str(e)) from None
