"""Gyroscope integration: exact exponential integration of the attitude kinematics.

Convention: ``q_world_sensor`` (Hamilton, scalar first) maps sensor vectors to the world
frame; the gyroscope measures the sensor's angular velocity w.r.t. the world, expressed in
the sensor frame. The kinematics are ``dq/dt = 1/2 q (x) [0, omega]``. With the rate held
constant over one sample interval (zero-order hold of sample ``k``'s rate over
``[t_k, t_{k+1}]``) the exact solution is

    q_{k+1} = q_k (x) exp(omega_k dt_k / 2),   exp(v/2) = [cos(|v|/2), sin(|v|/2) v/|v|].

The numba kernel is private; :func:`_integrate_gyro_numpy` is the readable reference
that the tests compare it with.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .._jit import inner
from ..rotations import quat_from_rotvec, quat_mul, quat_normalize

__all__ = ["integrate_gyro"]


@inner()
def _exp_mul_inplace(q, wx, wy, wz, dt, out):
    """``out = q (x) exp([wx, wy, wz] dt / 2)`` (q, out: length-4 float64)."""
    ax, ay, az = wx * dt, wy * dt, wz * dt
    ang = np.sqrt(ax * ax + ay * ay + az * az)
    h = 0.5 * ang
    if ang < 1e-8:
        k = 0.5 - ang * ang / 48.0
    else:
        k = np.sin(h) / ang
    dw, dx, dy, dz = np.cos(h), k * ax, k * ay, k * az
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    rw = qw * dw - qx * dx - qy * dy - qz * dz
    rx = qw * dx + qx * dw + qy * dz - qz * dy
    ry = qw * dy - qx * dz + qy * dw + qz * dx
    rz = qw * dz + qx * dy - qy * dx + qz * dw
    n = np.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    out[0], out[1], out[2], out[3] = rw / n, rx / n, ry / n, rz / n


@njit(cache=True)
def _integrate_gyro_kernel(q0, time_s, gyr):
    n = time_s.shape[0]
    out = np.empty((n, 4))
    for i in range(4):     # (a slice copy would compile numba's shape-error formatting)
        out[0, i] = q0[i]
    for k in range(n - 1):
        dt = time_s[k + 1] - time_s[k]
        _exp_mul_inplace(out[k], gyr[k, 0], gyr[k, 1], gyr[k, 2], dt, out[k + 1])
    return out


def _integrate_gyro_numpy(q0, time_s, gyr) -> np.ndarray:
    """NumPy reference of :func:`integrate_gyro` (same maths, one sample at a time)."""
    n = time_s.shape[0]
    out = np.empty((n, 4))
    out[0] = q0
    for k in range(n - 1):
        dt = time_s[k + 1] - time_s[k]
        out[k + 1] = quat_normalize(quat_mul(out[k], quat_from_rotvec(gyr[k] * dt)))
    return out


def integrate_gyro(q0, time_s, gyr_rad_s) -> np.ndarray:
    """Integrate the gyroscope from ``q0``: ``q_{k+1} = q_k (x) exp(omega_k dt_k / 2)``.

    Parameters
    ----------
    q0 : array_like, shape (4,)
        ``q_world_sensor`` at ``time_s[0]`` (normalised internally).
    time_s : array_like, shape (N,)
        Sample times, s, strictly increasing.
    gyr_rad_s : array_like, shape (N, 3)
        Angular velocity in the sensor frame, rad/s; sample ``k``'s rate is held over
        ``[t_k, t_{k+1}]`` (exact for a rate that is constant over the interval).
        NaN rates are treated as zero (the orientation is held).

    Returns
    -------
    q_world_sensor : ndarray, shape (N, 4)
        Unit quaternions; ``out[0]`` is the normalised ``q0``.
    """
    t = np.ascontiguousarray(time_s, dtype=np.float64)
    g = np.ascontiguousarray(gyr_rad_s, dtype=np.float64)
    if t.ndim != 1 or g.shape != (t.shape[0], 3):
        raise ValueError(f"time_s must be (N,) and gyr_rad_s (N, 3); got {t.shape} and {g.shape}")
    if t.shape[0] == 0:
        return np.empty((0, 4))
    g = np.where(np.isfinite(g), g, 0.0)
    q = np.ascontiguousarray(quat_normalize(np.asarray(q0, float).reshape(4)))
    return _integrate_gyro_kernel(q, t, g)
