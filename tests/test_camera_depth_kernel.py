"""The depth filter's compiled iterated-EKF solve equals its NumPy reference."""
from __future__ import annotations

import numpy as np
import pytest

from legtrack.camera.depth import DepthFilter, DepthParams


@pytest.mark.parametrize("ok", [(1, 1, 1), (1, 1, 0), (0, 1, 1), (1, 0, 1), (1, 0, 0)])
@pytest.mark.parametrize("paper", [False, True])
def test_compiled_solve_equals_the_reference(ok, paper):
    rng = np.random.default_rng(sum(ok) + 10 * paper)
    p = DepthParams(length_rel_sigma=0.0, area_scale_log_sigma=1e-6) if paper else DepthParams()
    f = DepthFilter(p, (0.40, 0.43))
    ok = np.array(ok, bool)
    for _ in range(20):
        z_true = 2.0 + 0.1 * rng.standard_normal(3)
        xy = np.array([[0.05, -0.15], [0.03, 0.05], [0.06, 0.25]]) + 0.02 * rng.standard_normal((3, 2))
        rays = np.column_stack([xy, np.ones(3)])
        rays[~ok] = np.nan
        z_area = z_true * (1 + 0.02 * rng.standard_normal(3))
        z_area[~ok] = np.nan
        x = np.r_[z_true + 0.05 * rng.standard_normal(3), 0.3 * rng.standard_normal(3), 0.001, 0.01, -0.01]
        A = rng.standard_normal((9, 9)) * 0.01
        P = A @ A.T + np.diag(np.r_[np.full(3, 0.01), np.full(3, 0.25), 1e-6, 1e-4, 1e-4])
        if paper:
            P[7:, :] = P[:, 7:] = 0.0
        f._area_sigma = np.full(3, 0.03)
        a = f._solve(x, P, rays, z_area, ok)
        b = f._solve_reference(x, P, rays, z_area, ok)
        assert a[4] == b[4]                                   # same measurements, same order
        for k in (0, 1, 2, 3, 5, 6, 7):
            np.testing.assert_allclose(a[k], b[k], rtol=1e-9, atol=1e-12)
        assert a[8] == pytest.approx(b[8], rel=1e-7, abs=1e-9)
