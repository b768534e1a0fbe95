"""`d2r`: the Dream2Reward command line.

    d2r serve                                  the gRPC reward server (default model)
    d2r info                                   what the model was trained on (tasks, cameras)
    d2r cluster up --replicas 3                replicas behind nginx on this machine
    d2r score CLIP --task "open the door"      score one video / npz, write CSV + PNG
    d2r data metaworld --out DIR               render Meta-World demonstrations / rollouts
    d2r train --data DIR --out RUN             train a field on positive demonstrations
    d2r adapt --data MY_DEMOS --out RUN        the model adapted to your camera (few demos)
    d2r distill --data DEMOS --out RUN         a field that takes fewer Euler steps (faster)
    d2r calibrate --model CKPT --data DIR      per-task (μ, σ) of the raw reward
    d2r familiarity --model CKPT --data DIR    fit the familiarity signal (per frame)
    d2r label --model CKPT --data DIR --out D  per-step rewards for a whole dataset (--ray: on Ray)
    d2r eval --model CKPT --data DIR --out R   the paper's diagnostics, ablations, baselines
    d2r compare R1 R2                          two eval reports: paired AUC intervals
    d2r bench                                  server vs in-process, batching, precompute

Errors Dream2Reward raises on purpose are printed as one line (no traceback), exit code 2.
"""

from __future__ import annotations

import argparse
import difflib
import os
import re
import sys

from dream2reward.cli import (
    adapt,
    baseline,
    bench,
    calibrate,
    cluster,
    compare,
    data,
    distill,
    evaluate,
    familiarity,
    info,
    label,
    score,
    serve,
    train,
)
from dream2reward.foundations.errors import D2RError

COMMANDS = (
    serve,
    info,
    cluster,
    score,
    label,
    data,
    train,
    adapt,
    distill,
    calibrate,
    familiarity,
    baseline,
    evaluate,
    compare,
    bench,
)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every flag's default in its help (unless the help already says it, or there is none);
    descriptions keep their line breaks."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if "default" in text or d is None or d is False or d is argparse.SUPPRESS or d in ("", []):
            return text
        return text + " (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """argparse, with a suggestion for a misspelt flag or command."""

    def error(self, message: str):
        words = re.findall(r"unrecognized arguments: (.*)", message)
        words = words[0].split() if words else re.findall(r"invalid choice: '([^']+)'", message)
        options = sorted(known_options(self))
        hints = []
        for w in words:
            flag = w.split("=", 1)[0]
            if flag.startswith("-") or "invalid choice" in message:
                close = difflib.get_close_matches(flag, options, n=1, cutoff=0.6)
                hints += [f"{flag}: did you mean {close[0]}?"] if close else []
        super().error("; ".join([message, *hints]))


def known_options(parser: argparse.ArgumentParser) -> set[str]:
    """Every flag and command name of `parser` and the commands under it."""
    out: set[str] = set()
    for action in parser._actions:
        out.update(action.option_strings)
        if isinstance(action, argparse._SubParsersAction):
            out.update(action.choices)
            for p in action.choices.values():
                out |= known_options(p)
    return out


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line, or (`command` given) with only that command's flags where
    another's would cost an import: what `main` runs on, so `d2r --help` is quick."""
    from dream2reward import __version__

    parser = Parser(
        prog="d2r", description=__doc__.split("\n\nErrors")[0], formatter_class=HelpFormatter
    )
    parser.add_argument("--version", action="version", version=f"d2r {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", help="one of:")
    for module in COMMANDS:
        name = module.__name__.rsplit(".", 1)[1]
        if command is not None and name != command and hasattr(module, "add_stub"):
            module.add_stub(sub)
        else:
            module.add_parser(sub)
    for p in sub.choices.values():
        p.formatter_class = HelpFormatter
        for action in p._actions:  # nested commands (d2r data metaworld / folder / hdf5)
            if isinstance(action, argparse._SubParsersAction):
                for nested in action.choices.values():
                    nested.formatter_class = HelpFormatter
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # never reach for a model hub
    os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(command=argv[0] if argv else "")
    args = parser.parse_args(argv)
    if args.command is None:  # plain `d2r`: the commands and what they do
        parser.print_help()
        return 0
    try:
        return int(args.run(args) or 0)
    except D2RError as e:
        print(f"d2r {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"d2r {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
