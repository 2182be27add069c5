"""CPU-independent choices: orders and roundings that do not depend on which SIMD kernel runs.

numpy dispatches its kernels per CPU (baseline SSE, AVX2/FMA, AVX-512). Its default sorts and
partitions order ties differently per kernel, and its float64 transcendental functions (``sin``,
``exp``, ``arccos``, ...) may differ in the last bit. A discrete choice made on such a result
forks the episode stream, so a seed would mean other episodes on another CPU
(docs/reproducibility.md). The helpers here make such choices the same everywhere:

- :func:`stable_argsort`, :func:`top_k`: orders with ties broken by index (stable sorts are
  uniquely defined, whatever kernel runs them);
- :func:`snap`: rounds a float computed with a transcendental function to a grid far coarser
  than any kernel's error, so the value and every comparison made on it agree.

``python -m vpenv.bench kernels`` finds the calls that still depend on the kernels.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: The version of the CPU-independent episode stream; replay cards record it, and an artifact made
#: before it (without the field) is not compared bit for bit with a fresh build.
STREAM_VERSION = 1

#: Significant bits :func:`snap` keeps (a relative grid of 2**-32, about 2.3e-10); kernels differ
#: by a few ulp (2**-52 relative).
SNAP_BITS = 32


def stable_argsort(values: ArrayLike, axis: int = -1) -> NDArray[np.intp]:
    """``np.argsort`` with equal values kept in index order (the same on every CPU)."""
    return np.argsort(values, axis=axis, kind="stable")


def top_k(values: ArrayLike, k: int) -> NDArray[np.intp]:
    """Indices of the ``k`` largest of a 1-d array, largest first, ties by index.

    Unlike ``np.argpartition`` (whose order, and whose choice among ties, depends on the kernel),
    the result is defined: it is the first ``k`` of a stable descending order.
    """
    v = np.asarray(values)
    if v.ndim != 1:
        raise ValueError(f"top_k needs a 1-d array, got shape {v.shape}")
    k = max(0, min(int(k), v.size))
    if k == 0:
        return np.empty(0, dtype=np.intp)
    if v.dtype.kind == "f":
        order = np.lexsort((np.arange(v.size), -v))  # NaN last, ties by index
    else:
        order = np.argsort(-v.astype(np.float64), kind="stable")
    return order[:k].astype(np.intp, copy=False)


def snap(values: ArrayLike, bits: int = SNAP_BITS) -> NDArray[np.float64]:
    """Round each value to ``bits`` significant bits (float64; 0, inf and NaN unchanged).

    For a value from a transcendental function whose last bits depend on the kernel: two kernels'
    results a few ulp apart round to the same value unless they straddle a grid point, which has a
    chance of about ``ulps * 2**(bits - 52)`` (about 2e-6 for ``bits=32`` and 2 ulp).
    """
    v = np.asarray(values, dtype=np.float64)
    mantissa, exponent = np.frexp(v)
    scale = float(2**bits)
    return np.ldexp(np.round(mantissa * scale) / scale, exponent)


# ---------------------------------------------------------------------------- libm functions
# numpy's float64 transcendental functions run per-CPU SIMD code (AVX-512 ones differ from the
# C library's in the last bits); these run the C library's scalar functions (``math``) element by
# element, which is what numpy itself runs where it has no SIMD version. Use them where the result
# feeds a choice or a stored figure, and on small arrays (about 70 ns an element).
def _libm1(fn):
    ufunc = np.frompyfunc(fn, 1, 1)

    def apply(x: ArrayLike) -> NDArray[np.float64]:
        a = np.asarray(x, dtype=np.float64)
        if a.ndim == 0:
            return np.float64(fn(float(a)))  # type: ignore[return-value]  # a 0-d input: a scalar, as numpy gives
        with np.errstate(all="ignore"):  # the C library's overflow flag (exp of a large value is inf)
            return ufunc(a).astype(np.float64) if a.size else a.copy()

    apply.__name__ = fn.__name__
    apply.__doc__ = f"``math.{fn.__name__}`` element by element (float64, the same on every CPU)."
    return apply


def _safe(fn, lo: float = -1.0, hi: float = 1.0):
    def g(x: float) -> float:
        return fn(x) if lo <= x <= hi else float("nan")

    g.__name__ = fn.__name__
    return g


sin = _libm1(math.sin)
cos = _libm1(math.cos)
tan = _libm1(math.tan)
arcsin = _libm1(_safe(math.asin))
arccos = _libm1(_safe(math.acos))
arctan = _libm1(math.atan)


def _exp(x: float) -> float:
    try:
        return math.exp(x)
    except OverflowError:
        return math.inf


_exp.__name__ = "exp"
exp = _libm1(_exp)
tanh = _libm1(math.tanh)
_atan2 = np.frompyfunc(math.atan2, 2, 1)


def arctan2(y: ArrayLike, x: ArrayLike) -> NDArray[np.float64]:
    """``math.atan2`` element by element (float64, broadcast; the same on every CPU)."""
    a, b = np.broadcast_arrays(np.asarray(y, dtype=np.float64), np.asarray(x, dtype=np.float64))
    if a.ndim == 0:
        return np.float64(math.atan2(float(a), float(b)))  # type: ignore[return-value]  # as numpy gives
    return _atan2(a, b).astype(np.float64) if a.size else np.zeros(a.shape)


# ---------------------------------------------------------------------------- products
#: From this many rows, :func:`matmul` sums over contiguous columns (faster; the same bits).
_COLUMN_ROWS = 256


def matmul(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``a @ b`` for a small ``(k, m)`` matrix ``b`` (a rotation, a pose's rows), summed in index
    order with numpy's elementwise operations: no BLAS kernel, whose blocking and summation order
    depend on the CPU (OpenBLAS picks its kernels per CPU), decides the last bits."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if b.ndim != 2 or a.shape[-1] != b.shape[0]:
        raise ValueError(f"matmul needs (..., k) @ (k, m), got {a.shape} @ {b.shape}")
    k, m = b.shape
    rows = a.size // k if k else 0
    if rows < _COLUMN_ROWS:
        out = a[..., 0:1] * b[0]
        for i in range(1, k):
            out += a[..., i : i + 1] * b[i]
        return out
    # Many rows: the same sums, column by column over contiguous columns of ``a`` (numpy's loops
    # over a last axis of 3 run per row, these over all rows at once); the bits are the same.
    at = np.ascontiguousarray(a.reshape(rows, k).T)
    out_t = np.empty((m, rows))
    tmp = np.empty(rows)
    for j in range(m):
        col = out_t[j]
        np.multiply(at[0], b[0, j], out=col)
        for i in range(1, k):
            np.multiply(at[i], b[i, j], out=tmp)
            col += tmp
    return np.ascontiguousarray(out_t.T).reshape(*a.shape[:-1], m)


def transform(points: ArrayLike, pose: ArrayLike) -> NDArray[np.float64]:
    """``points @ pose[:3, :3].T + pose[:3, 3]`` for ``(..., 3)`` points, CPU-independent (:func:`matmul`)."""
    pose = np.asarray(pose, dtype=np.float64)
    out = matmul(points, pose[:3, :3].T)
    out += pose[:3, 3]
    return out


def eigh3(m: ArrayLike, sweeps: int = 5) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Eigenvalues (ascending) and unit eigenvectors (columns) of symmetric ``(..., 3, 3)``
    matrices, like ``np.linalg.eigh``, by cyclic Jacobi rotations with numpy's elementwise
    operations only: LAPACK's result depends on the BLAS kernels OpenBLAS picks per CPU, this one
    does not. ``sweeps`` is fixed (5 reach float64 precision for 3x3), so a matrix's result does
    not depend on the others in the batch; faster than LAPACK's loop from a few thousand matrices.
    """
    m = np.asarray(m, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"eigh3 needs (..., 3, 3) matrices, got {m.shape}")
    if m.ndim == 2:  # one matrix: the batch code needs arrays, not scalars
        vals, vecs = eigh3(m[None], sweeps)
        return vals[0], vecs[0]
    a = {(i, j): m[..., i, j].copy() for i in range(3) for j in range(i, 3)}
    shape = m.shape[:-2]
    v = [[np.full(shape, 1.0 if i == j else 0.0) for j in range(3)] for i in range(3)]  # v[row][col]
    zero = np.zeros(shape)
    with np.errstate(all="ignore"):  # a zero off-diagonal gives theta = +-inf or nan: no rotation
        for _ in range(sweeps):
            for p, q, r in ((0, 1, 2), (0, 2, 1), (1, 2, 0)):
                apq = a[(p, q)]
                theta = (a[(q, q)] - a[(p, p)]) / (2.0 * apq)
                t = np.copysign(1.0, theta) / (np.abs(theta) + np.sqrt(theta * theta + 1.0))
                t[~np.isfinite(t)] = 0.0
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                arp, arq = a[(min(r, p), max(r, p))], a[(min(r, q), max(r, q))]
                a[(p, p)], a[(q, q)] = a[(p, p)] - t * apq, a[(q, q)] + t * apq
                a[(p, q)] = zero
                a[(min(r, p), max(r, p))], a[(min(r, q), max(r, q))] = c * arp - s * arq, s * arp + c * arq
                for row in v:
                    vp, vq = row[p], row[q]
                    row[p], row[q] = c * vp - s * vq, s * vp + c * vq
    vals = np.stack([a[(0, 0)], a[(1, 1)], a[(2, 2)]], axis=-1)
    vecs = np.stack([np.stack(row, axis=-1) for row in v], axis=-2)
    order = np.argsort(vals, axis=-1, kind="stable")
    return np.take_along_axis(vals, order, -1), np.take_along_axis(vecs, order[..., None, :], -1)


def matvec(a: ArrayLike, v: ArrayLike) -> NDArray[np.float64]:
    """``a @ v`` for ``(..., k)`` rows and a ``(k,)`` vector, summed in index order (:func:`matmul`)."""
    return matmul(a, np.asarray(v, dtype=np.float64).reshape(-1, 1))[..., 0]


def batched_matmul(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``a @ b`` for stacks of small matrices ``(..., n, k) @ (..., k, m)``, summed in index order
    with elementwise operations (numpy runs stacked products on BLAS, per CPU)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape[-1] != b.shape[-2]:
        raise ValueError(f"batched_matmul needs (..., n, k) @ (..., k, m), got {a.shape} @ {b.shape}")
    out = a[..., :, 0:1] * b[..., 0:1, :]
    for i in range(1, a.shape[-1]):
        out = out + a[..., :, i : i + 1] * b[..., i : i + 1, :]
    return out


def norm(v: ArrayLike) -> NDArray[np.float64]:
    """Euclidean length along the last axis, squares summed in index order (``np.linalg.norm``
    of a vector runs BLAS's dot product, whose order depends on the CPU)."""
    v = np.asarray(v, dtype=np.float64)
    return np.sqrt(np.add.reduce(v * v, axis=-1))


def solve_spd(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``np.linalg.solve(a, b)`` for stacks of small symmetric positive definite ``(..., n, n)``
    matrices and ``(..., n, m)`` right-hand sides, by Cholesky with elementwise operations
    (LAPACK's result depends on the BLAS kernels OpenBLAS picks per CPU)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    n = a.shape[-1]
    if a.shape[-2] != n or b.shape[-2] != n:
        raise ValueError(f"solve_spd needs (..., n, n) and (..., n, m), got {a.shape} and {b.shape}")
    low = np.zeros(a.shape)
    for j in range(n):
        d = a[..., j, j].copy()
        for k in range(j):
            d -= low[..., j, k] * low[..., j, k]
        low[..., j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            s = a[..., i, j].copy()
            for k in range(j):
                s -= low[..., i, k] * low[..., j, k]
            low[..., i, j] = s / low[..., j, j]
    y = np.empty(np.broadcast_shapes(a.shape[:-2], b.shape[:-2]) + b.shape[-2:])
    for i in range(n):  # L y = b
        s = b[..., i, :].copy()
        for k in range(i):
            s -= low[..., i, k, None] * y[..., k, :]
        y[..., i, :] = s / low[..., i, i, None]
    x = np.empty_like(y)
    for i in reversed(range(n)):  # L^T x = y
        s = y[..., i, :].copy()
        for k in range(i + 1, n):
            s -= low[..., k, i, None] * x[..., k, :]
        x[..., i, :] = s / low[..., i, i, None]
    return x
