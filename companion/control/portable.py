"""Arithmetic whose result does not depend on the machine: the designs and the per-period products.

A flight of the paper's profile is chaotic (pitch to 1.6 rad within 30 ms), so a difference in the last
bit of a design or of one period's product becomes a different flight.  Two parts of numpy give
machine-dependent bits and are kept out of every design and every period:

* **BLAS and LAPACK** (``@``, ``np.dot``, ``np.linalg.solve``/``inv``): OpenBLAS picks its kernels by
  CPU (``OPENBLAS_CORETYPE``) and splits work by thread count (``OPENBLAS_NUM_THREADS``); each kernel
  sums products in its own order and with or without fused multiply-adds.
* **numpy's SIMD transcendental loops** (``np.sin``, ``np.cos``, ``np.exp``, ``np.tanh``, ``np.power``,
  ...): numpy dispatches them by CPU feature (AVX2, AVX-512 with SVML), and they need not round as the
  C library does.

What is relied on instead, each exact or deterministic on every IEEE-754 machine:

* element-by-element ``+ - * /``, ``sqrt``, ``abs``, ``min``/``max``, comparisons and ``where``, in numpy
  or in Python: each is correctly rounded, so its bits do not depend on the SIMD width (numpy never
  fuses two ufunc calls into one multiply-add);
* sums in a fixed order written here (:func:`add_up`, never the builtin ``sum``, which compensates since
  Python 3.12) and sums of products in a fixed order written here (:func:`matmul`, :func:`matvec`, :func:`matvec_rows`:
  accumulation over the inner index in increasing order, one rounding per product and per addition;
  ``np.cumsum`` is a strictly sequential sum) or correctly rounded (:func:`dot`: ``math.fsum``);
* Gaussian elimination with partial pivoting written with those operations (:func:`solve`, :func:`inv`);
* the C library's ``sin``, ``cos``, ``exp``, ``atan``, ``hypot`` through Python's ``math`` (the same
  library for the scalar code and, through :func:`libm`, for arrays); :func:`sin` and :func:`cos` use
  numpy's loop only where this process checked it gives the C library's bits.

The C library itself (glibc's libm) is outside the project: hosts with a different libm may differ.
"""
from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ["add_up", "dot", "matvec", "matvec_rows", "matmul", "solve", "inv", "libm", "sin", "cos", "powers"]


def add_up(values) -> float:
    """sum(values) of floats as Python <= 3.11 forms it: left to right from 0.0, one rounding per addition.
    The builtin ``sum`` compensates its rounding since Python 3.12, so its last bit depends on the interpreter
    (the package runs on 3.10 and later); flight and design code adds up with this instead."""
    acc = 0.0
    for v in values:
        acc += v
    return acc


def dot(a, b) -> float:
    """sum_i a_i b_i, each product rounded once and the sum correctly rounded (``math.fsum``)."""
    return math.fsum(np.multiply(np.asarray(a, float), np.asarray(b, float)).tolist())


def matmul(A, B) -> np.ndarray:
    """A (n, k) times B (k, m): each entry ((a_0 b_0 + a_1 b_1) + a_2 b_2) + ..., the inner index in increasing order."""
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    if A.ndim != 2 or B.ndim != 2 or A.shape[1] != B.shape[0] or A.shape[1] == 0:
        raise ValueError(f"shapes {A.shape} and {B.shape} do not multiply")
    out = np.multiply(A[:, 0:1], B[0:1, :])
    tmp = np.empty_like(out)
    for k in range(1, A.shape[1]):
        np.multiply(A[:, k:k + 1], B[k:k + 1, :], out=tmp)
        out += tmp
    return out


def matvec(A, x) -> np.ndarray:
    """A (n, k) times x (k,), or times each column of x (k, N), in :func:`matmul`'s order; A may also be one
    matrix per column, shape (n, k, N).  The sum runs as a cumulative sum (strictly sequential)."""
    A = np.asarray(A, float)
    x = np.asarray(x, float)
    if A.ndim < 2 or A.shape[1] != x.shape[0] or A.shape[1] == 0:
        raise ValueError(f"shapes {A.shape} and {x.shape} do not multiply")
    P = np.multiply(A, x) if A.ndim == 2 and x.ndim == 1 else np.multiply(A if A.ndim == 3 else A[:, :, None], x)
    return np.cumsum(P, axis=1)[:, -1]


def matvec_rows(rows, x) -> list[float]:
    """A x for a small matrix given as its rows (lists of floats) and x a sequence of floats, in plain Python:
    :func:`matvec`'s products and order, ((a_0 x_0 + a_1 x_1) + a_2 x_2) + ..., so the same bits without
    numpy's per-call cost (the per-period products of a simulation)."""
    x = [float(v) for v in x]
    out = []
    for row in rows:
        acc = row[0] * x[0]
        for k in range(1, len(row)):
            acc = acc + row[k] * x[k]
        out.append(acc)
    return out


def solve(M, b) -> np.ndarray:
    """M x = b (b a vector or the columns of a matrix) by Gaussian elimination with partial pivoting."""
    A = np.array(M, float)
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"matrix {A.shape} is not square")
    X = np.array(b, float)
    vector = X.ndim == 1
    if vector:
        X = X[:, None]
    if X.shape[0] != n:
        raise ValueError(f"right-hand side {X.shape} does not match the matrix {A.shape}")
    for k in range(n):
        p = k + int(np.argmax(np.abs(A[k:, k])))
        if A[p, k] == 0.0:
            raise np.linalg.LinAlgError("singular matrix")
        if p != k:
            A[[k, p]] = A[[p, k]]
            X[[k, p]] = X[[p, k]]
        if k + 1 < n:
            f = A[k + 1:, k] / A[k, k]
            A[k + 1:, k + 1:] -= f[:, None] * A[k, k + 1:]
            X[k + 1:] -= f[:, None] * X[k]
    for k in range(n - 1, -1, -1):
        X[k] /= A[k, k]
        if k:
            X[:k] -= A[:k, k:k + 1] * X[k]
    return X[:, 0] if vector else X


def inv(M) -> np.ndarray:
    """M^-1 by :func:`solve`."""
    return solve(M, np.eye(np.asarray(M).shape[0]))


def powers(base: float, exponents) -> np.ndarray:
    """base ** e for each e, by the C library's ``pow`` (numpy's vectorized power may differ)."""
    return np.array([base ** float(e) for e in np.asarray(exponents).ravel()], float).reshape(np.shape(exponents))


def libm(f, *args) -> np.ndarray:
    """``f`` (a ``math`` function) element by element: the scalar code's values to the last bit."""
    arrays = [np.asarray(a, float) for a in args]
    shape = np.broadcast_shapes(*(a.shape for a in arrays))
    flat = [np.broadcast_to(a, shape).ravel().tolist() for a in arrays]
    return np.fromiter(map(f, *flat), float, count=math.prod(shape)).reshape(shape)


@functools.lru_cache(maxsize=None)
def _numpy_matches_libm(name: str) -> bool:
    """Whether numpy's loop for ``name`` gives this process's C library bits (checked once, on 8192 angles
    spread over the range a flight reaches, including large and tiny ones)."""
    rng = np.random.default_rng(20)
    x = np.concatenate([rng.uniform(-4.0, 4.0, 4096), rng.uniform(-1e3, 1e3, 2048), rng.normal(0.0, 1e-3, 1024),
                        rng.uniform(-1e6, 1e6, 1024)])
    return bool(np.array_equal(getattr(np, name)(x), libm(getattr(math, name), x)))


def _vectorized(name: str):
    np_f, m_f = getattr(np, name), getattr(math, name)

    def f(x, out=None):
        if _numpy_matches_libm(name):
            return np_f(x, out=out) if out is not None else np_f(x)
        with np.errstate(invalid="ignore"):
            r = libm(lambda v: m_f(v) if math.isfinite(v) else math.nan, x)
        if out is None:
            return r
        out[...] = r
        return out
    f.__name__ = name
    f.__doc__ = (f"``math.{name}`` element by element (NaN where the argument is not finite, as numpy gives): numpy's "
                 f"loop where it gives the C library's bits, else a call per element.")
    return f


sin = _vectorized("sin")
cos = _vectorized("cos")
