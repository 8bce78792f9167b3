"""A batch estimate of the written camera orientation's error from the image and the IMU
chain (docs/model.md, section 6b, "The batch estimate").

Every camera frame's detected marker centroids are reprojected through a chain of known
segment orientations (the IMU-only mode's, section 7a) with one small rotation ``c`` (camera
frame, rad) common to the whole session and one hip ``q_f`` (camera frame) per frame:

    R_world_camera = R_world_camera_written R(c)
    min_{c, q_f}  sum_f sum_m rho(e_fm),   e_fm^2 = r_fm^T W_fm r_fm,
    r_fm = u_fm - pi(q_f + R(c)^T d_fm),   d_fm = R_camera_world_written c_fm

(``c_fm`` the marker relative to the hip in the world, :func:`~legtrack.fusion.reprojection.
marker_chain_offsets_world`; ``pi``, ``W`` and the weak depth prior on ``q_f,z`` as
:func:`~legtrack.fusion.reprojection.solve_hip_reprojection`; ``rho`` Huber's, at
``huber_k``). Gauss-Newton on ``c`` with the per-frame hips eliminated (Schur complement):
``d(R(c)^T d)/dc = [d]x`` at the current ``c``, so the frame's Jacobians are ``Pi`` (hip) and
``Pi [d]x`` (rotation) and

    N = sum_f (C_f - B_f^T A_f^-1 B_f),   g = sum_f (g_c,f - B_f^T A_f^-1 g_q,f),   dc = N^-1 g.

What it sees: a rotation about the image axes (``c_x``, pitch; ``c_y``, the heading for an
upright camera) moves a marker relative to the hip in the image only through the marker's
depth relative to the hip (``w x d``: ``dx = w_y d_z``, ``dy = -w_x d_z``), the common shift
going into ``q_f``; the roll ``c_z`` turns the segments in the image and is measured well, but
is also an equal mounting error of both segments about their flexion axes. The standard
deviation is the spread of the estimates of ``blocks`` contiguous parts of the session
(``sd = std / sqrt(blocks)``; the residuals are not white, so the inverse normal matrix
alone is far too small), and never below the formal one.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..rotations import quat_from_rotvec, quat_mul, quat_to_matrix, quat_to_rotvec
from .reprojection import _camera_hip_world, _normal, _project, _solver_inputs, _weights, frame_inputs, \
    solve_hip_reprojection

__all__ = ["CameraRotationEstimate", "estimate_camera_rotation", "rotation_reprojection_fit", "corrected_pose"]

#: Fewest frames with two or more markers for an estimate (and for each block of its sd).
MIN_FRAMES = 30


@dataclass(frozen=True)
class CameraRotationEstimate:
    """The batch estimate of the written camera orientation's error.

    Attributes
    ----------
    rotvec_camera_rad : (3,) ``c`` with ``R_world_camera = R_world_camera_written R(c)``
        (camera frame: x pitch, y heading, z roll), rad.
    sd_rad : (3,) its standard deviation per component (block spread, at least the formal), rad.
    cov_formal_rad2 : (3, 3) the inverse normal matrix times the residuals' chi-square per dof, rad^2.
    frames : number of frames with two or more markers used.
    q_camera_hip_standing_m : (3,) the mean reprojection hip over ``standing_s`` in the
        written camera frame (the calibration target's stand-in), m; NaN without one.
    """

    rotvec_camera_rad: np.ndarray
    sd_rad: np.ndarray
    cov_formal_rad2: np.ndarray
    frames: int
    q_camera_hip_standing_m: np.ndarray


def _skew_rows(d):
    """``[d]x`` (..., 3, 3) with ``[d]x w = d x w``."""
    S = np.zeros(d.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -d[..., 2], d[..., 1]
    S[..., 1, 0], S[..., 1, 2] = d[..., 2], -d[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -d[..., 1], d[..., 0]
    return S


def rotation_reprojection_fit(u_norm, cov_norm, d_camera_m, var3d_m2, z0_m, var_z0_m2, iterations: int = 6,
                              huber_k: float = 3.0, c0=None, backend: str = "numba"):
    """Gauss-Newton for the common rotation ``c`` (module doc) of frames ``F`` with markers ``M``.

    Parameters
    ----------
    u_norm, cov_norm, d_camera_m, var3d_m2, z0_m, var_z0_m2 :
        As :func:`legtrack.fusion.reprojection.solve_hip_reprojection` (``d_camera_m`` in the
        written camera frame).
    iterations : Gauss-Newton steps on ``c``.
    huber_k : Huber threshold on each marker's normalised residual (inf: least squares).
    c0 : (3,) or None, the starting rotation (rad; None: 0).
    backend : the hips' solver, ``"numba"`` or ``"numpy"`` (the reference).

    Returns
    -------
    c : (3,) rad, camera frame; NaN with fewer than :data:`MIN_FRAMES` frames of two markers.
    cov : (3, 3) inverse normal matrix times chi-square per dof, rad^2.
    q : (F, 3) the frames' hips at the solution (camera frame of the corrected pose), m.
    n : frames used.
    """
    u = np.asarray(u_norm, float)
    d0 = np.asarray(d_camera_m, float)
    F, Mk = u.shape[:2]
    ok, cov, var3d, _, w0, z0s, us = _solver_inputs(u, cov_norm, d0, var3d_m2, z0_m, var_z0_m2)
    use = ok.sum(axis=1) >= 2
    n = int(use.sum())
    nan3 = np.full(3, np.nan)
    if n < MIN_FRAMES:
        return nan3, np.full((3, 3), np.nan), np.full((F, 3), np.nan), n
    okf = (ok & use[:, None]).astype(float)
    z0 = np.asarray(z0_m, float).reshape(F)
    v0 = np.asarray(var_z0_m2, float).reshape(F)
    c = np.zeros(3) if c0 is None else np.array(c0, float)
    rob = np.ones((F, Mk))
    cov_c = np.full((3, 3), np.nan)
    q = np.full((F, 3), np.nan)
    # the hips at the starting rotation, then joint steps (the hips back-substituted)
    d = np.where(ok[..., None], d0 @ quat_to_matrix(quat_from_rotvec(c)), 0.0)      # R(c)^T d0 per row
    q, _ = solve_hip_reprojection(np.where(ok[..., None], u, np.nan), cov, d, var3d, z0, v0, 3, backend=backend)
    good = use & np.all(np.isfinite(q), axis=1)
    qs = np.where(good[:, None], q, [0.0, 0.0, 1.0])
    for it in range(max(1, int(iterations))):
        d = np.where(ok[..., None], d0 @ quat_to_matrix(quat_from_rotvec(c)), 0.0)
        X = qs[:, None, :] + d
        X[..., 2] = np.where(ok, X[..., 2], 1.0)
        pred, Pi = _project(X)
        W = _weights(Pi, cov, var3d) * (okf * good[:, None])[..., None, None]
        r = np.where(ok[..., None], us - pred, 0.0)
        e2 = np.einsum("fmi,fmij,fmj->fm", r, W, r)
        if (it > 0 or c0 is not None) and np.isfinite(huber_k):
            e = np.sqrt(np.maximum(e2, 0.0))
            rob = np.where(e > huber_k, huber_k / np.maximum(e, 1e-12), 1.0)
        Wr = W * rob[..., None, None]
        Jc = Pi @ _skew_rows(d)                                          # (F, M, 2, 3)
        A, gq = _normal(Pi, Wr, r)
        A[:, 2, 2] += w0 * good
        gq[:, 2] += w0 * good * (z0s - qs[:, 2])
        PiW = np.swapaxes(Pi, -1, -2) @ Wr
        B = (PiW @ Jc).sum(axis=1)                                       # (F, 3, 3)
        C, gc = _normal(Jc, Wr, r)
        A_safe = np.where(good[:, None, None], A, np.eye(3))
        AiB = np.linalg.solve(A_safe, B)
        Aig = np.linalg.solve(A_safe, gq[..., None])[..., 0]
        gf = good[:, None, None]
        N = np.where(gf, C - np.swapaxes(B, -1, -2) @ AiB, 0.0).sum(axis=0)
        g = np.where(good[:, None], gc - (np.swapaxes(B, -1, -2) @ Aig[..., None])[..., 0], 0.0).sum(axis=0)
        try:
            dc = np.linalg.solve(N, g)
            Ni = np.linalg.inv(N)
        except np.linalg.LinAlgError:
            return nan3, np.full((3, 3), np.nan), np.full((F, 3), np.nan), n
        c = quat_to_rotvec(quat_mul(quat_from_rotvec(c), quat_from_rotvec(dc)))
        qs = qs + np.where(good[:, None], Aig - (AiB @ dc[:, None])[..., 0], 0.0)
        dof = max(1, int(2 * (ok & good[:, None]).sum()) - 3 * int(good.sum()) - 3)
        cov_c = Ni * max(1.0, float(np.sum(rob * e2 * okf)) / dof)
        if np.linalg.norm(dc) < 1e-7:
            break
    q = np.where(good[:, None], qs, np.nan)
    return c, cov_c, q, n


def estimate_camera_rotation(camera, camera_config, markers, q_world_camera, p_world_camera_m, q_world_thigh,
                             q_world_shank, time_q_s, lengths_m, centroid_sigma_px: float, chain_var_m2: float,
                             offset_var_m2: float, prior_depth_sigma_m: float = 0.1, standing_s=None,
                             blocks: int = 4, huber_k: float = 3.0,
                             backend: str = "numba") -> CameraRotationEstimate | None:
    """The batch estimate of the written camera orientation's error (module doc).

    Parameters
    ----------
    camera : legtrack.types.CameraJoints (``uv_px``; the hip joint's depth as the weak prior).
    camera_config, markers : the session's camera (intrinsics, lens) and marker placements.
    q_world_camera, p_world_camera_m : the written pose (4,), (3,) m.
    q_world_thigh, q_world_shank : (N, 4) the chain's segment orientations at ``time_q_s`` (N,).
    lengths_m : (2,) thigh, shank, m.
    centroid_sigma_px, chain_var_m2, offset_var_m2, prior_depth_sigma_m :
        As :func:`legtrack.fusion.reprojection.hip_reprojection_frames`.
    standing_s : (t0, t1) or None, the still standing window (its mean hip is reported).
    blocks : contiguous parts of the session whose estimates' spread gives the sd.
    huber_k : Huber threshold (normalised residual).
    backend : the reprojection's solver, ``"numba"`` or ``"numpy"`` (the reference).

    Returns
    -------
    CameraRotationEstimate, or None without :data:`MIN_FRAMES` frames of two markers.
    """
    q_wc = np.asarray(q_world_camera, float)
    t_f, u, cov_u, d_cam, var3d, z0, v0 = frame_inputs(camera, camera_config, markers, q_wc, p_world_camera_m,
                                                       q_world_thigh, q_world_shank, time_q_s, lengths_m,
                                                       centroid_sigma_px, chain_var_m2, offset_var_m2,
                                                       _camera_hip_world(camera, q_wc, p_world_camera_m),
                                                       prior_depth_sigma_m)
    c, cov, q, n = rotation_reprojection_fit(u, cov_u, d_cam, var3d, z0, v0, huber_k=huber_k, backend=backend)
    if n < MIN_FRAMES or not np.all(np.isfinite(c)):
        return None
    # the spread over contiguous blocks of frames that have two markers
    idx = np.flatnonzero(np.sum(np.all(np.isfinite(u), axis=-1), axis=1) >= 2)
    est = []
    for part in np.array_split(idx, max(1, int(blocks))):
        if part.shape[0] < MIN_FRAMES:
            continue
        cb, _, _, _ = rotation_reprojection_fit(u[part], cov_u[part], d_cam[part], var3d, z0[part], v0[part],
                                                iterations=3, huber_k=huber_k, c0=c, backend=backend)
        if np.all(np.isfinite(cb)):
            est.append(cb)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    if len(est) >= 2:
        sd = np.maximum(sd, np.std(np.array(est), axis=0, ddof=1) / np.sqrt(len(est)))
    else:
        sd = np.full(3, np.inf)
    q_stand = np.full(3, np.nan)
    if standing_s is not None:
        sel = (t_f >= standing_s[0]) & (t_f <= standing_s[1]) & np.all(np.isfinite(q), axis=1)
        if np.any(sel):     # the hip in the written camera frame (q is in the corrected one)
            q_stand = (q[sel] @ quat_to_matrix(quat_from_rotvec(c)).T).mean(axis=0)
    return CameraRotationEstimate(c, sd, cov, n, q_stand)


def corrected_pose(q_world_camera, p_world_camera_m, rotvec_camera_rad, pivot_camera_m=None):
    """The pose turned by ``R(rotvec_camera_rad)`` (camera frame) about a pivot.

    ``R_world_camera' = R_world_camera R(c)``; the camera's centre stays (``pivot_camera_m``
    None), or the camera turns about the point ``pivot_camera_m`` (written camera frame, m),
    which then stays where the written pose puts it: ``p' = p + (R - R') pivot``.

    Returns
    -------
    q_world_camera (4,), p_world_camera_m (3,) m.
    """
    q = np.asarray(q_world_camera, float)
    p = np.asarray(p_world_camera_m, float)
    q_new = quat_mul(q, quat_from_rotvec(np.asarray(rotvec_camera_rad, float)))
    if pivot_camera_m is None or not np.all(np.isfinite(pivot_camera_m)):
        return q_new, p.copy()
    x0 = np.asarray(pivot_camera_m, float)
    return q_new, p + (quat_to_matrix(q) - quat_to_matrix(q_new)) @ x0
