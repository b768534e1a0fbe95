"""What machine a figure came from: the CPU's model and the SIMD features that change
floating-point results. Recorded by datasets (`data.provenance`) and `d2r bench`, because
renders and timings differ between machines."""

from __future__ import annotations

import platform
from pathlib import Path

import numpy as np

# CPU features whose presence changes floating-point results (numpy's SIMD dispatch).
SIMD = ("SSE42", "AVX", "FMA3", "AVX2", "AVX512F", "AVX512_SKX", "NEON", "ASIMD", "SVE")


def simd_features() -> list[str]:
    """The features of SIMD that numpy found on this CPU ([] if numpy does not say)."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as found
    except ImportError:  # numpy < 2
        found = getattr(np.core._multiarray_umath, "__cpu_features__", {})
    return [f for f in SIMD if found.get(f)]


def cpu_model() -> str:
    """The CPU's model name (Linux: /proc/cpuinfo), else what `platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()
