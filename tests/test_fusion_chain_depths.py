"""Camera depths from the chain (docs/model.md, section 7a): the IMU-only result passed in
gives the same fusion; the standing gravity's mounting tilt, or a first run's mountings, put
the depths where the true geometry puts them; the chain-depth variance against sampled
mounting and camera-pose errors."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from legtrack.fusion import FusionGeometry, FusionParams, run_fusion
from legtrack.fusion import model as M
from legtrack.fusion.batch import _camera_depths_from_imu, _prepass_estimates, standing_tilt_theta
from legtrack.fusion.reprojection import chain_depth_variance
from legtrack.rotations import quat_from_rotvec, quat_mul, quat_to_matrix

MISALIGNMENT_DEG = 4.0


@pytest.fixture(scope="module")
def misaligned(simulated):
    """Clean 8 s run in place, IMUs 4 deg (per axis, random) off the written mounting,
    camera joints synthesised with 2 cm depth noise; the true camera pose."""
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    path = simulated("run", duration_s=8.0, realism="clean", seed=8, render_video=False, static_s=1.5,
                     misalignment_deg=MISALIGNMENT_DEG)
    truth, session = read_truth(path), read_session(path)
    # written without video: the camera model (intrinsics, lens) of the truth in session.config
    session = dataclasses.replace(session, config=dataclasses.replace(session.config, camera=truth.camera))
    cam = synthesize_camera_joints(truth, sigma_px=0.5, sigma_depth_m=0.02, seed=1)
    c = truth.camera
    geo = dataclasses.replace(FusionGeometry.from_session(session), q_world_camera=c.q_world_camera,
                              p_world_camera_m=c.p_world_camera_m)
    return session, truth, cam, geo


def test_the_imu_only_result_passed_in_gives_the_same_fusion(misaligned):
    session, truth, cam, geo = misaligned
    p = FusionParams.default()
    imu = run_fusion(session, None, "imu", p, geometry=geo)          # hip from the reference, as the pipeline
    a = run_fusion(session, cam, "fusion", p, geometry=geo)
    b = run_fusion(session, cam, "fusion", p, geometry=geo, imu=imu)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.p_world_joints_m, b.p_world_joints_m)
    # ... and the pre-pass too
    pp = p.with_(camera_depth_prepass="scale")
    c = run_fusion(session, cam, "fusion", pp, geometry=geo)
    d = run_fusion(session, cam, "fusion", pp, geometry=geo, imu=imu)
    np.testing.assert_array_equal(c.p_world_joints_m, d.p_world_joints_m)
    # a result of another mode is refused, not silently used as the chain
    from legtrack.errors import UsageError
    with pytest.raises(UsageError, match="expected this session's IMU-only result"):
        run_fusion(session, cam, "fusion", p, geometry=geo, imu=a)


def _depth_difference_errors_cm(cam_new, truth, q_world_camera, p_world_camera_m):
    """RMS error (cm) of the knee-hip and ankle-knee depth differences against the truth."""
    R_cw = quat_to_matrix(q_world_camera).T
    P = (truth.interp("p_world_joints_m", cam_new.time_s) - p_world_camera_m) @ R_cw.T
    z_true = np.diff(P[..., 2], axis=1)
    z = np.diff(np.asarray(cam_new.p_camera_joints_m)[..., 2], axis=1)
    m = cam_new.time_s >= float(truth.static_s) + 0.5
    e = (z - z_true)[m]
    e = e[np.all(np.isfinite(e), axis=1)]
    return 100 * np.sqrt(np.mean(e ** 2, axis=0))


def _long_axis_tilts_deg(q_segment0_segment, q_written, q_true):
    """``t_y`` (deg) of the long axis: turned by ``q_segment0_segment`` from the written
    mounting (estimated), and the simulated one, in the written segment frame."""
    est = quat_to_matrix(q_segment0_segment)[:, 0]
    true = quat_to_matrix(q_written) @ (quat_to_matrix(q_true).T @ np.array([1.0, 0.0, 0.0]))
    return float(np.degrees(-est[2])), float(np.degrees(-true[2]))


def test_the_standing_gravity_gives_the_out_of_plane_mounting_tilt(misaligned):
    session, truth, cam, geo = misaligned
    theta = standing_tilt_theta(session, geo)
    assert theta.shape == (2, M.NM) and np.all(theta[:, 1] == 0)
    q_s0s = M.q_segment0_segment(theta)
    for k, seg in enumerate(("thigh", "shank")):
        est, true = _long_axis_tilts_deg(q_s0s[k], geo.q_segment_sensor[k],
                                         np.asarray(getattr(truth, f"q_segment_sensor_{seg}"), float))
        assert abs(est - true) < 0.5, (seg, est, true)
        assert abs(quat_to_matrix(q_s0s[k])[1, 0]) < 1e-12         # only t_y: no turn about z
    assert any(abs(_long_axis_tilts_deg(np.array([1.0, 0, 0, 0]), geo.q_segment_sensor[k],
                                        np.asarray(getattr(truth, f"q_segment_sensor_{seg}"), float))[1]) > 1.0
               for k, seg in enumerate(("thigh", "shank")))          # there is a tilt to find
    # no still start: no tilt
    assert standing_tilt_theta(session, geo, window_s=(-2.0, -1.0)) is None
    # a still window whose long axis is not near the vertical (here: the thigh's written
    # mounting turned by 60 deg, as a seated pause would read): not a standing one, no tilt
    q_turned = np.array(geo.q_segment_sensor, float).copy()
    q_turned[0] = quat_mul(quat_from_rotvec(np.radians([0.0, 60.0, 0.0])), q_turned[0])
    assert standing_tilt_theta(session, dataclasses.replace(geo, q_segment_sensor=q_turned)) is None
    q_turned[0] = quat_mul(quat_from_rotvec(np.radians([0.0, 10.0, 0.0])), np.array(geo.q_segment_sensor[0], float))
    assert standing_tilt_theta(session, dataclasses.replace(geo, q_segment_sensor=q_turned)) is not None


def test_mountings_put_the_depths_where_the_geometry_does(misaligned):
    session, truth, cam, geo = misaligned
    p0 = FusionParams.default().with_(camera_depth_tilt_from_gravity=False)
    plain = _camera_depths_from_imu(session, cam, p0, p0.for_mode("fusion"), geo, "numba")
    e_plain = _depth_difference_errors_cm(plain, truth, geo.q_world_camera, geo.p_world_camera_m)
    assert e_plain.max() > 1.0, e_plain               # the written mounting's error is in the depths ...
    for kw in ({"camera_depth_tilt_from_gravity": True}, {"camera_depth_prepass": "scale"}):
        p1 = p0.with_(**kw)
        turned = _camera_depths_from_imu(session, cam, p1, p1.for_mode("fusion"), geo, "numba")
        e_turned = _depth_difference_errors_cm(turned, truth, geo.q_world_camera, geo.p_world_camera_m)
        assert e_turned.max() < 0.6 * e_plain.max(), (kw, e_plain, e_turned)   # ... and mostly gone
        assert np.all(e_turned < e_plain + 0.05), (kw, e_plain, e_turned)
    # the first run's estimates: no camera-pose states, so the pose as given
    p1 = p0.with_(camera_depth_prepass="scale")
    q_s0s, q_wc, sd_mount, sd_pose = _prepass_estimates(session, cam, p1, p1.for_mode("fusion"), geo, "numba",
                                                        None)
    np.testing.assert_array_equal(q_wc, geo.q_world_camera)
    assert np.all(sd_pose == 0) and np.all(sd_mount > 0)


def test_chain_depth_variance_matches_sampled_errors():
    rng = np.random.default_rng(3)
    F, L = 5, (0.44, 0.41)
    t = np.arange(F, dtype=float)
    q_th = quat_from_rotvec(rng.normal(0, 0.6, (F, 3)))
    q_sh = quat_from_rotvec(rng.normal(0, 0.6, (F, 3)))
    q_wc = quat_from_rotvec([0.3, -1.2, 0.2])
    sd_m = np.array([[0.02, 0.03], [0.04, 0.01]])
    sd_p = np.array([0.01, 0.02, 0.015])
    var = chain_depth_variance(t, q_wc, t, q_th, q_sh, L, sd_m, sd_p)
    assert var.shape == (F, 3) and np.all(var[:, 0] == 0)
    # sample: mountings turn the segments (q_world_segment q_segment0_segment), the pose
    # error turns the camera (R_world_camera = R(delta) R_world_camera_written)
    n = 20000
    z = np.zeros((n, F, 3))
    for i in range(F):
        th = rng.normal(0, 1, (n, 2, 2)) * sd_m * 1e-2          # small: the linearisation's regime
        dl = rng.normal(0, 1, (n, 3)) * sd_p * 1e-2
        qt = quat_mul(np.broadcast_to(q_th[i], (n, 4)), M.q_segment0_segment(th[:, 0]))
        qs = quat_mul(np.broadcast_to(q_sh[i], (n, 4)), M.q_segment0_segment(th[:, 1]))
        knee = -L[0] * quat_to_matrix(qt)[:, :, 0]
        ankle = knee - L[1] * quat_to_matrix(qs)[:, :, 0]
        R_cw = np.swapaxes(quat_to_matrix(quat_mul(M.q_camera_pose_correction(dl), np.broadcast_to(q_wc, (n, 4)))),
                           1, 2)                # (n, 3, 3) world -> camera
        z[:, i, 1] = np.einsum("nj,nj->n", R_cw[:, 2], knee)
        z[:, i, 2] = np.einsum("nj,nj->n", R_cw[:, 2], ankle)
    np.testing.assert_allclose(z.var(axis=0)[:, 1:] / 1e-4, var[:, 1:], rtol=0.05)
