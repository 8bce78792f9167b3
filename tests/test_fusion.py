"""The hybrid EKF on simulated sessions: backends agree, the gate, fusion vs single sensors."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from legtrack.fusion import FusionGeometry, FusionParams, HybridEKF, run_fusion
from legtrack.rotations import quat_angle_rad, quat_to_matrix


def _load(path, sigma_depth_m=0.04, seed=0):
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    truth = read_truth(path)
    session = read_session(path)
    cam = synthesize_camera_joints(truth, sigma_depth_m=sigma_depth_m, seed=seed)
    c = truth.camera
    geo = dataclasses.replace(FusionGeometry.from_session(session), q_world_camera=c.q_world_camera,
                              p_world_camera_m=c.p_world_camera_m)
    return session, truth, cam, geo


def _rmse_cm(t, p, truth, t_from):
    m = (t >= t_from) & np.all(np.isfinite(p.reshape(len(t), -1)), axis=1)
    e = p[m] - truth.interp("p_world_joints_m", t[m])
    return 100 * np.sqrt(np.mean(np.sum(e ** 2, axis=-1), axis=0))


@pytest.fixture(scope="module")
def walk(simulated):
    return _load(simulated("walk", duration_s=7.0, realism="clean", seed=2, render_video=False, static_s=1.0))


@pytest.mark.parametrize("mount,pose", [(False, False), (True, False), (False, True), (True, True)])
def test_numba_and_numpy_agree_over_a_session(simulated, mount, pose):
    session, truth, cam, geo = _load(simulated("walk", duration_s=2.5, realism="lab", seed=4, render_video=False,
                                               static_s=0.5, ramp_s=0.5))
    # Multi-rate (shank at half the rate, own clock) and frames missing each marker in turn.
    imu = dict(session.imu)
    imu["shank"] = imu["shank"].slice(slice(None, None, 2))
    session = dataclasses.replace(session, imu=imu)
    P, C = cam.p_camera_joints_m.copy(), cam.cov_camera_joints_m2.copy()
    for j, frames in enumerate((slice(10, 14), slice(20, 24), slice(30, 34))):
        P[frames, j] = np.nan
        C[frames, j] = np.nan
    P[40:42] = np.nan
    C[40:42] = np.nan
    cam = dataclasses.replace(cam, p_camera_joints_m=P, cov_camera_joints_m2=C)
    params = FusionParams.default().with_(mount_sigma0_rad=0.087 if mount else 0.0,
                                          camera_tilt_sigma0_rad=0.05 if pose else 0.0)
    if pose:    # a written camera pose 2 deg off: the camera-pose states move
        from legtrack.rotations import quat_from_rotvec, quat_mul
        geo = dataclasses.replace(geo, q_world_camera=quat_mul(quat_from_rotvec(np.radians([1.5, -1.2, 0.5])),
                                                               geo.q_world_camera))
    a = run_fusion(session, cam, "fusion", params, geometry=geo, backend="numba")
    b = run_fusion(session, cam, "fusion", params, geometry=geo, backend="numpy")
    assert a.x.shape[1] == 20 + (4 if mount else 0) + (3 if pose else 0)
    if pose:
        assert np.nanmax(np.abs(a.x[:, -3:])) > np.radians(0.3)
    if mount:     # the lab preset's misalignment: the mounting states move
        assert np.nanmax(np.abs(a.x[:, 20:])) > np.radians(0.5)
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.p_diag, b.p_diag, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(a.p_world_joints_m, b.p_world_joints_m, rtol=0, atol=1e-9)
    for kind in a.diagnostics:
        for name, v in a.diagnostics[kind].items():
            np.testing.assert_allclose(v, b.diagnostics[kind][name], rtol=1e-7, atol=1e-9, err_msg=f"{kind}/{name}")
    assert a.diagnostics["camera"]["gate_open"].sum() > 30          # the camera really was used
    assert set(np.unique(a.diagnostics["camera"]["kind"])) == {0, 1, 2, 3, 4}
    assert np.any(a.diagnostics["knee"]["gate_open"])


def test_gate_switches_measurement_1_off_while_running(simulated):
    from legtrack.io import read_session
    path = simulated("run", duration_s=6.0, realism="clean", seed=3, render_video=False, static_s=2.0, ramp_s=0.5)
    res = run_fusion(read_session(path), None, "imu", FusionParams(imu_orientation="gd"), hip="none")   # eq. 14's gate
    for seg in ("imu_thigh", "imu_shank"):
        d = res.diagnostics[seg]
        still, running = d["time_s"] < 1.9, d["time_s"] > 3.0
        assert d["gate_open"][still].mean() > 0.95
        assert d["gate_open"][running].mean() < 0.15
        # the gyro part is used on every sample
        assert np.all(np.isfinite(d["innovation"][:, :3]))


def test_fusion_beats_imu_only_and_camera_only(walk):
    session, truth, cam, geo = walk
    t0 = 2.0
    fus = run_fusion(session, cam, "fusion", geometry=geo)
    # the paper's IMU-only mode (gradient-descent measurement 1), hip from the reference
    imu = run_fusion(session, cam, "imu", FusionParams(imu_orientation="gd"), geometry=geo)
    assert fus.hip_source == "camera" and imu.hip_source == "reference"
    R = quat_to_matrix(geo.q_world_camera)
    p_cam = cam.p_camera_joints_m @ R.T + geo.p_world_camera_m
    e_fus = _rmse_cm(fus.time_s, fus.p_world_joints_m, truth, t0)
    e_imu = _rmse_cm(imu.time_s, imu.p_world_joints_m, truth, t0)
    e_cam = _rmse_cm(cam.time_s, p_cam, truth, t0)
    for j in (1, 2):      # knee, ankle
        assert e_fus[j] < e_imu[j] and e_fus[j] < e_cam[j], (e_fus, e_imu, e_cam)
    assert e_fus[1] < 1.5 and e_fus[2] < 1.5, e_fus
    # the default IMU-only mode (the split filter's orientation as measurement 1) beats the paper's
    split = run_fusion(session, cam, "imu", geometry=geo)
    e_split = _rmse_cm(split.time_s, split.p_world_joints_m, truth, t0)
    assert e_split[1] < 0.8 * e_imu[1] and e_split[2] < 0.8 * e_imu[2], (e_split, e_imu)
    q_t = truth.interp("q_world_thigh", fus.time_s)
    assert np.degrees(np.sqrt(np.mean(quat_angle_rad(fus.q_world_thigh, q_t) ** 2))) < 2.0


def test_streaming_state_save_restore_equals_one_run(walk):
    session, truth, cam, geo = walk
    th, sh = session.imu["thigh"], session.imu["shank"]
    n = 120

    events = sorted([(th.time_s[i], 0, i) for i in range(n)] + [(sh.time_s[i], 1, i) for i in range(n)])

    def make():
        f = HybridEKF(FusionParams.default(), geo)
        f.initialize(events[0][0], [th.gyr_rad_s[0], sh.gyr_rad_s[0]], [th.acc_m_s2[0], sh.acc_m_s2[0]],
                     [th.mag_uT[0], sh.mag_uT[0]])
        return f

    def feed(f, lo, hi):
        for t, s, i in events[lo:hi]:
            rec = th if s == 0 else sh
            f.update_imu(s, t, rec.gyr_rad_s[i], rec.acc_m_s2[i], rec.mag_uT[i])

    one = make()
    feed(one, 0, 2 * n)
    two = make()
    feed(two, 0, n)
    state = two.get_state()
    three = HybridEKF(FusionParams.default(), geo)
    three.set_state(state)
    feed(three, n, 2 * n)
    np.testing.assert_array_equal(one.x, three.x)
    np.testing.assert_array_equal(one.P, three.P)
    assert one.nis == three.nis and one.S.shape == (7, 7) and one.K.shape == (24, 7)     # with the mounting states


def test_result_files(walk, tmp_path):
    from legtrack.io.results import read_joints_csv
    session, truth, cam, geo = walk
    res = run_fusion(session, cam, "fusion", geometry=geo)
    paths = res.write(tmp_path)
    t, p = read_joints_csv(paths["joints"])
    np.testing.assert_allclose(t, res.time_s)
    np.testing.assert_allclose(p, res.p_world_joints_m, atol=1e-9)
    d = np.load(paths["diagnostics"])
    assert d["camera/nis"].shape == res.diagnostics["camera"]["nis"].shape
    assert str(d["meta/hip_source"]) == "camera"
    header = paths["orientations"].read_text().splitlines()[0]
    assert header.startswith("time_s,thigh_qw,thigh_qx")


def test_paper_preset_is_as_printed():
    p = FusionParams.paper()
    # Q bias 0.045 is the density of W (db/dt = -T b + T W): n_b = T W has 0.045 / tau^2.
    assert p.rate_psd_rad2_s3 == 0.0 and p.bias_psd_rad2_s3 == pytest.approx(0.045 / p.bias_tau_s ** 2, rel=1e-12)
    assert p.gyr_var_rad2_s2[0] == pytest.approx((0.134e-3, 0.167e-3, 0.035e-3))
    assert p.quat_var[1] == pytest.approx((0.014e-3, 0.004e-3, 0.014e-3, 0.004e-3))
    # R2 = 1e-4 was a velocity variance: the acceleration form uses the measured residual.
    assert p.knee_var_m2_s4 == 0.06 and p.camera_fixed_var_m2 == 1e-8


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_paper_preset_stationary_bias_std(backend):
    """Propagating the bias alone for 20 tau from zero variance reaches the stationary
    spread of db/dt = -b/tau + W/tau with W of density q_W = 0.045: sqrt(q_W / (2 tau)),
    0.0106 rad/s for tau = 200 s (not sqrt(0.045 tau / 2) = 2.1 rad/s)."""
    from legtrack.fusion import model as M
    p = FusionParams.paper()
    tau = p.bias_tau_s
    want = np.sqrt(0.045 / (2 * tau))
    assert want == pytest.approx(0.010607, rel=1e-4)
    x = np.zeros(2 * M.NS)
    x[M.IQ] = x[M.NS + M.IQ] = 1.0
    P = np.zeros((2 * M.NS, 2 * M.NS))
    if backend == "numpy":
        for _ in range(40):
            x, P = M.predict(x, P, tau / 2, p)
    else:
        from legtrack.fusion import _kernel as K
        pv = K.pack_params(p, 9.81)
        gn, fr = np.zeros((2, 3)), np.zeros(2)
        for _ in range(40):
            K._predict(x, P, tau / 2, 2, pv, gn, fr)
    for s in range(2):
        b = slice(M.NS * s + M.IB, M.NS * s + M.IB + 3)
        np.testing.assert_allclose(np.sqrt(np.diag(P[b, b])), want, rtol=1e-9)


def _yaw_spin(rate_rad_s, n=200, dt=0.01, tilt_rad=0.01):
    """Rotation about the vertical at a constant rate: the accelerometer shows gravity
    (norm exactly g, the acceleration gate open; a fixed 0.6 deg sensor tilt so that the
    gradient has a stable direction), the magnetometer the rotating field."""
    from legtrack.rotations import quat_rotate
    field = np.array([20.0, 0.0, 44.0])
    t = np.arange(n) * dt
    yaw = rate_rad_s * t
    q = np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], axis=1)
    qc = q * np.array([1.0, -1.0, -1.0, -1.0])
    mag = quat_rotate(qc, np.tile(field, (n, 1)))
    acc = 9.81 * np.array([np.sin(tilt_rad), 0.0, -np.cos(tilt_rad)])
    return t, np.tile([0.0, 0.0, rate_rad_s], (n, 1)), np.tile(acc, (n, 1)), mag, field


@pytest.mark.parametrize("rate, open_expected", [(1.0, True), (2.2, True), (3.5, False), (5.0, False)])
def test_measurement_1_innovation_gate_is_a_rate_gate(rate, open_expected):
    """The GD-step innovation q_nabla - q^- has length mu = alpha |w| dt / 2 whatever the
    orientation error (here below 1 deg), so the NIS gate (20) opens or shuts on the RATE:
    NIS ~ mu^2 / (R_q + P_qq) crosses 20 near mu = 0.14, |w| = 2.8 rad/s (docs/model.md)."""
    from legtrack.fusion import OrientationEKF
    p = FusionParams.default()
    t, gyr, acc, mag, field = _yaw_spin(rate)
    f = OrientationEKF(p, 9.81, field)
    opened, steps = [], []
    for k in range(len(t)):
        f.update(t[k], gyr[k], acc[k], mag[k])
        if k >= 50:
            opened.append(f.gate_open)
            steps.append(np.linalg.norm(f.q_nabla - f.x_prior[6:10]))
    mu = p.gd_alpha * rate * 0.01 / 2        # (|g - b| in the code: 1-2 % off with the estimated bias)
    # a step of length mu (less its radial part, removed by the normalisation), whatever the error
    assert 0.8 * mu <= np.median(steps) <= 1.02 * mu and 0.9 * mu <= np.percentile(steps, 90) <= 1.02 * mu
    assert np.mean(opened) >= 0.99 if open_expected else np.mean(opened) <= 0.01


def test_fusion_mode_knee_variance_and_refined_joints():
    p = FusionParams.default().with_(knee_var_m2_s4=3.0, knee_var_fusion_m2_s4=15.0)
    assert p.for_mode("fusion").knee_var_m2_s4 == 15.0
    assert p.for_mode("imu").knee_var_m2_s4 == 3.0
    d = FusionParams.default()
    assert d.for_mode("fusion").knee_var_m2_s4 == 1.0 and d.for_mode("imu").knee_var_m2_s4 == 3.0
    p0 = d.with_(split_quat_var_fusion=None, imu_orientation_fusion=None, knee_var_fusion_m2_s4=None)
    assert p0.for_mode("fusion") == p0                                             # None: unchanged
    assert d.for_mode("fusion").imu_orientation == "gd"
    assert d.for_mode("imu").imu_orientation == "split"
    assert FusionParams.default().joint_refine_joints == (1, 2)
    assert FusionParams.paper().for_mode("fusion").knee_var_m2_s4 == FusionParams.paper().knee_var_m2_s4
    with pytest.raises(ValueError):
        FusionParams.default().with_(joint_refine_joints=(0,))
    with pytest.raises(ValueError):
        FusionParams.default().with_(knee_var_fusion_m2_s4=0.0)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_fused_orientation_neither_leads_nor_lags(simulated, backend):
    """The gyro-aided prediction integrates the next gyro sample; the process noise must not
    count that rate increment a second time through the update (docs/model.md, section 2):
    when it did, the fused knee angle led the truth by ~2 ms (0.8 deg RMS running)."""
    from legtrack.kinematics.angles import knee_flexion_deg
    session, truth, cam, geo = _load(simulated("run", duration_s=4.0, realism="clean", seed=7, render_video=False,
                                               static_s=1.0, ramp_s=0.5), sigma_depth_m=0.02)
    res = run_fusion(session, cam, "fusion", geometry=geo, backend=backend)
    m = res.time_s > 1.5
    t = res.time_s[m]

    def knee(qt, qs):
        a, b = quat_to_matrix(qt), quat_to_matrix(qs)
        return knee_flexion_deg(-a[:, :, 0], -b[:, :, 0], a[:, :, 2])

    est = knee(res.q_world_thigh[m], res.q_world_shank[m])
    lags_ms = np.arange(-3.0, 3.01, 0.5)
    rmse = [np.sqrt(np.mean((est - knee(truth.interp("q_world_thigh", t + lag / 1e3),
                                        truth.interp("q_world_shank", t + lag / 1e3))) ** 2)) for lag in lags_ms]
    best = lags_ms[int(np.argmin(rmse))]
    assert abs(best) <= 0.5, dict(zip(lags_ms.tolist(), np.round(rmse, 3).tolist()))
    assert rmse[int(np.argmin(np.abs(lags_ms)))] < 0.3
