r"""Madgwick's gradient-descent orientation (the paper's section 4.2, eqs 7-11).

Convention
----------
``q = q_world_sensor`` (Hamilton, scalar first, NED world): it maps sensor-frame vectors to
the world, ``v_world = q (x) v_sensor (x) q*``. Madgwick's :math:`{}^S_E\hat q` is used in
his objective as ``q* (x) d_earth (x) q = s_sensor``, i.e. it takes earth directions to
the sensor frame by *conjugation on the left*; with Hamilton products that is exactly
``R(q)^T d`` for ``q = q_world_sensor``. So the paper's :math:`{}^S_N q` **is** our
``q_world_sensor``, and Madgwick's rate equation ``dq/dt = 1/2 q (x) [0, omega_sensor]``
holds unchanged.

Objective (eq 8), one reference direction ``d`` (world) and its measurement ``s`` (sensor),
both unit vectors:

.. math:: f(q, d, s) = q^* \otimes d \otimes q - s = R(q)^T d - s \quad (3,)

written, like Madgwick, with the quadratic form of ``R`` (valid for non-unit ``q`` too)::

    f0 = (1 - 2(y^2 + z^2)) dx + 2(xy + wz) dy + 2(xz - wy) dz - sx
    f1 = 2(xy - wz) dx + (1 - 2(x^2 + z^2)) dy + 2(yz + wx) dz - sy
    f2 = 2(xz + wy) dx + 2(yz - wx) dy + (1 - 2(x^2 + y^2)) dz - sz

and its Jacobian ``J = df/dq`` (3 x 4, columns w, x, y, z)::

    [ 2z dy - 2y dz,   2y dy + 2z dz,         -4y dx + 2x dy - 2w dz, -4z dx + 2w dy + 2x dz ]
    [-2z dx + 2x dz,   2y dx - 4x dy + 2w dz,  2x dx + 2z dz,         -2w dx - 4z dy + 2y dz ]
    [ 2y dx - 2x dy,   2z dx - 2w dy - 4x dz,  2w dx + 2z dy - 4y dz,  2x dx + 2y dy         ]

(for ``d = [0, 0, 1]`` this is Madgwick's ``J_g``). Gravity: a resting accelerometer
measures the specific force ``-g`` along world ``z`` (NED: ``g_world = [0, 0, +g]``, the
accelerometer reads "up"), so ``d_g = [0, 0, -1]`` and ``s_a = acc / |acc|``. The magnetic
term uses ``d_b = field_world / |field_world|`` (``mag_reference="field"``, the default: the
known field of ``session.toml``) or Madgwick's reference-direction variant
(``mag_reference="measured"``): ``h = q (x) m (x) q*`` (the measurement rotated to the
world by the previous estimate) and ``d_b = [sqrt(h_x^2 + h_y^2), 0, h_z]`` (magnetic north
along NED ``x``), held constant in the gradient. The gradient (eq 10) stacks both terms,
``grad f = J_g^T f_g + J_b^T f_b``.

Step (eqs 9 and 11): ``q_nabla = q_prev - mu * grad f / |grad f|`` then normalised, with
``mu = alpha |q_dot_omega| dt`` and ``q_dot_omega = 1/2 q_prev (x) [0, omega]`` (so
``|q_dot_omega| = |omega| / 2`` for unit ``q_prev``), ``alpha > 1``.

Choices where the paper is silent
---------------------------------
- **Zero rate.** With the gyroscope at exactly zero ``mu = 0``: the estimate freezes and an
  initial error is never corrected at rest. We floor the rate used in ``mu``:
  ``mu = alpha * max(|omega|, min_rate_rad_s) / 2 * dt``. ``min_rate_rad_s = 0`` gives the
  paper's equation exactly. At rest the estimate then converges at ``alpha * min_rate``
  rad/s and dithers around the minimum by one step (``alpha * min_rate * dt`` rad).
- **Missing magnetometer** (any NaN, or a zero vector): gravity-only objective (heading is
  then carried by the previous estimate, never corrected).
- **Missing or zero accelerometer**: no correction (the magnetic term alone would
  mix inclination into heading); ``q_nabla = q_prev``.
- ``|grad f| = 0`` (already at the minimum): ``q_nabla = q_prev``.

The batch function runs a private numba kernel; :func:`gd_step` and
:func:`_gradient_descent_numpy` are the NumPy reference of the same maths (tested to agree
to 1e-9).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .._jit import inner
from ..rotations import davenport_q_method, quat_from_two_vectors, quat_normalize, quat_rotate

__all__ = ["GradientDescentParams", "GradientDescent", "gd_step", "gradient_descent_orientation",
           "initial_orientation", "objective", "objective_jacobian", "D_GRAVITY_WORLD"]

#: Direction of the resting accelerometer's reading in the NED world frame ("up").
D_GRAVITY_WORLD = np.array([0.0, 0.0, -1.0])

_MAG_MODES = {"field": 0, "measured": 1}


@dataclass(frozen=True)
class GradientDescentParams:
    """Parameters of the gradient-descent orientation.

    Attributes
    ----------
    alpha : float
        Step augmentation of eq 11 (dimensionless, > 1). Default 10.0 (best of 1.1-20 on
        BROAD's tuning half, see ``docs/orientation.md``).
    min_rate_rad_s : float
        Floor on ``|omega|`` in ``mu`` so the estimate still converges at rest, rad/s.
        ``0`` is the paper's equation exactly. Default 0.05 rad/s.
    mag_reference : str
        ``"field"`` (the known world field direction) or ``"measured"`` (Madgwick's
        ``b = [|h_xy|, 0, h_z]`` from the measurement). Default ``"field"``.
    init_window_s : float
        Length of the start window averaged by the batch function for the initial
        orientation when ``q0`` is not given, s. Default 0.05 s.
    """

    alpha: float = 10.0
    min_rate_rad_s: float = 0.05
    mag_reference: str = "field"
    init_window_s: float = 0.05

    def __post_init__(self):
        if not np.isfinite(self.alpha) or self.alpha <= 0:
            raise ValueError(f"alpha must be a positive number (the paper asks > 1); got {self.alpha}")
        if not np.isfinite(self.min_rate_rad_s) or self.min_rate_rad_s < 0:
            raise ValueError(f"min_rate_rad_s must be >= 0; got {self.min_rate_rad_s}")
        if self.mag_reference not in _MAG_MODES:
            raise ValueError(f"mag_reference must be one of {sorted(_MAG_MODES)}; got {self.mag_reference!r}")
        if not np.isfinite(self.init_window_s) or self.init_window_s < 0:
            raise ValueError(f"init_window_s must be >= 0; got {self.init_window_s}")


# ----------------------------------------------------------------------------------------
# NumPy reference
# ----------------------------------------------------------------------------------------

def objective(q, d_world, s_sensor) -> np.ndarray:
    """Eq 8: ``f = q* (x) d (x) q - s`` (quadratic form, valid for non-unit ``q``), shape (3,)."""
    w, x, y, z = np.asarray(q, float)
    dx, dy, dz = np.asarray(d_world, float)
    return np.array([
        (1 - 2 * (y * y + z * z)) * dx + 2 * (x * y + w * z) * dy + 2 * (x * z - w * y) * dz,
        2 * (x * y - w * z) * dx + (1 - 2 * (x * x + z * z)) * dy + 2 * (y * z + w * x) * dz,
        2 * (x * z + w * y) * dx + 2 * (y * z - w * x) * dy + (1 - 2 * (x * x + y * y)) * dz,
    ]) - np.asarray(s_sensor, float)


def objective_jacobian(q, d_world) -> np.ndarray:
    """Analytic Jacobian ``df/dq`` of :func:`objective`, shape (3, 4), columns ``w, x, y, z``."""
    w, x, y, z = np.asarray(q, float)
    dx, dy, dz = np.asarray(d_world, float)
    return 2.0 * np.array([
        [z * dy - y * dz, y * dy + z * dz, -2 * y * dx + x * dy - w * dz, -2 * z * dx + w * dy + x * dz],
        [-z * dx + x * dz, y * dx - 2 * x * dy + w * dz, x * dx + z * dz, -w * dx - 2 * z * dy + y * dz],
        [y * dx - x * dy, z * dx - w * dy - 2 * x * dz, w * dx + z * dy - 2 * y * dz, x * dx + y * dy],
    ])


def _unit_or_none(v):
    v = np.asarray(v, float).reshape(3)
    if not np.all(np.isfinite(v)):
        return None
    n = np.linalg.norm(v)
    return None if n == 0 else v / n


def gd_step(q_prev, gyr_rad_s, acc_m_s2, mag_uT, field_world_uT, dt_s, alpha,
            min_rate_rad_s: float = 0.0, mag_reference: str = "field") -> np.ndarray:
    """One gradient-descent step (eqs 9-11) from ``q_prev``; NumPy reference.

    Parameters
    ----------
    q_prev : array_like, shape (4,)
        Previous estimate ``q_world_sensor`` (the paper's ``q_est,t-1``).
    gyr_rad_s : array_like, shape (3,)
        Angular velocity at time t, sensor frame, rad/s (sets the step size only).
    acc_m_s2 : array_like, shape (3,)
        Specific force at time t, sensor frame, m/s^2 (only the direction is used).
    mag_uT : array_like, shape (3,)
        Magnetic field at time t, sensor frame (any unit; NaN = no magnetometer).
    field_world_uT : array_like, shape (3,)
        Earth field in the NED world frame (only the direction is used).
    dt_s : float
        Sampling period, s.
    alpha : float
        Step augmentation (eq 11), > 1.
    min_rate_rad_s : float, optional
        Floor on ``|omega|`` in the step size, rad/s (0 = the paper exactly; see the module
        notes on the zero-rate case).
    mag_reference : {"field", "measured"}
        Known field direction, or Madgwick's ``b = [|h_xy|, 0, h_z]``.

    Returns
    -------
    q_nabla : ndarray, shape (4,)
        Unit quaternion ``q_world_sensor`` (sign not normalised: continuous with ``q_prev``).
    """
    if mag_reference not in _MAG_MODES:
        raise ValueError(f"mag_reference must be one of {sorted(_MAG_MODES)}; got {mag_reference!r}")
    q = quat_normalize(np.asarray(q_prev, float).reshape(4))
    s_a = _unit_or_none(acc_m_s2)
    if s_a is None:
        return q
    grad = objective_jacobian(q, D_GRAVITY_WORLD).T @ objective(q, D_GRAVITY_WORLD, s_a)
    s_m = _unit_or_none(mag_uT)
    if s_m is not None:
        if mag_reference == "field":
            d_b = _unit_or_none(field_world_uT)
        else:
            h = quat_rotate(q, s_m)
            d_b = np.array([np.hypot(h[0], h[1]), 0.0, h[2]])
        if d_b is not None:
            grad = grad + objective_jacobian(q, d_b).T @ objective(q, d_b, s_m)
    ng = np.linalg.norm(grad)
    if ng == 0 or not np.isfinite(ng):
        return q
    g = np.asarray(gyr_rad_s, float).reshape(3)
    rate = np.linalg.norm(g) if np.all(np.isfinite(g)) else 0.0
    mu = alpha * 0.5 * max(rate, min_rate_rad_s) * dt_s   # |q_dot_omega| = |omega| / 2
    return quat_normalize(q - mu * grad / ng)


def _gradient_descent_numpy(q0, time_s, gyr, acc, mag, field_world_uT, alpha, min_rate_rad_s, mag_reference):
    """NumPy reference of the batch kernel: ``q[k] = gd_step(q[k-1], samples k, t_k - t_{k-1})``."""
    n = time_s.shape[0]
    out = np.empty((n, 4))
    out[0] = quat_normalize(q0)
    for k in range(1, n):
        out[k] = gd_step(out[k - 1], gyr[k], acc[k], mag[k], field_world_uT, time_s[k] - time_s[k - 1],
                         alpha, min_rate_rad_s, mag_reference)
    return out


# ----------------------------------------------------------------------------------------
# numba kernel (private; same maths as gd_step)
# ----------------------------------------------------------------------------------------

@inner()
def _add_grad(q, dx, dy, dz, sx, sy, sz, grad):
    w, x, y, z = q[0], q[1], q[2], q[3]
    f0 = (1 - 2 * (y * y + z * z)) * dx + 2 * (x * y + w * z) * dy + 2 * (x * z - w * y) * dz - sx
    f1 = 2 * (x * y - w * z) * dx + (1 - 2 * (x * x + z * z)) * dy + 2 * (y * z + w * x) * dz - sy
    f2 = 2 * (x * z + w * y) * dx + 2 * (y * z - w * x) * dy + (1 - 2 * (x * x + y * y)) * dz - sz
    # grad += J^T f, J as in objective_jacobian
    grad[0] += 2.0 * ((z * dy - y * dz) * f0 + (-z * dx + x * dz) * f1 + (y * dx - x * dy) * f2)
    grad[1] += 2.0 * ((y * dy + z * dz) * f0 + (y * dx - 2 * x * dy + w * dz) * f1
                      + (z * dx - w * dy - 2 * x * dz) * f2)
    grad[2] += 2.0 * ((-2 * y * dx + x * dy - w * dz) * f0 + (x * dx + z * dz) * f1
                      + (w * dx + z * dy - 2 * y * dz) * f2)
    grad[3] += 2.0 * ((-2 * z * dx + w * dy + x * dz) * f0 + (-w * dx - 2 * z * dy + y * dz) * f1
                      + (x * dx + y * dy) * f2)


@inner()
def _gd_step_kernel(q, g, a, m, fdir, has_field, dt, alpha, min_rate, mode, out, grad):
    """Write ``gd_step`` of ``q`` into ``out`` (all float64 arrays; ``grad`` is scratch (4,))."""
    for i in range(4):
        out[i] = q[i]
        grad[i] = 0.0
    na = np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    if not np.isfinite(na) or na == 0.0:
        return
    _add_grad(q, 0.0, 0.0, -1.0, a[0] / na, a[1] / na, a[2] / na, grad)
    nm = np.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
    if np.isfinite(nm) and nm > 0.0:
        sx, sy, sz = m[0] / nm, m[1] / nm, m[2] / nm
        use = False
        if mode == 0:
            if has_field:
                dx, dy, dz = fdir[0], fdir[1], fdir[2]
                use = True
            else:
                dx, dy, dz = 0.0, 0.0, 0.0
        else:
            # h = q (x) s (x) q* = R(q) s
            w, x, y, z = q[0], q[1], q[2], q[3]
            hx = (1 - 2 * (y * y + z * z)) * sx + 2 * (x * y - w * z) * sy + 2 * (x * z + w * y) * sz
            hy = 2 * (x * y + w * z) * sx + (1 - 2 * (x * x + z * z)) * sy + 2 * (y * z - w * x) * sz
            hz = 2 * (x * z - w * y) * sx + 2 * (y * z + w * x) * sy + (1 - 2 * (x * x + y * y)) * sz
            dx, dy, dz = np.sqrt(hx * hx + hy * hy), 0.0, hz
            use = True
        if use:
            _add_grad(q, dx, dy, dz, sx, sy, sz, grad)
    ng = np.sqrt(grad[0] * grad[0] + grad[1] * grad[1] + grad[2] * grad[2] + grad[3] * grad[3])
    if ng == 0.0 or not np.isfinite(ng):
        return
    rate = np.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
    if not np.isfinite(rate):
        rate = 0.0
    if rate < min_rate:
        rate = min_rate
    mu = alpha * 0.5 * rate * dt
    nq = 0.0
    for i in range(4):
        out[i] = q[i] - mu * grad[i] / ng
        nq += out[i] * out[i]
    nq = np.sqrt(nq)
    for i in range(4):
        out[i] /= nq


@njit(cache=True)
def _gd_batch_kernel(q0, time_s, gyr, acc, mag, fdir, has_field, alpha, min_rate, mode):
    n = time_s.shape[0]
    out = np.empty((n, 4))
    grad = np.empty(4)
    nq = np.sqrt(q0[0] ** 2 + q0[1] ** 2 + q0[2] ** 2 + q0[3] ** 2)
    for i in range(4):
        out[0, i] = q0[i] / nq
    for k in range(1, n):
        _gd_step_kernel(out[k - 1], gyr[k], acc[k], mag[k], fdir, has_field, time_s[k] - time_s[k - 1],
                        alpha, min_rate, mode, out[k], grad)
    return out


# ----------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------

def initial_orientation(acc_m_s2, mag_uT, field_world_uT, heading_weight: float | None = None) -> np.ndarray:
    """Orientation ``q_world_sensor`` of a static sensor from its accelerometer and magnetometer.

    By default gravity fixes the inclination exactly; the magnetometer's component
    perpendicular to gravity fixes the heading against the horizontal part of
    ``field_world_uT`` (so a wrong dip angle does not tilt the result). Solved with
    :func:`legtrack.rotations.davenport_q_method` on the two orthogonal pairs
    (up, horizontal field) <-> (acc, mag perpendicular to acc).

    With ``heading_weight`` the two measured directions themselves are matched instead:
    Wahba's problem on (up, field) <-> (acc, mag) with weights ``(1, heading_weight)``
    (a small weight is TRIAD-like: gravity nearly exact, the magnetometer only turning the
    heading; a dip-angle mismatch tilts the result by about ``heading_weight`` times it).
    Without a usable magnetometer (missing, zero, or within 1e-3 rad of parallel to the
    accelerometer) that variant returns the shortest rotation taking the measured up
    direction to world up.

    Parameters
    ----------
    acc_m_s2 : array_like, shape (3,) or (M, 3)
        Specific force(s), sensor frame; several samples are averaged.
    mag_uT : array_like, shape (3,) or (M, 3)
        Magnetic field(s), sensor frame; NaN (or a field without horizontal part) gives a
        gravity-only result with heading 0: the sensor ``x`` axis (or ``y`` if ``x`` is
        vertical) projected on the horizontal plane points north (ZYX yaw = 0).
    field_world_uT : array_like, shape (3,)
        Earth field in the NED world frame.
    heading_weight : float, optional
        Weight of the magnetometer against gravity's 1 in the measured-direction variant
        (dimensionless, > 0); None (default): the orthogonal pairs.

    Returns
    -------
    q_world_sensor : ndarray, shape (4,)
        Unit quaternion, ``w >= 0``.

    Raises
    ------
    ValueError
        If the accelerometer is missing (NaN) or zero.
    """
    a = np.atleast_2d(np.asarray(acc_m_s2, float))
    a = a[np.all(np.isfinite(a), axis=1)]
    if a.shape[0] == 0:
        raise ValueError("initial_orientation needs a finite accelerometer sample")
    s_a = _unit_or_none(a.mean(axis=0))
    if s_a is None:
        raise ValueError("initial_orientation: the accelerometer reads zero (free fall?)")
    up = D_GRAVITY_WORLD  # the direction a resting accelerometer reads, in the world
    m = np.atleast_2d(np.asarray(mag_uT, float))
    m = m[np.all(np.isfinite(m), axis=1)]
    fw = np.asarray(field_world_uT, float).reshape(3)
    if heading_weight is not None:
        acc = a.mean(axis=0)
        if m.shape[0]:
            mm = m.mean(axis=0)
            nm = np.linalg.norm(mm)
            if nm > 0 and np.linalg.norm(np.cross(s_a, mm / nm)) > 1e-3:
                return davenport_q_method(np.array([up, fw]), np.array([acc, mm]),
                                          weights=np.array([1.0, heading_weight]))
        return quat_from_two_vectors(acc, up)
    h_world = fw - np.dot(fw, up) * up if np.all(np.isfinite(fw)) else np.zeros(3)
    m_perp = np.zeros(3)
    if m.shape[0]:
        mm = m.mean(axis=0)
        m_perp = mm - np.dot(mm, s_a) * s_a
        mag_ok = np.linalg.norm(m_perp) > 1e-6 * np.linalg.norm(mm)
    else:
        mag_ok = False
    if mag_ok and np.linalg.norm(h_world) > 1e-6 * np.linalg.norm(fw):
        v_world, v_sensor = h_world, m_perp
    else:
        # Heading undetermined: yaw 0 (sensor x, or y when x is vertical, projected points north/east).
        ex = np.array([1.0, 0.0, 0.0])
        if np.linalg.norm(ex - np.dot(ex, s_a) * s_a) > 1e-3:
            v_world, v_sensor = np.array([1.0, 0.0, 0.0]), ex - np.dot(ex, s_a) * s_a
        else:
            ey = np.array([0.0, 1.0, 0.0])
            v_world, v_sensor = np.array([0.0, 1.0, 0.0]), ey - np.dot(ey, s_a) * s_a
    return davenport_q_method(np.stack([up, v_world]), np.stack([s_a, v_sensor]))


def _check_imu_arrays(time_s, gyr, acc, mag):
    t = np.ascontiguousarray(time_s, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"time_s must be (N,); got {t.shape}")
    n = t.shape[0]
    out = [t]
    for name, v in (("gyr_rad_s", gyr), ("acc_m_s2", acc), ("mag_uT", mag)):
        if v is None:
            a = np.full((n, 3), np.nan)
        else:
            a = np.ascontiguousarray(v, dtype=np.float64)
            if a.shape != (n, 3):
                raise ValueError(f"{name} must be ({n}, 3) like time_s; got {a.shape}")
        out.append(a)
    return out


def _start_window(t, window_s):
    return max(1, int(np.searchsorted(t, t[0] + window_s, side="right")))


def gradient_descent_orientation(time_s, gyr, acc, mag, field_world_uT, alpha=None, q0=None,
                                 params: GradientDescentParams | None = None) -> np.ndarray:
    """The paper's gradient-descent orientation over a recording (eq 9 with ``q_est = q_nabla``).

    Each step starts from the previous GD estimate (no gyroscope integration: the gyro only
    sets the step size of eq 11).

    Parameters
    ----------
    time_s : array_like, shape (N,)
        Sample times, s, strictly increasing.
    gyr, acc, mag : array_like, shape (N, 3)
        Gyroscope (rad/s), accelerometer (m/s^2) and magnetometer (uT, NaN = none), sensor frame.
    field_world_uT : array_like, shape (3,)
        Earth field in the NED world frame.
    alpha : float, optional
        Overrides ``params.alpha``.
    q0 : array_like, shape (4,), optional
        Initial ``q_world_sensor``; default :func:`initial_orientation` of the samples in
        the first ``params.init_window_s``.
    params : GradientDescentParams, optional

    Returns
    -------
    q_world_sensor : ndarray, shape (N, 4)
    """
    p = params or GradientDescentParams()
    if alpha is not None:
        p = GradientDescentParams(alpha=float(alpha), min_rate_rad_s=p.min_rate_rad_s,
                                  mag_reference=p.mag_reference, init_window_s=p.init_window_s)
    t, g, a, m = _check_imu_arrays(time_s, gyr, acc, mag)
    if t.shape[0] == 0:
        return np.empty((0, 4))
    fw = np.asarray(field_world_uT, float).reshape(3)
    if q0 is None:
        k = _start_window(t, p.init_window_s)
        q0 = initial_orientation(a[:k], m[:k], fw)
    q0 = np.ascontiguousarray(quat_normalize(np.asarray(q0, float).reshape(4)))
    fdir = _unit_or_none(fw)
    has_field = fdir is not None
    fdir = np.ascontiguousarray(fdir if has_field else np.zeros(3))
    return _gd_batch_kernel(q0, t, g, a, m, fdir, has_field, float(p.alpha), float(p.min_rate_rad_s),
                            _MAG_MODES[p.mag_reference])


class GradientDescent:
    """Streaming gradient-descent orientation: one :meth:`update` per sample.

    Parameters
    ----------
    field_world_uT : array_like, shape (3,)
        Earth field in the NED world frame.
    params : GradientDescentParams, optional
    q0 : array_like, shape (4,), optional
        Initial ``q_world_sensor``; if omitted, the first :meth:`update` initialises from
        its accelerometer and magnetometer (:func:`initial_orientation`).
    """

    def __init__(self, field_world_uT, params: GradientDescentParams | None = None, q0=None):
        self.params = params or GradientDescentParams()
        self.field_world_uT = np.asarray(field_world_uT, float).reshape(3).copy()
        self.q = None if q0 is None else quat_normalize(np.asarray(q0, float).reshape(4))

    def update(self, gyr_rad_s, acc_m_s2, mag_uT, dt_s: float) -> np.ndarray:
        """Advance one sample; returns ``q_world_sensor`` (4,) (a copy)."""
        if self.q is None:
            self.q = initial_orientation(acc_m_s2, mag_uT, self.field_world_uT)
        else:
            self.q = gd_step(self.q, gyr_rad_s, acc_m_s2, mag_uT, self.field_world_uT, dt_s,
                             self.params.alpha, self.params.min_rate_rad_s, self.params.mag_reference)
        return self.q.copy()

    def get_state(self) -> dict:
        return {"q": None if self.q is None else self.q.copy()}

    def set_state(self, state: dict) -> None:
        self.q = None if state["q"] is None else np.asarray(state["q"], float).copy()
