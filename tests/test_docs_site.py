"""The documentation site builds with warnings as errors, and its home page, rendered in a real
headless Chromium, shows the README's quickstart."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    pytest.importorskip("mkdocs", reason="the [dev] install has mkdocs-material")
    out = tmp_path_factory.mktemp("site")
    got = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={"NO_MKDOCS_2_WARNING": "1", "PATH": "/usr/bin:/bin"},
        timeout=300,
    )
    assert got.returncode == 0, got.stdout[-3000:] + got.stderr[-3000:]
    return out


def test_the_site_has_every_page_and_the_api_reference(site):
    for page in ("index.html", "guide/rl/index.html", "guide/labelling/index.html",
                 "guide/operations/index.html", "model-card/index.html", "changelog/index.html",
                 "reference/proto/index.html"):  # fmt: skip
        assert (site / page).is_file(), page
    client = (site / "reference/client/index.html").read_text()
    assert "score_many" in client and "AsyncRewardClient" in client  # from the docstrings
    assert "RewardService" in (site / "reference/proto/index.html").read_text()
    home = (site / "index.html").read_text()
    assert 'href="guide/rl/"' in home  # the README's links point at the site's pages


@pytest.mark.skipif(CHROMIUM is None, reason="needs Chromium: apt-get install -y chromium")
def test_the_home_page_shows_the_quickstart_in_chromium(site, tmp_path):
    dom = subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", f"--user-data-dir={tmp_path}",
         "--virtual-time-budget=5000", "--dump-dom", (site / "index.html").as_uri()],
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout  # fmt: skip
    assert 'id="quickstart"' in dom
    assert "RewardClient" in dom and "score_many" in dom
    assert "Reading the reward" in dom
