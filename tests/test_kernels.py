"""One seed, one stream, whatever SIMD kernels run (docs/reproducibility.md).

A short episode stream (:func:`vpenv.bench.kernels.episode_stream`: seeded resets and one view of
each baseline policy on boxes and cylinders, a first-view-target episode, a clutter attempt: reset,
view 2, execute) runs in
subprocesses with numpy's default kernels and with its AVX-512 and then every dispatchable
feature off (``NPY_DISABLE_CPU_FEATURES``), and with OpenBLAS's other x86 kernels; the digests of
every observation, reward and info must be bit-identical. Nothing here depends on which CPU runs
it: each run is compared with another run on the same machine.
"""

from __future__ import annotations

import numpy as np
import pytest

from vpenv.bench import kernels
from vpenv.machine import _cpu_info, machine_facts

# one stream per level; the default level's is shared
_STREAMS: dict[tuple[str, bool], dict[str, str]] = {}


def _stream(level: str, clutter: bool) -> dict[str, str]:
    key = (level, clutter)
    if key not in _STREAMS:
        _STREAMS[key] = kernels.run_level(level, episodes=2, clutter=clutter)["stream"]
    return _STREAMS[key]


@pytest.mark.parametrize("level", ["no-avx512", "baseline"])
def test_the_stream_is_the_same_with_numpys_other_kernels(level):
    default = _stream("default", True)
    other = _stream(level, True)
    assert len(default) >= 10
    assert other == default, sorted(k for k in default if default[k] != other.get(k))


def _has_flags(*flags: str) -> bool:
    return set(flags) <= _cpu_info()[1]


@pytest.mark.parametrize(
    ("level", "flags"), [("blas-haswell", ("avx2", "fma")), ("blas-skylakex", ("avx512f", "avx512bw", "avx512vl"))]
)
def test_the_single_object_stream_is_the_same_with_openblass_other_kernels(level, flags):
    """Forcing an OpenBLAS kernel needs the instructions it runs: a kernel the CPU cannot run is
    skipped (a capability, not a guess at how the CPU rounds)."""
    if not _has_flags(*flags):
        pytest.skip(f"this CPU cannot run OpenBLAS's {level} kernels (needs {', '.join(flags)})")
    assert _stream("default", False) == _stream(level, False)


def test_a_changed_kernel_result_is_caught(monkeypatch):
    """The digests see a last-bit difference and a changed order (the test above can fail)."""
    a = np.linspace(0.0, 1.0, 7)
    b = a.copy()
    b[3] = np.nextafter(b[3], 2.0)
    assert kernels.digest(a) != kernels.digest(b)
    assert kernels.digest({"x": [1, 2]}) != kernels.digest({"x": [2, 1]})
    gen = np.random.default_rng(0)
    before = kernels.digest(gen)
    gen.random()
    assert kernels.digest(gen) != before


def test_divergence_origins_names_the_function_whose_own_body_differs():
    a = [("call", "f", "x"), ("call", "g", "y"), ("return", "g", "y:r"), ("return", "f", "x:s")]
    b = [("call", "f", "x"), ("call", "g", "y"), ("return", "g", "y:r"), ("return", "f", "x:t")]
    assert kernels.divergence_origins(a, b)["origins"] == {"f": 1}
    c = [("call", "f", "x"), ("call", "g", "y"), ("return", "g", "y:q"), ("return", "f", "x:t")]
    assert kernels.divergence_origins(a, c)["origins"] == {"g": 1}  # f only passed g's result on


def test_machine_facts_still_record_the_kernels():
    assert "numpy_simd" in machine_facts()
