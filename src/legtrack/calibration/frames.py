"""Rotations between the camera, the IMUs, the optical reference and the world (NED) frame.

The paper (section 6.1) finds every sensor's rotation to the earth frame from two
directions known in both frames, gravity and magnetic north (Wahba's problem, solved here
with Davenport's q-method, :func:`legtrack.rotations.davenport_q_method`), and composes
the rest with its equation (27), ``q_V_S = q_V_N * q_N_S``: the session stores every
rotation to the world, and the reference's points reach the world through
:meth:`legtrack.io.model.ReferenceConfig.to_world`.

Geometry used for the camera (derived in ``docs/calibration.md``):

* A straight line seen in the image back-projects to a plane through the optical centre,
  with normal ``n = r1 x r2`` (``r1, r2`` the rays of two image points of the line).
* A 3D direction ``d`` of a line lies in that plane: ``n . d = 0``. One line gives one
  constraint; two or more *parallel* 3D lines (a pendulum hung at two places, two plumb
  lines) give their common direction as the null vector of the stacked normals (their
  vanishing point). This is gravity.
* With gravity ``g`` known in the camera frame, a horizontal line (a straight edge laid
  along the needle of a compass resting level) has the direction ``c`` with ``n . c = 0``
  and ``g . c = 0``: ``c ~ n x g``, the intersection of its back-projected plane with the
  horizontal plane.
* The sign of a direction comes from the order of the endpoints: for image points of 3D
  points ``P1 = s1 r1``, ``P2 = s2 r2`` at positive depths, ``P2 - P1 = a r1 + b r2`` with
  ``a < 0 < b``.

All pixel inputs are ``(u, v) = (column, row)`` as measured in the (distorted) image.
Quaternions are ``[w, x, y, z]``, ``q_a_b`` maps frame ``b`` to frame ``a``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..imu.gradient_descent import initial_orientation
from ..rotations import (davenport_q_method, matrix_to_quat, quat_conj, quat_mul, quat_positive, quat_rotate,
                         quat_to_matrix)

__all__ = ["DOWN_WORLD", "NORTH_WORLD", "pixel_rays", "line_plane_normal", "direction_from_parallel_lines",
           "horizontal_direction_from_line", "q_world_from_down_north", "LineCalibration", "q_world_camera_from_lines",
           "StaticImu", "static_imu", "q_world_sensor_from_static", "camera_position_from_point",
           "parse_axis", "q_world_reference_from_heading", "heading_deg_of", "FloorBoardCalibration",
           "q_world_camera_from_floor_board", "reference_heading_from_imus"]

DOWN_WORLD = np.array([0.0, 0.0, 1.0])   # gravity direction in NED
NORTH_WORLD = np.array([1.0, 0.0, 0.0])  # horizontal magnetic north in NED

_MIN_LINE_PX = 1.0


def pixel_rays(uv_px, K, distortion) -> np.ndarray:
    """Unit rays in the camera frame of (distorted) pixels ``(N, 2)`` -> ``(N, 3)``."""
    import cv2
    uv = np.asarray(uv_px, float).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    xy = cv2.undistortPoints(uv, np.asarray(K, float), np.asarray(distortion, float), criteria=crit).reshape(-1, 2)
    r = np.column_stack([xy, np.ones(len(xy))])
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def line_plane_normal(line_px, K, distortion) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Back-project an image line to the plane through the optical centre.

    Parameters
    ----------
    line_px : array_like (2k,), k >= 2
        ``[u1, v1, u2, v2]``, or more points along the line ``[u1, v1, ..., uk, vk]``
        (marking more points averages the marking error), first to last in the line's direction.

    Returns
    -------
    n : ndarray (3,)
        Unit normal of the plane, oriented as ``r_first x r_last`` (camera frame); the
        least-squares plane of all the rays when more than two points are given.
    r1, r2 : ndarray (3,)
        Unit rays of the first and last points.

    Raises
    ------
    ValueError
        An odd number of coordinates, or the first and last points less than 1 pixel apart.
    """
    a = np.asarray(line_px, float).ravel()
    if a.size < 4 or a.size % 2:
        raise ValueError(f"a line needs pixel coordinates u1,v1,u2,v2 (or more u,v pairs), got {a.size} numbers")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"line endpoints must be finite numbers, got {a.tolist()}")
    uv = a.reshape(-1, 2)
    if np.hypot(*(uv[-1] - uv[0])) < _MIN_LINE_PX:
        raise ValueError(f"line endpoints identical ({uv[0, 0]:g},{uv[0, 1]:g}) and ({uv[-1, 0]:g},{uv[-1, 1]:g}): "
                         "mark two points far apart along the line")
    r = pixel_rays(uv, K, distortion)
    n = np.cross(r[0], r[-1])
    if len(r) > 2:
        m = np.linalg.svd(r)[2][-1]
        n = m if m @ n >= 0 else -m
    return n / np.linalg.norm(n), r[0], r[-1]


def _endpoint_sign(d, r1, r2) -> float:
    """``b - a`` of ``d = a r1 + b r2`` (positive when ``d`` points from endpoint 1 to endpoint 2)."""
    n = np.cross(r1, r2)
    nn = float(n @ n)
    b = float(np.cross(r1, d) @ n) / nn
    a = float(np.cross(d, r2) @ n) / nn
    return b - a


def direction_from_parallel_lines(lines_px, K, distortion) -> tuple[np.ndarray, np.ndarray]:
    """Common 3D direction (camera frame) of two or more parallel lines seen in the image.

    Parameters
    ----------
    lines_px : sequence of L array_like (2k,)
        ``[u1, v1, u2, v2]`` (or more points, see :func:`line_plane_normal`) per line, first ->
        last point along the direction wanted
        (for a pendulum: suspension point first, bob second, so the result is gravity).
    K, distortion : intrinsics.

    Returns
    -------
    d : ndarray (3,)
        Unit direction.
    residual_deg : ndarray (L,)
        Angle by which each line's plane misses ``d`` (0 for perfect, parallel lines).

    Raises
    ------
    ValueError
        Fewer than two lines, identical endpoints, or lines whose planes coincide (the
        lines are in line with each other as seen from the camera: move one sideways).
    """
    L = [np.asarray(x, float).ravel() for x in lines_px]
    if len(L) < 2:
        raise ValueError("one line in the image only gives a plane: mark the pendulum hanging in at least "
                         "two places (two --pendulum lines) to find the gravity direction")
    normals, rays = [], []
    for line in L:
        n, r1, r2 = line_plane_normal(line, K, distortion)
        normals.append(n)
        rays.append((r1, r2))
    N = np.array(normals)
    # Weight each plane by the line's angular length: a marking error of a pixel tilts the
    # plane of a short line more (inverse-variance weights ~ length^2 on the residual n . d).
    w = np.array([np.arccos(np.clip(r1 @ r2, -1.0, 1.0)) for r1, r2 in rays])
    _, _, Vt = np.linalg.svd(N * (w / w.max())[:, None])
    d = Vt[-1]
    # Planes must intersect in a line: the two largest singular values must both be clearly non-zero.
    s = np.linalg.svd(N, compute_uv=False)
    if s[1] < np.sin(np.deg2rad(1.0)):
        raise ValueError("the pendulum lines lie in one plane through the camera (their planes are parallel): "
                         "hang the pendulum at places further apart across the image")
    sign = sum(_endpoint_sign(d, r1, r2) / abs(_endpoint_sign(d, r1, r2) or 1.0) for r1, r2 in rays)
    if sign < 0:
        d = -d
    residual = np.degrees(np.arcsin(np.clip(np.abs(N @ d), 0.0, 1.0)))
    return d, residual


def horizontal_direction_from_line(line_px, K, distortion, down_camera) -> np.ndarray:
    """Direction (camera frame) of a horizontal 3D line from its image and gravity.

    ``c ~ n x g``: in the line's back-projected plane (normal ``n``) and perpendicular to
    gravity ``g``; signed from endpoint 1 to endpoint 2.

    Raises
    ------
    ValueError
        Identical endpoints, or the plane is horizontal (the camera sees the line edge-on,
        at its own height), so the direction within the horizontal plane is undetermined.
    """
    n, r1, r2 = line_plane_normal(line_px, K, distortion)
    g = np.asarray(down_camera, float)
    g = g / np.linalg.norm(g)
    c = np.cross(n, g)
    if np.linalg.norm(c) < np.sin(np.deg2rad(2.0)):
        raise ValueError("the compass line's plane is horizontal (gravity and north would be parallel): the camera "
                         "sees the compass edge-on; look down on it from above its height")
    c = c / np.linalg.norm(c)
    if _endpoint_sign(c, r1, r2) < 0:
        c = -c
    return c


def q_world_from_down_north(down_frame, north_frame, weights=(1.0, 1.0)) -> np.ndarray:
    """``q_world_frame`` from gravity and horizontal north measured in a frame (Wahba/Davenport).

    Raises
    ------
    ValueError
        The two directions are parallel (the rotation about them is undetermined).
    """
    d = np.asarray(down_frame, float)
    m = np.asarray(north_frame, float)
    if np.linalg.norm(d) == 0 or np.linalg.norm(m) == 0:
        raise ValueError("a direction has zero length")
    s = np.linalg.norm(np.cross(d / np.linalg.norm(d), m / np.linalg.norm(m)))
    if s < np.sin(np.deg2rad(1.0)):
        raise ValueError("gravity and north directions are parallel (less than 1 deg apart): "
                         "the rotation about them is undetermined")
    return davenport_q_method(np.array([DOWN_WORLD, NORTH_WORLD]), np.array([d, m]), np.asarray(weights, float))


@dataclass(frozen=True)
class LineCalibration:
    """Result of :func:`q_world_camera_from_lines`.

    Attributes
    ----------
    q_world_camera : ndarray (4,)
    down_camera, north_camera : ndarray (3,)
        Gravity and horizontal north, camera frame.
    pendulum_residual_deg : ndarray (L,)
        How far each pendulum line's plane misses the common direction (marking error).
    compass_spread_deg : float
        Largest angle between the north directions of individual compass lines (0 for one).
    """

    q_world_camera: np.ndarray
    down_camera: np.ndarray
    north_camera: np.ndarray
    pendulum_residual_deg: np.ndarray
    compass_spread_deg: float


def q_world_camera_from_lines(pendulum_lines_px, compass_lines_px, K, distortion) -> LineCalibration:
    """Camera orientation from pendulum lines (gravity) and compass lines (north) marked in an image.

    Parameters
    ----------
    pendulum_lines_px : sequence of L >= 2 array_like (2k,)
        ``[u1, v1, u2, v2, ...]``, suspension point first.
    compass_lines_px : sequence of C >= 1 array_like (2k,)
        ``[u1, v1, u2, v2, ...]`` along a level compass needle (or a straight edge aligned with it),
        the south end first, the north end second.
    K : (3, 3), distortion : (k,)
        Intrinsics of the image the lines were marked in.
    """
    down, residual = direction_from_parallel_lines(pendulum_lines_px, K, distortion)
    C = [np.asarray(x, float).ravel() for x in compass_lines_px]
    if len(C) < 1:
        raise ValueError("need at least one compass line")
    norths = np.array([horizontal_direction_from_line(c, K, distortion, down) for c in C])
    spread = 0.0
    if len(norths) > 1:
        spread = float(np.degrees(np.max(np.arccos(np.clip(norths @ norths.T, -1.0, 1.0)))))
    v_world = np.vstack([DOWN_WORLD, np.repeat(NORTH_WORLD[None], len(norths), axis=0)])
    v_cam = np.vstack([down, norths])
    w = np.concatenate([[1.0], np.full(len(norths), 1.0 / len(norths))])
    q = davenport_q_method(v_world, v_cam, w)
    north = quat_rotate(quat_conj(q), NORTH_WORLD)
    return LineCalibration(q, down, north, residual, spread)


@dataclass(frozen=True)
class FloorBoardCalibration:
    """Result of :func:`q_world_camera_from_floor_board`.

    Attributes
    ----------
    q_world_camera : ndarray (4,)
    down_camera, north_camera : ndarray (3,)
        The board's normal (towards the floor) and its long axis (towards the north pixel).
    rms_px : float
        Reprojection RMS of the board pose.
    distance_m : float
        Distance from the optical centre to the board's plane (the camera height above the
        floor when the board lies on it).
    p_camera_board_m : ndarray (3,)
        Board origin (first inner corner) in the camera frame.
    """

    q_world_camera: np.ndarray
    down_camera: np.ndarray
    north_camera: np.ndarray
    rms_px: float
    distance_m: float
    p_camera_board_m: np.ndarray


def q_world_camera_from_floor_board(corners_px, cols: int, rows: int, square_m: float, K, distortion,
                                    north_px) -> FloorBoardCalibration:
    """Camera orientation from a checkerboard lying level with its long axis along a compass needle.

    The board's pose (``cv2.solvePnP``, planar IPPE) gives its normal ``n`` and its long axis
    ``a`` (the direction of the ``cols`` inner corners) in the camera frame. Gravity is the
    normal pointing from the camera to the board's plane (``g = sign(n . p) n`` for a board
    point ``p``: the floor is below the camera); north is ``+-a``, the sign chosen so that
    its image points from the board centre towards ``north_px`` (any pixel on the north
    half of the board: OpenCV may number the corners from either end). Then Wahba with
    ``down = g``, ``north = a`` (exactly perpendicular).

    Raises
    ------
    ValueError
        Wrong number of corners, or ``north_px`` at the board centre.
    """
    import cv2
    c = np.asarray(corners_px, float).reshape(-1, 2)
    if len(c) != cols * rows:
        raise ValueError(f"expected {cols * rows} corners, got {len(c)}")
    j, i = np.mgrid[0:rows, 0:cols]
    obj = np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)]) * square_m
    ok, rvec, tvec = cv2.solvePnP(obj, c.reshape(-1, 1, 2), np.asarray(K, float), np.asarray(distortion, float),
                                  flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise ValueError("the board's pose could not be found")
    rvec, tvec = cv2.solvePnPRefineLM(obj, c.reshape(-1, 1, 2), np.asarray(K, float), np.asarray(distortion, float),
                                      rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    t = tvec.ravel()
    proj, _ = cv2.projectPoints(obj, rvec, tvec, np.asarray(K, float), np.asarray(distortion, float))
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - c) ** 2, axis=1))))
    n = R[:, 2]
    g = n if n @ t > 0 else -n
    a = R[:, 0]
    centre = obj.mean(axis=0)
    uv, _ = cv2.projectPoints(np.array([centre, centre + np.array([square_m, 0.0, 0.0])]), rvec, tvec,
                              np.asarray(K, float), np.asarray(distortion, float))
    uv = uv.reshape(-1, 2)
    towards = np.asarray(north_px, float).reshape(2) - uv[0]
    if np.linalg.norm(towards) < 1.0:
        raise ValueError("the north pixel is at the board centre: give a pixel on the board's north half")
    if (uv[1] - uv[0]) @ towards < 0:
        a = -a
    q = q_world_from_down_north(g, a)
    return FloorBoardCalibration(q, g, a, rms, float(abs(n @ t)), t)


@dataclass(frozen=True)
class StaticImu:
    """Mean readings of an IMU over a static interval and how still it was.

    Attributes
    ----------
    acc_m_s2, mag_uT, gyr_rad_s : ndarray (3,)
        Means in the sensor frame (``mag_uT`` NaN without a magnetometer).
    acc_std_m_s2, gyr_std_rad_s : float
        Per-axis standard deviations over the interval, combined root-sum-square.
    n_samples : int
    t0_s, t1_s : float
    """

    acc_m_s2: np.ndarray
    mag_uT: np.ndarray
    gyr_rad_s: np.ndarray
    acc_std_m_s2: float
    gyr_std_rad_s: float
    n_samples: int
    t0_s: float
    t1_s: float

    @property
    def down_sensor(self) -> np.ndarray:
        """Gravity direction in the sensor frame (a resting accelerometer reads *up*)."""
        return -self.acc_m_s2 / np.linalg.norm(self.acc_m_s2)


def static_imu(rec, static_s: float, start_s: float | None = None) -> StaticImu:
    """Average the first ``static_s`` seconds (from ``start_s``, default the first sample) of a recording."""
    t = rec.time_s
    t0 = float(t[0]) if start_s is None else float(start_s)
    sel = (t >= t0) & (t <= t0 + static_s)
    if sel.sum() < 2:
        raise ValueError(f"fewer than two samples in the static interval [{t0:g}, {t0 + static_s:g}] s")
    acc = rec.acc_m_s2[sel]
    gyr = rec.gyr_rad_s[sel]
    mag = rec.mag_uT[sel]
    ok = np.all(np.isfinite(acc), axis=1) & np.all(np.isfinite(gyr), axis=1)
    if ok.sum() < 2:
        raise ValueError("no finite accelerometer/gyroscope samples in the static interval")
    mag_ok = np.all(np.isfinite(mag), axis=1)
    mag_mean = mag[mag_ok].mean(axis=0) if mag_ok.any() else np.full(3, np.nan)
    return StaticImu(acc[ok].mean(axis=0), mag_mean, gyr[ok].mean(axis=0),
                     float(np.sqrt(np.sum(acc[ok].var(axis=0)))), float(np.sqrt(np.sum(gyr[ok].var(axis=0)))),
                     int(ok.sum()), float(t[sel][0]), float(t[sel][-1]))


def q_world_sensor_from_static(acc_m_s2, mag_uT, magnetic_field_world_uT) -> np.ndarray:
    """``q_world_sensor`` of a resting IMU from its mean accelerometer and magnetometer.

    The imu package's static solution (:func:`legtrack.imu.gradient_descent.initial_orientation`:
    gravity and the field's horizontal part, so the field's inclination (dip) does not
    enter), with the readings checked first: here a heading is required.

    Raises
    ------
    ValueError
        Zero or non-finite readings, or field parallel to gravity.
    """
    acc = np.asarray(acc_m_s2, float)
    mag = np.asarray(mag_uT, float)
    if not (np.all(np.isfinite(acc)) and np.all(np.isfinite(mag))):
        raise ValueError("need finite mean accelerometer and magnetometer readings (no magnetometer?)")
    if np.linalg.norm(acc) < 1e-6 or np.linalg.norm(mag) < 1e-9:
        raise ValueError("accelerometer or magnetometer reading is zero")
    down_s = -acc / np.linalg.norm(acc)
    m_s = mag / np.linalg.norm(mag)
    m_w = np.asarray(magnetic_field_world_uT, float)
    m_w = m_w / np.linalg.norm(m_w)
    e_s, e_w = np.cross(down_s, m_s), np.cross(DOWN_WORLD, m_w)
    if np.linalg.norm(e_s) < np.sin(np.deg2rad(1.0)) or np.linalg.norm(e_w) < np.sin(np.deg2rad(1.0)):
        raise ValueError("gravity and the magnetic field are parallel: heading is undetermined")
    return initial_orientation(acc, mag, magnetic_field_world_uT)


def camera_position_from_point(uv_px, distance_m: float, K, distortion, q_world_camera,
                               p_world_point_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Optical centre in the world from one point seen at pixel ``uv_px`` at a measured distance.

    ``p_world_camera = p_world_point - R_world_camera @ (distance * ray)``.
    """
    if not distance_m > 0:
        raise ValueError(f"the distance must be positive, got {distance_m!r}")
    r = pixel_rays(np.asarray(uv_px, float).reshape(1, 2), K, distortion)[0]
    return np.asarray(p_world_point_m, float) - quat_rotate(q_world_camera, distance_m * r)


_AXES = {"x": 0, "y": 1, "z": 2}


def parse_axis(text: str) -> tuple[int, float]:
    """``"z"``, ``"+z"``, ``"-y"`` -> (axis index, sign)."""
    t = text.strip().lower()
    sign = -1.0 if t.startswith("-") else 1.0
    t = t.lstrip("+-")
    if t not in _AXES:
        raise ValueError(f"expected an axis x, y or z with an optional sign (e.g. z, -y), got {text!r}")
    return _AXES[t], sign


def q_world_reference_from_heading(vertical_axis: str = "z", heading_deg: float = 0.0,
                                   heading_axis: str | None = None) -> np.ndarray:
    """``q_world_reference`` of an optical system whose vertical axis and heading are known.

    Parameters
    ----------
    vertical_axis : str
        The reference axis that points *up* (against gravity), e.g. ``"z"`` (Vicon, Qualisys),
        ``"y"`` (OpenSim, many TRC files), ``"-z"`` when the reference's z points down.
    heading_deg : float
        Heading of ``heading_axis``: the angle from magnetic north to its horizontal direction,
        clockwise seen from above (towards east), degrees (as read on a compass).
    heading_axis : str, optional
        The horizontal reference axis whose heading was measured; default the first of x, y,
        z that is not vertical.

    Returns
    -------
    q_world_reference : ndarray (4,)
        ``R_world_reference = R_z(heading) @ R_level`` where ``R_level`` maps the reference
        axes to NED at heading 0 (heading axis north, vertical axis up = -z).
    """
    iv, sv = parse_axis(vertical_axis)
    if heading_axis is None:
        ih, sh = next(i for i in range(3) if i != iv), 1.0
    else:
        ih, sh = parse_axis(heading_axis)
    if ih == iv:
        raise ValueError("the heading axis must be horizontal, not the vertical axis")
    M = np.zeros((3, 3))  # columns: reference axes expressed in the level NED frame (heading 0)
    M[:, iv] = sv * -DOWN_WORLD
    M[:, ih] = sh * NORTH_WORLD
    k = 3 - iv - ih
    cyc = (iv, ih, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1))
    M[:, k] = (1.0 if cyc else -1.0) * np.cross(M[:, iv], M[:, ih])
    h = np.deg2rad(heading_deg)
    Rz = np.array([[np.cos(h), -np.sin(h), 0.0], [np.sin(h), np.cos(h), 0.0], [0.0, 0.0, 1.0]])
    return matrix_to_quat(Rz @ M)


def reference_heading_from_imus(joints_reference_m, q_world_thigh, q_world_shank, vertical_axis: str = "z",
                                heading_axis: str | None = None, min_knee_bend_deg: float = 12.0):
    """Heading of the reference's heading axis from the knee's hinge axis seen by both systems.

    With the knee bent, the hip-knee-ankle plane's normal ``(hip - knee) x (knee - ankle)`` is
    the segments' z axis (the knee hinge); the reference gives it in its own frame, the IMUs
    (accelerometer + magnetometer, Wahba) give its heading in the world. Levelling the
    reference with ``vertical_axis`` at heading 0, the heading is the difference.

    Parameters
    ----------
    joints_reference_m : array_like (3, 3)
        Hip, knee, ankle in the reference frame (e.g. the median over a static interval).
    q_world_thigh, q_world_shank : array_like (4,)
        Segment orientations from the IMUs.

    Returns
    -------
    heading_deg : float
    imu_spread_deg : float
        Difference between the two IMUs' knee-axis headings (a magnetic consistency measure).

    Raises
    ------
    ValueError
        The knee is bent less than ``min_knee_bend_deg`` (the plane is undefined).
    """
    J = np.asarray(joints_reference_m, float).reshape(3, 3)
    R0 = quat_to_matrix(q_world_reference_from_heading(vertical_axis, 0.0, heading_axis))
    a, b = R0 @ (J[0] - J[1]), R0 @ (J[1] - J[2])
    bend = float(np.degrees(np.arccos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0))))
    if bend < min_knee_bend_deg:
        raise ValueError(f"the knee is bent {bend:.1f} deg in the reference's static interval; need "
                         f"{min_knee_bend_deg:g} deg or more to see the knee axis (or measure --heading-deg)")
    h_ref0 = heading_deg_of(np.cross(a, b))
    h = [heading_deg_of(quat_rotate(q, [0.0, 0.0, 1.0])) for q in (q_world_thigh, q_world_shank)]
    spread = abs((h[0] - h[1] + 180.0) % 360.0 - 180.0)
    h_imu = float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(h))))))
    return float((h_imu - h_ref0 + 180.0) % 360.0 - 180.0), float(spread)


def heading_deg_of(v_world) -> float:
    """Compass heading (deg, clockwise from north, in (-180, 180]) of a world vector's horizontal part."""
    v = np.asarray(v_world, float)
    return float(np.degrees(np.arctan2(v[1], v[0])))
