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


def _k8s_docs() -> list[dict]:
    return [
        d
        for p in sorted((ROOT / "deploy" / "k8s").glob("*.yaml"))
        for d in yaml.safe_load_all(p.read_text())
        if d
    ]


def test_k8s_manifests_validate_against_the_kubernetes_schema():
    """kubernetes-validate (pinned schemas, strict: unknown fields are errors)."""
    files = sorted(str(p) for p in (ROOT / "deploy" / "k8s").glob("*.yaml"))
    tool = str(Path(sys.executable).parent / "kubernetes-validate")
    out = subprocess.run(
        [tool, "-k", "1.31", "--strict", *files],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.count("passed") == sum(1 for _ in _k8s_docs())


def test_k8s_proxy_local_proxy_and_image_agree_on_ports_probes_and_hashing():
    """deploy/k8s (Envoy, the pods, their probes), deploy/nginx (the local proxy of `d2r
    cluster up`) and the Dockerfile name the same gRPC and metrics ports, the same hashing
    header (the one the client sends), consistent hashing, and no timeout on a stream."""
    from dream2reward.cluster.nginx import NGINX_VAR
    from dream2reward_client.session import SESSION_HEADER

    docs = _k8s_docs()
    kinds = {d["kind"] for d in docs}
    assert {"Deployment", "Service", "HorizontalPodAutoscaler", "PodDisruptionBudget"} <= kinds
    hpa = next(d for d in docs if d["kind"] == "HorizontalPodAutoscaler")
    assert hpa["spec"]["metrics"][0]["pods"]["metric"]["name"] == "d2r_frames_per_second"
    pod = next(
        d for d in docs if d["kind"] == "Deployment" and d["metadata"]["name"] == "dream2reward"
    )
    ctr = pod["spec"]["template"]["spec"]["containers"][0]
    env = {e["name"]: e.get("value") for e in ctr["env"]}
    ports = {p["name"]: p["containerPort"] for p in ctr["ports"]}
    grpc_port, metrics_port = int(env["D2R_PORT"]), int(env["D2R_METRICS_PORT"])
    assert ports == {"grpc": grpc_port, "metrics": metrics_port}
    assert ctr["readinessProbe"]["grpc"]["port"] == grpc_port  # gRPC health, like Envoy's
    assert ctr["livenessProbe"]["grpc"]["port"] == grpc_port
    annotations = pod["spec"]["template"]["metadata"]["annotations"]
    assert int(annotations["prometheus.io/port"]) == metrics_port

    envoy = next(d for d in docs if d["kind"] == "ConfigMap" and "envoy.yaml" in d.get("data", {}))
    cfg = yaml.safe_load(envoy["data"]["envoy.yaml"])
    cluster = cfg["static_resources"]["clusters"][0]
    assert (
        cluster["lb_policy"] == "RING_HASH" and "grpc_health_check" in cluster["health_checks"][0]
    )
    upstream = cluster["load_assignment"]["endpoints"][0]["lb_endpoints"][0]["endpoint"]
    assert upstream["address"]["socket_address"]["port_value"] == grpc_port
    hcm = cfg["static_resources"]["listeners"][0]["filter_chains"][0]["filters"][0]["typed_config"]
    route = hcm["route_config"]["virtual_hosts"][0]["routes"][0]["route"]
    assert route["hash_policy"][0]["header"]["header_name"] == SESSION_HEADER
    assert route["timeout"] == "0s" and hcm["stream_idle_timeout"] == "0s"

    nginx = (ROOT / "deploy" / "nginx" / "nginx.conf").read_text()
    fresh = subprocess.run([sys.executable, "-m", "dream2reward.cluster.nginx", "--check"])
    assert fresh.returncode == 0  # deploy/nginx is what `d2r cluster up` runs
    assert f"hash {NGINX_VAR} consistent;" in nginx and NGINX_VAR == "$http_x_session_id"
    assert re.search(r"listen 127\.0\.0\.1:(\d+) http2;", nginx).group(1) == str(grpc_port)
    for t in ("client_body_timeout", "grpc_read_timeout", "grpc_send_timeout"):
        assert re.search(rf"{t} 1h;", nginx), t  # a reward stream is not cut by the proxy
    assert "client_max_body_size 0;" in nginx  # nor by its size

    docker = (ROOT / "Dockerfile").read_text()
    assert f"D2R_PORT={grpc_port}" in docker and f"D2R_METRICS_PORT={metrics_port}" in docker
    assert re.search(rf"EXPOSE {grpc_port} {metrics_port}", docker)
    compose = yaml.safe_load((ROOT / "deploy" / "compose.yaml").read_text())
    assert {"d2r", "prometheus", "grafana"} <= set(compose["services"])
    d2r = compose["services"]["d2r"]
    assert d2r["environment"]["D2R_METRICS_PORT"] == str(metrics_port)
    assert f"{metrics_port}:{metrics_port}" in d2r["ports"]
    prom = yaml.safe_load((ROOT / "deploy" / "prometheus" / "prometheus.yml").read_text())
    scrape = prom["scrape_configs"][0]["static_configs"][0]["targets"]
    assert scrape == [f"d2r:{metrics_port}"]


def test_the_metrics_port_is_the_settings_default_and_not_prometheus_own():
    """One default (ServerSettings) that every deploy file repeats, off 9090, where the
    Prometheus of deploy/compose.yaml (and most others) listens."""
    from dream2reward.serving.settings import ServerSettings

    default = ServerSettings.model_fields["metrics_port"].default
    assert default != 9090
    pod = next(d for d in _k8s_docs() if d["metadata"]["name"] == "dream2reward")
    env = {
        e["name"]: e.get("value") for e in pod["spec"]["template"]["spec"]["containers"][0]["env"]
    }
    assert int(env["D2R_METRICS_PORT"]) == default
    for path in ("Dockerfile", "server/dream2reward/cli/serve.py"):
        text = (ROOT / path).read_text()
        assert "9090" not in text and str(default) in text, path
    assert f"localhost:{default}/metrics" in (ROOT / "README.md").read_text()  # the operator recipe


def test_compose_starts_prometheus_and_grafana_once_the_server_is_healthy():
    """compose waits on the image's HEALTHCHECK (gRPC health SERVING) before the rest."""
    compose = yaml.safe_load((ROOT / "deploy" / "compose.yaml").read_text())["services"]
    assert "healthcheck" not in compose["d2r"]  # the Dockerfile's, one definition
    assert "HEALTHCHECK" in (ROOT / "Dockerfile").read_text()
    for name in ("prometheus", "grafana"):
        assert compose[name]["depends_on"]["d2r"] == {"condition": "service_healthy"}, name


def test_generated_proto_code_is_fresh():
    out = subprocess.run(
        [sys.executable, str(ROOT / "proto" / "generate.py"), "--check"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout + out.stderr
