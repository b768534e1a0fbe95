"""Running README.md's shell commands in order (tests/test_readme.py): servers in the
background, `d2r` in this process, everything else through bash."""

from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import os
import re
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import grpc
import readme_blocks as rb

from conftest import free_port

BIN = Path(sys.executable).parent
SAMPLE = rb.ROOT / "server" / "dream2reward" / "assets" / "sample_clip.npz"
PORTS = (50051, 9464, 6000)  # the README's; each becomes a free port


class Step(NamedTuple):
    how: str  # run | tiny | serve | env | skip
    why: str = ""  # tiny: the full size's time here; skip: why it is not run
    extra: str = ""  # flags appended (tiny, serve): {tiny} model, {free} port, {port:N}
    until: str | None = None  # serve: stopped after the command starting with this
    needs: str | None = None  # a system package; without it the step is not run (warned)


def base_env() -> dict[str, str]:
    return {**os.environ, "PATH": f"{BIN}:{os.environ['PATH']}", "OMP_NUM_THREADS": "1"}


def parse_d2r(argv: list[str]) -> argparse.Namespace:
    from dream2reward.cli.main import build_parser

    return build_parser().parse_args(argv)


def run_d2r(argv: list[str], cwd: Path, exported: dict[str, str] | None = None) -> str:
    """`d2r ARGV` through the console script's function, in `cwd`, with the variables the
    README exported so far (`exported`) in its environment; its stdout."""
    from unittest import mock

    import torch

    from dream2reward.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    here, rng, threads = os.getcwd(), torch.random.get_rng_state(), torch.get_num_threads()
    os.chdir(cwd)
    try:
        with (
            contextlib.redirect_stdout(out),
            contextlib.redirect_stderr(err),
            mock.patch.dict(os.environ, exported or {}),
        ):
            rc = main(argv)
    finally:  # what a command may change in this process
        os.chdir(here)
        torch.random.set_rng_state(rng)
        torch.set_num_threads(threads)
    assert rc == 0, f"d2r {' '.join(argv)}: exit {rc}\n{out.getvalue()}\n{err.getvalue()[-3000:]}"
    return out.getvalue()


@contextlib.contextmanager
def server(cmd: str, cwd: Path, env: dict, port: int, logs: Path, creds=None, ready_s=240):
    """`cmd` (a server) in the background until SERVING on `port`; SIGTERM at the end, exit 0."""
    log_path = logs / f"server-{port}.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen(
            ["bash", "-c", cmd],
            cwd=cwd,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        wait_serving(proc, port, creds, ready_s, log_path)
        yield proc
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            rc = proc.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            rc = proc.wait()
    assert rc == 0, f"{cmd}: exit {rc} after SIGTERM\n{log_path.read_text()[-3000:]}"


def wait_serving(proc, port: int, creds, ready_s: float, log: Path) -> None:
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    target = f"localhost:{port}"
    channel = grpc.secure_channel(target, creds) if creds else grpc.insecure_channel(target)
    health = health_pb2_grpc.HealthStub(channel)
    deadline = time.time() + ready_s
    while time.time() < deadline and proc.poll() is None:
        try:
            if health.Check(health_pb2.HealthCheckRequest(), timeout=1).status == 1:
                return
        except grpc.RpcError:
            time.sleep(0.3)
    raise AssertionError(f"not SERVING on {target}:\n{log.read_text()[-3000:]}")


def python_session(bs: list[rb.Block], cwd: Path, logs: Path):
    """README's ```python blocks run in order as one script against a real `d2r serve` on the
    embedded default model (`localhost:50051` -> a free port), with the README's `export
    MUJOCO_GL=...` line in effect: (index, block, what it printed) for each, to compare with
    the ```text block after it."""
    env = base_env()
    export = next(c for c in rb.commands(bs) if c.text.startswith("export MUJOCO_GL="))
    env.update(rb.env_assignments(export.text.removeprefix("export ")))
    port = free_port()
    addr = f"localhost:{port}"
    pys = [(i, b) for i, b in enumerate(bs) if b.lang == "python"]
    script = []
    for n, (_, b) in enumerate(pys):
        script += [f"print('@@block {n}', flush=True)", b.text.replace("localhost:50051", addr)]
    (logs / "session.py").write_text("\n".join(script))
    with server(f"d2r serve --port {port} --metrics-port 0", cwd, env, port, logs):
        out = subprocess.run(
            [sys.executable, str(logs / "session.py")],
            cwd=cwd,
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-5000:]
    printed = re.split(r"^@@block \d+\n", out.stdout, flags=re.M)[1:]
    assert len(printed) == len(pys), out.stdout
    return [(i, b, got) for (i, b), got in zip(pys, printed, strict=True)]


def check_output(cmd: rb.Command, got: str) -> None:
    """A transcript's output is what the command prints to stdout (progress bars and Ray's log
    lines go to stderr); curl's metrics by name, labels and the d2r counters' values."""
    want = [ln for ln in cmd.output.splitlines() if not re.search(r"\d+/\d+ \[|^\[\d{4}-", ln)]
    if cmd.text.startswith("curl"):
        why = rb.check_metrics(got, want)
    else:
        why = rb.same_text(got, "\n".join(want))
    assert why is None, f"{cmd.where}: {why}"


class Walk:
    """The README's shell commands, in order, in one directory that reads like a clone."""

    def __init__(self, plan: Callable[[rb.Command], Step], cwd: Path, tiny: Path, logs: Path):
        self.plan, self.cwd, self.tiny, self.logs = plan, cwd, tiny, logs
        self.env = base_env()
        self.ports = {p: free_port() for p in PORTS}
        self.background: list[tuple[str | None, contextlib.ExitStack]] = []
        self.missing: dict[str, bool] = {}
        self.in_process = True  # `d2r` commands through main(); False: as processes
        self.exported: dict[str, str] = {}  # what the README's `export` lines set
        # run right after a server starts: what the README says was done before its output
        self.after_start: dict[str, Callable[[int, dict], None]] = {}
        self.seconds: list[tuple[float, int, str]] = []  # (time, README line, command) per step

    def sub(self, text: str) -> str:
        return re.sub(r"\b(50051|9464|6000)\b", lambda m: str(self.ports[int(m[0])]), text)

    def flags(self, extra: str) -> str:
        def value(m: re.Match) -> str:
            if m[1] == "tiny":
                return str(self.tiny)
            return str(free_port() if m[1] == "free" else self.ports[int(m[1][5:])])

        return re.sub(r"\{(tiny|free|port:\d+)\}", value, extra)

    def step(self, cmd: rb.Command) -> None:
        t0 = time.perf_counter()
        try:
            self._step(cmd)
        finally:  # a step that fails is timed too
            self.seconds.append((time.perf_counter() - t0, cmd.line, cmd.text[:70]))

    def _step(self, cmd: rb.Command) -> None:
        step = self.plan(cmd)
        if step.needs and self.missing.get(step.needs):
            warnings.warn(f"{cmd.where} not run: needs {step.needs}", stacklevel=1)
            return
        text = self.sub(cmd.text) + (" " + self.flags(step.extra) if step.extra else "")
        if step.how == "skip":
            self.check_inputs(cmd)
        elif step.how == "env":  # export NAME=...: what later commands see
            for name in re.findall(r"(\w+)=", cmd.text.removeprefix("export ")):
                self.env[name] = self.shell(f'{cmd.text} && printf %s "${name}"')
                self.exported[name] = self.env[name]
                assert self.env[name], f"{cmd.where}: {name} is empty"
        elif step.how == "serve":
            self.start(cmd, text, step)
        else:
            argv = rb.d2r_argv(text) if len(rb.segments(text)) == 1 else None
            in_process = argv is not None and self.in_process
            got = run_d2r(argv, self.cwd, self.exported) if in_process else self.shell(text)
            if cmd.output is not None:
                check_output(cmd, got)
        for until, stack in list(self.background):
            if until is None or cmd.text.startswith(until):
                self.background.remove((until, stack))
                stack.close()

    def close(self) -> None:
        t0 = time.perf_counter()
        try:
            while self.background:
                self.background.pop()[1].close()
        finally:
            self.seconds.append((time.perf_counter() - t0, 0, "(servers left running, stopped)"))
            with open(self.logs / "walk-seconds.tsv", "w") as f:  # where the time went
                f.writelines(f"{t:.1f}\t{n}\t{text}\n" for t, n, text in sorted(self.seconds))

    def shell(self, text: str) -> str:
        out = subprocess.run(
            ["bash", "-c", text], cwd=self.cwd, env=self.env, capture_output=True, text=True
        )
        assert out.returncode == 0, f"{text}: exit {out.returncode}\n{out.stdout}\n{out.stderr}"
        return out.stdout

    def start(self, cmd: rb.Command, text: str, step: Step) -> None:
        env = {**self.env, **rb.env_assignments(text)}
        creds = None
        if "D2R_TLS_CERT" in env:
            creds = grpc.ssl_channel_credentials((self.cwd / env["D2R_TLS_CERT"]).read_bytes())
        port = int(env.get("D2R_PORT", getattr(parse_d2r(rb.d2r_argv(text)), "port", 50051)))
        stack = contextlib.ExitStack()
        stack.enter_context(server(text, self.cwd, self.env, port, self.logs, creds))
        self.background.append((step.until, stack))
        for prefix, hook in self.after_start.items():
            if cmd.text.startswith(prefix):
                hook(port, {**env, "PWD": str(self.cwd)})  # as bash sets it

    def check_inputs(self, cmd: rb.Command) -> None:
        """A command not run still reads only what earlier steps made (or the clone has)."""
        for seg in rb.segments(cmd.text):
            argv, w = rb.d2r_argv(seg), rb.words(seg)
            paths = [v for f, v in itertools.pairwise(w) if f == "-f"]
            if argv is not None:
                ns = parse_d2r(argv)
                for key in ("data", "model", "like", "baseline", "src", "clip", "config"):
                    v = getattr(ns, key, None)
                    paths += [str(p) for p in (v if isinstance(v, list) else [v]) if p]
            for p in paths:
                assert (self.cwd / p).exists(), f"{cmd.where}: {p} does not exist"
