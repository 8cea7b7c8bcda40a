"""The same floating-point kernels on every x86-64 machine, so that a number computed here is the same, bit
for bit, as on the machine that recorded it: process replay (`replay --check`) compares with 0 tolerance
against recordings made elsewhere (the committed corpus in tests/data/replay among them).

Two libraries pick their kernels by CPU when they load, and on an AVX-512 CPU both round differently, in
the last bit, from the same code on an AVX2 CPU; the EKF's estimate, then every command after it, then
differs from the recording:
- numpy's OpenBLAS (DYNAMIC_ARCH) takes its SkylakeX kernels for the EKF's small covariance products:
  OPENBLAS_CORETYPE=Haswell keeps the AVX2 ones, which run on every x86-64 CPU with AVX2 and FMA;
- numpy's own SIMD loops (sin, cos, arctan2, ... in the planner and tracker) take their AVX-512 targets:
  NPY_DISABLE_CPU_FEATURES switches those targets off, leaving the AVX2 (X86_V3) ones.
The arrays here are small (the EKF's states, plans of a few hundred points), where a wider vector
unit gains little; the speed cost was not measured separately. Both are read when the library loads, so they
must be set before numpy is imported: parkpilot/__init__.py calls `pin_cpu_kernels` first thing; spawned
workers inherit them, and workers that are not this process's children (Ray) get them through
workers.worker_env. A value the user set is kept. torch is left alone (its kernels decide training speed),
so a replay of a policy's drive on another CPU can differ in the last bits.
"""
from __future__ import annotations

import os
import platform

AVX2 = {"avx2", "fma"}
AVX512 = {"avx512f"}
PINS = (("OPENBLAS_CORETYPE", "Haswell", AVX2),
        ("NPY_DISABLE_CPU_FEATURES", "X86_V4 AVX512_ICL AVX512_SPR", AVX512))   # numpy 2.4's AVX-512 targets
VARIABLES = tuple(name for name, _, _ in PINS)


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.partition(":")[2].split())
    except OSError:
        pass
    return set()


def pins(flags: set[str] | None = None, machine: str | None = None) -> dict[str, str]:
    """The variables to set on a machine with these CPU flags (default: this one's): none off x86-64, each
    pin only where the CPU has what it pins against (AVX-512) or keeps (AVX2)."""
    if (machine or platform.machine()).lower() not in ("x86_64", "amd64"):
        return {}
    flags = _cpu_flags() if flags is None else flags
    return {name: value for name, value, needs in PINS if needs <= flags}


def pin_cpu_kernels() -> None:
    for name, value in pins().items():
        os.environ.setdefault(name, value)
