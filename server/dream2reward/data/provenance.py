"""Where a dataset was made: one JSON line per `d2r data` run, in DIR/provenance.jsonl.

Rendering is deterministic for one software stack on one machine (the same seed gives the same
frames and flags), but not promised across machines: in Session 21 the four dev sets,
re-rendered from their recipes on another machine (AVX2; the earlier one's CPU and versions
were not recorded), differed in the success flag of 2 of 600 episodes (MODEL_CARD, "Reading the
numbers honestly"). So a dataset records the recipe and the stack that made it, and `d2r eval`
copies the record into its metrics, next to the figures it explains. The line is metadata
only: the episodes' index and its digest do not include it.
"""

from __future__ import annotations

import json
import platform
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

import numpy as np

PROVENANCE = "provenance.jsonl"
# The packages whose versions can change a rendered frame or an env's success flag.
PACKAGES = ("dream2reward", "metaworld", "mujoco", "gymnasium", "numpy")
# CPU features whose presence changes floating-point results (numpy's SIMD dispatch).
SIMD = ("SSE42", "AVX", "FMA3", "AVX2", "AVX512F", "AVX512_SKX", "NEON", "ASIMD", "SVE")


def simd_features() -> list[str]:
    """The features of SIMD that numpy found on this CPU ([] if numpy does not say)."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as found
    except ImportError:  # numpy < 2
        found = getattr(np.core._multiarray_umath, "__cpu_features__", {})
    return [f for f in SIMD if found.get(f)]


def stack() -> dict:
    """Versions of PACKAGES (None if not installed), Python, and the machine."""
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {
        "versions": versions,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "system": platform.system(),
        "simd": simd_features(),
    }


def record(root: str | Path, recipe: dict) -> dict:
    """Append this run's line (UTC time, `recipe`, `stack()`) to root/provenance.jsonl."""
    line = {"created": datetime.now(UTC).isoformat(timespec="seconds"), "recipe": recipe}
    line |= stack()
    with (Path(root) / PROVENANCE).open("a") as f:
        f.write(json.dumps(line, sort_keys=True, default=str) + "\n")
    return line


def read(root: str | Path) -> list[dict]:
    """Every run's line, oldest first ([] for a dataset made before provenance was kept)."""
    path = Path(root) / PROVENANCE
    if not path.is_file():
        return []
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
