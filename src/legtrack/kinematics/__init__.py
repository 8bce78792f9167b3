"""Kinematics of the tracked leg: joint angles (:mod:`~legtrack.kinematics.angles`), the
joints through camera gaps (:mod:`~legtrack.kinematics.hip_gap`) and gait events
(:mod:`~legtrack.kinematics.stance`).

The joint chain itself (joint positions from the hip, the segment orientations and the
lengths) is computed by the fusion: :mod:`legtrack.fusion.chain`.
"""
