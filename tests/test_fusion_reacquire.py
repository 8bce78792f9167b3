"""The camera's return after a loss (legtrack.fusion.reacquire, docs/model.md "The camera's
return"): the events found, the orientation covariance widened, and a lab session back on
the track it has without the loss 1 s after the markers return."""
from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from legtrack.fusion import FusionGeometry, FusionParams, run_fusion
from legtrack.fusion.layout import EV_CAMERA, EV_THIGH
from legtrack.fusion.reacquire import camera_returns, widen_orientation
from legtrack.rotations import quat_from_rotvec, quat_mul


def test_camera_returns_are_the_first_frames_with_a_vector_after_a_loss():
    # camera events at 0, 0.1, 0.2 (no vector), 0.3 (no vector), 1.0, 1.1; an IMU event between
    t = np.array([0.0, 0.05, 0.1, 0.2, 0.3, 1.0, 1.1])
    typ = np.array([EV_CAMERA, EV_THIGH, EV_CAMERA, EV_CAMERA, EV_CAMERA, EV_CAMERA, EV_CAMERA])
    idx = np.array([0, 0, 1, 2, 3, 4, 5])
    kind = np.array([1, 1, 0, 0, 3, 1])
    ev, gap = camera_returns(t, typ, idx, kind, 0.5)
    assert ev.tolist() == [5] and np.allclose(gap, [0.9])
    assert camera_returns(t, typ, idx, kind, 1.0)[0].shape == (0,)


def test_widened_orientation_is_the_covariance_of_a_small_world_rotation():
    rng = np.random.default_rng(3)
    q0 = quat_from_rotvec(np.array([0.4, -0.9, 0.3]))
    q1 = quat_from_rotvec(np.array([-1.2, 0.2, 0.5]))
    x = np.zeros(24)
    x[6:10], x[16:20] = q0, q1
    P = np.zeros((24, 24))
    var = np.radians(2.0) ** 2
    widen_orientation(x, P, 2, var)
    # known answer: the quaternions turned by world rotations drawn from N(0, var I3)
    d = rng.normal(0.0, np.sqrt(var), (40000, 3))
    for o, q in ((6, q0), (16, q1)):
        qs = quat_mul(quat_from_rotvec(d), np.broadcast_to(q, (d.shape[0], 4)))
        C = np.cov(qs.T)
        assert np.allclose(P[o:o + 4, o:o + 4], C, atol=2e-2 * np.max(np.abs(C)))
        assert abs(q @ P[o:o + 4, o:o + 4] @ q) < 1e-15       # tangent to the unit sphere
    keep = np.ones(24, bool)
    keep[6:10] = keep[16:20] = False
    assert np.all(P[keep] == 0) and np.all(P[6:10, 16:20] == 0)


@pytest.mark.slow
def test_lab_session_is_back_to_its_no_loss_track_after_the_return(simulated):
    """Lab walking in place (the design of bench/gait_hip.py, tuning seed 11): every marker
    hidden 12-22 s. With the raw samples in the loss and without the widening, the ankle is
    0.7 cm (RMS) from the same session tracked without the loss 1-1.5 s after the return (the
    hip 0.3 cm); with the split filter's orientation carried through the loss, 0.17 cm without
    the widening and 0.07 cm with it (docs/model.md, "The camera's return")."""
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    p = {}
    for loss in (((12.0, 22.0),), ()):
        path = simulated("walk", duration_s=34.0, realism="lab", seed=11, render_video=False, marker_loss_s=loss)
        tr, s = read_truth(path), read_session(path)
        cj = synthesize_camera_joints(tr, seed=11)
        geo = dataclasses.replace(FusionGeometry.from_session(s), q_world_camera=tr.camera.q_world_camera,
                                  p_world_camera_m=tr.camera.p_world_camera_m)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = run_fusion(s, cj, mode="fusion", geometry=geo)
        p[bool(loss)] = res.p_world_joints_m
    t = res.time_s
    w = (t >= 23.0) & (t < 23.5)
    excess = np.sqrt(np.mean(np.sum((p[True] - p[False])[w] ** 2, axis=-1), axis=0))     # hip, knee, ankle (m)
    assert np.all(excess < 0.002), excess


def test_numba_and_numpy_widen_alike_at_a_return(simulated):
    """A short lab walk whose frames 30-51 (0.73 s) have no marker: both backends widen the
    orientation at the first frame after them, the same way."""
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    path = simulated("walk", duration_s=2.5, realism="lab", seed=4, render_video=False, static_s=0.5, ramp_s=0.5)
    tr, session = read_truth(path), read_session(path)
    cam = synthesize_camera_joints(tr, seed=4)
    P, C = cam.p_camera_joints_m.copy(), cam.cov_camera_joints_m2.copy()
    P[30:52], C[30:52] = np.nan, np.nan
    cam = dataclasses.replace(cam, p_camera_joints_m=P, cov_camera_joints_m2=C)
    geo = dataclasses.replace(FusionGeometry.from_session(session), q_world_camera=tr.camera.q_world_camera,
                              p_world_camera_m=tr.camera.p_world_camera_m)
    runs = {}
    for backend, rate in (("numba", 0.0), ("numba", 0.0105), ("numpy", 0.0105)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            runs[(backend, rate)] = run_fusion(session, cam, "fusion", FusionParams(camera_return_rotation_rate_rad_s=rate),
                                               geometry=geo, backend=backend)
    a, b, off = runs[("numba", 0.0105)], runs[("numpy", 0.0105)], runs[("numba", 0.0)]
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.p_diag, b.p_diag, rtol=1e-9, atol=1e-15)
    t_back = float(cam.time_s[52])
    before = a.time_s < t_back - 1e-9
    np.testing.assert_array_equal(a.x[before], off.x[before])      # nothing changes before the return
    # the frame's own update follows the widening: compare the row before it
    i = np.flatnonzero(before)[-1]
    assert np.all(a.p_diag[i, 6:10] == off.p_diag[i, 6:10])
    j = np.searchsorted(a.time_s, t_back)
    assert not np.allclose(a.x[j:j + 30], off.x[j:j + 30], rtol=0, atol=1e-6)


def test_the_widening_is_capped_for_long_losses():
    """The standard deviation grows with the loss up to ``camera_return_max_rad``: minutes
    without the camera do not give the quaternion a variance near 1."""
    from legtrack.fusion.reacquire import return_variances
    p = FusionParams.default()
    # camera frames (kind 1) at 0, 0.1, then after 5 s, after 150 s; IMU events between
    t = np.array([0.0, 0.1, 2.0, 5.1, 30.0, 155.1])
    typ = np.array([EV_CAMERA, EV_CAMERA, EV_THIGH, EV_CAMERA, EV_THIGH, EV_CAMERA])
    idx = np.array([0, 1, 0, 2, 1, 3])
    kind = np.ones(4, np.int64)
    var = return_variances(t, typ, idx, kind, p)
    assert sorted(var) == [3, 5]
    assert np.isclose(var[3], (p.camera_return_rotation_rate_rad_s * 5.0) ** 2)      # below the cap
    assert np.isclose(var[5], p.camera_return_max_rad ** 2)                          # 150 s: capped
    assert np.isclose(p.camera_return_max_rad, np.radians(10.0), rtol=1e-3)
    assert return_variances(t, typ, idx, kind, dataclasses.replace(p, camera_return_rotation_rate_rad_s=0.0)) == {}
    with pytest.raises(ValueError, match="camera_return_max_rad"):
        dataclasses.replace(p, camera_return_max_rad=-1.0)
    # a segment without a finite quaternion (being re-initialised) is left as it is
    x = np.zeros(20)
    x[6] = 1.0
    x[16:20] = np.nan
    P = np.eye(20)
    widen_orientation(x, P, 2, 0.01)
    assert np.all(np.isfinite(P)) and np.array_equal(P[16:20, 16:20], np.eye(4)) and P[7, 7] > 1.0
