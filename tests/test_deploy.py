"""Deployment files stay in step with the README and the code."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import yaml

from conftest import running_server

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands() -> list[str]:
    blocks = re.findall(r"```bash\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    return [line for b in blocks for line in b.splitlines() if line.startswith("python3 -m venv")]


def test_readme_has_the_two_commands_and_ci_runs_the_test_one():
    serve, test = _readme_commands()[:2]
    assert serve.endswith("d2r serve") and test.endswith("pytest")
    assert test in (ROOT / ".ci" / "run").read_text()


def test_dockerfile_installs_like_the_readme():
    docker = (ROOT / "Dockerfile").read_text()
    serve = _readme_commands()[0]
    install = re.search(r"pip install -q -c (\S+) (.*?) &&", serve)
    assert install, serve
    docker_install = re.search(r"pip install -q -c \$\{CONSTRAINTS\} (.*?) \\", docker)
    assert docker_install and docker_install.group(1).strip() == install.group(2).strip()
    assert "ARG CONSTRAINTS=constraints.txt" in docker and "USER d2r" in docker
    assert 'CMD ["serve"]' in docker and "dream2reward.serving.healthcheck" in docker


def test_healthcheck_module_against_a_server(tiny_model):
    with running_server(tiny_model) as srv:
        ok = subprocess.run(
            [
                sys.executable,
                "-m",
                "dream2reward.serving.healthcheck",
                "--target",
                f"localhost:{srv.port}",
            ],
            capture_output=True,
            text=True,
        )
        assert ok.returncode == 0 and "SERVING" in ok.stdout
    down = subprocess.run(
        [
            sys.executable,
            "-m",
            "dream2reward.serving.healthcheck",
            "--target",
            "localhost:1",
            "--timeout",
            "1",
        ],
        capture_output=True,
        text=True,
    )
    assert down.returncode == 1


def test_manifests_parse_and_route_on_the_session_header():
    docs = [
        d
        for p in (ROOT / "deploy" / "k8s").glob("*.yaml")
        for d in yaml.safe_load_all(p.read_text())
        if d
    ]
    kinds = {d["kind"] for d in docs}
    assert {
        "Deployment",
        "Service",
        "HorizontalPodAutoscaler",
        "PodDisruptionBudget",
        "ConfigMap",
    } <= kinds
    hpa = next(d for d in docs if d["kind"] == "HorizontalPodAutoscaler")
    assert hpa["spec"]["metrics"][0]["pods"]["metric"]["name"] == "d2r_frames_per_second"
    envoy = next(d for d in docs if d["kind"] == "ConfigMap" and "envoy.yaml" in d["data"])
    cfg = yaml.safe_load(envoy["data"]["envoy.yaml"])
    cluster = cfg["static_resources"]["clusters"][0]
    assert cluster["lb_policy"] == "RING_HASH"
    route = cfg["static_resources"]["listeners"][0]["filter_chains"][0]["filters"][0][
        "typed_config"
    ]["route_config"]["virtual_hosts"][0]["routes"][0]["route"]
    assert route["hash_policy"][0]["header"]["header_name"] == "x-session-id"
    compose = yaml.safe_load((ROOT / "deploy" / "compose.yaml").read_text())
    assert {"d2r", "prometheus", "grafana"} <= set(compose["services"])


def test_generated_proto_code_is_fresh():
    out = subprocess.run(
        [sys.executable, str(ROOT / "proto" / "generate.py"), "--check"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout + out.stderr
