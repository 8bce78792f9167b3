"""The camera's return after a loss: the segments' orientation covariance.

Without the camera the segments' orientation rests on the IMUs alone: the gyroscope, the
accelerometer's gravity and the magnetometer's heading, which a floor disturbance bends.
Over a loss of seconds the fused orientation moves by degrees (simulated ``lab`` walking
in place, 10 s: 2.5-4 deg about the vertical, about 1 deg of tilt, against the same
session tracked without the loss) while the filter's orientation standard deviation stays
below one degree. When the markers come back, an overconfident filter splits the
returning camera's innovation between the orientation and the mounting states (which
the loss did not change, and whose small covariance then keeps the wrong share for
seconds), and the camera sees the heading only as the leg swings out of the vertical:
the hip (the thigh's acceleration turned into the world) and the ankle carry the
difference for seconds. At the first camera frame with a segment vector after at least
``camera_lost_s`` without one, each segment's quaternion covariance is therefore widened
by an isotropic rotation (world frame) of standard deviation
``camera_return_rotation_rate_rad_s`` times the length of the loss (an unknown drift rate
while the camera was away); the camera's frames then put the correction into the
orientation (docs/model.md, "The camera's return").
"""
from __future__ import annotations

import numpy as np

from .layout import EV_CAMERA, IQ, NS

__all__ = ["camera_returns", "widen_orientation"]


def camera_returns(ev_t, ev_type, ev_idx, cam_kind, min_gap_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The events where the camera comes back after a loss.

    Parameters
    ----------
    ev_t, ev_type, ev_idx : ndarray (E,)
        The scheduled events' times (s), types (``layout.EV_*``) and indices into their inputs.
    cam_kind : ndarray (F,) int
        Per camera frame, which vectors it has (0: none; :func:`legtrack.fusion.ekf.camera_measurements`).
    min_gap_s : float
        A loss is at least this long without a camera frame with a vector (s).

    Returns
    -------
    event : ndarray (K,) int
        Index of each return's first camera event with a vector (the widening precedes its update).
    gap_s : ndarray (K,)
        The loss before it: time since the previous camera frame with a vector (s). The
        first frame of a recording is no return.
    """
    ev_t = np.asarray(ev_t, float)
    ev_type = np.asarray(ev_type)
    ev_idx = np.asarray(ev_idx)
    kind = np.asarray(cam_kind)
    ce = np.flatnonzero(ev_type == EV_CAMERA)
    ce = ce[kind[ev_idx[ce]] != 0]
    if ce.shape[0] < 2:
        return np.zeros(0, np.int64), np.zeros(0)
    gap = np.diff(ev_t[ce])
    k = np.flatnonzero(gap >= min_gap_s)
    return ce[k + 1].astype(np.int64), gap[k]


def return_variances(ev_t, ev_type, ev_idx, cam_kind, params) -> dict:
    """``{event index: widening variance (rad^2 per axis)}`` of every camera return
    (:func:`camera_returns` with ``params.camera_lost_s``): ``min(rate T, max)^2`` with ``T``
    the loss, ``rate = params.camera_return_rotation_rate_rad_s`` (empty when 0) and
    ``max = params.camera_return_max_rad``."""
    rate = params.camera_return_rotation_rate_rad_s
    if not rate > 0:
        return {}
    ev, gap = camera_returns(ev_t, ev_type, ev_idx, cam_kind, params.camera_lost_s)
    return {int(e): min(rate * float(g), params.camera_return_max_rad) ** 2 for e, g in zip(ev, gap)}


def widen_orientation(x, P, nseg: int, var_rad2: float) -> None:
    """Add ``var_rad2`` (rad^2 per axis) of isotropic rotation to each segment's quaternion
    covariance, in place.

    A small rotation ``d`` (world frame) moves ``q_world_sensor`` by ``dq = 1/2 [0, d] * q``;
    the three axes' ``[0, e_k] * q`` are orthonormal and orthogonal to ``q``, so
    ``cov(dq) = var_rad2 / 4 (I - q q^T)`` (tangent to the unit sphere); the other states
    keep their covariance.

    Parameters
    ----------
    x : ndarray (n,)
        The state (segment blocks first, ``layout.NS`` entries each, quaternion at ``layout.IQ``).
    P : ndarray (n, n)
        Its covariance, widened in place.
    nseg : int
    var_rad2 : float
    """
    for s in range(nseg):
        o = s * NS + IQ
        q = np.asarray(x[o:o + 4], float)
        nq = np.linalg.norm(q)
        if not (np.isfinite(nq) and nq > 0):     # a segment being re-initialised: left as it is
            continue
        q = q / nq
        P[o:o + 4, o:o + 4] += 0.25 * var_rad2 * (np.eye(4) - np.outer(q, q))
