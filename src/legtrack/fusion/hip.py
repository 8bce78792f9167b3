"""Hip trajectory: the camera's hip fused with the thigh IMU's acceleration (RTS smoother).

The camera gives the hip at 30 Hz with a noisy depth; the thigh IMU gives the hip's
acceleration at the IMU rate once its orientation is known (from the EKF):

    a_hip = R_world_sensor (f + w x (w x r_h) + dw x r_h) + [0, 0, g]

with ``r_h`` the hip joint centre in the thigh sensor frame (``p_sensor_knee_m`` plus the
thigh axis ``R_sensor_segment [L, 0, 0]``; in fusion mode that axis is turned by the
mounting states per sample, docs/model.md section 6a). A linear Kalman filter on ``[p, v]`` (world,
6 states) takes ``a_hip`` as its input and the camera hips as measurements; a
Rauch-Tung-Striebel pass smooths it (offline). This is where the IMUs correct the
camera's depth (docs/model.md, "Hip").
"""
from __future__ import annotations

import numpy as np

from ..errors import UsageError
from ..rotations import quat_rotate, quat_to_matrix
from . import model as M
from ._hip_kernel import _smooth
from .chain import hip_camera_frames, hip_from_camera, hip_from_reference
from .hip_scale import marker_patterns, reprojection_depth_scale
from .reprojection import depth_outliers, hip_reprojection_frames
from .screening import finite_rows, interp_cols, interp_finite, rows_within

__all__ = ["hip_acceleration_world", "smooth_hip", "HipFilter", "select_hip", "HIP_ACC_MAX_M_S2", "HIP_SOURCES"]

#: Hip accelerations beyond this (m/s^2) are treated as missing (zero input to the smoother).
HIP_ACC_MAX_M_S2 = 1e4
#: The ``hip`` choices of :func:`legtrack.fusion.run_fusion`.
HIP_SOURCES = ("auto", "camera", "reference", "none")


def hip_acceleration_world(q_world_sensor, w_rad_s, dw_rad_s2, f_m_s2, r_hip_sensor_m, gravity_m_s2):
    """``(N, 3)`` hip acceleration in the world (m/s^2) from the thigh IMU (see module doc)."""
    r = np.broadcast_to(np.asarray(r_hip_sensor_m, float), w_rad_s.shape)
    a = f_m_s2 + np.cross(w_rad_s, np.cross(w_rad_s, r)) + np.cross(dw_rad_s2, r)
    return quat_rotate(q_world_sensor, a) + np.array([0.0, 0.0, gravity_m_s2])



class HipFilter:
    """The forward pass of the hip filter of :func:`smooth_hip`, one event at a time.

    State ``x = [p, v]`` (6,) world, m and m/s, covariance ``P`` (6, 6); the input
    acceleration is held constant between IMU samples (white-acceleration process noise of
    PSD ``acc_psd_m2_s3``). The same object is the NumPy reference of :func:`smooth_hip`
    (its forward pass) and the causal hip of ``legtrack live``.

    Parameters
    ----------
    p0_m : (3,) first camera hip, world, m (the state starts there, at rest, ``P = I``).
    t0_s : float, the state's time (s).
    acc_psd_m2_s3, var_floor_m2, nis_gate, max_rejects : see :func:`smooth_hip`.
    """

    def __init__(self, p0_m, t0_s: float, acc_psd_m2_s3: float, var_floor_m2: float, nis_gate: float = np.inf,
                 max_rejects: int = 5):
        self.x = np.zeros(6)
        self.x[:3] = p0_m
        self.P = np.diag([1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
        self.t = float(t0_s)
        self.u = np.zeros(3)
        self.q = acc_psd_m2_s3
        self.var_floor_m2 = var_floor_m2
        self.nis_gate = nis_gate
        self.max_rejects = max_rejects
        self.n_rej = 0

    def predict(self, t_s: float):
        """Propagate to ``t_s`` with the held input; returns the prior ``(x, P, F)`` (copies)."""
        I3 = np.eye(3)
        dt = t_s - self.t
        q = self.q
        F = np.eye(6)
        F[:3, 3:] = dt * I3
        x = F @ self.x
        x[:3] += 0.5 * dt * dt * self.u
        x[3:] += dt * self.u
        Q = np.zeros((6, 6))
        Q[:3, :3] = q * dt ** 3 / 3.0 * I3
        Q[:3, 3:] = Q[3:, :3] = q * dt ** 2 / 2.0 * I3
        Q[3:, 3:] = q * dt * I3
        self.x, self.P, self.t = x, F @ self.P @ F.T + Q, t_s
        return x.copy(), self.P.copy(), F

    def set_input(self, a_world_m_s2) -> None:
        """The hip acceleration (3,) from this IMU sample on (NaN: zero input)."""
        a = np.asarray(a_world_m_s2, float)
        self.u = a if np.all(np.isfinite(a)) else np.zeros(3)

    def update(self, p_world_hip_m, cov_m2) -> bool:
        """A camera hip (3,) with its covariance (3, 3) (NaN entries: 0); returns whether it
        was accepted (NIS gate with the ``max_rejects`` rule)."""
        I3 = np.eye(3)
        R = np.where(np.isfinite(cov_m2), cov_m2, 0.0)
        R = R + self.var_floor_m2 * I3
        yv = p_world_hip_m - self.x[:3]
        S = self.P[:3, :3] + R
        Si = np.linalg.inv(S)
        accept = (yv @ Si @ yv <= self.nis_gate) or self.n_rej >= self.max_rejects
        self.n_rej = 0 if accept else self.n_rej + 1
        if accept:
            K = self.P[:, :3] @ Si
            self.x = self.x + K @ yv
            A = np.eye(6)
            A[:, :3] -= K
            self.P = A @ self.P @ A.T + K @ R @ K.T
        return bool(accept)


def smooth_hip(time_s, a_world_m_s2, t_cam_s, p_cam_m, cov_cam_m2, acc_psd_m2_s3: float, var_floor_m2: float,
               nis_gate: float = np.inf, max_rejects: int = 5, backend: str = "numba", rts: bool = True):
    """RTS-smoothed hip at ``time_s`` from the input accelerations and the camera hips.

    Parameters
    ----------
    time_s : (N,) output (IMU) times; ``a_world_m_s2`` (N, 3) the hip acceleration there
        (held constant until the next sample; NaN rows = zero input, larger noise).
    t_cam_s, p_cam_m (F, 3), cov_cam_m2 (F, 3, 3) : camera hips (world) and covariances
        (NaN rows are skipped; a NaN covariance is replaced by the floor).
    acc_psd_m2_s3 : PSD of the input acceleration error, (m/s^2)^2/Hz.
    var_floor_m2 : added to each camera covariance (isotropic), m^2.
    nis_gate : camera hips with NIS above this (3 dof) are rejected, unless the
        ``max_rejects`` before were all rejected (then the smoother re-anchors).
    backend : ``"numba"`` (private kernel) or ``"numpy"`` (the reference loop below, one
        :class:`HipFilter` step per event).
    rts : bool
        False: the forward (filtered, causal) pass only, without the RTS smoother; always
        computed with the NumPy :class:`HipFilter` (the streaming hip of ``legtrack live``).

    Returns
    -------
    p_world_hip_m : (N, 3); NaN when there is no camera hip at all.
    """
    t = np.asarray(time_s, float)
    a = np.asarray(a_world_m_s2, float)
    tc = np.asarray(t_cam_s, float)
    pc = np.asarray(p_cam_m, float)
    cc = np.asarray(cov_cam_m2, float)
    N = t.shape[0]
    okc = np.all(np.isfinite(pc), axis=1) & np.isfinite(tc)
    if not np.any(okc):
        return np.full((N, 3), np.nan)
    tc, pc, cc = tc[okc], pc[okc], cc[okc]
    # Events: IMU samples (kind 0) and camera hips (kind 1); at equal times the IMU first.
    ts = np.concatenate([t, tc])
    kind = np.concatenate([np.zeros(N, np.int64), np.ones(tc.shape[0], np.int64)])
    idx = np.concatenate([np.arange(N), np.arange(tc.shape[0])])
    order = np.lexsort((kind, ts))
    ts, kind, idx = ts[order], kind[order], idx[order]
    if backend == "numba" and rts:
        out = np.empty((N, 3))
        cc0 = np.where(np.isfinite(cc), cc, 0.0)
        _smooth(np.ascontiguousarray(ts), kind, idx, np.ascontiguousarray(a), np.ascontiguousarray(pc),
                np.ascontiguousarray(cc0), float(acc_psd_m2_s3), float(var_floor_m2), float(nis_gate),
                int(max_rejects), out)
        return out
    if backend not in ("numba", "numpy"):
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    E = ts.shape[0]
    hf = HipFilter(pc[0], float(ts[0]), acc_psd_m2_s3, var_floor_m2, nis_gate, max_rejects)
    xs_f = np.empty((E, 6))
    Ps_f = np.empty((E, 6, 6))
    xs_p = np.empty((E, 6))
    Ps_p = np.empty((E, 6, 6))
    Fs = np.empty((E, 6, 6))
    for e in range(E):
        xs_p[e], Ps_p[e], Fs[e] = hf.predict(ts[e])
        if kind[e] == 0:
            hf.set_input(a[idx[e]])
        else:
            hf.update(pc[idx[e]], cc[idx[e]])
        xs_f[e], Ps_f[e] = hf.x, hf.P
    if not rts:
        return xs_f[kind == 0][np.argsort(idx[kind == 0])][:, :3]
    # RTS
    xs = xs_f.copy()
    for e in range(E - 2, -1, -1):
        Pp = Ps_p[e + 1]
        G = Ps_f[e] @ Fs[e + 1].T @ np.linalg.inv(Pp)
        xs[e] = xs_f[e] + G @ (xs[e + 1] - xs_p[e + 1])
    out = np.empty((N, 3))
    sel = kind == 0
    out[idx[sel]] = xs[sel, :3]
    return out


def _scaled_to_camera_depths(p_r, c_r, bad, camera, camera_own, geo, params):
    """The reprojection hips ``p_r (F, 3)`` (world) and covariances ``c_r (F, 3, 3)`` scaled
    about the camera centre by the session depth scale of the camera's own hip depths
    (:func:`legtrack.fusion.hip_scale.reprojection_depth_scale`; frames ``bad`` (F,) of the
    depth gate left out of the estimate)."""
    R_wc = quat_to_matrix(geo.q_world_camera)
    p_wc = np.asarray(geo.p_world_camera_m, float)
    z_r = (p_r - p_wc) @ R_wc[:, 2]
    z_r = np.where(bad, np.nan, z_r)
    z_a = np.asarray(camera_own.p_camera_joints_m, float)[:, 0, 2]
    k = reprojection_depth_scale(camera.time_s, z_r, z_a, marker_patterns(camera.uv_px),
                                 params.hip_depth_scale_sigma, params.hip_camera_depth_scale_sigma).factor
    return p_wc + k[:, None] * (p_r - p_wc), k[:, None, None] ** 2 * c_r


def select_hip(hip: str, mode: str, session, camera, geo, params, t_out, valid, q_world_thigh, q_world_shank, x_valid,
               thigh, backend: str = "numba", camera_own=None):
    """The hip of a batch run at the output times: ``(p_world_hip_m (N, 3), source)``.

    ``hip`` (:data:`HIP_SOURCES`): ``"auto"`` takes the camera in fusion mode; in imu mode
    the reference when the session has one, else the camera, else none. ``"camera"``:
    ``params.hip_mode`` ``"interpolated"`` (the per-frame camera hip, :func:`hip_from_camera`)
    or ``"smoothed"`` (the camera hips fused with the thigh IMU's acceleration,
    :func:`smooth_hip`), or ``"filtered"`` (the same filter's causal forward pass, without
    the RTS smoother: what ``legtrack live`` computes). ``valid (N,)`` the output rows with a state, ``q_world_thigh,
    q_world_shank (N, 4)`` the segment orientations, ``x_valid`` the states of the valid
    rows, ``thigh`` the screened thigh recording, ``backend`` the reprojection's and the
    smoother's (``"numba"``, or ``"numpy"``: the reference), ``camera_own`` the same frames
    with the camera's own depths (``camera`` may carry the chain's): with
    ``params.hip_depth_scale_sigma > 0`` the reprojection hips take the session depth scale of
    its hip depths (:func:`legtrack.fusion.hip_scale.reprojection_depth_scale`, docs/model.md
    section 7e). ``source``: ``"camera"``, ``"reference"`` or ``"none"``.
    """
    N = t_out.shape[0]
    cfg = session.config
    if hip == "auto":
        if mode == "fusion":
            hip = "camera"
        elif session.reference is not None and cfg.reference is not None:
            hip = "reference"
        elif camera is not None and geo.q_world_camera is not None:
            hip = "camera"
        else:
            hip = "none"
    if hip == "reference":
        if session.reference is None or cfg.reference is None:
            raise UsageError(f"session {session.root}: hip from the reference, but the session has no reference")
        return hip_from_reference(session.reference, cfg.reference, t_out), "reference"
    if hip == "none":
        return np.full((N, 3), np.nan), "none"
    if hip != "camera":
        raise UsageError(f"hip must be 'auto', 'camera', 'reference' or 'none', got {hip!r}")
    if camera is None or geo.q_world_camera is None:
        raise UsageError("the hip from the camera needs camera joints and q_world_camera")
    ok = valid
    q_th, q_sh, xv = q_world_thigh, q_world_shank, x_valid
    if params.hip_mode == "interpolated":
        return hip_from_camera(camera, geo.q_world_camera, geo.p_world_camera_m, t_out, q_world_thigh=q_th[ok],
                               q_world_shank=q_sh[ok], time_q_s=t_out[ok], lengths_m=geo.length_m), "camera"
    if params.hip_chain_var_m2 is None:
        t_f, p_f, c_f = hip_camera_frames(camera, geo.q_world_camera, geo.p_world_camera_m)
    else:
        t_f, p_f, c_f = hip_camera_frames(camera, geo.q_world_camera, geo.p_world_camera_m, q_th[ok],
                                          q_sh[ok], t_out[ok], geo.length_m,
                                          orientation_var_m2=params.hip_chain_var_m2)
    if mode == "fusion" and params.hip_reprojection and cfg.camera is not None and cfg.markers is not None:
        _, p_r, c_r = hip_reprojection_frames(
            camera, cfg.camera, cfg.markers, geo.q_world_camera, geo.p_world_camera_m, q_th[ok], q_sh[ok], t_out[ok],
            geo.length_m, params.hip_centroid_sigma_px, params.hip_reprojection_chain_var_m2,
            params.hip_offset_var_m2, p_f, params.hip_depth_prior_sigma_m, backend=backend)
        R_wc = quat_to_matrix(geo.q_world_camera)
        z_of = lambda p: (p - np.asarray(geo.p_world_camera_m, float)) @ R_wc[:, 2]   # noqa: E731 camera depth
        bad = depth_outliers(z_of(p_r), z_of(p_f), params.hip_depth_gate)
        if params.hip_depth_scale_sigma > 0 and camera_own is not None:
            p_r, c_r = _scaled_to_camera_depths(p_r, c_r, bad, camera, camera_own, geo, params)
        got = finite_rows(p_r) & ~bad              # elsewhere (no centroids) the camera's hip stays,
        p_f, c_f = p_f.copy(), c_f.copy()          # but not where the labels fail the depth gate
        p_f[got], c_f[got] = p_r[got], c_r[got]
        p_f[bad], c_f[bad] = np.nan, np.nan
    mo = M.mount_offset(xv.shape[1])
    if mo >= 0:      # the hip in the sensor frame: knee minus the (corrected) thigh vector
        A0 = geo.segment_frame_sensor_m()[0]
        r_hip = geo.p_sensor_knee_m[0] - M.mount_directions(xv[:, mo:mo + M.NM]) @ A0.T
    else:
        r_hip = geo.p_sensor_knee_m[0] - geo.segment_axis_sensor_m()[0]
    t_ok = t_out[ok]
    dgyr_th = np.gradient(thigh.gyr_rad_s, thigh.time_s, axis=0)
    if t_ok.shape == thigh.time_s.shape and np.array_equal(t_ok, thigh.time_s) and \
            finite_rows(thigh.acc_m_s2).all():
        f_th, dw_th = thigh.acc_m_s2, dgyr_th        # already at the output times (interp is exact there)
    else:
        f_th = interp_finite(thigh.acc_m_s2, thigh.time_s, t_ok)
        dw_th = interp_cols(dgyr_th, thigh.time_s, t_ok)
    a_hip = hip_acceleration_world(xv[:, M.IQ:M.IQ + 4], xv[:, M.IW:M.IW + 3], dw_th, f_th, r_hip, geo.gravity_m_s2)
    with np.errstate(invalid="ignore"):
        a_hip[~rows_within(a_hip, HIP_ACC_MAX_M_S2)] = np.nan   # -> zero input
    p_hip = np.full((N, 3), np.nan)
    p_hip[ok] = smooth_hip(t_ok, a_hip, t_f, p_f, c_f, params.hip_acc_psd_m2_s3, params.hip_var_floor_m2,
                           nis_gate=params.hip_nis_gate, max_rejects=params.camera_max_rejects,
                           backend=backend, rts=params.hip_mode != "filtered")
    return p_hip, "camera"
