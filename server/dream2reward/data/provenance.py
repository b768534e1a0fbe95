"""Where a dataset was made: one JSON line per `d2r data` run that wrote episodes, in
DIR/provenance.jsonl: a Meta-World render records the simulator's stack, an import of recorded
files (`folder`, `hdf5`) its source and the decoders' versions.

Rendering is deterministic for one software stack on one machine (the same seed gives the same
frames and flags), but not promised across machines: in Session 21 the four dev sets,
re-rendered from their recipes on another machine (AVX2; the earlier one's CPU and versions
were not recorded), differed in the success flags of at least 2 of 600 episodes (MODEL_CARD,
"Reading the numbers honestly"). So a dataset records the recipe and the stack that made it,
and `d2r eval` copies the record into its metrics and report, next to the figures it explains.
The line is metadata only: the episodes' index and its digest do not include it.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

from dream2reward.foundations.errors import DataError
from dream2reward.foundations.machine import cpu_model, simd_features

PROVENANCE = "provenance.jsonl"
# The packages whose versions can change a rendered frame or an env's success flag.
PACKAGES = ("dream2reward", "metaworld", "mujoco", "gymnasium", "numpy", "PyOpenGL")
# ... and an imported frame: the video and HDF5 decoders.
IMPORT_PACKAGES = ("dream2reward", "numpy", "opencv-python-headless", "h5py")
# The OpenGL backend a render uses unless the environment names one (data.metaworld's workers).
GL_DEFAULTS = {"MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}
# What the OpenGL driver says of itself, asked in a child process (a context in this one would
# outlive the renders and its teardown at exit is noisy); os._exit skips that teardown, so the
# child runs unbuffered (-u) or its lines would be lost in a pipe.
_GL_PROBE = (
    "import os, mujoco; c = mujoco.GLContext(1, 1); c.make_current(); from OpenGL import GL; "
    "print(GL.glGetString(GL.GL_VERSION).decode()); "
    "print(GL.glGetString(GL.GL_RENDERER).decode()); c.free(); os._exit(0)"
)


def gl_env() -> dict[str, str]:
    """The backend variables a render runs with: the environment's, else GL_DEFAULTS."""
    return {k: os.environ.get(k, v) for k, v in GL_DEFAULTS.items()}


def gl_driver(timeout_s: float = 30.0) -> dict | None:
    """The OpenGL version and renderer MuJoCo's backend (MUJOCO_GL) gets, e.g. "4.5
    (Compatibility Profile) Mesa 22.3.6" and "llvmpipe (LLVM 15.0.6, 256 bits)": the Mesa
    release and the vector width llvmpipe rasterises at, which can change a frame's pixels.
    None when no context can be made (no driver, or no mujoco)."""
    try:
        out = subprocess.run(
            [sys.executable, "-u", "-c", _GL_PROBE],
            capture_output=True,
            text=True,
            env=os.environ | gl_env(),
            timeout=timeout_s,
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    lines = out.stdout.splitlines()
    if out.returncode != 0 or len(lines) < 2:
        return None
    return {"version": lines[-2], "renderer": lines[-1]}


def stack(render: bool = True) -> dict:
    """Versions of PACKAGES for a render, else IMPORT_PACKAGES (None if not installed), Python
    and the machine; for a render also numpy's SIMD features and the OpenGL backend and driver."""
    versions = {}
    for name in PACKAGES if render else IMPORT_PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    machine = {
        "versions": versions,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpu": cpu_model(),
        "system": platform.system(),
    }
    if not render:
        return machine
    return machine | {
        "simd": simd_features(),
        "gl": gl_env()["MUJOCO_GL"],
        "gl_driver": gl_driver(),
    }


def record(root: str | Path, recipe: dict, episodes: int, render: bool = True) -> dict:
    """Append this run's line (UTC time, `recipe`, episodes written, and `stack()` of a render
    or of an import) to root/provenance.jsonl."""
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    line = {"created": now, "recipe": recipe, "episodes": episodes} | stack(render)
    with (Path(root) / PROVENANCE).open("a") as f:
        f.write(json.dumps(line, sort_keys=True, default=str) + "\n")
    return line


def read(root: str | Path) -> list[dict]:
    """Every run's line, oldest first ([] for a dataset made before provenance was kept)."""
    path = Path(root) / PROVENANCE
    if not path.is_file():
        return []
    runs = []
    for n, text in enumerate(path.read_text().splitlines(), 1):
        if text.strip():
            try:
                runs.append(json.loads(text))
            except json.JSONDecodeError as e:
                raise DataError(
                    path, f"line {n} is not JSON ({e.msg}); restore it or delete the file"
                ) from None
    return runs
