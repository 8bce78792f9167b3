"""Kinematic chain: joint positions, hip from the reference and from the camera."""
from __future__ import annotations

import numpy as np

from legtrack.io import Reference, ReferenceConfig
from legtrack.fusion.chain import hip_camera_frames, hip_from_camera, hip_from_reference, interp_points, joint_positions
from legtrack.rotations import quat_from_axis_angle, quat_from_rotvec, quat_rotate, quat_to_matrix
from legtrack.types import CameraJoints


def test_standing_leg_points_down_in_ned():
    # Segment x from distal to proximal joint: a vertical leg has x = up = -z (NED).
    # q_world_segment for a standing leg: rotate segment x onto world -z.
    q = quat_from_rotvec([0.0, np.pi / 2, 0.0])       # R_y(+90 deg): segment x -> world -z (up)
    assert np.allclose(quat_rotate(q, [1.0, 0.0, 0.0]), [0.0, 0.0, -1.0])
    hip = np.array([[1.0, 2.0, -0.9]])
    p = joint_positions(hip, q[None], q[None], 0.42, 0.43)
    np.testing.assert_allclose(p[0, 1], [1.0, 2.0, -0.48], atol=1e-12)     # knee 0.42 m below
    np.testing.assert_allclose(p[0, 2], [1.0, 2.0, -0.05], atol=1e-12)     # ankle another 0.43 m


def test_knee_flexion_moves_the_ankle_backwards():
    # Thigh vertical, shank flexed 90 deg about the segment z axis (left), right leg walking north.
    q_t = quat_from_rotvec([0.0, np.pi / 2, 0.0])       # segment x -> world -z ... (R_y(+90) x = -z)
    assert np.allclose(quat_rotate(q_t, [1, 0, 0]), [0, 0, -1], atol=1e-12)
    flex = quat_from_axis_angle([0.0, 0.0, 1.0], -np.pi / 2)
    q_s = quat_rotate_comp(q_t, flex)
    p = joint_positions(np.zeros((1, 3)), q_t[None], q_s[None], 0.4, 0.5)
    shank_vec = p[0, 2] - p[0, 1]
    assert abs(np.linalg.norm(shank_vec) - 0.5) < 1e-12
    assert abs(shank_vec[2]) < 1e-12                     # horizontal after 90 deg


def quat_rotate_comp(a, b):
    from legtrack.rotations import quat_mul
    return quat_mul(a, b)


def test_hip_from_reference_maps_to_world_and_interpolates():
    q_wr = quat_from_rotvec([0.0, 0.0, 0.7])
    p_wr = np.array([1.0, -2.0, 0.5])
    t = np.arange(0.0, 1.0, 0.01)
    hip_w = np.column_stack([np.sin(t), np.cos(t), 0.1 * t])
    pts_w = np.repeat(hip_w[:, None, :], 3, axis=1)
    R = quat_to_matrix(q_wr)
    pts_r = (pts_w - p_wr) @ R          # reference frame: R^T (p - p0)
    pts_r[50:53, 0] = np.nan            # a gap of 3 samples (0.04 s) in the hip
    ref = Reference(t, pts_r)
    cfg = ReferenceConfig("reference.csv", q_wr, p_wr)
    t_out = np.array([0.105, 0.515, 0.2])
    h = hip_from_reference(ref, cfg, t_out, max_gap_s=0.1)
    np.testing.assert_allclose(h[[0, 2]], np.column_stack([np.sin(t_out), np.cos(t_out), 0.1 * t_out])[[0, 2]],
                               atol=1e-4)
    assert np.all(np.isfinite(h[1]))
    h2 = hip_from_reference(ref, cfg, t_out, max_gap_s=0.02)  # the gap is longer than allowed
    assert np.all(np.isnan(h2[1])) and np.all(np.isfinite(h2[0]))


def test_interp_points_is_nan_outside_and_across_gaps():
    t = np.array([0.0, 1.0, 2.0, 5.0])
    p = np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2], [5, 5, 5]], float)
    out = interp_points(t, p, np.array([0.5, 3.0, 6.0, -0.2]), max_gap_s=1.5)
    np.testing.assert_allclose(out[0], 0.5)
    assert np.all(np.isnan(out[1])) and np.all(np.isnan(out[2]))
    np.testing.assert_allclose(out[3], 0.0)              # within half a gap of the first sample


def test_hip_gls_uses_all_markers_and_reduces_depth_noise():
    rng = np.random.default_rng(0)
    F = 400
    q_wc = quat_from_rotvec([0.3, -0.2, 1.1])
    p_wc = np.array([0.5, -2.0, -0.6])
    R_wc = quat_to_matrix(q_wc)
    q_t = np.tile(quat_from_rotvec([0.0, 1.5, 0.1]), (F, 1))
    q_s = np.tile(quat_from_rotvec([0.2, 1.2, 0.0]), (F, 1))
    hip_w = np.tile([0.1, 0.2, -0.9], (F, 1))
    joints_w = joint_positions(hip_w, q_t, q_s, 0.42, 0.43)
    joints_c = (joints_w - p_wc) @ R_wc                       # camera frame
    sig = np.array([0.003, 0.003, 0.04])                      # depth (camera z) is noisy
    meas = joints_c + sig * rng.standard_normal(joints_c.shape)
    cov = np.zeros((F, 3, 3, 3))
    cov[..., [0, 1, 2], [0, 1, 2]] = sig ** 2
    cam = CameraJoints(np.arange(F) / 30.0, meas, meas.copy(), cov, np.full((F, 3, 2), np.nan))
    t_f, hip_gls, cov_gls = hip_camera_frames(cam, q_wc, p_wc, q_t, q_s, np.arange(F) / 30.0, (0.42, 0.43),
                                              orientation_var_m2=0.0)
    hip_one = hip_from_camera(cam, q_wc, p_wc, np.arange(F) / 30.0)
    e_gls = np.sqrt(np.mean(np.sum((hip_gls - hip_w) ** 2, axis=1)))
    e_one = np.sqrt(np.mean(np.sum((hip_one - hip_w) ** 2, axis=1)))
    assert e_gls < 0.7 * e_one                               # ~1/sqrt(3) of the single marker
    # predicted covariance matches the scatter (depth axis in the world)
    d_c = (hip_gls - hip_w) @ R_wc
    assert 0.7 < np.std(d_c[:, 2]) / (0.04 / np.sqrt(3)) < 1.3
    # a missing knee marker: the frame still has a hip from the other two
    meas[5, 1] = np.nan
    cov[5, 1] = np.nan
    cam2 = CameraJoints(cam.time_s, meas, meas.copy(), cov, cam.uv_px)
    _, h2, _ = hip_camera_frames(cam2, q_wc, p_wc, q_t, q_s, cam.time_s, (0.42, 0.43))
    assert np.all(np.isfinite(h2[5]))


def test_hip_smoother_kernel_matches_numpy_and_beats_the_raw_camera():
    from legtrack.fusion.hip import smooth_hip
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 6.0, 0.01)
    p_true = np.column_stack([0.05 * np.sin(2 * np.pi * 0.9 * t), 0.02 * np.cos(2 * np.pi * 1.8 * t),
                              -0.9 + 0.02 * np.sin(2 * np.pi * 1.8 * t)])
    a_true = np.column_stack([-(2 * np.pi * 0.9) ** 2 * p_true[:, 0], -(2 * np.pi * 1.8) ** 2 * p_true[:, 1],
                              -(2 * np.pi * 1.8) ** 2 * (p_true[:, 2] + 0.9)])
    a_meas = a_true + 0.1 * rng.standard_normal(a_true.shape)
    tc = np.arange(0.005, 6.0, 1 / 30)
    sig = np.array([0.004, 0.03, 0.004])
    pc_true = np.column_stack([np.interp(tc, t, p_true[:, k]) for k in range(3)])
    pc = pc_true + sig * rng.standard_normal(pc_true.shape)
    pc[40:45] = np.nan
    cc = np.tile(np.diag(sig ** 2), (tc.shape[0], 1, 1))
    a = smooth_hip(t, a_meas, tc, pc, cc, 0.05, 1e-6, 16.0, backend="numba")
    b = smooth_hip(t, a_meas, tc, pc, cc, 0.05, 1e-6, 16.0, backend="numpy")
    np.testing.assert_allclose(a, b, atol=1e-9)
    e_s = np.sqrt(np.mean((a[50:] - p_true[50:]) ** 2, axis=0))
    e_c = np.sqrt(np.nanmean((pc[5:] - pc_true[5:]) ** 2, axis=0))
    assert e_s[1] < 0.5 * e_c[1], (e_s, e_c)          # the noisy (depth-like) axis


def test_joint_refinement_trusts_the_camera_across_the_image_and_the_chain_in_depth():
    from legtrack.fusion.chain import refine_joints_with_camera
    F = 60
    t_f = np.arange(F) / 30.0
    t = np.arange(0.0, t_f[-1], 0.01)
    q_wc = quat_from_rotvec([0.2, 0.1, 0.4])
    p_wc = np.array([0.3, -2.0, -0.5])
    R_wc = quat_to_matrix(q_wc)
    truth = np.tile([0.1, 0.2, -0.1], (t.shape[0], 1))
    chain_err_c = np.array([0.01, -0.01, 0.002])                  # camera frame: in-plane chain error
    chain = truth + chain_err_c @ R_wc.T
    joints = np.repeat(chain[:, None, :], 3, axis=1)
    cam_c = np.tile((truth[0] - p_wc) @ R_wc, (F, 1))
    cam_c[:, 2] += 0.03                                            # camera depth bias
    P = np.repeat(cam_c[:, None, :], 3, axis=1)
    C = np.zeros((F, 3, 3, 3))
    C[..., [0, 1, 2], [0, 1, 2]] = np.array([0.002, 0.002, 0.04]) ** 2
    cam = CameraJoints(t_f, P, P.copy(), C, np.full((F, 3, 2), np.nan))
    out = refine_joints_with_camera(t, joints, cam, q_wc, p_wc, chain_var_m2=0.005 ** 2, joints=(2,))
    err_c = (out[:, 2] - truth) @ R_wc
    assert np.all(np.abs(err_c[:, :2]) < 0.003)                   # image plane pulled to the camera
    assert np.all(np.abs(err_c[:, 2] - 0.002) < 0.001)            # depth stays with the chain
    np.testing.assert_array_equal(out[:, :2], joints[:, :2])      # hip and knee untouched
