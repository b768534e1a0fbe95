"""The floor of Python gRPC on this machine, for `d2r bench`: a Score stream whose server
answers each frame at once, with no model, decoding or sessions behind it.

The server half runs like the real one (grpc.aio on a background event loop in the bench's
process); the client half runs in its own process, as the load generator does, and sends the
same message a client sends for a raw frame, through the same kind of call (a bidi stream
written and read on an event loop, like `AsyncRewardClient`, which the load generator uses).
What it measures is what no server written on this stack can undercut: a reward round trip
costs at least this plus the model.

    python -m dream2reward.benchmarks.echo_floor --target localhost:50051 --frames 96 --fps 26.7
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import sys
import threading
import time

import grpc
import grpc.aio
import numpy as np

from dream2reward_client.proto import pb, pb_grpc


class EchoServicer(pb_grpc.RewardServiceServicer):
    async def Score(self, request_iterator, context):
        async for req in request_iterator:
            yield pb.ScoreResponse(
                score=pb.FrameScore(index=req.frame.index, ready=True, timing=pb.Timing())
            )


@contextlib.contextmanager
def echo_server():
    """An echo server on a free localhost port (yields the port), on a background loop."""
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, name="d2r-echo", daemon=True)
    thread.start()
    server: list[grpc.aio.Server] = []

    async def start() -> int:
        server.append(grpc.aio.server())  # created on the loop that runs it
        pb_grpc.add_RewardServiceServicer_to_server(EchoServicer(), server[0])
        port = server[0].add_insecure_port("localhost:0")
        await server[0].start()
        return port

    try:
        yield asyncio.run_coroutine_threadsafe(start(), loop).result(30)
        asyncio.run_coroutine_threadsafe(server[0].stop(0), loop).result(30)
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(10)


async def round_trips_ms(target: str, frames: int, size: int, fps: float | None) -> list[float]:
    """Round trip of each of `frames` raw size x size RGB frames, one in flight at a time,
    paced at `fps` if given (the first few, which set the connection up, are dropped)."""
    raw = pb.RawImage(
        data=np.zeros((size, size, 3), np.uint8).tobytes(), height=size, width=size, channels=3
    )
    warm = 8
    async with grpc.aio.insecure_channel(target) as channel:
        call = pb_grpc.RewardServiceStub(channel).Score()
        out, t_next = [], time.perf_counter()
        for i in range(frames + warm):
            if fps:
                await asyncio.sleep(max(0.0, t_next - time.perf_counter()))
                t_next += 1.0 / fps
            t0 = time.perf_counter()
            await call.write(pb.ScoreRequest(frame=pb.Frame(index=i, image=pb.Image(raw=raw))))
            await call.read()
            if i >= warm:
                out.append((time.perf_counter() - t0) * 1e3)
        await call.done_writing()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--target", required=True)
    p.add_argument("--frames", type=int, default=96)
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--fps", type=float, default=None, help="pace the frames (default: flat out)")
    a = p.parse_args(argv)
    json.dump(
        {"latency_ms": asyncio.run(round_trips_ms(a.target, a.frames, a.size, a.fps))}, sys.stdout
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
