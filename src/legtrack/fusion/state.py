"""The filter's initial state (paper eq. 21) and the re-initialisation of one segment."""
from __future__ import annotations

import numpy as np

from ..imu.gradient_descent import initial_orientation
from ..rotations import quat_to_matrix
from . import model as M
from .memo import reuse
from .params import FusionParams

__all__ = ["initial_state", "reinitialize_segment", "has_mount_states", "has_camera_pose_states",
           "INIT_HEADING_WEIGHT"]

#: Weight of the magnetometer against gravity's 1 in the initial orientation (eq. 21's
#: ``q_nabla_0``; :func:`legtrack.imu.gradient_descent.initial_orientation`'s
#: ``heading_weight``): TRIAD-like, gravity nearly exact, the magnetometer only fixes the
#: heading; without a magnetometer the heading is that of the shortest rotation taking the
#: measured up direction to world up.
INIT_HEADING_WEIGHT = 1e-3


def has_mount_states(params: FusionParams, nseg: int) -> bool:
    """Whether the state carries the mounting states (``params.mount_sigma0_rad > 0``, two
    segments; docs/model.md, "Mounting states")."""
    return nseg == 2 and params.mount_sigma0_rad > 0


def has_camera_pose_states(params: FusionParams, nseg: int) -> bool:
    """Whether the state carries the camera-pose states (``params.camera_tilt_sigma0_rad >
    0``, two segments; docs/model.md, "Camera-pose states")."""
    return nseg == 2 and params.camera_tilt_sigma0_rad > 0


def camera_pose_prior(params: FusionParams, q_world_camera=None) -> np.ndarray:
    """``(NC, NC)`` prior covariance of the camera-pose states ``delta`` (world frame, rad^2).

    With the written ``q_world_camera``: ``sigma_tilt^2 c_x c_x^T + sigma_heading^2 c_y
    c_y^T`` (``c_x, c_y`` the camera's x and y axes in the world: a rotation about the
    camera's horizontal image axis, the tilt, and about its vertical image axis, the
    heading), nothing along the optical axis ``c_z``: a roll about the optical axis
    does not move the subject's hip and, for leg motion in the sagittal plane, cannot be
    told from an equal mounting error of both segments (docs/model.md, "Camera-pose
    states"), so the filter never moves ``delta`` along it (``P`` has no variance there).
    Without a camera pose: ``diag(sigma_tilt^2, sigma_tilt^2, sigma_heading^2)`` (north,
    east, down).
    """
    if q_world_camera is None:
        return np.diag([params.camera_tilt_sigma0_rad ** 2, params.camera_tilt_sigma0_rad ** 2,
                        params.camera_heading_sigma0_rad ** 2])
    R = quat_to_matrix(np.asarray(q_world_camera, float))
    cx, cy = R[:, 0], R[:, 1]
    return params.camera_tilt_sigma0_rad ** 2 * np.outer(cx, cx) + params.camera_heading_sigma0_rad ** 2 * np.outer(cy, cy)


def initial_state(params: FusionParams, gyr, acc, mag, field_world, q_world_camera=None):
    """Paper eq. 21: ``x0 = [w_m, 0, q_nabla_0]`` per segment and a diagonal ``P0``.

    ``gyr, acc, mag`` are ``(nseg, 3)`` first samples. The quaternion block of ``P0`` is
    ``init_quat_var (I - q q^T)`` (tangent to the unit sphere). With the mounting states
    (:func:`has_mount_states`) ``NM`` zeros per segment follow the segment blocks, with
    variance ``mount_sigma0_rad^2``; with the camera-pose states (:func:`has_camera_pose_states`)
    ``NC`` zeros last, covariance :func:`camera_pose_prior` (shaped by the written
    ``q_world_camera`` when given). Returns ``x, P``.
    """
    gyr, acc, mag = (np.atleast_2d(np.asarray(a, float)) for a in (gyr, acc, mag))
    nseg = gyr.shape[0]
    n = M.state_size(nseg, has_mount_states(params, nseg), has_camera_pose_states(params, nseg))
    x = np.zeros(n)
    P = np.zeros((n, n))
    mo, co = M.mount_offset(n), M.camera_pose_offset(n)
    if mo >= 0:
        for i in range(mo, mo + M.NM * nseg):
            P[i, i] = params.mount_sigma0_rad ** 2
    if co >= 0:
        P[co:co + M.NC, co:co + M.NC] = camera_pose_prior(params, q_world_camera)
    for s in range(nseg):
        o = M.NS * s
        a_s, m_s, f_w = acc[s], mag[s], np.asarray(field_world, float)
        q = reuse("initial orientation", (a_s, m_s, f_w),       # the passes of one run_fusion start alike
                  lambda: initial_orientation(a_s, m_s, f_w, heading_weight=INIT_HEADING_WEIGHT))
        x[o + M.IW:o + M.IW + 3] = gyr[s]
        x[o + M.IQ:o + M.IQ + 4] = q
        P[o + M.IW:o + M.IW + 3, o + M.IW:o + M.IW + 3] = params.init_rate_var_rad2_s2 * np.eye(3)
        P[o + M.IB:o + M.IB + 3, o + M.IB:o + M.IB + 3] = params.init_bias_var_rad2_s2 * np.eye(3)
        P[o + M.IQ:o + M.IQ + 4, o + M.IQ:o + M.IQ + 4] = params.init_quat_var * (np.eye(4) - np.outer(q, q))
    return x, P


def reinitialize_segment(x, P, s, params: FusionParams, acc_m_s2, mag_uT, field_world_uT):
    """Re-initialise segment ``s`` of ``x, P`` in place (a filter-health recovery).

    ``q`` from :func:`legtrack.imu.gradient_descent.initial_orientation` (gravity from
    ``acc_m_s2``, heading from ``mag_uT`` when finite); without a usable accelerometer
    sample the (normalised) quaternion is kept if finite, else identity. Rate and bias 0;
    the block of ``P`` as ``P0`` (:func:`initial_state`), cross-covariances 0. The segment's
    mounting states are kept, or reset to their prior when they are not finite.
    """
    o = M.NS * s
    acc = np.asarray(acc_m_s2, float)
    mag = np.asarray(mag_uT, float)
    q_old = x[o + M.IQ:o + M.IQ + 4]
    if np.all(np.isfinite(acc)) and np.linalg.norm(acc) > 0:
        q = initial_orientation(acc, mag if np.all(np.isfinite(mag)) else np.full(3, np.nan), field_world_uT)
    elif np.all(np.isfinite(q_old)) and np.linalg.norm(q_old) > 0:
        q = q_old / np.linalg.norm(q_old)
    else:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    x[o:o + M.NS] = 0.0
    x[o + M.IQ:o + M.IQ + 4] = q
    P[o:o + M.NS, :] = 0.0
    P[:, o:o + M.NS] = 0.0
    for i in range(3):
        P[o + M.IW + i, o + M.IW + i] = params.init_rate_var_rad2_s2
        P[o + M.IB + i, o + M.IB + i] = params.init_bias_var_rad2_s2
    P[o + M.IQ:o + M.IQ + 4, o + M.IQ:o + M.IQ + 4] = params.init_quat_var * (np.eye(4) - np.outer(q, q))
    # The segment's mounting states (when the state has them) keep what was learnt, unless
    # they are broken themselves: then back to the prior, uncorrelated.
    mo = M.mount_offset(x.shape[0])
    if mo >= 0:
        mi = slice(mo + M.NM * s, mo + M.NM * (s + 1))
        d = np.diagonal(P)[mi]
        if not (np.all(np.isfinite(x[mi])) and np.all(np.isfinite(d)) and np.all(d >= 0.0)):
            x[mi] = 0.0
            P[mi, :] = 0.0
            P[:, mi] = 0.0
            for k in range(mo + M.NM * s, mo + M.NM * (s + 1)):
                P[k, k] = params.mount_sigma0_rad ** 2
    # The camera-pose states likewise (shared by the segments).
    co = M.camera_pose_offset(x.shape[0])
    if co >= 0:
        ci = slice(co, co + M.NC)
        d = np.diagonal(P)[ci]
        if not (np.all(np.isfinite(x[ci])) and np.all(np.isfinite(d)) and np.all(d >= 0.0)):
            x[ci] = 0.0
            P[ci, :] = 0.0
            P[:, ci] = 0.0
            P[ci, ci] = camera_pose_prior(params)

