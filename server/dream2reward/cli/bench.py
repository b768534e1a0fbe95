"""`d2r bench`: server vs in-process throughput and latency, batching and precompute on/off."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "benchmark the server against the in-process scorer"


def add_stub(sub: argparse._SubParsersAction) -> None:
    """The command's name and help alone (its defaults load the benchmark and torch)."""
    sub.add_parser("bench", help=HELP)


def add_parser(sub: argparse._SubParsersAction) -> None:
    from dream2reward.benchmarks.bench import QUICK, BenchConfig

    d = BenchConfig()
    p = sub.add_parser("bench", help=HELP)
    p.add_argument("--model", type=Path, default=None, help="checkpoint (default: embedded)")
    p.add_argument("--out", type=Path, default=Path("bench"), help="writes bench.json, bench.png")
    p.add_argument(
        "--quick",
        action="store_true",
        help=f"a short run (~2 min with the default model here): concurrency "
        f"{','.join(map(str, QUICK.concurrency))}, {QUICK.frames_per_stream} frames a stream, "
        f"{QUICK.ratio_pairs} ratio pair, {QUICK.paced_runs} paced run",
    )
    p.add_argument(
        "--concurrency",
        default=None,
        help=f"streams at once, comma-separated (default: {','.join(map(str, d.concurrency))})",
    )
    p.add_argument(
        "--frames-per-stream",
        type=int,
        default=None,
        help=f"frames each stream sends (default: {d.frames_per_stream})",
    )
    p.add_argument(
        "--compare-at",
        type=int,
        default=None,
        help=f"concurrency of the on/off comparisons and the ratios (default: {d.compare_at})",
    )
    p.add_argument(
        "--ratio-pairs",
        type=int,
        default=None,
        help=f"interleaved server / in-process pairs (default: {d.ratio_pairs})",
    )
    p.add_argument(
        "--target",
        default=None,
        help="host:port of a running server or proxy: only the load sweep against it "
        "(no in-process legs)",
    )
    p.add_argument(
        "--replicas",
        default=None,
        help="e.g. 1,2,3: throughput through the local proxy (d2r cluster) with each count of "
        "replicas, at --compare-at streams, and through proxy / direct with the first",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from dream2reward.benchmarks.bench import run_bench

    cfg = config(args)
    if args.replicas:
        return _scale_out(args, cfg)
    if args.target:
        return _target(args, cfg)
    r = run_bench(args.model, args.out, cfg)
    print(
        f"one encoder pass: {r['encoder_pass_ms']:.1f} ms back to back, "
        f"{r['encoder_pass_paced_ms']:.1f} ms at {r['model_fps']:.1f} fps"
    )
    print(
        f"{'streams':>8} {'server f/s':>11} {'p50 ms':>8} {'p99 ms':>8} {'in-proc f/s':>12} "
        f"{'p50 ms':>8}"
    )
    for c in cfg.concurrency:
        s, i = r["server"][c], r["in_process"][c]
        print(
            f"{c:>8} {s['throughput_fps']:>11.1f} {s['p50_ms']:>8.1f} {s['p99_ms']:>8.1f} "
            f"{i['throughput_fps']:>12.1f} {i['p50_ms']:>8.1f}"
        )
    for k, v in r["ratios"].items():
        print(f"{k}: {v:.2f}")
    print(f"-> {args.out / 'bench.json'}, {args.out / 'bench.png'}")
    return 0


def config(args: argparse.Namespace):
    """BenchConfig (or its quick form) with the flags given on top."""
    import dataclasses

    from dream2reward.benchmarks.bench import QUICK, BenchConfig

    given = {
        "concurrency": args.concurrency and tuple(int(c) for c in args.concurrency.split(",")),
        "frames_per_stream": args.frames_per_stream,
        "compare_at": args.compare_at,
        "ratio_pairs": args.ratio_pairs,
    }
    base = QUICK if args.quick else BenchConfig()
    return dataclasses.replace(base, **{k: v for k, v in given.items() if v is not None})


def _target(args: argparse.Namespace, cfg) -> int:
    from dream2reward.benchmarks.bench import load_run

    print(
        f"{'streams':>8} {'frames/s':>9} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'> 2 s':>6} "
        f"{'errors':>6}  ({args.target})"
    )
    for c in cfg.concurrency:
        r = load_run(args.target, c, cfg)
        print(
            f"{c:>8} {r['throughput_fps']:>9.1f} {r['p50_ms']:>8.1f} {r['p99_ms']:>8.1f} "
            f"{r['max_ms']:>8.1f} {r['over_2s']:>6} {r['errors']:>6}",
            flush=True,
        )
    return 0


def _scale_out(args: argparse.Namespace, cfg) -> int:
    from dream2reward.benchmarks.scale_out import run_scale_out, table

    res = run_scale_out(
        args.model,
        args.out,
        tuple(int(n) for n in args.replicas.split(",")),
        streams=cfg.compare_at,
        frames_per_stream=cfg.frames_per_stream,
        pairs=cfg.ratio_pairs,
    )
    print(table(res))
    print(f"-> {args.out / 'scale_out.json'}")
    return 0
