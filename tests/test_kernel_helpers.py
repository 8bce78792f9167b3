"""The small hand-written helpers that replace numba's library calls inside the kernels
(sort, median, percentile, dense solves) give the library's answers: bit for bit where the
operation is a selection (numba's own np.percentile for the percentile), to rounding where
it is arithmetic."""
from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from legtrack import _jit
from legtrack.camera import depth, detect, identify
from legtrack.imu import split

# (compiled for the kernels only: their Python-callable forms)
_solve_in_place, _median_small = _jit.from_python(depth._solve_in_place), _jit.from_python(identify._median_small)
_median_sorted, _percentile90_sorted, _sort_in_place = map(_jit.from_python, (
    detect._median_sorted, detect._percentile90_sorted, detect._sort_in_place))
_trimmed_mean = detect._trimmed_mean
_inv3, _mm3, _mm3t = map(_jit.from_python, (split._inv3, split._mm3, split._mm3t))


@njit
def _numba_percentile90(a):
    # what the kernels called before: numba's np.percentile (its own interpolation formula,
    # which differs from NumPy's in the last bit)
    return np.percentile(a, 90.0)


def _samples(rng):
    for n in (1, 2, 3, 4, 7, 10, 31, 64, 257):
        yield rng.standard_normal(n) * 10.0 ** rng.integers(-3, 4)
        yield rng.integers(0, 5, n).astype(float)            # many ties, as integer grey levels give
    yield np.array([3.0, np.nan, -1.0, 2.0])


def test_sort_median_percentile_equal_numpy_bit_for_bit():
    rng = np.random.default_rng(0)
    for a in _samples(rng):
        b = a.copy()
        _sort_in_place(b, np.int64(b.size))
        np.testing.assert_array_equal(b, np.sort(a))
        if np.isnan(a).any():
            assert np.isnan(_percentile90_sorted(b, np.int64(b.size)))
            continue
        assert _median_sorted(b, np.int64(b.size)) == np.median(a)
        assert _median_small(a, np.int64(a.size)) == np.median(a)
        assert _percentile90_sorted(b, np.int64(b.size)) == _numba_percentile90(a)
        assert _percentile90_sorted(b, np.int64(b.size)) == pytest.approx(np.percentile(a, 90.0), rel=1e-15, abs=1e-300)
        if a.size >= 3:
            k = int(0.1 * a.size)
            s = 0.0
            for v in np.sort(a)[k:a.size - k]:                # numba's np.mean: a sum in order
                s += v
            assert _trimmed_mean(a) == s / (a.size - 2 * k)
    assert np.isnan(_percentile90_sorted(np.array([np.inf]), np.int64(1)))   # numba's rule for one value


def test_a_prefix_is_sorted_and_the_rest_left_alone():
    a = np.array([5.0, 1.0, 4.0, -2.0, 9.0, 0.0])
    _sort_in_place(a, np.int64(4))
    np.testing.assert_array_equal(a, [-2.0, 1.0, 4.0, 5.0, 9.0, 0.0])
    assert _median_small(np.array([4.0, 1.0, 7.0, 100.0]), np.int64(3)) == 4.0


@pytest.mark.parametrize("n, m", [(1, 1), (2, 9), (3, 1), (5, 9), (9, 1)])
def test_gauss_elimination_solves_as_lapack(n, m):
    rng = np.random.default_rng(n * 10 + m)
    for _ in range(20):
        A = rng.standard_normal((n, n))
        A = A @ A.T + 0.1 * np.eye(n) if n > 2 else A + 3 * np.eye(n) * np.sign(rng.standard_normal())
        B = rng.standard_normal((n, m))
        X = B.copy()
        _solve_in_place(A.copy(), X)
        np.testing.assert_allclose(X, np.linalg.solve(A, B), rtol=1e-11, atol=1e-12)
    A = np.array([[0.0, 2.0], [1.0, 1.0]])                    # needs the row exchange
    X = np.array([[2.0], [3.0]])
    _solve_in_place(A, X)
    np.testing.assert_array_equal(X[:, 0], [2.0, 1.0])


def test_three_by_three_products_and_inverse():
    rng = np.random.default_rng(3)
    A, B = rng.standard_normal((3, 3)), rng.standard_normal((3, 3))
    out = np.empty((3, 3))
    _mm3(A, B, out)
    np.testing.assert_allclose(out, A @ B, rtol=1e-14, atol=1e-15)
    _mm3t(A, B, out)
    np.testing.assert_allclose(out, A @ B.T, rtol=1e-14, atol=1e-15)
    S = A @ A.T + np.eye(3)
    _inv3(S, out)
    np.testing.assert_allclose(out, np.linalg.inv(S), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(out @ S, np.eye(3), atol=1e-13)


def test_gauss_elimination_on_a_singular_matrix_stays_finite():
    """A rank-deficient ``A`` (a state the prior holds with no variance but not on the
    diagonal alone) gives a finite answer that still solves the consistent system."""
    v = np.array([[1.0], [2.0], [0.5]])
    A = v @ v.T + np.diag([0.0, 0.0, 0.0])       # rank 1
    x_true = np.array([[0.3], [0.0], [0.0]])
    b = A @ x_true
    Aw, bw = A.copy(), b.copy()
    _solve_in_place(Aw, bw)
    assert np.all(np.isfinite(bw))
    np.testing.assert_allclose(A @ bw, b, atol=1e-12)
    Z, bz = np.zeros((2, 2)), np.ones((2, 1))
    _solve_in_place(Z, bz)
    np.testing.assert_array_equal(bz, 0.0)


def test_depth_noises_must_be_positive():
    from legtrack.camera.depth import DepthParams
    for name in ("area_rel_sigma", "distance_sigma_m"):
        for bad in (0.0, -1.0, float("nan")):
            with pytest.raises(ValueError, match=name):
                DepthParams(**{name: bad})


def test_helpers_compiled_for_kernels_only_refuse_python_calls():
    # (compiled without numba's Python wrapper: a direct call would jump to a missing entry point)
    with pytest.raises(TypeError, match="from_python"):
        split._mm3(np.eye(3), np.eye(3), np.empty((3, 3)))
    out = np.empty((3, 3))
    _mm3(np.diag([1.0, 2.0, 3.0]), np.full((3, 3), 2.0), out)
    np.testing.assert_array_equal(out, [[2.0] * 3, [4.0] * 3, [6.0] * 3])
