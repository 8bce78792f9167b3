"""Mounting states (docs/model.md, section 6a): the fusion learns an unreported IMU mounting
rotation from the camera and the joints improve; the streaming class agrees with the batch."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from legtrack.fusion import FusionGeometry, FusionParams, HybridEKF, run_fusion
from legtrack.fusion import model as M
from legtrack.rotations import quat_conj, quat_rotate

MISALIGNMENT_DEG = 4.0


@pytest.fixture(scope="module")
def misaligned(simulated):
    """Clean 8 s run in place whose IMUs sit 4 deg (per axis, random) off the written mounting."""
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    path = simulated("run", duration_s=8.0, realism="clean", seed=8, render_video=False, static_s=1.5,
                     misalignment_deg=MISALIGNMENT_DEG)
    truth, session = read_truth(path), read_session(path)
    cam = synthesize_camera_joints(truth, sigma_px=0.5, sigma_depth_m=0.02, seed=1)
    c = truth.camera
    geo = dataclasses.replace(FusionGeometry.from_session(session), q_world_camera=c.q_world_camera,
                              p_world_camera_m=c.p_world_camera_m)
    return session, truth, cam, geo


def _axis_error_deg(theta, q_written, q_true):
    """Angle between the segment's long axis in the sensor frame as estimated (written
    mounting turned by ``theta``) and as simulated."""
    u, _ = M.mount_direction(theta)
    est = quat_rotate(quat_conj(q_written), u)
    true = quat_rotate(quat_conj(q_true), np.array([1.0, 0.0, 0.0]))
    return float(np.degrees(np.arccos(np.clip(est @ true, -1.0, 1.0))))


def _rmse_cm(res, truth, t_from):
    m = res.time_s >= t_from
    e = res.p_world_joints_m[m] - truth.interp("p_world_joints_m", res.time_s[m])
    return 100 * np.sqrt(np.mean(np.sum(e ** 2, axis=-1), axis=0))


def test_mounting_states_learn_the_misalignment_and_improve_the_joints(misaligned):
    session, truth, cam, geo = misaligned
    on = run_fusion(session, cam, "fusion", FusionParams.default().with_(mount_sigma0_rad=0.087), geometry=geo)
    off = run_fusion(session, cam, "fusion", FusionParams.default().with_(mount_sigma0_rad=0.0), geometry=geo)
    assert on.x.shape[1] == 24 and off.x.shape[1] == 20
    for k, seg in enumerate(("thigh", "shank")):
        q_true = np.asarray(getattr(truth, f"q_segment_sensor_{seg}"), float)
        q_written = geo.q_segment_sensor[k]
        before = _axis_error_deg(np.zeros(2), q_written, q_true)
        after = _axis_error_deg(on.x[-1, 20 + 2 * k:22 + 2 * k], q_written, q_true)
        assert before > 2.0, (seg, before)          # the simulated misalignment is there ...
        assert after < 0.4 * before, (seg, before, after)   # ... and mostly learnt
        # the filter is confident about them (its sd is not a bound on the error: the
        # camera's errors are not white, docs/model.md section 6a)
        sd_deg = np.degrees(np.sqrt(on.p_diag[-1, 20 + 2 * k:22 + 2 * k]))
        assert np.all(sd_deg < 1.0)
    t_from = float(truth.static_s) + 0.5
    e_on, e_off = _rmse_cm(on, truth, t_from), _rmse_cm(off, truth, t_from)
    assert e_on[1] < 0.8 * e_off[1] and e_on[2] < 0.9 * e_off[2], (e_on, e_off)
    # the output orientation carries the correction: without the joint refinement the chain's
    # knee is exactly hip + R_world_thigh [-L, 0, 0] = hip + rot(q_world_sensor, v_thigh(theta))
    raw = run_fusion(session, cam, "fusion", FusionParams.default().with_(mount_sigma0_rad=0.087,
                                                                          joint_refine_var_m2=None), geometry=geo)
    ok = np.all(np.isfinite(raw.p_world_joints_m[:, 1]), axis=1)
    L = np.array([-geo.length_m[0], 0.0, 0.0])
    knee = raw.p_world_joints_m[ok, 0] + quat_rotate(raw.q_world_thigh[ok], np.tile(L, (ok.sum(), 1)))
    np.testing.assert_allclose(knee, raw.p_world_joints_m[ok, 1], rtol=0, atol=1e-9)
    v = np.array([M.segment_vectors_sensor(xr, geo.segment_frame_sensor_m())[0][0] for xr in raw.x[ok]])
    np.testing.assert_allclose(raw.p_world_joints_m[ok, 0] + quat_rotate(raw.x[ok, 6:10], v),
                               raw.p_world_joints_m[ok, 1], rtol=0, atol=1e-9)


def test_imu_mode_has_no_mounting_states(misaligned):
    session, truth, cam, geo = misaligned
    res = run_fusion(session, None, "imu", FusionParams.default().with_(mount_sigma0_rad=0.087), geometry=geo,
                     hip="none")
    assert res.x.shape[1] == 20
    assert FusionParams.default().with_(mount_sigma0_rad=0.1).for_mode("imu").mount_sigma0_rad == 0.0
    assert FusionParams.paper().mount_sigma0_rad == 0.0


def test_streaming_filter_exposes_the_mounting_and_its_segment_orientation():
    from legtrack.rotations import quat_from_rotvec
    p = FusionParams.default().with_(mount_sigma0_rad=0.05)
    # a written mounting far from identity (sensor turned on the segment), so that the
    # segment-frame parametrisation and the sensor-frame vectors are really exercised
    geo = FusionGeometry(q_segment_sensor=np.array([quat_from_rotvec([1.2, -0.4, 0.3]),
                                                    quat_from_rotvec([0.0, 2.0, -0.7])]),
                         q_world_camera=np.array([0.5, 0.5, 0.5, 0.5]), p_world_camera_m=np.zeros(3))
    f = HybridEKF(p, geo)
    acc = np.array([[0.0, 0.0, -9.81], [0.0, 0.0, -9.81]])
    f.initialize(0.0, np.zeros((2, 3)), acc, np.full((2, 3), np.nan))
    assert f.x.shape == (24,) and f.P.shape == (24, 24)
    np.testing.assert_allclose(np.diag(f.P)[20:], 0.05 ** 2)
    np.testing.assert_array_equal(f.mount_rad, np.zeros((2, 2)))
    f.x[20:24] = [0.02, -0.03, 0.0, 0.01]
    f.x[6:10] = quat_from_rotvec([0.3, -0.2, 1.0])
    f.x[16:20] = quat_from_rotvec([-0.5, 0.1, 0.4])
    for s in range(2):
        v_chain = quat_rotate(f.q_world_segment(s), np.array([-geo.length_m[s], 0.0, 0.0]))
        v_meas = quat_rotate(f.x[10 * s + 6:10 * s + 10], M.segment_vectors_sensor(f.x, geo.segment_frame_sensor_m())[0][s])
        np.testing.assert_allclose(v_chain, v_meas, atol=1e-12)
        # with theta = 0 the written mounting: q_world_sensor * conj(q_segment_sensor)
        x0 = f.x.copy()
        f.x[20:24] = 0.0
        from legtrack.rotations import quat_conj as _qc, quat_mul as _qm
        q0 = _qm(f.x[10 * s + 6:10 * s + 10], _qc(geo.q_segment_sensor[s]))
        np.testing.assert_allclose(np.abs(f.q_world_segment(s) @ q0), 1.0, atol=1e-12)
        f.x = x0


@pytest.mark.parametrize("mount", [0.0, 0.087])
def test_turning_the_sensors_on_their_segments_changes_nothing(misaligned, mount):
    """Frame conventions end to end: re-express each IMU's data in a sensor frame turned by
    a fixed rotation (gyro, accelerometer, magnetometer, lever arm), and say so in the
    mounting; the fused segment orientations, joints and mounting states must not move
    (every noise model is isotropic, the gradient step equivariant)."""
    from legtrack.rotations import quat_from_rotvec, quat_mul, quat_to_matrix
    session, truth, cam, geo = misaligned
    turns = {"thigh": quat_from_rotvec([0.4, 1.9, -0.8]), "shank": quat_from_rotvec([-2.5, 0.3, 0.6])}
    imu, cfgs = dict(session.imu), dict(session.config.imus)
    q_ss, lever = [], []
    for k, seg in enumerate(("thigh", "shank")):
        q_new_old = turns[seg]                          # old sensor frame -> new sensor frame
        Rm = quat_to_matrix(q_new_old)
        rec = imu[seg]
        imu[seg] = dataclasses.replace(rec, gyr_rad_s=rec.gyr_rad_s @ Rm.T, acc_m_s2=rec.acc_m_s2 @ Rm.T,
                                       mag_uT=rec.mag_uT @ Rm.T)
        q_ss.append(quat_mul(geo.q_segment_sensor[k], quat_conj(q_new_old)))   # segment <- new sensor
        lever.append(Rm @ geo.p_sensor_knee_m[k])
        cfgs[seg] = dataclasses.replace(cfgs[seg], q_segment_sensor=q_ss[-1], p_sensor_knee_m=lever[-1])
    turned = dataclasses.replace(session, imu=imu, config=dataclasses.replace(session.config, imus=cfgs))
    geo2 = dataclasses.replace(geo, q_segment_sensor=np.array(q_ss), p_sensor_knee_m=np.array(lever))
    # qnabla_mode "triad": the paper's gradient step uses Madgwick's Jacobian form (his eq 20),
    # whose extra -2 d q^T term dots a world direction with a sensor-frame residual: it is
    # not invariant to the sensor frame (measured here: up to ~0.06 deg), by construction.
    p = FusionParams.default().with_(mount_sigma0_rad=mount, qnabla_mode="triad")
    a = run_fusion(session, cam, "fusion", p, geometry=geo)
    b = run_fusion(turned, cam, "fusion", p, geometry=geo2)
    for qa, qb in ((a.q_world_thigh, b.q_world_thigh), (a.q_world_shank, b.q_world_shank)):
        np.testing.assert_allclose(np.abs(np.sum(qa * qb, axis=1)), 1.0, atol=1e-9)
    np.testing.assert_allclose(a.p_world_joints_m, b.p_world_joints_m, rtol=0, atol=1e-8)
    np.testing.assert_allclose(a.x[:, 20:], b.x[:, 20:], rtol=0, atol=1e-9)


def test_health_recovery_covers_the_mounting_states():
    """A broken mounting state or a non-PD segment-to-mounting block is repaired by the
    recovery (``batch._recover``), not found again at every later event."""
    from legtrack.fusion.health import recover as _recover
    from legtrack.fusion.ekf import initial_state
    p = FusionParams.default()
    acc = np.array([[0.0, 0.0, -9.81], [0.3, 0.0, -9.8]])
    mag = np.array([[20.0, 1.0, 44.0], [19.0, -2.0, 44.0]])
    imu = [(np.zeros((5, 3)), np.tile(acc[s], (5, 1)), np.tile(mag[s], (5, 1))) for s in range(2)]
    x, P = initial_state(p, np.zeros((2, 3)), acc, mag, np.array([20.0, 0.0, 44.0]))
    assert x.shape == (24,)
    # 1. a non-finite mounting state of the thigh
    xb, Pb = x.copy(), P.copy()
    xb[21] = np.nan
    fail = M.health_check(xb, Pb)
    assert fail[0] & M.H_NONFINITE and fail[1] == 0
    _recover(xb, Pb, fail, np.array([3, 3]), imu, p, FusionGeometry(), [], 0.0)
    assert np.all(M.health_check(xb, Pb, chol=True) == 0)
    np.testing.assert_allclose(np.diag(Pb)[20:22], p.mount_sigma0_rad ** 2)
    np.testing.assert_array_equal(xb[22:], x[22:])          # the shank's untouched
    # 2. a thigh quaternion correlated with its mounting state beyond 1: not PD
    xb, Pb = x.copy(), P.copy()
    c = 1.02 * np.sqrt(Pb[7, 7] * Pb[20, 20])
    Pb[7, 20] = Pb[20, 7] = c
    fail = M.health_check(xb, Pb, chol=True)
    assert np.all(fail == M.H_COV_NOT_PD)
    log = []
    _recover(xb, Pb, fail, np.array([3, 3]), imu, p, FusionGeometry(), log, 0.0)
    assert [s for _, s, _ in log] == [0]                     # found in the thigh's group
    assert np.all(M.health_check(xb, Pb, chol=True) == 0)
