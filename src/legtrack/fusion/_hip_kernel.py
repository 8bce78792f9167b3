"""numba kernels of the hip and the chain (private): the hip smoother (NumPy reference
:func:`legtrack.fusion.hip.smooth_hip` with ``backend="numpy"``), and the per-frame GLS hip,
the joint refinement, the row-wise slerp and the gap-aware interpolation of
:mod:`legtrack.fusion.chain` (each tested to agree with its ``backend="numpy"`` reference)."""
from __future__ import annotations

import numpy as np
from numba import njit

from .._jit import inner
# the 3x3 inverse by the adjugate, shared with the split filter; numba's cache keys these
# kernels on this file only, so an edit to it there needs the cache folder cleared
from ..imu.split import _inv3


@inner()
def _mm(A, B, out):
    """``out = A B`` (explicit loops, the sum over ``k`` in order)."""
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            s = 0.0
            for k in range(A.shape[1]):
                s += A[i, k] * B[k, j]
            out[i, j] = s


@inner()
def _mmt(A, B, out):
    """``out = A B^T`` (explicit loops, the sum over ``k`` in order)."""
    for i in range(A.shape[0]):
        for j in range(B.shape[0]):
            s = 0.0
            for k in range(A.shape[1]):
                s += A[i, k] * B[j, k]
            out[i, j] = s


@inner()
def _affine3(R, v, p, out):
    """``out = p + R v`` (3-vectors)."""
    for i in range(3):
        s = p[i]
        for j in range(3):
            s += R[i, j] * v[j]
        out[i] = s


@inner()
def _chol6(A, L):
    """Lower Cholesky factor of a symmetric positive definite 6x6 matrix (lower triangle
    of ``L`` written)."""
    for i in range(6):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = np.sqrt(s)
            else:
                L[i, j] = s / L[j, j]


@inner()
def _predict6(P, dt, q, Pn):
    """``P = F P F^T + Q`` in place (``F = [[I, dt I], [0, I]]``, white-acceleration ``Q``);
    ``Pn`` (6, 6) scratch. The RTS pass recomputes the predicted covariances with it
    (the same operations, so the same numbers) instead of storing them."""
    for i in range(6):
        for j in range(6):
            Pn[i, j] = P[i, j]
    for i in range(3):
        for j in range(6):
            Pn[i, j] += dt * P[3 + i, j]
    for i in range(6):
        for j in range(3):
            P[i, j] = Pn[i, j] + dt * Pn[i, 3 + j]
        for j in range(3, 6):
            P[i, j] = Pn[i, j]
    for k in range(3):
        P[k, k] += q * dt ** 3 / 3.0
        P[k, 3 + k] += q * dt ** 2 / 2.0
        P[3 + k, k] += q * dt ** 2 / 2.0
        P[3 + k, 3 + k] += q * dt


@inner()
def _camera_update6(x, P, p, cov, floor, gate, n_rej, max_rejects, S, Si, K, yv, Rm, A, AP):
    """A camera hip ``p (3,)`` with covariance ``cov (3, 3)`` (finite; ``+ floor I``) into the
    hip filter's ``x (6,)``, ``P (6, 6)`` in place, behind the NIS gate with the
    ``max_rejects`` rule (``n_rej`` the rejections in a row before). Returns ``(accepted,
    n_rej)``; the other arrays are scratch."""
    for i in range(3):
        yv[i] = p[i] - x[i]
        for j in range(3):
            S[i, j] = P[i, j] + cov[i, j]
        S[i, i] += floor
    _inv3(S, Si)
    nis = 0.0
    for i in range(3):
        for j in range(3):
            nis += yv[i] * Si[i, j] * yv[j]
    accept = nis <= gate or n_rej >= max_rejects
    n_rej = 0 if accept else n_rej + 1
    if accept:
        for i in range(6):                  # K = P[:, :3] Si (the sum over j in order, as _mm)
            for k in range(3):
                s = 0.0
                for j in range(3):
                    s += P[i, j] * Si[j, k]
                K[i, k] = s
        for i in range(6):
            for k in range(3):
                x[i] += K[i, k] * yv[k]
        # Joseph: A P A^T + K R K^T with A = I - K [I 0] (explicit loops)
        for i in range(6):
            for j in range(6):
                A[i, j] = 1.0 if i == j else 0.0
            for k in range(3):
                A[i, k] -= K[i, k]
        for k in range(3):
            for l in range(3):
                Rm[k, l] = cov[k, l] + (floor if k == l else 0.0)
        _mm(A, P, AP)
        _mmt(AP, A, P)
        for i in range(6):
            for j in range(6):
                s = 0.0
                for k in range(3):
                    for l in range(3):
                        s += K[i, k] * Rm[k, l] * K[j, l]
                P[i, j] += s
    return accept, n_rej


@njit(cache=True)
def _smooth(ts, kind, idx, a, pc, cc, q, floor, gate, max_rejects, out):
    E = ts.shape[0]
    xs_f = np.empty((E, 6))
    Ps_f = np.empty((E, 6, 6))
    xs_p = np.empty((E, 6))
    dts = np.empty(E)
    x = np.zeros(6)
    for k in range(3):
        x[k] = pc[0, k]
    P = np.eye(6)
    u = np.zeros(3)
    t_prev = ts[0]
    Pn = np.empty((6, 6))
    S = np.empty((3, 3))
    Si = np.empty((3, 3))
    K = np.empty((6, 3))
    yv = np.empty(3)
    Rm = np.empty((3, 3))
    A = np.empty((6, 6))
    AP = np.empty((6, 6))
    n_rej = np.int64(0)   # (a literal 0 would compile a second _camera_update6)
    for e in range(E):
        dt = ts[e] - t_prev
        dts[e] = dt
        # x = F x + B u ; P = F P F^T + Q   (F = [[I, dt I], [0, I]])
        for k in range(3):
            x[k] += dt * x[3 + k] + 0.5 * dt * dt * u[k]
            x[3 + k] += dt * u[k]
        _predict6(P, dt, q, Pn)
        for i in range(6):
            xs_p[e, i] = x[i]
        if kind[e] == 0:
            j0 = idx[e]
            fin = True
            for k in range(3):
                if not np.isfinite(a[j0, k]):
                    fin = False
            for k in range(3):
                u[k] = a[j0, k] if fin else 0.0
        else:
            j0 = idx[e]
            _, n_rej = _camera_update6(x, P, pc[j0], cc[j0], floor, gate, n_rej, max_rejects, S, Si, K, yv, Rm, A,
                                       AP)
        for i in range(6):
            xs_f[e, i] = x[i]
            for j in range(6):
                Ps_f[e, i, j] = P[i, j]
        t_prev = ts[e]
    # RTS: x_s[e] = x_f[e] + G (x_s[e+1] - x_p[e+1]) with G = P_f F^T P_p^-1; only G d
    # is needed: P_p z = d by Cholesky, then x_s[e] = x_f[e] + (P_f F^T) z.
    xsm = xs_f.copy()
    PF = np.empty((6, 6))
    d = np.empty(6)
    z = np.empty(6)
    L6 = np.empty((6, 6))
    Pp = np.empty((6, 6))
    for e in range(E - 2, -1, -1):
        dt = dts[e + 1]
        # PF = P_f F^T : columns 0..2 get + dt * column 3..5
        for i in range(6):
            for j in range(3):
                PF[i, j] = Ps_f[e, i, j] + dt * Ps_f[e, i, 3 + j]
                PF[i, 3 + j] = Ps_f[e, i, 3 + j]
        for i in range(6):
            d[i] = xsm[e + 1, i] - xs_p[e + 1, i]
        for i in range(6):
            for j in range(6):
                Pp[i, j] = Ps_f[e, i, j]
        _predict6(Pp, dt, q, Pn)                # = the forward pass's P_p[e + 1]
        _chol6(Pp, L6)
        for i in range(6):
            s = d[i]
            for k in range(i):
                s -= L6[i, k] * z[k]
            z[i] = s / L6[i, i]
        for i in range(5, -1, -1):
            s = z[i]
            for k in range(i + 1, 6):
                s -= L6[k, i] * z[k]
            z[i] = s / L6[i, i]
        for i in range(6):
            s = 0.0
            for k in range(6):
                s += PF[i, k] * z[k]
            xsm[e, i] = xs_f[e, i] + s
    for e in range(E):
        if kind[e] == 0:
            for k in range(3):
                out[idx[e], k] = xsm[e, k]


@njit(cache=True)
def _gls_hips(est, cov, R_wc, p_wc, hip_w, cov_w):
    """Per frame, the generalised-least-squares combination of the ``J`` hip estimates
    ``est (F, J, 3)`` with covariances ``cov (F, J, 3, 3)`` (camera frame), rotated to the
    world (``R_wc``, ``p_wc``) -> ``hip_w (F, 3)``, ``cov_w (F, 3, 3)``. An estimate is
    used when it and its covariance are finite; a frame with none keeps its first estimate
    if finite (covariance NaN), else NaN. The NumPy reference is
    :func:`legtrack.fusion.chain.hip_camera_frames` with ``backend="numpy"``."""
    F, J = est.shape[0], est.shape[1]
    W = np.empty((3, 3))
    A = np.empty((3, 3))
    Ai = np.empty((3, 3))
    b = np.empty(3)
    h = np.empty(3)
    T = np.empty((3, 3))
    for f in range(F):
        for i in range(3):
            b[i] = 0.0
            for j in range(3):
                A[i, j] = 0.0
        n_use = 0
        for jj in range(J):
            ok = True
            for i in range(3):
                if not np.isfinite(est[f, jj, i]):
                    ok = False
                for j in range(3):
                    if not np.isfinite(cov[f, jj, i, j]):
                        ok = False
            if not ok:
                continue
            n_use += 1
            _inv3(cov[f, jj], W)
            for i in range(3):
                for j in range(3):
                    A[i, j] += W[i, j]
                    b[i] += W[i, j] * est[f, jj, j]
        if n_use > 0:
            _inv3(A, Ai)
            for i in range(3):
                s = 0.0
                for j in range(3):
                    s += Ai[i, j] * b[j]
                h[i] = s
        else:
            for i in range(3):
                h[i] = est[f, 0, i]
            if not (np.isfinite(h[0]) and np.isfinite(h[1]) and np.isfinite(h[2])):
                for i in range(3):
                    h[i] = np.nan
            for i in range(3):
                for j in range(3):
                    Ai[i, j] = np.nan
        _affine3(R_wc, h, p_wc, hip_w[f])
        _mm(R_wc, Ai, T)                    # R A^-1 R^T
        _mmt(T, R_wc, cov_w[f])


@njit(cache=True)
def _refine_deltas(chain_f, p_cam, cov_cam, R_wc, p_wc, chain_var, floor, delta):
    """Per frame, the joint-refinement correction ``K (z - chain)`` with
    ``K = chain_var (chain_var I + C)^-1``, ``z = R_wc p_cam + p_wc`` and
    ``C = R_wc cov_cam R_wc^T + floor I`` (world); NaN where an input is not finite.
    The NumPy reference is :func:`legtrack.fusion.chain.refine_joints_with_camera`
    with ``backend="numpy"``."""
    F = chain_f.shape[0]
    T = np.empty((3, 3))
    C = np.empty((3, 3))
    Ci = np.empty((3, 3))
    z = np.empty(3)
    for f in range(F):
        ok = True
        _affine3(R_wc, p_cam[f], p_wc, z)
        for i in range(3):
            if not (np.isfinite(z[i]) and np.isfinite(chain_f[f, i])):
                ok = False
        _mm(R_wc, cov_cam[f], T)
        _mmt(T, R_wc, C)
        for i in range(3):
            C[i, i] += floor
            for j in range(3):
                if not np.isfinite(C[i, j]):
                    ok = False
            C[i, i] += chain_var
        if not ok:
            for i in range(3):
                delta[f, i] = np.nan
            continue
        _inv3(C, Ci)
        for i in range(3):
            s = 0.0
            for j in range(3):
                s += chain_var * Ci[i, j] * (z[j] - chain_f[f, j])
            delta[f, i] = s


@njit(cache=True)
def _slerp_rows(q0, q1, u, out):
    """Row-wise :func:`legtrack.rotations.quat_slerp` (same steps: normalise, shortest
    path, ``q0 * exp(u log(conj(q0) q1))``, normalise) -> ``out (N, 4)``; returns False
    (``out`` incomplete) when a quaternion has zero norm."""
    for r in range(q0.shape[0]):
        n0 = np.sqrt(q0[r, 0] * q0[r, 0] + q0[r, 1] * q0[r, 1] + q0[r, 2] * q0[r, 2] + q0[r, 3] * q0[r, 3])
        n1 = np.sqrt(q1[r, 0] * q1[r, 0] + q1[r, 1] * q1[r, 1] + q1[r, 2] * q1[r, 2] + q1[r, 3] * q1[r, 3])
        if n0 == 0.0 or n1 == 0.0:
            return False
        aw, ax, ay, az = q0[r, 0] / n0, q0[r, 1] / n0, q0[r, 2] / n0, q0[r, 3] / n0
        bw, bx, by, bz = q1[r, 0] / n1, q1[r, 1] / n1, q1[r, 2] / n1, q1[r, 3] / n1
        if aw * bw + ax * bx + ay * by + az * bz < 0.0:
            bw, bx, by, bz = -bw, -bx, -by, -bz
        # rel = conj(a) * b
        pw, px, py, pz = aw, -ax, -ay, -az
        rw = pw * bw - px * bx - py * by - pz * bz
        rx = pw * bx + px * bw + py * bz - pz * by
        ry = pw * by - px * bz + py * bw + pz * bx
        rz = pw * bz + px * by - py * bx + pz * bw
        # rotation vector of rel (normalised, w >= 0)
        nr = np.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
        if nr == 0.0:
            return False
        rw, rx, ry, rz = rw / nr, rx / nr, ry / nr, rz / nr
        if rw < 0.0:
            rw, rx, ry, rz = -rw, -rx, -ry, -rz
        w = min(max(rw, -1.0), 1.0)
        s = np.sqrt(rx * rx + ry * ry + rz * rz)
        ang = 2.0 * np.arctan2(s, w)
        k = 2.0 / w if s < 1e-12 else ang / s
        t = u[r]
        vx, vy, vz = t * (k * rx), t * (k * ry), t * (k * rz)
        # exp
        a = np.sqrt(vx * vx + vy * vy + vz * vz)
        half = 0.5 * a
        kk = 0.5 - a * a / 48.0 if a < 1e-8 else np.sin(half) / a
        ew, ex, ey, ez = np.cos(half), kk * vx, kk * vy, kk * vz
        # a * e, normalised
        ow = aw * ew - ax * ex - ay * ey - az * ez
        ox = aw * ex + ax * ew + ay * ez - az * ey
        oy = aw * ey - ax * ez + ay * ew + az * ex
        oz = aw * ez + ax * ey - ay * ex + az * ew
        no = np.sqrt(ow * ow + ox * ox + oy * oy + oz * oz)
        out[r, 0], out[r, 1], out[r, 2], out[r, 3] = ow / no, ox / no, oy / no, oz / no
    return True


@njit(cache=True)
def _interp_rows(ts, ps, t_dst, max_gap, out):
    """:func:`legtrack.fusion.chain.interp_points` on finite rows ``ts`` (increasing),
    ``ps (M, 3)`` (M >= 2): ``np.interp``'s rule per column (the end values outside the
    span, exact sample values at the samples), then NaN across gaps longer than
    ``max_gap`` and beyond half of it outside the span."""
    M = ts.shape[0]
    lo_t = ts[0] - 0.5 * max_gap
    hi_t = ts[M - 1] + 0.5 * max_gap
    jj = 0
    for i in range(t_dst.shape[0]):
        x = t_dst[i]
        # searchsorted(ts, x, side="left"), from the previous answer (sorted t_dst: a few
        # steps forward), else by bisection
        a = 0
        if jj == 0 or ts[jj - 1] < x:
            a = jj
            n_step = 0
            while a < M and ts[a] < x and n_step < 8:
                a += 1
                n_step += 1
        b = M
        while a < b:
            mid = (a + b) >> 1
            if ts[mid] < x:
                a = mid + 1
            else:
                b = mid
        jj = a
        lo = min(max(jj - 1, 0), M - 1)
        hi = min(max(jj, 0), M - 1)
        if ts[hi] - ts[lo] > max_gap or x < lo_t or x > hi_t or np.isnan(x):
            for k in range(3):
                out[i, k] = np.nan
            continue
        # np.interp: the last j with ts[j] <= x (searchsorted side="right" minus one)
        if x < ts[0]:
            for k in range(3):
                out[i, k] = ps[0, k]
            continue
        if x > ts[M - 1]:
            for k in range(3):
                out[i, k] = ps[M - 1, k]
            continue
        a = jj
        while a < M and ts[a] <= x:               # past the samples equal to x
            a += 1
        j = a - 1
        if j >= M - 1:
            for k in range(3):
                out[i, k] = ps[M - 1, k]
            continue
        if ts[j] == x:
            for k in range(3):
                out[i, k] = ps[j, k]
            continue
        for k in range(3):
            slope = (ps[j + 1, k] - ps[j, k]) / (ts[j + 1] - ts[j])
            v = slope * (x - ts[j]) + ps[j, k]
            if np.isnan(v):
                v = slope * (x - ts[j + 1]) + ps[j + 1, k]
                if np.isnan(v) and ps[j, k] == ps[j + 1, k]:
                    v = ps[j, k]
            out[i, k] = v


@inner(error_model="numpy")
def _lu3(N, LU, piv):
    """LU factors of a 3x3 ``N`` with partial pivoting (LAPACK's ``getrf``) -> ``LU``, the row
    order -> ``piv``; returns the determinant (0 when singular)."""
    for i in range(3):
        piv[i] = i
        for j in range(3):
            LU[i, j] = N[i, j]
    det = 1.0
    for k in range(3):
        p = k
        for i in range(k + 1, 3):
            if abs(LU[i, k]) > abs(LU[p, k]):
                p = i
        if p != k:
            for j in range(3):
                LU[k, j], LU[p, j] = LU[p, j], LU[k, j]
            piv[k], piv[p] = piv[p], piv[k]
            det = -det
        d = LU[k, k]
        det *= d
        if d == 0.0:
            return 0.0
        for i in range(k + 1, 3):
            LU[i, k] /= d
            for j in range(k + 1, 3):
                LU[i, j] -= LU[i, k] * LU[k, j]
    return det


@inner(error_model="numpy")
def _lu3_solve(LU, piv, b, out):
    """``out = N^-1 b`` from :func:`_lu3`'s factors."""
    for i in range(3):
        s = b[piv[i]]
        for j in range(i):
            s -= LU[i, j] * out[j]
        out[i] = s
    for i in range(2, -1, -1):
        s = out[i]
        for j in range(i + 1, 3):
            s -= LU[i, j] * out[j]
        out[i] = s / LU[i, i]


@inner(error_model="numpy")
def _reprojection_normal(q, us, ds, ok, cov, var3d, f, linear, zs, N, g):
    """The normal equations of frame ``f`` at ``q`` (``linear``: the direct linear start's,
    weights divided by ``zs^2``; else the Gauss-Newton step's): ``N (3, 3)``, ``g (3,)``
    summed over the frame's usable markers (:func:`legtrack.fusion.reprojection.solve_hip_reprojection`)."""
    for i in range(3):
        g[i] = 0.0
        for j in range(3):
            N[i, j] = 0.0
    for m in range(us.shape[1]):
        if not ok[f, m]:
            continue
        ux, uy = us[f, m, 0], us[f, m, 1]
        dx, dy, dz = ds[f, m, 0], ds[f, m, 1], ds[f, m, 2]
        c00, c01, c10, c11 = cov[f, m, 0, 0], cov[f, m, 0, 1], cov[f, m, 1, 0], cov[f, m, 1, 1]
        if linear:
            # rows [-1, 0, u_x] q = d_x - u_x d_z and [0, -1, u_y] q = d_y - u_y d_z
            a00, a01, a02, a10, a11, a12 = -1.0, 0.0, ux, 0.0, -1.0, uy
            r0, r1 = dx - ux * dz, dy - uy * dz
        else:
            X0, X1, X2 = q[0] + dx, q[1] + dy, q[2] + dz
            iz = 1.0 / X2
            x, y = X0 * iz, X1 * iz
            a00, a01, a02, a10, a11, a12 = iz, 0.0, -x * iz, 0.0, iz, -y * iz
            v = var3d[f, m]
            c00 += v * (a00 * a00 + a01 * a01 + a02 * a02)
            c01 += v * (a00 * a10 + a01 * a11 + a02 * a12)
            c10 += v * (a10 * a00 + a11 * a01 + a12 * a02)
            c11 += v * (a10 * a10 + a11 * a11 + a12 * a12)
            r0, r1 = ux - x, uy - y
        det = c00 * c11 - c01 * c10
        w00, w11, w01, w10 = c11 / det, c00 / det, -c01 / det, -c10 / det
        if linear:
            s = zs * zs
            w00, w11, w01, w10 = w00 / s, w11 / s, w01 / s, w10 / s
        # A^T W (3, 2), then (A^T W) A and (A^T W) r
        b00, b01 = a00 * w00 + a10 * w10, a00 * w01 + a10 * w11
        b10, b11 = a01 * w00 + a11 * w10, a01 * w01 + a11 * w11
        b20, b21 = a02 * w00 + a12 * w10, a02 * w01 + a12 * w11
        N[0, 0] += b00 * a00 + b01 * a10
        N[0, 1] += b00 * a01 + b01 * a11
        N[0, 2] += b00 * a02 + b01 * a12
        N[1, 0] += b10 * a00 + b11 * a10
        N[1, 1] += b10 * a01 + b11 * a11
        N[1, 2] += b10 * a02 + b11 * a12
        N[2, 0] += b20 * a00 + b21 * a10
        N[2, 1] += b20 * a01 + b21 * a11
        N[2, 2] += b20 * a02 + b21 * a12
        g[0] += b00 * r0 + b01 * r1
        g[1] += b10 * r0 + b11 * r1
        g[2] += b20 * r0 + b21 * r1


@njit(cache=True, error_model="numpy")
def _solve_reprojection(us, ds, ok, cov, var3d, has_prior, w0, z0, solvable, iterations, q_out, c_out):
    """Per frame the reprojection hip and its covariance (the numba twin of
    :func:`legtrack.fusion.reprojection.solve_hip_reprojection`'s NumPy path, from its checked
    inputs) -> ``q_out (F, 3)``, ``c_out (F, 3, 3)``, left NaN where the frame has no solution.

    Divisions follow IEEE arithmetic (``error_model="numpy"``): a singular centroid covariance
    or a zero prior depth gives non-finite weights, hence a non-finite hip, and the frame is
    left NaN as in the NumPy path; a zero pivot of a normal matrix leaves it NaN too."""
    N = np.empty((3, 3))
    LU = np.empty((3, 3))
    piv = np.empty(3, np.int64)
    g = np.empty(3)
    dq = np.empty(3)
    q = np.empty(3)
    e = np.empty(3)
    col = np.empty(3)
    for f in range(us.shape[0]):
        if not solvable[f]:
            continue
        zs = z0[f] if has_prior[f] else 3.0
        _reprojection_normal(q, us, ds, ok, cov, var3d, f, np.bool_(True), zs, N, g)   # (np.bool_: no literal copy)
        N[2, 2] += w0[f]
        g[2] += w0[f] * z0[f]
        good = _lu3(N, LU, piv) != 0.0           # a singular normal matrix: no solution
        if good:
            _lu3_solve(LU, piv, g, q)
        for _ in range(iterations):
            if not good:
                break
            _reprojection_normal(q, us, ds, ok, cov, var3d, f, np.bool_(False), 1.0, N, g)
            N[2, 2] += w0[f]
            g[2] += w0[f] * (z0[f] - q[2])
            if _lu3(N, LU, piv) == 0.0:
                good = False
                break
            _lu3_solve(LU, piv, g, dq)
            for i in range(3):
                q[i] += dq[i]
        if not good:
            continue
        for i in range(3):
            if not np.isfinite(q[i]):
                good = False
        for m in range(us.shape[1]):
            if ok[f, m] and not q[2] + ds[f, m, 2] > 0.0:
                good = False
        if not good:
            continue
        _reprojection_normal(q, us, ds, ok, cov, var3d, f, np.bool_(False), 1.0, N, g)
        N[2, 2] += w0[f]
        if not _lu3(N, LU, piv) > 0.0:
            continue
        for i in range(3):
            q_out[f, i] = q[i]
        for j in range(3):
            for i in range(3):
                e[i] = 1.0 if i == j else 0.0
            _lu3_solve(LU, piv, e, col)
            for i in range(3):
                c_out[f, i, j] = col[i]
