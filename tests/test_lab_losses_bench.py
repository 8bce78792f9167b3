"""bench/lab_losses.py's bookkeeping against known answers: the written pose's floor, the lost
comparisons and the verdicts (the fusion runs themselves need the cached validation family)."""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import lab_losses as L  # noqa: E402

from legtrack.rotations import quat_from_rotvec  # noqa: E402


@dataclass
class _Cam:
    q_world_camera: np.ndarray
    p_world_camera_m: np.ndarray


class _Truth:
    """The two poses and a hip on a circle of radius ``r`` about the camera (knee, ankle below)."""

    def __init__(self, written, true, r_m=3.0):
        self.camera, self.camera_true, self.r = written, true, r_m

    def interp(self, name, t):
        assert name == "p_world_joints_m"
        a = 0.2 * np.sin(np.asarray(t, float))
        hip = self.camera_true.p_world_camera_m + self.r * np.stack([np.cos(a), np.sin(a), 0 * a], axis=1)
        return np.stack([hip, hip + [0, 0, 0.4], hip + [0, 0, 0.8]], axis=1)


def test_pose_floor_of_a_translation_is_its_length():
    true = _Cam(np.array([1.0, 0, 0, 0]), np.zeros(3))
    written = _Cam(true.q_world_camera, np.array([0.03, 0.0, 0.04]))
    t = np.linspace(0, 10, 200)
    f = L.pose_floor_cm(_Truth(written, true), t, np.ones(t.shape, bool))
    for k in ("hip", "knee", "ankle", "hip_mean"):
        assert f[k] == pytest.approx(5.0, abs=1e-9)


def test_pose_floor_of_a_rotation_about_the_camera_is_its_chord():
    # every hip is 3 m from the camera's centre: a rotation by theta about the vertical through
    # the centre moves each by the chord 2 r sin(theta / 2), and the mean error is not zero
    true = _Cam(np.array([1.0, 0, 0, 0]), np.array([1.0, 2.0, -1.0]))
    theta = np.radians(1.5)
    written = _Cam(quat_from_rotvec(np.array([0.0, 0.0, theta])), true.p_world_camera_m)
    t = np.linspace(0, 10, 300)
    rows = t > 2.0
    f = L.pose_floor_cm(_Truth(written, true, r_m=3.0), t, rows)
    assert f["hip"] == pytest.approx(100 * 2 * 3.0 * np.sin(theta / 2), rel=1e-9)
    assert 0 < f["hip_mean"] <= f["hip"]
    # the knee and the ankle hang straight below the hip: as far from the vertical axis, the same chord
    assert f["knee"] == pytest.approx(f["hip"], rel=1e-9) and f["ankle"] == pytest.approx(f["hip"], rel=1e-9)


def _record(fusion, camera, imu):
    f = {"fusion": {}, "camera": {}, "imu": {}}
    for mode, vals in (("fusion", fusion), ("camera", camera), ("imu", imu)):
        for joint, v in zip(("hip", "knee", "ankle"), vals):
            f[mode][joint] = {"3d": v}
    return {"figures_in_view": f}


def test_lost_comparisons_are_the_five_of_the_target():
    rec = _record(fusion=(2.0, 1.9, 3.0), camera=(5.0, 1.8, 6.0), imu=(0.0, 1.0, 3.5))
    assert L.lost_comparisons(rec) == [("knee", "camera", 1.9, 1.8), ("knee", "imu", 1.9, 1.0)]
    # the IMU-only hip (the reference's) is never compared; a tie is lost; NaN is lost
    rec = _record(fusion=(9.0, 1.0, float("nan")), camera=(5.0, 2.0, 6.0), imu=(0.0, 1.0, 3.5))
    assert [(j, m) for j, m, _, _ in L.lost_comparisons(rec)] == [("hip", "camera"), ("knee", "imu"),
                                                                   ("ankle", "camera"), ("ankle", "imu")]


def test_verdicts():
    # (calibration floor, fusion with the true pose, with the true pose and subject, the other mode)
    assert L.verdict(1.2, 0.9, 0.8, 1.0, pose_floor_cm=1.1, subject_floor_cm=0.3) == "unreachable: pose"
    assert L.verdict(1.0, 0.5, 0.4, 1.0, pose_floor_cm=0.2, subject_floor_cm=1.0) == "unreachable: subject"
    assert L.verdict(1.5, 0.5, 0.4, 1.0, pose_floor_cm=1.2, subject_floor_cm=1.1) == "unreachable: pose, subject"
    assert L.verdict(1.5, 0.5, 0.4, 1.0, pose_floor_cm=0.7, subject_floor_cm=0.6) == \
        "unreachable: pose and subject together"
    # a pose floor above the other mode is not enough when the calibration's errors cancel
    assert L.verdict(0.5, 0.9, 2.0, 1.0, pose_floor_cm=2.9) == "pose"
    assert L.verdict(0.5, 1.5, 0.9, 1.0) == "subject"
    assert L.verdict(0.5, 1.5, 1.2, 1.0) == "other"


def test_subject_floor_is_the_smallest_bias_of_a_frequent_set():
    per_frame = {"by_markers": {"hip+knee+ankle": {"frames": 50, "bias_cam_cm": [0.0, 3.0, -4.0]},
                                "knee+ankle": {"frames": 45, "bias_cam_cm": [0.0, 0.0, -9.0]},
                                "hip+knee": {"frames": 5, "bias_cam_cm": [0.0, 0.0, 0.1]}}}
    assert L.subject_floor_cm(per_frame) == pytest.approx(5.0)        # the 5 % set does not count
    assert L.subject_floor_cm(per_frame, min_fraction=0.0) == pytest.approx(0.1)
    assert np.isnan(L.subject_floor_cm({"by_markers": {}}))
