"""companion.control.portable: the products, the solve and the trigonometry flights are computed with."""
from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control import portable


def test_products_are_the_sequential_sums_a_scalar_loop_makes():
    rng = np.random.default_rng(4)
    A, B, x = rng.normal(size=(5, 7)), rng.normal(size=(7, 3)), rng.normal(size=7)
    want = np.array([[sum_in_order(A[i], B[:, j]) for j in range(3)] for i in range(5)])
    assert np.array_equal(portable.matmul(A, B), want)                       # bit for bit, not to a tolerance
    assert np.array_equal(portable.matvec(A, x), np.array([sum_in_order(a, x) for a in A]))
    cols = rng.normal(size=(4, 4, 6))                                         # one matrix per column
    U = rng.normal(size=(4, 6))
    per = portable.matvec(cols, U)
    assert all(np.array_equal(per[:, i], portable.matvec(cols[:, :, i], U[:, i])) for i in range(6))
    assert portable.dot(x, x) == math.fsum((x * x).tolist())
    with pytest.raises(ValueError, match="do not multiply"):
        portable.matmul(A, A)


def sum_in_order(a, b) -> float:
    acc = a[0] * b[0]
    for u, v in zip(a[1:], b[1:]):
        acc = acc + u * v
    return float(acc)


def test_the_solve_is_gaussian_elimination_with_pivoting():
    rng = np.random.default_rng(5)
    M = rng.normal(size=(30, 30))
    b = rng.normal(size=(30, 2))
    X = portable.solve(M, b)
    assert np.allclose(M @ X, b, atol=1e-10) and np.allclose(portable.inv(M) @ M, np.eye(30), atol=1e-10)
    P = np.array([[0.0, 1.0], [1.0, 0.0]])                                    # needs the pivot
    assert np.array_equal(portable.solve(P, np.array([2.0, 3.0])), np.array([3.0, 2.0]))
    with pytest.raises(np.linalg.LinAlgError):
        portable.solve(np.zeros((2, 2)), np.ones(2))


def test_trigonometry_is_the_c_librarys_also_where_numpys_loop_is_not(monkeypatch):
    x = np.array([0.0, 1e-9, 0.5, -3.0, 1e5, math.inf, -math.inf, math.nan])
    finite = np.isfinite(x)
    for name in ("sin", "cos"):
        f = getattr(portable, name)
        want = np.array([getattr(math, name)(v) if math.isfinite(v) else math.nan for v in x])
        with np.errstate(invalid="ignore"):
            assert np.array_equal(f(x)[finite], want[finite]) and np.isnan(f(x)[~finite]).all()
        # A host whose numpy loop rounds otherwise (AVX-512 with SVML): the per-element C library call.
        monkeypatch.setattr(portable, "_numpy_matches_libm", lambda _name: False)
        out = np.empty_like(x)
        assert f(x, out) is out and np.array_equal(out[finite], want[finite]) and np.isnan(out[~finite]).all()
        monkeypatch.undo()
    assert np.array_equal(portable.powers(0.9, [1, 2, 3]), np.array([0.9 ** 1.0, 0.9 ** 2.0, 0.9 ** 3.0]))


def test_matvec_rows_is_matvec_to_the_bit():
    """The plain-Python product of the simulation's periods against portable.matvec: the same bits."""
    rng = np.random.default_rng(5)
    for n, k in ((4, 4), (3, 4), (4, 6), (1, 1)):
        for _ in range(200):
            A = rng.normal(size=(n, k)) * 10.0 ** rng.integers(-8, 8, size=(n, k))
            x = rng.normal(size=k) * 10.0 ** rng.integers(-8, 8, size=k)
            assert portable.matvec_rows(A.tolist(), tuple(x)) == portable.matvec(A, x).tolist()


def test_add_up_is_the_left_to_right_sum_on_every_python():
    """add_up rounds after each addition, as sum() did up to Python 3.11 (3.12's sum() compensates: it gives 1.0
    here, as math.fsum does)."""
    assert portable.add_up([1e16, 1.0, -1e16]) == 0.0 and math.fsum([1e16, 1.0, -1e16]) == 1.0
    assert portable.add_up([]) == 0.0 and math.copysign(1.0, portable.add_up([-0.0])) == 1.0   # from +0.0
    rng = np.random.default_rng(3)
    for _ in range(100):
        v = (rng.normal(size=7) * 10.0 ** rng.integers(-10, 10, size=7)).tolist()
        acc = 0.0
        for x in v:
            acc = acc + x
        assert portable.add_up(iter(v)) == acc
