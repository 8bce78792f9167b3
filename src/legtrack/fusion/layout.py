"""The hybrid EKF's layouts: state vector, parameter vector, event types, health bits.

One module that the NumPy reference (:mod:`legtrack.fusion.model`), the numba kernel
(:mod:`legtrack.fusion._kernel`) and the batch driver (:mod:`legtrack.fusion.driver`) all
import, so that an index is written once.

State (paper eq. 5), per segment ``s`` (0 = thigh, 1 = shank) at offset ``NS * s``::

    [w_x, w_y, w_z,  b_x, b_y, b_z,  q_w, q_x, q_y, q_z]
     IW (rad/s)      IB (rad/s)      IQ: q_world_sensor

then, when the state has them, ``NM`` mounting states per segment after all segment
blocks (docs/model.md, "Mounting states"), then, when it has them, the ``NC`` camera-pose
states (docs/model.md, "Camera-pose states"): ``n`` is 20, 24 (mountings), 23 (camera pose)
or 27 (both) for two segments.

Parameter vector ``pv`` (float64, :func:`pack_params`): the kernel's view of
:class:`~legtrack.fusion.params.FusionParams`; ``PV_*`` name its entries.

The numba kernel's arguments are five records (named tuples of contiguous arrays):
:data:`KernelEvents`, :data:`LoopState`, :data:`KernelInputs`, :data:`KernelModel`,
:data:`KernelOutputs`.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np

# -- state -----------------------------------------------------------------------------
NS = 10          # states per segment
IW, IB, IQ = 0, 3, 6
NM = 2           # mounting states per segment (after all segment blocks)
NC = 3           # camera-pose states (last): the rotation error of q_world_camera, world frame (rad)

# -- events (batch scheduling; at equal times the order is thigh, shank, knee, camera) ----
EV_THIGH, EV_SHANK, EV_KNEE, EV_CAMERA, EV_OUTPUT = 0, 1, 2, 3, 4
#: Event types below this are IMU samples of segment ``type``.
EV_N_IMU = 2

# -- filter-health reason bits (docs/model.md, "Faults and filter health") ---------------
H_NONFINITE, H_QUAT_NORM, H_COV_NEGATIVE, H_COV_NOT_PD, H_NIS, H_GAP = 1, 2, 4, 8, 16, 32
HEALTH_REASONS = {H_NONFINITE: "nonfinite", H_QUAT_NORM: "quat_norm", H_COV_NEGATIVE: "cov_negative",
                  H_COV_NOT_PD: "cov_not_pd", H_NIS: "nis_window", H_GAP: "gap_reset"}
RATE_MAX = 1e4      # rad/s: a rate or bias state beyond this counts as non-finite

# -- kernel resume stages (the driver's loop state ``stage``) ---------------------------
#: The kernel ran to its last event, or stopped after an event's update (resume at e + 1).
STAGE_AFTER_UPDATE = 0
#: The failure was found after the prediction of event e (resume at e, its update redone).
STAGE_AFTER_PREDICTION = 1
#: Event e is resumed after its gap reset: the gap test is skipped once.
STAGE_SKIP_GAP_TEST = 2
#: Event e is a segment's first sample after a gap longer than ``imu_gap_reset_s``.
STAGE_GAP_RESET = 3

# -- parameter vector --------------------------------------------------------------------
PV_RATE_PSD = 0           # rate_psd_rad2_s3
PV_BIAS_PSD = 1           # bias_psd_rad2_s3
PV_BIAS_TAU = 2           # bias_tau_s
PV_QUAT_PSD = 3           # quat_psd_1_s
PV_GYR_VAR = 4            # 4..9: gyr_var_rad2_s2 (thigh xyz, shank xyz)
PV_QUAT_VAR = 10          # 10..17: quat_var (thigh wxyz, shank wxyz)
PV_ACC_GATE = 18          # acc_gate_m_s2 (eq. 14)
PV_GD_ALPHA = 19          # gd_alpha (eq. 11)
PV_KNEE_VAR = 20          # knee_var_m2_s4
PV_CAMERA_NIS_GATE = 21   # camera_nis_gate
PV_GRAVITY = 22           # FusionGeometry.gravity_m_s2
PV_GD_MIN_RATE = 23       # gd_min_rate_rad_s
PV_QNABLA_TRIAD = 24      # qnabla_mode: 0 gd_step, 1 triad
PV_QUAT_NIS_GATE = 25     # quat_nis_gate
PV_CAMERA_MAX_REJECTS = 26
PV_HEALTH_CHOL_EVERY = 27
PV_HEALTH_NIS_WINDOW = 28
PV_HEALTH_NIS_MAX = 29
PV_IMU_GAP_RESET = 30     # imu_gap_reset_s
PV_MOUNT_PSD = 31         # mount_psd_rad2_s
PV_CAMERA_POSE_PSD = 32   # camera_pose_psd_rad2_s
N_PV = 33


def pack_params(p, gravity_m_s2: float) -> np.ndarray:
    """``(N_PV,)`` float64 parameter vector of :class:`FusionParams` ``p`` (entries ``PV_*``)."""
    v = np.zeros(N_PV)
    v[PV_RATE_PSD], v[PV_BIAS_PSD], v[PV_BIAS_TAU], v[PV_QUAT_PSD] = (p.rate_psd_rad2_s3, p.bias_psd_rad2_s3,
                                                                      p.bias_tau_s, p.quat_psd_1_s)
    v[PV_GYR_VAR:PV_GYR_VAR + 6] = np.ravel(p.gyr_var_rad2_s2)
    v[PV_QUAT_VAR:PV_QUAT_VAR + 8] = np.ravel(p.quat_var)
    v[PV_ACC_GATE] = p.acc_gate_m_s2
    v[PV_GD_ALPHA] = p.gd_alpha
    v[PV_KNEE_VAR] = p.knee_var_m2_s4
    v[PV_CAMERA_NIS_GATE] = p.camera_nis_gate
    v[PV_GRAVITY] = gravity_m_s2
    v[PV_GD_MIN_RATE] = p.gd_min_rate_rad_s
    v[PV_QNABLA_TRIAD] = 1.0 if p.qnabla_mode == "triad" else 0.0
    v[PV_QUAT_NIS_GATE] = p.quat_nis_gate
    v[PV_CAMERA_MAX_REJECTS] = p.camera_max_rejects
    v[PV_HEALTH_CHOL_EVERY] = p.health_chol_every
    v[PV_HEALTH_NIS_WINDOW] = p.health_nis_window
    v[PV_HEALTH_NIS_MAX] = p.health_nis_max
    v[PV_IMU_GAP_RESET] = p.imu_gap_reset_s
    v[PV_MOUNT_PSD] = p.mount_psd_rad2_s
    v[PV_CAMERA_POSE_PSD] = p.camera_pose_psd_rad2_s
    return v


def n_segments(n: int) -> int:
    """Number of segments of a state of length ``n`` (``NS`` or ``NS + NM`` each, and
    ``NC`` more for two segments with the camera-pose states)."""
    return n // NS


def state_size(nseg: int, mount: bool, camera_pose: bool) -> int:
    """Length of the state of ``nseg`` segments with or without the mounting and the
    camera-pose states (both need two segments)."""
    return NS * nseg + (NM * nseg if mount else 0) + (NC if camera_pose else 0)


def mount_offset(n: int) -> int:
    """Index of the first mounting state in a state of length ``n``, or -1 without them."""
    nseg = n // NS
    extra = n - NS * nseg
    if extra > 0 and (extra == NM * nseg or (nseg == 2 and extra == NM * nseg + NC)):
        return NS * nseg
    return -1


def camera_pose_offset(n: int) -> int:
    """Index of the first camera-pose state in a state of length ``n``, or -1 without them."""
    nseg = n // NS
    extra = n - NS * nseg
    return n - NC if nseg == 2 and extra in (NC, NM * nseg + NC) else -1


# -- the kernel's argument records ---------------------------------------------------------
#: The events (``E``): ``t`` (E,) s, ``type`` (E,) ``EV_*``, ``idx`` (E,) sample / frame
#: index within its source, ``row`` (E,) output row written after the event (-1: none).
KernelEvents = namedtuple("KernelEvents", "t type idx row")

#: The loop state carried between kernel calls (read and written in place; one-element
#: arrays for the scalars): ``x (n,)``, ``P (n, n)``; ``t (1,)`` the state time (s);
#: ``t_last (nseg,)`` each segment's latest sample time (NaN: none); ``nxt (nseg,)`` int64
#: each segment's next sample index; ``n_rej (1,)`` int64 consecutive rejected camera
#: frames; ``wcnt, wpos (nseg,)`` int64 and ``nis_buf (nseg, W)`` the NIS windows
#: (:class:`legtrack.fusion.health.HealthMonitor`'s arrays); ``stage (1,)`` int64 the resume
#: stage (``STAGE_*``); ``lead (nseg,)`` the lookahead weight used in each segment's current
#: sample interval (s); ``fail (nseg,)`` int64 the health reasons of a stop.
LoopState = namedtuple("LoopState", "x P t t_last nxt n_rej wcnt wpos nis_buf stage lead fail")

#: The measurements: ``imu_t (nseg, nmax)`` sample times (inf padded), ``imu_n (nseg,)``,
#: ``imu_gyr, imu_acc, imu_mag (nseg, nmax, 3)``; ``knee_f, knee_dw (K, 2, 3)`` the knee
#: constraint's inputs; ``cam_kind (F,)``, ``cam_z (F, 6)``, ``cam_R (F, 6, 6)`` the camera
#: vectors (``legtrack.fusion.ekf.camera_measurements``).
KernelInputs = namedtuple("KernelInputs", "imu_t imu_n imu_gyr imu_acc imu_mag knee_f knee_dw cam_kind cam_z cam_R")

#: The constant model: ``pv (N_PV,)``, ``field (3,)`` the earth field (world), ``Amat
#: (nseg, 3, 3)`` ``-L R_sensor_segment`` per segment, ``lever (2, 3)`` the knee in the sensor
#: frames (m), ``Rcw (3, 3)`` ``R_camera_world``.
KernelModel = namedtuple("KernelModel", "pv field Amat lever Rcw")

#: The outputs (written in place): ``x_out, pdiag_out (rows, n)``; measurement 1 ``d1_y,
#: d1_s (nseg, nmax, 7)``, ``d1_nis, d1_gate (nseg, nmax)``; measurement 2 ``d2_y (K, 3)``,
#: ``d2_s (K, 3, 3)``, ``d2_nis (K,)``; measurement 3 ``d3_y (F, 6)``, ``d3_s (F, 6, 6)``,
#: ``d3_nis, d3_ok (F,)``.
KernelOutputs = namedtuple("KernelOutputs", "x_out pdiag_out d1_y d1_s d1_nis d1_gate d2_y d2_s d2_nis "
                                            "d3_y d3_s d3_nis d3_ok")
