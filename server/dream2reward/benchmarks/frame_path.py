"""Which files and threads one frame crosses in the server, counted by tracing a real one.

    python -m dream2reward.benchmarks.frame_path [--json out.json]

Starts a server on the embedded default model, streams a few frames paced like a camera (so
each frame's prediction is precomputed: the steady state) and records every Python call into
the `dream2reward` package, on every thread, while the server handles one frame: from the
moment the client sends it until its answer is back and the precompute it started is done.
Calls made by the server's periodic tasks (session reaper, health watchdog) are left out.

Counted (docs/architecture.md): files (distinct source files a call lands in), file
boundaries (distinct caller-file -> callee-file pairs, the caller being the nearest frame in
the package), cross-file call sites (distinct caller-file -> callee function pairs), cross-file
calls (every such call, repeats such as the Euler steps included), and the threads that
ran package code, each with the files it ran and, in time order, the hops between threads.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dream2reward.foundations import strict_json

PERIODIC = {"_watch", "_reap"}  # the server's background tasks, not the frame's work


@dataclass(frozen=True)
class Call:
    thread: str
    caller: str | None  # file of the nearest calling frame in the package
    callee: str  # file of the function called
    function: str
    at: float  # perf_counter


class Recorder:
    """A profile hook that keeps calls into one package while `active`."""

    def __init__(self, root: Path):
        self.root = str(root) + "/"
        self.me = str(Path(__file__).resolve())
        self.active = False
        self.calls: list[Call] = []

    def _ours(self, filename: str) -> bool:
        return filename.startswith(self.root) and filename != self.me

    def hook(self, frame, event, arg) -> None:
        if not self.active or event != "call" or not self._ours(frame.f_code.co_filename):
            return
        caller, outermost = None, frame.f_code.co_name
        f = frame.f_back
        while f is not None:
            if self._ours(f.f_code.co_filename):
                caller = caller or f.f_code.co_filename[len(self.root) :]
                outermost = f.f_code.co_name
            f = f.f_back
        if outermost in PERIODIC:
            return
        callee = frame.f_code.co_filename[len(self.root) :]
        name = threading.current_thread().name
        self.calls.append(Call(name, caller, callee, frame.f_code.co_name, time.perf_counter()))


def trace_one_frame(frames: int = 8, traced: int = 6, pause_s: float = 0.4) -> list[Call]:
    import dream2reward
    from dream2reward import RewardModel
    from dream2reward.serving import ServerSettings, background_server
    from dream2reward_client import Episode, RewardClient

    rec = Recorder(Path(dream2reward.__file__).resolve().parent)
    threading.setprofile(rec.hook)  # threads started from now on (the server's)
    sys.setprofile(rec.hook)
    try:
        model = RewardModel.load()
        clip = np.random.default_rng(0).integers(0, 255, (frames, 128, 128, 3), dtype=np.uint8)
        with (
            background_server(model, ServerSettings(port=0, metrics_port=-1)) as srv,
            RewardClient(f"localhost:{srv.port}") as client,
            client.stream(Episode(task="open the door with a revolving joint")) as s,
        ):
            for k, f in enumerate(clip):
                time.sleep(pause_s)  # camera pace: the prediction is ready on arrival
                rec.active = k == traced
                r = s.score(f)
                if k == traced:
                    time.sleep(pause_s)  # the precompute this frame started
                    rec.active = False
                    assert r.ready, r
    finally:
        threading.setprofile(None)
        sys.setprofile(None)
    return rec.calls


def summary(calls: list[Call]) -> dict:
    crossing = [c for c in calls if c.caller is not None and c.caller != c.callee]
    threads: dict[str, list[str]] = {}
    for c in calls:
        if c.callee not in threads.setdefault(c.thread, []):
            threads[c.thread].append(c.callee)
    hops, last = [], None
    for c in sorted(calls, key=lambda c: c.at):
        if c.thread != last:
            hops.append(f"{c.thread}: {c.callee} {c.function}")
            last = c.thread
    return {
        "files": sorted({c.callee for c in calls}),
        "file_boundaries": sorted({f"{c.caller} -> {c.callee}" for c in crossing}),
        "cross_file_call_sites": sorted(
            {f"{c.caller} -> {c.callee}:{c.function}" for c in crossing}
        ),
        "cross_file_calls": len(crossing),
        "calls": len(calls),
        "threads": threads,
        "thread_hops": hops,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", type=Path, default=None, help="also write the full record here")
    a = p.parse_args(argv)
    r = summary(trace_one_frame())
    print(
        f"{len(r['files'])} files, {len(r['file_boundaries'])} file boundaries, "
        f"{len(r['cross_file_call_sites'])} cross-file call sites, "
        f"{r['cross_file_calls']} cross-file calls, {len(r['threads'])} threads"
    )
    for name, files in r["threads"].items():
        print(f"  {name}: {', '.join(files)}")
    print("hops between threads, in time order:")
    for h in r["thread_hops"]:
        print(f"  {h}")
    if a.json:
        a.json.write_text(strict_json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
