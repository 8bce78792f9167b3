"""The kernel's update ``P - W W^T`` (``W = P H^T L^-T``) against the Joseph form, and its
numerical safety over a long run: ``P`` stays symmetric and positive semi-definite (the
quaternion blocks are singular along ``q`` by construction, nothing else)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from legtrack.fusion import FusionGeometry, FusionParams, driver, run_fusion
from legtrack.fusion import _kernel as K
from legtrack.fusion import model as M

from conftest import random_ekf_state


def _spd_state(rng, n):
    return random_ekf_state(rng, n, p_scale="decades", p_floor=1e-10)     # scales spread over 3 decades


@pytest.mark.parametrize("m", [1, 2, 3, 4, 5, 6, 7])
def test_update_equals_the_joseph_form_for_every_row_count(m):
    """Every remainder of the rank-m loop (blocks of three columns of W): the kernel's
    update against ``model.kf_update`` (Joseph form) on a badly scaled P."""
    rng = np.random.default_rng(10 + m)
    n = 24
    x, P = _spd_state(rng, n)
    H = np.zeros((7, n))
    for j in range(m):
        cols = rng.choice(n, size=rng.integers(1, 9), replace=False)   # odd and even nonzero counts
        H[j, cols] = rng.normal(size=cols.shape[0])
    R = np.zeros((7, 7))
    B = rng.normal(size=(m, m)) * 1e-3
    R[:m, :m] = B @ B.T + 1e-6 * np.eye(m)                            # a full (camera-like) R
    y = np.zeros(7)
    y[:m] = rng.normal(0.0, 0.01, m)
    x_want, P_want, _, S_want, nis_want = M.kf_update(x, P, y[:m], H[:m], R[:m, :m])
    xk, Pk, S = x.copy(), P.copy(), np.zeros((7, 7))
    nis, ok = K._update(xk, Pk, y, H, R, m, S, np.inf, np.empty((3, 7, n)), np.empty((2, 7, 7)), np.empty((2, 7)),
                        np.empty((7, n), np.int64), np.empty(7, np.int64))
    assert ok
    assert nis == pytest.approx(nis_want, rel=1e-10)
    np.testing.assert_allclose(S[:m, :m], S_want, rtol=1e-12)
    np.testing.assert_allclose(xk, x_want, rtol=0, atol=1e-14)
    np.testing.assert_allclose(Pk, P_want, rtol=0, atol=1e-13 * np.abs(P_want).max())
    assert np.abs(Pk - Pk.T).max() <= 4e-16 * np.abs(Pk).max()
    # the gate: rejected above it, nothing changed
    xg, Pg = x.copy(), P.copy()
    nis_g, ok_g = K._update(xg, Pg, y, H, R, m, S, 0.5 * nis_want, np.empty((3, 7, n)), np.empty((2, 7, 7)),
                            np.empty((2, 7)), np.empty((7, n), np.int64), np.empty(7, np.int64))
    assert not ok_g and nis_g == pytest.approx(nis_want, rel=1e-10)
    assert np.array_equal(xg, x) and np.array_equal(Pg, P)


def test_covariance_stays_symmetric_positive_definite_over_a_long_run(simulated, monkeypatch):
    """40 s of a lab walk with the camera, the mounting states, a Cholesky test after every
    event: no health event, and the final P is symmetric with no negative eigenvalue
    beyond rounding (two zero ones: the quaternions' radial directions)."""
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    path = simulated("walk", duration_s=40.0, realism="lab", seed=6, render_video=False, static_s=1.0, ramp_s=0.5)
    truth, session = read_truth(path), read_session(path)
    cam = synthesize_camera_joints(truth, sigma_depth_m=0.04, seed=1)
    geo = dataclasses.replace(FusionGeometry.from_session(session), q_world_camera=truth.camera.q_world_camera,
                              p_world_camera_m=truth.camera.p_world_camera_m)
    kernel = driver._kernel()
    final = {}

    class Spy:
        def __getattr__(self, name):
            return getattr(kernel, name)

        @staticmethod
        def _run(ev, st, inp, mdl, out, e):
            r = kernel._run(ev, st, inp, mdl, out, e)
            final["st"] = st
            return r

    monkeypatch.setattr(driver, "_kernel", lambda: Spy())
    params = FusionParams.default().with_(health_chol_every=1)
    res = run_fusion(session, cam, "fusion", params, geometry=geo)
    assert res.x.shape[1] == 24
    assert res.diagnostics["health"]["time_s"].shape[0] == 0           # no recovery of any kind
    assert np.isfinite(res.x[-1]).all()
    P = final["st"].P
    assert np.abs(P - P.T).max() <= 1e-15 * np.abs(P).max()
    ev = np.linalg.eigvalsh(0.5 * (P + P.T))
    assert ev[0] >= -1e-13 * ev[-1]
    assert np.sum(ev < 1e-12 * ev[-1]) <= 2                            # only the two radial directions
    # the radial directions are those of the unit quaternions
    for s in range(2):
        q = res.x[-1, M.NS * s + M.IQ:M.NS * s + M.IQ + 4]
        v = np.zeros(P.shape[0])
        v[M.NS * s + M.IQ:M.NS * s + M.IQ + 4] = q
        assert v @ P @ v <= 1e-12 * ev[-1]
