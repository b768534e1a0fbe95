"""`d2r label --ray ADDRESS` against a real local Ray head: the same output as the
single-process path, bitwise, resumable by episode; and no Ray import without --ray.

The Ray tests skip when the `ray` extra is not installed (pip install -e '.[ray]')."""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import free_port, moving_square
from dream2reward.cli.main import main
from dream2reward.data import DatasetWriter, Episode, uniform_timestamps

D2R = str(Path(sys.executable).parent / "d2r")
# a one-node Ray on loopback only (Ray's switch for a non-cluster node: it binds 127.0.0.1, not
# the machine's address), reporting no usage stats, whose head stops at SIGTERM without its
# 30 s drain
# Ray's default is token authentication: the test cluster gets a token, as a user's would, and
# the head and every driver read it (RAY_AUTH_TOKEN_PATH)
# (written by the `ray_token` fixture, removed after the module)
TOKEN = Path(tempfile.gettempdir()) / f"d2r-ray-token-{os.getpid()}-{secrets.token_hex(4)}"
RAY_ENV = {
    "RAY_AUTH_TOKEN_PATH": str(TOKEN),
    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
    "RAY_USAGE_STATS_ENABLED": "0",
    "RAY_GRACEFUL_SHUTDOWN_DRAIN_TIMEOUT_S": "0",
}
# the environment of every `d2r` these tests start
ENV = {**os.environ, **RAY_ENV, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}


@pytest.fixture(scope="module", autouse=True)
def ray_token():
    """The test cluster's token file (owner-only, as Ray's own), for this module's tests."""
    fd = os.open(TOKEN, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32))
    yield TOKEN
    TOKEN.unlink(missing_ok=True)


@pytest.fixture(scope="module")
def ray_head():
    """`ray start --head --block` on free loopback ports, 2 CPUs; yields its address, then
    stops it (SIGTERM: it ends the processes it started) and anything left in its group."""
    pytest.importorskip("ray")
    temp = tempfile.mkdtemp(prefix="d2r-ray-", dir="/tmp")  # Ray's socket paths must be short
    port = free_port()
    cmd = [str(Path(sys.executable).parent / "ray"), "start", "--head", "--block"]
    cmd += ["--node-ip-address=127.0.0.1", f"--port={port}", "--num-cpus=2"]
    cmd += ["--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={temp}"]
    for flag in ("ray-client-server-port", "dashboard-agent-listen-port", "metrics-export-port"):
        cmd.append(f"--{flag}={free_port()}")
    log = open(Path(temp) / "head.log", "w")  # noqa: SIM115 - lives as long as the head
    env = {**os.environ, **RAY_ENV}
    head = subprocess.Popen(
        cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True
    )
    address = f"127.0.0.1:{port}"
    try:
        _wait_for_head(head, address, Path(temp) / "head.log")
        yield address
    finally:
        head.terminate()
        try:
            head.wait(30)
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(head.pid, signal.SIGKILL)  # anything of its group left behind
            head.wait()
        log.close()
        shutil.rmtree(temp, ignore_errors=True)


def _wait_for_head(head: subprocess.Popen, address: str, log: Path, ready_s: float = 60):
    deadline = time.time() + ready_s
    while time.time() < deadline and head.poll() is None:
        if "Ray runtime started" in log.read_text():
            return
        time.sleep(0.2)
    raise AssertionError(f"no Ray head at {address}:\n{log.read_text()[-3000:]}")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Five episodes of two tasks and three outcome labels, 6 to 10 frames at 10 fps."""
    root = tmp_path_factory.mktemp("ds")
    w = DatasetWriter(root)
    for i in range(5):
        frames = moving_square(6 + i, seed=i)
        success = (None, True, False)[i % 3]
        task = ("push", "pull")[i % 2]
        w.add(Episode(f"e{i}", task, frames, uniform_timestamps(len(frames), 10), success), fps=10)
    return root


@pytest.fixture(scope="module")
def single(tiny_ckpt, dataset, tmp_path_factory):
    """The single-process labels: the reference every Ray run must equal bitwise."""
    out = tmp_path_factory.mktemp("single")
    args = ["label", "--model", str(tiny_ckpt), "--data", str(dataset), "--out", str(out)]
    assert main([*args, "--episodes-per-batch", "2"]) == 0
    return out


def ray_label_cmd(ckpt, data, out, address: str, *args: str) -> list[str]:
    """`d2r label --ray ADDRESS ...ARGS` as a user runs it (this venv's console script)."""
    cmd = [D2R, "label", "--model", str(ckpt), "--data", str(data), "--out", str(out)]
    return [*cmd, "--ray", address, *args]


def d2r_label_on_ray(ckpt, data, out, address: str, *args: str) -> str:
    """Run `d2r label --ray ADDRESS ...ARGS` to the end; its stdout."""
    cmd = ray_label_cmd(ckpt, data, out, address, *args)
    run = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-5000:]
    return run.stdout


def assert_same_labels(a: Path, b: Path) -> None:
    """Index files byte for byte, every npz array bit for bit (dtype, shape, bytes)."""
    assert (a / "index.jsonl").read_bytes() == (b / "index.jsonl").read_bytes()
    files = sorted(p.name for p in a.glob("*.npz"))
    assert files == sorted(p.name for p in b.glob("*.npz")) and files
    for name in files:
        za, zb = np.load(a / name), np.load(b / name)
        assert za.files == zb.files
        for k in za.files:
            x, y = za[k], zb[k]
            assert x.dtype == y.dtype and x.shape == y.shape, (name, k)
            assert x.tobytes() == y.tobytes(), (name, k)


def test_ray_labels_bitwise_as_single_process(ray_head, tiny_ckpt, dataset, single, tmp_path):
    # other batches (3 episodes a task) and two actors: the output does not change a bit
    args = ["--ray-actors", "2", "--episodes-per-batch", "3"]
    stdout = d2r_label_on_ray(tiny_ckpt, dataset, tmp_path, ray_head, *args)
    assert stdout.startswith("labelled 5 episodes")
    assert_same_labels(single, tmp_path)
    lines = [json.loads(x) for x in (tmp_path / "index.jsonl").read_text().splitlines()]
    assert [x["success"] for x in lines] == [None, True, False, None, True]
    assert not list(tmp_path.glob("*.tmp.npz"))


def test_ray_labelling_resumes_by_episode_after_a_kill(
    ray_head, tiny_ckpt, dataset, single, tmp_path
):
    # a run killed (SIGKILL, no clean-up) once some episodes are in the index
    cmd = ray_label_cmd(tiny_ckpt, dataset, tmp_path, ray_head, "--episodes-per-batch", "1")
    killed = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    index, deadline = tmp_path / "index.jsonl", time.time() + 120
    while not (index.exists() and index.read_text()) and time.time() < deadline:
        time.sleep(0.02)
    killed.kill()
    killed.wait()
    text = index.read_text()
    done = [json.loads(x) for x in text[: text.rfind("\n") + 1].splitlines()]  # whole lines
    assert 1 <= len(done) < 5, "the run was not killed half way"
    kept = {x["file"]: (tmp_path / x["file"]).stat().st_mtime_ns for x in done}
    stdout = d2r_label_on_ray(tiny_ckpt, dataset, tmp_path, ray_head)
    assert stdout.startswith(f"labelled {5 - len(done)} episodes")  # only the rest was scored
    assert {f: (tmp_path / f).stat().st_mtime_ns for f in kept} == kept  # not rewritten
    assert_same_labels(single, tmp_path)
    args = ["--data", str(dataset), "--out", str(tmp_path), "--ray", ray_head]
    assert main(["label", "--model", str(tiny_ckpt), *args]) == 0  # nothing left: no cluster
    assert_same_labels(single, tmp_path)


def test_an_actor_error_is_the_cli_one_line_error(ray_head, tiny_ckpt, dataset, tmp_path, capsys):
    """Weights only an actor loads (the driver reads config.json alone) fail there, and the
    CLI still prints one line; a missing checkpoint is refused on the driver, before Ray."""
    bad = tmp_path / "bad"
    shutil.copytree(tiny_ckpt, bad)
    (bad / "model.safetensors").write_bytes(b"not safetensors")
    run = subprocess.run(
        ray_label_cmd(bad, dataset, tmp_path / "out", ray_head),
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 2
    assert run.stderr.splitlines()[-1].startswith("d2r label: error: ")
    assert "unreadable checkpoint" in run.stderr.splitlines()[-1]
    missing = tmp_path / "no-such-checkpoint"
    args = ["--data", str(dataset), "--out", str(tmp_path / "o2"), "--ray", "127.0.0.1:1"]
    assert main(["label", "--model", str(missing), *args]) == 2  # nothing listens at :1
    assert capsys.readouterr().err.startswith("d2r label: error: no checkpoint at")


def test_unreachable_ray_address_is_one_line_error(tiny_ckpt, dataset, tmp_path, capsys):
    pytest.importorskip("ray")
    address = f"127.0.0.1:{free_port()}"  # nothing listens there
    args = ["--data", str(dataset), "--out", str(tmp_path), "--ray", address]
    assert main(["label", "--model", str(tiny_ckpt), *args]) == 2
    err = capsys.readouterr().err
    assert f"no Ray cluster answers at {address}" in err and "ray start --head" in err


def test_label_without_ray_never_imports_ray(tiny_ckpt, dataset, tmp_path):
    code = (
        "import sys\n"
        "from dream2reward.cli.main import main\n"
        f"assert main(['label', '--model', {str(tiny_ckpt)!r}, '--data', {str(dataset)!r}, "
        f"'--out', {str(tmp_path)!r}]) == 0\n"
        "assert 'ray' not in sys.modules, 'd2r label imported ray without --ray'\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV)
    assert run.returncode == 0, run.stderr[-3000:]
    assert (tmp_path / "index.jsonl").exists()


def test_ray_missing_is_typed_error_naming_the_extra(
    tiny_ckpt, dataset, tmp_path, capsys, monkeypatch
):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    args = ["--data", str(dataset), "--out", str(tmp_path), "--ray", "local"]
    assert main(["label", "--model", str(tiny_ckpt), *args]) == 2
    assert "install the extra: pip install 'dream2reward[ray]'" in capsys.readouterr().err
