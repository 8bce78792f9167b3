"""The hip of each camera frame from the image and the fused chain (docs/model.md, "Hip from
the reprojection").

In fusion mode every marker's position relative to the hip joint centre is known in the
world from the fused segment orientations, the segment lengths and the marker offsets
(``session.toml``):

    c_hip   = R_seg(hip) o_hip
    c_knee  = R_thigh [-L_thigh, 0, 0] + R_seg(knee) o_knee
    c_ankle = R_thigh [-L_thigh, 0, 0] + R_shank [-L_shank, 0, 0] + R_seg(ankle) o_ankle

so in the camera frame marker ``m`` is at ``X_m = q + d_m`` with ``q = R_cw (p_hip - p_wc)``
the hip (3 unknowns) and ``d_m = R_cw c_m`` known. Its undistorted normalised image point is
``pi(X_m) = (X_m,x / X_m,z, X_m,y / X_m,z)``. Per frame ``q`` minimises

    sum_m (u_m - pi(q + d_m))^T W_m (u_m - pi(q + d_m))  +  (q_z - z_0)^2 / v_0

(``u_m`` the measured normalised centroids, ``W_m`` the inverse of their covariance; the
second term is the camera's own hip depth as a weak prior, ``sqrt(v_0)`` ~ 1 m by default, so
that one marker still gives a hip: its ray). With two or three markers the known 3D separations fix the depth: the image
separations scale with ``1 / Z``. Gauss-Newton with ``dpi/dX = [[1/Z, 0, -x/Z], [0, 1/Z, -y/Z]]``
(``x, y`` the predicted normalised point), started from the direct linear solution
(``u_m,x (q_z + d_m,z) - (q_x + d_m,x) = 0`` and its ``y`` twin, linear in ``q``);
the covariance of ``q`` is the inverse of the normal matrix at the solution.

``W_m^-1 = sigma_px^2 J_m J_m^T + s_m^2 Pi_m Pi_m^T``: the centroid noise (``J_m`` the
pixel -> normalised Jacobian of the lens) and the chain's error at the marker (isotropic
variance ``s_m^2`` in 3D: the marker offset's and ``chain_var_m2`` per segment carried,
linearised through ``Pi_m = dpi/dX``).
"""
from __future__ import annotations

import numpy as np

from ..camera.geometry import JOINTS, undistort_with_jacobian
from ..rotations import quat_rotate, quat_to_matrix
from ..types import CameraJoints
from ._hip_kernel import _solve_reprojection
from .chain import interp_quats
from .memo import reuse

__all__ = ["marker_chain_offsets_world", "solve_hip_reprojection", "hip_reprojection_frames", "frame_inputs",
           "camera_with_chain_depths", "chain_depth_variance", "marker_offsets_world",
           "own_depths_chain_offsets", "depth_outliers"]

#: Segments carried from the hip to each marker (hip, knee, ankle markers).
_SEGMENTS_CARRIED = np.array([0.0, 1.0, 2.0])


def marker_chain_offsets_world(q_world_thigh, q_world_shank, lengths_m, markers) -> np.ndarray:
    """Each marker's position relative to the hip joint centre, world frame (module doc).

    Parameters
    ----------
    q_world_thigh, q_world_shank : (F, 4) segment orientations (segment -> world).
    lengths_m : (2,) thigh and shank lengths, m.
    markers : legtrack.io.model.MarkersConfig (each placement's segment and offset, m).

    Returns
    -------
    (F, 3, 3) ``c_m`` (hip, knee, ankle markers) x (x, y, z), m.
    """
    qt = np.asarray(q_world_thigh, float)
    qs = np.asarray(q_world_shank, float)
    F = qt.shape[0]
    lt = quat_rotate(qt, np.broadcast_to([-float(lengths_m[0]), 0.0, 0.0], (F, 3)))
    ls = quat_rotate(qs, np.broadcast_to([-float(lengths_m[1]), 0.0, 0.0], (F, 3)))
    return np.stack([np.zeros((F, 3)), lt, lt + ls], axis=1) + marker_offsets_world(qt, qs, markers)


def marker_offsets_world(q_world_thigh, q_world_shank, markers) -> np.ndarray:
    """Each marker's offset from its joint, ``R_world_seg o_m``, world frame (F, 3, 3) m (hip,
    knee, ankle markers), from the segment orientations ``(F, 4)`` (segment -> world)."""
    q_of = {"thigh": np.asarray(q_world_thigh, float), "shank": np.asarray(q_world_shank, float)}
    F = q_of["thigh"].shape[0]
    out = np.empty((F, 3, 3))
    for m, name in enumerate(JOINTS):
        pl = markers.placement(name)
        out[:, m] = quat_rotate(q_of[pl.segment], np.broadcast_to(np.asarray(pl.offset_m, float), (F, 3)))
    return out


def _project(X):
    """``pi(X)`` (..., 2) and ``dpi/dX`` (..., 2, 3) of camera-frame points X (..., 3)."""
    iz = 1.0 / X[..., 2]
    x = X[..., 0] * iz
    y = X[..., 1] * iz
    Pi = np.zeros(X.shape[:-1] + (2, 3))
    Pi[..., 0, 0] = iz
    Pi[..., 0, 2] = -x * iz
    Pi[..., 1, 1] = iz
    Pi[..., 1, 2] = -y * iz
    return np.stack([x, y], axis=-1), Pi


def _weights(Pi, cov_uv, var3d):
    """``W_m`` (F, M, 2, 2): inverse of the centroid covariance plus ``var3d Pi Pi^T``."""
    C = cov_uv + var3d[..., None, None] * (Pi @ np.swapaxes(Pi, -1, -2))
    det = C[..., 0, 0] * C[..., 1, 1] - C[..., 0, 1] * C[..., 1, 0]
    W = np.empty_like(C)
    W[..., 0, 0] = C[..., 1, 1] / det
    W[..., 1, 1] = C[..., 0, 0] / det
    W[..., 0, 1] = -C[..., 0, 1] / det
    W[..., 1, 0] = -C[..., 1, 0] / det
    return W


def _normal(A, W, r):
    """``sum_m A_m^T W_m A_m`` (F, 3, 3) and ``sum_m A_m^T W_m r_m`` (F, 3) (matmuls: a
    three-operand einsum is ~10x slower here)."""
    AW = np.swapaxes(A, -1, -2) @ W                                                   # (F, M, 3, 2)
    return (AW @ A).sum(axis=1), (AW @ r[..., None])[..., 0].sum(axis=1)


def _solver_inputs(u, cov_norm, d, var3d_m2, z0_m, var_z0_m2):
    """The reprojection's inputs checked and padded: ``ok (F, M)`` (marker and chain finite),
    the covariances (identity where not ok), ``var3d (F, M)``, the depth prior's presence,
    weight and value (0 without), and ``u`` with zeros where not ok."""
    F, M = u.shape[:2]
    ok = np.all(np.isfinite(u), axis=-1) & np.all(np.isfinite(d), axis=-1)          # (F, M)
    cov = np.where(ok[..., None, None], np.asarray(cov_norm, float), np.eye(2))
    var3d = np.broadcast_to(np.asarray(var3d_m2, float), (F, M))
    z0 = np.asarray(z0_m, float).reshape(F)
    v0 = np.asarray(var_z0_m2, float).reshape(F)
    has_prior = np.isfinite(z0) & np.isfinite(v0) & (v0 > 0)
    w0 = np.where(has_prior, 1.0 / np.where(has_prior, v0, 1.0), 0.0)
    return ok, cov, var3d, has_prior, w0, np.where(has_prior, z0, 0.0), np.where(ok[..., None], u, 0.0)


def frame_inputs(camera, camera_config, markers, q_world_camera, p_world_camera_m, q_world_thigh, q_world_shank,
                 time_q_s, lengths_m, centroid_sigma_px: float, chain_var_m2: float, offset_var_m2: float,
                 prior_p_world_hip_m=None, prior_depth_sigma_m: float = 0.1):
    """The per-frame inputs of the reprojection (arguments as :func:`hip_reprojection_frames`):
    ``t_f (F,)``, the undistorted normalised centroids ``u (F, 3, 2)`` (NaN where missing),
    their covariance ``(F, 3, 2, 2)``, the markers relative to the hip in the camera frame
    ``d (F, 3, 3)`` m, ``var3d (3,)`` m^2, and the depth prior ``z0, v0 (F,)`` (NaN without)."""
    return _frame_inputs(camera, camera_config, markers, q_world_camera, p_world_camera_m, q_world_thigh,
                         q_world_shank, time_q_s, lengths_m, centroid_sigma_px, chain_var_m2, offset_var_m2,
                         prior_p_world_hip_m, prior_depth_sigma_m)[:7]


def _frame_inputs(camera, camera_config, markers, q_world_camera, p_world_camera_m, q_world_thigh, q_world_shank,
                  time_q_s, lengths_m, centroid_sigma_px, chain_var_m2, offset_var_m2, prior_p_world_hip_m,
                  prior_depth_sigma_m):
    """:func:`frame_inputs` and the chain slerped to the frame times, ``q_world_thigh,
    q_world_shank (F, 4)``."""
    t_f = np.asarray(camera.time_s, float)
    uv = np.asarray(camera.uv_px, float)
    F = t_f.shape[0]
    R_wc = quat_to_matrix(q_world_camera)
    p_wc = np.asarray(p_world_camera_m, float)
    qt = interp_quats(time_q_s, q_world_thigh, t_f)
    qs = interp_quats(time_q_s, q_world_shank, t_f)
    d_cam = marker_chain_offsets_world(qt, qs, lengths_m, markers) @ R_wc             # (F, 3, 3) camera frame
    seen = np.all(np.isfinite(uv), axis=-1)
    u = np.full((F, 3, 2), np.nan)
    J = np.zeros((F, 3, 2, 2))
    if np.any(seen):
        uvs = uv[seen]
        u[seen], J[seen] = reuse("undistorted centroids", (uvs, np.asarray(camera_config.K, float),
                                                           np.asarray(camera_config.distortion, float)),
                                 lambda: undistort_with_jacobian(uvs, camera_config))
    cov_u = float(centroid_sigma_px) ** 2 * (J @ np.swapaxes(J, -1, -2))
    var3d = float(offset_var_m2) + float(chain_var_m2) * _SEGMENTS_CARRIED
    z0 = np.full(F, np.nan)
    v0 = np.full(F, np.nan)
    if prior_p_world_hip_m is not None:
        z0 = ((np.asarray(prior_p_world_hip_m, float) - p_wc) @ R_wc)[:, 2]            # camera frame
        v0 = np.full(F, float(prior_depth_sigma_m) ** 2)
    return t_f, u, cov_u, d_cam, var3d, z0, v0, qt, qs


def solve_hip_reprojection(u_norm, cov_norm, d_camera_m, var3d_m2, z0_m, var_z0_m2, iterations: int = 5,
                           backend: str = "numba"):
    """Per-frame least-squares hip ``q`` (camera frame) from the markers' reprojection (module doc).

    Parameters
    ----------
    u_norm : (F, M, 2) measured undistorted normalised centroids; NaN rows = marker missing.
    cov_norm : (F, M, 2, 2) their covariance (normalised units^2).
    d_camera_m : (F, M, 3) each marker relative to the hip, camera frame, m.
    var3d_m2 : (M,) or (F, M) isotropic 3D variance of each ``d_m`` (chain and offset), m^2.
    z0_m, var_z0_m2 : (F,) the depth prior ``q_z`` (m) and its variance (m^2); NaN or inf
        variance = no prior.
    iterations : Gauss-Newton iterations after the linear start.
    backend : ``"numba"`` (``legtrack.fusion._hip_kernel._solve_reprojection``, frame by
        frame) or ``"numpy"`` (all frames at once, the reference); equal to round-off.

    Returns
    -------
    q_camera_hip_m : (F, 3); NaN where the frame has fewer than 3 equations (no marker, or
        one marker without a prior) or the solution is behind the camera.
    cov_camera_hip_m2 : (F, 3, 3) inverse normal matrix at the solution; NaN likewise.
    """
    u = np.asarray(u_norm, float)
    d = np.asarray(d_camera_m, float)
    F, M = u.shape[:2]
    ok, cov, var3d, has_prior, w0, z0, us = _solver_inputs(u, cov_norm, d, var3d_m2, z0_m, var_z0_m2)
    ds = np.where(ok[..., None], d, 0.0)
    n_eq = 2 * ok.sum(axis=1) + has_prior
    solvable = n_eq >= 3
    if backend == "numba":
        q_out = np.full((F, 3), np.nan)
        c_out = np.full((F, 3, 3), np.nan)
        _solve_reprojection(np.ascontiguousarray(us), np.ascontiguousarray(ds), np.ascontiguousarray(ok),
                            np.ascontiguousarray(cov), np.ascontiguousarray(var3d), has_prior, w0, z0, solvable,
                            max(1, int(iterations)), q_out, c_out)
        return q_out, c_out
    if backend != "numpy":
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    okf = ok.astype(float)
    # Direct linear start: rows [-1, 0, u_x] q = d_x - u_x d_z, [0, -1, u_y] q = d_y - u_y d_z
    # (scaled by an approximate 1 / Z from the prior), plus the prior on q_z.
    A = np.zeros((F, M, 2, 3))
    A[..., 0, 0] = -1.0
    A[..., 1, 1] = -1.0
    A[..., 0, 2] = us[..., 0]
    A[..., 1, 2] = us[..., 1]
    b = np.stack([ds[..., 0] - us[..., 0] * ds[..., 2], ds[..., 1] - us[..., 1] * ds[..., 2]], axis=-1)
    zs = np.where(has_prior, z0, 3.0)[:, None, None]
    Wl = _weights(np.zeros((F, M, 2, 3)), cov, np.zeros((F, M))) / zs[..., None] ** 2 * okf[..., None, None]
    N, g = _normal(A, Wl, b)
    N[:, 2, 2] += w0
    g[:, 2] += w0 * z0
    N_safe = np.where(solvable[:, None, None], N, np.eye(3))
    q = np.linalg.solve(N_safe, g[..., None])[..., 0]
    for _ in range(max(1, int(iterations))):
        X = q[:, None, :] + ds
        X[..., 2] = np.where(ok, X[..., 2], 1.0)
        pred, Pi = _project(X)
        W = _weights(Pi, cov, var3d) * okf[..., None, None]
        r = np.where(ok[..., None], us - pred, 0.0)
        N, g = _normal(Pi, W, r)
        N[:, 2, 2] += w0
        g[:, 2] += w0 * (z0 - q[:, 2])
        N_safe = np.where(solvable[:, None, None], N, np.eye(3))
        q = q + np.linalg.solve(N_safe, g[..., None])[..., 0]
    X = q[:, None, :] + ds
    X[..., 2] = np.where(ok, X[..., 2], 1.0)
    _, Pi = _project(X)
    W = _weights(Pi, cov, var3d) * okf[..., None, None]
    N, _ = _normal(Pi, W, np.zeros((F, M, 2)))
    N[:, 2, 2] += w0
    good = solvable & np.all(np.isfinite(q), axis=1) & np.all((X[..., 2] > 0) | ~ok, axis=1)
    good &= np.linalg.det(np.where(good[:, None, None], N, np.eye(3))) > 0
    q_out = np.full((F, 3), np.nan)
    c_out = np.full((F, 3, 3), np.nan)
    q_out[good] = q[good]
    c_out[good] = np.linalg.inv(N[good])
    return q_out, c_out


def hip_reprojection_frames(camera, camera_config, markers, q_world_camera, p_world_camera_m, q_world_thigh,
                            q_world_shank, time_q_s, lengths_m, centroid_sigma_px: float, chain_var_m2: float,
                            offset_var_m2: float, prior_p_world_hip_m=None,
                            prior_depth_sigma_m: float = 0.1, iterations: int = 5, depth_gate: float = np.inf,
                            backend: str = "numba"):
    """The hip joint centre of every camera frame from the markers' reprojection (module doc).

    Parameters
    ----------
    camera : legtrack.types.CameraJoints (``uv_px``: the measured centroids).
    camera_config : legtrack.io.model.CameraConfig (intrinsics and lens distortion).
    markers : legtrack.io.model.MarkersConfig.
    q_world_camera, p_world_camera_m : the camera pose (4,), (3,) m.
    q_world_thigh, q_world_shank : (N, 4) fused segment orientations at ``time_q_s`` (N,),
        slerped to the frame times.
    lengths_m : (2,) thigh, shank, m.
    centroid_sigma_px : 1 sigma of a centroid, pixels.
    chain_var_m2 : 3D variance added per segment carried from the hip to a marker, m^2.
    offset_var_m2 : 3D variance of each marker's offset (placement, skin), m^2.
    prior_p_world_hip_m : (F, 3) the camera's own hip per frame (world), whose camera-frame
        depth is the weak prior; None = no prior (frames with one marker then have no hip).
    prior_depth_sigma_m : float
        1 sigma of that depth, m (not the camera's own covariance: the area depths share a
        bias of several cm at range that their covariance does not know).
    iterations : Gauss-Newton iterations.
    depth_gate : float
        A frame's hip whose camera depth ``q_z`` differs from the prior's ``z_0`` by more than
        this fraction of ``z_0`` (``|q_z - z_0| > depth_gate z_0``) is NaN: two markers with
        the labels of another pair (the knee's centroid called the ankle's) make the chain's
        known separation that of the wrong pair, which scales the depth by ~2 or ~0.5, far
        beyond the area depth's own error (docs/model.md, section 7c). inf (default) or no
        prior: no gate.
    backend : ``"numba"`` or ``"numpy"`` (the reference), as :func:`solve_hip_reprojection`.

    Returns
    -------
    time_s : (F,) frame times.
    p_world_hip_m : (F, 3) world (NED), m; NaN where the frame has no solution or fails the
        depth gate.
    cov_world_hip_m2 : (F, 3, 3) m^2; NaN likewise.
    """
    t_f, u, cov_u, d_cam, var3d, z0, v0 = frame_inputs(camera, camera_config, markers, q_world_camera,
                                                       p_world_camera_m, q_world_thigh, q_world_shank, time_q_s,
                                                       lengths_m, centroid_sigma_px, chain_var_m2, offset_var_m2,
                                                       prior_p_world_hip_m, prior_depth_sigma_m)
    R_wc = quat_to_matrix(q_world_camera)
    p_wc = np.asarray(p_world_camera_m, float)
    q, c = solve_hip_reprojection(u, cov_u, d_cam, var3d, z0, v0, iterations, backend=backend)
    bad = depth_outliers(q[:, 2], z0, depth_gate)
    q[bad] = np.nan
    c[bad] = np.nan
    return t_f, q @ R_wc.T + p_wc, R_wc @ c @ R_wc.T


def depth_outliers(z_m, z0_m, depth_gate: float) -> np.ndarray:
    """``(F,)`` bool: the frames whose reprojection depth ``z_m (F,)`` differs from the prior's
    ``z0_m (F,)`` (camera frame, m) by more than ``depth_gate`` times ``|z0|``
    (:func:`hip_reprojection_frames`); a NaN depth or prior, or an infinite gate, is not one."""
    z = np.asarray(z_m, float)
    z0 = np.asarray(z0_m, float)
    with np.errstate(invalid="ignore"):
        return np.abs(z - z0) > float(depth_gate) * np.abs(z0)


def camera_with_chain_depths(camera, camera_config, markers, q_world_camera, p_world_camera_m, q_world_thigh,
                             q_world_shank, time_q_s, lengths_m, centroid_sigma_px: float, chain_var_m2: float,
                             offset_var_m2: float, prior_depth_sigma_m: float = 0.1, how: str = "markers",
                             depth_var_m2: float = 0.0, joint_offsets_from_chain: bool = False,
                             depth_gate: float = np.inf, backend: str = "numba"):
    """The camera's joints with each marker's depth replaced by the depth the reprojection
    through a chain gives it (docs/model.md, "Camera depths from the chain").

    Per frame the reprojection hip (:func:`hip_reprojection_frames`, the camera's hip depth
    as its prior) places every marker at ``q + d_m``; each detected marker, and its joint,
    moves along its own ray to that depth (``p += (Z_m' - Z_m) p_marker / Z_m``), so its
    image point, hence the camera's image-plane information, is unchanged, and the scale of
    the camera's segment vectors (``Z`` times their image separation) becomes that of the
    known 3D chain. The covariances are kept (the depths stay loosely weighted).

    With ``joint_offsets_from_chain`` each joint is its moved marker minus the marker's
    offset turned by the chain's segment orientation, ``p_j = p_m - R_cw R_world_seg o_m``,
    instead of the camera's own removal (which takes the segment's lateral axis from the
    image: off by the camera's yaw from the side view, a 7 cm offset by 7 cm times its sine).

    Parameters
    ----------
    As :func:`hip_reprojection_frames`; the chain is typically the IMU-only orientations.
    how : ``"markers"`` (each marker to its own depth) or ``"scale"`` (one factor per frame).
    depth_var_m2 : float or (F, 3)
        Variance added to each joint along its ray (and to the joint-depth covariance), m^2.
    depth_gate : float
        As :func:`hip_reprojection_frames`. A frame failing it is dropped: its joints,
        markers and centroids are NaN (its labels do not fit the chain, so none of its
        joints can be trusted).
    backend : ``"numba"`` or ``"numpy"`` (the reference), as :func:`solve_hip_reprojection`.

    Returns
    -------
    legtrack.types.CameraJoints (a copy; frames without a reprojection hip keep the camera's
    depths, but with ``joint_offsets_from_chain`` their joints take the chain's offsets too;
    frames failing the depth gate are NaN).
    """
    # the reprojection hip (hip_reprojection_frames, the camera's hip depth as its prior), camera frame
    *inputs, qt, qs = _frame_inputs(camera, camera_config, markers, q_world_camera, p_world_camera_m, q_world_thigh,
                                    q_world_shank, time_q_s, lengths_m, centroid_sigma_px, chain_var_m2,
                                    offset_var_m2, _camera_hip_world(camera, q_world_camera, p_world_camera_m),
                                    prior_depth_sigma_m)
    R_wc = quat_to_matrix(q_world_camera)
    d_cam = inputs[3]
    q, _ = solve_hip_reprojection(*inputs[1:], backend=backend)                         # (F, 3) camera frame
    z_new = q[:, None, 2] + d_cam[..., 2]                                                 # (F, 3)
    pm = np.array(camera.p_camera_markers_m, float)
    pj = np.array(camera.p_camera_joints_m, float)
    drop = depth_outliers(q[:, 2], _gate_reference_depth(inputs[5], pm, pj, d_cam), depth_gate)
    z_old = pm[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        move = (z_new - z_old) / z_old
        use = np.isfinite(move) & (z_new > 0) & np.all(np.isfinite(pm), axis=-1) & np.all(np.isfinite(pj), axis=-1)
    move = np.where(use, move, 0.0)
    if how == "scale":     # one factor per frame: the least-squares fit of z_new = k z_old
        zo = np.where(use, z_old, 0.0)
        num = np.sum(zo * np.where(use, z_new, 0.0), axis=1)
        den = np.sum(zo * zo, axis=1)
        k = np.where(den > 0, num / np.where(den > 0, den, 1.0), 1.0)
        move = np.where(np.all(np.isfinite(pm), axis=-1) & np.all(np.isfinite(pj), axis=-1), k[:, None] - 1.0, 0.0)
    elif how != "markers":
        raise ValueError(f"how must be 'scale' or 'markers', got {how!r}")
    shift = move[..., None] * np.where(np.isfinite(pm), pm, 0.0)
    pj_new = pj + shift
    if joint_offsets_from_chain:
        off = marker_offsets_world(qt, qs, markers) @ R_wc           # R_cw R_world_seg o, camera frame
        seen = np.all(np.isfinite(pm), axis=-1) & np.all(np.isfinite(pj), axis=-1)
        pj_new = np.where(seen[..., None], pm + shift - off, pj_new)
    cov = np.array(camera.cov_camera_joints_m2, float)
    cov_z = None if camera.cov_depth_m2 is None else np.array(camera.cov_depth_m2, float)
    dv = np.broadcast_to(np.asarray(depth_var_m2, float), pj.shape[:2])                 # (F, 3)
    if np.any(dv > 0):          # each joint's depth error, along its ray (a = p / Z), independent
        pn = pj_new
        with np.errstate(invalid="ignore", divide="ignore"):
            a = pn / pn[..., 2:3]
        cov = cov + dv[..., None, None] * a[..., :, None] * a[..., None, :]
        if cov_z is not None:
            cov_z = cov_z + dv[:, :, None] * np.eye(3)
    return _without_frames(camera.time_s, pj_new, pm + shift, cov, camera.uv_px, cov_z, drop)


def _without_frames(time_s, p_joints, p_markers, cov, uv_px, cov_depth, drop) -> CameraJoints:
    """:class:`CameraJoints` of these arrays (copies) with the frames ``drop (F,)`` NaN (the
    depth gate's: none of their joints can be trusted)."""
    arrs = [np.array(a, float) for a in (p_joints, p_markers, cov, uv_px)]
    cz = None if cov_depth is None else np.array(cov_depth, float)
    for a in arrs + ([] if cz is None else [cz]):
        a[drop] = np.nan
    return CameraJoints(time_s, *arrs, cz)


def chain_depth_variance(time_s, q_world_camera, time_q_s, q_world_thigh, q_world_shank, lengths_m, sd_mount_rad,
                         sd_pose_rad) -> np.ndarray:
    """Variance of each joint's depth relative to the hip's, as the chain places it, from
    the standard deviations of the mounting and camera-pose estimates (docs/model.md,
    section 7a, "Weights of the chain depths").

    A mounting error ``(t_y, t_z)`` of segment ``s`` moves its vector ``-L_s R_s u`` by
    ``L_s (t_y R_s e_z - t_z R_s e_y)``; a camera-pose error ``delta`` (world) moves a
    vector ``c`` relative to the hip, in the camera frame, by ``R_cw [c]x delta``. Their
    camera-z components, squared and weighted by the variances (independent), summed over
    the segments carried (hip 0, knee thigh, ankle thigh and shank).

    Parameters
    ----------
    time_s : (F,) frame times, s.
    q_world_camera : (4,) the camera orientation used to place the depths.
    time_q_s, q_world_thigh, q_world_shank : (N,), (N, 4) the chain (segment -> world).
    lengths_m : (2,) thigh, shank, m.
    sd_mount_rad : (2, 2) per segment the sd of ``(t_y, t_z)``, rad.
    sd_pose_rad : (3,) the sd of ``delta`` (north, east, down), rad.

    Returns
    -------
    (F, 3) variance of the hip, knee and ankle depths, m^2 (the hip's 0).
    """
    t_f = np.asarray(time_s, float)
    F = t_f.shape[0]
    R_cw = quat_to_matrix(q_world_camera).T
    sd_m = np.asarray(sd_mount_rad, float).reshape(2, 2)
    sd_p = np.asarray(sd_pose_rad, float).reshape(3)
    var = np.zeros((F, 3))
    c = np.zeros((F, 3))
    for s, q in enumerate((q_world_thigh, q_world_shank)):
        R = quat_to_matrix(interp_quats(time_q_s, q, t_f))                              # (F, 3, 3)
        RcR = R_cw @ R                                                                   # segment -> camera
        L = float(lengths_m[s])
        v_s = L ** 2 * (sd_m[s, 0] ** 2 * RcR[:, 2, 2] ** 2 + sd_m[s, 1] ** 2 * RcR[:, 2, 1] ** 2)
        c = c - L * R[:, :, 0]                                                           # the next joint, world
        var[:, s + 1:] += v_s[:, None]
        # camera pose: z row of R_cw [c]x, i.e. (c x R_cw[2])
        dz = np.cross(c, R_cw[2])
        var[:, s + 1] += dz ** 2 @ sd_p ** 2
    return var


def _gate_reference_depth(z0_m, p_camera_markers_m, p_camera_joints_m, d_camera_m):
    """``(F,)`` the camera's own hip depth the depth gate compares with (camera frame, m): the
    prior's ``z0_m`` where the camera has its hip joint; where it has not (the prior then is
    another joint's depth, off the hip by the segment's extent along the optical axis), the hip
    depth the camera's first seen knee or ankle marker implies through the chain,
    ``Z_m - d_m,z`` (``d_camera_m (F, 3, 3)``: each marker relative to the hip)."""
    z = np.array(z0_m, float)
    no_hip = ~np.all(np.isfinite(p_camera_joints_m[:, 0]), axis=1)
    implied = p_camera_markers_m[..., 2] - d_camera_m[..., 2]                            # (F, 3)
    for j in (2, 1):       # the knee's wins where both are seen
        ok = no_hip & np.isfinite(implied[:, j])
        z[ok] = implied[ok, j]
    return z


def _camera_hip_world(camera, q_world_camera, p_world_camera_m):
    """The camera's hip per frame (world): its hip joint, else the first joint it has, (F, 3)."""
    P = np.asarray(camera.p_camera_joints_m, float)
    hip = P[:, 0].copy()
    for j in (1, 2):
        miss = ~np.all(np.isfinite(hip), axis=1)
        hip[miss] = P[miss, j]
    return hip @ quat_to_matrix(q_world_camera).T + np.asarray(p_world_camera_m, float)


def own_depths_chain_offsets(own, placed):
    """The camera's own frames ``own`` (its depths) with each joint its marker minus the
    marker's offset of ``placed`` (:func:`camera_with_chain_depths` with
    ``joint_offsets_from_chain``: the offsets turned by the chain), where both have the marker
    and the joint; a frame ``placed`` dropped (all its centroids NaN where ``own`` has one:
    the depth gate) is NaN; elsewhere ``own`` as it is."""
    pm, pj = np.asarray(own.p_camera_markers_m, float), np.asarray(own.p_camera_joints_m, float)
    off = np.asarray(placed.p_camera_markers_m, float) - np.asarray(placed.p_camera_joints_m, float)
    ok = np.all(np.isfinite(pm), axis=-1) & np.all(np.isfinite(pj), axis=-1) & np.all(np.isfinite(off), axis=-1)
    pj_out = np.where(ok[..., None], pm - off, pj)
    uv_own = np.asarray(own.uv_px, float)
    dropped = np.any(np.isfinite(uv_own), axis=(1, 2)) & ~np.any(np.isfinite(np.asarray(placed.uv_px, float)),
                                                                  axis=(1, 2))
    if not np.any(dropped):
        return CameraJoints(own.time_s, pj_out, pm, own.cov_camera_joints_m2, own.uv_px, own.cov_depth_m2)
    return _without_frames(own.time_s, pj_out, pm, own.cov_camera_joints_m2, uv_own, own.cov_depth_m2, dropped)
