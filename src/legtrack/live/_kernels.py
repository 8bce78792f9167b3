"""Scalar numba kernels of the live engine's per-sample work (private), one call per sample
or row, each with its NumPy reference in the batch code that :class:`~legtrack.live.LiveFusion`
calls with ``backend="numpy"`` (``tests/test_live_kernels.py`` checks them row by row):

- :func:`screen_sample`: :func:`legtrack.fusion.screening.screen_imu` on one sample;
- :func:`knee_row`: :func:`~legtrack.fusion.screening.knee_masked` and
  :func:`~legtrack.fusion.screening.knee_inputs` on the windows of samples around a thigh row;
- :func:`segment_orientations`: ``q_world_segment`` of both segments from a state, with the
  mounting corrections (:func:`legtrack.live.engine._segment_orientations`);
- :func:`hip_input`: the hip acceleration of a thigh row
  (:func:`legtrack.fusion.hip.hip_acceleration_world`, the input of the causal hip);
- :func:`joints_angles`: :func:`legtrack.fusion.chain.joint_positions` and
  :func:`legtrack.kinematics.angles.angles_from_orientations` for one row.

The arrays are the engine's preallocated buffers; nothing is allocated per call. Layout of
the state: :mod:`legtrack.fusion.layout`. Floating-point errors follow NumPy
(``error_model="numpy"``: a division by zero gives inf or NaN, as the references do).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .._jit import inner
from ..fusion.layout import IQ, IW, NM, NS

#: Bits returned by :func:`screen_sample`.
KEEP, ACC_OK, MAG_OK = 1, 2, 4


@inner(error_model="numpy")
def _finite3(v):
    return np.isfinite(v[0]) and np.isfinite(v[1]) and np.isfinite(v[2])


@inner(error_model="numpy")
def _norm3(v):
    return np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


@njit(cache=True, error_model="numpy")
def screen_sample(g, a, m, gyr_lim, acc_lim, field_norm_uT, field_down_uT, gravity_m_s2, mag_norm_tol,
                  dip_acc_tol_m_s2, dip_gyr_tol_rad_s, dip_tol_deg):
    """:func:`~legtrack.fusion.screening.screen_imu` for one sample with a usable time:
    ``g, a, m (3,)`` rad/s, m/s^2, uT; ``gyr_lim, acc_lim`` the saturation limits (range
    times ``1 - SATURATION_RTOL``; ``inf``: no range); ``field_down_uT`` the world field's
    down component. Returns the bits :data:`KEEP`, :data:`ACC_OK`, :data:`MAG_OK`."""
    gyr_fin = _finite3(g)
    acc_fin = _finite3(a)
    gyr_sat = gyr_fin and (abs(g[0]) >= gyr_lim or abs(g[1]) >= gyr_lim or abs(g[2]) >= gyr_lim)
    acc_sat = acc_fin and (abs(a[0]) >= acc_lim or abs(a[1]) >= acc_lim or abs(a[2]) >= acc_lim)
    keep = gyr_fin and not gyr_sat
    acc_ok = acc_fin and not acc_sat
    out = (KEEP if keep else 0) | (ACC_OK if acc_ok else 0)
    if not _finite3(m):
        return out
    nF = field_norm_uT
    nm = _norm3(m)
    bad_norm = abs(nm - nF) > mag_norm_tol * nF
    na = _norm3(a)
    dip_ok = acc_ok and (abs(na - gravity_m_s2) <= dip_acc_tol_m_s2) and (_norm3(g) <= dip_gyr_tol_rad_s)
    bad_dip = False
    if dip_ok:
        c = (a[0] * m[0] + a[1] * m[1] + a[2] * m[2]) / (na * nm)
        ang = np.degrees(np.arccos(min(1.0, max(-1.0, c))))
        ang0 = np.degrees(np.arccos(min(1.0, max(-1.0, -field_down_uT / nF))))
        bad_dip = abs(ang - ang0) > dip_tol_deg
    if not (bad_norm or bad_dip):
        out |= MAG_OK
    return out


@inner(error_model="numpy")
def _gradient_at(t, v, lo, hi, k, out):
    """``np.gradient(v[lo:hi], t[lo:hi], axis=0)[k - lo]`` (3 columns; zeros for one row):
    the second-order central difference inside, first order at the ends, the uniform
    formula when every interval is the same (as NumPy)."""
    n = hi - lo
    if n < 2:
        out[0] = out[1] = out[2] = 0.0
        return
    if k == lo or k == hi - 1:
        i0 = k if k == lo else k - 1
        dx = t[i0 + 1] - t[i0]
        for c in range(3):
            out[c] = (v[i0 + 1, c] - v[i0, c]) / dx
        return
    uniform = True
    d0 = t[lo + 1] - t[lo]
    for i in range(lo + 1, hi - 1):
        if t[i + 1] - t[i] != d0:
            uniform = False
            break
    if uniform:
        for c in range(3):
            out[c] = (v[k + 1, c] - v[k - 1, c]) / (2.0 * d0)
        return
    dx1 = t[k] - t[k - 1]
    dx2 = t[k + 1] - t[k]
    ca = -dx2 / (dx1 * (dx1 + dx2))
    cb = (dx2 - dx1) / (dx1 * dx2)
    cc = dx1 / (dx2 * (dx1 + dx2))
    for c in range(3):
        out[c] = ca * v[k - 1, c] + cb * v[k, c] + cc * v[k + 1, c]


@inner(error_model="numpy")
def _knee_ok(t, a, lo, hi, i, gap_s):
    """Row ``i`` of :func:`~legtrack.fusion.screening.knee_masked` on ``[lo, hi)``: its
    accelerometer finite and no interval longer than ``gap_s`` next to it."""
    if not _finite3(a[i]):
        return False
    if i > lo and t[i] - t[i - 1] > gap_s:
        return False
    if i < hi - 1 and t[i + 1] - t[i] > gap_s:
        return False
    return True


@inner(error_model="numpy")
def _interp(x, xp0, xp1, y0, y1):
    """``np.interp`` between two nodes ``xp0 < x < xp1`` (its formula and NaN retry)."""
    slope = (y1 - y0) / (xp1 - xp0)
    r = slope * (x - xp0) + y0
    if np.isnan(r):
        r = slope * (x - xp1) + y1
        if np.isnan(r) and y0 == y1:
            r = y0
    return r


@njit(cache=True, error_model="numpy")
def knee_row(tt, gt, at, lo, hi, k, ts, gs, as_, lo_s, hi_s, t, gap_s, dw_max, f, dw, d0, d1):
    """The knee constraint's inputs at thigh row ``k`` (time ``t``, s), from the thigh
    samples ``[lo, hi)`` and the shank samples ``[lo_s, hi_s)`` of the buffers (times,
    gyro, accelerometer): :func:`~legtrack.fusion.screening.knee_inputs` on the
    :func:`~legtrack.fusion.screening.knee_masked` windows. Writes ``f, dw (2, 3)``
    (m/s^2, rad/s^2; ``d0, d1 (3,)`` scratch) and returns whether they are valid."""
    # thigh: at its own sample (np.interp at a node returns the node's value)
    for c in range(3):
        f[0, c] = at[k, c] if _knee_ok(tt, at, lo, hi, k, gap_s) else np.nan
    _gradient_at(tt, gt, lo, hi, k, d0)
    for c in range(3):
        dw[0, c] = d0[c]
    if hi_s <= lo_s or t < ts[lo_s] or t > ts[hi_s - 1]:
        return False
    # shank: between the samples around t
    j = lo_s
    while j < hi_s - 1 and ts[j + 1] <= t:
        j += 1
    if ts[j] == t or j == hi_s - 1:
        ok = _knee_ok(ts, as_, lo_s, hi_s, j, gap_s)
        _gradient_at(ts, gs, lo_s, hi_s, j, d0)
        for c in range(3):
            f[1, c] = as_[j, c] if ok else np.nan
            dw[1, c] = d0[c]
    else:
        ok0 = _knee_ok(ts, as_, lo_s, hi_s, j, gap_s)
        ok1 = _knee_ok(ts, as_, lo_s, hi_s, j + 1, gap_s)
        _gradient_at(ts, gs, lo_s, hi_s, j, d0)
        _gradient_at(ts, gs, lo_s, hi_s, j + 1, d1)
        for c in range(3):
            f[1, c] = _interp(t, ts[j], ts[j + 1], as_[j, c] if ok0 else np.nan, as_[j + 1, c] if ok1 else np.nan)
            dw[1, c] = _interp(t, ts[j], ts[j + 1], d0[c], d1[c])
    for s in range(2):
        for c in range(3):
            if not (np.isfinite(f[s, c]) and np.isfinite(dw[s, c]) and abs(dw[s, c]) <= dw_max):
                return False
    return True


@inner(error_model="numpy")
def _qmul(p, q, out):
    pw, px, py, pz = p[0], p[1], p[2], p[3]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    out[0] = pw * qw - px * qx - py * qy - pz * qz
    out[1] = pw * qx + px * qw + py * qz - pz * qy
    out[2] = pw * qy - px * qz + py * qw + pz * qx
    out[3] = pw * qz + px * qy - py * qx + pz * qw


@inner(error_model="numpy")
def _mount_direction(x, o, u):
    """:func:`legtrack.fusion.model.mount_directions` of the states ``x[o:o + 2]``."""
    w1, w2 = x[o + 1], -x[o]
    nw = np.sqrt(1.0 + w1 * w1 + w2 * w2)
    u[0], u[1], u[2] = 1.0 / nw, w1 / nw, w2 / nw


@njit(cache=True, error_model="numpy")
def segment_orientations(x, mo, q_segment_sensor, q_out, s1, s2, u):
    """``q_out (2, 4)``: ``q_world_segment`` of both segments from the state ``x`` (``mo``
    the mounting states' offset, -1 without), ``q_world_sensor * conj(q_segment_sensor)``
    turned by the mounting correction, with ``w >= 0``; ``s1, s2 (4,)``, ``u (3,)`` scratch."""
    for s in range(2):
        qs = q_segment_sensor[s]
        s2[0], s2[1], s2[2], s2[3] = qs[0], -qs[1], -qs[2], -qs[3]
        o = NS * s + IQ
        s1[0], s1[1], s1[2], s1[3] = x[o], x[o + 1], x[o + 2], x[o + 3]
        _qmul(s1, s2, q_out[s])
        if mo >= 0:
            _mount_direction(x, mo + NM * s, u)
            n = np.sqrt((1.0 + u[0]) ** 2 + u[2] * u[2] + u[1] * u[1])
            s2[0], s2[1], s2[2], s2[3] = (1.0 + u[0]) / n, 0.0 / n, -u[2] / n, u[1] / n
            for c in range(4):
                s1[c] = q_out[s, c]
            _qmul(s1, s2, q_out[s])
        if q_out[s, 0] < 0:
            for c in range(4):
                q_out[s, c] = -q_out[s, c]


@inner(error_model="numpy")
def _cross(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True, error_model="numpy")
def hip_input(x, mo, A0, p_knee0, axis0, tt, gt, at, lo, hi, k, gravity_m_s2, acc_max, out, r, w, d, c1, c2, v):
    """``out (3,)``: the hip acceleration in the world (m/s^2) at thigh row ``k`` of the
    buffers (its gyro's central difference over ``[lo, hi)``), NaN beyond ``acc_max``:
    :func:`legtrack.fusion.hip.hip_acceleration_world` with the hip ``p_knee0 - A0 u`` in
    the thigh sensor frame (``u`` the mounting-corrected axis, ``mo >= 0``) or ``p_knee0 -
    axis0``. ``r, w, d, c1, c2, v (3,)`` scratch."""
    if mo >= 0:
        _mount_direction(x, mo, v)
        for i in range(3):
            r[i] = p_knee0[i] - (v[0] * A0[i, 0] + v[1] * A0[i, 1] + v[2] * A0[i, 2])
    else:
        for i in range(3):
            r[i] = p_knee0[i] - axis0[i]
    _gradient_at(tt, gt, lo, hi, k, d)
    for i in range(3):
        w[i] = x[IW + i]
    _cross(w, r, c1)
    _cross(w, c1, c2)
    _cross(d, r, c1)
    for i in range(3):
        v[i] = at[k, i] + c2[i] + c1[i]
    # quat_rotate(q, v) = v + q_w t + u x t, t = 2 u x v
    qw = x[IQ]
    for i in range(3):
        w[i] = x[IQ + 1 + i]
    _cross(w, v, c1)
    for i in range(3):
        c1[i] *= 2.0
    _cross(w, c1, c2)
    ok = True
    for i in range(3):
        out[i] = v[i] + qw * c1[i] + c2[i] + (gravity_m_s2 if i == 2 else 0.0)
        if not abs(out[i]) <= acc_max:
            ok = False
    if not ok:
        out[0] = out[1] = out[2] = np.nan


@inner(error_model="numpy")
def _signed_angle_deg(a, b, axis, s1, s2):
    """``legtrack.kinematics.angles._signed_angle_deg`` for one row (``a``, ``b`` changed)."""
    n = _norm3(axis)
    for i in range(3):
        axis[i] = axis[i] / n
    pa = a[0] * axis[0] + a[1] * axis[1] + a[2] * axis[2]
    pb = b[0] * axis[0] + b[1] * axis[1] + b[2] * axis[2]
    for i in range(3):
        a[i] = a[i] - pa * axis[i]
        b[i] = b[i] - pb * axis[i]
    _cross(a, b, s1)
    s = s1[0] * axis[0] + s1[1] * axis[1] + s1[2] * axis[2]
    c = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    return np.degrees(np.arctan2(s, c))


@njit(cache=True, error_model="numpy")
def joints_angles(p_hip, q_th, q_sh, length_m, joints, angles, sc):
    """One row's joints ``(3, 3)`` (hip, knee, ankle; world, m) from the hip ``(3,)`` and the
    segment orientations ``q_th, q_sh (4,)`` (segment -> world), and its hip and knee
    flexion ``angles (2,)`` (deg); ``sc (8, 3)`` scratch."""
    for i in range(3):
        joints[0, i] = p_hip[i]
    for s in range(2):                       # chain._rotate_x(q, -L): the unnormalised formula
        q = q_th if s == 0 else q_sh
        w, x, y, z = q[0], q[1], q[2], q[3]
        a = -length_m[s]
        a2 = 2.0 * a
        joints[s + 1, 0] = joints[s, 0] + (a - a2 * (y * y + z * z))
        joints[s + 1, 1] = joints[s, 1] + a2 * (w * z + x * y)
        joints[s + 1, 2] = joints[s, 2] + a2 * (x * z - w * y)
    # quat_to_matrix of the normalised quaternions: d = -R[:, 0], z_thigh = R[:, 2]
    for s in range(2):
        q = q_th if s == 0 else q_sh
        n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
        d = sc[s]
        d[0] = -(1 - 2 * (y * y + z * z))
        d[1] = -(2 * (x * y + w * z))
        d[2] = -(2 * (x * z - w * y))
        if s == 0:
            zt = sc[2]
            zt[0] = 2 * (x * z + w * y)
            zt[1] = 2 * (y * z - w * x)
            zt[2] = 1 - 2 * (x * x + y * y)
    dth, dsh, zt = sc[0], sc[1], sc[2]
    a, b, ax, s1, s2 = sc[3], sc[4], sc[5], sc[6], sc[7]
    # hip: from world down to the thigh's distal direction about -z_h (z_h: z_thigh made horizontal)
    a[0], a[1], a[2] = 0.0, 0.0, 1.0
    for i in range(3):
        b[i] = dth[i]
    ax[0], ax[1], ax[2] = -zt[0], -zt[1], -0.0
    angles[0] = _signed_angle_deg(a, b, ax, s1, s2)
    # knee: from the thigh's distal direction to the shank's about z_thigh
    for i in range(3):
        a[i] = dth[i]
        b[i] = dsh[i]
        ax[i] = zt[i]
    angles[1] = _signed_angle_deg(a, b, ax, s1, s2)
