"""The hybrid EKF of ``docs/model.md`` written the straightforward way on FilterPy.

This is the peer the numba kernel is measured against: the same model as
``legtrack.fusion`` (same 20-entry state ``[w_u, b_u, q_u, w_l, b_l, q_l]``, same
process model and discretisation, same three measurements, same gates and the same
order of events), written as one would with FilterPy's ``ExtendedKalmanFilter``: plain
NumPy functions for the process model and the measurement functions and Jacobians,
full ``20 x 20`` matrices, ``predict()`` with ``F`` and ``Q`` set per step and
``update(z, HJacobian, Hx, R)`` per measurement. Nothing here is imported from
``legtrack.fusion``'s model or kernel; only the event list (which measurement comes when,
with its inputs) is taken from the fusion's batch driver, so that both filters see
exactly the same sequence.

Conventions (``docs/model.md``): Hamilton quaternions ``[w, x, y, z]``, ``q_world_sensor``
in the state; ``rot(q) v`` is the quadratic form ``q * v * conj(q)``.
"""
from __future__ import annotations

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

NS = 10  # states per segment: rate (3), gyro bias (3), quaternion (4)
DOWN = np.array([0.0, 0.0, -1.0])  # direction of the resting specific force in NED


# --------------------------------------------------------------------------- quaternion maths

def skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def quat_left(p):
    """Matrix of ``q -> p * q``."""
    w, x, y, z = p
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


def quat_right(q):
    """Matrix of ``p -> p * q``."""
    w, x, y, z = q
    return np.array([[w, -x, -y, -z], [x, w, z, -y], [y, -z, w, x], [z, y, -x, w]])


def rot_matrix(q):
    """``M(q)`` with ``M(q) v = q * v * conj(q)`` (the rotation matrix for a unit ``q``)."""
    w, u = q[0], q[1:]
    return (w * w - u @ u) * np.eye(3) + 2.0 * np.outer(u, u) + 2.0 * w * skew(u)


def rot_jacobian(q, v):
    """``d (M(q) v) / dq`` (3, 4)."""
    w, u = q[0], q[1:]
    J = np.empty((3, 4))
    J[:, 0] = 2.0 * (w * v + np.cross(u, v))
    J[:, 1:] = 2.0 * ((u @ v) * np.eye(3) + np.outer(u, v) - np.outer(v, u) - w * skew(v))
    return J


def conj(q):
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def rot_t_jacobian(q, v):
    """``d (M(q)^T v) / dq`` (3, 4), with ``M(q)^T v = M(conj q) v``."""
    J = rot_jacobian(conj(q), v)
    J[:, 1:] *= -1.0
    return J


def quat_increment(w, dt):
    """``exp([0, w dt / 2])`` and its derivative in ``w`` (4, 3)."""
    h = 0.5 * dt
    n = np.linalg.norm(w)
    th = n * h
    if th < 1e-5:  # series of sin(n h) / n and its derivative
        c, f, g = 1.0 - 0.5 * th * th, h * (1.0 - th * th / 6.0), -h ** 3 / 3.0
    else:
        c, f, g = np.cos(th), np.sin(th) / n, (h * np.cos(th) * n - np.sin(th)) / n ** 3
    delta = np.concatenate([[c], f * w])
    D = np.vstack([-h * f * w, f * np.eye(3) + g * np.outer(w, w)])
    return delta, D


# --------------------------------------------------------------------------- the model

def process_model(x, dt, p, gyr_next=None, frac=None, lead=None):
    """Propagate the state over ``dt``: ``(x_new, F, Q)``, n x n with n = 20, or 24 with the
    four mounting states after the two segment blocks (constant, random walk of PSD
    ``mount_psd_rad2_s``) (``F`` the Jacobian of the flow map; ``Q`` the discretised process
    noise of docs/model.md).

    Gyro-aided propagation (docs/model.md): with a segment's next gyro sample known
    (``gyr_next[s]``), the quaternion turns at ``(1 - frac) w + frac (gyr_next - b)``,
    ``frac[s]`` the position of the step's midpoint between that segment's samples;
    ``lead[s]`` the weight the earlier steps of the same sample interval already put on that
    sample, so that the rate's random-walk increment enters ``Q`` with the weight
    ``k = frac + lead / dt`` the mean gave it: ``Q_qw = sw dt (1/2 - k) J``,
    ``Q_qq = sw dt (1/3 - k + k^2) J J^T``.
    """
    n = x.shape[0]
    x_new = x.copy()
    F = np.eye(n)
    Q = np.zeros((n, n))
    e = np.exp(-dt / p.bias_tau_s)
    Q[2 * NS:, 2 * NS:] = p.mount_psd_rad2_s * dt * np.eye(n - 2 * NS)
    for s in range(2):
        o = NS * s
        w, b, q = x[o:o + 3], x[o + 3:o + 6], x[o + 6:o + 10]
        c = 0.0 if frac is None else float(frac[s])
        w_eff = (1.0 - c) * w + (c * (gyr_next[s] - b) if c else 0.0)
        delta, D = quat_increment(w_eff, dt)
        q_new = quat_left(q) @ delta
        x_new[o + 3:o + 6] = e * b
        x_new[o + 6:o + 10] = q_new
        Jq = quat_left(q) @ D          # d q_new / d w_eff
        F[o + 3:o + 6, o + 3:o + 6] = e * np.eye(3)
        F[o + 6:o + 10, o + 6:o + 10] = quat_right(delta)
        F[o + 6:o + 10, o:o + 3] = (1.0 - c) * Jq
        F[o + 6:o + 10, o + 3:o + 6] = -c * Jq
        k = c + (0.0 if lead is None or dt <= 0 else float(lead[s]) / dt)
        sw = p.rate_psd_rad2_s3
        qh = q_new / np.linalg.norm(q_new)
        Q[o:o + 3, o:o + 3] = sw * dt * np.eye(3)
        Q[o + 6:o + 10, o:o + 3] = sw * dt * (0.5 - k) * Jq
        Q[o:o + 3, o + 6:o + 10] = sw * dt * (0.5 - k) * Jq.T
        Q[o + 6:o + 10, o + 6:o + 10] = (sw * dt * (1.0 / 3.0 - k + k * k) * Jq @ Jq.T
                                         + c * c * Jq @ np.diag(p.gyr_var_rad2_s2[s]) @ Jq.T
                                         + p.quat_psd_1_s * dt * (np.eye(4) - np.outer(qh, qh)))
        Q[o + 3:o + 6, o + 3:o + 6] = p.bias_psd_rad2_s3 * 0.5 * p.bias_tau_s * (1.0 - e * e) * np.eye(3)
    return x_new, F, Q


def lookahead_fraction(t0, t1, t_last, t_next):
    """Where the step ``[t0, t1]``'s midpoint lies between a segment's previous and next
    sample (0..1; 0 when either is unknown)."""
    if t_last is None or t_next is None or not np.isfinite(t_next) or t_next <= t_last:
        return 0.0
    return min(1.0, max(0.0, (0.5 * (t0 + t1) - t_last) / (t_next - t_last)))


def gradient_descent_step(q, gyr, acc, mag, field_world, dt, alpha, min_rate=0.0):
    """Paper eqs 9-11: one normalised gradient step of the gravity (+ field) objective,
    step ``mu = alpha max(|w|, min_rate) dt / 2``."""
    na = np.linalg.norm(acc)
    if not na > 0:
        return q.copy()
    # Madgwick's Jacobian: that of his unit-quaternion matrix form (1 - 2(y^2 + z^2) on the
    # diagonal), which differs from the quadratic form's by -2 d q^T
    grad = (rot_t_jacobian(q, DOWN) - 2.0 * np.outer(DOWN, q)).T @ (rot_matrix(q).T @ DOWN - acc / na)
    nm = np.linalg.norm(mag)
    if nm > 0 and np.isfinite(nm):
        d = field_world / np.linalg.norm(field_world)
        grad = grad + (rot_t_jacobian(q, d) - 2.0 * np.outer(d, q)).T @ (rot_matrix(q).T @ d - mag / nm)
    ng = np.linalg.norm(grad)
    if not ng > 0:
        return q.copy()
    mu = alpha * 0.5 * max(np.linalg.norm(gyr), min_rate) * dt
    q_new = q - mu * grad / ng
    return q_new / np.linalg.norm(q_new)


def _shortest_rotation(a, b):
    """Unit quaternion of the shortest rotation taking unit ``a`` to unit ``b``."""
    d = a @ b
    if 1.0 + d < 1e-12:  # antiparallel: a half turn about an axis perpendicular to a
        e = np.zeros(3)
        e[np.argmin(np.abs(a))] = 1.0
        ax = np.cross(a, e)
        return np.concatenate([[0.0], ax / np.linalg.norm(ax)])
    q = np.concatenate([[1.0 + d], np.cross(a, b)])
    return q / np.linalg.norm(q)


def triad_measurement(q, acc, mag, field_world):
    """The ``qnabla_mode = "triad"`` measurement (docs/model.md): tilt ``q`` so that the
    predicted up matches the accelerometer exactly, then turn the heading about world
    down so that the horizontal magnetometer points along the horizontal earth field."""
    na = np.linalg.norm(acc)
    if not na > 0:
        return q.copy()
    up = rot_matrix(q).T @ DOWN
    d = _shortest_rotation(up / np.linalg.norm(up), acc / na)
    q1 = quat_left(q) @ conj(d)
    nm = np.linalg.norm(mag)
    if nm > 0 and np.isfinite(nm):
        mw = rot_matrix(q1) @ mag
        if mw[0] ** 2 + mw[1] ** 2 > 0 and field_world[0] ** 2 + field_world[1] ** 2 > 0:
            psi = np.arctan2(mw[0] * field_world[1] - mw[1] * field_world[0],
                             mw[0] * field_world[0] + mw[1] * field_world[1])
            q1 = quat_left(np.array([np.cos(psi / 2), 0.0, 0.0, np.sin(psi / 2)])) @ q1
    return q1 / np.linalg.norm(q1)


# measurement 1: [gyro = w + b, q_nabla = q] of one segment
def h_imu(x, s, use_quat):
    o = NS * s
    z = x[o:o + 3] + x[o + 3:o + 6]
    return np.concatenate([z, x[o + 6:o + 10]]) if use_quat else z


def H_imu(x, s, use_quat):
    o = NS * s
    H = np.zeros((7 if use_quat else 3, x.shape[0]))
    H[:3, o:o + 3] = np.eye(3)
    H[:3, o + 3:o + 6] = np.eye(3)
    if use_quat:
        H[3:, o + 6:o + 10] = np.eye(4)
    return H


# measurement 2: knee acceleration seen from both segments agrees (z = 0)
def _knee_acc(w, dw, f, r):
    return f + np.cross(w, np.cross(w, r)) + np.cross(dw, r)


def h_knee(x, f, dw, lever):
    h = np.zeros(3)
    for s, sign in ((0, 1.0), (1, -1.0)):
        o = NS * s
        h += sign * rot_matrix(x[o + 6:o + 10]) @ _knee_acc(x[o:o + 3], dw[s], f[s], lever[s])
    return h


def H_knee(x, f, dw, lever):
    H = np.zeros((3, x.shape[0]))
    for s, sign in ((0, 1.0), (1, -1.0)):
        o = NS * s
        w, q, r = x[o:o + 3], x[o + 6:o + 10], lever[s]
        a = _knee_acc(w, dw[s], f[s], r)
        dadw = (w @ r) * np.eye(3) + np.outer(w, r) - 2.0 * np.outer(r, w)
        H[:, o + 6:o + 10] = sign * rot_jacobian(q, a)
        H[:, o:o + 3] = sign * rot_matrix(q) @ dadw
    return H


# measurement 3: camera joint-difference vectors (kind 1 hip->knee, 2 knee->ankle, 3 both,
# 4 hip->ankle), h_j = R_camera_world sum_s M(q_s) v_s
CAMERA_ROWS = {1: ((0,),), 2: ((1,),), 3: ((0,), (1,)), 4: ((0, 1),)}


def segment_vector(x, s, A):
    """Segment ``s``'s proximal -> distal vector in its sensor frame and its derivative in the
    mounting states (docs/model.md, "Mounting states"): ``v = A_s u``, ``u = w / |w|``,
    ``w = [1, t_z, -t_y]`` (``A_s = -L_s R_sensor_segment``); without them ``u = [1, 0, 0]``."""
    if x.shape[0] == 2 * NS:
        return A[s][:, 0], None
    ty, tz = x[2 * NS + 2 * s], x[2 * NS + 2 * s + 1]
    w = np.array([1.0, tz, -ty])
    nw = np.linalg.norm(w)
    u = w / nw
    dw = np.array([[0.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])    # dw / d(t_y, t_z)
    return A[s] @ u, A[s] @ ((np.eye(3) - np.outer(u, u)) / nw) @ dw


def h_camera(x, kind, R_cw, A):
    out = []
    for segs in CAMERA_ROWS[kind]:
        out.append(sum(R_cw @ rot_matrix(x[NS * s + 6:NS * s + 10]) @ segment_vector(x, s, A)[0] for s in segs))
    return np.concatenate(out)


def H_camera(x, kind, R_cw, A):
    rows = CAMERA_ROWS[kind]
    H = np.zeros((3 * len(rows), x.shape[0]))
    for j, segs in enumerate(rows):
        for s in segs:
            o = NS * s
            v, dv = segment_vector(x, s, A)
            H[3 * j:3 * j + 3, o + 6:o + 10] = R_cw @ rot_jacobian(x[o + 6:o + 10], v)
            if dv is not None:
                H[3 * j:3 * j + 3, 2 * NS + 2 * s:2 * NS + 2 * s + 2] = R_cw @ rot_matrix(x[o + 6:o + 10]) @ dv
    return H


# --------------------------------------------------------------------------- the filter

class FilterPyHybridEKF(ExtendedKalmanFilter):
    """The hybrid EKF as a FilterPy ``ExtendedKalmanFilter`` subclass.

    ``predict_x`` is the nonlinear process model; ``predict_to(t)`` sets ``F`` and ``Q``
    and calls FilterPy's ``predict``; measurements go through FilterPy's ``update``
    (Joseph form), followed by the quaternion normalisation of docs/model.md.
    """

    def __init__(self, params, geometry, x0, P0, t0):
        super().__init__(dim_x=x0.shape[0], dim_z=7)
        self.params, self.geo = params, geometry
        self.x = np.array(x0, float)
        self.P = np.array(P0, float)
        self.t = float(t0)
        self.t_last = [None, None]
        self.next = [None, None]   # each segment's next gyro sample (time, rate), when known
        self.lead = [0.0, 0.0]     # weight already put on that sample in the current interval
        self.cam_rejects = 0       # consecutive rejected camera frames
        self._x_next = None
        from legtrack.rotations import quat_to_matrix  # the conventions module, not the fusion code
        self.R_cw = None if geometry.q_world_camera is None else quat_to_matrix(geometry.q_world_camera).T
        self.A = np.array([-float(geometry.length_m[s]) * rot_matrix(conj(geometry.q_segment_sensor[s]))
                           for s in range(2)])

    def predict_x(self, u=0):
        self.x = self._x_next

    def predict_to(self, t):
        dt = t - self.t
        if dt > 0:
            frac = np.zeros(2)
            gyr_next = np.zeros((2, 3))
            for s in range(2):
                if self.next[s] is not None and self.next[s][0] >= t:
                    frac[s] = lookahead_fraction(self.t, t, self.t_last[s], self.next[s][0])
                    gyr_next[s] = self.next[s][1]
            self._x_next, self.F, self.Q = process_model(self.x, dt, self.params, gyr_next, frac, self.lead)
            self.lead = [self.lead[s] + frac[s] * dt for s in range(2)]
            self.predict()
            self.P = 0.5 * (self.P + self.P.T)
            self.t = t

    def normalize(self):
        n = self.x.shape[0]
        for s in range(n // NS):
            i = NS * s + 6
            q = self.x[i:i + 4]
            nq = np.linalg.norm(q)
            T = np.eye(n)
            T[i:i + 4, i:i + 4] = (np.eye(4) - np.outer(q / nq, q / nq)) / nq
            self.P = T @ self.P @ T.T
            self.x[i:i + 4] = q / nq
        self.P = 0.5 * (self.P + self.P.T)

    def _update(self, z, HJ, hx, R, args, gate=np.inf):
        x0, P0 = self.x.copy(), self.P.copy()
        self.update(z, HJ, hx, R=R, args=args, hx_args=args)
        self.P = 0.5 * (self.P + self.P.T)
        nis = float(self.y @ self.SI @ self.y)
        if nis > gate:  # rejected: back to the prior of this update
            self.x, self.P = x0, P0
            return nis, False
        self.normalize()
        return nis, True

    def update_imu(self, s, t, gyr, acc, mag):
        """Measurement 1: ``[gyro, q_nabla]``; the gyro alone when the accelerometer gate
        (eq 14) is shut or the quaternion part fails its NIS gate."""
        p, g = self.params, self.geo
        dt = 0.0 if self.t_last[s] is None else t - self.t_last[s]
        self.t_last[s] = t
        self.lead[s] = 0.0
        use_q = abs(np.linalg.norm(acc) - g.gravity_m_s2) <= p.acc_gate_m_s2
        o = NS * s
        r = np.array(list(p.gyr_var_rad2_s2[s]) + list(p.quat_var[s]))
        field = np.asarray(g.field_world_uT, float)
        if use_q:
            q = self.x[o + 6:o + 10]
            if getattr(p, "qnabla_mode", "gd_step") == "triad":
                qn = triad_measurement(q, acc, mag, field)
            else:
                qn = gradient_descent_step(q, gyr - self.x[o + 3:o + 6], acc, mag, field, dt, p.gd_alpha,
                                           getattr(p, "gd_min_rate_rad_s", 0.0))
            if qn @ q < 0:
                qn = -qn
            nis, ok = self._update(np.concatenate([gyr, qn]), H_imu, h_imu, np.diag(r), (s, True),
                                   gate=getattr(p, "quat_nis_gate", np.inf))
            if ok:
                return nis, ok
        return self._update(gyr, H_imu, h_imu, np.diag(r[:3]), (s, False))

    def update_knee(self, f, dw):
        return self._update(np.zeros(3), H_knee, h_knee, self.params.knee_var_m2_s4 * np.eye(3),
                            (f, dw, np.asarray(self.geo.p_sensor_knee_m, float)))

    def update_camera(self, kind, z, R):
        """Measurement 3; rejected above ``camera_nis_gate`` unless the ``camera_max_rejects``
        frames before were all rejected (then accepted: the filter re-anchors)."""
        m = 3 * len(CAMERA_ROWS[kind])
        gate = self.params.camera_nis_gate if self.cam_rejects < self.params.camera_max_rejects else np.inf
        nis, ok = self._update(z[:m], H_camera, h_camera, R[:m, :m], (kind, self.R_cw, self.A), gate=gate)
        self.cam_rejects = 0 if ok else self.cam_rejects + 1
        return nis, ok


def run_events(ev, params, geometry, x0, P0, t0, n_rows):
    """Run the event list of the fusion's batch driver through :class:`FilterPyHybridEKF`.

    Parameters
    ----------
    ev : dict
        ``ev_t, ev_type, ev_idx, ev_row`` (events: type 0/1 = thigh/shank IMU sample
        ``idx``, 2 = knee constraint ``idx``, 3 = camera frame ``idx``; ``row >= 0`` stores
        the state after the event), ``imu_t`` (2, N) and ``imu_n`` (2,) the IMU sample
        times and counts, ``imu_gyr, imu_acc, imu_mag`` (2, N, 3),
        ``knee_f, knee_dw`` (K, 2, 3), ``cam_kind`` (F,), ``cam_z`` (F, 6), ``cam_R`` (F, 6, 6).
    x0, P0, t0 : the initial state, covariance and time (as the fusion's).
    n_rows : int
        Rows of the output.

    Returns
    -------
    x_out : ndarray (n_rows, n)
        The state after each event that has a row.
    """
    kf = FilterPyHybridEKF(params, geometry, x0, P0, t0)
    x_out = np.full((n_rows, x0.shape[0]), np.nan)
    nxt = [0, 0]
    n_imu = ev["imu_n"]
    for e in range(len(ev["ev_t"])):
        t, typ, idx = float(ev["ev_t"][e]), int(ev["ev_type"][e]), int(ev["ev_idx"][e])
        for s in range(2):  # the next gyro sample of each segment is known ahead (gyro-aided propagation)
            j = nxt[s]
            kf.next[s] = (float(ev["imu_t"][s, j]), ev["imu_gyr"][s, j]) if j < n_imu[s] else None
        if typ < 2:
            nxt[typ] = idx + 1
        kf.predict_to(t)
        if typ < 2:
            kf.update_imu(typ, t, ev["imu_gyr"][typ, idx], ev["imu_acc"][typ, idx], ev["imu_mag"][typ, idx])
        elif typ == 2:
            kf.update_knee(ev["knee_f"][idx], ev["knee_dw"][idx])
        else:
            kind = int(ev["cam_kind"][idx])
            if kind != 0:
                kf.update_camera(kind, ev["cam_z"][idx], ev["cam_R"][idx])
        row = int(ev["ev_row"][e])
        if row >= 0:
            x_out[row] = kf.x
    return x_out
