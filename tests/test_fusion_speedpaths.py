"""The fast paths against their references.

* numba kernel steps with states after the segment blocks (n = 24: the mounting states):
  ``_predict`` against ``Phi P Phi^T + Qd`` built from :func:`model.propagate_segment`
  (identity on the extra states), ``_normalize`` against the dense Jacobian, ``_update``
  against :func:`model.kf_update`;
* the camera-hip GLS and the joint refinement (numba kernels in ``fusion._hip_kernel``)
  against their NumPy references (``backend="numpy"``) on a simulated walk with missing
  markers and anisotropic covariances.
"""
from __future__ import annotations

import numpy as np
import pytest

from legtrack.fusion import FusionParams
from legtrack._jit import from_python
from legtrack.fusion import _kernel as K
from legtrack.fusion import model as M
from legtrack.fusion.chain import hip_camera_frames, joint_positions, refine_joints_with_camera
from legtrack.rotations import quat_from_rotvec, quat_to_matrix
from legtrack.types import CameraJoints

from conftest import random_ekf_state

N_EXTRA = 4


def _state(rng, n):
    return random_ekf_state(rng, n, extra_sd=0.05, p_scale=0.05, p_floor=1e-4)


@pytest.mark.parametrize("frac", [0.0, 0.4])
def test_predict_with_states_after_the_segments(frac):
    rng = np.random.default_rng(1)
    p = FusionParams.default()
    n = 2 * M.NS + N_EXTRA
    x, P = _state(rng, n)
    dt = 0.013
    gn = rng.normal(0.0, 1.0, (2, 3))
    fr = np.full(2, frac)
    Phi = np.eye(n)
    Qd = np.zeros((n, n))
    x_want = x.copy()
    for s in range(2):
        sl = slice(M.NS * s, M.NS * (s + 1))
        if frac == 0.0:
            x_want[sl], Phi[sl, sl], Qd[sl, sl] = M.propagate_segment(x[sl], dt, p)
        else:
            x_want[sl], Phi[sl, sl], Qd[sl, sl] = M.propagate_segment(x[sl], dt, p, gn[s], frac, p.gyr_var_rad2_s2[s])
    Qd[2 * M.NS:, 2 * M.NS:] = p.mount_psd_rad2_s * dt * np.eye(N_EXTRA)    # random walk of the extra states
    P_want = Phi @ P @ Phi.T + Qd
    xk, Pk = x.copy(), P.copy()
    K._predict(xk, Pk, dt, 2, K.pack_params(p, 9.81), gn, fr)
    np.testing.assert_allclose(xk, x_want, rtol=0, atol=1e-14)
    np.testing.assert_allclose(Pk, P_want, rtol=1e-11, atol=1e-15)
    assert np.array_equal(Pk, Pk.T)
    np.testing.assert_allclose(Pk[2 * M.NS:, 2 * M.NS:], P[2 * M.NS:, 2 * M.NS:]
                               + p.mount_psd_rad2_s * dt * np.eye(N_EXTRA), rtol=0, atol=1e-18)   # constant states
    # the leading block does not depend on the extra states
    x20, P20 = x[:20].copy(), P[:20, :20].copy()
    K._predict(x20, P20, dt, 2, K.pack_params(p, 9.81), gn, fr)
    np.testing.assert_allclose(Pk[:20, :20], P20, rtol=1e-13, atol=1e-17)


def test_normalize_with_states_after_the_segments():
    rng = np.random.default_rng(2)
    n = 2 * M.NS + N_EXTRA
    x, P = _state(rng, n)
    x[6:10] *= 1.01
    x[16:20] *= 0.98
    T = np.eye(n)
    x_want = x.copy()
    for s in range(2):
        i = M.NS * s + M.IQ
        q = x[i:i + 4]
        nq = np.linalg.norm(q)
        T[i:i + 4, i:i + 4] = (np.eye(4) - np.outer(q, q) / nq ** 2) / nq
        x_want[i:i + 4] = q / nq
    P_want = T @ P @ T.T
    xk, Pk = x.copy(), P.copy()
    from_python(K._normalize)(xk, Pk, 2, np.empty(4))
    np.testing.assert_allclose(xk, x_want, atol=1e-15)
    np.testing.assert_allclose(Pk, P_want, rtol=1e-12, atol=1e-16)
    assert np.array_equal(Pk, Pk.T)


@pytest.mark.parametrize("n_extra", [N_EXTRA, 3])
@pytest.mark.parametrize("m", [3, 6, 7])
def test_update_with_states_after_the_segments(m, n_extra):
    rng = np.random.default_rng(3 + m)
    n = 2 * M.NS + n_extra
    x, P = _state(rng, n)
    H = np.zeros((7, n))
    H[:m, 6:10] = rng.normal(size=(m, 4))          # quaternion block
    H[:m, 16:20] = rng.normal(size=(m, 4))
    H[:m, 20:] = rng.normal(size=(m, n_extra))     # the extra states' columns (odd n too)
    H[0, 0] = H[0, 3] = 1.0                        # a selector row part
    R = np.zeros((7, 7))
    R[:m, :m] = np.diag(rng.uniform(1e-3, 1e-2, m))
    y = np.zeros(7)
    y[:m] = rng.normal(0.0, 0.05, m)
    x_want, P_want, _, S_want, nis_want = M.kf_update(x, P, y[:m], H[:m], R[:m, :m])
    xk, Pk = x.copy(), P.copy()
    S = np.zeros((7, 7))
    nis, ok = K._update(xk, Pk, y, H, R, m, S, np.inf, np.empty((3, 7, n)), np.empty((2, 7, 7)), np.empty((2, 7)),
                        np.empty((7, n), np.int64), np.empty(7, np.int64))
    assert ok
    assert nis == pytest.approx(nis_want, rel=1e-10)
    np.testing.assert_allclose(S[:m, :m], S_want, rtol=1e-12)
    np.testing.assert_allclose(xk, x_want, rtol=0, atol=1e-13)
    np.testing.assert_allclose(Pk, P_want, rtol=1e-9, atol=1e-14)
    # symmetric up to rounding (the kernel symmetrises before its periodic Cholesky test)
    np.testing.assert_allclose(Pk, Pk.T, rtol=0, atol=2e-15 * np.abs(Pk).max())
    from_python(K._symmetrize)(Pk)
    assert np.array_equal(Pk, Pk.T)


def _walk_camera(F=900, seed=0):
    """A camera watching a swinging leg: three markers with anisotropic (depth) noise and
    full covariances, some markers and whole frames missing, segment orientations sampled
    at 100 Hz (the hip GLS slerps them to the frame times)."""
    rng = np.random.default_rng(seed)
    t_f = np.arange(F) / 30.0
    q_wc = quat_from_rotvec([0.3, -0.2, 1.1])
    p_wc = np.array([0.5, -2.0, -0.6])
    R_wc = quat_to_matrix(q_wc)
    t_q = np.arange(int(F / 30.0 * 100)) / 100.0
    ph = 2 * np.pi * 1.0 * t_q
    q_t = quat_from_rotvec(np.stack([0.1 * np.sin(ph), 1.4 + 0.4 * np.sin(ph), 0.05 * np.cos(ph)], axis=1))
    q_s = quat_from_rotvec(np.stack([0.05 * np.cos(ph), 1.2 + 0.6 * np.sin(ph + 0.5), 0 * ph], axis=1))
    hip = np.stack([0.8 * t_q, 0.2 + 0 * t_q, -0.9 + 0.02 * np.sin(2 * ph)], axis=1)
    joints_w = joint_positions(hip, q_t, q_s, 0.42, 0.43)
    idx = np.searchsorted(t_q, t_f).clip(0, t_q.shape[0] - 1)
    joints_c = (joints_w[idx] - p_wc) @ R_wc
    cov = np.zeros((F, 3, 3, 3))
    for j in range(3):
        A = rng.normal(0.0, 0.004, (F, 3, 3))
        cov[:, j] = A @ np.swapaxes(A, 1, 2) + np.diag([1e-5, 1e-5, 1.6e-3])
    sig = np.sqrt(np.stack([np.diagonal(cov[:, j], axis1=1, axis2=2) for j in range(3)], axis=1))
    meas = joints_c + sig * rng.standard_normal(joints_c.shape)
    miss = rng.random((F, 3)) < 0.08
    meas[miss] = np.nan
    cov[rng.random((F, 3)) < 0.03] = np.nan
    meas[100:130] = np.nan                                   # the camera loses the leg for 1 s
    cov[200:205, 1:] = np.nan                                # hip only (no covariance for the others)
    cam = CameraJoints(t_f, meas, meas.copy(), cov, np.full((F, 3, 2), np.nan))
    return cam, q_wc, p_wc, q_t, q_s, t_q, joints_w


def _same(a, b, atol):
    assert np.array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_allclose(np.nan_to_num(a), np.nan_to_num(b), rtol=0, atol=atol)


@pytest.mark.parametrize("with_orientations", [False, True])
def test_hip_camera_frames_numba_matches_numpy(with_orientations):
    cam, q_wc, p_wc, q_t, q_s, t_q, _ = _walk_camera()
    args = (q_t, q_s, t_q, (0.42, 0.43)) if with_orientations else ()
    t1, h1, c1 = hip_camera_frames(cam, q_wc, p_wc, *args, backend="numba")
    t2, h2, c2 = hip_camera_frames(cam, q_wc, p_wc, *args, backend="numpy")
    np.testing.assert_array_equal(t1, t2)
    assert np.isfinite(h1).all(axis=1).sum() > 700 and np.isnan(h1[110]).all()
    _same(h1, h2, 1e-12)
    _same(c1, c2, 1e-15)                                     # m^2, entries ~1e-4


def test_refine_joints_numba_matches_numpy():
    cam, q_wc, p_wc, q_t, q_s, t_q, joints_w = _walk_camera(seed=4)
    rng = np.random.default_rng(5)
    chain = joints_w + rng.normal(0.0, 0.01, joints_w.shape)  # the chain's joints, 1 cm off
    chain[50:60] = np.nan
    for floor in (0.0, 1e-5):
        a = refine_joints_with_camera(t_q, chain, cam, q_wc, p_wc, 1e-4, floor, backend="numba")
        b = refine_joints_with_camera(t_q, chain, cam, q_wc, p_wc, 1e-4, floor, backend="numpy")
        _same(a, b, 1e-12)
        assert np.nanmax(np.abs(a - chain)) > 1e-3               # the correction does something
    with pytest.raises(ValueError):
        refine_joints_with_camera(t_q, chain, cam, q_wc, p_wc, 1e-4, backend="fortran")


def test_interp_quats_numba_matches_quat_slerp():
    from legtrack.fusion.chain import interp_quats
    rng = np.random.default_rng(7)
    n = 400
    q = rng.normal(size=(n, 4)) * rng.uniform(0.5, 2.0, (n, 1))  # not unit
    q[50] = q[49] * 3.0                                          # same rotation (the small-angle branch)
    q[80] = -q[79]                                               # sign flip (shortest path)
    q[120] = q[119] + 1e-9                                       # nearly equal
    t_src = np.cumsum(rng.uniform(0.005, 0.02, n))
    t_dst = np.sort(rng.uniform(t_src[0] - 0.1, t_src[-1] + 0.1, 3000))
    t_dst[:3] = t_src[[49, 79, 119]] + 1e-4
    a = interp_quats(t_src, q, t_dst, backend="numba")
    b = interp_quats(t_src, q, t_dst, backend="numpy")
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-15)
    q[10] = 0.0
    with pytest.raises(ValueError):
        interp_quats(t_src, q, t_dst)                            # the reference's zero-norm error


def test_joint_positions_rotate_the_segment_axis_like_quat_rotate():
    from legtrack.rotations import quat_rotate
    rng = np.random.default_rng(8)
    n = 500
    hip = rng.normal(size=(n, 3))
    hip[7] = np.nan
    q_t = rng.normal(size=(n, 4))
    q_t /= np.linalg.norm(q_t, axis=1, keepdims=True)
    q_s = rng.normal(size=(n, 4)) * 1.3                      # not unit: the same formula either way
    got = joint_positions(hip, q_t, q_s, 0.42, 0.43)
    knee = hip + quat_rotate(q_t, np.tile([-0.42, 0.0, 0.0], (n, 1)))
    ankle = knee + quat_rotate(q_s, np.tile([-0.43, 0.0, 0.0], (n, 1)))
    _same(got, np.stack([hip, knee, ankle], axis=1), 1e-14)


def test_interp_points_numba_matches_numpy():
    """Bit for bit, on sources with missing and non-finite rows, repeated times and
    unsorted or NaN targets, for gap limits from tight to none."""
    from legtrack.fusion.chain import interp_points
    rng = np.random.default_rng(9)
    for trial in range(120):
        M = int(rng.integers(2, 60))
        ts = np.sort(rng.uniform(0.0, 10.0, M))
        if trial % 3 == 0:
            ts[rng.integers(0, M - 1)] = ts[rng.integers(0, M)]
            ts = np.sort(ts)                                 # a repeated time
        ps = rng.normal(size=(M, 3))
        ps[rng.random(M) < 0.1] = np.nan
        if trial % 5 == 0:
            ps[rng.integers(0, M), 1] = np.inf
        td = np.concatenate([np.sort(rng.uniform(-1.0, 11.0, 100)), rng.uniform(-1.0, 11.0, 50), ts, [np.nan]])
        for gap in (0.3, 1.0, 50.0):
            a = interp_points(ts, ps, td, gap)
            b = interp_points(ts, ps, td, gap, backend="numpy")
            assert np.array_equal(a, b, equal_nan=True), (trial, gap)
    assert np.isfinite(a).any() and np.isnan(a).any()
