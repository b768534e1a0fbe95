"""The user guide (README.md, then the pages of `readme_blocks.PAGES`) runs as written, top to
bottom: every fenced block is accounted for here.

- ```python blocks are one session (test_python_examples): run in order as one script, from
  the repository's root, against a real `d2r serve` on the embedded default model; the only
  change is the address, `localhost:50051` -> the test server's free port. Each block's
  printed output must read as the ```text block after it: exactly (floats within 2e-4) where
  it is deterministic, in shape (the same text and integers, any floats) where Meta-World
  draws a new goal on each reset.
- ```bash commands and the `$ ` lines of ```text transcripts (test_shell_walkthrough) run in
  README order in one working directory that reads like a fresh clone (the repository's
  files linked in), so each step uses what an earlier step made, and a transcript's output
  must read as the README shows it. PLAN says for each command how: as written ("run"), with
  tiny-size flags appended ("tiny": argparse keeps the last value), as a server ("serve":
  started, SERVING, then SIGTERM and exit 0) or not at all ("skip", with why). Every port the
  README names (50051, 9464, 6000) becomes a free one. `d2r` commands run in this process
  through the console script's function (`dream2reward.cli.main.main`; a `d2r` process spends
  3-4 s importing on 2 cores); servers and all other programs run as processes.
- test_every_block_is_accounted_for: every block has a handler, every command a PLAN entry
  (and every entry a command), every `d2r` command parses with the real parser, `pip`
  lines name files and extras that exist, and the input paths of the commands not run exist
  when the walkthrough reaches them (checked there).
"""

from __future__ import annotations

import contextlib
import ctypes.util
import importlib.util
import io
import json
import re
import shutil
import subprocess
from pathlib import Path

import grpc
import pytest
import readme_blocks as rb
from readme_walk import SAMPLE, Step, Walk, python_session

HAS_NGINX = shutil.which("nginx") is not None or Path("/usr/sbin/nginx").exists()
HAS_OSMESA = ctypes.util.find_library("OSMesa") is not None

TRAIN = "--batch-size 8 --warmup-steps 1 --ckpt-every 1 --val-every 1 --width 16 --depth 1 "
TRAIN += "--vision-option image_size=64 --steps"
INIT = "--batch-size 8 --warmup-steps 1 --ckpt-every 2 --val-every 2 --steps 2"  # the real field
RAY = "Ray starts in ~45 s here; tests/test_ray_labeling.py runs this path (same bytes, resumes)"
CLUSTER = "--replicas 1 --model {tiny} --port {port:50051} --first-replica-port {free} "
CLUSTER += "--first-metrics-port {free}"
MW = "--tasks door-open-v3 --modes expert,stall --failures-per-seed 1 --cameras 3:64 "
MW += "--protocols short"
RL_DATA = "--tasks drawer-open-v3 --seeds-per-task 1 --modes expert,random --episode-steps 30 "
RL_DATA += "--cameras 3:64 --workers 1"
RL_OFFLINE = "--tasks drawer-open-v3 --seeds 1 --steps 4 --every 2 --curve-episodes 1 "
RL_OFFLINE += "--eval-episodes 1 --workers 1"
OFFLINE_METHODS = (
    "d2r",
    "paper",
    "heads",
    "sparse",
    "bc",
    "d2r-top",
    "paper-top",
    "heads-top",
    "sparse-top",
    "success-top",
)  # run.py's default: every method of issue 44
RL_SAC = "--steps 48 --learning-starts 16 --horizon 12 --size 128"
INSTALL = "python3 -m venv .venv && .venv/bin/pip install -q -c constraints.txt -e ./client -e "
# Each README command (by how it starts; the longest match wins) and what the walkthrough does.
PLAN: dict[str, Step] = {
    INSTALL + ". &&": Step("skip", "an install (minutes): the tests run in the [dev] one; its "
                           "`d2r serve` is the server test_python_examples starts"),
    INSTALL + '".[dev]"': Step("skip", "the install the tests run in, and the suite itself "
                               "(.ci/run runs this line)"),
    '.venv/bin/pip install -q -c constraints.txt -e "./client[sb3]"': Step(
        "skip", "extras the [dev] install includes"),
    "export MUJOCO_GL=osmesa": Step("env", "test_python_examples runs the session with it"),
    '.venv/bin/pip install -q -c constraints.txt -e ".[rl]"': Step(
        "skip", "extras the [dev] install includes"),
    "export MINARI_DATASETS_PATH=": Step("env"),
    "d2r data metaworld --tasks door-open-v3,drawer-open-v3": Step(
        "tiny", "~29 min", RL_DATA, needs="osmesa"),
    "d2r label --data data/rl-offline": Step("run", needs="osmesa"),
    "d2r label --set progress_weight=0 --step-reward raw --data data/rl-offline": Step(
        "run", needs="osmesa"),
    "python examples/offline_rl/heads_labels.py": Step("run", needs="osmesa"),
    "python examples/offline_rl/run.py": Step("tiny", "~40 min", RL_OFFLINE, needs="osmesa"),
    "python examples/offline_rl/report.py": Step("run", needs="osmesa"),
    "python examples/offline_rl/top_episodes.py": Step(
        "tiny", "~20 s", "--tasks drawer-open-v3", needs="osmesa"),
    "d2r serve": Step("serve", "the default model, for the SAC example",
                       "--port {port:50051} --metrics-port {free}",
                       until="python examples/online_sac/run.py"),
    "python examples/online_sac/run.py": Step("tiny", "~75 min", RL_SAC, needs="osmesa"),
    "python examples/online_sac/report.py": Step("run", needs="osmesa"),
    "bash examples/online_sac/grid.sh": Step(
        "skip", "tests/test_online_sac.py runs it with tiny flags against a real server"),
    "python examples/async_vector_env.py": Step("tiny", "~20 s", "--steps 12 --size 128",
                                                needs="osmesa"),
    "d2r data sample": Step("run"),
    "d2r data folder videos/": Step("run"),
    "d2r data hdf5 demos.hdf5": Step("run"),
    "d2r label --data data/mine": Step("run"),
    "d2r score clip.mp4": Step("run"),
    "d2r label --data data/demo --out labels/single": Step("run"),
    "d2r label --data data/demo --out labels/demo --ray local": Step("skip", RAY),
    "cmp labels/single/index.jsonl labels/demo/index.jsonl": Step(
        "skip", "compares the Ray run's output: tests/test_ray_labeling.py checks exactly this"),
    "d2r score": Step("run"),
    "d2r train --data data/mine --out runs/mine --steps": Step("tiny", "~1 min", TRAIN + " 2"),
    "d2r train --data data/mine --out runs/mine": Step("tiny", "~10 min", TRAIN + " 3"),
    "d2r train --init default": Step("tiny", "~9 min", INIT),
    "d2r info": Step("run"),
    "d2r adapt --data data/mine": Step("tiny", "~15 min", "--steps 2 --head-steps 2"),
    "torchrun --nproc-per-node 2": Step(
        "skip", "tests/test_ddp.py runs `torchrun ... -m dream2reward.cli.main train`"),
    "d2r calibrate --model runs/mine/model": Step("run"),
    "d2r calibrate --model runs/mine-ft/model": Step("run"),
    "cp -r \"$(python -c": Step("run"),
    "d2r calibrate --model runs/ten-steps": Step("run"),
    "d2r eval --model runs/mine/model --data data/demo": Step("run"),
    "d2r compare report/ report/": Step("run"),
    "export TOKEN=": Step("env"),
    "openssl req": Step("run"),
    "printf 'max_sessions": Step("run"),
    "d2r serve --host 0.0.0.0": Step("serve", until="curl -s localhost:9464/metrics"),
    "D2R_PORT=6000": Step("serve", "the default model loads in the server above; a free "
                          "metrics port", "--model {tiny} --metrics-port {free}"),
    "docker compose": Step("skip", "needs a Docker daemon; tests/test_deploy.py checks the file"),
    "kubectl apply": Step("skip", "needs a cluster; tests/test_deploy.py validates deploy/k8s/"),
    "grpcurl -plaintext localhost:50051 grpc.health.v1.Health/Check": Step("run"),
    "curl -s localhost:9464/metrics": Step("run"),
    "apt-get install -y nginx-light": Step(
        "skip", "a system package (root, network): .ci/run installs it"),
    "d2r cluster up": Step("serve", "3 default-model replicas: ~1 min to load", CLUSTER,
                           until="d2r bench --target", needs="nginx"),
    "d2r bench --target": Step("tiny", "~30 s", "--concurrency 2 --frames-per-stream 8",
                               needs="nginx"),
    "d2r bench --replicas": Step("skip", "~7 min: tests/test_cluster.py runs it smaller "
                                 "(test_bench_through_the_proxy_with_one_and_two_replicas)"),
    "mkdir -p runs/v2.2 && git archive": Step("run", needs="history"),
    "d2r serve --model runs/v2.2": Step("serve", "v2.2 out of git history", "--port {port:50051} "
                                        "--metrics-port {free}", needs="history"),
    "d2r data metaworld --out data/mw-hard-test": Step("tiny", "~70 min", MW, needs="osmesa"),
    "d2r eval --data data/mw-hard-test": Step("run", needs="osmesa"),
    "d2r compare reports/hard-test": Step("run", needs="osmesa"),
}  # fmt: skip
# (text in a Python block, how its output is compared with the ```text block after it)
PYTHON_CHECKS = (
    ("print(client.info().fps", "exact"),
    ("score_many(frames[:12])", "exact"),
    ("Dream2RewardWrapper(env, client", "shape"),  # Meta-World: a new goal on every reset
    ("SyncVectorEnv([lambda: GridCamera(make_door(), fps)] * 4)", "shape"),
    ("RewardModel.load()", "exact"),
)


def plan_for(cmd: rb.Command) -> Step:
    keys = [k for k in PLAN if cmd.text.startswith(k)]
    assert keys, f"{cmd.where}: no PLAN entry for {cmd.text!r}"
    return PLAN[max(keys, key=len)]


def python_check(block: rb.Block) -> str:
    found = [how for text, how in PYTHON_CHECKS if text in block.text]
    assert len(found) == 1, f"{block.where}: not one entry in PYTHON_CHECKS"
    return found[0]


def shell_commands() -> list[rb.Command]:
    return rb.commands()


def test_readme_outputs_splices_only_the_output_blocks():
    """tests/readme_outputs.py: the README's own outputs splice back to the README unchanged,
    and a new output replaces only the ```text block after its ```python block."""
    from readme_outputs import splice

    text = rb.README.read_text()
    bs = rb.blocks(text)
    printed = [(i, b, bs[i + 1].text) for i, b in enumerate(bs) if b.lang == "python"]
    assert splice(text, bs, printed) == text
    i, b, got = printed[-1]
    new = splice(text, bs, [*printed[:-1], (i, b, got + "one more line\n")])
    start, end = bs[i + 1].span
    assert new == text[:start] + got + "one more line\n" + text[end:]


def test_the_readme_is_short():
    """The README is user documentation a newcomer reads in ten minutes: at most 300 lines
    (details in docs/guide/, the model's history in docs/research/)."""
    lines = (rb.ROOT / "README.md").read_text().count("\n")
    assert lines <= 300, f"README.md has {lines} lines: move details to docs/guide/"


def test_every_block_is_accounted_for():
    from dream2reward.cli.main import build_parser

    texts = {rb.page_name(p): p.read_text() for p in rb.PAGES}
    bs = rb.blocks()
    for i, b in enumerate(bs):
        assert b.lang in ("python", "bash", "text"), f"{b.where}: ```{b.lang}"
        assert texts[b.page][slice(*b.span)] == b.text  # what tests/readme_outputs.py rewrites
        if b.lang == "text":  # a Python example's output, or a transcript
            assert bs[i - 1].lang == "python" or rb.transcript_commands(b), b.line
        if b.lang == "python":  # compared with its output
            assert python_check(b) and bs[i + 1].lang == "text", f"{b.where}"
    cmds = shell_commands()
    used = {max((k for k in PLAN if c.text.startswith(k)), key=len, default="") for c in cmds}
    assert set(PLAN) <= used, f"PLAN entries no README command has: {set(PLAN) - used}"
    parser = build_parser()
    for c in cmds:
        step = plan_for(c)
        assert step.how not in ("skip", "tiny") or step.why, f"{c.where}: why?"
        for seg in rb.segments(c.text):
            argv = rb.d2r_argv(seg)
            if argv is not None:
                err = io.StringIO()
                with contextlib.redirect_stderr(err), contextlib.suppress(SystemExit):
                    parser.parse_args(argv)
                assert not err.getvalue(), f"{c.where}: {seg}\n{err.getvalue()}"
            if rb.words(seg)[:1] == [".venv/bin/pip"]:
                rb.check_pip(seg)
            module = re.search(r"-m (dream2reward[\w.]*)", seg)
            if module:  # python -m dream2reward...: a module that exists
                assert importlib.util.find_spec(module[1]), f"{c.where}: {seg}"


def make_clone(root: Path) -> Path:
    """A directory that reads like a fresh clone: the repository's tracked files linked in."""
    root.mkdir(exist_ok=True)
    git = subprocess.run(["git", "ls-files"], cwd=rb.ROOT, capture_output=True, text=True)
    tops = {p.split("/")[0] for p in git.stdout.split()} if git.returncode == 0 else set()
    skip = {".git", ".venv", "data", "runs", "labels", "report", "reports", "bench"}
    if not tops:  # not a git checkout: everything but what a run makes
        tops = {p.name for p in rb.ROOT.iterdir()} - skip
    for top in sorted(tops):
        (root / top).symlink_to(rb.ROOT / top)
    if (rb.ROOT / ".git").exists():  # a clone has its history (README: v2.2 out of git)
        (root / ".git").symlink_to(rb.ROOT / ".git")
    return root


def has_commit(rev: str) -> bool:
    """A shallow clone may lack the commit a README command reads its files from."""
    got = subprocess.run(
        ["git", "cat-file", "-e", f"{rev}^{{commit}}"], cwd=rb.ROOT, capture_output=True
    )
    return got.returncode == 0


@pytest.fixture(scope="module")
def clone(tmp_path_factory) -> Path:
    return make_clone(tmp_path_factory.mktemp("clone"))


@pytest.mark.skipif(not HAS_OSMESA, reason="needs OSMesa: apt-get install -y libosmesa6")
def test_python_examples(clone, tmp_path):
    pytest.importorskip("metaworld")
    pytest.importorskip("stable_baselines3")
    bs = rb.blocks()
    for i, b, got in python_session(bs, clone, tmp_path):
        why = rb.same_text(got, bs[i + 1].text, floats=python_check(b) == "exact")
        assert why is None, f"{b.where}: {why}"


def twelve_frames_with_a_token(port: int, env: dict) -> None:
    """What the README's metrics transcript was run after: the twelve frames above streamed by a
    client with token=, and one GetModelInfo without it."""
    import numpy as np

    from dream2reward_client import Episode, RewardClient, RewardServerError

    frames = np.load(SAMPLE)["frames"]
    episode = Episode(task="open the door with a revolving joint")
    with (
        RewardClient(f"localhost:{port}", token=env["TOKEN"]) as client,
        client.stream(episode) as s,
    ):
        assert [r.ready for r in s.score_many(frames[:12])] == [False] * 8 + [True] * 4
    with RewardClient(f"localhost:{port}") as anonymous, pytest.raises(RewardServerError) as e:
        anonymous.info()
    assert e.value.code == grpc.StatusCode.UNAUTHENTICATED


def tls_client_sees_the_settings_file(port: int, env: dict) -> None:
    """The README's TLS client line, and serve.yaml's max_sessions in effect."""
    from dream2reward_client import TLS, RewardClient

    pem = (Path(env["PWD"]) / env["D2R_TLS_CERT"]).read_bytes()
    with RewardClient(f"localhost:{port}", tls=TLS(root_certificates=pem)) as client:
        assert client.info().limits["max_sessions"] == 256


def test_shell_walkthrough(clone, tiny_ckpt, tmp_path):
    walk = Walk(plan_for, clone, tiny_ckpt, tmp_path)
    walk.missing = {
        "nginx": not HAS_NGINX,
        "osmesa": not HAS_OSMESA,
        "history": not has_commit("d0f34ba"),
    }
    walk.after_start = {
        "d2r serve --host 0.0.0.0": twelve_frames_with_a_token,
        "D2R_PORT=6000": tls_client_sees_the_settings_file,
    }
    try:
        for cmd in shell_commands():
            walk.step(cmd)
    finally:
        walk.close()
    made = ["labels/mine/index.jsonl", "runs/mine/model", "report/report.md"]
    if HAS_OSMESA:
        made += ["runs/rl-offline/summary.md", "runs/sac/reach-v3-d2r-0/summary.json"]
    for path in made:
        assert (clone / path).exists(), path
    if HAS_OSMESA:  # the RL examples: every method trained and evaluated, the SAC split timed
        rows = (clone / "runs/rl-offline/results.jsonl").read_text().splitlines()
        methods = {json.loads(r)["method"] for r in rows}
        assert methods == set(OFFLINE_METHODS)
        sac = json.loads((clone / "runs/sac/reach-v3-d2r-0/summary.json").read_text())
        assert sac["env_steps"] == 48 and 0 < sac["share_reward"] < 1


@pytest.mark.slow
def test_ray_transcript(tmp_path, tiny_ckpt):
    """The Ray labelling transcript, run as written (the walkthrough leaves it to
    tests/test_ray_labeling.py: Ray's start-up costs about a minute here)."""
    pytest.importorskip("ray")
    ray = ("d2r data sample data/demo", "d2r label --data data/demo", "cmp labels/")
    walk = Walk(lambda c: Step("run"), make_clone(tmp_path / "clone"), tiny_ckpt, tmp_path)
    walk.env["RAY_USAGE_STATS_ENABLED"] = "0"
    walk.in_process = False  # Ray's driver in its own process, as a user runs it
    ran = [walk.step(c) or c for c in shell_commands() if c.text.startswith(ray)]
    assert sum(c.output is not None for c in ran) == 4  # the transcript's four commands
