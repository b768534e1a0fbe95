"""Load generator for `d2r bench` and soak tests: N concurrent streams against a server,
in its own process (so client work does not share the server's interpreter).

    python -m dream2reward.load_generator --target localhost:50051 --streams 32 --frames 24

Prints one JSON object: per-frame client-side latencies (ms), wall time, errors.
Uses only the client library (no torch).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import numpy as np

from dream2reward_client import Episode, ImageEncoding, RewardClient


def run(
    target: str,
    streams: int,
    frames: np.ndarray,
    fps: float | None,
    encoding: str,
    duration_s: float | None = None,
) -> dict:
    lat: list[float] = []
    errors: list[str] = []
    counts = [0] * streams
    lock = threading.Lock()
    start = threading.Barrier(streams + 1)
    stop_at = [0.0]

    def worker(i: int) -> None:
        try:
            with RewardClient(target, encoding=ImageEncoding(format=encoding)) as c:
                c.info()
                start.wait()
                n = 0
                while True:
                    with c.stream(Episode(task=f"bench task {i % 4}")) as s:
                        t_next = time.perf_counter()
                        for f in frames:
                            if fps:
                                time.sleep(max(0.0, t_next - time.perf_counter()))
                                t_next += 1.0 / fps
                            t0 = time.perf_counter()
                            r = s.score(f)
                            dt = (time.perf_counter() - t0) * 1e3
                            with lock:
                                lat.append(dt)
                                if r.error:
                                    errors.append(r.error)
                            n += 1
                    if duration_s is None or time.perf_counter() > stop_at[0]:
                        break
                counts[i] = n
        except Exception as e:  # reported, not raised: a benchmark must finish
            with lock:
                errors.append(f"{type(e).__name__}: {e}")

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(streams)]
    for t in threads:
        t.start()
    start.wait()
    t0 = time.perf_counter()
    stop_at[0] = t0 + (duration_s or 0)
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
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
    json.dump(run(a.target, a.streams, frames, a.fps, a.encoding, a.duration_s), sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
