"""Measurement 1 while the camera is lost (legtrack.fusion.lost_camera, docs/model.md
"Without the camera"): the losses found, the offset measured and carried, both backends
alike, and a lab run in place whose shank stays on its truth through a loss."""
from __future__ import annotations

import dataclasses
import warnings

import numpy as np
from scipy.spatial.transform import Rotation, Slerp
import pytest

from legtrack.fusion import FusionGeometry, FusionParams, run_fusion
from legtrack.fusion.layout import EV_CAMERA, EV_THIGH
from legtrack.fusion.lost_camera import camera_losses, carry_orientation, loss_offsets
from legtrack.imu.gradient_descent import initial_orientation
from legtrack.rotations import quat_angle_rad, quat_from_rotvec, quat_mul, quat_normalize, quat_rotate


def test_losses_start_camera_lost_s_after_the_last_frame_with_a_vector():
    # camera frames at 0 (vector), 0.1 (vector), 0.2 (none), 1.0 (vector), 1.1 (vector); IMU between.
    t = np.array([0.0, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0, 1.1, 1.5, 1.7, 1.9])
    typ = np.array([EV_CAMERA, EV_THIGH, EV_CAMERA, EV_CAMERA, EV_THIGH, EV_THIGH, EV_THIGH, EV_CAMERA, EV_CAMERA,
                    EV_THIGH, EV_THIGH, EV_THIGH])
    idx = np.array([0, 0, 1, 2, 1, 2, 3, 3, 4, 4, 5, 6])
    kind = np.array([1, 1, 0, 1, 1])
    losses = camera_losses(t, typ, idx, kind, 0.5)
    # 0.1 -> 1.0 is a loss from 0.6 (event 5) to 1.0; after 1.1 the recording runs to 1.9: lost from 1.6 on (event 10, at 1.7)
    assert [(e, a, b) for e, a, b, _ in losses] == [(5, 0.1, 0.6), (10, 1.1, 1.6)]
    assert losses[0][3] == 1.0 and losses[1][3] == np.inf
    assert camera_losses(t, typ, idx, np.zeros(5, np.int64), 0.5) == []      # no frame with a vector: nothing made good
    assert camera_losses(t, typ, idx, kind, 2.0) == []


def test_the_offset_is_the_rotation_from_the_reference_to_the_fused_orientation():
    rng = np.random.default_rng(3)
    n = 200
    q_ref = [quat_normalize(rng.standard_normal((n, 4))) for _ in range(2)]
    imu_t = [np.arange(n) * 0.01, np.arange(n) * 0.01 + 0.004]
    r0 = np.array([[0.02, -0.05, 0.03], [-0.04, 0.01, 0.06]])                  # rad, world frame
    row_t = np.arange(n) * 0.01
    x = np.full((n, 24), np.nan)
    for s in range(2):
        # the reference at the row times: scipy's slerp between the segment's samples (the
        # shank's are 4 ms off the rows' grid), held beyond its last sample
        rot = Rotation.from_quat(q_ref[s][:, [1, 2, 3, 0]])
        tq = np.clip(row_t, imu_t[s][0], imu_t[s][-1])
        q_at = Slerp(imu_t[s], rot)(tq).as_quat()[:, [3, 0, 1, 2]]
        x[:, 10 * s + 6:10 * s + 10] = quat_mul(quat_from_rotvec(r0[s]), q_at)
    off = loss_offsets(row_t, x, 1.5, 1.0, imu_t, q_ref, 2)
    np.testing.assert_allclose(off, r0, atol=1e-12)
    x[:, 16:20] = np.nan                                   # a segment without fused rows: no offset
    off = loss_offsets(row_t, x, 1.5, 1.0, imu_t, q_ref, 2)
    assert np.all(np.isfinite(off[0])) and np.all(np.isnan(off[1]))


def test_the_carried_samples_are_what_a_resting_sensor_at_the_target_reads():
    """``exp(r) q_ref`` inside the loss (``r`` decaying with ``tau``), the samples outside and those
    without an accelerometer untouched; the gradient descent's static solution of the written
    samples is the target itself."""
    rng = np.random.default_rng(5)
    n, g = 300, 9.81
    field = np.array([20.0, 0.0, 44.0])
    t = np.arange(n) * 0.01
    q_ref = [quat_normalize(rng.standard_normal((n, 4))) for _ in range(2)]
    acc = rng.standard_normal((2, n, 3))
    acc[0, 150] = np.nan
    mag = rng.standard_normal((2, n, 3))
    acc0, mag0 = acc.copy(), mag.copy()
    r = np.array([[0.03, 0.0, -0.02], [np.nan, np.nan, np.nan]])
    tim = np.vstack([t, t])
    k = carry_orientation(acc, mag, tim, np.array([n, n]), q_ref, r, 1.0, 2.0, 0.5, field, g)
    inside = (t >= 1.0) & (t < 2.0)
    assert k == np.count_nonzero(inside) - 1                                   # sample 150: no accelerometer
    np.testing.assert_array_equal(acc[1], acc0[1])                             # no offset: left as it is
    np.testing.assert_array_equal(acc[0, ~inside], acc0[0, ~inside])
    assert np.all(np.isnan(acc[0, 150])) and np.all(mag[0, 150] == mag0[0, 150])
    for i in (100, 170, 199):
        target = quat_mul(quat_from_rotvec(r[0] * np.exp(-(t[i] - 1.0) / 0.5)), q_ref[0][i])
        q = initial_orientation(acc[0, i], mag[0, i], field)
        assert np.degrees(quat_angle_rad(q, target)) < 1e-6
        assert np.isclose(np.linalg.norm(acc[0, i]), g)                      # eq. 14's gate is open
    # thinned: every third sample of the loss gets the target, the others no quaternion update
    acc, mag = acc0.copy(), mag0.copy()
    k = carry_orientation(acc, mag, tim, np.array([n, n]), q_ref, r, 1.0, 2.0, 0.5, field, g, every=3)
    idx = np.flatnonzero(inside & np.all(np.isfinite(acc0[0]), axis=1))
    assert k == idx[::3].shape[0]
    assert np.allclose(np.linalg.norm(acc[0, idx[::3]], axis=1), g)
    assert np.all(np.isnan(acc[0, np.setdiff1d(idx, idx[::3])]))
    np.testing.assert_array_equal(acc[0, ~inside], acc0[0, ~inside])


def _lab_run(simulated, seed, duration_s, loss):
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    path = simulated("run", duration_s=duration_s, realism="lab", seed=seed, render_video=False, marker_loss_s=(loss,))
    tr, s = read_truth(path), read_session(path)
    cj = synthesize_camera_joints(tr, seed=seed)
    geo = dataclasses.replace(FusionGeometry.from_session(s), q_world_camera=tr.camera.q_world_camera,
                              p_world_camera_m=tr.camera.p_world_camera_m)
    return tr, s, cj, geo


def test_numba_and_numpy_carry_alike(simulated):
    """A short lab run whose markers are hidden 2.0-3.0 s: both backends carry the same samples."""
    tr, s, cj, geo = _lab_run(simulated, 4, 3.5, (2.0, 3.0))
    runs = {}
    for backend, how in (("numba", "split"), ("numpy", "split"), ("numba", "gd")):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            runs[(backend, how)] = run_fusion(s, cj, "fusion", FusionParams(camera_lost_orientation=how),
                                              geometry=geo, backend=backend)
    a, b, gd = runs[("numba", "split")], runs[("numpy", "split")], runs[("numba", "gd")]
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
    before = a.time_s < 2.0
    np.testing.assert_array_equal(a.x[before], gd.x[before])      # nothing changes before the loss
    inside = (a.time_s > 2.6) & (a.time_s < 3.0)
    assert not np.allclose(a.x[inside], gd.x[inside], rtol=0, atol=1e-6)


@pytest.mark.slow
def test_lab_run_in_place_keeps_the_shank_through_a_loss(simulated):
    """Lab running in place (floor disturbance, mountings, gyro biases), 16 s, every marker hidden
    10-14 s. The shank's long axis (what places the ankle) at the end of the loss: 2.1 deg from
    the truth with the raw samples (the gradient-descent step admits running's accelerations),
    0.3 deg with the split filter's orientation carried (docs/model.md, "Without the camera")."""
    tr, s, cj, geo = _lab_run(simulated, 5, 16.0, (10.0, 14.0))
    err = {}
    for how in ("gd", "split"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = run_fusion(s, cj, "fusion", FusionParams(camera_lost_orientation=how), geometry=geo)
        t = res.time_s
        end = (t >= 13.5) & (t < 14.0)
        axis = np.array([-1.0, 0.0, 0.0])
        a_true = quat_rotate(tr.interp("q_world_shank", t[end]), axis)
        a_est = quat_rotate(res.q_world_shank[end], axis)
        err[how] = float(np.degrees(np.mean(np.arccos(np.clip(np.sum(a_true * a_est, axis=1), -1.0, 1.0)))))
    assert err["split"] < 1.0, err
    assert err["gd"] > 1.5, err


def test_camera_lost_every_must_be_a_positive_integer():
    import pytest
    from legtrack.fusion import FusionParams
    FusionParams.default().with_(camera_lost_every=2)
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="camera_lost_every"):
            FusionParams.default().with_(camera_lost_every=bad)


def test_numba_and_numpy_agree_on_a_recovery_inside_the_loss(simulated):
    """The shank IMU silent 1.2 s (longer than ``imu_gap_reset_s``) inside a 3 s marker loss: both
    backends re-initialise the shank from the measurement-1 inputs they were fed (the carried
    rows), not one from the recorded accelerometer, and give the same states."""
    from legtrack.fusion.layout import H_GAP
    tr, s, cj, geo = _lab_run(simulated, 6, 5.0, (1.5, 4.5))
    rec = s.imu["shank"]
    n = rec.time_s.shape[0]
    keep = ~((rec.time_s > 2.6) & (rec.time_s < 3.8))
    fields = {f.name: getattr(rec, f.name)[keep] for f in dataclasses.fields(rec)
              if isinstance(getattr(rec, f.name), np.ndarray) and getattr(rec, f.name).shape[:1] == (n,)}
    s = dataclasses.replace(s, imu={**s.imu, "shank": dataclasses.replace(rec, **fields)})
    runs = {}
    for backend in ("numba", "numpy"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            runs[backend] = run_fusion(s, cj, "fusion", FusionParams(camera_lost_orientation="split"),
                                       geometry=geo, backend=backend)
    a, b = runs["numba"], runs["numpy"]
    h = a.diagnostics["health"]
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
    reset = (h["segment"] == 1) & ((h["reasons"] & H_GAP) != 0) & (h["time_s"] >= 3.8) & (h["time_s"] < 3.9)
    assert np.any(reset), h


def test_the_carried_offset_moves_to_the_one_after_the_return():
    """With ``offsets_end`` the target is ``exp(r0 + f (r1 - r0)) q_ref``, ``f`` the fraction of
    the loss gone by; a segment whose end offset is NaN keeps ``r0``."""
    rng = np.random.default_rng(7)
    n, g = 300, 9.81
    field = np.array([20.0, 0.0, 44.0])
    t = np.arange(n) * 0.01
    q_ref = [quat_normalize(rng.standard_normal((n, 4))) for _ in range(2)]
    acc, mag = rng.standard_normal((2, n, 3)), rng.standard_normal((2, n, 3))
    r0 = np.array([[0.03, 0.0, -0.02], [0.01, 0.02, 0.0]])
    r1 = np.array([[-0.01, 0.02, 0.04], [np.nan, np.nan, np.nan]])
    tim = np.vstack([t, t])
    carry_orientation(acc, mag, tim, np.array([n, n]), q_ref, r0, 1.0, 2.0, np.inf, field, g, offsets_end=r1)
    for i in (100, 150, 199):
        f = (t[i] - 1.0) / 1.0
        for s, r in ((0, r0[0] + f * (r1[0] - r0[0])), (1, r0[1])):
            target = quat_mul(quat_from_rotvec(r), q_ref[s][i])
            q = initial_orientation(acc[s, i], mag[s, i], field)
            assert np.degrees(quat_angle_rad(q, target)) < 1e-6


def test_the_offsets_after_the_return_are_measured_where_the_camera_stays():
    """The offset after a return is measured over ``camera_lost_window_s`` ending
    ``camera_lost_return_delay_s + camera_lost_window_s`` after it (a fused orientation offset
    by 0.02 rad there is found), and only where that window lies inside the recording and before
    the next loss's last camera frame; a loss without a return has none."""
    from legtrack.fusion.driver import return_offsets
    n = 2000
    row_t = np.arange(n) * 0.01                                               # 0 .. 20 s
    q_ref = [np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)) for _ in range(2)]
    x = np.full((n, 24), np.nan)
    r_after = np.array([0.0, 0.0, 0.02])
    for s in range(2):
        x[:, 10 * s + 6:10 * s + 10] = np.where((row_t >= 6.0)[:, None], quat_from_rotvec(r_after)[None, :],
                                                np.array([1.0, 0.0, 0.0, 0.0]))
    p = FusionParams(camera_lost_window_s=1.0, camera_lost_return_delay_s=1.0)
    losses = [(0, 2.0, 2.5, 5.0),            # back at 5 s: window 6-7 s, before the next loss (last frame 9 s)
              (0, 9.0, 9.5, 10.0),           # back at 10 s: window 11-12 s crosses the next loss's last frame (11.5 s)
              (0, 11.5, 12.0, 19.0),         # back at 19 s: window 20-21 s beyond the recording
              (0, 19.5, 20.0, np.inf)]
    out = return_offsets(losses, row_t, x, p, [row_t, row_t], q_ref, 2)
    assert set(out) == {5.0}
    np.testing.assert_allclose(out[5.0], np.tile(r_after, (2, 1)), atol=1e-12)


def test_a_loss_the_camera_returns_from_is_run_twice(simulated):
    """A short lab run hidden 2.0-3.0 s, 8 s: the offset after the return is measured over
    5-7 s, and the second pass changes the loss (and what follows), not what comes before it."""
    tr, s, cj, geo = _lab_run(simulated, 4, 8.0, (2.0, 3.0))
    runs = {}
    for on in (True, False):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            runs[on] = run_fusion(s, cj, "fusion", FusionParams(camera_lost_return_offset=on), geometry=geo)
    a, b = runs[True], runs[False]
    before = a.time_s < 2.0
    np.testing.assert_array_equal(a.x[before], b.x[before])
    inside = (a.time_s > 2.6) & (a.time_s < 3.0)
    assert not np.allclose(a.x[inside], b.x[inside], rtol=0, atol=1e-6)
