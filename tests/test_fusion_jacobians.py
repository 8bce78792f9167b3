"""Analytic Jacobians of the process and measurement models against central differences."""
from __future__ import annotations

import numpy as np
import pytest

from legtrack.fusion import FusionParams
from legtrack.fusion import model as M
from legtrack.rotations import quat_from_rotvec


def _fd(fun, x, eps=1e-6):
    y0 = fun(x)
    J = np.zeros((y0.shape[0], x.shape[0]))
    for i in range(x.shape[0]):
        d = np.zeros_like(x)
        d[i] = eps
        J[:, i] = (fun(x + d) - fun(x - d)) / (2 * eps)
    return J


def _state(rng, nseg=2):
    x = np.zeros(10 * nseg)
    for s in range(nseg):
        x[10 * s:10 * s + 3] = 3.0 * rng.normal(size=3)
        x[10 * s + 3:10 * s + 6] = 0.02 * rng.normal(size=3)
        # non-unit on purpose: the quadratic forms must hold off the sphere too
        x[10 * s + 6:10 * s + 10] = quat_from_rotvec(rng.normal(size=3)) * (1.0 + 0.1 * rng.normal())
    return x


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rotated_vector_jacobians(seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    v = rng.normal(size=3)
    np.testing.assert_allclose(M.drot_dq(q, v), _fd(lambda qq: M.rot(qq, v), q), atol=1e-8)
    np.testing.assert_allclose(M.drot_t_dq(q, v), _fd(lambda qq: M.rot_t(qq, v), q), atol=1e-8)
    qu = q / np.linalg.norm(q)
    np.testing.assert_allclose(M.rot(qu, v), M._rotmat(qu) @ v, atol=1e-12)


@pytest.mark.parametrize("w", [np.zeros(3), np.array([1e-7, 0.0, -2e-7]), np.array([3.0, -1.0, 7.0])])
def test_increment_jacobian(w):
    dt = 0.011
    _, D = M.delta_quat(w, dt)
    np.testing.assert_allclose(D, _fd(lambda ww: M.delta_quat(ww, dt)[0], w, eps=1e-5), atol=1e-9)


@pytest.mark.parametrize("frac, lead_s", [(0.0, 0.0), (0.5, 0.0), (0.8, 0.0), (0.75, 0.0025), (0.3, 0.004)])
def test_process_jacobian_is_the_flow_map_jacobian(frac, lead_s):
    rng = np.random.default_rng(3)
    x = _state(rng, 1)
    g = rng.normal(size=3) * 2
    p = FusionParams.default()
    _, Phi, Qd = M.propagate_segment(x, 0.013, p, g, frac, (1e-4, 2e-4, 3e-4), lead_s)
    J = _fd(lambda xx: M.propagate_segment(xx, 0.013, p, g, frac, (1e-4, 2e-4, 3e-4), lead_s)[0], x)
    np.testing.assert_allclose(Phi, J, atol=1e-8)
    np.testing.assert_allclose(Qd, Qd.T, atol=1e-15)
    assert np.min(np.linalg.eigvalsh(Qd)) > -1e-15


def test_process_noise_counts_the_lookahead_increment_once():
    """Cross-covariance of q and w from the rate's random walk: sw dt (1/2 - k) J with
    k = frac + lead/dt (docs/model.md): zero for one whole step with the next sample known,
    the paper's sw dt/2 J without lookahead; the same as a Monte Carlo of the increment."""
    x = _state(np.random.default_rng(4), 1)
    x[6:10] /= np.linalg.norm(x[6:10])
    p = FusionParams.default()
    dt = 0.01
    _, _, Q0 = M.propagate_segment(x, dt, p)
    _, D = M.delta_quat(x[:3], dt)
    Jq = M.qleft(x[6:10]) @ D
    np.testing.assert_allclose(Q0[6:10, 0:3], p.rate_psd_rad2_s3 * dt / 2 * Jq, rtol=1e-12)
    _, _, Qh = M.propagate_segment(x, dt, p, x[:3] + x[3:6], 0.5)
    np.testing.assert_allclose(Qh[6:10, 0:3], 0.0, atol=1e-15)
    # two steps splitting one sample interval: the second's k includes the first's weight
    _, _, Q2 = M.propagate_segment(x, dt / 2, p, x[:3] + x[3:6], 0.75, lead_s=0.25 * dt / 2)
    _, D2 = M.delta_quat(0.25 * x[:3] + 0.75 * x[:3], dt / 2)
    k = 0.75 + 0.25
    np.testing.assert_allclose(Q2[6:10, 0:3], p.rate_psd_rad2_s3 * dt / 2 * (0.5 - k) * (M.qleft(x[6:10]) @ D2),
                               rtol=1e-12)
    # Monte Carlo of the scalar angle error int B - k dt B(dt) against B(dt)
    rng = np.random.default_rng(0)
    n, sw, kap = 400, 2.0, 0.3
    inc = rng.normal(size=(20000, n)) * np.sqrt(sw * dt / n)
    B = np.cumsum(inc, axis=1)
    ang = B.sum(axis=1) * dt / n - kap * dt * B[:, -1]
    np.testing.assert_allclose(np.mean(ang * B[:, -1]), sw * dt * dt * (0.5 - kap), rtol=0.05)
    np.testing.assert_allclose(np.var(ang), sw * dt ** 3 * (1 / 3 - kap + kap ** 2), rtol=0.05)


def test_knee_constraint_jacobian():
    rng = np.random.default_rng(4)
    x = _state(rng)
    f, dw, r = rng.normal(size=(2, 3)) * 5, rng.normal(size=(2, 3)) * 20, rng.normal(size=(2, 3)) * 0.2
    y, H = M.meas2(x, f, dw, r)
    np.testing.assert_allclose(H, _fd(lambda xx: -M.meas2(xx, f, dw, r)[0], x), atol=1e-7)
    # h = 0 when both IMUs see the same knee acceleration: same orientation, consistent inputs.
    x2 = x.copy()
    x2[16:20] = x2[6:10] = quat_from_rotvec([0.2, 0.3, 0.1])
    a0, _ = M.knee_lever_acc(x2[0:3], dw[0], f[0], r[0])
    f1 = a0 - (np.cross(x2[10:13], np.cross(x2[10:13], r[1])) + np.cross(dw[1], r[1]))
    y2, _ = M.meas2(x2, np.array([f[0], f1]), dw, r)
    np.testing.assert_allclose(y2, 0.0, atol=1e-12)


@pytest.mark.parametrize("pose", [False, True])
@pytest.mark.parametrize("mount", [False, True])
@pytest.mark.parametrize("kind", [1, 2, 3, 4])
def test_camera_measurement_jacobian(kind, mount, pose):
    rng = np.random.default_rng(5 + kind)
    x = _state(rng)
    if mount:   # the four mounting states after the segment blocks, a few degrees
        x = np.concatenate([x, 0.08 * rng.normal(size=4)])
    if pose:    # the three camera-pose states last, a few degrees
        x = np.concatenate([x, 0.06 * rng.normal(size=3)])
    Rcw = M._rotmat(quat_from_rotvec([0.3, 1.0, 0.2]))
    A = rng.normal(size=(2, 3, 3))
    z = rng.normal(size=6)
    y, H = M.meas3(x, kind, z, Rcw, A)
    assert y.shape == (6 if kind == 3 else 3,)
    np.testing.assert_allclose(H, _fd(lambda xx: -M.meas3(xx, kind, z, Rcw, A)[0], x), atol=1e-7)
    if mount:
        assert np.any(H[:, 20:24] != 0.0)
    if pose:
        assert M.camera_pose_offset(x.shape[0]) == x.shape[0] - 3
        assert np.all(np.abs(H[:, -3:]).sum(axis=0) > 0.0)


def _kernel_meas3(x, kind, z, Rcw, A):
    from legtrack._jit import from_python
    from legtrack.fusion import _kernel as K
    n = x.shape[0]
    mo, co = from_python(K._offsets)(n, 2)
    yc, Hc = np.zeros(6), np.zeros((6, n))
    m = from_python(K.meas3)(x, kind, z, A, Rcw, 2, mo, yc, Hc, np.zeros((2, 3)), np.zeros((2, 3, 2)), np.empty(3),
                             np.empty(3), np.empty((3, 4)), co, np.empty((3, 3)), np.empty(3), np.empty((3, 3)))
    return yc[:m], Hc[:m]


@pytest.mark.parametrize("n", [20, 23, 24, 27])
@pytest.mark.parametrize("kind", [1, 3, 4])
def test_camera_measurement_kernel_twin(kind, n):
    """The numba measurement 3 equals the reference for every state layout."""
    rng = np.random.default_rng(40 + kind + n)
    x = np.concatenate([_state(rng), 0.07 * rng.normal(size=n - 20)])
    Rcw = M._rotmat(quat_from_rotvec([0.3, 1.0, 0.2]))
    A = rng.normal(size=(2, 3, 3))
    z = rng.normal(size=6)
    y, H = M.meas3(x, kind, z, Rcw, A)
    yk, Hk = _kernel_meas3(x, kind, z, Rcw, A)
    np.testing.assert_allclose(yk, y, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Hk, H, rtol=0, atol=1e-12)


@pytest.mark.parametrize("delta", [(0.0, 0.0, 0.0), (0.03, -0.02, 0.01), (0.5, -0.9, 0.3)])
def test_camera_pose_rotation_is_the_corrected_pose(delta):
    """``R(delta)^T g`` is the rotation of the corrected pose's quaternion (exact, any size),
    ``|delta|`` the angle to third order, and its Jacobian matches central differences."""
    from legtrack.rotations import quat_conj, quat_rotate
    d = np.array(delta)
    g = np.array([0.3, -0.4, 0.2])
    r, dr = M.camera_pose_rotation(d, g)
    qc = M.q_camera_pose_correction(d)
    np.testing.assert_allclose(r, quat_rotate(quat_conj(qc), g), atol=1e-14)
    np.testing.assert_allclose(dr, _fd(lambda dd: M.camera_pose_rotation(dd, g)[0], d), atol=1e-9)
    angle = 2.0 * np.arccos(min(1.0, qc[0]))
    assert abs(angle - np.linalg.norm(d)) <= np.linalg.norm(d) ** 3 / 12 + 1e-15
    # at zero the Jacobian is [g]x: R(delta)^T g = g - delta x g to first order
    if not np.any(d):
        np.testing.assert_allclose(dr, M.skew(g), atol=1e-15)


@pytest.mark.parametrize("theta", [(0.0, 0.0), (0.05, -0.02), (-0.3, 0.4)])
def test_mount_direction_is_a_unit_vector_with_its_jacobian(theta):
    from legtrack.rotations import quat_rotate
    u, du = M.mount_direction(np.array(theta))
    assert abs(np.linalg.norm(u) - 1.0) < 1e-15
    np.testing.assert_allclose(du, _fd(lambda t: M.mount_direction(t)[0], np.array(theta)), atol=1e-9)
    # the orientation correction takes the segment axis onto u ...
    q = M.q_segment0_segment(np.array([theta]))[0]
    np.testing.assert_allclose(quat_rotate(q, np.array([1.0, 0.0, 0.0])), u, atol=1e-12)
    # ... and is, to first order, a rotation by t_y about y and t_z about z
    if max(abs(t) for t in theta) < 0.1:
        rv = 2.0 * q[1:] / q[0]
        np.testing.assert_allclose(rv, [0.0, theta[0], theta[1]], atol=2e-3)


def test_prediction_keeps_the_mounting_states_constant():
    rng = np.random.default_rng(12)
    x = np.concatenate([_state(rng), [0.01, -0.02, 0.03, 0.04]])
    x[6:10] /= np.linalg.norm(x[6:10])
    x[16:20] /= np.linalg.norm(x[16:20])
    P = np.eye(24) * 1e-3
    p = FusionParams.default()
    xn, Pn = M.predict(x, P, 0.01, p)
    np.testing.assert_array_equal(xn[20:], x[20:])
    np.testing.assert_allclose(np.diag(Pn)[20:], 1e-3 + p.mount_psd_rad2_s * 0.01, rtol=1e-12)
    x20, P20 = M.predict(x[:20], P[:20, :20], 0.01, p)
    np.testing.assert_allclose(xn[:20], x20, atol=1e-15)
    np.testing.assert_allclose(Pn[:20, :20], P20, atol=1e-15)
    assert M.mount_offset(24) == 20 and M.mount_offset(20) == -1 and M.mount_offset(10) == -1
    assert M.mount_offset(27) == 20 and M.mount_offset(23) == -1 and M.mount_offset(12) == 10
    assert M.camera_pose_offset(27) == 24 and M.camera_pose_offset(23) == 20
    assert M.camera_pose_offset(24) == -1 and M.camera_pose_offset(20) == -1 and M.camera_pose_offset(10) == -1


def test_prediction_keeps_the_camera_pose_states_constant_with_their_own_psd():
    rng = np.random.default_rng(13)
    x = np.concatenate([_state(rng), [0.01, -0.02, 0.03, 0.04], [0.02, -0.01, 0.005]])
    x[6:10] /= np.linalg.norm(x[6:10])
    x[16:20] /= np.linalg.norm(x[16:20])
    P = np.eye(27) * 1e-3
    p = FusionParams.default().with_(camera_pose_psd_rad2_s=1e-5)
    xn, Pn = M.predict(x, P, 0.01, p)
    np.testing.assert_array_equal(xn[20:], x[20:])
    np.testing.assert_allclose(np.diag(Pn)[20:24], 1e-3 + p.mount_psd_rad2_s * 0.01, rtol=1e-12)
    np.testing.assert_allclose(np.diag(Pn)[24:], 1e-3 + 1e-5 * 0.01, rtol=1e-12)
    from legtrack.fusion import _kernel as K
    from legtrack.fusion.layout import pack_params
    xk, Pk = x.copy(), P.copy()
    K._predict(xk, Pk, 0.01, 2, pack_params(p, 9.81), np.zeros((2, 3)), np.zeros(2))
    np.testing.assert_allclose(xk, xn, rtol=0, atol=1e-14)
    np.testing.assert_allclose(Pk, Pn, rtol=0, atol=1e-14)


def test_gyro_measurement_jacobian_and_sign_alignment():
    rng = np.random.default_rng(9)
    x = _state(rng)
    qn = -x[6:10] / np.linalg.norm(x[6:10])        # the same rotation with the other sign
    y, H = M.meas1(x, 0, np.ones(3), qn, True)
    np.testing.assert_allclose(H, _fd(lambda xx: -M.meas1(xx, 0, np.ones(3), qn, True)[0], x), atol=1e-8)
    # the flipped q_nabla is aligned with the state: the innovation is small, not ~2|q|
    assert np.linalg.norm(y[3:]) < 0.2


def test_normalisation_maps_covariance_to_the_tangent_plane():
    rng = np.random.default_rng(10)
    x = _state(rng)
    A = rng.normal(size=(20, 20))
    P = A @ A.T
    xn, Pn = M.normalize(x, P)
    for s in range(2):
        q = xn[10 * s + 6:10 * s + 10]
        assert abs(np.linalg.norm(q) - 1.0) < 1e-15
        np.testing.assert_allclose(Pn[10 * s + 6:10 * s + 10] .T @ q, 0.0, atol=1e-10)


def test_camera_covariance_is_the_linear_map_of_the_joint_covariances():
    from legtrack.fusion import camera_measurement
    from legtrack.fusion.ekf import camera_measurements
    rng = np.random.default_rng(12)
    p = rng.normal(size=(3, 3))
    C = np.empty((3, 3, 3))
    for j in range(3):
        A = rng.normal(size=(3, 3)) * 0.01
        C[j] = A @ A.T
    params = FusionParams.default().with_(camera_var_floor_m2=0.0, camera_cov_scale=1.0)
    I, Z = np.eye(3), np.zeros((3, 3))
    maps = {3: np.block([[-I, I, Z], [Z, -I, I]]), 1: np.block([[-I, I, Z]]), 2: np.block([[Z, -I, I]]),
            4: np.block([[-I, Z, I]])}
    missing = {3: None, 1: 2, 2: 0, 4: 1}
    Cfull = np.zeros((9, 9))
    for j in range(3):
        Cfull[3 * j:3 * j + 3, 3 * j:3 * j + 3] = C[j]
    for kind, A in maps.items():
        pp, CC = p.copy(), C.copy()
        if missing[kind] is not None:
            pp[missing[kind]] = np.nan
            CC[missing[kind]] = np.nan
        k, z, R = camera_measurement(pp, CC, params)
        m = A.shape[0]
        assert k == kind
        np.testing.assert_allclose(z[:m], A @ p.reshape(9), atol=1e-15)
        np.testing.assert_allclose(R[:m, :m], A @ Cfull @ A.T, atol=1e-15)
    kinds, _, _ = camera_measurements(np.full((2, 3, 3), np.nan), np.full((2, 3, 3, 3), np.nan), params)
    assert list(kinds) == [0, 0]
