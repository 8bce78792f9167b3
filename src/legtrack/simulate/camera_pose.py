"""The simulated camera's pose: where it stands and looks (true), and what a calibration writes.

``camera_pose(p, model)`` is the true pose; ``written_camera_pose(...)`` the pose a lab's
calibration leaves in ``session.toml`` (``SimParams.camera_pose_error_rotvec_deg``,
``camera_range_error_m``). Quaternions ``q_world_camera`` (camera frame -> world, OpenCV
axes), positions ``p_world_camera_m`` in the world (NED), metres.
"""
from __future__ import annotations

import numpy as np

from ..rotations import matrix_to_quat, quat_from_rotvec, quat_positive, quat_rotate, quat_to_matrix
from .params import SimParams


def camera_pose(p: SimParams, model) -> tuple[np.ndarray, np.ndarray]:
    """True ``(q_world_camera, p_world_camera_m)``: on the instrumented side, looking at the leg.

    The camera stands ``camera_distance_m`` (horizontally) from the aim point (the standing
    hip, ``camera_look_ahead_m`` ahead along the heading), at ``camera_height_m`` above the
    floor, turned ``camera_yaw_deg`` round the subject from the side view (positive: towards
    the subject's front); its optical axis is horizontal, then pitched by ``camera_tilt_deg``
    (positive: up) and rolled by ``camera_roll_deg``.
    """
    lat_body = np.array([0.0, -1.0 if p.side == "left" else 1.0, 0.0])
    if p.camera_yaw_deg != 0.0:
        a = np.radians(p.camera_yaw_deg)
        lat_body = np.cos(a) * lat_body + np.sin(a) * np.array([1.0, 0.0, 0.0])
    lat = quat_rotate(model.q_world_body, lat_body)              # world direction to the camera
    z_c = -lat
    y_c = np.array([0.0, 0.0, 1.0])
    x_c = np.cross(y_c, z_c)
    R = np.column_stack([x_c, y_c, z_c])                         # R_world_camera
    # attitude: pitch about camera x, roll about camera z
    R = R @ quat_to_matrix(quat_from_rotvec(np.array([np.radians(p.camera_tilt_deg), 0.0, 0.0])))
    R = R @ quat_to_matrix(quat_from_rotvec(np.array([0.0, 0.0, np.radians(p.camera_roll_deg)])))
    hip = model.p_hip0_world + quat_rotate(model.q_world_body, np.array([p.camera_look_ahead_m, 0.0, 0.0]))
    pos = np.array([hip[0], hip[1], -p.camera_height_m]) + lat * p.camera_distance_m
    return quat_positive(matrix_to_quat(R)), pos


def written_camera_pose(q_world_camera, p_world_camera_m, p_world_target_m, rotvec_camera_deg,
                        range_error_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The pose a calibration writes: the true one turned about the calibration target.

    A camera-world calibration against a target where the subject stands (a board, the
    standing pose) reprojects the target well but leaves its rotation error coupled to its
    position error: the written camera is the true one rotated rigidly by
    ``rotvec_camera_deg`` (a rotation vector in the camera frame, deg) about the target
    ``p_world_target_m`` (3,), so the target stays where it is seen, then moved
    ``range_error_m`` along the line of sight to the target (positive: nearer), which keeps
    the target's pixel too.

    Returns
    -------
    q_world_camera, p_world_camera_m : (4,), (3,) the written pose.
    """
    q = np.asarray(q_world_camera, float)
    c = np.asarray(p_world_camera_m, float)
    x0 = np.asarray(p_world_target_m, float)
    R = quat_to_matrix(q)
    dR_cam = quat_to_matrix(quat_from_rotvec(np.radians(np.asarray(rotvec_camera_deg, float))))
    dR_world = R @ dR_cam @ R.T
    R_w = dR_world @ R
    c_w = x0 + dR_world @ (c - x0)
    sight = (x0 - c_w) / np.linalg.norm(x0 - c_w)
    c_w = c_w + float(range_error_m) * sight
    return quat_positive(matrix_to_quat(R_w)), c_w
