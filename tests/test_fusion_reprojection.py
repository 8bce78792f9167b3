"""The hip from the markers' reprojection through the fused chain (legtrack.fusion.reprojection)."""
from __future__ import annotations

import numpy as np
import pytest

from legtrack.camera.geometry import project, world_to_camera
from legtrack.fusion.reprojection import (_project, hip_reprojection_frames, marker_chain_offsets_world,
                                          solve_hip_reprojection)
from legtrack.io.model import CameraConfig, MarkerPlacement, MarkersConfig
from legtrack.rotations import quat_from_rotvec, quat_mul, quat_to_matrix
from legtrack.types import CameraJoints


def _cam(dist=(-0.25, 0.08, 0.001, -0.0005, 0.0)):
    # a side view 3 m away, yawed 20 deg: camera z (forward) horizontal, y down
    q_side = np.array([0.5, 0.5, 0.5, 0.5])   # camera x -> world y, y -> z (down), z -> x
    q = quat_mul(quat_from_rotvec(np.array([0.0, 0.0, np.radians(20.0)])), q_side)
    return CameraConfig(file="video.mp4", fps=30.0, width_px=1280, height_px=720, fx_px=900.0, fy_px=905.0,
                        cx_px=639.5, cy_px=359.5, distortion=np.array(dist, float), q_world_camera=q,
                        p_world_camera_m=np.array([-3.0, 0.4, -0.8]))


def _markers():
    return MarkersConfig("green", 0.05, MarkerPlacement("thigh", np.array([-0.06, 0.01, -0.07])),
                         MarkerPlacement("shank", np.array([0.05, 0.0, -0.05])),
                         MarkerPlacement("shank", np.array([0.04, 0.01, -0.04])))


def _chain(F, seed=0):
    rng = np.random.default_rng(seed)
    qt = quat_from_rotvec(rng.normal(0, 0.4, (F, 3)) + [0.0, np.pi / 2, 0.0])
    qs = quat_from_rotvec(rng.normal(0, 0.4, (F, 3)) + [0.0, np.pi / 2, 0.0])
    hip = np.array([0.0, 0.1, -0.9]) + rng.normal(0, 0.1, (F, 3))
    return qt, qs, hip


def _frames(cam, markers, qt, qs, hip, lengths=(0.44, 0.41)):
    c = marker_chain_offsets_world(qt, qs, lengths, markers)
    pw = hip[:, None, :] + c
    uv = project(world_to_camera(pw.reshape(-1, 3), cam), cam).reshape(-1, 3, 2)
    F = hip.shape[0]
    nan = np.full((F, 3, 3), np.nan)
    return CameraJoints(np.arange(F) / 30.0, nan, nan, np.full((F, 3, 3, 3), np.nan), uv)


def test_marker_offsets_are_the_chain():
    """``c_m`` against the chain written out with rotation matrices."""
    qt, qs, _ = _chain(4, seed=3)
    mk = _markers()
    c = marker_chain_offsets_world(qt, qs, (0.44, 0.41), mk)
    for f in range(4):
        Rt, Rs = quat_to_matrix(qt[f]), quat_to_matrix(qs[f])
        knee = Rt @ [-0.44, 0, 0]
        ankle = knee + Rs @ [-0.41, 0, 0]
        np.testing.assert_allclose(c[f, 0], Rt @ mk.hip.offset_m, atol=1e-12)
        np.testing.assert_allclose(c[f, 1], knee + Rs @ mk.knee.offset_m, atol=1e-12)
        np.testing.assert_allclose(c[f, 2], ankle + Rs @ mk.ankle.offset_m, atol=1e-12)


def test_projection_jacobian_finite_differences():
    rng = np.random.default_rng(1)
    X = rng.normal(0, 0.5, (20, 3)) + [0.0, 0.0, 3.0]
    _, Pi = _project(X)
    h = 1e-6
    for k in range(3):
        dX = np.zeros(3)
        dX[k] = h
        fd = (_project(X + dX)[0] - _project(X - dX)[0]) / (2 * h)
        np.testing.assert_allclose(Pi[:, :, k], fd, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("with_prior", [False, True])
def test_noise_free_chain_recovers_the_hip(with_prior):
    """A known chain projected through the lens (distortion included): the hip back to 1e-9 m,
    with or without a (wrong) depth prior, which a noise-free reprojection outweighs."""
    cam, mk = _cam(), _markers()
    qt, qs, hip = _chain(30)
    cj = _frames(cam, mk, qt, qs, hip)
    prior = hip + [0.1, 0.0, 0.0] if with_prior else None     # 10 cm off, mostly in depth here
    t, p, c = hip_reprojection_frames(cj, cam, mk, cam.q_world_camera, cam.p_world_camera_m, qt, qs, cj.time_s,
                                      (0.44, 0.41), centroid_sigma_px=1e-6, chain_var_m2=0.0, offset_var_m2=0.0,
                                      prior_p_world_hip_m=prior, prior_depth_sigma_m=0.05, iterations=6)
    np.testing.assert_allclose(p, hip, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(c) > 0)


def test_one_marker_needs_the_prior_and_takes_its_depth():
    """One marker: 2 equations, the prior supplies the depth; without it there is no hip."""
    cam, mk = _cam(dist=(0, 0, 0, 0, 0)), _markers()
    qt, qs, hip = _chain(5, seed=2)
    cj = _frames(cam, mk, qt, qs, hip)
    uv = cj.uv_px.copy()
    uv[:, 1:] = np.nan
    cj = CameraJoints(cj.time_s, cj.p_camera_joints_m, cj.p_camera_markers_m, cj.cov_camera_joints_m2, uv)
    args = (cj, cam, mk, cam.q_world_camera, cam.p_world_camera_m, qt, qs, cj.time_s, (0.44, 0.41), 0.3, 1e-5, 2.5e-5)
    _, p, _ = hip_reprojection_frames(*args)
    assert np.all(np.isnan(p))
    R = quat_to_matrix(cam.q_world_camera)
    q_true = (hip - cam.p_world_camera_m) @ R
    prior_c = q_true * [1.0, 1.0, 1.05]                       # 5 % too deep
    prior_w = prior_c @ R.T + cam.p_world_camera_m
    _, p, c = hip_reprojection_frames(*args, prior_p_world_hip_m=prior_w, prior_depth_sigma_m=0.05)
    q = (p - cam.p_world_camera_m) @ R
    np.testing.assert_allclose(q[:, 2], prior_c[:, 2], rtol=1e-6)    # the prior's depth
    d = (marker_chain_offsets_world(qt, qs, (0.44, 0.41), mk) @ R)[:, 0]
    X, X_true = q + d, q_true + d                                      # the hip marker on its ray
    np.testing.assert_allclose(X[:, :2] / X[:, 2:], X_true[:, :2] / X_true[:, 2:], atol=1e-9)
    assert np.all(np.isfinite(c)) and np.all(np.sqrt(c[:, 2, 2]) < 0.05)


def test_covariance_matches_the_scatter():
    """The Gauss-Newton covariance against the scatter of 2000 noisy solutions (one frame
    repeated): depth sd within 10 %."""
    rng = np.random.default_rng(5)
    F = 2000
    d = np.broadcast_to(np.array([[0.0, 0.0, -0.07], [0.05, 0.44, -0.05], [0.1, 0.85, -0.04]]), (F, 3, 3))
    q = np.array([0.1, -0.2, 3.0])
    X = q + d
    sigma = 0.5 / 900.0
    u = X[..., :2] / X[..., 2:] + sigma * rng.standard_normal((F, 3, 2))
    cov = np.broadcast_to(sigma ** 2 * np.eye(2), (F, 3, 2, 2))
    qh, c = solve_hip_reprojection(u, cov, d, np.zeros(3), np.full(F, np.nan), np.full(F, np.nan))
    sd_pred = np.sqrt(np.median(c[:, 2, 2]))
    sd_obs = np.std(qh[:, 2])
    assert abs(sd_obs / sd_pred - 1) < 0.1
    assert abs(np.mean(qh[:, 2]) - 3.0) < 3 * sd_obs / np.sqrt(F) + 1e-3


@pytest.mark.parametrize("how", ["markers", "scale"])
def test_chain_depths_move_markers_along_their_rays(how):
    """Camera markers 6 % too deep (the area depths' common error): with a noise-free chain
    the markers ('markers': each; 'scale': the frame's common factor, exact here) come back
    to their true depths, their image points unchanged, the joints moved with them."""
    from legtrack.fusion.reprojection import camera_with_chain_depths
    cam, mk = _cam(), _markers()
    qt, qs, hip = _chain(12, seed=4)
    cj = _frames(cam, mk, qt, qs, hip)
    R = quat_to_matrix(cam.q_world_camera)
    pm_true = (hip[:, None, :] + marker_chain_offsets_world(qt, qs, (0.44, 0.41), mk) - cam.p_world_camera_m) @ R
    pj_true = pm_true + np.array([0.0, 0.0, 0.07])            # any joint offset from its marker
    cov = np.broadcast_to(np.diag([1e-6, 1e-6, 4e-3]), (12, 3, 3, 3)).copy()
    seen = CameraJoints(cj.time_s, 1.06 * pj_true, 1.06 * pm_true, cov, cj.uv_px)
    out = camera_with_chain_depths(seen, cam, mk, cam.q_world_camera, cam.p_world_camera_m, qt, qs, cj.time_s,
                                   (0.44, 0.41), 1e-6, 0.0, 0.0, how=how)
    np.testing.assert_allclose(out.p_camera_markers_m, pm_true, atol=1e-9)
    np.testing.assert_allclose(out.p_camera_joints_m, 1.06 * pj_true - 0.06 * pm_true, atol=1e-9)
    np.testing.assert_array_equal(out.cov_camera_joints_m2, cov)
    np.testing.assert_array_equal(out.uv_px, cj.uv_px)


def test_chain_offsets_put_the_joints_where_the_chain_does():
    """The camera removes the marker offsets with the segment's lateral axis taken from the
    image (:func:`legtrack.camera.geometry.joints_from_markers`, the optical axis), off by the
    camera's yaw (20 deg here): its joints are centimetres off. With the offsets turned by a
    noise-free chain the joints are the chain's to 1e-9 m, the markers unchanged."""
    from legtrack.camera.geometry import joints_from_markers
    from legtrack.fusion.reprojection import camera_with_chain_depths
    cam, mk = _cam(), _markers()
    F = 12
    qt, qs, hip = _chain(F, seed=6)
    cj = _frames(cam, mk, qt, qs, hip)
    R = quat_to_matrix(cam.q_world_camera)
    c = marker_chain_offsets_world(qt, qs, (0.44, 0.41), mk)
    pm_true = (hip[:, None, :] + c - cam.p_world_camera_m) @ R
    lt = np.einsum("fij,j->fi", quat_to_matrix(qt), [-0.44, 0.0, 0.0])
    ls = np.einsum("fij,j->fi", quat_to_matrix(qs), [-0.41, 0.0, 0.0])
    pj_true = (np.stack([hip, hip + lt, hip + lt + ls], axis=1) - cam.p_world_camera_m) @ R
    pj_cam = np.stack([joints_from_markers(pm_true[f], mk, "right")[0] for f in range(F)])
    assert np.sqrt(np.mean(np.sum((pj_cam - pj_true) ** 2, axis=-1))) > 0.01     # the camera's own: > 1 cm off
    cov = np.broadcast_to(np.diag([1e-6, 1e-6, 4e-3]), (F, 3, 3, 3)).copy()
    seen = CameraJoints(cj.time_s, pj_cam, pm_true, cov, cj.uv_px)
    args = (seen, cam, mk, cam.q_world_camera, cam.p_world_camera_m, qt, qs, cj.time_s, (0.44, 0.41), 1e-6, 0.0, 0.0)
    out = camera_with_chain_depths(*args, joint_offsets_from_chain=True)
    np.testing.assert_allclose(out.p_camera_joints_m, pj_true, atol=1e-9)
    np.testing.assert_allclose(out.p_camera_markers_m, pm_true, atol=1e-9)
    kept = camera_with_chain_depths(*args)                                       # the camera's offsets kept
    np.testing.assert_allclose(kept.p_camera_joints_m, pj_cam, atol=1e-9)
    # the camera's own depths (the joint refinement's) with the same offsets: here the true joints
    from legtrack.fusion.reprojection import own_depths_chain_offsets
    np.testing.assert_allclose(own_depths_chain_offsets(seen, out).p_camera_joints_m, pj_true, atol=1e-9)


def test_the_default_prior_does_not_pull_a_solved_depth():
    """Three markers fix the depth; a camera hip depth 30 cm off (a marker area's error at
    range) as the prior with the default sigma moves the noise-free hip by < 1 mm; a
    one-marker frame's hip then lies on its ray with a depth sd that covers the 30 cm."""
    from legtrack.fusion.params import FusionParams
    p = FusionParams.default()
    cam, mk = _cam(), _markers()
    qt, qs, hip = _chain(20, seed=7)
    cj = _frames(cam, mk, qt, qs, hip)
    R = quat_to_matrix(cam.q_world_camera)
    q_true = (hip - cam.p_world_camera_m) @ R
    prior_w = (q_true + [0.0, 0.0, 0.3]) @ R.T + cam.p_world_camera_m
    args = (cam, mk, cam.q_world_camera, cam.p_world_camera_m, qt, qs, cj.time_s, (0.44, 0.41),
            p.hip_centroid_sigma_px, p.hip_reprojection_chain_var_m2, p.hip_offset_var_m2)
    _, ph, _ = hip_reprojection_frames(cj, *args, prior_p_world_hip_m=prior_w,
                                       prior_depth_sigma_m=p.hip_depth_prior_sigma_m)
    assert np.max(np.linalg.norm(ph - hip, axis=1)) < 1e-3
    uv = cj.uv_px.copy()
    uv[:, 1:] = np.nan
    one = CameraJoints(cj.time_s, cj.p_camera_joints_m, cj.p_camera_markers_m, cj.cov_camera_joints_m2, uv)
    _, p1, c1 = hip_reprojection_frames(one, *args, prior_p_world_hip_m=prior_w,
                                        prior_depth_sigma_m=p.hip_depth_prior_sigma_m)
    e = p1 - hip
    nis = np.einsum("fi,fij,fj->f", e, np.linalg.inv(c1), e)
    assert np.all(nis < 1.0)            # the 30 cm is within the stated uncertainty


def test_depth_outliers_is_the_relative_gate():
    from legtrack.fusion.reprojection import depth_outliers
    z0 = np.array([2.0, 2.0, 2.0, 2.0, np.nan, 2.0])
    z = np.array([2.6, 2.8, 1.4, 1.2, 5.0, np.nan])
    np.testing.assert_array_equal(depth_outliers(z, z0, 0.35), [False, True, False, True, False, False])
    assert not depth_outliers(z, z0, np.inf).any()


def test_a_pair_labelled_as_another_fails_the_depth_gate():
    """Two markers seen, the knee's centroid in the ankle's slot (the camera's labels shifted
    by a missed marker): the chain's hip-ankle separation stands for the image's hip-knee one,
    so the reprojection puts the hip at a depth scaled by ~2 (known answer: > 35 % off a prior
    at the true depth); the default gate drops exactly those frames and keeps the others exact."""
    from legtrack.fusion import FusionParams
    cam, mk = _cam(dist=(0, 0, 0, 0, 0)), _markers()
    qt, qs, hip = _chain(40, seed=4)
    qt = quat_from_rotvec(np.tile([0.0, np.pi / 2, 0.0], (40, 1)) + 0.1 * np.sin(np.arange(40))[:, None] * [0, 0, 1])
    qs = quat_from_rotvec(np.tile([0.0, np.pi / 2, 0.0], (40, 1)) - 0.3 * np.sin(np.arange(40))[:, None] * [0, 0, 1])
    cj = _frames(cam, mk, qt, qs, hip)
    uv = cj.uv_px.copy()
    wrong = np.arange(40) % 4 == 1
    uv[wrong, 2] = uv[wrong, 1]                       # the knee's centroid called the ankle's
    uv[wrong, 1] = np.nan
    right = np.arange(40) % 4 == 3
    uv[right, 1] = np.nan                             # the knee missed, the others labelled right
    cj = CameraJoints(cj.time_s, cj.p_camera_joints_m, cj.p_camera_markers_m, cj.cov_camera_joints_m2, uv)
    args = (cj, cam, mk, cam.q_world_camera, cam.p_world_camera_m, qt, qs, cj.time_s, (0.44, 0.41), 1e-6, 0.0, 0.0)
    R = quat_to_matrix(cam.q_world_camera)
    z_true = ((hip - cam.p_world_camera_m) @ R)[:, 2]
    _, p_open, _ = hip_reprojection_frames(*args, prior_p_world_hip_m=hip, prior_depth_sigma_m=1.0)
    z_open = ((p_open - cam.p_world_camera_m) @ R)[:, 2]
    assert np.all(np.abs(z_open[wrong] / z_true[wrong] - 1) > 0.35)          # what the gate is for
    gate = FusionParams.default().hip_depth_gate
    _, p, c = hip_reprojection_frames(*args, prior_p_world_hip_m=hip, prior_depth_sigma_m=1.0, depth_gate=gate)
    assert np.all(np.isnan(p[wrong])) and np.all(np.isnan(c[wrong]))
    np.testing.assert_allclose(p[~wrong], hip[~wrong], atol=1e-6)


def test_numba_solver_equals_the_numpy_reference():
    """Both backends of the reprojection solve frame by frame alike (to round-off) on noisy
    frames with markers missing: three, two and one marker, with and without the depth
    prior, the unsolvable ones NaN in both, and a frame behind the camera NaN in both."""
    rng = np.random.default_rng(11)
    F = 400
    d = np.array([[0.0, 0.0, -0.07], [0.05, 0.44, -0.05], [0.1, 0.85, -0.04]]) + rng.normal(0, 0.03, (F, 3, 3))
    q = np.array([0.1, -0.2, 3.0]) + rng.normal(0, 0.3, (F, 3))
    q[7, 2] = -3.0                                                   # behind the camera
    X = q[:, None, :] + d
    u = X[..., :2] / X[..., 2:] + 1e-3 * rng.standard_normal((F, 3, 2))
    u[rng.random((F, 3)) < 0.3] = np.nan
    J = rng.normal(0, 1e-3, (F, 3, 2, 2))
    cov = J @ np.swapaxes(J, -1, -2) + 1e-7 * np.eye(2)
    z0 = np.where(rng.random(F) < 0.5, q[:, 2] + rng.normal(0, 0.1, F), np.nan)
    v0 = np.full(F, 0.01)
    var3d = np.array([1e-5, 2e-5, 3e-5])
    qa, ca = solve_hip_reprojection(u, cov, d, var3d, z0, v0, backend="numba")
    qb, cb = solve_hip_reprojection(u, cov, d, var3d, z0, v0, backend="numpy")
    n_seen = np.sum(np.all(np.isfinite(u), axis=-1), axis=1)
    assert np.array_equal(np.isnan(qa), np.isnan(qb)) and np.array_equal(np.isnan(ca), np.isnan(cb))
    assert np.isnan(qa[7]).all() and not np.isnan(qb[n_seen == 3]).all()
    assert {1, 2, 3} <= set(n_seen[np.isfinite(qa[:, 0])])
    np.testing.assert_allclose(qa, qb, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ca, cb, rtol=1e-9, atol=1e-15)


def test_gate_refers_a_knee_and_ankle_frame_to_the_hip():
    """Without the hip marker the gate's reference is the hip depth the knee marker implies
    through the chain, not the knee's own depth: rightly labelled knee+ankle frames of a thigh
    flexed toward a near frontal camera (its extent along the optical axis ~25 % of the depth)
    are kept."""
    import dataclasses

    from legtrack.fusion.reprojection import camera_with_chain_depths

    cam0, mk = _cam(dist=(0, 0, 0, 0, 0)), _markers()
    cam = dataclasses.replace(cam0, q_world_camera=np.array([0.5, 0.5, 0.5, 0.5]),
                              p_world_camera_m=np.array([-1.6, 0.0, -0.9]))    # camera z = world x
    F = 20
    flex = np.radians(np.linspace(0, 70, F))
    qt = quat_from_rotvec(np.c_[np.zeros(F), np.pi / 2 - flex, np.zeros(F)])
    qs = quat_from_rotvec(np.tile([0.0, np.pi / 2, 0.0], (F, 1)))
    L = (0.44, 0.41)
    hip = np.tile([0.0, 0.0, -0.9], (F, 1))
    pm_w = hip[:, None] + marker_chain_offsets_world(qt, qs, L, mk)
    knee = hip + quat_to_matrix(qt) @ [-L[0], 0, 0]
    ankle = knee + quat_to_matrix(qs) @ [-L[1], 0, 0]
    pj_w = np.stack([hip, knee, ankle], 1)
    pm_c = world_to_camera(pm_w.reshape(-1, 3), cam).reshape(F, 3, 3)
    pj_c = world_to_camera(pj_w.reshape(-1, 3), cam).reshape(F, 3, 3)
    uv = project(pm_c.reshape(-1, 3), cam).reshape(F, 3, 2)
    cov = np.tile(1e-4 * np.eye(3), (F, 3, 1, 1))
    for a in (pm_c, pj_c, uv, cov):
        a[:, 0] = np.nan                                  # the hip marker hidden
    cj = CameraJoints(np.arange(F) / 30.0, pj_c, pm_c, cov, uv)
    knee_extent = np.abs(pj_c[:, 1, 2] - world_to_camera(hip, cam)[:, 2]) / world_to_camera(hip, cam)[:, 2]
    assert knee_extent.max() > 0.2                        # the old reference (the knee's depth) fails the gate
    out = camera_with_chain_depths(cj, cam, mk, cam.q_world_camera, cam.p_world_camera_m, qt, qs, cj.time_s, L,
                                   1.0, 1e-6, 0.0, 1.0, depth_gate=0.2)
    assert np.all(np.isfinite(out.uv_px[:, 1:]))
    np.testing.assert_allclose(out.p_camera_joints_m[:, 1:], pj_c[:, 1:], atol=1e-4)
