"""The EKF's mathematics in plain NumPy: the readable reference implementation.

Everything here has a twin in :mod:`legtrack.fusion._kernel` (numba, explicit loops);
``tests/test_fusion.py::test_numba_and_numpy_agree_over_a_session`` checks that they agree to
1e-9 over a whole session.
Equation numbers are the paper's (written ``eq. N``, as in the kernel, so that grep finds
both twins); derivations are in ``docs/model.md``. The state of eq. 5 and every other
layout: :mod:`legtrack.fusion.layout`.

Conventions: Hamilton quaternions ``[w, x, y, z]``; ``q = q_world_sensor``;
``L(p) q = p * q`` and ``Rr(q) p = p * q``. ``rot(q) v`` is the *quadratic form*
``q * [0, v] * conj(q)`` (equal to ``R(q) v`` for unit ``q``), whose Jacobian in ``q``
is :func:`drot_dq`.
"""
from __future__ import annotations

import numpy as np

from ..imu.gradient_descent import gd_step as _gd_step
from .layout import (H_COV_NEGATIVE, H_COV_NOT_PD, H_GAP, H_NIS, H_NONFINITE, H_QUAT_NORM, HEALTH_REASONS,  # noqa: F401
                     IB, IQ, IW, NC, NM, NS, RATE_MAX, camera_pose_offset, mount_offset, n_segments,
                     state_size)

DOWN_SPECIFIC_FORCE = np.array([0.0, 0.0, -1.0])  # direction of the specific force at rest, NED


def skew(v) -> np.ndarray:
    """``[v]x`` with ``[v]x u = v x u``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def qleft(p) -> np.ndarray:
    """``L(p)``: ``p * q = L(p) q``."""
    w, x, y, z = p
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


def qright(q) -> np.ndarray:
    """``Rr(q)``: ``p * q = Rr(q) p``."""
    w, x, y, z = q
    return np.array([[w, -x, -y, -z], [x, w, z, -y], [y, -z, w, x], [z, y, -x, w]])


def rot(q, v) -> np.ndarray:
    """``q * v * conj(q)`` as the quadratic form ``(w^2 - |u|^2) v + 2 (u.v) u + 2 w u x v``."""
    w, u = q[0], q[1:]
    return (w * w - u @ u) * v + 2.0 * (u @ v) * u + 2.0 * w * np.cross(u, v)


def rot_t(q, v) -> np.ndarray:
    """``conj(q) * v * q`` (the world->sensor map ``R(q)^T v`` for unit ``q``)."""
    return rot(q * np.array([1.0, -1.0, -1.0, -1.0]), v)


def drot_dq(q, v) -> np.ndarray:
    """``d rot(q, v) / dq``, shape (3, 4) (docs/model.md, "Jacobian of a rotated vector")."""
    w, u = q[0], q[1:]
    J = np.empty((3, 4))
    J[:, 0] = 2.0 * (w * v + np.cross(u, v))
    J[:, 1:] = 2.0 * ((u @ v) * np.eye(3) + np.outer(u, v) - np.outer(v, u) - w * skew(v))
    return J


def drot_t_dq(q, v) -> np.ndarray:
    """``d rot_t(q, v) / dq``, shape (3, 4)."""
    J = drot_dq(q * np.array([1.0, -1.0, -1.0, -1.0]), v)
    J[:, 1:] *= -1.0
    return J


def delta_quat(w, dt):
    """Exact increment ``exp([0, w dt / 2])`` for a constant rate, and its Jacobian in ``w``.

    Returns ``delta (4,)`` and ``d delta / d w (4, 3)``. Near zero rate the series
    ``sin(n h)/n = h (1 - (n h)^2 / 6)`` (``h = dt / 2``) is used.
    """
    h = 0.5 * dt
    n = float(np.sqrt(w @ w))
    th = n * h
    D = np.empty((4, 3))
    if th < 1e-5:
        c = 1.0 - 0.5 * th * th
        f = h * (1.0 - th * th / 6.0)          # sin(n h) / n
        g = -h * h * h / 3.0                    # f'(n) / n
        dc = -h * h * w                         # d cos(n h) / dw = -h sin(nh)/n * w
    else:
        c, s = np.cos(th), np.sin(th)
        f = s / n
        g = (h * c * n - s) / (n ** 3)
        dc = -h * f * w
    delta = np.concatenate([[c], f * w])
    D[0] = dc
    D[1:] = f * np.eye(3) + g * np.outer(w, w)
    return delta, D


def propagate_segment(xs, dt, p, gyr_next=None, frac=0.0, gyr_var=(0.0, 0.0, 0.0), lead_s=0.0):
    """Process model (eq. 2, eq. 3, eq. 4; eq. 6) over ``dt`` for one segment block.

    The quaternion is propagated exactly (``q * exp(w_eff dt / 2)``) with the rate
    ``w_eff = (1 - frac) w + frac (gyr_next - b)``: ``frac = 0`` is the pure process model
    (constant rate over the step); with the segment's next gyro sample known
    (``gyr_next``), ``frac`` is the position of the step's midpoint between the previous
    and the next sample, i.e. the rate is interpolated linearly between the samples
    (trapezoidal integration; docs/model.md, "Gyro-aided propagation").

    ``lead_s`` (s): the weight the earlier steps since the segment's previous sample already
    put on ``gyr_next`` (the sum of their ``frac * dt``); the process noise then counts the
    rate increments that the lookahead has already integrated only once.

    Returns ``x_new (10,)``, ``Phi (10, 10)`` (Jacobian of the discrete flow map) and
    ``Qd (10, 10)`` (discretised process noise, Van Loan's closed form; docs/model.md).
    """
    w, b, q = xs[IW:IW + 3], xs[IB:IB + 3], xs[IQ:IQ + 4]
    if gyr_next is None:
        frac = 0.0
        gyr_next = np.zeros(3)
    w_eff = (1.0 - frac) * w + frac * (np.asarray(gyr_next, float) - b)
    delta, D = delta_quat(w_eff, dt)
    qn = qleft(q) @ delta
    e = np.exp(-dt / p.bias_tau_s)
    x_new = np.concatenate([w, e * b, qn])
    Phi = np.eye(NS)
    Phi[IB:IB + 3, IB:IB + 3] *= e
    Phi[IQ:IQ + 4, IQ:IQ + 4] = qright(delta)
    Jq = qleft(q) @ D
    Jqw = (1.0 - frac) * Jq
    Phi[IQ:IQ + 4, IW:IW + 3] = Jqw
    Phi[IQ:IQ + 4, IB:IB + 3] = -frac * Jq
    Qd = np.zeros((NS, NS))
    sw = p.rate_psd_rad2_s3
    Qd[IW:IW + 3, IW:IW + 3] = sw * dt * np.eye(3)
    # The rate's random-walk increment B over the step, as far as the mean already used it:
    # the lookahead put weight k = frac dt + lead_s on the next gyro sample (which contains
    # B): q's error is int B - k B(dt), w's is B(dt) (docs/model.md, "Covariance over the step").
    kap = frac + (lead_s / dt if dt > 0 else 0.0)
    Qd[IQ:IQ + 4, IW:IW + 3] = sw * dt * (0.5 - kap) * Jq
    Qd[IW:IW + 3, IQ:IQ + 4] = sw * dt * (0.5 - kap) * Jq.T
    qhat = qn / np.sqrt(qn @ qn)
    Qd[IQ:IQ + 4, IQ:IQ + 4] = (sw * dt * (1.0 / 3.0 - kap + kap * kap) * (Jq @ Jq.T)
                               + frac * frac * (Jq * np.asarray(gyr_var, float)) @ Jq.T
                               + p.quat_psd_1_s * dt * (np.eye(4) - np.outer(qhat, qhat)))
    Qd[IB:IB + 3, IB:IB + 3] = p.bias_psd_rad2_s3 * 0.5 * p.bias_tau_s * (1.0 - e * e) * np.eye(3)
    return x_new, Phi, Qd


def mount_direction(theta):
    """Unit direction of the segment's long axis in the WRITTEN segment frame, turned by the
    mounting states ``theta = (t_y, t_z)`` (rad), and its Jacobian.

    ``w = [1, t_z, -t_y]`` (a rotation by ``t_y`` about y and ``t_z`` about z, to first
    order; gnomonic, so any direction of the front hemisphere is reachable and the length
    stays exact), ``u = w / |w|``, ``du/dtheta = (I - u u^T) / |w| dw/dtheta``.
    Returns ``u (3,)`` and ``du (3, 2)``.
    """
    w = np.array([1.0, theta[1], -theta[0]])
    nw = float(np.sqrt(w @ w))
    u = w / nw
    dw = np.array([[0.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    return u, (np.eye(3) - np.outer(u, u)) @ dw / nw


def mount_directions(theta) -> np.ndarray:
    """:func:`mount_direction` row by row: ``theta (N, 2)`` -> ``u (N, 3)``."""
    theta = np.atleast_2d(np.asarray(theta, float))
    w = np.stack([np.ones(theta.shape[0]), theta[:, 1], -theta[:, 0]], axis=1)
    return w / np.linalg.norm(w, axis=1, keepdims=True)


def q_segment0_segment(theta) -> np.ndarray:
    """``(N, 4)`` rotation from the corrected segment frame to the written one: the shortest
    rotation taking ``[1, 0, 0]`` to :func:`mount_direction` (``theta (N, 2)``)."""
    u = mount_directions(theta)
    q = np.stack([1.0 + u[:, 0], np.zeros(u.shape[0]), -u[:, 2], u[:, 1]], axis=1)   # [1 + e.u, e x u]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def lookahead_fraction(t0, t1, t_last, t_next) -> float:
    """Where the midpoint of the step ``[t0, t1]`` lies between a segment's previous
    sample ``t_last`` and its next one ``t_next`` (0..1; 0 when either is unknown)."""
    if t_last is None or t_next is None or not np.isfinite(t_last) or not np.isfinite(t_next) or t_next <= t_last:
        return 0.0
    return float(min(1.0, max(0.0, (0.5 * (t0 + t1) - t_last) / (t_next - t_last))))


def predict(x, P, dt, p, gyr_next=None, frac=None, lead=None):
    """Propagate the whole state and covariance over ``dt`` (eq. 22, eq. 23, eq. 24).

    The segments evolve independently, so ``Phi`` and ``Qd`` are block diagonal.
    ``gyr_next`` (nseg, 3) and ``frac`` (nseg,) give each segment's next gyro sample and
    the interpolation fraction, ``lead`` (nseg,) the lookahead weight already used since the
    segment's last sample (see :func:`propagate_segment`); ``None`` = constant rate.
    Returns new ``x``, ``P``.
    """
    n = x.shape[0]
    nseg = n_segments(n)
    x = x.copy()
    Phi = np.eye(n)           # mounting states (after the segment blocks): constant
    Qd = np.zeros_like(Phi)
    mo, co = mount_offset(n), camera_pose_offset(n)
    if mo >= 0:
        Qd[mo:mo + NM * nseg, mo:mo + NM * nseg] = p.mount_psd_rad2_s * dt * np.eye(NM * nseg)
    if co >= 0:           # the camera-pose states: constant, or a slow random walk
        Qd[co:co + NC, co:co + NC] = p.camera_pose_psd_rad2_s * dt * np.eye(NC)
    for s in range(nseg):
        sl = slice(NS * s, NS * (s + 1))
        if gyr_next is None or frac is None or frac[s] == 0.0:
            x[sl], Phi[sl, sl], Qd[sl, sl] = propagate_segment(x[sl], dt, p,
                                                               lead_s=0.0 if lead is None else lead[s])
        else:
            x[sl], Phi[sl, sl], Qd[sl, sl] = propagate_segment(x[sl], dt, p, gyr_next[s], frac[s],
                                                               p.gyr_var_rad2_s2[s],
                                                               0.0 if lead is None else lead[s])
    P = Phi @ P @ Phi.T + Qd
    return x, 0.5 * (P + P.T)


def normalize(x, P):
    """Normalise each quaternion and map ``P`` through the normalisation Jacobian
    ``J = (I - q^ q^T) / |q|`` (docs/model.md, "Normalisation")."""
    x, P = x.copy(), P.copy()
    n = x.shape[0]
    for s in range(n // NS):
        i = NS * s + IQ
        q = x[i:i + 4]
        nq = np.sqrt(q @ q)
        qh = q / nq
        J = (np.eye(4) - np.outer(qh, qh)) / nq
        T = np.eye(n)
        T[i:i + 4, i:i + 4] = J
        P = T @ P @ T.T
        x[i:i + 4] = qh
    return x, 0.5 * (P + P.T)


def health_check(x, P, chol: bool = False) -> np.ndarray:
    """Filter health after an event: reason bits per segment, ``(nseg,)`` int (0 = healthy).

    Cheap checks: every state entry and diagonal variance finite, rates and biases below
    ``RATE_MAX`` (``H_NONFINITE``), the
    diagonal ``>= -1e-12`` (``H_COV_NEGATIVE``), each quaternion of unit norm to 1e-6
    (``H_QUAT_NORM``). With ``chol`` (every ``health_chol_every`` events) and the cheap checks
    passed: a Cholesky attempt of ``P + 1e-9 I`` (the quaternion blocks are singular along
    ``q`` by construction); its failure sets ``H_COV_NOT_PD`` on every segment. The
    camera-pose states count as every segment's.
    """
    nseg = n_segments(x.shape[0])
    mo = mount_offset(x.shape[0])
    co = camera_pose_offset(x.shape[0])
    d = np.diag(P)
    fail = np.zeros(nseg, np.int64)
    for s in range(nseg):
        sl = np.r_[NS * s:NS * (s + 1)]
        if mo >= 0:     # a segment's mounting states count as its own
            sl = np.r_[sl, mo + NM * s:mo + NM * (s + 1)]
        if co >= 0:
            sl = np.r_[sl, co:co + NC]
        nonfin = ~(np.isfinite(x[sl]) & np.isfinite(d[sl]))
        with np.errstate(invalid="ignore"):
            nonfin[:IQ] |= np.abs(x[sl][:IQ]) > RATE_MAX
        if np.any(nonfin):
            fail[s] |= H_NONFINITE
        if np.any(~nonfin & (d[sl] < -1e-12)):
            fail[s] |= H_COV_NEGATIVE
        if not np.any(nonfin):
            q = x[NS * s + IQ:NS * s + IQ + 4]
            if abs(np.sqrt(q @ q) - 1.0) > 1e-6:
                fail[s] |= H_QUAT_NORM
    if np.any(fail) or not chol:
        return fail
    try:
        np.linalg.cholesky(P + 1e-9 * np.eye(P.shape[0]))
    except np.linalg.LinAlgError:
        fail[:] = H_COV_NOT_PD
    return fail


def kf_update(x, P, y, H, R):
    """Discrete EKF update (eq. 25, eq. 26) in Joseph form.

    ``K = P H^T S^-1``, ``S = H P H^T + R``, ``x+ = x + K y``,
    ``P+ = (I - K H) P (I - K H)^T + K R K^T``.
    Returns ``x, P, K, S, nis``.
    """
    U = P @ H.T
    S = H @ U + R
    S = 0.5 * (S + S.T)
    K = np.linalg.solve(S, U.T).T
    x = x + K @ y
    A = np.eye(P.shape[0]) - K @ H
    P = A @ P @ A.T + K @ R @ K.T
    nis = float(y @ np.linalg.solve(S, y))
    return x, 0.5 * (P + P.T), K, S, nis


def gd_step(q, gyr, acc, mag, field_world, dt, alpha, min_rate=0.0):
    """One gradient-descent step (eq. 9, eq. 10, eq. 11) from ``q`` (``q_world_sensor``, NED): the imu
    package's :func:`legtrack.imu.gradient_descent.gd_step` with the known field direction
    (the kernel calls the same package's compiled step). Objective and Jacobian in
    Madgwick's form (docs/model.md, section 4); ``mu = alpha max(|w|, min_rate) dt / 2``.
    Without a usable magnetometer (NaN or zero) only gravity is used."""
    return _gd_step(q, gyr, acc, mag, field_world, dt, alpha, min_rate_rad_s=min_rate)


def quat_from_two_unit(a, b) -> np.ndarray:
    """Shortest rotation taking unit ``a`` to unit ``b`` (``rot(q, a) = b``); for
    antiparallel vectors a half turn about an axis perpendicular to ``a``."""
    d = float(a @ b)
    c = np.cross(a, b)
    if 1.0 + d < 1e-12:
        k = int(np.argmin(np.abs(a)))
        e = np.zeros(3)
        e[k] = 1.0
        ax = np.cross(a, e)
        return np.concatenate([[0.0], ax / np.sqrt(ax @ ax)])
    q = np.concatenate([[1.0 + d], c])
    return q / np.sqrt(q @ q)


def triad_measurement(q, acc, mag, field_world):
    """Static (TRIAD-like) orientation from one sample, used as ``q_nabla`` in the
    ``qnabla_mode = "triad"`` variant (docs/model.md).

    Gravity is matched exactly: ``q1 = q * conj(d)``, ``d`` the shortest rotation from the
    predicted up ``R(q)^T [0, 0, -1]`` to the measured ``acc / |acc|``; then the heading is
    turned about world down so that the horizontal part of ``R(q1) m`` points along the
    horizontal earth field. Without a magnetometer the heading of ``q`` is kept.
    """
    na = float(np.sqrt(acc @ acc))
    if not na > 0.0:
        return q.copy()
    up_pred = rot_t(q, DOWN_SPECIFIC_FORCE)
    up_pred = up_pred / np.sqrt(up_pred @ up_pred)
    d = quat_from_two_unit(up_pred, acc / na)
    q1 = qleft(q) @ (d * np.array([1.0, -1.0, -1.0, -1.0]))
    nm = float(np.sqrt(mag @ mag))
    if nm > 0.0 and np.isfinite(nm):
        mw = rot(q1, mag)
        mx, my = mw[0], mw[1]
        fx, fy = field_world[0], field_world[1]
        if mx * mx + my * my > 0.0 and fx * fx + fy * fy > 0.0:
            psi = np.arctan2(mx * fy - my * fx, mx * fx + my * fy)
            qz = np.array([np.cos(0.5 * psi), 0.0, 0.0, np.sin(0.5 * psi)])
            q1 = qleft(qz) @ q1
    return q1 / np.sqrt(q1 @ q1)


def meas1(x, seg, gyr, q_nabla, use_quat):
    """Measurement 1 (eq. 12, eq. 13) for one segment: ``h = [w + b, q]``.

    Returns ``(y, H)`` with the innovation ``y = z - h(x)`` (7,) or (3,) without the
    quaternion part, and ``H`` (m, n). ``q_nabla`` is sign-aligned with the state first.
    """
    n = x.shape[0]
    o = NS * seg
    m = 7 if use_quat else 3
    H = np.zeros((m, n))
    y = np.empty(m)
    for k in range(3):
        H[k, o + IW + k] = 1.0
        H[k, o + IB + k] = 1.0
    y[:3] = gyr - x[o + IW:o + IW + 3] - x[o + IB:o + IB + 3]
    if use_quat:
        q = x[o + IQ:o + IQ + 4]
        qz = q_nabla if q_nabla @ q >= 0 else -q_nabla
        for k in range(4):
            H[3 + k, o + IQ + k] = 1.0
        y[3:] = qz - q
    return y, H


def knee_lever_acc(w, dw, f, r):
    """Sensor-frame acceleration of the knee minus gravity: ``f + w x (w x r) + dw x r``
    and its Jacobian in ``w`` (3, 3)."""
    a = f + np.cross(w, np.cross(w, r)) + np.cross(dw, r)
    Jw = (w @ r) * np.eye(3) + np.outer(w, r) - 2.0 * np.outer(r, w)
    return a, Jw


def meas2(x, f, dw, r):
    """Measurement 2 (eq. 15, eq. 16, eq. 17, eq. 18: the knee constraint, in acceleration
    form; docs/model.md).

    ``h = rot(q_u, a_u) - rot(q_l, a_l)``, ``z = 0``, with ``a_s = f_s + w_s x (w_s x r_s)
    + dw_s x r_s``. ``f``, ``dw``, ``r`` are (2, 3): specific force, angular
    acceleration (inputs) and lever arm per segment. Returns ``(y (3,), H (3, n))``.
    """
    H = np.zeros((3, x.shape[0]))
    h = np.zeros(3)
    for s, sign in ((0, 1.0), (1, -1.0)):
        o = NS * s
        w, q = x[o + IW:o + IW + 3], x[o + IQ:o + IQ + 4]
        a, Jw = knee_lever_acc(w, dw[s], f[s], r[s])
        h += sign * rot(q, a)
        H[:, o + IQ:o + IQ + 4] = sign * drot_dq(q, a)
        H[:, o + IW:o + IW + 3] = sign * (_rotmat(q) @ Jw)
    return -h, H


def _rotmat(q) -> np.ndarray:
    """The quadratic-form matrix of :func:`rot` (``rot(q, v) = M v``)."""
    return np.column_stack([rot(q, e) for e in np.eye(3)])


# Which segment vectors a camera frame measures: kind -> list of (segments summed).
CAMERA_KINDS = {0: (), 1: ((0,),), 2: ((1,),), 3: ((0,), (1,)), 4: ((0, 1),)}


def segment_vectors_sensor(x, A_sensor):
    """``(nseg, 3)`` proximal -> distal vectors in the sensor frames and their Jacobians in
    the mounting states ``(nseg, 3, 2)`` (zeros without mounting states):
    ``v_s = A_s u(theta_s)`` (:func:`mount_direction`; ``A_s = -L_s R_sensor_segment``)."""
    A_sensor = np.asarray(A_sensor, float)
    nseg = A_sensor.shape[0]
    mo = mount_offset(x.shape[0])
    v = np.empty((nseg, 3))
    dv = np.zeros((nseg, 3, NM))
    for s in range(nseg):
        if mo >= 0:
            u, du = mount_direction(x[mo + NM * s:mo + NM * (s + 1)])
            v[s], dv[s] = A_sensor[s] @ u, A_sensor[s] @ du
        else:
            v[s] = A_sensor[s][:, 0]
    return v, dv


def camera_pose_rotation(delta, g):
    """``R(delta)^T g`` and its Jacobian in ``delta`` (3, 3): the camera-pose error.

    ``delta`` (3,) rad, world frame: ``R_world_camera = R(delta) R_world_camera_written``
    with ``R(delta)`` the rotation of the quaternion ``[1, delta / 2] / |.|`` (a rotation by
    ``2 atan(|delta| / 2)`` about ``delta``: ``|delta|`` to third order, exact as a rotation
    whatever ``delta``). With ``u = delta / 2``, ``n2 = 1 + u.u``: ``R(delta)^T g = f / n2``,
    ``f = (1 - u.u) g + 2 (u.g) u - 2 u x g`` (the quadratic form of ``conj([1, u])``),
    ``df/du = -2 g u^T + 2 u g^T + 2 (u.g) I + 2 [g]x``; at ``delta = 0`` the Jacobian is
    ``[g]x`` (docs/model.md, "Camera-pose states"). Returns ``r (3,)``, ``dr (3, 3)``.
    """
    u = 0.5 * np.asarray(delta, float)
    g = np.asarray(g, float)
    uu = float(u @ u)
    n2 = 1.0 + uu
    f = (1.0 - uu) * g + 2.0 * (u @ g) * u - 2.0 * np.cross(u, g)
    df = -2.0 * np.outer(g, u) + 2.0 * np.outer(u, g) + 2.0 * (u @ g) * np.eye(3) + 2.0 * skew(g)
    dr = 0.5 * (df / n2 - np.outer(f, 2.0 * u) / (n2 * n2))
    return f / n2, dr


def q_camera_pose_correction(delta) -> np.ndarray:
    """``(N, 4)`` (or ``(4,)``) unit quaternion of ``R(delta)`` (:func:`camera_pose_rotation`):
    the corrected pose is ``q_world_camera = q_correction * q_world_camera_written``."""
    d = np.asarray(delta, float)
    q = np.concatenate([np.ones(d.shape[:-1] + (1,)), 0.5 * d], axis=-1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def meas3(x, kind, z, R_camera_world, A_sensor):
    """Measurement 3 (eq. 19, eq. 20): camera joint-difference vectors.

    ``kind`` 1: hip->knee only; 2: knee->ankle only; 3: both; 4: hip->ankle (knee
    missing). ``h_j = R_camera_world sum_s rot(q_s, v_s)`` with ``v_s = R_sensor_segment
    [-L_s, 0, 0]``, turned by the mounting states when ``x`` has them
    (:func:`segment_vectors_sensor`; ``A_sensor (nseg, 3, 3)`` is
    ``FusionGeometry.segment_frame_sensor_m()``). With the camera-pose states ``delta``
    ``R_camera_world`` (the written pose) becomes ``R_camera_world R(delta)^T``
    (:func:`camera_pose_rotation`). ``z`` is (6,) (the first ``3 * rows`` used).
    Returns ``(y, H)``.
    """
    rows = CAMERA_KINDS[kind]
    m = 3 * len(rows)
    mo = mount_offset(x.shape[0])
    co = camera_pose_offset(x.shape[0])
    v, dv = segment_vectors_sensor(x, A_sensor)
    Rcw = R_camera_world
    if co >= 0:
        Rcw = R_camera_world @ np.column_stack([camera_pose_rotation(x[co:co + NC], e)[0] for e in np.eye(3)])
    H = np.zeros((m, x.shape[0]))
    y = np.empty(m)
    for j, segs in enumerate(rows):
        g = np.zeros(3)
        for s in segs:
            o = NS * s
            q = x[o + IQ:o + IQ + 4]
            g += rot(q, v[s])
            H[3 * j:3 * j + 3, o + IQ:o + IQ + 4] = Rcw @ drot_dq(q, v[s])
            if mo >= 0:
                H[3 * j:3 * j + 3, mo + NM * s:mo + NM * (s + 1)] = Rcw @ _rotmat(q) @ dv[s]
        if co >= 0:
            H[3 * j:3 * j + 3, co:co + NC] = R_camera_world @ camera_pose_rotation(x[co:co + NC], g)[1]
        y[3 * j:3 * j + 3] = z[3 * j:3 * j + 3] - Rcw @ g
    return y, H
