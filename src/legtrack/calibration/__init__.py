"""Calibration: camera intrinsics, camera/IMU/reference-to-world rotations, static consistency check.

See ``docs/calibration.md`` for the step-by-step procedure and the geometry.

Modules: :mod:`.intrinsics` (checkerboard video -> K, distortion), :mod:`.frames` (pendulum
and compass lines, a board on the floor, static IMUs, reference heading -> rotations to the
world),
:mod:`.check` (static consistency of a session), :mod:`.synthetic` (scenes with known answers).
"""
from .check import CheckItem, CheckParams, CheckReport, check_session, format_report
from .frames import (FloorBoardCalibration, LineCalibration, StaticImu, camera_position_from_point,
                     direction_from_parallel_lines, horizontal_direction_from_line, line_plane_normal, pixel_rays,
                     q_world_camera_from_floor_board, q_world_camera_from_lines, q_world_from_down_north,
                     q_world_reference_from_heading, q_world_sensor_from_static, reference_heading_from_imus,
                     static_imu)
from .intrinsics import (BoardViews, IntrinsicsParams, IntrinsicsResult, calibrate_intrinsics,
                         calibrate_intrinsics_from_views, detect_board_views, image_coverage, select_views,
                         view_descriptors)

__all__ = [
    "CheckItem", "CheckParams", "CheckReport", "check_session", "format_report",
    "FloorBoardCalibration", "q_world_camera_from_floor_board", "LineCalibration", "StaticImu",
    "camera_position_from_point", "direction_from_parallel_lines",
    "horizontal_direction_from_line", "line_plane_normal", "pixel_rays", "q_world_camera_from_lines",
    "q_world_from_down_north", "q_world_reference_from_heading", "q_world_sensor_from_static", "static_imu",
    "reference_heading_from_imus",
    "BoardViews", "IntrinsicsParams", "IntrinsicsResult", "calibrate_intrinsics", "calibrate_intrinsics_from_views",
    "detect_board_views", "image_coverage", "select_views", "view_descriptors",
]
