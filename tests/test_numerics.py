"""numpy's BLAS kernel is pinned, so that a seed and a commit give the same run on any x86-64 host
(auv_sil.numerics: OpenBLAS's kernels sum in different orders, and learning amplifies the bits)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

from auv_sil import numerics
from conftest import AVX2_HOST

CORE_OF_A_FRESH_PROCESS = ("import learner.dqn, vehicle_sim, autopilot_bridge, ground_station\n"
                           "from auv_sil.numerics import blas_core\nprint(blas_core())")


def core_in_a_fresh_process(**env: str) -> str:
    environ = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"} | env
    done = subprocess.run([sys.executable, "-c", CORE_OF_A_FRESH_PROCESS], env=environ,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout.strip()


@pytest.mark.skipif(not AVX2_HOST, reason="the pin applies to x86-64 hosts with AVX2 and FMA")
def test_a_process_of_the_stack_runs_numpy_on_the_pinned_kernel():
    assert core_in_a_fresh_process() == numerics.PINNED_CORE


@pytest.mark.skipif(platform.machine() != "x86_64", reason="OpenBLAS's x86 kernel names")
def test_a_kernel_the_user_sets_wins_over_the_pin():
    assert core_in_a_fresh_process(OPENBLAS_CORETYPE="Sandybridge") == "Sandybridge"


@pytest.mark.parametrize("flags,pinned", [("fpu sse2 avx avx2 fma bmi2", "Haswell"),
                                          ("fpu sse2 avx avx2 fma avx512f avx512bw", "Haswell"),
                                          ("fpu sse2 avx", None)])
def test_the_pin_needs_avx2_and_fma(tmp_path, monkeypatch, flags, pinned):
    monkeypatch.setattr(platform, "machine", lambda: "x86_64")
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text(f"processor\t: 0\nflags\t\t: {flags}\n")
    environ: dict[str, str] = {}
    numerics.pin(environ, str(cpuinfo))
    assert environ.get("OPENBLAS_CORETYPE") == pinned


def test_the_pin_leaves_other_architectures_alone(tmp_path, monkeypatch):
    monkeypatch.setattr(platform, "machine", lambda: "aarch64")
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("flags\t\t: avx2 fma\n")
    environ: dict[str, str] = {}
    numerics.pin(environ, str(cpuinfo))
    assert environ == {}
