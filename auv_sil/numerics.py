"""One BLAS kernel on every x86-64 host, so that a seed and a commit give the same run anywhere.

numpy's OpenBLAS picks its matrix kernels by the CPU it finds (Haswell's on AVX2, SkylakeX's on
AVX-512, ...), and the kernels add up a dot product in different orders. The last bits of the
DQN's matrix products then differ, and a learning run, which amplifies them over thousands of
updates, parts from the same run on another host (docs/results, "Runs that did not repeat on
another host": line DQNE seed 0's first evaluation is 2.1987 m with the Haswell kernel, 1.6917 m
with Sandybridge's). OpenBLAS reads OPENBLAS_CORETYPE once, when numpy loads it, so `pin` runs
before anything of the stack imports numpy: on the first import of `auv_sil`, which every
package of the stack imports first. A value the user set wins.
"""

from __future__ import annotations

import ctypes
import os
import platform

PINNED_CORE = "Haswell"
"""OpenBLAS's AVX2 + FMA kernels (x86-64-v3): every host with AVX2 and FMA runs them."""

_CORENAME_FUNCTIONS = ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename",
                       "openblas_get_corename64_", "openblas_get_corename")


def cpu_flags(cpuinfo: str = "/proc/cpuinfo") -> set[str]:
    """The first CPU's feature flags (empty where /proc/cpuinfo is not there)."""
    try:
        with open(cpuinfo, encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.partition(":")[2].split())
    except OSError:
        pass
    return set()


def pinnable(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """Whether this host runs PINNED_CORE: x86-64 with AVX2 and FMA."""
    return platform.machine() == "x86_64" and {"avx2", "fma"} <= cpu_flags(cpuinfo)


def pin(environ: dict[str, str] | os._Environ = os.environ, cpuinfo: str = "/proc/cpuinfo") -> None:
    """Set OPENBLAS_CORETYPE to PINNED_CORE on a host that runs it, unless already set."""
    if "OPENBLAS_CORETYPE" not in environ and pinnable(cpuinfo):
        environ["OPENBLAS_CORETYPE"] = PINNED_CORE


def blas_core() -> str | None:
    """The kernel numpy's OpenBLAS runs in this process (None where it cannot be asked)."""
    import numpy  # noqa: F401  (loads OpenBLAS, if this process has not yet)

    try:
        with open("/proc/self/maps", encoding="ascii", errors="replace") as f:
            paths = {line.split()[-1] for line in f if "openblas" in line.lower()}
    except OSError:
        return None
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _CORENAME_FUNCTIONS:
            function = getattr(lib, name, None)
            if function is not None:
                function.restype = ctypes.c_char_p
                return function().decode("ascii", "replace")
    return None
