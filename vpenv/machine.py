"""The facts about this machine that a result's numbers depend on.

Float rounding differs between CPUs: numpy, OpenBLAS and torch pick their kernels by instruction
set, and torch's int8 kernels add in saturating 16-bit sums on x86 CPUs without VNNI. So a seed
gives the same episodes on one machine, and the same distributions, but not the same episodes,
on another (docs/reproducibility.md). Results and benchmark figures record these facts, so that
two of them are compared only where their numerics match (:func:`numerics_key`).
"""

from __future__ import annotations

import os
import platform
import sys
from functools import lru_cache
from importlib import metadata

#: /proc/cpuinfo flags that decide how int8 sums are formed (32-bit adds, no 16-bit clipping).
INT8_DOT_FLAGS = ("avx512_vnni", "avx_vnni", "amx_int8")


def _cpu_info() -> tuple[str, frozenset[str]]:
    """The CPU's model name and flags from ``/proc/cpuinfo`` (Linux), else ``platform``'s name."""
    name, flags = "", frozenset[str]()
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key == "model name" and not name:
                    name = value.strip()
                elif key == "flags" and not flags:
                    flags = frozenset(value.split())
                if name and flags:
                    break
    except OSError:
        pass
    return name or platform.processor() or platform.machine(), flags


def _numpy_simd() -> list[str]:
    """The SIMD extensions numpy dispatches to here (its runtime CPU features that are on)."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__  # type: ignore[no-redef]
    return sorted(name for name, on in __cpu_features__.items() if on)


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


@lru_cache(maxsize=1)
def machine_facts() -> dict:
    """This machine's CPU, the kernels numpy and torch dispatch to, and the numerical packages'
    versions, as a JSON-ready dict (read once per process)."""
    import torch

    name, flags = _cpu_info()
    simd = _numpy_simd()
    return {
        "cpu": name,
        "arch": platform.machine(),
        "cpus": os.cpu_count(),
        "numpy_simd": simd,
        "avx512": "AVX512F" in simd,
        "int8_dot_product": sorted(flag for flag in INT8_DOT_FLAGS if flag in flags),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "python": platform.python_version(),
        "packages": {p: _version(p) for p in ("numpy", "scipy", "torch", "pybullet", "trimesh")},
        "os": sys.platform,
    }


def numerics_key(facts: dict) -> tuple:
    """What must match for two machines to round alike: architecture, the kernels numpy and
    torch dispatch to, and the numerical packages' versions (the CPU's name and count may differ).
    Necessary, not sufficient: the C library's maths functions, for one, are not in it."""
    return (
        facts.get("arch"),
        tuple(facts.get("numpy_simd") or ()),
        facts.get("torch_cpu_capability"),
        tuple(sorted((facts.get("packages") or {}).items())),
    )


def machine_summary(facts: dict | None = None) -> str:
    """One line for a benchmark's printout: CPU, CPU count, SIMD class and int8 dot product."""
    f = machine_facts() if facts is None else facts
    simd = "AVX-512" if f["avx512"] else ("AVX2" if "AVX2" in f["numpy_simd"] else f["arch"])
    int8 = "+".join(f["int8_dot_product"]) or "no VNNI"
    return f"{f['cpu']}, {f['cpus']} CPUs, {simd}, int8 {int8}, torch {f['torch_cpu_capability']}"
