"""Camera-pose states (docs/model.md, "Camera-pose states"): a session whose session.toml
writes ``q_world_camera`` 2 deg off; the fusion estimates the error, reports it and the
joints improve; off by default and in the other modes."""
from __future__ import annotations

import re
import shutil

import numpy as np
import pytest

from legtrack.fusion import FusionParams, HybridEKF, run_fusion
from legtrack.fusion import model as M
from legtrack.rotations import quat_angle_rad, quat_from_rotvec, quat_mul

#: The written pose's error: a rotation vector (world, deg), 2 deg in all.
ERROR_DEG = np.array([0.5, 1.8, 0.75]) * 2.0 / np.linalg.norm([0.5, 1.8, 0.75])


@pytest.fixture(scope="module")
def wrong_pose(simulated, tmp_path_factory):
    """A clean 14 s walk whose session.toml says a camera orientation 2 deg off the one that
    took the frames (rewritten by hand: ``q_written = conj(q_err) * q_true``); the camera
    joints synthesised in the true camera frame."""
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    src = simulated("walk", duration_s=14.0, realism="clean", seed=102, render_video=False)
    dst = tmp_path_factory.mktemp("wrong_pose") / "session"
    shutil.copytree(src, dst)
    truth = read_truth(dst)
    q_true = np.asarray(truth.camera.q_world_camera, float)
    q_err = quat_from_rotvec(np.radians(ERROR_DEG))
    q_written = quat_mul(q_err * np.array([1.0, -1.0, -1.0, -1.0]), q_true)
    c = truth.camera
    toml = (dst / "session.toml").read_text()
    if "[camera]" not in toml:     # a session simulated without video: the camera section by hand
        toml += ("\n[camera]\n" f'file = "{c.file}"\nfps = {c.fps}\nt0_s = {c.t0_s}\n'
                 f"width_px = {c.width_px}\nheight_px = {c.height_px}\nfx_px = {c.fx_px}\nfy_px = {c.fy_px}\n"
                 f"cx_px = {c.cx_px}\ncy_px = {c.cy_px}\n"
                 "distortion = [" + ", ".join(repr(float(v)) for v in c.distortion) + "]\n"
                 "q_world_camera = [0.0, 0.0, 0.0, 1.0]\n"
                 "p_world_camera_m = [" + ", ".join(repr(float(v)) for v in c.p_world_camera_m) + "]\n"
                 'clock = "session"\n')
    toml, n = re.subn(r"q_world_camera\s*=\s*\[[^\]]*\]",
                      "q_world_camera = [" + ", ".join(f"{v:.12f}" for v in q_written) + "]", toml)
    assert n == 1
    (dst / "session.toml").write_text(toml)
    session = read_session(dst)
    assert quat_angle_rad(session.config.camera.q_world_camera, q_true) == pytest.approx(np.radians(2.0), abs=1e-6)
    cam = synthesize_camera_joints(truth, sigma_px=0.5, sigma_depth_m=0.015, seed=3)
    return session, truth, cam, q_true


def _knee_ankle_cm(res, truth):
    t0 = float(truth.static_s) + 1.0
    m = (res.time_s >= t0) & np.all(np.isfinite(res.p_world_joints_m.reshape(len(res.time_s), -1)), axis=1)
    e = res.p_world_joints_m[m] - truth.interp("p_world_joints_m", res.time_s[m])
    return 100 * np.sqrt(np.mean(np.sum(e ** 2, axis=-1), axis=0))[1:]


@pytest.mark.parametrize("mount,max_after_deg,max_ratio", [
    (0.0, 0.6, 0.55),      # measured (seed 102, 14 s): 1.28 -> 0.38 deg; knee / ankle 5.2 / 5.7 -> 1.8 / 2.6 cm
    (0.087, 1.1, 0.85),    # with the mounting states (default): 1.28 -> 0.91 deg; 5.2 / 5.7 -> 3.8 / 4.4 cm
])
def test_the_fusion_recovers_a_camera_pose_written_2_deg_off(wrong_pose, mount, max_after_deg, max_ratio):
    """The part of the error that moves the subject (the rotation perpendicular to the
    optical axis) is estimated; the roll about the optical axis is left as written by
    construction (its prior has no variance). The mounting states share the tilt with
    the camera for leg motion in the sagittal plane: with them the estimate is shrunk
    towards the prior (docs/model.md, "Camera-pose states")."""
    from legtrack.rotations import quat_conj, quat_to_matrix, quat_to_rotvec
    session, truth, cam, q_true = wrong_pose
    # The camera's weight these figures were measured with: the tuned defaults trust the camera
    # less (variance floor 3e-4 m^2, knee constraint 1.0), which leaves less to learn the pose
    # from; with the mounting states the error then goes only 1.28 -> 1.22 deg.
    # The camera's own depths: the chain's depths (camera_depth_from_imu) are placed with the
    # written pose, which hides the tilt in the depth of the camera vectors (docs/model.md).
    p = FusionParams.default().with_(mount_sigma0_rad=mount, camera_var_floor_m2=1e-4, knee_var_fusion_m2_s4=None,
                                     camera_depth_from_imu="off")
    on = run_fusion(session, cam, "fusion", p.with_(camera_tilt_sigma0_rad=0.02))
    off = run_fusion(session, cam, "fusion", p)
    n = 20 + (4 if mount else 0)
    assert on.x.shape[1] == n + 3 and off.x.shape[1] == n and "delta_rad" not in off.diagnostics.get("camera_pose", {})
    d = on.diagnostics["camera_pose"]
    delta = d["delta_rad"][-1]
    np.testing.assert_array_equal(delta, on.x[-1, n:n + 3])
    # the corrected pose q_corr(delta) * q_written against the true one, split into the
    # rotation about the optical axis and the rest
    q_written = session.config.camera.q_world_camera
    c_z = quat_to_matrix(q_written)[:, 2]
    q_est = quat_mul(M.q_camera_pose_correction(delta), q_written)
    before = quat_to_rotvec(quat_mul(q_true, quat_conj(q_written)))
    after = quat_to_rotvec(quat_mul(q_true, quat_conj(q_est)))
    assert np.degrees(np.linalg.norm(before)) == pytest.approx(2.0, abs=1e-6)

    def perp_deg(v):
        return float(np.degrees(np.linalg.norm(v - (v @ c_z) * c_z)))

    assert perp_deg(before) > 1.0
    assert perp_deg(after) < max_after_deg, (np.degrees(delta), perp_deg(after))
    assert abs(delta @ c_z) < 1e-9                                   # no roll estimated
    assert abs(np.degrees(after @ c_z - before @ c_z)) < 0.02
    assert np.all(d["sd_rad"][-1] < np.radians(1.5))
    # the joints follow (the camera's hip is put in the world with the corrected pose)
    e_on, e_off = _knee_ankle_cm(on, truth), _knee_ankle_cm(off, truth)
    assert np.all(e_on < max_ratio * e_off), (e_on, e_off)


def test_camera_pose_report_in_run_summary(wrong_pose):
    from legtrack.pipeline import _camera_pose_summary
    session, truth, cam, q_true = wrong_pose
    res = run_fusion(session, cam, "fusion", FusionParams.default().with_(camera_tilt_sigma0_rad=0.02))
    s = _camera_pose_summary(res.diagnostics)
    np.testing.assert_allclose([s["north_deg"], s["east_deg"], s["down_deg"]],
                               np.degrees(res.x[-1, 24:27]), atol=1e-3)
    assert s["angle_deg"] == pytest.approx(np.degrees(np.linalg.norm(res.x[-1, 24:27])), abs=1e-3)
    assert len(s["sd_deg"]) == 3 and _camera_pose_summary({}) == {}


def test_camera_pose_states_are_off_by_default_and_outside_fusion_mode():
    p = FusionParams.default()
    assert p.camera_tilt_sigma0_rad == 0.0
    on = p.with_(camera_tilt_sigma0_rad=0.02)
    assert on.for_mode("imu").camera_tilt_sigma0_rad == 0.0
    assert on.for_mode("fusion").camera_tilt_sigma0_rad == 0.02
    assert FusionParams.paper().camera_tilt_sigma0_rad == 0.0
    from legtrack.pipeline import _fusion_params
    assert _fusion_params("default") == p


def test_streaming_filter_exposes_the_camera_pose():
    from legtrack.fusion import FusionGeometry
    geo = FusionGeometry(q_world_camera=np.array([0.5, 0.5, 0.5, 0.5]), p_world_camera_m=np.zeros(3))
    f = HybridEKF(FusionParams.default().with_(camera_tilt_sigma0_rad=0.02, camera_heading_sigma0_rad=0.01), geo)
    f.initialize(0.0, np.zeros((2, 3)), np.array([[0.0, 0.0, -9.81]] * 2), np.full((2, 3), np.nan))
    assert f.x.shape == (27,)
    # the prior: 0.02 about the camera's x axis, 0.01 about its y axis, none about its optical axis
    from legtrack.rotations import quat_to_matrix
    R = quat_to_matrix(geo.q_world_camera)
    Pc = f.P[24:, 24:]
    np.testing.assert_allclose([R[:, k] @ Pc @ R[:, k] for k in range(3)], [0.02 ** 2, 0.01 ** 2, 0.0], atol=1e-18)
    np.testing.assert_array_equal(f.camera_pose_rad, np.zeros(3))
    f.x[24:] = np.radians([1.0, -0.5, 0.2])
    q = f.q_world_camera
    np.testing.assert_allclose(np.degrees(quat_angle_rad(q, geo.q_world_camera)), np.linalg.norm([1.0, -0.5, 0.2]),
                               rtol=1e-4)


def test_health_recovery_covers_the_camera_pose_states():
    """A broken camera-pose state fails every segment and is reset to its prior by the
    recovery; a camera-pose block correlated beyond 1 with a segment is repaired; the
    kernel's health check agrees with the reference."""
    from legtrack.fusion import FusionGeometry
    from legtrack._jit import from_python
    from legtrack.fusion import _kernel as K
    from legtrack.fusion.health import recover as _recover
    from legtrack.fusion.state import initial_state
    p = FusionParams.default().with_(camera_tilt_sigma0_rad=0.02)
    acc = np.array([[0.0, 0.0, -9.81], [0.3, 0.0, -9.8]])
    mag = np.array([[20.0, 1.0, 44.0], [19.0, -2.0, 44.0]])
    imu = [(np.zeros((5, 3)), np.tile(acc[s], (5, 1)), np.tile(mag[s], (5, 1))) for s in range(2)]
    x, P = initial_state(p, np.zeros((2, 3)), acc, mag, np.array([20.0, 0.0, 44.0]))
    assert x.shape == (27,)
    xb, Pb = x.copy(), P.copy()
    xb[25] = np.nan
    fail = M.health_check(xb, Pb)
    assert np.all(fail & M.H_NONFINITE)
    fk = np.zeros(2, np.int64)
    assert from_python(K._health)(xb, Pb, 2, False, fk, np.empty((27, 27)))
    np.testing.assert_array_equal(fk, fail)
    _recover(xb, Pb, fail, np.array([3, 3]), imu, p, FusionGeometry(), [], 0.0)
    assert np.all(M.health_check(xb, Pb, chol=True) == 0)
    np.testing.assert_array_equal(xb[24:], 0.0)
    np.testing.assert_allclose(np.diag(Pb)[24:], [0.02 ** 2, 0.02 ** 2, p.camera_heading_sigma0_rad ** 2])
    # a thigh quaternion correlated with the camera-pose state beyond 1: not PD, repaired
    xb, Pb = x.copy(), P.copy()
    c = 1.02 * np.sqrt(Pb[7, 7] * Pb[24, 24])
    Pb[7, 24] = Pb[24, 7] = c
    fail = M.health_check(xb, Pb, chol=True)
    assert np.all(fail == M.H_COV_NOT_PD)
    _recover(xb, Pb, fail, np.array([3, 3]), imu, p, FusionGeometry(), [], 0.0)
    assert np.all(M.health_check(xb, Pb, chol=True) == 0)


def test_chain_depths_are_placed_with_the_pose_a_first_run_estimates(wrong_pose):
    """``camera_depth_prepass``: the first run (the camera's own depths) estimates the pose's
    error, and the chain depths are placed with the corrected pose: the joints' depth
    differences against the true camera frame's (where the synthesised joints are) get
    closer than with the written pose (docs/model.md, section 7a)."""
    from legtrack.fusion import FusionGeometry
    from legtrack.fusion.batch import _camera_depths_from_imu, _prepass_estimates
    from legtrack.rotations import quat_conj, quat_to_matrix, quat_to_rotvec
    session, truth, cam, q_true = wrong_pose
    p = FusionParams.default().with_(mount_sigma0_rad=0.0, camera_var_floor_m2=1e-4, knee_var_fusion_m2_s4=None,
                                     camera_tilt_sigma0_rad=0.02, camera_depth_prepass="off")
    geo = FusionGeometry.from_session(session)
    q_s0s, q_wc, sd_mount, sd_pose = _prepass_estimates(session, cam, p, p.for_mode("fusion"), geo, "numba", None)
    np.testing.assert_array_equal(q_s0s, np.tile([1.0, 0.0, 0.0, 0.0], (2, 1)))   # no mounting states
    c_z = quat_to_matrix(geo.q_world_camera)[:, 2]

    def perp_deg(q):
        v = quat_to_rotvec(quat_mul(q_true, quat_conj(q)))
        return float(np.degrees(np.linalg.norm(v - (v @ c_z) * c_z)))

    assert perp_deg(geo.q_world_camera) > 1.0 and perp_deg(q_wc) < 0.6, (perp_deg(geo.q_world_camera), perp_deg(q_wc))
    assert np.all(sd_pose > 0)

    R_cw = quat_to_matrix(q_true).T
    P = (truth.interp("p_world_joints_m", cam.time_s) - truth.camera.p_world_camera_m) @ R_cw.T
    m = cam.time_s >= float(truth.static_s) + 1.0

    def depth_err_cm(c):
        e = (np.diff(np.asarray(c.p_camera_joints_m)[..., 2], axis=1) - np.diff(P[..., 2], axis=1))[m]
        return 100 * np.sqrt(np.nanmean(e ** 2, axis=0))

    pw = p.with_(camera_depth_prepass=None)
    written = depth_err_cm(_camera_depths_from_imu(session, cam, pw, pw.for_mode("fusion"), geo, "numba"))
    placed = depth_err_cm(_camera_depths_from_imu(session, cam, p, p.for_mode("fusion"), geo, "numba"))
    print("depth-difference error written / estimated pose (cm)", written, placed)
    assert np.all(placed < written), (written, placed)
