"""Load generator for `d2r bench` and soak tests: N concurrent streams against a server,
in its own process (so client work does not share the server's interpreter).

    python -m dream2reward.benchmarks.load_generator --target localhost:50051 --streams 32

Prints one JSON object: per-frame client-side latencies (ms), wall time, errors.
Uses only the client library (no torch): one `AsyncRewardClient` (own channel) per stream,
all on one event loop, because a load generator should cost the machine as little as it can:
on a small host it shares the cores with the server it measures (docs/performance.md).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time

import numpy as np

from dream2reward_client import Episode, ImageEncoding
from dream2reward_client.aio import AsyncRewardClient


async def run(
    target: str,
    streams: int,
    frames: np.ndarray,
    fps: float | None,
    encoding: str,
    duration_s: float | None,
) -> dict:
    lat: list[float] = []
    errors: list[str] = []
    counts = [0] * streams
    clients = [
        AsyncRewardClient(target, encoding=ImageEncoding(format=encoding)) for _ in range(streams)
    ]

    async def stream(i: int, stop_at: float) -> None:
        c, n = clients[i], 0
        try:
            while True:
                async with c.stream(Episode(task=f"bench task {i % 4}")) as s:
                    t_next = time.perf_counter()
                    for f in frames:
                        if fps:
                            await asyncio.sleep(max(0.0, t_next - time.perf_counter()))
                            t_next += 1.0 / fps
                        t0 = time.perf_counter()
                        r = await s.score(f)
                        lat.append((time.perf_counter() - t0) * 1e3)
                        if r.error:
                            errors.append(r.error)
                        n += 1
                if duration_s is None or time.perf_counter() > stop_at:
                    break
        except Exception as e:  # reported, not raised: a benchmark must finish
            errors.append(f"{type(e).__name__}: {e}")
        counts[i] = n

    try:
        await asyncio.gather(*(c.info() for c in clients))  # connected before the clock starts
        t0 = time.perf_counter()
        await asyncio.gather(*(stream(i, t0 + (duration_s or 0)) for i in range(streams)))
        wall = time.perf_counter() - t0
    finally:
        await asyncio.gather(*(c.close() for c in clients))
    return {
        "streams": streams,
        "frames": int(sum(counts)),
        "wall_s": wall,
        "latency_ms": lat,
        "errors": errors,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--target", required=True)
    p.add_argument("--streams", type=int, default=1)
    p.add_argument("--frames", type=int, default=24, help="frames per episode")
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--fps", type=float, default=None, help="pace each stream (default: flat out)")
    p.add_argument("--encoding", default="raw", choices=["raw", "png", "jpeg"])
    p.add_argument(
        "--duration-s", type=float, default=None, help="repeat episodes until this long (soak)"
    )
    a = p.parse_args(argv)
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (a.size, a.size, 3), dtype=np.uint8)
    frames = np.stack([np.roll(base, 3 * i, axis=1) for i in range(a.frames)])
    json.dump(
        asyncio.run(run(a.target, a.streams, frames, a.fps, a.encoding, a.duration_s)), sys.stdout
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
