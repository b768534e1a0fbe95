"""`d2r bench`: how fast the server is relative to the model's own cost, measured in one run.

- one encoder pass on its own (a single frame), the unit latencies are stated in (measured
  at the start and again next to the paced runs, averaged);
- throughput and p50/p99 latency against concurrency, for the gRPC server (load from a
  separate client process) and for the in-process scorer (the same Scheduler, no gRPC);
  their ratio at `compare_at` is the median over the sweep's pair and `ratio_pairs`
  interleaved pairs;
- micro-batching on vs off, predictive precompute on vs off;
- a single stream paced at the model's frame rate (a robot camera): p50 vs one encoder pass,
  both a hot one (back to back) and one paced like the stream, each measured right before
  the stream it is the unit of (`paced_runs` times; the ratios are medians);
- where the time goes: the server's own per-stage means, and the floor of Python gRPC here
  (an echo of the same frame message, hot and paced: benchmarks.echo_floor), which splits
  the paced p50 into encoder stage + transport floor + the rest.

Absolute times on a shared machine drift; the ratios within one run are what to read.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from dream2reward.foundations import strict_json
from dream2reward.foundations.machine import cpu_model, simd_features
from dream2reward.model.episode_state import EpisodeState
from dream2reward.model.reward_model import RewardModel
from dream2reward.serving.metrics import ServerMetrics
from dream2reward.serving.scheduler import Scheduler
from dream2reward.serving.session_store import Session


@dataclass(frozen=True)
class BenchConfig:
    concurrency: tuple[int, ...] = (1, 4, 16, 32, 64)
    # long enough that episode starts (whose first steps have no precomputed prediction, and
    # which the in-process driver runs in lockstep) weigh little
    frames_per_stream: int = 48
    # the paced single-stream runs are short otherwise (24 frames = 0.9 s at 26.7 fps)
    paced_frames: int = 96
    frame_size: int = 128
    # concurrency at which batching / precompute on-vs-off and the server ratio are compared
    compare_at: int = 32
    max_batch_size: int = 32
    # extra interleaved server / in-process pairs at `compare_at`: the ratio is their median,
    # so drift of the shared machine between the two sweeps does not decide it
    ratio_pairs: int = 5
    # paced server streams, each right after its own units (a hot and a paced encoder pass):
    # the paced latency ratios are medians over runs, each taken within one run
    paced_runs: int = 3


# `d2r bench --quick`: the same measurements, shorter (about 2 minutes with the default model)
QUICK = BenchConfig(
    concurrency=(1, 8),
    frames_per_stream=24,
    paced_frames=48,
    compare_at=8,
    ratio_pairs=1,
    paced_runs=1,
)


def _summary(lat: list[float], frames: int, wall: float) -> dict:
    a = np.asarray(lat) if lat else np.array([np.nan])
    return {
        "frames": frames,
        "wall_s": wall,
        "throughput_fps": frames / wall if wall else 0.0,
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(np.max(a)),
        "over_2s": int(np.sum(a > 2000.0)),  # frames answered after more than 2 s
    }


def _frames(n: int, size: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (size, size, 3), dtype=np.uint8)
    return np.stack([np.roll(base, 3 * i, axis=1) for i in range(n)])


def encoder_pass_ms(
    model: RewardModel, size: int, reps: int = 30, fps: float | None = None
) -> float:
    """Median time of one lone frame through the encoder: back to back (hot), or one every
    1/fps seconds like a camera (caches and clocks cool between frames on a shared host)."""
    frame = _frames(1, size)
    model.engine.encode(list(frame))
    ts = []
    for _ in range(reps):
        if fps:
            time.sleep(1.0 / fps)
        t = time.perf_counter()
        model.engine.encode(list(frame))
        ts.append((time.perf_counter() - t) * 1e3)
    return float(np.median(ts))


def in_process(
    model: RewardModel,
    streams: int,
    frames: np.ndarray,
    batching: bool = True,
    precompute: bool = True,
    max_batch: int = 32,
    fps: float | None = None,
) -> dict:
    """The Scheduler driven directly (no gRPC, no decoding): each of `streams` sessions
    keeps one frame in flight and sends its next as soon as the answer lands (from the
    answering thread, so no driver threads compete for the GIL); paced runs use one thread
    per stream that sleeps to the frame rate."""
    eng, fps_grid = model.engine, model.config.fps
    scheduler = Scheduler(eng, ServerMetrics(), max_batch, 2.0, batching, precompute)
    scheduler.start()
    lat: list[float] = []
    lock = threading.Lock()
    done = threading.Semaphore(0)
    sessions = [
        Session(
            f"bench-{i}",
            f"task {i}",
            fps_grid,
            False,
            EpisodeState(
                model.config, eng.goal(f"task {i}"), progress_history=eng.progress_history
            ),
        )
        for i in range(streams)
    ]

    errors: list[str] = []

    def send(i: int, k: int) -> None:
        t0 = time.perf_counter()
        fut = scheduler.submit(sessions[i], frames[k], k / fps_grid)
        fut.add_done_callback(lambda f: answered(i, k, t0, f))

    def record(t0: float, fut) -> None:
        with lock:
            lat.append((time.perf_counter() - t0) * 1e3)
            error = fut.exception() or fut.result().error
            if error is not None:  # counted, not raised: a benchmark must finish
                errors.append(repr(error))

    def answered(i: int, k: int, t0: float, fut) -> None:
        record(t0, fut)
        if k + 1 < len(frames):
            send(i, k + 1)
        else:
            done.release()

    def paced(i: int) -> None:
        t_next = time.perf_counter()
        for k, f in enumerate(frames):
            time.sleep(max(0.0, t_next - time.perf_counter()))
            t_next += 1.0 / fps
            t0 = time.perf_counter()
            fut = scheduler.submit(sessions[i], f, k / fps_grid)
            fut.exception()  # waits for the answer
            record(t0, fut)
        done.release()

    t0 = time.perf_counter()
    for i in range(streams):
        if fps:
            threading.Thread(target=paced, args=(i,), daemon=True).start()
        else:
            send(i, 0)
    for _ in range(streams):
        done.acquire()
    wall = time.perf_counter() - t0
    scheduler.stop()
    return {**_summary(lat, streams * len(frames), wall), "errors": len(errors)}


def load_run(target: str, streams: int, cfg: BenchConfig, fps: float | None = None) -> dict:
    """The load generator against any server or proxy at `target` (host:port)."""
    args = ["--streams", str(streams), "--frames", str(cfg.frames_per_stream)]
    r = _client_process("dream2reward.benchmarks.load_generator", target, args, cfg, fps)
    return {**_summary(r["latency_ms"], r["frames"], r["wall_s"]), "errors": len(r["errors"])}


def through_server(
    model: RewardModel,
    streams: int,
    cfg: BenchConfig,
    fps: float | None = None,
    frames: int | None = None,
    **settings,
) -> dict:
    from dream2reward.serving import ServerSettings, background_server

    s = ServerSettings(port=0, metrics_port=-1, max_batch_size=cfg.max_batch_size, **settings)
    with background_server(model, s) as srv:
        r = _client_process(
            "dream2reward.benchmarks.load_generator",
            srv.port,
            ["--streams", str(streams), "--frames", str(frames or cfg.frames_per_stream)],
            cfg,
            fps,
        )
        stages = _stage_means(srv.metrics)
    s = _summary(r["latency_ms"], r["frames"], r["wall_s"])
    return {**s, "errors": len(r["errors"]), "stage_mean_ms": stages}


def grpc_echo_p50_ms(cfg: BenchConfig, fps: float | None = None) -> float:
    """p50 round trip of a frame message through a gRPC echo (no model), client in its own
    process like the load generator."""
    from dream2reward.benchmarks.echo_floor import echo_server

    with echo_server() as port:
        r = _client_process(
            "dream2reward.benchmarks.echo_floor",
            port,
            ["--frames", str(cfg.paced_frames)],
            cfg,
            fps,
        )
    return float(np.median(r["latency_ms"]))


def _client_process(
    module: str, target: int | str, args: list[str], cfg: BenchConfig, fps: float | None
) -> dict:
    """Run a client module (`python -m module --target ...`) in its own process: its JSON.
    `target`: a local port or a host:port."""
    target = f"localhost:{target}" if isinstance(target, int) else target
    cmd = [sys.executable, "-m", module, "--target", target, *args]
    cmd += ["--size", str(cfg.frame_size)] + (["--fps", str(fps)] if fps else [])
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    if out.returncode != 0:
        raise RuntimeError(f"{module} failed: {out.stderr[-2000:]}")
    return json.loads(out.stdout)


def _stage_means(metrics: ServerMetrics) -> dict[str, float]:
    out = {}
    for fam in metrics.registry.collect():
        if fam.name == "d2r_stage_latency_seconds":
            sums = {s.labels["stage"]: s.value for s in fam.samples if s.name.endswith("_sum")}
            cnts = {s.labels["stage"]: s.value for s in fam.samples if s.name.endswith("_count")}
            out = {k: 1e3 * sums[k] / cnts[k] for k in sums if cnts.get(k)}
    return out


def machine() -> dict:
    """The CPU, its cores, torch's threads and the 1/5/15-min load average at the start."""
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "simd": simd_features(),
        "torch_threads": torch.get_num_threads(),
        "load_before": list(os.getloadavg()),
    }


def run_bench(
    model_path: str | Path | None,
    out: str | Path,
    cfg: BenchConfig = BenchConfig(),
    progress: bool = True,
) -> dict:
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model = RewardModel.load(model_path)
    model.engine.warm_up()  # as a server does before SERVING: no run pays for probes or traces
    frames = _frames(cfg.frames_per_stream, cfg.frame_size)
    steps = (
        [("encoder", None)]
        + [("in_process", c) for c in cfg.concurrency]
        + [("server", c) for c in cfg.concurrency]
        + [
            *[("ratio_pair", cfg.compare_at)] * cfg.ratio_pairs,
            ("server_no_batching", cfg.compare_at),
            ("server_no_precompute", cfg.compare_at),
            ("grpc_echo", None),
            *[("paced_run", 1)] * cfg.paced_runs,
            ("server_paced_no_precompute", 1),
            ("in_process_paced", 1),
        ]
    )
    res: dict = {
        "config": asdict(cfg),
        "machine": machine(),  # absolute figures compare only on one machine, idle alike
        "model": str(model.path),
        "model_fps": model.config.fps,
        "in_process": {},
        "server": {},
    }
    fps = model.config.fps
    for kind, c in tqdm(steps, desc="bench", disable=not progress):
        if kind in ("encoder", "paced_run"):
            hot = encoder_pass_ms(model, cfg.frame_size)
            paced = encoder_pass_ms(model, cfg.frame_size, fps=fps)
            res.setdefault("encoder_pass_samples_ms", []).append(hot)
            res.setdefault("encoder_pass_paced_samples_ms", []).append(paced)
        if kind == "paced_run":  # the stream right after its own units
            run = through_server(model, 1, cfg, fps=fps, frames=cfg.paced_frames)
            res.setdefault("paced_run_samples", []).append(
                {**run, "encoder_pass_ms": hot, "encoder_pass_paced_ms": paced}
            )
        elif kind == "grpc_echo":
            res[kind] = {
                "p50_ms": grpc_echo_p50_ms(cfg),
                "paced_p50_ms": grpc_echo_p50_ms(cfg, fps=fps),
            }
        elif kind == "in_process":
            res["in_process"][c] = in_process(model, c, frames, max_batch=cfg.max_batch_size)
        elif kind == "server":
            res["server"][c] = through_server(model, c, cfg)
        elif kind == "ratio_pair":
            srv = through_server(model, c, cfg)["throughput_fps"]
            inp = in_process(model, c, frames, max_batch=cfg.max_batch_size)["throughput_fps"]
            res.setdefault("ratio_pair_samples", []).append(srv / inp)
        elif kind == "server_no_batching":
            res[kind] = through_server(model, c, cfg, batching=False)
        elif kind == "server_no_precompute":
            res[kind] = through_server(model, c, cfg, precompute=False)
        elif kind == "server_paced_no_precompute":
            res[kind] = through_server(
                model, 1, cfg, fps=fps, frames=cfg.paced_frames, precompute=False
            )
        elif kind == "in_process_paced":
            res[kind] = in_process(model, 1, _frames(cfg.paced_frames, cfg.frame_size), fps=fps)
    c = cfg.compare_at
    sweep_ratio = res["server"][c]["throughput_fps"] / res["in_process"][c]["throughput_fps"]
    # the machine drifts: units are medians over the run, and each paced ratio is taken
    # within one paced run and its own units; `server_paced` is the run of median p50
    enc = res["encoder_pass_ms"] = float(np.median(res["encoder_pass_samples_ms"]))
    res["encoder_pass_paced_ms"] = float(np.median(res["encoder_pass_paced_samples_ms"]))
    runs = sorted(res["paced_run_samples"], key=lambda p: p["p50_ms"])
    res["server_paced"] = runs[(len(runs) - 1) // 2]
    res["ratios"] = {
        f"server_vs_in_process_throughput_at_{c}": float(
            np.median([sweep_ratio, *res.get("ratio_pair_samples", [])])
        ),
        f"batching_speedup_at_{c}": res["server"][c]["throughput_fps"]
        / res["server_no_batching"]["throughput_fps"],
        f"precompute_speedup_at_{c}": res["server"][c]["throughput_fps"]
        / res["server_no_precompute"]["throughput_fps"],
        "paced_single_stream_p50_over_encoder_pass": float(
            np.median([p["p50_ms"] / p["encoder_pass_ms"] for p in runs])
        ),
        "paced_single_stream_p50_over_paced_encoder_pass": float(
            np.median([p["p50_ms"] / p["encoder_pass_paced_ms"] for p in runs])
        ),
        "paced_single_stream_p50_over_encoder_pass_no_precompute": res[
            "server_paced_no_precompute"
        ]["p50_ms"]
        / enc,
    }
    median_run = res["server_paced"]
    res["paced_latency_budget_ms"] = {
        "p50": median_run["p50_ms"],
        "encode_stage": median_run["stage_mean_ms"].get("encode", float("nan")),
        "grpc_floor": res["grpc_echo"]["paced_p50_ms"],
    }
    b = res["paced_latency_budget_ms"]
    b["rest"] = b["p50"] - b["encode_stage"] - b["grpc_floor"]
    res["machine"]["load_after"] = list(os.getloadavg())
    (out / "bench.json").write_text(strict_json.dumps(res, indent=1))
    _plot(res, out / "bench.png")
    return res


def _plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for kind, style, color in (("server", "o-", "C0"), ("in_process", "s--", "C1")):
        cs = sorted(res[kind])
        a.plot(cs, [res[kind][c]["throughput_fps"] for c in cs], style, color=color, label=kind)
        b.plot(cs, [res[kind][c]["p50_ms"] for c in cs], style, color=color, label=f"{kind} p50")
        b.plot(
            cs,
            [res[kind][c]["p99_ms"] for c in cs],
            style,
            color=color,
            alpha=0.4,
            label=f"{kind} p99",
        )
    if "server_paced" in res:
        b.plot(
            [1],
            [res["server_paced"]["p50_ms"]],
            "*",
            color="C2",
            ms=10,
            label="server p50, 1 stream at camera pace",
        )
    b.axhline(res["encoder_pass_ms"], color="grey", ls=":", label="one encoder pass")
    if "grpc_echo" in res:
        b.axhline(
            res["grpc_echo"]["paced_p50_ms"], color="C3", ls=":", label="gRPC echo, camera pace"
        )
    a.set_xscale("log", base=2)
    b.set_xscale("log", base=2)
    b.set_yscale("log")
    a.set_xlabel("concurrent streams")
    b.set_xlabel("concurrent streams")
    a.set_ylabel("frames / s")
    b.set_ylabel("latency (ms)")
    a.legend()
    b.legend(fontsize=7)
    fig.suptitle("d2r bench")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
