"""numba kernel of the hybrid EKF (private). Same maths as :mod:`legtrack.fusion.model`.

Explicit loops on contiguous float64 arrays; the block structure is used: the
process model is block diagonal (two segments), and inside a segment only the
quaternion rows of ``Phi`` are non-trivial, so ``Phi P Phi^T`` costs O(n) rows;
measurement Jacobians are applied skipping their zeros. The update (eq. 26) is
``P - W W^T`` with ``W = P H^T L^-T`` (``S = L L^T``), which for the optimal gain equals the
Joseph form ``(I - K H) P (I - K H)^T + K R K^T`` of the NumPy reference and costs
``m n^2`` products instead of O(n^3).

Twins in :mod:`legtrack.fusion.model` (the NumPy reference): :func:`_predict_ws` =
``model.predict`` (eq. 22, eq. 23, eq. 24), :func:`meas1` = ``model.meas1`` (eq. 12, eq. 13),
:func:`meas2` = ``model.meas2`` (eq. 15, eq. 16, eq. 17, eq. 18), :func:`meas3` = ``model.meas3``
(eq. 19, eq. 20), :func:`_update` = ``model.kf_update`` (eq. 26), :func:`_normalize` =
``model.normalize``, :func:`_health` = ``model.health_check``; ``q_nabla`` (eq. 12:
``model.gd_step`` or ``model.triad_measurement``) is written in :func:`_run`.

Compile cost: numba optimises each function once on its own and again in the module of
every caller, with its callees linked in for inlining, so every level of calls costs a
re-optimisation of all the code below it. The calls are kept one level deep where they
can be: :func:`_run` calls :func:`_nonzeros` and :func:`_update_nz` itself (not through the
:func:`_update` wrapper, kept for the tests), computes ``q_nabla`` inline, and the TRIAD
measurement is written in scalars (no helpers, no scratch arrays).

The layouts (the state of eq. 5, the parameter vector ``pv``, event types, health bits, resume
stages) are those of :mod:`legtrack.fusion.layout`. :func:`_run` takes its arguments as
five records (:class:`~legtrack.fusion.layout.KernelEvents`,
:class:`~legtrack.fusion.layout.LoopState`, :class:`~legtrack.fusion.layout.KernelInputs`,
:class:`~legtrack.fusion.layout.KernelModel`, :class:`~legtrack.fusion.layout.KernelOutputs`).

Filter health (:mod:`legtrack.fusion.health`): after every event :func:`_health` checks the
state; on a failure :func:`_run` returns the event index with the per-segment reasons in
``LoopState.fail`` and the driver (:func:`legtrack.fusion.driver.run_events`) recovers in
Python (the same code as for the NumPy reference) and resumes the kernel with the carried
loop state.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .._jit import inner
from ..imu.gradient_descent import _gd_step_kernel   # eq. 9, eq. 10, eq. 11 (shared with legtrack.imu)
from .layout import (EV_CAMERA, EV_KNEE, EV_N_IMU, H_COV_NEGATIVE, H_COV_NOT_PD, H_GAP, H_NIS, H_NONFINITE,
                     H_QUAT_NORM, IB, IQ, IW, NC, NM, NS, PV_ACC_GATE, PV_BIAS_PSD, PV_BIAS_TAU, PV_CAMERA_MAX_REJECTS,
                     PV_CAMERA_POSE_PSD,
                     PV_CAMERA_NIS_GATE, PV_GD_ALPHA, PV_GD_MIN_RATE, PV_GRAVITY, PV_GYR_VAR, PV_HEALTH_CHOL_EVERY,
                     PV_HEALTH_NIS_MAX, PV_IMU_GAP_RESET, PV_KNEE_VAR, PV_MOUNT_PSD, PV_QNABLA_TRIAD,
                     PV_QUAT_NIS_GATE, PV_QUAT_PSD, PV_QUAT_VAR, PV_RATE_PSD, RATE_MAX, STAGE_AFTER_PREDICTION,
                     STAGE_AFTER_UPDATE, STAGE_GAP_RESET, STAGE_SKIP_GAP_TEST, pack_params)  # noqa: F401

# Reassociation and contraction only (no 'nnan'/'ninf': NaN marks missing data here).
_FM = {"reassoc", "contract", "nsz", "arcp"}
# A division by zero gives inf/NaN (as in the NumPy reference, run under errstate(all=
# "ignore")), which the health check then catches, instead of raising ZeroDivisionError;
# it also drops the zero test before every division (~5% of the kernel's time).
_EM = "numpy"


@inner()
def _offsets(n, nseg):
    """``layout.mount_offset(n), layout.camera_pose_offset(n)`` (-1: not in the state)."""
    extra = n - NS * nseg
    mo = -1
    if extra > 0 and (extra == NM * nseg or (nseg == 2 and extra == NM * nseg + NC)):
        mo = NS * nseg
    co = -1
    if nseg == 2 and (extra == NC or extra == NM * nseg + NC):
        co = n - NC
    return mo, co


@inner(fastmath=_FM, error_model=_EM)
def _health(x, P, nseg, chol, fail, L):
    """Cheap checks per segment (finite state and diagonal, unit quaternion, diagonal
    >= -1e-12), O(n); with ``chol`` also a Cholesky attempt of ``P + 1e-9 I`` (O(n^3),
    ``L`` (n, n) scratch: only its lower triangle is written and read). Reasons -> ``fail``.
    A segment's mounting states count as its own, the camera-pose states as every segment's."""
    n = P.shape[0]
    mo, co = _offsets(n, nseg)
    rc = 0
    if co >= 0:
        for i in range(co, co + NC):
            if not (math.isfinite(x[i]) and math.isfinite(P[i, i])):
                rc |= H_NONFINITE
            elif P[i, i] < -1e-12:
                rc |= H_COV_NEGATIVE
    anyf = False
    for s in range(nseg):
        o = NS * s
        r = 0
        for i in range(NS):
            if not (math.isfinite(x[o + i]) and math.isfinite(P[o + i, o + i])):
                r |= H_NONFINITE
            elif i < IQ and abs(x[o + i]) > RATE_MAX:
                r |= H_NONFINITE
            elif P[o + i, o + i] < -1e-12:
                r |= H_COV_NEGATIVE
        if mo >= 0:
            for i in range(mo + NM * s, mo + NM * (s + 1)):
                if not (math.isfinite(x[i]) and math.isfinite(P[i, i])):
                    r |= H_NONFINITE
                elif P[i, i] < -1e-12:
                    r |= H_COV_NEGATIVE
        r |= rc
        if r & H_NONFINITE == 0:
            nq = math.sqrt(x[o + IQ] * x[o + IQ] + x[o + IQ + 1] * x[o + IQ + 1]
                           + x[o + IQ + 2] * x[o + IQ + 2] + x[o + IQ + 3] * x[o + IQ + 3])
            if abs(nq - 1.0) > 1e-6:
                r |= H_QUAT_NORM
        fail[s] = r
        if r != 0:
            anyf = True
    if anyf or not chol:
        return anyf
    for i in range(n):
        for j in range(i + 1):
            acc = P[i, j]
            if i == j:
                acc += 1e-9
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                if not acc > 0.0:
                    for s in range(nseg):
                        fail[s] = H_COV_NOT_PD
                    return True
                L[i, i] = math.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
    return False


@inner(fastmath=_FM, error_model=_EM)
def _rot(q, v, out):
    w, ux, uy, uz = q[0], q[1], q[2], q[3]
    uu = ux * ux + uy * uy + uz * uz
    uv = ux * v[0] + uy * v[1] + uz * v[2]
    cx = uy * v[2] - uz * v[1]
    cy = uz * v[0] - ux * v[2]
    cz = ux * v[1] - uy * v[0]
    a = w * w - uu
    out[0] = a * v[0] + 2.0 * uv * ux + 2.0 * w * cx
    out[1] = a * v[1] + 2.0 * uv * uy + 2.0 * w * cy
    out[2] = a * v[2] + 2.0 * uv * uz + 2.0 * w * cz


@inner(fastmath=_FM, error_model=_EM)
def _drot_dq(q, v, J):
    """J (3, 4) = d rot(q, v) / dq."""
    w, ux, uy, uz = q[0], q[1], q[2], q[3]
    uv = ux * v[0] + uy * v[1] + uz * v[2]
    J[0, 0] = 2.0 * (w * v[0] + uy * v[2] - uz * v[1])
    J[1, 0] = 2.0 * (w * v[1] + uz * v[0] - ux * v[2])
    J[2, 0] = 2.0 * (w * v[2] + ux * v[1] - uy * v[0])
    u = (ux, uy, uz)
    for i in range(3):
        for j in range(3):
            val = u[i] * v[j] - v[i] * u[j]
            if i == j:
                val += uv
            J[i, 1 + j] = 2.0 * val
    # - w [v]x
    J[0, 2] += 2.0 * w * v[2]
    J[0, 3] -= 2.0 * w * v[1]
    J[1, 1] -= 2.0 * w * v[2]
    J[1, 3] += 2.0 * w * v[0]
    J[2, 1] += 2.0 * w * v[1]
    J[2, 2] -= 2.0 * w * v[0]


@inner(fastmath=_FM, error_model=_EM)
def _triad(q, acc, mag, field, out):
    """See model.triad_measurement (in scalars: no scratch)."""
    for i in range(4):
        out[i] = q[i]
    na = math.sqrt(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2])
    if not na > 0.0:
        return
    # up = rot(conj(q), [0, 0, -1]) (the terms of _rot with v = [0, 0, -1])
    w, ux, uy, uz = q[0], -q[1], -q[2], -q[3]
    uv = -uz
    aw = w * w - (ux * ux + uy * uy + uz * uz)
    u0 = 2.0 * uv * ux + 2.0 * w * (-uy)
    u1 = 2.0 * uv * uy + 2.0 * w * ux
    u2 = -aw + 2.0 * uv * uz
    nu = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    u0, u1, u2 = u0 / nu, u1 / nu, u2 / nu
    a0, a1, a2 = acc[0] / na, acc[1] / na, acc[2] / na
    dd = u0 * a0 + u1 * a1 + u2 * a2
    if 1.0 + dd < 1e-12:
        # antiparallel: a half turn about an axis normal to up (up x e_k, k its smallest entry)
        au0, au1, au2 = abs(u0), abs(u1), abs(u2)
        if au1 < au0 and au1 <= au2:
            ax0, ax1, ax2 = -u2, 0.0, u0                # up x e_y
        elif au2 < au0 and au2 < au1:
            ax0, ax1, ax2 = u1, -u0, 0.0                # up x e_z
        else:
            ax0, ax1, ax2 = 0.0, u2, -u1                # up x e_x
        nn = math.sqrt(ax0 * ax0 + ax1 * ax1 + ax2 * ax2)
        d0, d1, d2, d3 = 0.0, ax0 / nn, ax1 / nn, ax2 / nn
    else:
        d0 = 1.0 + dd
        d1 = u1 * a2 - u2 * a1
        d2 = u2 * a0 - u0 * a2
        d3 = u0 * a1 - u1 * a0
        nn = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3)
        d0, d1, d2, d3 = d0 / nn, d1 / nn, d2 / nn, d3 / nn
    # q1 = q * conj(dq)
    pw, px, py, pz = q[0], q[1], q[2], q[3]
    bw, bx, by, bz = d0, -d1, -d2, -d3
    e0 = pw * bw - px * bx - py * by - pz * bz
    e1 = pw * bx + px * bw + py * bz - pz * by
    e2 = pw * by - px * bz + py * bw + pz * bx
    e3 = pw * bz + px * by - py * bx + pz * bw
    nm = math.sqrt(mag[0] * mag[0] + mag[1] * mag[1] + mag[2] * mag[2])
    if nm > 0.0 and math.isfinite(nm):
        # rot(q1, mag), its first two entries (the terms of _rot)
        vx, vy, vz = mag[0], mag[1], mag[2]
        uv = e1 * vx + e2 * vy + e3 * vz
        aw = e0 * e0 - (e1 * e1 + e2 * e2 + e3 * e3)
        mx = aw * vx + 2.0 * uv * e1 + 2.0 * e0 * (e2 * vz - e3 * vy)
        my = aw * vy + 2.0 * uv * e2 + 2.0 * e0 * (e3 * vx - e1 * vz)
        fx, fy = field[0], field[1]
        if mx * mx + my * my > 0.0 and fx * fx + fy * fy > 0.0:
            psi = math.atan2(mx * fy - my * fx, mx * fx + my * fy)
            cw, sz = math.cos(0.5 * psi), math.sin(0.5 * psi)
            # [cw, 0, 0, sz] * q1
            e0, e1, e2, e3 = cw * e0 - sz * e3, cw * e1 - sz * e2, cw * e2 + sz * e1, cw * e3 + sz * e0
    nn = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2 + e3 * e3)
    out[0], out[1], out[2], out[3] = e0 / nn, e1 / nn, e2 / nn, e3 / nn


@njit(cache=True, fastmath=_FM, error_model=_EM)
def _predict(x, P, dt, nseg, pv, gnext, frac):
    """x, P over dt (in place); :func:`_predict_ws` with its scratch allocated here and no
    lookahead weight used earlier in the sample intervals (``lead = 0``)."""
    _predict_ws(x, P, dt, nseg, pv, gnext, frac, np.zeros(nseg), np.empty((2, 4, 4)), np.empty((4, 4, 3)),
                np.empty((3, 4)), np.empty((NS, P.shape[0])))


@inner(fastmath=_FM, error_model=_EM)
def _predict_ws(x, P, dt, nseg, pv, gnext, frac, lead, M44, M43, V4, T):
    """x, P over dt (in place): the process model (eq. 2, eq. 3, eq. 4; eq. 6) discretised
    (eq. 22, eq. 23, eq. 24). Block-diagonal Phi, see model.propagate_segment.

    ``P`` must be symmetric on entry (every kernel step leaves it so). Per segment only
    the bias and quaternion rows of ``Phi`` differ from the identity: ``Phi P`` is
    computed on those 7 rows (all ``n`` columns), ``(Phi P) Phi^T`` on those rows only,
    and the other rows' new columns are the mirror of the rows just computed (exactly
    what the column transform would give on a symmetric ``P``). Rows and columns of
    states beyond the segment blocks change only through these transforms.
    ``lead`` (nseg,): the weight ``sum frac dt`` the earlier steps of each segment's current
    sample interval put on its next gyro sample (``model.propagate_segment``'s ``lead_s``).
    States after the segment blocks are constant with PSD ``pv[PV_MOUNT_PSD]`` (the
    mounting states) or ``pv[PV_CAMERA_POSE_PSD]`` (the camera-pose states).
    Scratch: ``M44`` (2, 4, 4), ``M43`` (4, 4, 3), ``V4`` (3, 4), ``T`` (NS, n).
    """
    n = P.shape[0]
    mo, co = _offsets(n, nseg)
    for i in range(NS * nseg, n):
        P[i, i] += (pv[PV_CAMERA_POSE_PSD] if co >= 0 and i >= co else pv[PV_MOUNT_PSD]) * dt
    sw, sb, tau, sq = pv[PV_RATE_PSD], pv[PV_BIAS_PSD], pv[PV_BIAS_TAU], pv[PV_QUAT_PSD]
    e = math.exp(-dt / tau)
    h = 0.5 * dt
    Jq = M43[0]
    qn, qhat = V4[0], V4[1]
    for s in range(nseg):
        o = NS * s
        fr = frac[s]
        wx = (1.0 - fr) * x[o + IW] + fr * (gnext[s, 0] - x[o + IB])
        wy = (1.0 - fr) * x[o + IW + 1] + fr * (gnext[s, 1] - x[o + IB + 1])
        wz = (1.0 - fr) * x[o + IW + 2] + fr * (gnext[s, 2] - x[o + IB + 2])
        nw = math.sqrt(wx * wx + wy * wy + wz * wz)
        th = nw * h
        if th < 1e-5:
            c = 1.0 - 0.5 * th * th
            f = h * (1.0 - th * th / 6.0)
            g = -h * h * h / 3.0
            dcf = -h * h
        else:
            c = math.cos(th)
            sn = math.sin(th)
            f = sn / nw
            g = (h * c * nw - sn) / (nw * nw * nw)
            dcf = -h * f
        # delta = [c, f w]; D = d delta / d w = [dcf w^T; g w w^T + f I]; Jq = L(q) D,
        # qn = L(q) delta, in scalars: with L(q) = [lc | Lv] (first column lc = q) and
        # lw = Lv w, Jq[:, j] = w_j (dcf lc + g lw) + f Lv[:, j] and qn = c lc + f lw.
        a0, a1, a2, a3 = c, f * wx, f * wy, f * wz
        qw, qx, qy, qz = x[o + IQ], x[o + IQ + 1], x[o + IQ + 2], x[o + IQ + 3]
        lw0 = -qx * wx - qy * wy - qz * wz
        lw1 = qw * wx - qz * wy + qy * wz
        lw2 = qz * wx + qw * wy - qx * wz
        lw3 = -qy * wx + qx * wy + qw * wz
        c0 = dcf * qw + g * lw0
        c1 = dcf * qx + g * lw1
        c2 = dcf * qy + g * lw2
        c3 = dcf * qz + g * lw3
        j00, j01, j02 = wx * c0 - f * qx, wy * c0 - f * qy, wz * c0 - f * qz
        j10, j11, j12 = wx * c1 + f * qw, wy * c1 - f * qz, wz * c1 + f * qy
        j20, j21, j22 = wx * c2 + f * qz, wy * c2 + f * qw, wz * c2 - f * qx
        j30, j31, j32 = wx * c3 - f * qy, wy * c3 + f * qx, wz * c3 + f * qw
        Jq[0, 0], Jq[0, 1], Jq[0, 2] = j00, j01, j02
        Jq[1, 0], Jq[1, 1], Jq[1, 2] = j10, j11, j12
        Jq[2, 0], Jq[2, 1], Jq[2, 2] = j20, j21, j22
        Jq[3, 0], Jq[3, 1], Jq[3, 2] = j30, j31, j32
        qn[0] = c * qw + f * lw0
        qn[1] = c * qx + f * lw1
        qn[2] = c * qy + f * lw2
        qn[3] = c * qz + f * lw3
        # state
        for i in range(3):
            x[o + IB + i] *= e
        for i in range(4):
            x[o + IQ + i] = qn[i]
        # The quaternion rows of Phi: [Jqw | Jqb | Rd] = [(1 - fr) Jq | -fr Jq | R(delta)],
        # applied as Rd q + Jq ((1 - fr) w - fr b). Coefficients in scalars (no array
        # loads the stores into P could alias).
        cw, cb = 1.0 - fr, -fr
        # rows: Phi P (only the bias and quaternion rows of this segment change)
        for col in range(n):
            u0 = cw * P[o + IW, col] + cb * P[o + IB, col]
            u1 = cw * P[o + IW + 1, col] + cb * P[o + IB + 1, col]
            u2 = cw * P[o + IW + 2, col] + cb * P[o + IB + 2, col]
            q0, q1, q2, q3 = P[o + IQ, col], P[o + IQ + 1, col], P[o + IQ + 2, col], P[o + IQ + 3, col]
            P[o + IQ, col] = a0 * q0 - a1 * q1 - a2 * q2 - a3 * q3 + j00 * u0 + j01 * u1 + j02 * u2
            P[o + IQ + 1, col] = a1 * q0 + a0 * q1 + a3 * q2 - a2 * q3 + j10 * u0 + j11 * u1 + j12 * u2
            P[o + IQ + 2, col] = a2 * q0 - a3 * q1 + a0 * q2 + a1 * q3 + j20 * u0 + j21 * u1 + j22 * u2
            P[o + IQ + 3, col] = a3 * q0 + a2 * q1 - a1 * q2 + a0 * q3 + j30 * u0 + j31 * u1 + j32 * u2
            P[o + IB, col] *= e
            P[o + IB + 1, col] *= e
            P[o + IB + 2, col] *= e
        # columns: (Phi P) Phi^T on the changed rows ...
        for row in range(o + IB, o + NS):
            u0 = cw * P[row, o + IW] + cb * P[row, o + IB]
            u1 = cw * P[row, o + IW + 1] + cb * P[row, o + IB + 1]
            u2 = cw * P[row, o + IW + 2] + cb * P[row, o + IB + 2]
            q0, q1, q2, q3 = P[row, o + IQ], P[row, o + IQ + 1], P[row, o + IQ + 2], P[row, o + IQ + 3]
            P[row, o + IQ] = a0 * q0 - a1 * q1 - a2 * q2 - a3 * q3 + j00 * u0 + j01 * u1 + j02 * u2
            P[row, o + IQ + 1] = a1 * q0 + a0 * q1 + a3 * q2 - a2 * q3 + j10 * u0 + j11 * u1 + j12 * u2
            P[row, o + IQ + 2] = a2 * q0 - a3 * q1 + a0 * q2 + a1 * q3 + j20 * u0 + j21 * u1 + j22 * u2
            P[row, o + IQ + 3] = a3 * q0 + a2 * q1 - a1 * q2 + a0 * q3 + j30 * u0 + j31 * u1 + j32 * u2
            P[row, o + IB] *= e
            P[row, o + IB + 1] *= e
            P[row, o + IB + 2] *= e
        # ... and the mirror of the new rows on the others
        for row in range(n):
            if row < o + IB or row >= o + NS:
                for i in range(IB, NS):
                    P[row, o + i] = P[o + i, row]
        # Qd
        nq = math.sqrt(qn[0] * qn[0] + qn[1] * qn[1] + qn[2] * qn[2] + qn[3] * qn[3])
        for i in range(4):
            qhat[i] = qn[i] / nq
        gv0, gv1, gv2 = pv[PV_GYR_VAR + 3 * s], pv[PV_GYR_VAR + 1 + 3 * s], pv[PV_GYR_VAR + 2 + 3 * s]
        for i in range(3):
            P[o + IW + i, o + IW + i] += sw * dt
            P[o + IB + i, o + IB + i] += sb * 0.5 * tau * (1.0 - e * e)
        # the rate increment as far as the lookahead already integrated it (k = fr + lead/dt)
        kap = fr + (lead[s] / dt if dt > 0.0 else 0.0)
        cqw = sw * dt * (0.5 - kap)
        cqq = sw * dt * (1.0 / 3.0 - kap + kap * kap)
        for i in range(4):
            ji0, ji1, ji2 = Jq[i, 0], Jq[i, 1], Jq[i, 2]
            P[o + IQ + i, o + IW] += cqw * ji0
            P[o + IQ + i, o + IW + 1] += cqw * ji1
            P[o + IQ + i, o + IW + 2] += cqw * ji2
            P[o + IW, o + IQ + i] += cqw * ji0
            P[o + IW + 1, o + IQ + i] += cqw * ji1
            P[o + IW + 2, o + IQ + i] += cqw * ji2
            for j in range(4):
                jj0, jj1, jj2 = Jq[j, 0], Jq[j, 1], Jq[j, 2]
                acc = ji0 * jj0 + ji1 * jj1 + ji2 * jj2
                acc2 = ji0 * gv0 * jj0 + ji1 * gv1 * jj1 + ji2 * gv2 * jj2
                v = cqq * acc + fr * fr * acc2 - sq * dt * qhat[i] * qhat[j]
                if i == j:
                    v += sq * dt
                P[o + IQ + i, o + IQ + j] += v
        # symmetrise the bias and quaternion block (the column transform of the changed rows
        # rounds differently from their row transform; everything else is symmetric by
        # construction: mirrored, or Qd added to both halves)
        for i in range(o + IB, o + NS):
            for j in range(i + 1, o + NS):
                v = 0.5 * (P[i, j] + P[j, i])
                P[i, j] = v
                P[j, i] = v


@inner(fastmath=_FM, error_model=_EM)
def _normalize(x, P, nseg, qh):
    """Unit quaternions, ``P`` through the normalisation's Jacobian (symmetric ``P`` on
    entry; only the quaternion rows are transformed, their columns mirrored).
    Scratch: ``qh`` (4)."""
    n = P.shape[0]
    for s in range(nseg):
        i0 = NS * s + IQ
        nq = 0.0
        for i in range(4):
            nq += x[i0 + i] * x[i0 + i]
        nq = math.sqrt(nq)
        for i in range(4):
            qh[i] = x[i0 + i] / nq
        # J = (I - qh qh^T) / |q| applied as (p - qh (qh . p)) / |q| (scalars, see _predict_ws)
        h0, h1, h2, h3 = qh[0], qh[1], qh[2], qh[3]
        inq = 1.0 / nq
        for col in range(n):
            p0, p1, p2, p3 = P[i0, col], P[i0 + 1, col], P[i0 + 2, col], P[i0 + 3, col]
            d = h0 * p0 + h1 * p1 + h2 * p2 + h3 * p3
            P[i0, col] = (p0 - h0 * d) * inq
            P[i0 + 1, col] = (p1 - h1 * d) * inq
            P[i0 + 2, col] = (p2 - h2 * d) * inq
            P[i0 + 3, col] = (p3 - h3 * d) * inq
        for row in range(i0, i0 + 4):
            p0, p1, p2, p3 = P[row, i0], P[row, i0 + 1], P[row, i0 + 2], P[row, i0 + 3]
            d = h0 * p0 + h1 * p1 + h2 * p2 + h3 * p3
            P[row, i0] = (p0 - h0 * d) * inq
            P[row, i0 + 1] = (p1 - h1 * d) * inq
            P[row, i0 + 2] = (p2 - h2 * d) * inq
            P[row, i0 + 3] = (p3 - h3 * d) * inq
        for row in range(n):
            if row < i0 or row >= i0 + 4:
                for i in range(4):
                    P[row, i0 + i] = P[i0 + i, row]
        for i in range(i0, i0 + 4):
            for j in range(i + 1, i0 + 4):
                v = 0.5 * (P[i, j] + P[j, i])
                P[i, j] = v
                P[j, i] = v
        for i in range(4):
            x[i0 + i] = qh[i]


@inner(fastmath=_FM, error_model=_EM)
def _symmetrize(P):
    """``P <- (P + P^T) / 2`` in place."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = v
            P[j, i] = v


@inner(fastmath=_FM, error_model=_EM)
def _nonzeros(H, m, nzk, nzc):
    """The column indices of the nonzeros of the first ``m`` rows of ``H`` -> ``nzk`` (7, n)
    int64, their count per row -> ``nzc`` (7) int64."""
    n = H.shape[1]
    for j in range(m):
        c = 0
        for k in range(n):
            if H[j, k] != 0.0:
                nzk[j, c] = k
                c += 1
        nzc[j] = c


@njit(cache=True, fastmath=_FM, error_model=_EM)
def _update(x, P, y, H, R, m, S_out, gate, Wmn, Wmm, Wm, nzk, nzc):
    """EKF update (eq. 25, eq. 26); returns (nis, accepted). S_out (m, m) receives S.

    :func:`_nonzeros` of ``H`` into ``nzk, nzc``, then :func:`_update_nz` (:func:`_run`
    calls those two itself: this wrapper would be compiled into it a second time).
    """
    _nonzeros(H, m, nzk, nzc)
    return _update_nz(x, P, y, H, R, m, S_out, gate, Wmn, Wmm, Wm, nzk, nzc)


@inner(fastmath=_FM, error_model=_EM)
def _update_nz(x, P, y, H, R, m, S_out, gate, Wmn, Wmm, Wm, nzk, nzc):
    """EKF update (eq. 25, eq. 26) with the nonzeros of ``H`` given (``nzk (7, n), nzc (7)``
    int64 from :func:`_nonzeros`: a constant Jacobian's are found once); returns (nis,
    accepted). S_out (m, m) receives S.

    With ``S = L L^T`` (Cholesky) and ``W = P H^T L^-T`` (n, m) the update is
    ``x += W (L^-1 y)``, ``P -= W W^T`` and the NIS is ``|L^-1 y|^2``: the gain is the
    optimal one, for which ``(I - K H) P (I - K H)^T + K R K^T`` (Joseph form, the NumPy
    reference :func:`legtrack.fusion.model.kf_update`) equals ``P - K S K^T = P - W W^T``.
    This form subtracts one positive semi-definite rank-``m`` term (``m n^2`` products
    instead of the Joseph form's ``4 m n^2``); its rounding is that of the Joseph form's
    within a few ulps per update (the tests compare both, and a long run stays positive
    definite), and the periodic Cholesky test of the health check catches a loss of
    definiteness.

    Arrays are kept as (m, n) (transposed) so that every inner loop runs along a
    contiguous row: ``U^T = H P`` (P symmetric) from the nonzero columns of ``H``,
    ``W^T = L^-1 U^T`` (forward substitution: on whole rows, or for 6 and 7 rows, the row
    counts of measurements 3 and 1, in one pass over the columns with ``L`` in scalars; 6
    rows run as 7 with a zero seventh row, which adds exact zeros), ``P -= W W^T`` in one
    pass over ``P`` for 6 and 7 rows (three rows of ``W^T`` per pass otherwise). Every loop
    indexes the 2-D arrays directly (no row views: a view costs a reference-count round
    trip). Scratch
    (m <= 7): ``Wmn`` (3, 7, n) (``U^T``, ``W^T``), ``Wmm`` (2, 7, 7) (``S``, ``L``), ``Wm`` (2,
    7) (``L^-1 y``, ``1 / diag(L)``).
    """
    n = P.shape[0]
    # U^T = Wmn[0], W^T = Wmn[1], S = Wmm[0], L = Wmm[1], z = L^-1 y = Wm[0], 1 / diag(L) = Wm[1]
    # U^T = H P, two nonzero columns of H (rows of P) at a time
    for j in range(m):
        c = nzc[j]
        if c == 0:
            for i in range(n):
                Wmn[0, j, i] = 0.0
            continue
        t = 1
        k0 = nzk[j, 0]
        h0 = H[j, k0]
        if c % 2 == 0:
            k1 = nzk[j, 1]
            h1 = H[j, k1]
            for i in range(n):
                Wmn[0, j, i] = h0 * P[k0, i] + h1 * P[k1, i]
            t = 2
        else:
            for i in range(n):
                Wmn[0, j, i] = h0 * P[k0, i]
        while t < c:
            k0, k1 = nzk[j, t], nzk[j, t + 1]
            h0, h1 = H[j, k0], H[j, k1]
            for i in range(n):
                Wmn[0, j, i] += h0 * P[k0, i] + h1 * P[k1, i]
            t += 2
    # S = H U + R (upper triangle from the nonzeros of H, mirrored)
    for a in range(m):
        for b in range(a, m):
            acc = 0.5 * (R[a, b] + R[b, a])
            for t in range(nzc[a]):
                k = nzk[a, t]
                acc += H[a, k] * Wmn[0, b, k]
            Wmm[0, a, b] = acc
            Wmm[0, b, a] = acc
    for a in range(m):
        for b in range(m):
            S_out[a, b] = Wmm[0, a, b]
    # Cholesky S = L L^T (lower triangle of L); z = L^-1 y, nis = |z|^2
    nis = 0.0
    for i in range(m):
        for j in range(i + 1):
            acc = Wmm[0, i, j]
            for k in range(j):
                acc -= Wmm[1, i, k] * Wmm[1, j, k]
            if i == j:
                if not acc > 0.0:
                    return np.inf, False
                d = math.sqrt(acc)
                Wmm[1, i, i] = d
                Wm[1, i] = 1.0 / d
            else:
                Wmm[1, i, j] = acc * Wm[1, j]
        acc = y[i]
        for k in range(i):
            acc -= Wmm[1, i, k] * Wm[0, k]
        Wm[0, i] = acc * Wm[1, i]
        nis += Wm[0, i] * Wm[0, i]
    if not nis <= gate:
        return nis, False
    # W^T = L^-1 U^T (forward substitution); x += W z. For 6 and 7 rows in one pass over
    # the columns with L's entries in scalars (6 rows as 7 with a zero seventh: its W row
    # comes out zero and adds nothing below), else on whole rows
    if m >= 6:
        if m == 6:
            for c in range(n):
                Wmn[0, 6, c] = 0.0
            for k in range(6):
                Wmm[1, 6, k] = 0.0
            Wm[0, 6] = 0.0
            Wm[1, 6] = 0.0
        i0, i1, i2, i3, i4, i5, i6 = Wm[1, 0], Wm[1, 1], Wm[1, 2], Wm[1, 3], Wm[1, 4], Wm[1, 5], Wm[1, 6]
        z0, z1, z2, z3, z4, z5, z6 = Wm[0, 0], Wm[0, 1], Wm[0, 2], Wm[0, 3], Wm[0, 4], Wm[0, 5], Wm[0, 6]
        l10 = Wmm[1, 1, 0]
        l20, l21 = Wmm[1, 2, 0], Wmm[1, 2, 1]
        l30, l31, l32 = Wmm[1, 3, 0], Wmm[1, 3, 1], Wmm[1, 3, 2]
        l40, l41, l42, l43 = Wmm[1, 4, 0], Wmm[1, 4, 1], Wmm[1, 4, 2], Wmm[1, 4, 3]
        l50, l51, l52, l53, l54 = Wmm[1, 5, 0], Wmm[1, 5, 1], Wmm[1, 5, 2], Wmm[1, 5, 3], Wmm[1, 5, 4]
        l60, l61, l62, l63 = Wmm[1, 6, 0], Wmm[1, 6, 1], Wmm[1, 6, 2], Wmm[1, 6, 3]
        l64, l65 = Wmm[1, 6, 4], Wmm[1, 6, 5]
        for c in range(n):
            w0 = Wmn[0, 0, c] * i0
            w1 = (Wmn[0, 1, c] - l10 * w0) * i1
            w2 = (Wmn[0, 2, c] - l20 * w0 - l21 * w1) * i2
            w3 = (Wmn[0, 3, c] - l30 * w0 - l31 * w1 - l32 * w2) * i3
            w4 = (Wmn[0, 4, c] - l40 * w0 - l41 * w1 - l42 * w2 - l43 * w3) * i4
            w5 = (Wmn[0, 5, c] - l50 * w0 - l51 * w1 - l52 * w2 - l53 * w3 - l54 * w4) * i5
            w6 = (Wmn[0, 6, c] - l60 * w0 - l61 * w1 - l62 * w2 - l63 * w3 - l64 * w4 - l65 * w5) * i6
            Wmn[1, 0, c], Wmn[1, 1, c], Wmn[1, 2, c], Wmn[1, 3, c] = w0, w1, w2, w3
            Wmn[1, 4, c], Wmn[1, 5, c], Wmn[1, 6, c] = w4, w5, w6
            x[c] += w0 * z0 + w1 * z1 + w2 * z2 + w3 * z3 + w4 * z4 + w5 * z5 + w6 * z6
    for i in range(m if m < 6 else 0):
        for c in range(n):
            Wmn[1, i, c] = Wmn[0, i, c]
        for k in range(i):
            lik = Wmm[1, i, k]
            for c in range(n):
                Wmn[1, i, c] -= lik * Wmn[1, k, c]
        inv = Wm[1, i]
        zi = Wm[0, i]
        for c in range(n):
            Wmn[1, i, c] *= inv
            x[c] += Wmn[1, i, c] * zi
    # (no symmetrisation here: P[i, j] and P[j, i] subtract the same products, the
    # following normalisation and prediction mirror the rows they transform, and
    # :func:`_symmetrize` runs before every periodic Cholesky test)
    # P -= W W^T: one pass over P for the row counts of measurements 1 and 3 (7, 6: W's
    # seventh row zero), else three (or fewer) columns of W at a time
    if m >= 6:
        for i in range(n):
            c0, c1, c2, c3 = Wmn[1, 0, i], Wmn[1, 1, i], Wmn[1, 2, i], Wmn[1, 3, i]
            c4, c5, c6 = Wmn[1, 4, i], Wmn[1, 5, i], Wmn[1, 6, i]
            for j in range(n):
                P[i, j] -= (c0 * Wmn[1, 0, j] + c1 * Wmn[1, 1, j] + c2 * Wmn[1, 2, j] + c3 * Wmn[1, 3, j]
                            + c4 * Wmn[1, 4, j] + c5 * Wmn[1, 5, j] + c6 * Wmn[1, 6, j])
        return nis, True
    a = 0
    while a < m:
        r = m - a
        if r >= 3:
            for i in range(n):
                c0, c1, c2 = Wmn[1, a, i], Wmn[1, a + 1, i], Wmn[1, a + 2, i]
                for j in range(n):
                    P[i, j] -= c0 * Wmn[1, a, j] + c1 * Wmn[1, a + 1, j] + c2 * Wmn[1, a + 2, j]
            a += 3
        elif r == 2:
            for i in range(n):
                c0, c1 = Wmn[1, a, i], Wmn[1, a + 1, i]
                for j in range(n):
                    P[i, j] -= c0 * Wmn[1, a, j] + c1 * Wmn[1, a + 1, j]
            a += 2
        else:
            for i in range(n):
                c0 = Wmn[1, a, i]
                for j in range(n):
                    P[i, j] -= c0 * Wmn[1, a, j]
            a += 1
    return nis, True


@inner(fastmath=_FM, error_model=_EM)
def meas1_jacobians(nseg, n, pv, H1, R1):
    """Measurement 1's Jacobians ``H1 (nseg, 7, n)`` and noises ``R1 (nseg, 7, 7)`` (eq. 13),
    constant per segment (0/1 selectors): gyro rows ``w + b``, quaternion rows ``q``."""
    for s in range(nseg):
        o = NS * s
        for k in range(3):
            H1[s, k, o + IW + k] = 1.0
            H1[s, k, o + IB + k] = 1.0
            R1[s, k, k] = pv[PV_GYR_VAR + 3 * s + k]
        for k in range(4):
            H1[s, 3 + k, o + IQ + k] = 1.0
            R1[s, 3 + k, 3 + k] = pv[PV_QUAT_VAR + 4 * s + k]


@inner(fastmath=_FM, error_model=_EM)
def meas1(x, o, gyr, qn, use_q, y):
    """Measurement 1 (eq. 12, eq. 13) of the segment at offset ``o``, ``model.meas1``: the
    innovation ``y = [gyr - (w + b), q_nabla - q]`` (7,), or its first 3 entries without
    the quaternion part (``use_q`` False); ``q_nabla`` (``qn``) sign-aligned with ``q``
    first. The Jacobian is constant (:func:`meas1_jacobians`)."""
    for k in range(3):
        y[k] = gyr[k] - x[o + IW + k] - x[o + IB + k]
    if use_q:
        dot = 0.0
        for k in range(4):
            dot += qn[k] * x[o + IQ + k]
        sg = 1.0 if dot >= 0.0 else -1.0
        for k in range(4):
            y[3 + k] = sg * qn[k] - x[o + IQ + k]


@inner(fastmath=_FM, error_model=_EM)
def meas2(x, f, dw, lever, y, H2, a, r3, J, Mq, ek):
    """Measurement 2 (eq. 15, eq. 16, eq. 17, eq. 18: the knee constraint in acceleration form),
    ``model.meas2``:
    ``h = rot(q_u, a_u) - rot(q_l, a_l)``, ``z = 0``, ``a_s = f_s + w_s x (w_s x r_s) +
    dw_s x r_s``; ``f, dw, lever`` (2, 3). The innovation ``-h`` -> ``y (3,)``, the
    Jacobian's rate and quaternion columns -> ``H2 (3, n)`` (its other columns stay zero).
    Scratch: ``a, r3, ek (3,)``, ``J (3, 4)``, ``Mq (3, 3)``."""
    for j in range(3):
        y[j] = 0.0
    for s in range(2):
        o = NS * s
        sign = 1.0 if s == 0 else -1.0
        w = x[o + IW:o + IW + 3]
        fs = f[s]
        dws = dw[s]
        rr = lever[s]
        # a = f + w x (w x r) + dw x r
        wr = w[0] * rr[0] + w[1] * rr[1] + w[2] * rr[2]
        ww = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
        a[0] = fs[0] + w[0] * wr - rr[0] * ww + dws[1] * rr[2] - dws[2] * rr[1]
        a[1] = fs[1] + w[1] * wr - rr[1] * ww + dws[2] * rr[0] - dws[0] * rr[2]
        a[2] = fs[2] + w[2] * wr - rr[2] * ww + dws[0] * rr[1] - dws[1] * rr[0]
        q = x[o + IQ:o + IQ + 4]
        _rot(q, a, r3)
        _drot_dq(q, a, J)
        for i in range(3):
            y[i] -= sign * r3[i]
            for k in range(4):
                H2[i, o + IQ + k] = sign * J[i, k]
        # d/dw: Mq @ Jw, Mq columns = rot(q, e_k), Jw = (w.r) I + w r^T - 2 r w^T
        for k in range(3):
            for i in range(3):
                ek[i] = 1.0 if i == k else 0.0
            _rot(q, ek, r3)
            for i in range(3):
                Mq[i, k] = r3[i]
        for i in range(3):
            for j in range(3):
                sacc = 0.0
                for k in range(3):
                    jw = w[k] * rr[j] - 2.0 * rr[k] * w[j]
                    if k == j:
                        jw += wr
                    sacc += Mq[i, k] * jw
                H2[i, o + IW + j] = sign * sacc


@inner(fastmath=_FM, error_model=_EM)
def _pose_rot(x, co, g, r, dr):
    """``model.camera_pose_rotation``: ``r = R(delta)^T g`` (3,) and ``dr = d r / d delta``
    (3, 3), ``delta = x[co:co + 3]``."""
    u0, u1, u2 = 0.5 * x[co], 0.5 * x[co + 1], 0.5 * x[co + 2]
    uu = u0 * u0 + u1 * u1 + u2 * u2
    ug = u0 * g[0] + u1 * g[1] + u2 * g[2]
    n2 = 1.0 + uu
    a = 1.0 - uu
    # f = (1 - u.u) g + 2 (u.g) u - 2 u x g
    f0 = a * g[0] + 2.0 * ug * u0 - 2.0 * (u1 * g[2] - u2 * g[1])
    f1 = a * g[1] + 2.0 * ug * u1 - 2.0 * (u2 * g[0] - u0 * g[2])
    f2 = a * g[2] + 2.0 * ug * u2 - 2.0 * (u0 * g[1] - u1 * g[0])
    r[0], r[1], r[2] = f0 / n2, f1 / n2, f2 / n2
    u = (u0, u1, u2)
    f = (f0, f1, f2)
    for i in range(3):
        for j in range(3):
            d = -2.0 * g[i] * u[j] + 2.0 * u[i] * g[j]
            if i == j:
                d += 2.0 * ug
            dr[i, j] = 0.5 * (d / n2 - 2.0 * f[i] * u[j] / (n2 * n2))
    # + 2 [g]x / n2 (halved)
    dr[0, 1] -= g[2] / n2
    dr[0, 2] += g[1] / n2
    dr[1, 0] += g[2] / n2
    dr[1, 2] -= g[0] / n2
    dr[2, 0] -= g[1] / n2
    dr[2, 1] += g[0] / n2


@inner(fastmath=_FM, error_model=_EM)
def meas3(x, kind, z, Amat, Rcw, nseg, mo, yc, Hc, vs, dvs, uu, r3, J, co, Reff, gw, dR):
    """Measurement 3 (eq. 19, eq. 20; camera joint-difference vectors), ``model.meas3``.

    ``kind`` 1: hip->knee; 2: knee->ankle; 3: both; 4: hip->ankle (knee missing).
    ``h_j = R_camera_world sum_s rot(q_s, v_s)``, ``v_s = Amat[s] u(theta_s)`` (``u`` the
    mounting states' direction, ``model.mount_direction``; ``[1, 0, 0]`` without them, ``mo
    = -1``); with the camera-pose states (``co >= 0``) ``R_camera_world = Rcw R(delta)^T``
    (``model.camera_pose_rotation``), else ``Rcw``. The innovation ``z - h`` -> ``yc (6,)``,
    the Jacobian -> ``Hc (6, n)`` (the first ``m`` rows). Returns ``m`` (3 or 6). Scratch:
    ``vs (nseg, 3)``, ``dvs (nseg, 3, NM)``, ``uu, r3, gw (3,)``, ``J (3, 4)``, ``Reff, dR
    (3, 3)``.
    """
    n = x.shape[0]
    nrow = 2 if kind == 3 else 1
    m = 3 * nrow
    for j in range(6):
        for k in range(n):
            Hc[j, k] = 0.0
    if co >= 0:
        # Reff = Rcw R(delta)^T, column k = Rcw (R(delta)^T e_k)
        for k in range(3):
            for i in range(3):
                uu[i] = 1.0 if i == k else 0.0
            _pose_rot(x, co, uu, r3, dR)
            for i in range(3):
                Reff[i, k] = Rcw[i, 0] * r3[0] + Rcw[i, 1] * r3[1] + Rcw[i, 2] * r3[2]
    else:
        for i in range(3):
            for k in range(3):
                Reff[i, k] = Rcw[i, k]
    # the segment vectors in the sensor frames (turned by the mounting states) and
    # their Jacobians: du/dtheta = (I - u u^T) / |w| [[0, 0], [0, 1], [-1, 0]]
    for s in range(nseg):
        if mo >= 0:
            ty = x[mo + NM * s]
            tz = x[mo + NM * s + 1]
            nw = math.sqrt(1.0 + ty * ty + tz * tz)
            uu[0], uu[1], uu[2] = 1.0 / nw, tz / nw, -ty / nw
            for i in range(3):
                au = Amat[s, i, 0] * uu[0] + Amat[s, i, 1] * uu[1] + Amat[s, i, 2] * uu[2]
                vs[s, i] = au
                dvs[s, i, 0] = (au * uu[2] - Amat[s, i, 2]) / nw     # A (u u_z - e_z) / |w|
                dvs[s, i, 1] = (Amat[s, i, 1] - au * uu[1]) / nw     # A (e_y - u u_y) / |w|
        else:
            for i in range(3):
                vs[s, i] = Amat[s, i, 0]
    for j in range(nrow):
        if kind == 1:
            s0, s1 = 0, -1
        elif kind == 2:
            s0, s1 = 1, -1
        elif kind == 3:
            s0, s1 = j, -1
        else:
            s0, s1 = 0, 1
        for i in range(3):
            yc[3 * j + i] = z[3 * j + i]
            gw[i] = 0.0
        for s in (s0, s1):
            if s < 0:
                continue
            o = NS * s
            q = x[o + IQ:o + IQ + 4]
            _rot(q, vs[s], r3)
            _drot_dq(q, vs[s], J)
            for i in range(3):
                gw[i] += r3[i]
            for i in range(3):
                sacc = 0.0
                for k in range(3):
                    sacc += Reff[i, k] * r3[k]
                yc[3 * j + i] -= sacc
                for c in range(4):
                    sacc = 0.0
                    for k in range(3):
                        sacc += Reff[i, k] * J[k, c]
                    Hc[3 * j + i, o + IQ + c] = sacc
            if mo >= 0:
                # d h / d theta_s = Reff M(q) dv_s (M(q) e = rot(q, e))
                for c in range(NM):
                    for k in range(3):
                        uu[k] = dvs[s, k, c]
                    _rot(q, uu, r3)
                    for i in range(3):
                        sacc = 0.0
                        for k in range(3):
                            sacc += Reff[i, k] * r3[k]
                        Hc[3 * j + i, mo + NM * s + c] = sacc
        if co >= 0:
            # d h / d delta = Rcw d(R(delta)^T g) / d delta, g = sum_s rot(q_s, v_s)
            _pose_rot(x, co, gw, r3, dR)
            for i in range(3):
                for c in range(3):
                    Hc[3 * j + i, co + c] = Rcw[i, 0] * dR[0, c] + Rcw[i, 1] * dR[1, c] + Rcw[i, 2] * dR[2, c]
    return m


@njit(cache=True, fastmath=_FM, error_model=_EM)
def _run(ev, st, inp, mdl, out, e_start):
    """Events ``e_start..``; returns the index of an event after which the health check
    failed (``st.fail`` holds the reasons; its row is not written) or -1 at the end.

    ``ev`` :data:`~legtrack.fusion.layout.KernelEvents`, ``st``
    :data:`~legtrack.fusion.layout.LoopState` (read and written), ``inp``
    :data:`~legtrack.fusion.layout.KernelInputs`, ``mdl``
    :data:`~legtrack.fusion.layout.KernelModel`, ``out``
    :data:`~legtrack.fusion.layout.KernelOutputs`. On a stop ``st.stage`` says how to
    resume (``STAGE_*``): ``STAGE_AFTER_PREDICTION``, the failure was found after the
    prediction of event ``e`` (resume at ``e``); ``STAGE_GAP_RESET``, event ``e`` is a
    segment's first sample after a gap longer than ``imu_gap_reset_s`` (resume at ``e``
    with ``STAGE_SKIP_GAP_TEST``: the gap test is then skipped); ``STAGE_AFTER_UPDATE``,
    after its update (resume at ``e + 1``).

    ``n = P.shape[0]`` (the segment blocks first, any further states after them). All
    scratch is allocated once here.
    """
    ev_t, ev_type, ev_idx, ev_row = ev.t, ev.type, ev.idx, ev.row
    x, P, fail, nis_buf = st.x, st.P, st.fail, st.nis_buf
    t_last, nxt, wcnt, wpos, lead = st.t_last, st.nxt, st.wcnt, st.wpos, st.lead
    imu_t, imu_n, imu_gyr, imu_acc, imu_mag = inp.imu_t, inp.imu_n, inp.imu_gyr, inp.imu_acc, inp.imu_mag
    knee_f, knee_dw, cam_kind, cam_z, cam_R = inp.knee_f, inp.knee_dw, inp.cam_kind, inp.cam_z, inp.cam_R
    pv, field, Amat, lever, Rcw = mdl.pv, mdl.field, mdl.Amat, mdl.lever, mdl.Rcw
    x_out, pdiag_out = out.x_out, out.pdiag_out
    d1_y, d1_s, d1_nis, d1_gate = out.d1_y, out.d1_s, out.d1_nis, out.d1_gate
    d2_y, d2_s, d2_nis = out.d2_y, out.d2_s, out.d2_nis
    d3_y, d3_s, d3_nis, d3_ok = out.d3_y, out.d3_s, out.d3_nis, out.d3_ok
    nseg = t_last.shape[0]
    n = P.shape[0]
    mo, co = _offsets(n, nseg)
    t = st.t[0]
    n_rej = st.n_rej[0]
    W = nis_buf.shape[1]
    chol_every = np.int64(pv[PV_HEALTH_CHOL_EVERY])
    H1 = np.zeros((nseg, 7, n))
    R1 = np.zeros((nseg, 7, 7))
    meas1_jacobians(nseg, n, pv, H1, R1)
    nzk1 = np.empty((nseg, 7, n), np.int64)     # their nonzeros, found once
    nzc1 = np.empty((nseg, 7), np.int64)
    for s in range(nseg):
        _nonzeros(H1[s], np.int64(7), nzk1[s], nzc1[s])
    # measurement 2: the columns written by meas2 are rewritten at every knee event
    H2 = np.zeros((3, n))
    R2 = np.zeros((3, 3))
    for j in range(3):
        R2[j, j] = pv[PV_KNEE_VAR]
    y = np.zeros(7)
    Hc = np.zeros((6, n))
    yc = np.zeros(6)
    S = np.zeros((7, 7))
    Sc = np.zeros((6, 6))
    vs = np.zeros((nseg, 3))
    dvs = np.zeros((nseg, 3, NM))
    uu = np.empty(3)
    gw = np.empty(3)
    Reff = np.empty((3, 3))
    dR = np.empty((3, 3))
    qn = np.empty(4)
    gb = np.empty(3)
    r3 = np.empty(3)
    J = np.empty((3, 4))
    a = np.empty(3)
    Mq = np.empty((3, 3))
    ek = np.zeros(3)
    # scratch of the steps
    Lh = np.empty((n, n))
    M44 = np.empty((2, 4, 4))
    M43 = np.empty((4, 4, 3))
    V4 = np.empty((3, 4))
    Tp = np.empty((NS, n))
    Wmn = np.empty((3, 7, n))
    Wmm = np.empty((2, 7, 7))
    Wm = np.empty((2, 7))
    nzk = np.empty((7, n), np.int64)
    nzc = np.empty(7, np.int64)
    qh = np.empty(4)
    grad4 = np.empty(4)
    nf = math.sqrt(field[0] * field[0] + field[1] * field[1] + field[2] * field[2])
    has_field = nf > 0.0
    fdir = np.zeros(3)
    if has_field:
        for k in range(3):
            fdir[k] = field[k] / nf
    gnext = np.zeros((nseg, 3))
    frac = np.zeros(nseg)
    ret = -1
    skip_gap = e_start if st.stage[0] == STAGE_SKIP_GAP_TEST else -1
    st.stage[0] = STAGE_AFTER_UPDATE
    for e in range(e_start, ev_t.shape[0]):
        te = ev_t[e]
        if te > t:
            # eq. 22, eq. 23, eq. 24, the rate interpolated towards each segment's next sample
            for s in range(nseg):
                frac[s] = 0.0
                j = nxt[s]
                if j < imu_n[s] and not math.isnan(t_last[s]):
                    tn = imu_t[s, j]
                    if tn >= te and tn > t_last[s]:
                        fr = (0.5 * (t + te) - t_last[s]) / (tn - t_last[s])
                        frac[s] = min(1.0, max(0.0, fr))
                        for k in range(3):
                            gnext[s, k] = imu_gyr[s, j, k]
            _predict_ws(x, P, te - t, nseg, pv, gnext, frac, lead, M44, M43, V4, Tp)
            for s in range(nseg):
                lead[s] += frac[s] * (te - t)
            t = te
            # Health after the prediction, before the update can spread a bad block
            # (the caller recovers and resumes at this same event, without predicting).
            if _health(x, P, nseg, np.bool_(False), fail, Lh):
                ret = e
                st.stage[0] = STAGE_AFTER_PREDICTION
                break
        typ = ev_type[e]
        idx = ev_idx[e]
        if typ < EV_N_IMU and e != skip_gap and not math.isnan(t_last[typ]) and \
                te - t_last[typ] > pv[PV_IMU_GAP_RESET]:
            # first sample after a long gap: the caller re-initialises the segment from it
            for s in range(nseg):
                fail[s] = 0
            fail[typ] = H_GAP
            ret = e
            st.stage[0] = STAGE_GAP_RESET
            break
        if typ < EV_N_IMU:
            s = typ
            o = NS * s
            dt = 0.0 if math.isnan(t_last[s]) else te - t_last[s]
            t_last[s] = te
            lead[s] = 0.0          # a new sample interval: no lookahead used in it yet
            nxt[s] = idx + 1
            gyr = imu_gyr[s, idx]
            acc = imu_acc[s, idx]
            na = math.sqrt(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2])
            use_q = abs(na - pv[PV_GRAVITY]) <= pv[PV_ACC_GATE]          # eq. 14
            m = 7 if use_q else 3
            if use_q:
                # q_nabla (eq. 12): one gradient-descent step (eq. 9, eq. 10, eq. 11) from the prior,
                # or the static TRIAD solution; model.gd_step / model.triad_measurement
                if pv[PV_QNABLA_TRIAD] == 1.0:
                    _triad(x[o + IQ:o + IQ + 4], acc, imu_mag[s, idx], field, qn)
                else:
                    for k in range(3):
                        gb[k] = gyr[k] - x[o + IB + k]
                    _gd_step_kernel(x[o + IQ:o + IQ + 4], gb, acc, imu_mag[s, idx], fdir, has_field, dt,
                                    pv[PV_GD_ALPHA], pv[PV_GD_MIN_RATE], np.int64(0), qn, grad4)
            meas1(x, o, gyr, qn, use_q, y)
            ok = False
            nis = 0.0
            if use_q:
                nis, ok = _update_nz(x, P, y, H1[s], R1[s], np.int64(7), S, pv[PV_QUAT_NIS_GATE], Wmn, Wmm, Wm,
                                     nzk1[s], nzc1[s])
                if not ok:
                    use_q = False
                    m = 3
            if not use_q:
                nis, ok = _update_nz(x, P, y, H1[s], R1[s], np.int64(3), S, np.inf, Wmn, Wmm, Wm, nzk1[s], nzc1[s])
            if ok:
                _normalize(x, P, nseg, qh)
            for k in range(7):
                d1_y[s, idx, k] = y[k] if k < m else np.nan
                d1_s[s, idx, k] = S[k, k] if k < m else np.nan
            d1_nis[s, idx] = nis
            d1_gate[s, idx] = use_q
            if not math.isnan(nis):
                nis_buf[s, wpos[s]] = nis / m
                wpos[s] = (wpos[s] + 1) % W
                if wcnt[s] < W:
                    wcnt[s] += 1
        elif typ == EV_KNEE:
            meas2(x, knee_f[idx], knee_dw[idx], lever, y, H2, a, r3, J, Mq, ek)
            _nonzeros(H2, np.int64(3), nzk, nzc)
            nis, ok = _update_nz(x, P, y, H2, R2, np.int64(3), S, np.inf, Wmn, Wmm, Wm, nzk, nzc)
            if ok:
                _normalize(x, P, nseg, qh)
            for i in range(3):
                d2_y[idx, i] = y[i]
                for j in range(3):
                    d2_s[idx, i, j] = S[i, j]
            d2_nis[idx] = nis
        elif typ == EV_CAMERA:
            kind = cam_kind[idx]
            if kind == 0:
                d3_ok[idx] = False
                d3_nis[idx] = np.nan
            else:
                m = meas3(x, kind, cam_z[idx], Amat, Rcw, nseg, mo, yc, Hc, vs, dvs, uu, r3, J, co, Reff, gw, dR)
                gate = pv[PV_CAMERA_NIS_GATE] if n_rej < pv[PV_CAMERA_MAX_REJECTS] else np.inf
                _nonzeros(Hc, m, nzk, nzc)
                nis, ok = _update_nz(x, P, yc, Hc, cam_R[idx], m, Sc, gate, Wmn, Wmm, Wm, nzk, nzc)
                n_rej = 0 if ok else n_rej + 1
                if ok:
                    _normalize(x, P, nseg, qh)
                for i in range(6):
                    d3_y[idx, i] = yc[i] if i < m else np.nan
                    for j in range(6):
                        d3_s[idx, i, j] = Sc[i, j] if (i < m and j < m) else np.nan
                d3_nis[idx] = nis
                d3_ok[idx] = ok
        # Filter health after the event.
        chol = chol_every > 0 and (e + 1) % chol_every == 0
        if chol:
            _symmetrize(P)
        bad = _health(x, P, nseg, chol, fail, Lh)
        if typ < EV_N_IMU and wcnt[typ] >= W and not bad:
            wsum = 0.0
            for k in range(W):
                wsum += nis_buf[typ, k]
            if wsum / W > pv[PV_HEALTH_NIS_MAX]:
                fail[typ] |= H_NIS
                bad = True
        if bad:
            ret = e
            break
        row = ev_row[e]
        if row >= 0:
            for i in range(n):
                x_out[row, i] = x[i]
                pdiag_out[row, i] = P[i, i]
    if ret < 0:
        st.stage[0] = STAGE_AFTER_UPDATE
    st.t[0] = t
    st.n_rej[0] = n_rej
    return ret
