"""Camera geometry: undistortion, pixel-area scale, segment frames from the camera alone,
marker-to-joint offsets, camera-to-world.

Camera frame: OpenCV (x right, y down, z forward). Normalised image coordinates are
``(x', y') = (X / Z, Y / Z)`` after removing lens distortion; a ray is ``r = (x', y', 1)``
and a point at depth ``Z`` on it is ``Z * r``.
"""
from __future__ import annotations

import math

import cv2
import numpy as np
from numba import njit

from .._jit import inner
from ..io.model import CameraConfig, MarkersConfig, Subject
from ..rotations import quat_to_matrix

JOINTS = ("hip", "knee", "ankle")


def intrinsics(cam: CameraConfig) -> tuple:
    """``(K (3, 3), distortion (k,))`` of the camera as OpenCV takes them (float64), to build
    once and pass to :func:`undistort_normalized` / :func:`undistort_with_jacobian` per frame."""
    return cam.K, np.ascontiguousarray(cam.distortion, np.float64)


_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-10)
#: The points of :func:`undistort_with_jacobian`'s central differences, in steps of ``h_px``.
_STENCIL = np.array([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


def undistort_normalized(uv_px: np.ndarray, cam: CameraConfig, intrinsics_=None) -> np.ndarray:
    """Undistorted normalised coordinates ``(x', y')`` of pixel points.

    Parameters
    ----------
    uv_px : ndarray (N, 2)
        Pixel coordinates (u = column, v = row) as measured in the (distorted) image.
    cam : CameraConfig
    intrinsics_ : tuple, optional
        :func:`intrinsics` of ``cam``, when already built.

    Returns
    -------
    ndarray (N, 2)
    """
    uv = np.ascontiguousarray(np.asarray(uv_px, np.float64).reshape(-1, 1, 2))
    if uv.shape[0] == 0:
        return np.zeros((0, 2))
    K, dist = intrinsics(cam) if intrinsics_ is None else intrinsics_
    out = cv2.undistortPoints(uv, K, dist, criteria=_UNDISTORT_CRITERIA)
    return out.reshape(-1, 2)


def pixel_jacobian(uv_px: np.ndarray, cam: CameraConfig, h_px: float = 1.0) -> np.ndarray:
    """``d(x', y') / d(u, v)`` at each point (N, 2, 2): how a pixel offset maps to the
    undistorted normalised image. ``diag(1 / fx, 1 / fy)`` without distortion; central
    differences of ``h_px``."""
    return undistort_with_jacobian(uv_px, cam, h_px)[1]


def undistort_with_jacobian(uv_px: np.ndarray, cam: CameraConfig, h_px: float = 1.0, intrinsics_=None):
    """:func:`undistort_normalized` and :func:`pixel_jacobian` of the same points (N, 2) in
    one undistortion: ``(xy (N, 2), J (N, 2, 2))``; ``intrinsics_`` as there."""
    uv = np.asarray(uv_px, float).reshape(-1, 2)
    n = uv.shape[0]
    st = (uv[None, :, :] + h_px * _STENCIL[:, None, :]).reshape(-1, 2)   # uv, u + h, u - h, v + h, v - h
    xy = undistort_normalized(st, cam, intrinsics_)
    J = np.empty((n, 2, 2))
    J[:, :, 0] = (xy[n:2 * n] - xy[2 * n:3 * n]) / (2 * h_px)
    J[:, :, 1] = (xy[3 * n:4 * n] - xy[4 * n:]) / (2 * h_px)
    return xy[:n], J


def area_scale(uv_px: np.ndarray, cam: CameraConfig, h_px: float = 1.0) -> np.ndarray:
    """Normalised-image area of one pixel at each point: ``|det d(x', y') / d(u, v)|`` (N,).

    Equals ``1 / (fx * fy)`` without distortion; central differences of ``h_px``.
    """
    return jacobian_area(pixel_jacobian(uv_px, cam, h_px))


def jacobian_area(J: np.ndarray) -> np.ndarray:
    """``|det J|`` (N,) of pixel Jacobians (N, 2, 2) (:func:`pixel_jacobian`)."""
    return np.abs(J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0])


def project(p_camera_m: np.ndarray, cam: CameraConfig) -> np.ndarray:
    """Pixels (N, 2) of camera-frame points (N, 3) with the session's distortion."""
    p = np.asarray(p_camera_m, np.float64).reshape(-1, 3)
    if p.shape[0] == 0:
        return np.zeros((0, 2))
    uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), cam.K, np.asarray(cam.distortion, np.float64))
    return uv.reshape(-1, 2)


def marker_pair_distances_m(markers: MarkersConfig, subject: Subject) -> tuple[float, float]:
    """3D distances hip-marker to knee-marker and knee-marker to ankle-marker (m).

    Joint ``j``'s marker is at ``p_j + R_seg(j) @ offset_j``. With the segment frames'
    x axes along the segments, the hip->knee vector is ``R_thigh @ [-L_thigh, 0, 0]`` and
    knee->ankle is ``R_shank @ [-L_shank, 0, 0]``. Markers on the same segment give an
    exact, constant distance; across the knee (knee marker on the thigh, ankle marker on
    the shank) the two frames are taken equal (a hinge knee with lateral offsets keeps
    this exact; in-plane offsets make it approximate).
    """
    L = {"thigh": subject.thigh_length_m, "shank": subject.shank_length_m}
    o = {j: np.asarray(markers.placement(j).offset_m, float) for j in JOINTS}
    d_hk = np.array([-L["thigh"], 0.0, 0.0]) + o["knee"] - o["hip"]
    d_ka = np.array([-L["shank"], 0.0, 0.0]) + o["ankle"] - o["knee"]
    return float(np.linalg.norm(d_hk)), float(np.linalg.norm(d_ka))


def segment_rotation_camera(x_camera: np.ndarray, side: str, lateral_faces_camera: bool = True,
                            lateral_camera=None) -> np.ndarray:
    """Rotation ``R_camera_segment`` (3, 3) estimated from the segment's long axis and the
    body's lateral direction.

    Parameters
    ----------
    x_camera : ndarray (3,)
        The segment's x axis (distal -> proximal joint) in the camera frame (any length).
    side : str
        ``"right"`` or ``"left"``.
    lateral_faces_camera : bool
        The lateral side of the leg (where the markers are) faces the camera (the paper's
        set-up). Then, without ``lateral_camera``, the segment z axis (subject's left) is
        the camera's optical axis made orthogonal to x: ``+z_camera`` for a right leg,
        ``-z_camera`` for a left one.
    lateral_camera : ndarray (3,), optional
        The subject's left (the knee's flexion axis; :class:`~legtrack.camera.lateral.LateralEstimator`)
        in the camera frame, unit; the segment z axis is it made orthogonal to x. Its sign
        is the caller's (it must point the way the segment z axis does).

    Notes
    -----
    Rotation of the segment about its own long axis cannot be seen from three points on
    a line per segment: the z axis is taken as the body's lateral direction (or the optical
    axis) made orthogonal to the long axis. A marker offset of 7 cm along z moves the joint
    by 7 cm times the sine of the error of that direction (a camera yawed 15 deg from the
    side view: 1.8 cm with the optical axis).
    """
    R = np.empty((3, 3))
    x = np.asarray(x_camera, float)
    if lateral_camera is None:
        s = 1.0 if (side == "right") == lateral_faces_camera else -1.0
        _segment_rotation(float(x[0]), float(x[1]), float(x[2]), s, False, 0.0, 0.0, 0.0, R)
    else:
        lat = np.asarray(lateral_camera, float)
        _segment_rotation(float(x[0]), float(x[1]), float(x[2]), 0.0, True, float(lat[0]), float(lat[1]),
                          float(lat[2]), R)
    return R


@njit(cache=True)
def _segment_rotation(x0, x1, x2, s, use_lateral, l0, l1, l2, R):
    # R_camera_segment into R (3, 3) from the long axis x and the lateral direction l (or,
    # without it, the optical axis signed by s): segment_rotation_camera's arithmetic
    n = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    x0, x1, x2 = x0 / n, x1 / n, x2 / n
    if use_lateral:
        lx = l0 * x0 + l1 * x1 + l2 * x2
        z0, z1, z2 = l0 - lx * x0, l1 - lx * x1, l2 - lx * x2
    else:
        z0, z1, z2 = -s * x2 * x0, -s * x2 * x1, s - s * x2 * x2
    nz = math.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
    if nz < 1e-6:  # segment along the optical axis: any perpendicular will do (x cross [1, 0, 0])
        z0, z1, z2 = 0.0, x2, -x1
        nz = math.sqrt(z1 * z1 + z2 * z2)
    z0, z1, z2 = z0 / nz, z1 / nz, z2 / nz
    R[0, 0], R[1, 0], R[2, 0] = x0, x1, x2
    R[0, 1], R[1, 1], R[2, 1] = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0
    R[0, 2], R[1, 2], R[2, 2] = z0, z1, z2


@inner()
def _copy33(src, dst):
    """``dst[:] = src`` for (3, 3) arrays, written out (an array assignment compiles numba's
    shape check and its error message: seconds of compiling)."""
    for i in range(3):
        for k in range(3):
            dst[i, k] = src[i, k]


@njit(cache=True)
def joints_kernel(pm, offsets_m, segment_of, s, use_lateral, lateral, iterations):
    """Joint centres ``(3, 3)`` and segment frames ``(2, 3, 3)`` (thigh, shank) from marker
    centres ``pm`` (3, 3): :func:`joints_from_markers` compiled, its arguments as arrays
    (:func:`marker_offsets`; ``s`` the optical axis' sign, see :func:`segment_rotation_camera`)."""
    pj = pm.copy()
    R = np.empty((2, 3, 3))
    have = np.zeros(2, np.bool_)  # a frame is kept from an earlier iteration when not recomputed
    for _ in range(iterations):
        for seg in range(2):
            a, b = seg, seg + 1
            d0, d1, d2 = pj[a, 0] - pj[b, 0], pj[a, 1] - pj[b, 1], pj[a, 2] - pj[b, 2]
            if math.isfinite(d0) and math.isfinite(d1) and math.isfinite(d2) and d0 * d0 + d1 * d1 + d2 * d2 > 1e-12:
                _segment_rotation(d0, d1, d2, s, use_lateral, lateral[0], lateral[1], lateral[2], R[seg])
                have[seg] = True
        if not have[0] and have[1]:
            _copy33(R[1], R[0])
        elif not have[1] and have[0]:
            _copy33(R[0], R[1])
        elif not have[0]:  # no segment seen: facing the camera, vertical
            _segment_rotation(0.0, -1.0, 0.0, s, use_lateral, lateral[0], lateral[1], lateral[2], R[0])
            _copy33(R[0], R[1])
        have[:] = True
        for j in range(3):
            Rs = R[segment_of[j]]
            o = offsets_m[j]
            for i in range(3):
                pj[j, i] = pm[j, i] - (Rs[i, 0] * o[0] + Rs[i, 1] * o[1] + Rs[i, 2] * o[2])
    return pj, R


def marker_offsets(markers: MarkersConfig) -> tuple[np.ndarray, np.ndarray]:
    """The markers' offsets ``(3, 3)`` (m, segment frame; hip, knee, ankle) and the segment
    each is on ``(3,)`` (0 thigh, 1 shank), as :func:`joints_kernel` takes them."""
    off = np.array([np.asarray(markers.placement(j).offset_m, float) for j in JOINTS])
    seg = np.array([0 if markers.placement(j).segment == "thigh" else 1 for j in JOINTS], np.int64)
    return off, seg


def joints_from_markers(p_camera_markers_m: np.ndarray, markers: MarkersConfig, side: str,
                        lateral_faces_camera: bool = True, iterations: int = 2, lateral_camera=None):
    """Joint centres from marker centres (camera frame), removing the marker offsets.

    Parameters
    ----------
    p_camera_markers_m : ndarray (3, 3)
        Marker centres (hip, knee, ankle), NaN rows where missing.
    markers : MarkersConfig
    side : str
    lateral_camera : ndarray (3,), optional
        The body's lateral direction in the camera frame (:func:`segment_rotation_camera`).

    Returns
    -------
    p_camera_joints_m : ndarray (3, 3)
        NaN where the marker is missing.
    R : dict
        ``segment -> R_camera_segment`` (3, 3) or None when the segment's axis is unknown.
    """
    off, seg = marker_offsets(markers)
    s = 1.0 if (side == "right") == lateral_faces_camera else -1.0
    lat = np.zeros(3) if lateral_camera is None else np.asarray(lateral_camera, float)
    pj, R = joints_kernel(np.asarray(p_camera_markers_m, float).reshape(3, 3), off, seg, s,
                          lateral_camera is not None, lat, int(iterations))
    return pj, {"thigh": R[0], "shank": R[1]}


def camera_to_world(p_camera_m: np.ndarray, cam: CameraConfig) -> np.ndarray:
    """Map camera-frame points ``(..., 3)`` to the world frame (NED)."""
    R = quat_to_matrix(cam.q_world_camera)
    return np.asarray(p_camera_m, float) @ R.T + np.asarray(cam.p_world_camera_m, float)


def world_to_camera(p_world_m: np.ndarray, cam: CameraConfig) -> np.ndarray:
    """Map world-frame points ``(..., 3)`` to the camera frame."""
    R = quat_to_matrix(cam.q_world_camera)
    return (np.asarray(p_world_m, float) - np.asarray(cam.p_world_camera_m, float)) @ R
