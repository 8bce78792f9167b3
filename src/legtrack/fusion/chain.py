"""Joint positions from the hip, the segment orientations and the lengths (paper section 2).

``knee = hip + R_world_thigh [-L_thigh, 0, 0]``, ``ankle = knee + R_world_shank [-L_shank, 0, 0]``
(segment x axis from the distal to the proximal joint, the paper's eq. 19). The hip comes
from the camera (interpolated to the IMU times) or, in the paper's IMU-only mode, from
the optical reference mapped to the world frame. The fused result's joints
(:func:`legtrack.fusion.run_fusion`) and the IMU-only mode's are computed here: the chain
is part of the estimate, so it sits in the fusion package, below kinematics.
"""
from __future__ import annotations

import numpy as np

from ..rotations import quat_conj, quat_mul, quat_rotate, quat_slerp, quat_to_matrix
from ._hip_kernel import _gls_hips, _interp_rows, _refine_deltas, _slerp_rows

__all__ = ["joint_positions", "interp_points", "interp_quats", "hip_from_reference", "hip_from_camera",
           "hip_camera_frames", "q_world_segment_from_sensor", "refine_joints_with_camera"]


def joint_positions(p_world_hip_m, q_world_thigh, q_world_shank, thigh_length_m: float,
                    shank_length_m: float) -> np.ndarray:
    """Hip, knee and ankle in the world frame.

    Parameters
    ----------
    p_world_hip_m : (N, 3) hip joint centre, world (NED), m (NaN allowed).
    q_world_thigh, q_world_shank : (N, 4) segment orientations (segment -> world).
    thigh_length_m, shank_length_m : float

    Returns
    -------
    (N, 3, 3) joints (hip, knee, ankle) x axes, m.
    """
    hip = np.asarray(p_world_hip_m, float)
    knee = hip + _rotate_x(q_world_thigh, -float(thigh_length_m))
    ankle = knee + _rotate_x(q_world_shank, -float(shank_length_m))
    return np.stack([hip, knee, ankle], axis=1)


def _rotate_x(q, a):
    """``quat_rotate(q, [a, 0, 0])`` per row, its formula ``v + w t + u x t`` (``t = 2 u x v``)
    written out for ``v`` along x: ``[a - 2a (y^2 + z^2), 2a (w z + x y), 2a (x z - w y)]``."""
    q = np.asarray(q, float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3,))
    a2 = 2.0 * a
    out[..., 0] = a - a2 * (y * y + z * z)
    out[..., 1] = a2 * (w * z + x * y)
    out[..., 2] = a2 * (x * z - w * y)
    return out


def interp_points(t_src, p_src, t_dst, max_gap_s: float, backend: str = "numba") -> np.ndarray:
    """Linear interpolation of ``(F, 3)`` points to ``t_dst``; NaN outside the source span
    (beyond half ``max_gap_s``) and across gaps (missing samples) longer than ``max_gap_s``.

    ``backend``: ``"numba"`` (``legtrack.fusion._hip_kernel._interp_rows``, one pass) or
    ``"numpy"`` (``np.interp`` per column and the gap test below; tested to agree)."""
    t_src = np.asarray(t_src, float)
    p_src = np.asarray(p_src, float)
    t_dst = np.asarray(t_dst, float)
    out = np.full((t_dst.shape[0], 3), np.nan)
    fin = np.isfinite(p_src)
    ok = fin[:, 0] & fin[:, 1] & fin[:, 2]
    if not ok.any():
        return out
    ts, ps = (t_src, p_src) if ok.all() else (t_src[ok], p_src[ok])
    if ts.shape[0] == 1:
        near = np.abs(t_dst - ts[0]) <= 0.5 * max_gap_s
        out[near] = ps[0]
        return out
    if backend == "numba":
        _interp_rows(np.ascontiguousarray(ts), np.ascontiguousarray(ps), np.ascontiguousarray(t_dst),
                     float(max_gap_s), out)
        return out
    if backend != "numpy":
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    for k in range(3):
        out[:, k] = np.interp(t_dst, ts, ps[:, k])
    j = np.searchsorted(ts, t_dst)
    lo = np.clip(j - 1, 0, ts.shape[0] - 1)
    hi = np.clip(j, 0, ts.shape[0] - 1)
    gap = ts[hi] - ts[lo]
    bad = (gap > max_gap_s) | (t_dst < ts[0] - 0.5 * max_gap_s) | (t_dst > ts[-1] + 0.5 * max_gap_s)
    out[bad] = np.nan
    return out


def interp_quats(t_src, q_src, t_dst, backend: str = "numba") -> np.ndarray:
    """Slerp of ``(N, 4)`` orientations to ``t_dst`` (held constant outside the span).

    ``backend``: ``"numba"`` (row-wise kernel ``legtrack.fusion._hip_kernel._slerp_rows``)
    or ``"numpy"`` (:func:`legtrack.rotations.quat_slerp`; tested to agree)."""
    t_src = np.asarray(t_src, float)
    t_dst = np.asarray(t_dst, float)
    j = np.clip(np.searchsorted(t_src, t_dst), 1, t_src.shape[0] - 1)
    t0, t1 = t_src[j - 1], t_src[j]
    u = np.clip((t_dst - t0) / np.where(t1 > t0, t1 - t0, 1.0), 0.0, 1.0)
    if backend == "numba":
        q = np.asarray(q_src, float)
        out = np.empty((t_dst.shape[0], 4))
        if _slerp_rows(np.ascontiguousarray(q[j - 1]), np.ascontiguousarray(q[j]), np.ascontiguousarray(u), out):
            return out
        # a zero quaternion: the reference raises its error
    elif backend != "numpy":
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    return quat_slerp(q_src[j - 1], q_src[j], u)


def hip_from_reference(reference, reference_config, time_s, max_gap_s: float = 0.1) -> np.ndarray:
    """The reference hip mapped to the world (``q_world_reference``, ``p_world_reference_m``)
    and interpolated to ``time_s``: ``(N, 3)`` m, NaN where the reference has no hip."""
    p = reference.to_world(reference_config)[:, 0, :]
    return interp_points(reference.time_s, p, time_s, max_gap_s)


def hip_camera_frames(camera, q_world_camera, p_world_camera_m, q_world_thigh=None, q_world_shank=None,
                      time_q_s=None, lengths_m=None, orientation_var_m2: float = 1e-4, backend: str = "numba"):
    """The hip joint centre of every camera frame, in the world, with its covariance.

    Without orientations: the camera's hip. With the segment orientations
    (``q_world_thigh``, ``q_world_shank`` at ``time_q_s``, slerped to the frame times) and
    ``lengths_m`` (thigh, shank), each frame's hip is the generalised-least-squares
    combination of the three markers carried back to the hip along the chain:
    ``p_hip``, ``p_knee - R_c_w R_w_t l_t``, ``p_ankle - R_c_w (R_w_t l_t + R_w_s l_s)``
    (``l = [-L, 0, 0]``), weighted by the camera covariances (plus ``orientation_var_m2``
    per segment carried, m^2). The camera depth is the noisy axis; three estimates of it
    average down (docs/model.md, "Hip").

    ``backend``: ``"numba"`` (the per-frame combination in the private kernel
    ``legtrack.fusion._hip_kernel._gls_hips``) or ``"numpy"`` (the batched reference below;
    tested to agree).

    Returns
    -------
    time_s : (F,) frame times.
    p_world_hip_m : (F, 3) world (NED), m; NaN where the frame has no usable marker.
    cov_world_hip_m2 : (F, 3, 3) covariance, world frame, m^2 (NaN likewise; identity
        times NaN when the camera gave no covariance).
    """
    t_f = np.asarray(camera.time_s, float)
    P = np.asarray(camera.p_camera_joints_m, float)
    C = np.asarray(camera.cov_camera_joints_m2, float)
    R_wc = quat_to_matrix(q_world_camera)
    p_wc = np.asarray(p_world_camera_m, float)
    F = t_f.shape[0]
    if q_world_thigh is None or lengths_m is None:
        est = P[:, :1]
        cov = C[:, :1]
    else:
        qt = interp_quats(time_q_s, q_world_thigh, t_f)
        qs = interp_quats(time_q_s, q_world_shank, t_f)
        ex = np.array([-1.0, 0.0, 0.0])
        lt = quat_rotate(qt, np.broadcast_to(ex * lengths_m[0], (F, 3))) @ R_wc  # camera frame
        ls = quat_rotate(qs, np.broadcast_to(ex * lengths_m[1], (F, 3))) @ R_wc
        est = np.stack([P[:, 0], P[:, 1] - lt, P[:, 2] - lt - ls], axis=1)  # (F, 3, 3)
        cov = C.copy()
        cov[:, 1] += orientation_var_m2 * np.eye(3)
        cov[:, 2] += 2.0 * orientation_var_m2 * np.eye(3)
    if backend == "numba":
        hip_w = np.empty((F, 3))
        cov_w = np.empty((F, 3, 3))
        _gls_hips(np.ascontiguousarray(est, float), np.ascontiguousarray(cov, float), np.ascontiguousarray(R_wc, float),
                  np.ascontiguousarray(p_wc, float), hip_w, cov_w)
        return t_f, hip_w, cov_w
    if backend != "numpy":
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    # Batched GLS: W_j = C_j^-1 for the usable estimates (0 otherwise).
    use = np.all(np.isfinite(est), axis=2) & np.all(np.isfinite(cov.reshape(F, -1, 9)), axis=2)   # (F, J)
    cov_safe = np.where(use[..., None, None], cov, np.eye(3))
    W = np.linalg.inv(cov_safe) * use[..., None, None]
    A = W.sum(axis=1)
    b = np.einsum("fjab,fjb->fa", W, np.where(use[..., None], est, 0.0))
    any_use = use.any(axis=1)
    hip_c = np.full((F, 3), np.nan)
    cov_c = np.full((F, 3, 3), np.nan)
    if np.any(any_use):
        cov_c[any_use] = np.linalg.inv(A[any_use])
        hip_c[any_use] = np.einsum("fab,fb->fa", cov_c[any_use], b[any_use])
    fallback = ~any_use & np.all(np.isfinite(est[:, 0]), axis=1)
    hip_c[fallback] = est[fallback, 0]
    hip_w = hip_c @ R_wc.T + p_wc
    cov_w = R_wc @ cov_c @ R_wc.T
    return t_f, hip_w, cov_w


def hip_from_camera(camera, q_world_camera, p_world_camera_m, time_s, q_world_thigh=None, q_world_shank=None,
                    time_q_s=None, lengths_m=None, orientation_var_m2: float = 1e-4,
                    max_gap_s: float | None = None) -> np.ndarray:
    """The camera's hip (:func:`hip_camera_frames`) interpolated linearly to ``time_s``.

    Returns
    -------
    (N, 3) world (NED), m; NaN where no frame is within ``max_gap_s`` (default 2.5 frame
    periods).
    """
    t_f, hip_w, _ = hip_camera_frames(camera, q_world_camera, p_world_camera_m, q_world_thigh, q_world_shank,
                                      time_q_s, lengths_m, orientation_var_m2)
    if max_gap_s is None:
        max_gap_s = 2.5 * (np.median(np.diff(t_f)) if t_f.shape[0] > 1 else 1.0)
    return interp_points(t_f, hip_w, time_s, max_gap_s)


def refine_joints_with_camera(time_s, p_world_joints_m, camera, q_world_camera, p_world_camera_m,
                              chain_var_m2: float, camera_floor_m2: float = 0.0, max_gap_s: float | None = None,
                              joints=(1, 2), backend: str = "numba") -> np.ndarray:
    """Joint-level refinement: combine the chain's knee/ankle with the camera's, per axis of trust.

    At every camera frame each refined joint is the minimum-variance combination of the
    chain prediction (``p_world_joints_m`` interpolated to the frame, covariance
    ``chain_var_m2 I``) and the camera joint (covariance from the camera, rotated to the
    world, ``+ camera_floor_m2 I``): the camera wins across the image, the chain in depth.
    The correction (refined minus chain) is interpolated linearly to ``time_s`` and added;
    no correction farther than ``max_gap_s`` (default 2.5 frame periods) from a frame.
    This re-uses camera data already in the filter (measurement 3), so it is a heuristic
    (docs/model.md, "Joint refinement").

    ``backend``: ``"numba"`` (the per-frame correction in the private kernel
    ``legtrack.fusion._hip_kernel._refine_deltas``) or ``"numpy"`` (the batched reference
    below; tested to agree).

    Returns
    -------
    (N, 3, 3) refined joints (the hip and other joints untouched).
    """
    t = np.asarray(time_s, float)
    P = np.array(p_world_joints_m, float)
    t_f = np.asarray(camera.time_s, float)
    if max_gap_s is None:
        max_gap_s = 2.5 * (np.median(np.diff(t_f)) if t_f.shape[0] > 1 else 1.0)
    R_wc = quat_to_matrix(q_world_camera)
    p_wc = np.asarray(p_world_camera_m, float)
    if backend not in ("numba", "numpy"):
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    out = P.copy()
    for j in joints:
        chain_f = interp_points(t, P[:, j], t_f, max_gap_s)                     # (F, 3)
        if backend == "numba":
            delta = np.empty((t_f.shape[0], 3))
            _refine_deltas(chain_f, np.ascontiguousarray(np.asarray(camera.p_camera_joints_m, float)[:, j]),
                           np.ascontiguousarray(np.asarray(camera.cov_camera_joints_m2, float)[:, j]),
                           np.ascontiguousarray(R_wc, float), np.ascontiguousarray(p_wc, float),
                           float(chain_var_m2), float(camera_floor_m2), delta)
            d_t = interp_points(t_f, delta, t, max_gap_s)
            fin = np.isfinite(d_t)
            d_t[~(fin[:, 0] & fin[:, 1] & fin[:, 2])] = 0.0
            out[:, j] = P[:, j] + d_t
            continue
        z = np.asarray(camera.p_camera_joints_m, float)[:, j] @ R_wc.T + p_wc
        C = R_wc @ np.asarray(camera.cov_camera_joints_m2, float)[:, j] @ R_wc.T + camera_floor_m2 * np.eye(3)
        ok = np.all(np.isfinite(chain_f), axis=1) & np.all(np.isfinite(z), axis=1) & \
            np.all(np.isfinite(C.reshape(-1, 9)), axis=1)
        delta = np.full((t_f.shape[0], 3), np.nan)
        if np.any(ok):
            Sg = chain_var_m2 * np.eye(3)
            K = Sg @ np.linalg.inv(Sg + C[ok])                                    # (n, 3, 3)
            delta[ok] = np.einsum("fab,fb->fa", K, z[ok] - chain_f[ok])
        d_t = interp_points(t_f, delta, t, max_gap_s)
        d_t[~np.all(np.isfinite(d_t), axis=1)] = 0.0
        out[:, j] = P[:, j] + d_t
    return out


def q_world_segment_from_sensor(q_world_sensor, q_segment_sensor) -> np.ndarray:
    """``q_world_segment = q_world_sensor * conj(q_segment_sensor)``."""
    return quat_mul(q_world_sensor, quat_conj(q_segment_sensor))
