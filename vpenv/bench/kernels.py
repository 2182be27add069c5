"""``python -m vpenv.bench kernels``: does a seed give the same episodes whatever SIMD kernels run?

numpy picks its kernels per CPU (baseline SSE, AVX2/FMA, AVX-512); some of them round or order
differently, and a discrete choice made on such a result forks the episode stream
(docs/reproducibility.md). This harness runs one short, fixed episode stream
(:func:`episode_stream`) in subprocesses, once with numpy's default kernels and once for each
level of ``NPY_DISABLE_CPU_FEATURES`` (:data:`KERNEL_LEVELS`), and compares their digests.

With ``--trace`` each subprocess also records, for every call of a ``vpenv`` function, a digest
of its arguments on entry and on return and of its return value (:class:`CallTracer`); the
first event where two traces part names the function whose own body holds the CPU-dependent
call (its inputs and every traced call it made agreed, its result did not). ``--lines FUNCTION``
then records the digests of that function's local variables after each of its lines, which
names the line.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from vpenv.bench._output import write_figures

NAME = "kernels"
HELP = "run one seeded episode stream with each level of numpy's SIMD kernels and compare the results"

_AVX512 = (
    "AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL AVX512_SPR "
    "AVX512VNNI AVX512BF16 AVX512BITALG AVX512BW AVX512DQ AVX512IFMA AVX512VBMI AVX512VBMI2 AVX512VL "
    "AVX512VPOPCNTDQ AVX512FP16 X86_V4"
)
_BELOW_AVX2 = " AVX2 FMA3 F16C AVX AVX_VNNI X86_V3 X86_V2 SSE42 SSE41 POPCNT SSSE3 SSE3"
#: The environments of the runs that are compared: numpy's kernels from its defaults down to its
#: baseline (``NPY_DISABLE_CPU_FEATURES``), and, for the libraries numpy's switch does not reach,
#: OpenBLAS's generic and AVX2 kernels and torch's (ATen's, oneDNN's, MKL's) AVX2 and baseline ones.
KERNEL_LEVELS: dict[str, dict[str, str]] = {
    "default": {},
    "no-avx512": {"NPY_DISABLE_CPU_FEATURES": _AVX512},
    "baseline": {"NPY_DISABLE_CPU_FEATURES": _AVX512 + _BELOW_AVX2},
    "blas-generic": {"OPENBLAS_CORETYPE": "Prescott"},
    "blas-haswell": {"OPENBLAS_CORETYPE": "Haswell"},
    "blas-skylakex": {"OPENBLAS_CORETYPE": "SkylakeX"},
    "blas-cooperlake": {"OPENBLAS_CORETYPE": "Cooperlake"},
    "torch-avx2": {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"},
    "torch-baseline": {
        "ATEN_CPU_CAPABILITY": "default",
        "ONEDNN_MAX_CPU_ISA": "SSE41",
        "MKL_ENABLE_INSTRUCTIONS": "SSE4_2",
    },
}
#: The levels the default test compares (numpy's switch: what differs between x86 CPUs most).
NUMPY_LEVELS = ("default", "no-avx512", "baseline")


def _features_env(level: str) -> dict[str, str]:
    """The environment of a subprocess that runs with ``level``'s kernels."""
    env = dict(os.environ)
    env.pop("NPY_DISABLE_CPU_FEATURES", None)
    for key, value in KERNEL_LEVELS[level].items():
        env[key] = _dispatchable(value) if key == "NPY_DISABLE_CPU_FEATURES" else value
    return env


def _dispatchable(features: str) -> str:
    """Only the features numpy can disable here: naming one of its baseline features is an error."""
    try:
        from numpy._core._multiarray_umath import __cpu_baseline__
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_baseline__  # type: ignore[no-redef]
    baseline = set(__cpu_baseline__)
    return " ".join(f for f in features.split() if f not in baseline)


# ---------------------------------------------------------------------------- digests
#: Attribute names whose values differ from process to process (left out of object digests).
_VOLATILE = re.compile(r"pid|time|timing|elapsed|seconds|_s$|address|path|dir")


def digest(value: Any, depth: int = 0) -> str:
    """A short digest of ``value``'s bits: arrays by dtype, shape and bytes; numbers by ``repr``;
    containers element by element; numpy generators by their state; other objects by their
    attributes (two levels deep), else by type."""
    h = hashlib.blake2b(digest_size=8)
    _feed(h, value, depth)
    return h.hexdigest()


def _feed(h: Any, value: Any, depth: int) -> None:
    if isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value)
        h.update(f"a{a.dtype.str}{a.shape}".encode())
        if a.dtype.kind != "O":
            h.update(a.tobytes())
        return
    if isinstance(value, (bool, int, float, complex, str, bytes, type(None), np.generic)):
        h.update(f"{type(value).__name__}:{value!r}".encode())
        return
    if isinstance(value, np.random.Generator):
        h.update(json.dumps(value.bit_generator.state, sort_keys=True, default=str).encode())
        return
    if isinstance(value, (list, tuple)):
        h.update(f"{type(value).__name__}{len(value)}".encode())
        for item in value:
            _feed(h, item, depth)
        return
    if isinstance(value, dict):
        h.update(f"d{len(value)}".encode())
        for key in list(value):
            if isinstance(key, str) and _VOLATILE.search(key):
                continue
            h.update(repr(key).encode())
            _feed(h, value[key], depth)
        return
    if depth < 2:
        fields = getattr(value, "__dict__", None)
        if fields is None and hasattr(value, "__slots__"):
            fields = {s: getattr(value, s, None) for s in value.__slots__}
        if isinstance(fields, dict):
            h.update(type(value).__name__.encode())
            for key in sorted(fields):
                if not key.startswith("__") and not _VOLATILE.search(key):
                    h.update(key.encode())
                    _feed(h, fields[key], depth + 1)
            return
    h.update(type(value).__name__.encode())


# ---------------------------------------------------------------------------- tracing
class CallTracer:
    """Records ``(event, function, digest)`` for every call into and return from a function of a
    file under ``root``: the arguments on entry, the arguments and the return value on return."""

    def __init__(self, root: str, skip: tuple[str, ...] = ("bench" + os.sep,)) -> None:
        self.root, self.skip = root, skip
        self.events: list[tuple[str, str, str]] = []

    def _mine(self, code) -> bool:
        f = code.co_filename
        # comprehensions (``<listcomp>``, ``<genexpr>``...) belong to the function around them
        return f.startswith(self.root) and not code.co_name.startswith("<") and not any(s in f for s in self.skip)

    def __call__(self, frame, event: str, arg: Any) -> None:
        if event not in ("call", "return") or not self._mine(frame.f_code):
            return
        code = frame.f_code
        n = code.co_argcount + code.co_kwonlyargcount
        args = {k: frame.f_locals.get(k) for k in code.co_varnames[:n]}
        where = f"{code.co_filename[len(self.root) :]}:{code.co_firstlineno}:{code.co_qualname}"
        if event == "call":
            self.events.append(("call", where, digest(args)))
        else:
            self.events.append(("return", where, digest(args) + ":" + digest(arg)))

    def __enter__(self) -> CallTracer:
        sys.setprofile(self)
        return self

    def __exit__(self, *exc) -> None:
        sys.setprofile(None)


#: Local variables that differ from process to process (clocks, the simulator's connection).
_NOISY_LOCALS = frozenset({"t0", "t1", "start", "scene", "client"})


class LineTracer:
    """Records, for each call of the functions named ``qualname``, its local variables' final
    digests and the line after which each last changed (``[[line, name, digest], ...]`` per call):
    comparing two runs' calls names the variables, and so the lines, whose values differ at the
    end (an ``np.empty`` array filled row by row is only compared once filled)."""

    def __init__(self, qualname: str) -> None:
        self.qualname = qualname
        self.events: list[list[list]] = []
        self._state: dict[int, dict[str, list]] = {}

    def _local(self, frame, event: str, arg: Any):
        if event in ("line", "return"):
            state = self._state.setdefault(id(frame), {})
            line = self._line.get(id(frame), frame.f_code.co_firstlineno)
            for name, value in list(frame.f_locals.items()):
                if _VOLATILE.search(name) or name in _NOISY_LOCALS:
                    continue
                d = digest(value)
                if name not in state or state[name][2] != d:
                    state[name] = [line, name, d]
            self._line[id(frame)] = frame.f_lineno
            if event == "return":
                self.events.append(sorted(self._state.pop(id(frame)).values()))
                self._line.pop(id(frame), None)
        return self._local

    def __call__(self, frame, event: str, arg: Any):
        if event == "call" and frame.f_code.co_qualname == self.qualname:
            return self._local
        return None

    def __enter__(self) -> LineTracer:
        self._line: dict[int, int] = {}
        sys.settrace(self)
        return self

    def __exit__(self, *exc) -> None:
        sys.settrace(None)


# ---------------------------------------------------------------------------- the stream
def episode_stream(episodes: int = 3, clutter: bool = True) -> dict[str, str]:
    """A short fixed stream: seeded resets of ``ViewpointGrasp-v0`` (boxes and cylinders, ground-
    truth targets from the pools) with one step of each baseline policy, a first-view-target reset,
    and one clutter attempt; returns ``{event: digest}`` of every observation, reward and info."""
    import gymnasium as gym

    import vpenv  # noqa: F401  (registers the envs)
    from vpenv.policies import make_policy

    out: dict[str, str] = {}
    env = gym.make("ViewpointGrasp-v0", object_set="boxes,cylinders", split="test", image_size=(160, 120))
    try:
        for episode in range(episodes):
            obs, info = env.reset(seed=episode)
            out[f"reset{episode}"] = digest((obs, info))
            for name in ("random", "head-on", "smart"):
                policy = make_policy(name, env)
                policy.reset(seed=episode)
                action = policy.act(obs)
                reward, step_info = env.unwrapped.evaluate_view(action)  # type: ignore[attr-defined]
                out[f"step{episode}:{name}"] = digest((int(np.asarray(action)), reward, _plain(step_info)))
    finally:
        env.close()
    env = gym.make("ViewpointGrasp-v0", object_set="boxes", split="test", target="first_view", image_size=(160, 120))
    try:
        obs, info = env.reset(seed=0)
        out["first_view_reset"] = digest((obs, info))
        _, reward, *_rest, step_info = env.step(int(obs["action_mask"].argmax()))
        out["first_view_step"] = digest((reward, _plain(step_info)))
    finally:
        env.close()
    if clutter:
        env = gym.make("ViewpointGraspClutter-v0")
        try:
            obs, info = env.reset(seed=0)
            out["clutter_reset"] = digest((obs, _plain(info)))
            clutter_env: Any = env.unwrapped  # the clutter env's own API
            view = clutter_env.step_index("smart")  # view 2, then execute: one whole attempt
            if not obs["action_mask"][view]:
                view = int(np.flatnonzero(obs["action_mask"])[0])
            for event, action in (("clutter_view", view), ("clutter_execute", clutter_env.execute_action)):
                obs, reward, terminated, truncated, info = env.step(action)
                out[event] = digest((obs, reward, terminated, truncated, _plain(info)))
                if terminated or truncated:
                    break
        finally:
            env.close()
    return out


def _plain(info: dict) -> dict:
    """``info`` without timings (wall times differ from run to run)."""
    return {k: v for k, v in info.items() if not _VOLATILE.search(k)}


# ---------------------------------------------------------------------------- subprocesses
def _child(args: argparse.Namespace) -> int:
    import vpenv

    root = str(Path(vpenv.__file__).parent) + os.sep
    result: dict[str, Any] = {}
    if args.lines:
        with LineTracer(args.lines) as tracer:
            result["stream"] = episode_stream(args.episodes, not args.no_clutter)
        result["lines"] = tracer.events
    elif args.trace:
        with CallTracer(root) as call_tracer:
            result["stream"] = episode_stream(args.episodes, not args.no_clutter)
        result["trace"] = call_tracer.events
    else:
        result["stream"] = episode_stream(args.episodes, not args.no_clutter)
    from numpy._core._multiarray_umath import __cpu_features__

    result["numpy_simd"] = sorted(k for k, v in __cpu_features__.items() if v)
    Path(args.child).write_text(json.dumps(result))
    return 0


def run_level(level: str, episodes: int = 3, clutter: bool = True, mode: str = "", timeout: float = 900) -> dict:
    """Run :func:`episode_stream` in a subprocess with ``level``'s numpy kernels; ``mode`` is
    ``""``, ``"--trace"`` or ``"--lines=QUALNAME"``."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "out.json"
        cmd = [sys.executable, "-m", "vpenv.bench", NAME, "--child", str(path), "--episodes", str(episodes)]
        cmd += [] if clutter else ["--no-clutter"]
        cmd += [mode] if mode else []
        env = _features_env(level)
        env["VPENV_CACHE_DIR"] = str(Path(tmp) / "cache")  # each level builds its own target pools
        subprocess.run(cmd, env=env, check=True, timeout=timeout)
        return json.loads(path.read_text())


def first_divergence(a: list, b: list) -> dict | None:
    """The first call (of two :class:`LineTracer` traces) whose variables end differently: those
    variables, each with the line after which it last changed (None when every call agrees)."""
    for i, (x, y) in enumerate(zip(a, b)):
        if x != y:
            ends = {name: (line, d) for line, name, d in y}
            differ = [[line, name] for line, name, d in x if ends.get(name, (None, None))[1] != d]
            return {"call": i, "calls": [len(a), len(b)], "variables": sorted(differ)}
    return None if len(a) == len(b) else {"call": min(len(a), len(b)), "calls": [len(a), len(b)], "variables": []}


def divergence_origins(a: list, b: list) -> dict:
    """Where two call traces (:class:`CallTracer`) part: every function whose arguments agreed on
    entry and whose every traced call agreed, but whose result (or arguments, changed in place)
    did not; and the first event where the calls themselves differ, if they do."""
    origins: dict[str, int] = {}
    stack: list[list] = []  # [entry agreed, a child's result differed]
    for i, (x, y) in enumerate(zip(a, b)):
        if x[0] != y[0] or x[1] != y[1]:
            return {"origins": origins, "calls_part_at": {"index": i, "a": list(x), "b": list(y)}}
        if x[0] == "call":
            stack.append([x[2] == y[2], False])
            continue
        entry_agreed, child_differed = stack.pop() if stack else [False, True]
        if x[2].split(":")[-1] == y[2].split(":")[-1] and not entry_agreed:
            continue  # other arguments, the same result: the difference stops here
        if x[2] != y[2]:
            if entry_agreed and not child_differed:
                origins[x[1]] = origins.get(x[1], 0) + 1
            if stack:
                stack[-1][1] = True
    parts = None if len(a) == len(b) else {"index": min(len(a), len(b))}
    return {"origins": origins, "calls_part_at": parts}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--levels", default=",".join(KERNEL_LEVELS), help=f"comma-separated, of {', '.join(KERNEL_LEVELS)}"
    )
    parser.add_argument("--episodes", type=int, default=3, help="single-object episodes in the stream")
    parser.add_argument("--no-clutter", action="store_true", help="leave the clutter attempt out")
    parser.add_argument("--trace", action="store_true", help="trace vpenv calls and report the first divergence")
    parser.add_argument("--lines", default="", help="trace this function's lines (its __qualname__)")
    parser.add_argument("--child", default="", help=argparse.SUPPRESS)
    parser.add_argument("--json", default=None, help="write the comparison to this JSON file")


def run(args: argparse.Namespace, _print: Callable[[str], None] = print) -> int:
    if args.child:
        return _child(args)
    levels = [s.strip() for s in args.levels.split(",") if s.strip()]
    mode = f"--lines={args.lines}" if args.lines else ("--trace" if args.trace else "")
    results = {lv: run_level(lv, args.episodes, not args.no_clutter, mode) for lv in levels}
    ref = results[levels[0]]
    figures: dict[str, Any] = {"levels": {}}
    same_everywhere = True
    for lv in levels:
        diff = sorted(k for k in ref["stream"] if ref["stream"][k] != results[lv]["stream"].get(k))
        same_everywhere &= not diff
        entry: dict[str, Any] = {"numpy_simd": results[lv]["numpy_simd"][-3:], "differs": diff}
        if "trace" in ref and lv != levels[0]:
            entry["trace_divergence"] = divergence_origins(ref["trace"], results[lv]["trace"])
        if "lines" in ref and lv != levels[0]:
            entry["first_lines_divergence"] = first_divergence(ref["lines"], results[lv]["lines"])
        figures["levels"][lv] = entry
        _print(f"{lv:>10}: {'same stream' if not diff else 'differs at ' + ', '.join(diff)}")
        for key in ("trace_divergence", "first_lines_divergence"):
            if entry.get(key):
                _print(json.dumps(entry[key], indent=1))
    figures["same_everywhere"] = same_everywhere
    if args.json:
        write_figures(args.json, figures)
    return 0 if same_everywhere else 1
