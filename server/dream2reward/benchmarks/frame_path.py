"""Which files and threads one frame crosses in the server, counted by tracing a real one.

    python -m dream2reward.benchmarks.frame_path [--json out.json]

Starts a server on the embedded default model, streams a few frames paced like a camera (so
each frame's prediction is precomputed, the steady state), and records every Python call in
the `dream2reward` package on every thread while the server handles one frame: from the
moment the client sends it until its answer is back and the precompute it started is done.
Calls made by the server's periodic tasks (session reaper, health watchdog) are left out.

Counted: files (distinct source files a call lands in), file boundaries (distinct
caller-file -> callee-file pairs, the caller being the nearest frame in the package), cross-
file calls (every such call, repeats included) and threads that ran package code.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np

PERIODIC = {"_watch", "_reap"}  # the server's background tasks, not the frame's work


class Recorder:
    def __init__(self, root: Path):
        self.root = str(root) + "/"
        self.me = str(Path(__file__).resolve())
        self.active = False
        self.calls: list[tuple[str, str | None, str, str, str]] = []

    def ours(self, filename: str) -> bool:
        return filename.startswith(self.root) and filename != self.me

    def hook(self, frame, event, arg):
        if not self.active or event != "call":
            return
        callee = frame.f_code.co_filename
        if not self.ours(callee):
            return
        caller, root_fn = None, frame.f_code.co_name
        f = frame.f_back
        while f is not None:
            if self.ours(f.f_code.co_filename):
                if caller is None:
                    caller = f.f_code.co_filename
                root_fn = f.f_code.co_name
            f = f.f_back
        if root_fn in PERIODIC:
            return
        rel = lambda p: None if p is None else p[len(self.root) :]  # noqa: E731
        name = threading.current_thread().name
        self.calls.append((name, rel(caller), rel(callee), frame.f_code.co_name, root_fn))


def trace_one_frame(frames: int = 8, traced: int = 6, pause_s: float = 0.4) -> dict:
    import dream2reward
    from dream2reward import RewardModel
    from dream2reward.serving import ServerSettings, background_server
    from dream2reward_client import Episode, RewardClient

    rec = Recorder(Path(dream2reward.__file__).resolve().parent)
    threading.setprofile(rec.hook)  # threads started from now on (the server's)
    sys.setprofile(rec.hook)
    model = RewardModel.load()
    clip = np.random.default_rng(0).integers(0, 255, (frames, 128, 128, 3), dtype=np.uint8)
    settings = ServerSettings(port=0, metrics_port=-1)
    with background_server(model, settings) as srv:
        client = RewardClient(f"localhost:{srv.port}")
        with client.stream(Episode(task="open the door with a revolving joint")) as s:
            for k, f in enumerate(clip):
                time.sleep(pause_s)  # camera pace: the prediction is ready on arrival
                rec.active = k == traced
                r = s.score(f)
                if k == traced:
                    time.sleep(pause_s)  # the precompute this frame started
                    rec.active = False
                    assert r.ready, r
        client.close()
    threading.setprofile(None)
    sys.setprofile(None)
    calls = rec.calls
    files = sorted({c[2] for c in calls})
    edges = sorted({(c[1], c[2]) for c in calls if c[1] is not None and c[1] != c[2]})
    crossings = sum(1 for c in calls if c[1] is not None and c[1] != c[2])
    threads: dict[str, list[str]] = {}
    for name, _, callee, _, _ in calls:
        seen = threads.setdefault(name, [])
        if callee not in seen:
            seen.append(callee)
    return {
        "files": files,
        "file_boundaries": [f"{a} -> {b}" for a, b in edges],
        "cross_file_calls": crossings,
        "threads": threads,
        "calls": len(calls),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", type=Path, default=None, help="also write the full record here")
    a = p.parse_args(argv)
    r = trace_one_frame()
    print(
        f"{len(r['files'])} files, {len(r['file_boundaries'])} file boundaries "
        f"({r['cross_file_calls']} cross-file calls), {len(r['threads'])} threads"
    )
    for name, files in r["threads"].items():
        print(f"  {name}: {', '.join(files)}")
    for e in r["file_boundaries"]:
        print(f"  {e}")
    if a.json:
        a.json.write_text(json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
