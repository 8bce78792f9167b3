"""The simulator against exact answers: physics of the IMU signals, camera geometry, reference,
determinism, and the shared spec checker. Short sessions (4-8 s) except one 30 s IMU-only run."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from legtrack.io import read_session
from legtrack.rotations import quat_angle_rad, quat_conj, quat_exp, quat_mul, quat_rotate
from legtrack.simulate import SimParams, Truth, read_truth, simulate_session, synthesize_camera_joints
from legtrack.simulate.truth import DROPOUT, OCCLUSION, VISIBLE

G = 9.81
CLEAN = dict(scenario="walk", duration_s=5.0, realism="clean", seed=1)            # rendered, shared
LAB = dict(scenario="walk", duration_s=6.0, realism="lab", seed=1, static_s=1.5)   # rendered, shared
NOISE_FREE = dict(gyr_noise_rad_s_sqrt_hz=0.0, gyr_bias_rad_s=0.0, gyr_bias_rw_rad_s_sqrt_s=0.0,
                  acc_noise_m_s2_sqrt_hz=0.0, acc_bias_m_s2=0.0, mag_noise_uT=0.0)


@pytest.fixture(autouse=True)
def _needs_gait(shared_dir):
    """The walking scenario reads the real stride from ../shared (skip without it)."""


def test_resting_accelerometer_reads_g(simulated):
    d = simulated("walk", duration_s=5.0, realism="clean", seed=1, render_video=False, **NOISE_FREE)
    s, tr = read_session(d), read_truth(d)
    for seg in ("thigh", "shank"):
        r = s.imu[seg]
        rest = r.time_s < tr.static_s - 0.1
        # every noise-free resting sample: |f| = g, pointing up (= -g along world z in the sensor frame)
        assert np.all(np.abs(np.linalg.norm(r.acc_m_s2[rest], axis=1) - G) < 0.01)
        q = tr.interp(f"q_world_sensor_{seg}", r.time_s[rest])
        up_world = quat_rotate(q, r.acc_m_s2[rest])
        assert np.allclose(up_world, [0.0, 0.0, -G], atol=0.01)
    # with the default noise and bias, the average still reads g within 0.05 m/s^2
    d2 = simulated("static", duration_s=4.0, realism="clean", seed=2, render_video=False)
    for seg, r in read_session(d2).imu.items():
        assert abs(np.linalg.norm(r.acc_m_s2.mean(axis=0)) - G) < 0.05


def test_accelerometer_is_specific_force_while_walking(simulated):
    d = simulated("walk", duration_s=5.0, realism="clean", seed=1, render_video=False, **NOISE_FREE)
    s, tr = read_session(d), read_truth(d)
    dt = tr.time_s[1] - tr.time_s[0]
    for seg in ("thigh", "shank"):
        p = getattr(tr, f"p_world_sensor_{seg}_m")
        a = (p[2:] - 2 * p[1:-1] + p[:-2]) / dt ** 2            # independent: 2nd difference of the truth
        ta = tr.time_s[1:-1]
        r = s.imu[seg]
        m = (r.time_s > tr.static_s + 0.5) & (r.time_s < ta[-1])
        a_i = np.stack([np.interp(r.time_s[m], ta, a[:, k]) for k in range(3)], axis=-1)
        q = tr.interp(f"q_world_sensor_{seg}", r.time_s[m])
        f = quat_rotate(quat_conj(q), a_i - [0.0, 0.0, G])
        err = np.abs(f - r.acc_m_s2[m])
        assert err.max() < 0.01, (seg, err.max())
        assert np.abs(r.acc_m_s2[m]).max() > 3.0  # the motion is real, not a still leg


@pytest.mark.parametrize("scenario, variety", [("walk", "fixed"), ("run", "fixed"), ("walk", "wide")])
def test_noise_free_gyro_integrates_to_the_true_orientation_after_30s(tmp_path, scenario, variety):
    # with the lab's kinematic errors on (STA, misalignment, stride variability): still exact;
    # wide: through the three-dimensional pelvis and the scaled hip angles too
    d = simulate_session(tmp_path / scenario, scenario, seed=4, duration_s=31.0, render_video=False, **NOISE_FREE,
                         sta_thigh_deg=3.0, sta_shank_deg=1.5, misalignment_deg=3.0, stride_time_cv=0.02,
                         stride_amp_cv=0.03, variety=variety)
    s, tr = read_session(d), read_truth(d)
    for seg in ("thigh", "shank"):
        r = s.imu[seg]
        t = r.time_s
        # 4th-order: cubic spline of the 100 Hz rate, midpoint exponential steps of 1 ms
        sp = CubicSpline(t, r.gyr_rad_s)
        tt = np.linspace(t[0], t[-1], (len(t) - 1) * 10 + 1)
        dq = quat_exp(sp(0.5 * (tt[1:] + tt[:-1])) * np.diff(tt)[:, None])
        q = tr.interp(f"q_world_sensor_{seg}", t[:1])[0]
        for k in range(len(dq)):
            q = quat_mul(q, dq[k])
        err = np.degrees(quat_angle_rad(q, tr.interp(f"q_world_sensor_{seg}", t[-1:])[0]))
        assert t[-1] - t[0] > 30.0
        assert err < 0.2, (seg, err)


def _green_blobs(img, weighted: bool):
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(float)
    diff = np.clip(img[..., 1].astype(float) - gray, 0, 255)
    mask = (diff > 30).astype(np.uint8)
    n, lab, stats, cent = cv2.connectedComponentsWithStats(mask, 8)
    if not weighted:
        return cent[1:]
    out = []
    for k in range(1, n):
        ys, xs = np.nonzero(cv2.dilate((lab == k).astype(np.uint8), np.ones((3, 3), np.uint8)))
        w = diff[ys, xs]
        out.append([np.sum(w * xs) / w.sum(), np.sum(w * ys) / w.sum()])
    return np.array(out).reshape(-1, 2)


def _centroid_errors(frames, tr: Truth, weighted: bool) -> np.ndarray:
    errs = []
    for i, img in enumerate(frames):
        c = _green_blobs(img, weighted)
        for j in range(3):
            if tr.visible[i, j] and len(c):
                errs.append(np.min(np.linalg.norm(c - tr.uv_px[i, j], axis=1)))
    return np.array(errs)


def test_rendered_marker_centroids_match_projected_centres(tmp_path):
    frames = []
    d = simulate_session(tmp_path / "m", "walk", seed=2, duration_s=3.5, static_s=1.0, exposure_s=0.0,
                         pixel_noise_dn=0.0,
                         lighting_drift=0.0, frame_callback=lambda i, img: frames.append(img.copy()), variety="fixed")
    tr = read_truth(d)
    assert len(frames) == len(tr.frame_time_s) == 105
    assert tr.visible.sum() == 3 * 105
    # Rendered frames (before the codec): threshold green - grey > 30, connected components.
    e_bin = _centroid_errors(frames, tr, weighted=False)
    e_w = _centroid_errors(frames, tr, weighted=True)
    assert len(e_bin) == 3 * 105
    assert np.median(e_bin) < 0.2 and np.percentile(e_bin, 95) < 0.5 and e_bin.max() < 0.75
    assert e_w.max() < 0.2            # coverage-weighted centroid: the renderer is sub-pixel exact
    # Through mp4v and back: the codec adds ~0.2 px of noise (documented)
    from legtrack.io.video import iter_frames
    dec = [img for _, img in iter_frames(d / "video.mp4")]
    assert len(dec) == 105
    e_vid = _centroid_errors(dec, tr, weighted=True)
    assert np.median(e_vid) < 0.35 and np.percentile(e_vid, 95) < 0.6


@pytest.mark.parametrize("angle_deg", [0.0, 17.0, 45.0])
def test_rendered_marker_area_is_the_exact_polygon_area(angle_deg):
    """Sum of the rendered coverage = polygon area within 0.5 % (a rasteriser's fill that also
    sets the boundary pixels made a 13.5 px square 3.4-3.75 % too large), pixel by pixel
    equal to the independent point-sampled coverage of camera.synth."""
    from legtrack.camera.synth import coverage, square_corners
    from legtrack.simulate.render import fill_coverage, polygon_coverage
    rng = np.random.default_rng(int(angle_deg))
    for _ in range(5):
        side = rng.uniform(6.0, 16.0)
        q = square_corners(20.0 + rng.uniform(-0.5, 0.5), 21.0 + rng.uniform(-0.5, 0.5), side, np.radians(angle_deg))
        img = np.zeros((42, 44, 3), np.float32)
        fill_coverage(img, q, np.array([1.0, 1.0, 1.0]))
        assert abs(img[..., 1].sum() / side ** 2 - 1.0) < 0.005
        ref = coverage((42, 44), [q], samples=64)         # point sampling: +-1/128 px per edge crossing
        assert np.abs(img[..., 1] - ref).max() < 0.01
    # a perspective quadrilateral, both windings, also crossing the image border
    quad = np.array([[3.2, 4.1], [15.7, 3.3], [16.9, 17.2], [2.5, 15.8]])
    d1, d2 = quad[2] - quad[0], quad[3] - quad[1]
    area = 0.5 * abs(d1[0] * d2[1] - d1[1] * d2[0])
    for qq in (quad, quad[::-1]):
        assert polygon_coverage(qq, (22, 22)).sum() == pytest.approx(area, rel=1e-6)
    shifted = quad - [6.0, 5.0]
    ref = coverage((22, 22), [shifted], samples=64)
    assert np.abs(polygon_coverage(shifted, (22, 22)) - ref).max() < 0.01


def test_reference_mapped_to_world_matches_truth(simulated):
    d = simulated(**CLEAN)
    s, tr = read_session(d), read_truth(d)
    ref = s.reference
    pw = ref.to_world(s.config.reference)
    truth = tr.interp("p_world_joints_m", ref.time_s)
    err = np.linalg.norm(pw - truth, axis=-1)
    assert np.all(np.isfinite(err))
    assert err.max() < 2e-3 and np.sqrt(np.mean(err ** 2)) < 1e-3
    assert np.ptp(truth[:, 2, 0]) > 0.3   # the ankle really moves (fore-aft swing)
    # the reference frame is z up: the hip is above the ankle by ~ the leg length
    assert np.nanmean(ref.points_m[:, 0, 2] - ref.points_m[:, 2, 2]) > 0.7


def test_magnetometer_is_the_field_in_the_sensor_frame(simulated):
    d = simulated(**CLEAN)
    s, tr = read_session(d), read_truth(d)
    B = s.config.world.magnetic_field_uT
    for seg, r in s.imu.items():
        q = tr.interp(f"q_world_sensor_{seg}", r.time_s)
        expect = quat_rotate(quat_conj(q), np.broadcast_to(B, r.mag_uT.shape))
        ang = np.degrees(np.arccos(np.clip(np.sum(expect * r.mag_uT, 1) /
                                           np.linalg.norm(expect, axis=1) / np.linalg.norm(r.mag_uT, axis=1), -1, 1)))
        assert ang.max() < 0.5, (seg, ang.max())
    # lab: the steel-floor disturbance is real (several uT near the floor) but bounded
    d = simulated("walk", duration_s=5.0, realism="lab", seed=1, render_video=False, mag_noise_uT=0.0)
    s, tr = read_session(d), read_truth(d)
    r = s.imu["shank"]
    q = tr.interp("q_world_sensor_shank", r.time_s)
    dev = np.linalg.norm(quat_rotate(q, r.mag_uT) - B, axis=1)
    assert 1.0 < np.median(dev) < 10.0
    # ... and exactly the field the truth holds at the sensor (quantisation 2.3 nT, interpolation)
    b_true = tr.interp("mag_world_shank_uT", r.time_s)
    assert np.abs(quat_rotate(q, r.mag_uT) - b_true).max() < 0.02


def test_same_seed_gives_byte_identical_csv_files(tmp_path):
    kw = dict(scenario="walk", seed=7, duration_s=4.0, realism="lab", render_video=False)
    a = simulate_session(tmp_path / "a", **kw, variety="fixed")
    b = simulate_session(tmp_path / "b", **kw, variety="fixed")
    c = simulate_session(tmp_path / "c", **{**kw, "seed": 8}, variety="fixed")
    for f in ("imu/thigh.csv", "imu/shank.csv", "reference.csv", "session.toml"):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    assert (a / "imu/thigh.csv").read_bytes() != (c / "imu/thigh.csv").read_bytes()


def test_video_does_not_change_the_imu_data(simulated):
    with_video = simulated(**LAB)
    without = simulated(**LAB, render_video=False)
    assert (with_video / "imu/shank.csv").read_bytes() == (without / "imu/shank.csv").read_bytes()
    assert (with_video / "frames.csv").is_file() and not (without / "video.mp4").exists()
    assert read_session(without).config.camera is None       # IMU-only on disk
    assert read_truth(without).camera.fx_px == 600.0         # camera model kept in the truth


def test_truth_follows_the_spec_frames(simulated):
    d = simulated("walk", duration_s=7.0, realism="clean", seed=1, render_video=False)
    tr = read_truth(d)
    hip, knee, ankle = (tr.p_world_joints_m[:, j] for j in range(3))
    assert np.allclose(knee, hip + quat_rotate(tr.q_world_thigh, [-tr.thigh_length_m, 0, 0]), atol=1e-9)
    assert np.allclose(ankle, knee + quat_rotate(tr.q_world_shank, [-tr.shank_length_m, 0, 0]), atol=1e-9)
    st = tr.time_s < tr.static_s
    x_thigh = quat_rotate(tr.q_world_thigh[st], [1.0, 0, 0])
    assert np.all(x_thigh[:, 2] < -0.99)                       # x points up (NED: -z) when standing
    y_thigh = quat_rotate(tr.q_world_thigh[st], [0, 1.0, 0])
    heading = np.radians(SimParams().heading_deg)
    assert np.allclose(y_thigh[:, :2] / np.linalg.norm(y_thigh[:, :2], axis=1, keepdims=True),
                       [np.cos(heading), np.sin(heading)], atol=0.02)   # y anterior = heading
    # the knee flexes during walking: ankle goes behind the thigh axis (backwards)
    walking = tr.time_s > tr.static_s + 1.5
    knee_flex = np.degrees(quat_angle_rad(tr.q_world_thigh[walking], tr.q_world_shank[walking]))
    assert 50 < knee_flex.max() < 80


def test_lab_preset_has_occlusions_dropouts_and_unreported_errors(simulated):
    d = simulated(**LAB)
    tr = read_truth(d)
    cfg = read_session(d).config
    reasons = tr.not_visible_reason
    assert np.any(reasons == OCCLUSION) and np.any(reasons == DROPOUT)
    assert np.all(reasons[tr.frame_time_s < tr.static_s] == VISIBLE)
    assert np.array_equal(tr.visible, reasons == VISIBLE)
    mis = np.degrees(quat_angle_rad(tr.q_segment_sensor_thigh, cfg.imus["thigh"].q_segment_sensor))
    assert 0.5 < mis < 15.0
    # soft tissue: the thigh sensor turns relative to the bone by a few degrees while walking
    rel = quat_mul(quat_conj(tr.q_world_thigh), tr.q_world_sensor_thigh)
    sta = np.degrees(quat_angle_rad(rel, tr.q_segment_sensor_thigh))
    assert 1.0 < sta.max() < 8.0
    assert 0.0 < abs(cfg.subject.thigh_length_m - tr.thigh_length_m) <= 0.01


def test_synthesized_camera_joints_are_the_truth_plus_noise(simulated):
    d = simulated("walk", duration_s=5.0, realism="lab", seed=1, render_video=False)
    tr = read_truth(d)
    exact = synthesize_camera_joints(tr, sigma_px=0.0, sigma_depth_m=0.0)
    v = exact.valid
    assert v.sum() > 0.7 * v.size and np.array_equal(v, tr.visible)
    assert np.allclose(exact.p_camera_joints_m[v], tr.p_camera_joints_m[v], atol=1e-5)
    assert np.allclose(exact.uv_px[v], tr.uv_px[v], atol=0.01)
    noisy = synthesize_camera_joints(tr, sigma_px=0.3, sigma_depth_m=0.01, seed=1)
    dz = (noisy.p_camera_joints_m - tr.p_camera_joints_m)[..., 2][v]
    assert 0.008 < dz.std() < 0.012
    assert np.allclose(noisy.cov_camera_joints_m2[v][:, 2, 2], 1e-4)


def test_validate_accepts_simulated_sessions(simulated):
    validate = pytest.importorskip("legtrack.io.validate")
    for kw in (CLEAN, LAB, dict(scenario="run", realism="lab", duration_s=5.0, render_video=False)):
        d = simulated(**kw)
        rep = validate.validate_session(d)
        assert rep.ok, [str(p) for p in rep.problems]


def test_spec_check_passes(simulated, shared_dir):
    tool = shared_dir / "tools" / "spec_check.py"
    if not tool.is_file():
        pytest.skip("spec_check.py not found")
    d = simulated(**LAB)
    r = subprocess.run([sys.executable, str(tool), str(d), "--static-s", "1"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 FAIL" in r.stdout


def test_left_leg_is_the_mirror_image(tmp_path, shared_dir):
    d = simulate_session(tmp_path / "l", "walk", seed=1, duration_s=4.0, side="left", variety="fixed")
    r = subprocess.run([sys.executable, str(shared_dir / "tools" / "spec_check.py"), str(d), "--static-s", "1"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout
    cfg = read_session(d).config
    assert cfg.subject.side == "left" and cfg.markers.knee.offset_m[2] > 0   # lateral is +z on a left leg


def test_unknown_parameter_is_a_usage_error(tmp_path):
    from legtrack.errors import UsageError
    with pytest.raises(UsageError, match="no_such_field"):
        simulate_session(tmp_path / "x", "static", duration_s=1.0, no_such_field=1, variety="fixed")
    with pytest.raises(UsageError, match="scenario"):
        simulate_session(tmp_path / "x", "jump", duration_s=1.0, variety="fixed")


def test_cli_simulate(tmp_path):
    from legtrack.cli.main import main
    out = tmp_path / "cli"
    assert main(["simulate", "static", "--out", str(out), "--duration", "2", "--no-video", "--seed", "3"]) == 0
    assert (out / "truth.npz").is_file() and (out / "imu" / "thigh.csv").is_file()
    assert main(["simulate", "static", "--out", str(out), "--duration", "-1"]) == 2


def test_reference_c3d_round_trip(tmp_path):
    pytest.importorskip("ezc3d")
    d = simulate_session(tmp_path / "c3d", "walk", seed=1, duration_s=4.0, render_video=False,
                         reference_format="c3d", variety="fixed")
    s, tr = read_session(d), read_truth(d)
    assert s.config.reference.file == "reference.c3d"
    err = np.linalg.norm(s.reference.to_world(s.config.reference) - tr.interp("p_world_joints_m", s.reference.time_s),
                         axis=-1)
    assert np.nanmax(err) < 2e-3 and np.isfinite(err).mean() > 0.95


def test_imu_samples_are_quantised_and_saturate(simulated):
    d = simulated("run", duration_s=5.0, realism="clean", seed=1, render_video=False, gyr_range_rad_s=5.0)
    r = read_session(d).imu["shank"]
    assert np.abs(r.gyr_rad_s).max() == pytest.approx(5.0)            # the swing exceeds 5 rad/s: clipped
    lsb = 2 * 180.0 / 2 ** 16
    k = r.acc_m_s2 / lsb
    assert np.allclose(k, np.round(k), atol=1e-3)                      # 16-bit steps of the 18 g range


def test_foot_strike_shock_adds_a_transient_to_the_accelerometer_only(simulated):
    base = dict(scenario="walk", duration_s=6.0, realism="clean", seed=5, render_video=False, static_s=1.0,
                adc_bits=0, **NOISE_FREE)
    a = read_session(simulated(**base)).imu["shank"]
    b = read_session(simulated(**base, impact_shank_m_s2=30.0)).imu["shank"]
    walking = a.time_s > 2.0
    d = np.linalg.norm(b.acc_m_s2 - a.acc_m_s2, axis=1)
    assert np.all(d[a.time_s < 1.0] < 1e-9)               # nothing while standing
    assert 20.0 < d[walking].max() < 40.0                  # ~3 g peak, sampled at 100 Hz
    assert np.array_equal(a.gyr_rad_s, b.gyr_rad_s)        # a translation of the sensor on the skin
    # one shock per stride (1.24 s): the large differences come in bursts one stride apart
    big = a.time_s[walking][d[walking] > 10.0]
    starts = big[np.r_[True, np.diff(big) > 0.3]]
    assert len(starts) >= 3 and np.allclose(np.diff(starts), 1.242, atol=0.03)


def test_camera_time_offset_is_in_the_truth_not_in_frames_csv(simulated):
    d = simulated("walk", duration_s=5.0, realism="clean", seed=6, render_video=False, static_s=1.0,
                  camera_time_offset_s=0.02)
    tr = read_truth(d)
    assert np.allclose(tr.frame_true_time_s - tr.frame_time_s, 0.02)
    cam = synthesize_camera_joints(tr, sigma_px=0.0, sigma_depth_m=0.0)
    v = cam.valid
    assert np.allclose(cam.p_camera_joints_m[v], tr.p_camera_joints_m[v], atol=1e-5)   # seen at the true times
    explicit = synthesize_camera_joints(tr, tr.camera, tr.frame_time_s, sigma_px=0.0, sigma_depth_m=0.0)
    assert np.allclose(explicit.p_camera_joints_m[v], cam.p_camera_joints_m[v])      # the session's frames
    nominal = synthesize_camera_joints(tr, frame_times_s=tr.frame_time_s + 1e-6, sigma_px=0.0, sigma_depth_m=0.0)
    lag = np.linalg.norm(nominal.p_camera_joints_m - cam.p_camera_joints_m, axis=-1)
    assert np.nanmax(lag) > 0.005                          # 20 ms of walking motion


def test_distractor_is_one_more_green_blob_away_from_the_markers(tmp_path):
    frames = []
    d = simulate_session(tmp_path / "dis", "static", seed=1, duration_s=0.2, distractor=True,
                         frame_callback=lambda i, img: frames.append(img.copy()), variety="fixed")
    tr = read_truth(d)
    blobs = _green_blobs(frames[0], weighted=False)
    assert len(blobs) == 4
    dist = np.linalg.norm(blobs[:, None, :] - tr.uv_px[0][None, :, :], axis=-1).min(axis=1)
    assert np.sum(dist < 1.0) == 3 and np.sum(dist > 40.0) == 1


def test_dropped_frames_leave_gaps_in_frames_csv(tmp_path, shared_dir):
    d = simulate_session(tmp_path / "drop", "walk", seed=2, duration_s=4.0, static_s=1.0, frame_drop_rate=0.1, variety="fixed")
    s, tr = read_session(d), read_truth(d)
    dt = np.diff(s.frame_times_s)
    assert np.allclose(s.frame_times_s, tr.frame_time_s, atol=1e-8)
    assert np.allclose(dt[dt < 1.5 / 30], 1 / 30) and np.sum(dt > 1.5 / 30) >= 3
    r = subprocess.run([sys.executable, str(shared_dir / "tools" / "spec_check.py"), str(d)], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stdout          # frames.csv rows = decoded frames
