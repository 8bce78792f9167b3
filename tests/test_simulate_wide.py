"""The wide scene variety against known answers: the draws stay in their documented ranges,
``--variety fixed`` writes exactly the files it always wrote, the three-dimensional pelvis
and hip follow their chain, the camera pose error keeps the calibration target's pixel,
and short wide sessions pass the shared spec checker. Short sessions (4-8 s)."""
from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from legtrack.io import read_session
from legtrack.rotations import quat_angle_rad
from legtrack.simulate import SimParams, read_truth, simulate_session
from legtrack.simulate.leg import LegModel, P_PELVIS_HIP_OSIM
from legtrack.simulate.motion import R_BODY_OSIM, R_OSIM_SEG
from legtrack.simulate.params import preset
from legtrack.simulate.render import Camera
from legtrack.simulate.session import standing_view
from legtrack.simulate.variety import CODECS, draw_scene, shank_median_g

# sha256 of the files written by the simulator before the wide variety existed (same
# OpenCV/FFmpeg build): `legtrack simulate walk --realism clean --seed 3 --duration 4`,
# `... run --realism lab --seed 5 --duration 4` and
# `... walk --overground 1.2 --seed 2 --duration 4 --distractor`.
FIXED_HASHES = {
    ("walk", "clean", 3, ()): {
        "session.toml": "70ce446c71c235eb8e7317426df6089b419e51c3bd53e3effbfdb60e99f075e5",
        "frames.csv": "092314dc08a2a2537b33d663de8a8c8ba569d0b1d4aef02e4ca6fe3b3bdd0d25",
        "video.mp4": "897677f47c4b658c5a92ec1ed34c1e491c92dd1b77b2d10feb572d163e21daaf",
        "imu/shank.csv": "02b9c572b78bc05a199e32e9bad3efbd6ef48162eb38bd1849bdb33bc6af4a4b",
        "imu/thigh.csv": "5c107fbc7f836fc9189eb3d9feefa1c4a2cd6cd00b7ea5b4d5862871560670a0",
        "reference.csv": "11625d4a161f07d1aff9eb70c7e2bde25afa7d0ec3ccbaf3813c0960abcc74a0"},
    ("run", "lab", 5, ()): {
        "session.toml": "b71986191c4aaa2cdadb8c684033e66c3b50724b9b1e2c106ab9a5fbfd30e0b3",
        "video.mp4": "66cd56aa85ed96d3983f940c3a924bca6d0d425f6d52c21166499e6ea9cbb7b7",
        "imu/shank.csv": "641eadb3397eab7c523221e1e43db1da9898ff6f55dbfc2926c1e96193ba6bf0",
        "imu/thigh.csv": "1d5f692fb3f89428427c46dd5d4356f89309040e56da8aaf838712980fe2706c",
        "reference.csv": "80276c0a61986b25940aa447e0fccc6e7da2350004592ef11d957760daddf651"},
    ("walk", "clean", 2, ("--overground", "1.2", "--distractor")): {
        "session.toml": "fd9cbcffb4bfb07fc009ab959cd0da15e99229140b882dccf659db0863a40047",
        "video.mp4": "3aeb96a9e6306b5afbb7bb0e2a89d1de281cee846ab052f39b17461e659bc997",
        "imu/shank.csv": "4170f0cc85378b50051be60b33fa4bd853d3fdfdf216f32c229bd7f149880b12",
        "imu/thigh.csv": "68d3064f4dad7872c560d85a9afb7826f07fbdd6f7333789bd7d9aa4310f600a",
        "reference.csv": "0ff9eef0d66567d5a87f8d81ac162690ad2fe879504ea82b55111f8c66de1b3d"},
}


@pytest.fixture(autouse=True)
def _needs_gait(shared_dir):
    """Walking reads the real stride from ../shared (skip without it)."""


def _scene(scenario, realism, seed):
    base = preset(realism)
    return draw_scene(scenario, realism, seed, lambda d: base.replace(**d),
                      lambda p: standing_view(scenario, p, seed))


def _params(truth) -> SimParams:
    return SimParams(**{k: tuple(v) if isinstance(v, list) else v for k, v in truth.params.items()})


@pytest.mark.parametrize("key", list(FIXED_HASHES))
def test_variety_fixed_writes_the_files_it_always_wrote(tmp_path, key):
    from legtrack.cli.main import main
    scenario, realism, seed, extra = key
    out = tmp_path / "s"
    assert main(["simulate", scenario, "--realism", realism, "--seed", str(seed), "--duration", "4",
                 "--variety", "fixed", "--out", str(out), *extra]) == 0
    for name, digest in FIXED_HASHES[key].items():
        assert hashlib.sha256((out / name).read_bytes()).hexdigest() == digest, name
    assert read_truth(out).scene == {"variety": "fixed"}


@pytest.mark.parametrize("scenario, realism", [("walk", "clean"), ("walk", "lab"), ("run", "clean"), ("run", "lab")])
def test_wide_draws_stay_inside_their_ranges(scenario, realism):
    seen = {k: set() for k in ("side", "video_codec", "knee_marker_segment", "width_px", "distractor", "overground")}
    for seed in range(12):
        d, sc = _scene(scenario, realism, seed)
        assert sc["variety"] == "wide" and sc["params"] == json.loads(json.dumps(sc["params"]))
        assert 0.36 <= d["thigh_length_m"] <= 0.50 and 0.34 <= d["shank_length_m"] <= 0.48
        assert 1.5 <= d["camera_distance_m"] <= 4.0 and 0.3 <= d["camera_height_m"] <= 1.2
        assert abs(d["camera_yaw_deg"]) <= 25.0
        # pitched to look at the aim point on the leg, within +-2 deg
        aim = -np.degrees(np.arctan2(d["camera_height_m"] - sc["aim_height_m"], d["camera_distance_m"]))
        assert 0.35 <= sc["aim_height_m"] <= 0.60 and abs(d["camera_tilt_deg"] - aim) <= 2.0 + 1e-9
        dfov = np.degrees(2 * np.arctan(0.5 * np.hypot(d["width_px"], d["height_px"]) / d["fx_px"]))
        assert 55.0 - 1e-9 <= dfov <= 78.0 + 1e-9 and abs(dfov - sc["diagonal_fov_deg"]) < 1e-9
        assert d["video_codec"] in CODECS
        for j, lo, hi in (("hip", 0.03, 0.08), ("knee", 0.03, 0.08), ("ankle", 0.03, 0.06)):
            off = d[f"marker_offset_{j}_m"]
            assert lo <= -off[2] <= hi and max(abs(off[0]), abs(off[1])) <= 0.01
        assert max(sc["marker_joint_px"]) < 7.0
        assert 1.0 <= d["mag_disturbance_uT"] <= 3.0
        if realism == "lab":
            assert (15.0 <= d["mag_local_uT"] <= 40.0) if sc.get("overground") else (8.0 <= d["mag_local_uT"] <= 25.0)
            assert 0.5 - 1e-9 <= sc["camera_pose_error_deg"] <= np.hypot(2.0, 0.3) + 1e-9
            assert 0.01 <= abs(d["camera_range_error_m"]) <= 0.03
        else:
            assert "camera_pose_error_rotvec_deg" not in d and sc["camera_pose_error_deg"] < 1e-6
        if scenario == "walk":
            p = preset(realism).replace(**d)
            if sc["overground"]:
                assert p.overground_speed_m_s == sc["walking_speed_m_s"]
            else:        # the in-place gait's belt speed is the drawn walking speed
                belt = LegModel("walk", p, {}, np.zeros((3, 3))).belt_speed_m_s()
                assert abs(belt - sc["walking_speed_m_s"]) < 1e-9, (belt, sc["walking_speed_m_s"])
            assert 0.8 <= sc["walking_speed_m_s"] <= 1.6
        if scenario == "run":
            assert 2.4 <= d["run_step_rate_hz"] <= 3.2
            assert shank_median_g(preset(realism).replace(**d)) <= 3.1
        for k in seen:
            seen[k].add(sc.get("overground") if k == "overground" else d[k])
    # the draw varies: both legs, both knee-marker segments, markers and codecs change with the seed
    assert seen["side"] == {"left", "right"} and seen["knee_marker_segment"] == {"thigh", "shank"}
    assert len(seen["video_codec"]) >= 2 and seen["distractor"] == {True, False}


def test_same_seed_same_wide_scene_and_explicit_overrides_win():
    a, sa = _scene("walk", "clean", 5)
    b, sb = _scene("walk", "clean", 5)
    assert a == b and sa == sb
    c, _ = _scene("walk", "clean", 6)
    assert c["heading_deg"] != a["heading_deg"]
    base = preset("clean").replace(thigh_length_m=0.40)
    d, _ = draw_scene("walk", "clean", 5, lambda dd: base.replace(**{k: v for k, v in dd.items()
                                                                     if k != "thigh_length_m"}),
                      lambda p: standing_view("walk", p, 5))
    assert base.replace(**{k: v for k, v in d.items() if k != "thigh_length_m"}).thigh_length_m == 0.40


def _expected_thigh(p: SimParams, ang: dict, k: int) -> Rotation:
    """R_world_thigh from the documented chain, composed independently with scipy (right leg)."""
    R = Rotation.from_euler("z", p.heading_deg, degrees=True) * Rotation.from_matrix(R_BODY_OSIM)
    for axis, name in (("z", "pelvis_tilt"), ("x", "pelvis_list"), ("y", "pelvis_rotation"), ("z", "hip_flexion"),
                       ("x", "hip_adduction"), ("y", "hip_rotation")):
        R = R * Rotation.from_euler(axis, ang[name][k])
    return R * Rotation.from_matrix(R_OSIM_SEG)


@pytest.mark.parametrize("scenario", ["walk", "run"])
def test_pelvis_and_hip_move_in_three_dimensions(tmp_path, scenario, shared_dir):
    d = simulate_session(tmp_path / scenario, scenario, seed=21, duration_s=8.0, render_video=False, side="right",
                         variety="wide")
    tr = read_truth(d)
    p = _params(tr)
    assert p.pelvis_3d
    model = LegModel(scenario, p, {}, np.zeros((3, 3)))
    t = tr.time_s[::10]
    ang = {k: v for k, v in model.state(t).angles.items()}
    # the chain: truth == the documented rotation sequence composed with scipy
    for k in range(0, len(t), 37):
        R = _expected_thigh(p, ang, k)
        q = tr.q_world_thigh[10 * k]
        err = (Rotation.from_quat([q[1], q[2], q[3], q[0]]) * R.inv()).magnitude()
        assert err < 1e-9, (k, err)
    # the hip joint centre: pelvis origin + R_pelvis r_hip - R_pelvis0 r_hip (world)
    R_wo = Rotation.from_euler("z", p.heading_deg, degrees=True) * Rotation.from_matrix(R_BODY_OSIM)
    for k in range(0, len(t), 53):
        Rp = Rotation.from_euler("ZXY", [ang["pelvis_tilt"][k], ang["pelvis_list"][k], ang["pelvis_rotation"][k]])
        Rp0 = Rotation.from_euler("Z", model.neutral()["pelvis_tilt"])
        v = np.array([ang["tx"][k], ang["ty"][k], ang["tz"][k]]) + Rp.apply(P_PELVIS_HIP_OSIM) - \
            Rp0.apply(P_PELVIS_HIP_OSIM)
        hip = model.p_hip0_world + R_wo.apply(v) + Rotation.from_euler("z", p.heading_deg, degrees=True).apply(
            [model.forward_m(t[k:k + 1])[0], 0.0, 0.0])
        assert np.linalg.norm(hip - tr.p_world_joints_m[10 * k, 0]) < 1e-9
    # obliquity and rotation as drawn, out of the sagittal plane
    moving = t > p.static_s + p.ramp_s + 0.2
    rom = {k: np.degrees(np.ptp(ang[k][moving])) for k in ("pelvis_list", "pelvis_rotation", "hip_adduction")}
    if scenario == "walk":
        from legtrack.io.opensim import read_mot
        from legtrack.simulate.motion import default_gait_file
        _, cols, _ = read_mot(default_gait_file())
        for k, col, scale in (("pelvis_list", "pelvis_list", p.pelvis_list_scale),
                              ("pelvis_rotation", "pelvis_rotation", p.pelvis_rotation_scale),
                              ("hip_adduction", "hip_adduction_r", p.hip_adduction_scale)):
            assert abs(rom[k] - scale * np.ptp(cols[col])) < 0.6 * scale, (k, rom[k], scale * np.ptp(cols[col]))
    else:
        assert abs(rom["pelvis_list"] - 2 * p.run_pelvis_list_deg) < 0.05
        assert abs(rom["pelvis_rotation"] - 2 * p.run_pelvis_rotation_deg) < 0.05
        assert abs(rom["hip_adduction"] - 2 * p.run_hip_adduction_deg) < 0.05
    assert min(rom.values()) > 3.0


def test_lab_camera_pose_error_keeps_the_calibration_target_in_place(tmp_path):
    d = simulate_session(tmp_path / "c", "run", seed=23, duration_s=12.0, realism="lab", render_video=False,
                         variety="wide", truth_rate_hz=200.0)
    tr = read_truth(d)
    p = _params(tr)
    cam_w, cam_t = tr.camera, tr.camera_true
    err = np.degrees(quat_angle_rad(cam_w.q_world_camera, cam_t.q_world_camera))
    assert 0.5 - 1e-9 <= err <= np.hypot(2.0, 0.3) + 1e-9
    assert abs(err - np.linalg.norm(p.camera_pose_error_rotvec_deg)) < 1e-6
    assert abs(err - tr.scene["camera_pose_error_deg"]) < 1e-6
    target = tr.p_world_joints_m[0].mean(axis=0)
    proj = [Camera(c.K, c.distortion, c.q_world_camera, c.p_world_camera_m, c.width_px, c.height_px).project(
        target[None])[0][0] for c in (cam_w, cam_t)]
    assert np.linalg.norm(proj[0] - proj[1]) < 1e-6          # the target reprojects where it is seen
    # the written camera is off by the range error along the line of sight, plus the turn about the target
    sight = target - cam_t.p_world_camera_m
    turn = np.linalg.norm(sight) * np.radians(err)
    assert np.linalg.norm(cam_w.p_world_camera_m - cam_t.p_world_camera_m) <= turn + abs(p.camera_range_error_m) + 1e-9
    # the strong local source: brought beside the leg after the standing start, then taken away
    b = np.linalg.norm(tr.mag_world_shank_uT - np.array([20.0, 0.0, 44.0]), axis=1)
    (a, z), t = p.mag_local_window_s, tr.time_s
    assert p.static_s < a < z and 8.0 <= tr.mag_local_uT <= 25.0
    assert b[t < p.static_s].max() <= 3.0 + 1e-9                  # the floor's mild disturbance only
    assert b[(t > a + 1.0) & (t < z)].max() > 0.5 * tr.mag_local_uT > b[t < a].max()


@pytest.mark.parametrize("scenario, realism, seed, kw", [
    ("walk", "clean", 2, {}),                    # overground, knee marker on the shank
    ("walk", "lab", 3, {}),                      # MJPG, distractor, pose error
    ("run", "clean", 5, {"video_codec": "FFV1"}),  # lossless, left leg
    ("run", "lab", 6, {}),
])
def test_short_wide_sessions_pass_the_spec_checker(tmp_path, shared_dir, scenario, realism, seed, kw):
    from legtrack.io import validate
    tool = shared_dir / "tools" / "spec_check.py"
    if not tool.is_file():
        pytest.skip("spec_check.py not found")
    d = simulate_session(tmp_path / "s", scenario, seed=seed, duration_s=4.0, realism=realism, variety="wide", **kw)
    tr, cfg = read_truth(d), read_session(d).config
    assert cfg.camera.file == CODECS[_params(tr).video_codec] and (d / cfg.camera.file).is_file()
    assert cfg.markers.knee.segment == _params(tr).knee_marker_segment
    assert np.allclose(cfg.camera.q_world_camera, tr.camera.q_world_camera)
    r = subprocess.run([sys.executable, str(tool), str(d), "--static-s", "1"], capture_output=True, text=True)
    assert r.returncode == 0 and "0 FAIL" in r.stdout, r.stdout + r.stderr
    rep = validate.validate_session(d)
    assert rep.ok, [str(x) for x in rep.problems]


def test_wide_video_shows_the_markers_where_the_truth_and_session_toml_put_them(tmp_path):
    import cv2
    from legtrack.rotations import quat_rotate
    frames = []
    d = simulate_session(tmp_path / "v", "walk", seed=12, duration_s=4.0, realism="clean", variety="wide",
                         knee_marker_segment="shank", camera_yaw_deg=20.0, video_codec="FFV1", exposure_s=0.0,
                         pixel_noise_dn=0.0, distractor=False, frame_callback=lambda i, img: frames.append(img.copy()))
    tr, cfg = read_truth(d), read_session(d).config
    # the rendered blobs are the projected marker centres (yawed camera, distorted lens, tilted markers)
    errs = []
    for i, img in enumerate(frames):
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(float)
        mask = (np.clip(img[..., 1].astype(float) - gray, 0, 255) > 30).astype(np.uint8)
        n, _, stats, cent = cv2.connectedComponentsWithStats(mask, 8)
        c = cent[1:][stats[1:, cv2.CC_STAT_AREA] > 5]
        for j in range(3):
            if tr.visible[i, j] and len(c):
                errs.append(np.min(np.linalg.norm(c - tr.uv_px[i, j], axis=1)))
    assert len(errs) > 0.9 * 3 * len(frames) and np.median(errs) < 0.3 and np.max(errs) < 1.0
    # the true markers sit at the written offsets in the written segments' frames (+ skin motion, clean: mm)
    seg_q = {"thigh": tr.q_world_thigh, "shank": tr.q_world_shank}
    joints = tr.p_world_joints_m
    for j, name in enumerate(("hip", "knee", "ankle")):
        pl = getattr(cfg.markers, name)
        expect = joints[:, j] + quat_rotate(seg_q[pl.segment], np.broadcast_to(pl.offset_m, joints[:, j].shape))
        assert np.abs(tr.p_world_markers_m[:, j] - expect).max() < 0.005, name
    assert cfg.markers.knee.segment == "shank"
