"""Streaming hybrid EKF (paper section 5): the NumPy reference implementation.

:class:`HybridEKF` holds the 20-entry state of eq. 5 for the two segments (plus four
mounting states, docs/model.md, when ``params.mount_sigma0_rad > 0``, and three camera-pose
states when ``params.camera_tilt_sigma0_rad > 0``) and takes the
measurements as they arrive (each IMU at its own times, the camera at its own); it
exposes, like FilterPy, ``x, P`` (posterior), ``x_prior, P_prior``, and for the last
update ``y`` (innovation), ``S``, ``K`` and ``nis``. :class:`OrientationEKF` is the
single-segment filter (one ``[w, b, q]`` block, measurement 1 only).

The batch functions (:func:`legtrack.fusion.run_fusion`,
:func:`legtrack.fusion.orientation_ekf`) run the same maths through the numba kernel;
``backend="numpy"`` runs them through these classes instead.
"""
from __future__ import annotations

import numpy as np

from ..constants import EARTH_FIELD_NED_UT, GRAVITY_M_S2
from ..rotations import quat_conj, quat_mul, quat_to_matrix
from . import model as M
from .health import HealthMonitor
from .layout import H_GAP
from .params import FusionGeometry, FusionParams
from .state import has_camera_pose_states, has_mount_states, initial_state, reinitialize_segment

__all__ = ["HybridEKF", "OrientationEKF", "initial_state", "camera_measurement", "camera_measurements",
           "reinitialize_segment", "has_mount_states", "has_camera_pose_states"]

SEGMENT_INDEX = {"thigh": 0, "shank": 1, 0: 0, 1: 1}


def camera_measurement(p_camera_joints_m, cov_camera_joints_m2, params: FusionParams, cov_depth_m2=None):
    """Measurement-3 vector and its covariance from one camera frame.

    Parameters
    ----------
    p_camera_joints_m : (3, 3) hip, knee, ankle in the camera frame (NaN if missing).
    cov_camera_joints_m2 : (3, 3, 3) per-joint covariance (m^2), or None.
    cov_depth_m2 : (3, 3) or None
        Covariance of the three joints' depths (camera z, m^2; ``CameraJoints.cov_depth_m2``
        of the frame). Used for the joints' cross-covariances when
        ``params.camera_depth_cov`` (see :func:`camera_measurements`).

    Returns
    -------
    kind : int
        0 none, 1 hip->knee, 2 knee->ankle, 3 both, 4 hip->ankle (knee missing).
    z : (6,) the vectors (first 3 or 6 entries used), m.
    R : (6, 6) their covariance (top-left block used), m^2: from the joint covariances
        (difference vectors share the knee: ``cov(d1, d2) = -C_knee``) times
        ``camera_cov_scale`` plus ``camera_var_floor_m2 I``; or the paper's fixed diagonal.
    """
    C = None if cov_camera_joints_m2 is None else np.asarray(cov_camera_joints_m2, float)[None]
    D = None if cov_depth_m2 is None else np.asarray(cov_depth_m2, float)[None]
    kind, z, R = camera_measurements(np.asarray(p_camera_joints_m, float)[None], C, params, D)
    return int(kind[0]), z[0], R[0]


def camera_measurements(p_camera_joints_m, cov_camera_joints_m2, params: FusionParams, cov_depth_m2=None):
    """:func:`camera_measurement` for ``F`` frames at once: ``(F, 3, 3)``, ``(F, 3, 3, 3)``,
    optional ``cov_depth_m2 (F, 3, 3)`` -> ``kind (F,)``, ``z (F, 6)``, ``R (F, 6, 6)``
    (identity where unused).

    Cross-covariance of two joints ``i != j`` (their depths are the only correlated part):
    with ``cov_depth_m2`` and ``params.camera_depth_cov``, a depth error ``dZ_i`` moves the
    joint along its ray by ``dZ_i a_i``, ``a_i = p_i / p_i,z`` (the ray scaled to unit z), so
    ``cov(e_i, e_j) = D_ij a_i a_j^T``; pairs whose ``D_ij`` is not finite get 0. Where
    ``D_ii a_i a_i^T`` exceeds ``C_i`` (a ``C_i`` whose depth part is not along the ray) ``a_i``
    is shrunk so that it does not, which keeps ``R`` positive semi-definite. Otherwise
    ``rho sqrt(C_i,zz C_j,zz)`` on the zz entry (``camera_depth_correlation``, default 0).
    Then ``cov(p_j - p_i) = C_i + C_j - X_ij - X_ij^T`` and
    ``cov(d_hk, d_ka) = X_ka - C_k - X_ha + X_hk``.
    """
    p = np.asarray(p_camera_joints_m, float)
    F = p.shape[0]
    ok = np.all(np.isfinite(p), axis=2)
    fixed = params.camera_fixed_var_m2 is not None or cov_camera_joints_m2 is None
    if not fixed:
        C = np.asarray(cov_camera_joints_m2, float)
        ok &= np.all(np.isfinite(C.reshape(F, 3, 9)), axis=2)
    h, k, a = ok[:, 0], ok[:, 1], ok[:, 2]
    kind = np.zeros(F, np.int64)
    kind[h & k & ~a] = 1
    kind[~h & k & a] = 2
    kind[h & k & a] = 3
    kind[h & ~k & a] = 4
    z = np.zeros((F, 6))
    R = np.tile(np.eye(6), (F, 1, 1))
    d_hk, d_ka, d_ha = p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 2] - p[:, 0]
    first = np.where((kind == 1)[:, None] | (kind == 3)[:, None], d_hk,
                     np.where((kind == 2)[:, None], d_ka, d_ha))
    sel = kind > 0
    z[sel, :3] = first[sel]
    z[kind == 3, 3:] = d_ka[kind == 3]
    if fixed:
        var = params.camera_fixed_var_m2 if params.camera_fixed_var_m2 is not None else params.camera_var_floor_m2
        for kk in (1, 2, 4):
            R[kind == kk, :3, :3] = var * np.eye(3)
        R[kind == 3, :6, :6] = var * np.eye(6)
        return kind, z, R
    Cs = np.where(np.isfinite(C), C, 0.0)
    Ch, Ck, Ca = Cs[:, 0], Cs[:, 1], Cs[:, 2]
    sc, fl = params.camera_cov_scale, params.camera_var_floor_m2 * np.eye(3)
    # Cross-covariance of two joints: only their depths (camera z) correlate, with
    # coefficient rho (camera_depth_correlation; 0 = independent joints).
    rho = params.camera_depth_correlation
    use_d = params.camera_depth_cov and cov_depth_m2 is not None
    if use_d:
        D = np.asarray(cov_depth_m2, float)
        if D.shape != (F, 3, 3):
            raise ValueError(f"cov_depth_m2 must have shape {(F, 3, 3)}, got {D.shape}")
        pz = p[:, :, 2:3]
        ray = np.where(np.isfinite(p) & (np.abs(pz) > 0), p / np.where(pz == 0, 1.0, pz), 0.0)   # (F, 3, 3)
        # Shrink s_i = sqrt(D_ii) a_i so that s_i s_i^T <= C_i (c_i = min(1, 1 / sqrt(D_ii
        # a_i^T C_i^-1 a_i))): the joints' 9 x 9 covariance blockdiag(C_i - s_i s_i^T) +
        # [rho_ij s_i s_j^T] is then positive semi-definite whatever C_i's own depth model.
        dd = np.where(np.isfinite(np.diagonal(D, axis1=1, axis2=2)), np.diagonal(D, axis1=1, axis2=2), 0.0)
        Creg = np.where(ok[:, :, None, None], Cs, np.eye(3)) + 1e-15 * np.eye(3)
        q = np.einsum("fji,fjik,fjk->fj", ray, np.linalg.inv(Creg), ray) * dd
        shrink = np.where(q > 1.0, 1.0 / np.sqrt(np.where(q > 1.0, q, 1.0)), 1.0)
        ray = ray * shrink[:, :, None]

    def X(i, j, Ci, Cj):
        if use_d:
            dij = np.where(np.isfinite(D[:, i, j]), D[:, i, j], 0.0)
            return dij[:, None, None] * ray[:, i, :, None] * ray[:, j, None, :]
        out = np.zeros_like(Ci)
        out[:, 2, 2] = rho * np.sqrt(Ci[:, 2, 2] * Cj[:, 2, 2])
        return out

    def T(A):
        return np.swapaxes(A, 1, 2)

    Xhk, Xka, Xha = X(0, 1, Ch, Ck), X(1, 2, Ck, Ca), X(0, 2, Ch, Ca)
    # cov(p_j - p_i) = C_i + C_j - X_ij - X_ij^T; cov(d_hk, d_ka) = X_ka - C_k - X_ha + X_hk.
    blk = {1: Ch + Ck - Xhk - T(Xhk), 2: Ck + Ca - Xka - T(Xka), 4: Ch + Ca - Xha - T(Xha)}
    for kk, B in blk.items():
        s_ = kind == kk
        R[s_, :3, :3] = sc * B[s_] + fl
    s3 = kind == 3
    cross = (Xka - Ck - Xha + Xhk)[s3]
    R[s3, :3, :3] = sc * blk[1][s3] + fl
    R[s3, 3:, 3:] = sc * blk[2][s3] + fl
    R[s3, :3, 3:] = sc * cross
    R[s3, 3:, :3] = sc * np.swapaxes(cross, 1, 2)
    R = 0.5 * (R + np.swapaxes(R, 1, 2))
    return kind, z, R


class HybridEKF:
    """The paper's hybrid EKF on ``x = [w_u, b_u, q_u, w_l, b_l, q_l]`` (plain NumPy).

    Parameters
    ----------
    params : FusionParams
        Use ``params.for_mode("fusion")`` when camera vectors will be fed (the default
        carries the four mounting states, ``x`` then has 24 entries) and
        ``params.for_mode("imu")`` for IMUs alone (no mounting states: nothing but the
        camera observes them, so they would only cost time).
    geometry : FusionGeometry
        The set-up (mountings, lever arms, lengths, gravity, earth field, camera pose), e.g.
        :meth:`FusionGeometry.from_session`; required: the knee constraint and the camera
        measurement depend on it.
    nseg : int
        2 (thigh, shank) or 1 (a single segment, as :class:`OrientationEKF`).
    health : bool
        Run the filter-health policy of :mod:`legtrack.fusion.health` at every event
        (every ``update_*`` call and :meth:`advance`): checks after the prediction and after
        the update, the gap reset, the NIS window, and the recovery of a failing segment
        (logged in ``health_monitor.log``). The batch functions run it; default off (the
        checks are then available through :meth:`check_health`).

    Attributes
    ----------
    x, P : ndarray (n,), (n, n)
        Posterior state and covariance (after the last call).
    x_prior, P_prior : ndarray
        Before the last update (after its prediction).
    y, S, K, nis : ndarray / float
        Innovation, its covariance, the gain and the NIS ``y^T S^-1 y`` of the last update.
    t : float
        Time of the state (s).
    health_monitor : HealthMonitor or None
        The filter-health policy's state (with ``health=True``).
    recovery_sample : callable
        ``(segment, gap) -> (acc_m_s2, mag_uT)``: the sample a recovery re-initialises a
        segment from; by default the segment's latest sample with a finite accelerometer
        given to :meth:`update_imu` (after a gap, the new sample itself when usable), else
        the one given to :meth:`initialize`.
    """

    def __init__(self, params: FusionParams, geometry: FusionGeometry, nseg: int = 2, *, health: bool = False):
        if not isinstance(geometry, FusionGeometry):
            raise TypeError(f"HybridEKF needs a FusionGeometry (e.g. FusionGeometry.from_session), got {geometry!r}")
        self.params = params
        self.geometry = geometry
        if nseg not in (1, 2):
            raise ValueError("nseg must be 1 or 2")
        self.nseg = nseg
        self.n = M.state_size(nseg, has_mount_states(self.params, nseg), has_camera_pose_states(self.params, nseg))
        self.x = None
        self.P = None
        self.t = None
        self.x_prior = self.P_prior = None
        self.y = self.S = self.K = None
        self.nis = np.nan
        self.gate_open = False
        self._t_last = [None] * nseg
        self._next = [None] * nseg
        self._lead = [0.0] * nseg
        self._cam_rejects = 0
        self.A_sensor = self.geometry.segment_frame_sensor_m()[:nseg]
        self.R_camera_world = None
        if self.geometry.q_world_camera is not None:
            self.R_camera_world = quat_to_matrix(self.geometry.q_world_camera).T
        self._health = bool(health)
        self.health_monitor = None
        self.recovery_sample = self._latest_usable_sample
        self._usable = [None] * nseg          # per segment: (acc, mag) of the latest usable sample
        self._current = [None] * nseg         # the sample being processed (for a gap reset)
        self._initial = [None] * nseg

    # -- state ------------------------------------------------------------------------
    def initialize(self, t, gyr, acc, mag):
        """Paper eq. 21 from the first samples ``(nseg, 3)`` of each IMU, at time ``t`` (s)."""
        x, P = initial_state(self.params, np.reshape(gyr, (self.nseg, 3)), np.reshape(acc, (self.nseg, 3)),
                             np.reshape(mag, (self.nseg, 3)), self.geometry.field_world_uT,
                             self.geometry.q_world_camera)
        self.start(t, x, P, acc, mag)

    def start(self, t, x, P, acc=None, mag=None):
        """Start from the state ``x, P`` at time ``t`` (s); ``acc, mag (nseg, 3)``: the
        samples a recovery falls back to before the first usable one (NaN if None)."""
        self.x, self.P = np.array(x, float), np.array(P, float)
        self.t = float(t)
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()
        self._t_last = [None] * self.nseg
        self._next = [None] * self.nseg
        self._lead = [0.0] * self.nseg
        self.health_monitor = HealthMonitor(self.params, self.nseg) if self._health else None
        acc0, mag0 = (np.full((self.nseg, 3), np.nan) if v is None else np.reshape(np.asarray(v, float), (self.nseg, 3))
                      for v in (acc, mag))
        self._initial = [(acc0[s].copy(), mag0[s].copy()) for s in range(self.nseg)]
        self._usable = [None] * self.nseg
        self._current = [None] * self.nseg

    def get_state(self) -> dict:
        """A copy of everything needed to resume (see :meth:`set_state`)."""
        state = {"x": self.x.copy(), "P": self.P.copy(), "t": self.t, "t_last": list(self._t_last),
                 "next": list(self._next), "cam_rejects": self._cam_rejects, "lead": list(self._lead),
                 "samples": (list(self._usable), list(self._current), list(self._initial))}
        h = self.health_monitor
        if h is not None:
            state["health"] = {"nis_buf": h.nis_buf.copy(), "wcnt": h.wcnt.copy(), "wpos": h.wpos.copy(),
                               "n_events": h.n_events, "log": list(h.log)}
        return state

    def set_state(self, state: dict):
        self.x, self.P, self.t = state["x"].copy(), state["P"].copy(), state["t"]
        self._t_last = list(state["t_last"])
        self._next = list(state["next"])
        self._cam_rejects = int(state.get("cam_rejects", 0))
        self._lead = list(state.get("lead", [0.0] * self.nseg))
        if "samples" in state:
            self._usable, self._current, self._initial = (list(v) for v in state["samples"])
        if "health" in state and self._health:
            h = self.health_monitor = HealthMonitor(self.params, self.nseg)
            hs = state["health"]
            h.nis_buf, h.wcnt, h.wpos = hs["nis_buf"].copy(), hs["wcnt"].copy(), hs["wpos"].copy()
            h.n_events, h.log = int(hs["n_events"]), list(hs["log"])

    def check_health(self, chol: bool = True) -> np.ndarray:
        """Reason bits per segment (:func:`legtrack.fusion.model.health_check`; 0 = healthy)."""
        self._need_init()
        return M.health_check(self.x, self.P, chol)

    def reinitialize_segment(self, segment, acc_m_s2, mag_uT):
        """Recovery: re-initialise one segment's block from an accelerometer (and
        magnetometer) sample (:func:`legtrack.imu.gradient_descent.initial_orientation`),
        rate and bias 0, its covariance reset to ``P0``'s block, cross-covariances 0."""
        self._need_init()
        reinitialize_segment(self.x, self.P, SEGMENT_INDEX[segment], self.params, acc_m_s2, mag_uT,
                             self.geometry.field_world_uT)

    # -- filter health (legtrack.fusion.health) -------------------------------------------
    def _latest_usable_sample(self, segment, gap):
        if gap and self._current[segment] is not None and np.all(np.isfinite(self._current[segment][0])):
            return self._current[segment]
        return self._usable[segment] if self._usable[segment] is not None else self._initial[segment]

    def _recover(self, fail, t):
        self.health_monitor.recover(self.x, self.P, fail, t, self.recovery_sample, self.geometry.field_world_uT)

    def _begin_event(self, t, segment=None):
        """Predict to ``t``; with the health policy, the checks after the prediction and, for
        a segment's sample after a long gap, the gap reset."""
        self.predict(t)
        if self.health_monitor is None:
            return
        fail = M.health_check(self.x, self.P, False)
        if np.any(fail):
            self._recover(fail, t)
        if segment is not None and self.health_monitor.gap_reset_due(float(t), self._t_last[segment]):
            fail = np.zeros(self.nseg, np.int64)
            fail[segment] = H_GAP
            self._recover(fail, t)

    def _end_event(self, t, segment=None):
        """With the health policy: the checks after the update (segment: an IMU sample's)."""
        if self.health_monitor is None:
            return
        fail = self.health_monitor.after_event(self.x, self.P, segment)
        if np.any(fail):
            self._recover(fail, t)

    def advance(self, t):
        """An event without a measurement at time ``t`` (s): predict (and, with the health
        policy, check)."""
        self._begin_event(t)
        self._end_event(t)

    def _need_init(self):
        if self.x is None:
            raise RuntimeError("call initialize(t, gyr, acc, mag) first")

    @property
    def mount_rad(self) -> np.ndarray:
        """``(nseg, 2)`` the mounting states (rad; zeros without them)."""
        self._need_init()
        mo = M.mount_offset(self.x.shape[0])
        if mo < 0:
            return np.zeros((self.nseg, M.NM))
        return self.x[mo:mo + M.NM * self.nseg].reshape(self.nseg, M.NM).copy()

    @property
    def camera_pose_rad(self) -> np.ndarray:
        """``(3,)`` the camera-pose states ``delta`` (rad, world frame: tilt about north and
        east, heading about down; zeros without them; docs/model.md, "Camera-pose states")."""
        self._need_init()
        co = M.camera_pose_offset(self.x.shape[0])
        return np.zeros(M.NC) if co < 0 else self.x[co:co + M.NC].copy()

    @property
    def q_world_camera(self) -> np.ndarray | None:
        """The camera orientation the filter believes: ``q_correction(delta) *
        q_world_camera_written`` (4,), or None without a camera pose."""
        if self.geometry.q_world_camera is None:
            return None
        return quat_mul(M.q_camera_pose_correction(self.camera_pose_rad), self.geometry.q_world_camera)

    def q_world_segment(self, segment) -> np.ndarray:
        """The segment orientation ``q_world_sensor * conj(q_segment_sensor) *
        q_segment0_segment(theta)`` (4,) (the last factor: the mounting states' correction)."""
        s = SEGMENT_INDEX[segment]
        q = self.x[M.NS * s + M.IQ:M.NS * s + M.IQ + 4]
        return quat_mul(quat_mul(q, quat_conj(self.geometry.q_segment_sensor[s])),
                        M.q_segment0_segment(self.mount_rad[s])[0])

    # -- steps ------------------------------------------------------------------------
    def set_next_gyro(self, segment, t_next, gyr_next):
        """Announce a segment's next gyro sample (time, rad/s) before it is processed.

        Predictions up to ``t_next`` then interpolate that segment's rate linearly between
        its previous sample and this one (trapezoidal integration) instead of holding it
        constant. :meth:`update_imu` announces its own sample; batch drivers announce the
        other segment's too (both backends of :func:`run_fusion` do).
        """
        s = SEGMENT_INDEX[segment]
        self._next[s] = None if t_next is None else (float(t_next), np.asarray(gyr_next, float))

    def predict(self, t):
        """Propagate to time ``t`` (s) (eq. 22, eq. 23, eq. 24); ``x_prior, P_prior`` are the result."""
        self._need_init()
        dt = float(t) - self.t
        if dt < 0:
            raise ValueError(f"predict to t={t} s before the state time {self.t} s")
        if dt > 0:
            frac = np.zeros(self.nseg)
            gyr_next = np.zeros((self.nseg, 3))
            for s in range(self.nseg):
                if self._next[s] is not None and self._next[s][0] >= float(t):
                    frac[s] = M.lookahead_fraction(self.t, float(t), self._t_last[s], self._next[s][0])
                    gyr_next[s] = self._next[s][1]
            lead = np.array(self._lead, float)
            self.x, self.P = M.predict(self.x, self.P, dt, self.params, gyr_next, frac, lead)
            self._lead = list(lead + frac * dt)
            self.t = float(t)
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()

    def _update(self, y, H, R, gate=np.inf):
        S = H @ self.P @ H.T + R
        S = 0.5 * (S + S.T)
        try:   # S not positive definite (or not finite): no update, NIS = inf (as the kernel)
            if not np.all(np.isfinite(S)):
                raise np.linalg.LinAlgError("S not finite")
            np.linalg.cholesky(S)
        except np.linalg.LinAlgError:
            self.y, self.S, self.nis, self.gate_open = y, S, np.inf, False
            self.K = np.zeros((self.n, y.shape[0]))
            return
        x, P, K, S, nis = M.kf_update(self.x, self.P, y, H, R)
        self.y, self.S, self.nis = y, S, nis
        self.gate_open = bool(nis <= gate)
        if self.gate_open:
            self.K = K
            self.x, self.P = M.normalize(x, P)
        else:
            self.K = np.zeros_like(K)

    def update_imu(self, segment, t, gyr_rad_s, acc_m_s2, mag_uT):
        """Measurement 1 (eq. 12, eq. 13, eq. 14) for one IMU sample at time ``t``.

        Predicts to ``t``, runs one gradient-descent step (eq. 9) from the prior
        quaternion, and updates with ``[gyro, q_nabla]``, or with the gyro alone when
        ``| |a| - g | > acc_gate_m_s2`` (eq. 14) or the accelerometer sample is NaN.
        ``gate_open`` tells which. A non-finite gyro sample only predicts.
        """
        s = SEGMENT_INDEX[segment]
        p = self.params
        gyr, acc, mag = (np.asarray(v, float) for v in (gyr_rad_s, acc_m_s2, mag_uT))
        if not np.all(np.isfinite(gyr)):
            self._begin_event(t)     # an unusable sample: propagate only (a NaN accelerometer
            # alone leaves the gyro part: the quaternion part is then off, as in the gate)
            self.y = self.S = self.K = None
            self.nis, self.gate_open, self.q_nabla = np.nan, False, None
            self._end_event(t)
            return
        self.set_next_gyro(s, t, gyr)
        self._current[s] = (acc, mag)
        self._begin_event(t, s)
        if np.all(np.isfinite(acc)):
            self._usable[s] = (acc, mag)
        self._next[s] = None
        o = M.NS * s
        dt = 0.0 if self._t_last[s] is None else float(t) - self._t_last[s]
        self._t_last[s] = float(t)
        self._lead[s] = 0.0           # a new sample interval: no lookahead used in it yet
        use_q = abs(np.sqrt(acc @ acc) - self.geometry.gravity_m_s2) <= p.acc_gate_m_s2
        qn = None
        if use_q:
            q = self.x[o + M.IQ:o + M.IQ + 4]
            if p.qnabla_mode == "triad":
                qn = M.triad_measurement(q, acc, mag, self.geometry.field_world_uT)
            else:
                qn = M.gd_step(q, gyr - self.x[o + M.IB:o + M.IB + 3], acc, mag, self.geometry.field_world_uT, dt,
                               p.gd_alpha, p.gd_min_rate_rad_s)
        r = np.concatenate([p.gyr_var_rad2_s2[s], p.quat_var[s]])
        if use_q:
            y, H = M.meas1(self.x, s, gyr, qn, True)
            self._update(y, H, np.diag(r), gate=p.quat_nis_gate)
            use_q = self.gate_open
        if not use_q:
            y, H = M.meas1(self.x, s, gyr, qn, False)
            self._update(y, H, np.diag(r[:3]))
        self.gate_open = bool(use_q)
        self.q_nabla = qn
        if self.health_monitor is not None:
            self.health_monitor.record_nis(s, self.nis, self.y.shape[0])
        self._end_event(t, s)

    def update_knee(self, t, f_m_s2, dw_rad_s2):
        """Measurement 2 (knee constraint, acceleration form) at time ``t``.

        ``f_m_s2`` (2, 3): specific force of the thigh and shank IMU at ``t``;
        ``dw_rad_s2`` (2, 3): their angular accelerations (sensor frames).
        """
        self._begin_event(t)
        y, H = M.meas2(self.x, np.asarray(f_m_s2, float), np.asarray(dw_rad_s2, float),
                       self.geometry.p_sensor_knee_m)
        self._update(y, H, self.params.knee_var_m2_s4 * np.eye(3))
        self._end_event(t)

    def update_camera(self, t, p_camera_joints_m, cov_camera_joints_m2=None, cov_depth_m2=None):
        """Measurement 3 (eq. 19, eq. 20) from one camera frame at time ``t``.

        ``cov_depth_m2`` (3, 3): the frame's joint-depth covariance
        (``CameraJoints.cov_depth_m2``), or None (see :func:`camera_measurements`).

        Uses the joint-difference vectors the frame has (both, one, hip->ankle, or
        none). Rejected (``gate_open = False``) when the NIS exceeds ``camera_nis_gate``,
        unless the ``camera_max_rejects`` frames before were all rejected.
        Returns the measurement kind (see :func:`camera_measurement`).
        """
        if self.R_camera_world is None:
            raise ValueError("the geometry has no q_world_camera: cannot use camera frames")
        kind, z, R = camera_measurement(p_camera_joints_m, cov_camera_joints_m2, self.params, cov_depth_m2)
        self.update_camera_vectors(kind, z, R, t)
        return kind

    def update_camera_vectors(self, kind, z, R, t=None):
        """Measurement 3 from prepared vectors (:func:`camera_measurement`) at time ``t``
        (s; None: at the state time). ``kind`` 0 (no vector) only predicts."""
        self._begin_event(self.t if t is None else t)
        if kind == 0:
            self.y = self.S = self.K = None
            self.nis, self.gate_open = np.nan, False
        else:
            self._camera_update(kind, z, R)
        self._end_event(self.t)

    def _camera_update(self, kind, z, R):
        y, H = M.meas3(self.x, kind, z, self.R_camera_world, self.A_sensor)
        m = y.shape[0]
        gate = self.params.camera_nis_gate if self._cam_rejects < self.params.camera_max_rejects else np.inf
        self._update(y, H, R[:m, :m], gate=gate)
        self._cam_rejects = 0 if self.gate_open else self._cam_rejects + 1


class OrientationEKF(HybridEKF):
    """Single-segment EKF: one ``[w, b, q]`` block with measurement 1 only (any rate).

    ``x[6:10]`` is ``q_world_sensor`` (NED). Use :meth:`update` per sample; the thigh
    entries of ``params.gyr_var_rad2_s2`` and ``params.quat_var`` are used.
    """

    def __init__(self, params: FusionParams | None = None, gravity_m_s2: float = GRAVITY_M_S2,
                 field_world_uT=tuple(EARTH_FIELD_NED_UT), *, health: bool = False):
        # one segment: only gravity and the earth field of the geometry are used
        geo = FusionGeometry(gravity_m_s2=gravity_m_s2, field_world_uT=np.asarray(field_world_uT, float))
        super().__init__(params if params is not None else FusionParams.default(), geo, nseg=1, health=health)

    def update(self, t, gyr_rad_s, acc_m_s2, mag_uT=(np.nan, np.nan, np.nan)):
        """One sample; initialises from it when the filter is empty. Returns ``q_world_sensor``."""
        if self.x is None:
            self.initialize(t, gyr_rad_s, acc_m_s2, mag_uT)
        self.update_imu(0, t, gyr_rad_s, acc_m_s2, mag_uT)
        return self.x[M.IQ:M.IQ + 4].copy()

    @property
    def q_world_sensor(self) -> np.ndarray:
        return self.x[M.IQ:M.IQ + 4].copy()
