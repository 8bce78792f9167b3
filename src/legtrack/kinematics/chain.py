"""The leg's kinematic chain: joint positions from the hip, the segment orientations and the
lengths, the hip sources (camera, reference) and the camera refinement of the joints.

The functions live in :mod:`legtrack.fusion.chain` (the fused result's joints are computed
with them, and the fusion package is below this one); this module is the kinematics
package's name for them.
"""
from __future__ import annotations

from ..fusion.chain import (hip_camera_frames, hip_from_camera, hip_from_reference, interp_points, interp_quats,
                            joint_positions, q_world_segment_from_sensor, refine_joints_with_camera)

__all__ = ["joint_positions", "interp_points", "interp_quats", "hip_from_reference", "hip_from_camera",
           "hip_camera_frames", "q_world_segment_from_sensor", "refine_joints_with_camera"]
