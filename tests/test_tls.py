"""TLS and mutual TLS with certificates made for the test (cryptography)."""

from __future__ import annotations

import datetime
import os
import subprocess
import sys

import grpc
import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from conftest import moving_square, running_server
from dream2reward_client import TLS, Episode, Retry, RewardClient, RewardServerError


def _cert(name, issuer=None, issuer_key=None, ca=False):
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    now = datetime.datetime.now(datetime.timezone.utc)
    b = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(issuer.subject if issuer else subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=1))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
    )
    if not ca:
        b = b.add_extension(
            x509.SubjectAlternativeName([x509.DNSName("localhost")]), critical=False
        )
    cert = b.sign(issuer_key or key, hashes.SHA256())
    pem = cert.public_bytes(serialization.Encoding.PEM)
    kpem = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    return cert, key, pem, kpem


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    ca, ca_key, ca_pem, _ = _cert("d2r test CA", ca=True)
    _, _, srv_pem, srv_key = _cert("localhost", ca, ca_key)
    _, _, cli_pem, cli_key = _cert("worker-1", ca, ca_key)
    for name, data in [("ca.pem", ca_pem), ("server.pem", srv_pem), ("server.key", srv_key)]:
        (d / name).write_bytes(data)
    return {"dir": d, "ca": ca_pem, "client": (cli_pem, cli_key)}


def test_tls(tiny_model, pki):
    d = pki["dir"]
    with running_server(tiny_model, tls_cert=d / "server.pem", tls_key=d / "server.key") as srv:
        c = RewardClient(f"localhost:{srv.port}", tls=TLS(root_certificates=pki["ca"]))
        with c.stream(Episode(task="push")) as s:
            assert s.score(moving_square(1)[0]).index == 0
        plain = RewardClient(f"localhost:{srv.port}", timeout_s=3, retry=Retry(attempts=1))
        with pytest.raises(RewardServerError) as e:
            plain.info()
        assert e.value.code == grpc.StatusCode.UNAVAILABLE


def test_mutual_tls(tiny_model, pki):
    d = pki["dir"]
    with running_server(
        tiny_model, tls_cert=d / "server.pem", tls_key=d / "server.key", tls_client_ca=d / "ca.pem"
    ) as srv:
        cert, key = pki["client"]
        ok = RewardClient(
            f"localhost:{srv.port}",
            tls=TLS(root_certificates=pki["ca"], certificate_chain=cert, private_key=key),
        )
        assert ok.info().horizon == 2
        anon = RewardClient(  # no retries: the handshake failure is UNAVAILABLE, as a restart
            f"localhost:{srv.port}",
            tls=TLS(root_certificates=pki["ca"]),
            timeout_s=3,
            retry=Retry(attempts=1),
        )
        with pytest.raises(RewardServerError) as e:
            anon.info()
        assert e.value.code == grpc.StatusCode.UNAVAILABLE


def _healthcheck(env: dict, port: int) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dream2reward.serving.healthcheck", "--target", f"localhost:{port}"],
        capture_output=True,
        text=True,
        env={**os.environ, **env},
        timeout=120,
    )


def test_the_container_healthcheck_follows_tls(tiny_model, pki):
    """The Docker HEALTHCHECK command reads the server's D2R_TLS_* settings."""
    d = pki["dir"]
    tls = {"D2R_TLS_CERT": str(d / "server.pem"), "D2R_TLS_KEY": str(d / "server.key")}
    with running_server(
        tiny_model, tls_cert=d / "server.pem", tls_key=d / "server.key", tls_client_ca=d / "ca.pem"
    ) as srv:
        assert _healthcheck({}, srv.port).returncode == 1  # plaintext against TLS: unhealthy
        ok = _healthcheck(
            {
                **tls,
                "D2R_TLS_CLIENT_CA": str(d / "ca.pem"),
                "D2R_HEALTHCHECK_CA": str(d / "ca.pem"),
            },
            srv.port,
        )
        assert ok.returncode == 0 and "SERVING" in ok.stdout, ok.stderr


def test_a_wrong_address_or_a_tls_mismatch_fails_fast_and_says_why(tiny_model, pki):
    """Until a client has reached its server, a connection failure is raised with its cause
    and what to do: at once where retrying cannot help (TLS against plaintext, an untrusted
    certificate), after Retry.connect_budget_s otherwise; never after the 60 s budget."""
    import asyncio
    import time

    from conftest import free_port
    from dream2reward_client import AsyncRewardClient

    d = pki["dir"]
    quick = Retry(connect_budget_s=1)
    with (
        running_server(tiny_model, tls_cert=d / "server.pem", tls_key=d / "server.key") as tls,
        running_server(tiny_model) as plain,
    ):
        # 127.0.0.1, not localhost: gRPC reports only the last address it tried, and an IPv6
        # "refused" beside the IPv4 server's answer would hide the cause being tested
        tls_at, plain_at = f"127.0.0.1:{tls.port}", f"127.0.0.1:{plain.port}"
        cases = [  # (client, what the message says, seconds it may take)
            (RewardClient(tls_at, retry=quick), "probably expects TLS", 6),
            (
                RewardClient(plain_at, tls=TLS(root_certificates=pki["ca"])),
                "does not speak TLS",
                4,
            ),
            (RewardClient(tls_at, tls=TLS()), "certificate is not trusted", 4),
            (RewardClient(f"127.0.0.1:{free_port()}", retry=quick), "nothing listens there", 6),
            # the defaults: a wrong port is told after Retry.connect_budget_s = 5 s and one more
            # try (the last backoff step is cut to the budget), not after 60 s
            (RewardClient(f"127.0.0.1:{free_port()}"), "nothing listens there", 7.5),
        ]
        for client, says, within in cases:
            t0 = time.monotonic()
            with pytest.raises(RewardServerError) as e:
                client.info()
            assert e.value.code == grpc.StatusCode.UNAVAILABLE
            assert says in e.value.message and client.target in e.value.message
            assert time.monotonic() - t0 < within, (says, time.monotonic() - t0)
        # opening a stream says the same, sync and async
        lost = f"localhost:{free_port()}"
        with (
            pytest.raises(RewardServerError) as e,
            RewardClient(lost, retry=quick).stream(Episode(task="push")),
        ):
            pass
        assert "nothing listens there" in e.value.message

        async def open_async() -> None:
            async with AsyncRewardClient(lost, retry=quick) as c, c.stream(Episode(task="push")):
                pass

        with pytest.raises(RewardServerError) as e:
            asyncio.run(open_async())
        assert "nothing listens there" in e.value.message
        # a reached server keeps the whole budget: the right client still works
        ok = RewardClient(f"localhost:{tls.port}", tls=TLS(root_certificates=pki["ca"]))
        assert ok.info().fps > 0 and ok._contact.reached
