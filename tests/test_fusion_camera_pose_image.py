"""The batch estimate of the written camera orientation's error (docs/model.md, section 6b,
"The batch estimate"): known rotations recovered through an exact chain, the exact pose
gives ~0, the pivots of the correction, and the fusion's default only reports it."""
from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest

from legtrack.fusion import FusionParams, run_fusion
from legtrack.fusion.camera_pose import corrected_pose, estimate_camera_rotation
from legtrack.rotations import quat_from_rotvec, quat_mul, quat_rotate, quat_to_matrix

#: A calibration-sized error of the written orientation: rotation vector in the camera frame, deg.
ERROR_CAMERA_DEG = np.array([1.2, -1.4, 0.6])


@pytest.fixture(scope="module")
def yawed_walk(simulated, tmp_path_factory):
    """A clean 8 s walk seen by a camera turned 20 deg round the subject (so the legs' swing has
    depth), the camera section written from the truth; camera joints synthesised at the true pose."""
    from legtrack.io import read_session
    from legtrack.io.session_io import read_session_config, write_session_config
    from legtrack.simulate import read_truth, synthesize_camera_joints
    src = simulated("walk", duration_s=8.0, realism="clean", seed=7, render_video=False, camera_yaw_deg=20.0)
    dst = tmp_path_factory.mktemp("pose_image") / "session"
    shutil.copytree(src, dst)
    truth = read_truth(dst)
    cfg = read_session_config(dst)
    write_session_config(dst, dataclasses.replace(cfg, camera=dataclasses.replace(truth.camera_true, frames=None)))
    cam = synthesize_camera_joints(truth, sigma_px=0.3, sigma_depth_m=0.015, seed=2)
    return read_session(dst), truth, cam


def _estimate(session, truth, cam, q_written):
    """The estimate through the TRUE chain (the session's own segment orientations)."""
    p = FusionParams.default()
    return estimate_camera_rotation(cam, session.config.camera, session.config.markers, q_written,
                                    session.config.camera.p_world_camera_m, truth.q_world_thigh,
                                    truth.q_world_shank, truth.time_s,
                                    np.array([truth.thigh_length_m, truth.shank_length_m]), p.hip_centroid_sigma_px,
                                    p.hip_reprojection_chain_var_m2, p.hip_offset_var_m2,
                                    standing_s=(0.0, float(truth.static_s)))


def test_exact_pose_gives_no_correction(yawed_walk):
    """Measured: (0.12, -0.23, 0.00) deg (pitch, heading, roll) with sd (0.22, 0.30, 0.03): the
    rotations about the image axes are seen only through the markers' depths relative to
    the hip (module doc), the roll in the image plane."""
    session, truth, cam = yawed_walk
    e = _estimate(session, truth, cam, session.config.camera.q_world_camera)
    assert e is not None and e.frames > 100
    c_deg, sd_deg = np.degrees(e.rotvec_camera_rad), np.degrees(e.sd_rad)
    assert np.all(np.abs(c_deg) < np.maximum(2.5 * sd_deg, 0.05)), (c_deg, sd_deg)
    assert np.all(sd_deg < 0.4) and abs(c_deg[2]) < 0.05
    # the standing hip, in the camera frame, is where the truth has it
    X0 = (truth.p_world_joints_m[truth.time_s <= truth.static_s, 0] - session.config.camera.p_world_camera_m) \
        @ quat_to_matrix(session.config.camera.q_world_camera)
    np.testing.assert_allclose(e.q_camera_hip_standing_m, X0.mean(axis=0), atol=0.01)


def test_a_written_rotation_is_recovered(yawed_walk):
    """``q_written = q_true R(w)``: the estimate is ``-w`` (``R_true = R_written R(c)``), with
    the exact pose's offset (measured: the difference of the two estimates is ``-w`` within
    0.001 deg)."""
    session, truth, cam = yawed_walk
    q_true = np.asarray(session.config.camera.q_world_camera, float)
    w = np.radians(ERROR_CAMERA_DEG)
    e = _estimate(session, truth, cam, quat_mul(q_true, quat_from_rotvec(w)))
    e0 = _estimate(session, truth, cam, q_true)
    np.testing.assert_allclose(np.degrees(e.rotvec_camera_rad), -ERROR_CAMERA_DEG, atol=0.6)
    np.testing.assert_allclose(np.degrees(e.rotvec_camera_rad - e0.rotvec_camera_rad), -ERROR_CAMERA_DEG, atol=0.02)
    np.testing.assert_allclose(e.sd_rad, e0.sd_rad, rtol=0.1)


def test_corrected_pose_turns_about_the_pivot():
    rng = np.random.default_rng(4)
    q = quat_from_rotvec(rng.normal(size=3))
    p = rng.normal(size=3)
    c = np.radians([1.0, -2.0, 0.5])
    x0 = np.array([0.1, -0.2, 3.0])                       # a point in the written camera frame
    q1, p1 = corrected_pose(q, p, c)
    np.testing.assert_allclose(p1, p)
    np.testing.assert_allclose(quat_to_matrix(q1), quat_to_matrix(q) @ quat_to_matrix(quat_from_rotvec(c)), atol=1e-12)
    q2, p2 = corrected_pose(q, p, c, x0)
    np.testing.assert_allclose(q2, q1)
    # the pivot stays where the written pose puts it: the same world point in both
    np.testing.assert_allclose(p2 + quat_rotate(q2, x0), p + quat_rotate(q, x0), atol=1e-12)


def test_fusion_reports_the_estimate_and_applies_it_only_on_request(yawed_walk, tmp_path):
    """Default ``"off"``; ``"report"``: the estimate is in the diagnostics and ``run.json``'s
    summary, the joints are those of ``"off"``; ``"camera"`` with a pose written 2 deg off moves the joints
    towards the truth."""
    from legtrack.io import read_session
    from legtrack.io.session_io import read_session_config, write_session_config
    from legtrack.pipeline import _camera_pose_summary
    session, truth, cam = yawed_walk
    assert FusionParams.default().camera_pose_from_image == "off"
    report = FusionParams.default().with_(camera_pose_from_image="report")
    rep = run_fusion(session, cam, "fusion", report)
    off = run_fusion(session, cam, "fusion")
    np.testing.assert_array_equal(rep.p_world_joints_m, off.p_world_joints_m)
    d = rep.diagnostics["camera_pose"]
    assert "camera_pose" not in off.diagnostics
    np.testing.assert_array_equal(d["applied_rotvec_camera_rad"], np.zeros(3))
    s = _camera_pose_summary(rep.diagnostics)["image_estimate"]
    assert s["applied_about"] == "none" and s["frames"] == d["image_frames"]
    np.testing.assert_allclose(s["pitch_heading_roll_deg"], np.degrees(d["image_rotvec_camera_rad"]), atol=1e-3)
    # through the IMU-only chain the roll is still found (measured -0.05 deg); pitch and
    # heading carry the chain's own orientation error (measured 0.27 and -2.07 deg)
    assert abs(s["pitch_heading_roll_deg"][2]) < 0.3, s
    with pytest.raises(ValueError):
        FusionParams.default().with_(camera_pose_from_image="always")
    # written 2 deg off about the camera's centre: applying the estimate there helps
    dst = tmp_path / "off2"
    shutil.copytree(session.root, dst)
    cfg = read_session_config(dst)
    w = np.radians(ERROR_CAMERA_DEG) * 2.0 / np.linalg.norm(ERROR_CAMERA_DEG)
    write_session_config(dst, dataclasses.replace(cfg, camera=dataclasses.replace(
        cfg.camera, q_world_camera=quat_mul(cfg.camera.q_world_camera, quat_from_rotvec(w)))))
    wrong = read_session(dst)

    def rmse_cm(res):
        m = (res.time_s >= truth.static_s) & np.all(np.isfinite(res.p_world_joints_m.reshape(len(res.time_s), -1)), 1)
        e = res.p_world_joints_m[m] - truth.interp("p_world_joints_m", res.time_s[m])
        return 100 * np.sqrt(np.mean(np.sum(e ** 2, axis=-1), axis=0))

    as_written = run_fusion(wrong, cam, "fusion", report)
    for how, kw in (("camera", {}), ("target", {}), ("camera", {"camera_pose_from_image_axes": (0, 2)})):
        fixed = run_fusion(wrong, cam, "fusion", FusionParams.default().with_(camera_pose_from_image=how, **kw))
        d = fixed.diagnostics["camera_pose"]
        est = d["image_rotvec_camera_rad"]
        np.testing.assert_allclose(est, as_written.diagnostics["camera_pose"]["image_rotvec_camera_rad"])
        applied = np.zeros(3)
        for a in kw.get("camera_pose_from_image_axes", (0, 1, 2)):
            applied[a] = est[a] if abs(est[a]) <= 0.035 else 0.0
        np.testing.assert_array_equal(d["applied_rotvec_camera_rad"], applied)
        assert d["applied_about"] == how
    # pitch and roll about the camera's centre (the heading carries the IMU-only chain's
    # heading error, measured -2.1 deg here): the joints move towards the truth
    # (measured hip / knee / ankle 7.01 / 7.28 / 7.77 -> 5.59 / 5.56 / 5.60 cm)
    assert np.all(rmse_cm(fixed) < 0.85 * rmse_cm(as_written)), (rmse_cm(fixed), rmse_cm(as_written))
